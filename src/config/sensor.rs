//! `[sensor]`: where samples come from.

use serde::{Deserialize, Serialize};

/// Where samples come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SensorSource {
    /// The AD7997 on the I2C bus of `[adc]`.
    #[default]
    Ad7997,
    /// The simulated AD7997 on a simulated pack (no hardware).
    Sim,
    /// The autopilot's own voltage and current (SYS_STATUS), for SITL
    /// against autopilots that simulate the pack themselves.
    Mavlink,
}

/// `[sensor]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    pub source: SensorSource,
}
