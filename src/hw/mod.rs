//! The hardware side. So far: the AD7997 driver, generic over
//! [`embedded_hal::i2c::I2c`] so it runs on `/dev/i2c-*`, on
//! embedded-hal-mock in its tests, and on a simulated chip.

pub mod ad7997;
