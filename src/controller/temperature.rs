//! The pack's temperature: what the samples measured, the fixed
//! `battery.temperature_c` where nothing can measure it, and the
//! thermistor's faults, said by STATUSTEXT.
//!
//! Which temperature is which:
//! - With a thermistor (`[adc.temperature]`, the ADC or the simulated
//!   chip as the sensor) the sample's temperature is the measurement; a
//!   failed thermistor leaves it unknown, never the fixed value, so the
//!   estimator is not told a temperature nobody measured.
//! - With the autopilot as the sensor (`sensor.source = "mavlink"`) its
//!   BATTERY_STATUS `temperature` is the measurement; when it says
//!   "unknown" (it may have no sensor: it cannot tell), the fixed value
//!   stands in.
//! - Without either, the fixed value, if configured.
//!
//! BATTERY_STATUS carries only a measurement: the fixed value is the
//! estimator's assumption, not something to tell the ground station.
//!
//! A faulty thermistor (open, shorted, out of range) is derived from the
//! sample's raw code with the same [`Thermistor`] the front-end used: the
//! first faulty sample of an episode gets a STATUSTEXT, at most one a
//! minute (`over_range::REPORT_EVERY_S`), as over-range inputs do. The sample's voltage and
//! current stand.

use super::over_range::Tally;
use crate::config::{Config, SensorSource};
use crate::hw::thermistor::{TemperatureFault, Thermistor};
use crate::sample::Sample;
use crate::units::{Celsius, Seconds};

/// The temperature record of one configuration.
#[derive(Debug, Clone)]
pub(crate) struct Temperature {
    /// The thermistor the samples are read from (None: none, or the
    /// autopilot is the sensor).
    thermistor: Option<Thermistor>,
    /// `battery.temperature_c`, where nothing measures.
    fixed: Option<Celsius>,
    /// The latest sample's measured temperature (None: unknown) and time.
    latest: Option<(Option<Celsius>, Seconds)>,
    faults: Tally,
    pending: Vec<String>,
}

impl Temperature {
    pub fn new(config: &Config) -> Self {
        let thermistor = match config.sensor.source {
            SensorSource::Mavlink => None,
            SensorSource::Ad7997 | SensorSource::Sim => config
                .adc
                .temperature
                .as_ref()
                .and_then(|t| Thermistor::new(t).ok()),
        };
        Self {
            thermistor,
            fixed: config.battery.temperature_c.map(Celsius),
            latest: None,
            faults: Tally::default(),
            pending: Vec::new(),
        }
    }

    /// Notes `sample`'s temperature and returns the sample for the
    /// estimator: the fixed value in place of an unknown temperature where
    /// no thermistor measures.
    pub fn on_sample(&mut self, sample: &Sample) -> Sample {
        self.latest = Some((sample.temperature, sample.t));
        let fault = self.fault(sample);
        if let Some(count) = self.faults.note(fault.is_some(), sample.t.0)
            && let Some(fault) = fault
        {
            let since = count.map_or(String::new(), |n| {
                format!(" ({n} faulty readings since the last report)")
            });
            self.pending.push(format!(
                "{fault}: pack temperature unknown, the SOC estimate goes on without it{since}"
            ));
        }
        match (sample.temperature, &self.thermistor) {
            (None, None) => sample.with_temperature(self.fixed),
            _ => *sample,
        }
    }

    /// What is wrong with the thermistor's reading in `sample`, if anything.
    fn fault(&self, sample: &Sample) -> Option<TemperatureFault> {
        let th = self.thermistor.as_ref()?;
        let code = sample.raw?.temperature?;
        if sample.temperature.is_some() {
            return None;
        }
        // The front-end's verdict was on the unrounded mean; by the rounded
        // code a reading just inside the range can look fine: still a fault.
        Some(match th.read(f64::from(code)) {
            Err(fault) => fault,
            Ok(r) => {
                let (min, max) = th.range();
                TemperatureFault::OutOfRange {
                    celsius: r.celsius.0,
                    min_c: min.0,
                    max_c: max.0,
                }
            }
        })
    }

    /// The measured temperature for BATTERY_STATUS at `now`: the latest
    /// sample's, unless that is older than `stale_after_s`.
    pub fn measured(&self, now: Seconds, stale_after_s: f64) -> Option<Celsius> {
        let (t, at) = self.latest?;
        (now.0 - at.0 <= stale_after_s).then_some(t).flatten()
    }

    /// Samples with a faulty thermistor reading so far.
    pub fn faults(&self) -> u64 {
        self.faults.total()
    }

    /// The STATUSTEXTs due since the last call.
    pub fn take_reports(&mut self) -> Vec<String> {
        std::mem::take(&mut self.pending)
    }
}
