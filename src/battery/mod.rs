//! Battery science: no I/O, no clock reads. Time is always passed in.

pub mod chemistry;
pub mod estimator;
pub mod model;
pub mod new_profile;
pub mod profile;
pub mod table;
pub mod temperature;
pub mod thrust_curve;
pub mod usable;
