//! The simulated world. So far: the sensors through which socpilot sees a
//! simulated pack.

pub mod sensors;
