//! The hardware side: the AD7997 driver, the analog front-end that turns its
//! codes into pack volts and amps, the sampler that reads it on its own
//! thread, and the Linux I2C bus it runs on.
//!
//! Everything above the bus is generic over [`embedded_hal::i2c::I2c`], so
//! the same code runs on `/dev/i2c-*`, on embedded-hal-mock in the driver
//! tests, and on the simulator's simulated chip.

pub mod ad7997;
pub mod clock;
pub mod frontend;
pub mod linux;
pub mod sampler;
pub mod thermistor;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::hw::ad7997::Channel;
use crate::hw::frontend::{CurrentChannelConfig, PlausibilityConfig, VoltageChannelConfig};
use crate::hw::thermistor::TemperatureChannelConfig;
use crate::validate::{FieldError, check_range};

/// The `[adc]` section: where the AD7997 is and how the pack is wired to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdcConfig {
    /// The I2C bus device.
    pub bus: PathBuf,
    /// 7-bit address: 0x20 (AS floating), 0x21/0x22 (AD7997-0, AS to GND/VDD),
    /// 0x23/0x24 (AD7997-1, AS to GND/VDD).
    pub address: u8,
    /// Voltage on REFIN, the ADC's full scale.
    pub reference_v: f64,
    /// The chip's I2C input filter (glitch rejection).
    pub i2c_filter: bool,
    /// Input carrying the divided pack voltage, 1–8 for VIN1–VIN8.
    pub voltage_channel: u8,
    /// Input carrying the hall sensor's output, 1–8.
    pub current_channel: u8,
    /// Conversions averaged into one sample (noise ÷ √N, and the
    /// half-LSB quantisation smoothed when noise dithers it).
    pub oversample: u32,
    /// The pack-voltage channel: divider and trim.
    pub voltage: VoltageChannelConfig,
    /// The current channel: hall sensor and trim.
    pub current: CurrentChannelConfig,
    /// What a sane reading looks like.
    pub plausibility: PlausibilityConfig,
    /// The pack thermistor on a spare input; absent: none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub temperature: Option<TemperatureChannelConfig>,
}

impl Default for AdcConfig {
    fn default() -> Self {
        Self {
            bus: PathBuf::from("/dev/i2c-1"),
            address: 0x21,
            reference_v: 5.0,
            i2c_filter: true,
            voltage_channel: 1,
            current_channel: 2,
            oversample: 4,
            voltage: VoltageChannelConfig::default(),
            current: CurrentChannelConfig::default(),
            plausibility: PlausibilityConfig::default(),
            temperature: None,
        }
    }
}

/// Addresses an AD7997 can answer at.
pub const ADDRESSES: std::ops::RangeInclusive<u8> = 0x20..=0x24;

impl AdcConfig {
    /// Checks every key; the error names it relative to `[adc]`.
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.bus.as_os_str().is_empty() {
            return Err(FieldError::new(
                "bus",
                "must name an I2C device such as /dev/i2c-1",
            ));
        }
        if !ADDRESSES.contains(&self.address) {
            return Err(FieldError::new(
                "address",
                format!(
                    "{:#04x} is not an AD7997 address (0x20 to 0x24)",
                    self.address
                ),
            ));
        }
        // The datasheet's REFIN range is 1.2 V to VDD, and VDD at most 5.5 V.
        check_range("reference_v", self.reference_v, 1.2, 5.5)?;
        let v = self
            .voltage_input()
            .map_err(|m| FieldError::new("voltage_channel", m))?;
        let i = self
            .current_input()
            .map_err(|m| FieldError::new("current_channel", m))?;
        if v == i {
            return Err(FieldError::new(
                "current_channel",
                format!("must differ from voltage_channel (both {})", v.number()),
            ));
        }
        check_range("oversample", f64::from(self.oversample), 1.0, 64.0)?;
        self.voltage.validate().map_err(|e| e.within("voltage"))?;
        self.current.validate().map_err(|e| e.within("current"))?;
        self.plausibility
            .validate()
            .map_err(|e| e.within("plausibility"))?;
        if let Some(t) = &self.temperature {
            t.validate().map_err(|e| e.within("temperature"))?;
            let ch = t.channel;
            for (key, other) in [
                ("voltage_channel", self.voltage_channel),
                ("current_channel", self.current_channel),
            ] {
                if ch == other {
                    return Err(FieldError::new(
                        "temperature.channel",
                        format!("must differ from {key} (both {ch})"),
                    ));
                }
            }
        }
        Ok(())
    }

    fn input(n: u8) -> Result<Channel, String> {
        Channel::from_number(n).ok_or_else(|| format!("must be 1 to 8 (VIN1 to VIN8), got {n}"))
    }

    /// The voltage input as a channel (an error message when out of range).
    pub fn voltage_input(&self) -> Result<Channel, String> {
        Self::input(self.voltage_channel)
    }

    /// The current input as a channel.
    pub fn current_input(&self) -> Result<Channel, String> {
        Self::input(self.current_channel)
    }

    /// The thermistor's input, when there is one.
    pub fn temperature_input(&self) -> Result<Option<Channel>, String> {
        self.temperature
            .as_ref()
            .map(|t| Self::input(t.channel))
            .transpose()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        AdcConfig::default().validate().unwrap();
        let with_thermistor = AdcConfig {
            temperature: Some(TemperatureChannelConfig::beta_10k(3)),
            ..AdcConfig::default()
        };
        with_thermistor.validate().unwrap();
    }

    #[test]
    fn bad_values_name_their_key() {
        type Edit = fn(&mut AdcConfig);
        let cases: [(Edit, &str); 11] = [
            (|c| c.address = 0x48, "address"),
            (|c| c.bus = PathBuf::new(), "bus"),
            (|c| c.reference_v = 0.5, "reference_v"),
            (|c| c.voltage_channel = 9, "voltage_channel"),
            (|c| c.current_channel = 1, "current_channel"),
            (|c| c.oversample = 0, "oversample"),
            (|c| c.voltage.divider_ratio = 0.0, "voltage.divider_ratio"),
            (
                |c| c.plausibility.cell_v_min = 4.5,
                "plausibility.cell_v_min",
            ),
            (
                |c| c.temperature = Some(TemperatureChannelConfig::beta_10k(1)),
                "temperature.channel",
            ),
            (
                |c| c.temperature = Some(TemperatureChannelConfig::beta_10k(2)),
                "temperature.channel",
            ),
            (
                |c| {
                    let mut t = TemperatureChannelConfig::beta_10k(3);
                    t.r25_ohm = None;
                    c.temperature = Some(t);
                },
                "temperature.r25_ohm",
            ),
        ];
        for (edit, key) in cases {
            let mut c = AdcConfig::default();
            edit(&mut c);
            assert_eq!(c.validate().unwrap_err().key, key);
        }
    }
}
