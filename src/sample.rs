//! One measurement of the pack, as the hardware front-end (or the simulator)
//! hands it to the pipeline.

use crate::units::{Amps, Celsius, Seconds, Volts};

/// Why a sample cannot be trusted. The estimator skips such samples; the
/// daemon reports the reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InvalidReason {
    /// An ADC code sat at zero: an open input (or a shorted one).
    StuckCode,
    /// The voltage channel's code sat at full scale (1023): the pack is
    /// above what the divider lets the ADC measure, so its voltage is
    /// unknown. A configuration fault as much as a hardware one
    /// (`adc.voltage.divider_ratio`).
    VoltageOverRange,
    /// The current channel's code sat at full scale: the current is beyond
    /// what the hall sensor and REFIN can measure.
    CurrentOverRange,
    /// Per-cell voltage outside the plausible window.
    CellVoltageOutOfRange,
    /// Current beyond the sensor's rated range (`adc.current.range_a`).
    CurrentOutOfRange,
    /// The bus transfer failed; no reading was obtained.
    BusError,
    /// The ADC answered, but not sensibly (another channel's result, a
    /// corrupted word, a configuration that does not read back).
    BadResponse,
    /// A value was NaN or infinite.
    NotFinite,
}

impl std::fmt::Display for InvalidReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::StuckCode => "ADC code stuck at zero (open input)",
            Self::VoltageOverRange => "voltage input at full scale (over range)",
            Self::CurrentOverRange => "current input at full scale (over range)",
            Self::CellVoltageOutOfRange => "cell voltage outside the plausible window",
            Self::CurrentOutOfRange => "current beyond the sensor range",
            Self::BusError => "I2C transfer failed",
            Self::BadResponse => "ADC answered with a malformed or mismatched result",
            Self::NotFinite => "non-finite value",
        })
    }
}

/// Raw ADC codes behind a sample, kept for logs and calibration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RawCounts {
    pub voltage: u16,
    pub current: u16,
    /// The thermistor's code (`[adc.temperature]`), when one is read.
    pub temperature: Option<u16>,
}

/// A pack measurement at one instant of the monotonic clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    pub t: Seconds,
    pub volts: Volts,
    pub amps: Amps,
    pub raw: Option<RawCounts>,
    pub validity: Result<(), InvalidReason>,
    /// The pack's temperature with this sample, when something measures
    /// it (a thermistor, the autopilot's battery) or the configuration
    /// fixes it; `None` when unknown.
    pub temperature: Option<Celsius>,
}

impl Sample {
    /// A valid sample without raw counts (simulation, tests, replayed logs).
    pub fn new(t: Seconds, volts: Volts, amps: Amps) -> Self {
        Self {
            t,
            volts,
            amps,
            raw: None,
            validity: Ok(()),
            temperature: None,
        }
    }

    /// The same sample with the pack's temperature.
    pub fn with_temperature(self, temperature: Option<Celsius>) -> Self {
        Self {
            temperature,
            ..self
        }
    }

    /// Whether the estimator may use it: marked valid and all values finite.
    pub fn is_usable(&self) -> bool {
        self.validity.is_ok()
            && self.t.0.is_finite()
            && self.volts.0.is_finite()
            && self.amps.0.is_finite()
    }
}
