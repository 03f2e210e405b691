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

#[cfg(test)]
mod tests {
    use mavlink::dialects::common::{MavMessage, MavSeverity};

    use super::*;
    use crate::config::Settings;
    use crate::controller::over_range::tests::texts;
    use crate::controller::{Action, Controller};
    use crate::hw::frontend::FrontEnd;
    use crate::hw::thermistor::TemperatureChannelConfig;
    use crate::sample::RawCounts;

    /// The default settings with a 10 kΩ β 3435 thermistor on VIN3.
    fn with_thermistor() -> Settings {
        let mut s = Config::defaults();
        s.config.adc.temperature = Some(TemperatureChannelConfig::beta_10k(3));
        s
    }

    /// 16 V at rest (-0.24 A) with thermistor code `temperature`, from
    /// `settings`' front-end.
    fn sample(s: &Settings, t: f64, temperature: Option<u16>) -> Sample {
        FrontEnd::new(&s.config.adc, s.profile.cells()).sample(
            Seconds(t),
            &[RawCounts {
                voltage: 697,
                current: 511,
                temperature,
            }],
        )
    }

    /// Thermistor code 511: 25.051 °C (see the thermistor's tests).
    const ROOM: u16 = 511;

    fn sent_temperature(actions: &[Action]) -> Option<i16> {
        actions.iter().find_map(|a| match a {
            Action::Send {
                msg: MavMessage::BATTERY_STATUS(b),
                ..
            } => Some(b.temperature),
            _ => None,
        })
    }

    #[test]
    fn the_fixed_value_stands_in_only_where_nothing_measures() {
        // No thermistor: the fixed value for the estimator, nothing for
        // BATTERY_STATUS.
        let mut s = Config::defaults();
        s.config.battery.temperature_c = Some(20.0);
        let mut t = Temperature::new(&s.config);
        let fed = t.on_sample(&sample(&s, 1.0, None));
        assert_eq!(fed.temperature, Some(Celsius(20.0)));
        assert_eq!(t.measured(Seconds(1.0), 1.0), None);
        // A thermistor that failed: unknown, not the fixed value.
        let mut s = with_thermistor();
        s.config.battery.temperature_c = Some(20.0);
        let mut t = Temperature::new(&s.config);
        let fed = t.on_sample(&sample(&s, 1.0, Some(1023)));
        assert_eq!(fed.temperature, None);
        assert_eq!(t.faults(), 1);
        // A working one: its reading, for both.
        let fed = t.on_sample(&sample(&s, 1.1, Some(ROOM)));
        let measured = t.measured(Seconds(1.1), 1.0).unwrap();
        assert_eq!(fed.temperature, Some(measured));
        assert!((measured.0 - 25.051).abs() < 1e-3, "{measured}");
        // ... until it is older than the staleness limit.
        assert_eq!(t.measured(Seconds(2.2), 1.0), None);
        // The autopilot as the sensor: its temperature, or the fixed
        // value when it has none (the thermistor of [adc] is not read).
        s.config.sensor.source = SensorSource::Mavlink;
        let mut t = Temperature::new(&s.config);
        let reading = Sample::new(
            Seconds(1.0),
            crate::units::Volts(16.0),
            crate::units::Amps(5.0),
        );
        let fed = t.on_sample(&reading.with_temperature(Some(Celsius(31.0))));
        assert_eq!(fed.temperature, Some(Celsius(31.0)));
        assert_eq!(t.measured(Seconds(1.0), 1.0), Some(Celsius(31.0)));
        let fed = t.on_sample(&reading);
        assert_eq!(fed.temperature, Some(Celsius(20.0)));
        assert_eq!(t.measured(Seconds(1.0), 1.0), None);
    }

    #[test]
    fn each_fault_is_named() {
        let s = with_thermistor();
        for (code, words) in [
            (1023, "pack thermistor open (code 1023)"),
            (0, "pack thermistor shorted (code 0)"),
            (
                40,
                "pack thermistor reads 139.2 °C, outside adc.temperature.min_c..max_c",
            ),
        ] {
            let mut t = Temperature::new(&s.config);
            let fed = t.on_sample(&sample(&s, 0.0, Some(code)));
            assert!(fed.is_usable(), "{fed:?}");
            assert_eq!(fed.temperature, None);
            let r = t.take_reports();
            assert_eq!(r.len(), 1, "{r:?}");
            assert!(
                r[0].starts_with(words) && r[0].contains("the SOC estimate goes on without it"),
                "{r:?}"
            );
        }
    }

    #[test]
    fn an_open_thermistor_is_said_once_and_the_soc_goes_on() {
        let s = with_thermistor();
        let mut c = Controller::new(s.clone(), Seconds(0.0));
        let mut actions = Vec::new();
        let status = |c: &mut Controller, t: f64| {
            let mut out = Vec::new();
            c.battery_status(Seconds(t), &mut out);
            sent_temperature(&out)
        };
        // 8 s at rest with a working thermistor: the SOC is known, and
        // BATTERY_STATUS carries 25.05 °C.
        let mut k = 0u32;
        let mut step = |c: &mut Controller, code: u16, actions: &mut Vec<Action>| {
            k += 1;
            let t = f64::from(k) / 100.0;
            c.on_sample(&sample(&s, t, Some(code)));
            if k.is_multiple_of(10) {
                c.control_tick(Seconds(t), actions);
            }
            t
        };
        let mut t = 0.0;
        for _ in 0..800 {
            t = step(&mut c, ROOM, &mut actions);
        }
        assert_eq!(status(&mut c, t), Some(2505));
        // The thermistor comes off for 5 s: said once, as a warning; the
        // samples stay usable and BATTERY_STATUS goes on, temperature
        // unknown.
        for _ in 0..500 {
            t = step(&mut c, 1023, &mut actions);
        }
        let said: Vec<_> = texts(&actions)
            .into_iter()
            .filter(|(_, text)| text.contains("thermistor"))
            .collect();
        assert_eq!(said.len(), 1, "{:?}", texts(&actions));
        assert_eq!(said[0].0, MavSeverity::MAV_SEVERITY_WARNING);
        assert!(
            said[0].1.starts_with("socpilot: pack thermistor open"),
            "{said:?}"
        );
        assert_eq!(c.temperature_faults(), 500);
        assert_eq!(c.last_good_sample(), Some(Seconds(t)));
        assert_eq!(status(&mut c, t), Some(i16::MAX));
        // Back: measured again.
        t = step(&mut c, ROOM, &mut actions);
        assert_eq!(status(&mut c, t), Some(2505));
    }
}
