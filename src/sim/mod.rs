//! The simulated world. So far: the sensors through which socpilot sees a
//! simulated pack, a simulated AD7997 that presents them on an I2C bus, and
//! a fake ArduCopter-style autopilot (sans-IO core and its real-time
//! network endpoint).

pub mod ad7997;
pub mod autopilot;
pub mod endpoint;
pub mod sensors;
