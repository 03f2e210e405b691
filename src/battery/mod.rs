//! Battery science: no I/O, no clock reads. Time is always passed in.

pub mod table;
