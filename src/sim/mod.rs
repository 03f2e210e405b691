//! The simulated world. So far: the sensors through which socpilot sees a
//! simulated pack, and a simulated AD7997 that presents them on an I2C bus.

pub mod actuator;
pub mod ad7997;
pub mod metrics;
pub mod plot;
pub mod sensors;
pub mod trace;
pub mod vehicle;
pub mod world;
