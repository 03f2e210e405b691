//! The analog front-end: ADC codes to pack volts (through the resistor
//! divider) and amps (through the hall-effect sensor), averaged over N
//! conversions, trimmed against a meter, and checked for plausibility
//! before a [`Sample`] goes to the pipeline.
//!
//! A code stands for the middle of its quantisation step: code `c` is the
//! pin voltage `(c + ½) / 1024 · REFIN`. The chip's transitions sit at whole
//! LSBs (as the simulator's sensor model reproduces them), so this is the
//! unbiased inverse.

use serde::{Deserialize, Serialize};

use crate::hw::AdcConfig;
use crate::hw::ad7997::MAX_CODE;
use crate::hw::thermistor::{TemperatureFault, Thermistor, ThermistorReading};
use crate::sample::{InvalidReason, RawCounts, Sample};
use crate::units::{Amps, Seconds, Volts};
use crate::validate::{FieldError, check_positive, check_range};

/// Codes of a 10-bit converter.
const STEPS: f64 = 1024.0;

/// `[adc.voltage]`: the pack-voltage channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VoltageChannelConfig {
    /// Pack volts per volt at the ADC pin: (R_top + R_bottom) / R_bottom.
    pub divider_ratio: f64,
    /// Calibration trim: volts = gain · nominal + offset_v.
    pub gain: f64,
    /// Pack volts added after the gain.
    pub offset_v: f64,
}

impl Default for VoltageChannelConfig {
    fn default() -> Self {
        Self {
            divider_ratio: 4.7,
            gain: 1.0,
            offset_v: 0.0,
        }
    }
}

impl VoltageChannelConfig {
    pub(crate) fn validate(&self) -> Result<(), FieldError> {
        check_range("divider_ratio", self.divider_ratio, 1.0, 100.0)?;
        check_range("gain", self.gain, 0.5, 2.0)?;
        check_range("offset_v", self.offset_v, -5.0, 5.0)
    }
}

/// `[adc.current]`: the hall-effect current sensor.
///
/// A hall sensor's output is `supply · zero_fraction + I · sensitivity ·
/// supply / rated_supply_v`: zero and gain both scale with its supply
/// (ratiometric). With the sensor fed from REFIN (`ratiometric = true`) the
/// supply cancels out of the code, so supply drift does no harm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CurrentChannelConfig {
    /// Sensitivity at `rated_supply_v`, mV per A: 10 for the ACS758 200 A
    /// bidirectional part (the default, a flight-rated sensor), 13.3 for
    /// the 150 A parts, 20 for ±100 A, 40 for an ACS756 ±50 A (a bench
    /// sensor).
    pub sensitivity_mv_per_a: f64,
    /// The supply the sensitivity is specified at (5 V for the Allegro
    /// parts).
    pub rated_supply_v: f64,
    /// Output at zero current as a fraction of the supply: 0.5 for
    /// bidirectional parts, about 0.12 for unidirectional ones.
    pub zero_fraction: f64,
    /// The sensor is powered from REFIN, so its supply is `reference_v`.
    pub ratiometric: bool,
    /// The sensor's supply when it is not ratiometric to REFIN.
    pub supply_v: f64,
    /// Flip the sign, for a sensor mounted the other way round: socpilot's
    /// convention is positive while the pack discharges.
    pub invert: bool,
    /// The sensor's rated range; a larger |current| marks the sample
    /// invalid.
    pub range_a: f64,
    /// Calibration trim: amps = gain · nominal + offset_a.
    pub gain: f64,
    /// Amps added after the gain (a zero-current reading's error).
    pub offset_a: f64,
}

impl Default for CurrentChannelConfig {
    fn default() -> Self {
        Self {
            sensitivity_mv_per_a: 10.0,
            rated_supply_v: 5.0,
            zero_fraction: 0.5,
            ratiometric: true,
            supply_v: 5.0,
            invert: false,
            range_a: 200.0,
            gain: 1.0,
            offset_a: 0.0,
        }
    }
}

impl CurrentChannelConfig {
    pub(crate) fn validate(&self) -> Result<(), FieldError> {
        check_range(
            "sensitivity_mv_per_a",
            self.sensitivity_mv_per_a,
            1.0,
            1000.0,
        )?;
        check_range("rated_supply_v", self.rated_supply_v, 1.0, 12.0)?;
        check_range("zero_fraction", self.zero_fraction, 0.0, 0.95)?;
        check_range("supply_v", self.supply_v, 1.0, 12.0)?;
        check_positive("range_a", self.range_a)?;
        check_range("gain", self.gain, 0.5, 2.0)?;
        check_range("offset_a", self.offset_a, -50.0, 50.0)
    }
}

/// `[adc.plausibility]`: what a sane reading looks like.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlausibilityConfig {
    /// Per-cell voltage window (pack volts / cells in series); outside it
    /// the divider or a connector is suspect, not the pack.
    pub cell_v_min: f64,
    /// Upper end of the window (a charged LiHV cell is 4.35 V).
    pub cell_v_max: f64,
}

impl Default for PlausibilityConfig {
    fn default() -> Self {
        Self {
            cell_v_min: 2.5,
            cell_v_max: 4.35,
        }
    }
}

impl PlausibilityConfig {
    pub(crate) fn validate(&self) -> Result<(), FieldError> {
        check_range("cell_v_min", self.cell_v_min, 0.0, 4.4)?;
        check_range("cell_v_max", self.cell_v_max, 0.0, 5.0)?;
        if self.cell_v_min >= self.cell_v_max {
            return Err(FieldError::new(
                "cell_v_min",
                format!(
                    "must be below cell_v_max ({} >= {})",
                    self.cell_v_min, self.cell_v_max
                ),
            ));
        }
        Ok(())
    }
}

/// Codes → volts and amps for one installation.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontEnd {
    reference_v: f64,
    voltage: VoltageChannelConfig,
    current: CurrentChannelConfig,
    plausibility: PlausibilityConfig,
    thermistor: Option<Thermistor>,
    cells: u32,
}

impl FrontEnd {
    /// The front-end of `adc` for a pack of `cells` in series (from the
    /// pack profile; 0 is taken as 1).
    pub fn new(adc: &AdcConfig, cells: u32) -> Self {
        Self {
            reference_v: adc.reference_v,
            voltage: adc.voltage.clone(),
            current: adc.current.clone(),
            plausibility: adc.plausibility.clone(),
            // A configuration that does not validate has been refused
            // before a front-end is built.
            thermistor: adc
                .temperature
                .as_ref()
                .and_then(|t| Thermistor::new(t).ok()),
            cells: cells.max(1),
        }
    }

    /// Voltage at the ADC pin for a (mean) code.
    pub fn pin_volts(&self, code: f64) -> f64 {
        (code + 0.5) / STEPS * self.reference_v
    }

    /// Pack volts for a (mean) code of the voltage channel.
    pub fn pack_volts(&self, code: f64) -> Volts {
        let nominal = self.pin_volts(code) * self.voltage.divider_ratio;
        Volts(self.voltage.gain * nominal + self.voltage.offset_v)
    }

    fn sensor_supply_v(&self) -> f64 {
        if self.current.ratiometric {
            self.reference_v
        } else {
            self.current.supply_v
        }
    }

    /// Volts per amp at the pin, at the sensor's actual supply.
    fn sensitivity_v_per_a(&self) -> f64 {
        self.current.sensitivity_mv_per_a / 1000.0 * self.sensor_supply_v()
            / self.current.rated_supply_v
    }

    /// Amps for a (mean) code of the current channel, positive discharging.
    pub fn amps(&self, code: f64) -> Amps {
        let zero_v = self.current.zero_fraction * self.sensor_supply_v();
        let mut nominal = (self.pin_volts(code) - zero_v) / self.sensitivity_v_per_a();
        if self.current.invert {
            nominal = -nominal;
        }
        Amps(self.current.gain * nominal + self.current.offset_a)
    }

    /// The current one code step stands for (before trim).
    pub fn amps_per_count(&self) -> f64 {
        self.reference_v / STEPS / self.sensitivity_v_per_a()
    }

    /// The pack voltage one code step stands for (before trim).
    pub fn volts_per_count(&self) -> f64 {
        self.reference_v / STEPS * self.voltage.divider_ratio
    }

    /// The pin voltage at which the full-scale code begins: from here up
    /// every conversion reads 1023 and the input is over range.
    pub fn full_scale_pin_v(&self) -> f64 {
        self.pin_volts(f64::from(MAX_CODE) - 0.5)
    }

    /// The lowest pack voltage (after trim) that reads as full scale: the
    /// divider cannot measure this or anything above it.
    pub fn over_range_volts(&self) -> Volts {
        self.pack_volts(f64::from(MAX_CODE) - 0.5)
    }

    /// The current (after trim and sign) at which the current input reaches
    /// full scale. Negative for an inverted sensor, whose full scale is a
    /// charging current.
    pub fn over_range_amps(&self) -> Amps {
        self.amps(f64::from(MAX_CODE) - 0.5)
    }

    /// The largest discharge current the chain can read before a code rail
    /// (full scale, or zero for an inverted sensor), after trim; not
    /// limited by `range_a`.
    pub fn rail_discharge_amps(&self) -> Amps {
        // Code 1 begins one step above zero: below it the reading is code 0.
        let top = self.amps(f64::from(MAX_CODE) - 0.5).0;
        let bottom = self.amps(0.5).0;
        Amps(top.max(bottom))
    }

    /// The pack thermistor, when `[adc.temperature]` configures one.
    pub fn thermistor(&self) -> Option<&Thermistor> {
        self.thermistor.as_ref()
    }

    /// The thermistor's reading for a tick's mean code; `None` without a
    /// thermistor.
    pub fn temperature(
        &self,
        mean_code: f64,
    ) -> Option<Result<ThermistorReading, TemperatureFault>> {
        self.thermistor.as_ref().map(|t| t.read(mean_code))
    }

    /// One sample from `conversions` (voltage and current code pairs) taken
    /// at `t`: averaged, converted and checked. A conversion at full scale
    /// (1023, or above, which no AD7997 returns) is over range, the voltage
    /// channel's first; a code of zero is stuck (an open input); no
    /// conversions at all is a bad response.
    ///
    /// With a thermistor, its mean code gives the temperature; a faulty
    /// thermistor ([`TemperatureFault`]) leaves it `None` and the rest of
    /// the sample as it is: the SOC goes on without a temperature.
    pub fn sample(&self, t: Seconds, conversions: &[RawCounts]) -> Sample {
        if conversions.is_empty() {
            return Self::failed(t, InvalidReason::BadResponse);
        }
        let n = conversions.len() as f64;
        let mean =
            |f: fn(&RawCounts) -> u16| conversions.iter().map(|c| f64::from(f(c))).sum::<f64>() / n;
        let (code_v, code_i) = (mean(|c| c.voltage), mean(|c| c.current));
        let volts = self.pack_volts(code_v);
        let amps = self.amps(code_i);
        let (sum_t, n_t) = conversions
            .iter()
            .filter_map(|c| c.temperature)
            .fold((0.0, 0u32), |(s, n), c| (s + f64::from(c), n + 1));
        let code_t = (self.thermistor.is_some() && n_t > 0).then(|| sum_t / f64::from(n_t));
        let temperature = code_t
            .and_then(|c| self.temperature(c))
            .and_then(|r| r.ok())
            .map(|r| r.celsius);
        let raw = RawCounts {
            voltage: code_v.round() as u16,
            current: code_i.round() as u16,
            temperature: code_t.map(|c| c.round() as u16),
        };
        let any = |f: fn(&RawCounts) -> bool| conversions.iter().any(f);
        let validity = if any(|c| c.voltage >= MAX_CODE) {
            Err(InvalidReason::VoltageOverRange)
        } else if any(|c| c.current >= MAX_CODE) {
            Err(InvalidReason::CurrentOverRange)
        } else if any(|c| c.voltage == 0 || c.current == 0) {
            Err(InvalidReason::StuckCode)
        } else if !(t.0.is_finite() && volts.0.is_finite() && amps.0.is_finite()) {
            Err(InvalidReason::NotFinite)
        } else {
            let cell = volts.0 / f64::from(self.cells);
            if cell < self.plausibility.cell_v_min || cell > self.plausibility.cell_v_max {
                Err(InvalidReason::CellVoltageOutOfRange)
            } else if amps.0.abs() > self.current.range_a {
                Err(InvalidReason::CurrentOutOfRange)
            } else {
                Ok(())
            }
        };
        Sample {
            t,
            volts,
            amps,
            raw: Some(raw),
            temperature,
            validity,
        }
    }

    /// The sample for a tick that produced no reading.
    pub fn failed(t: Seconds, reason: InvalidReason) -> Sample {
        Sample {
            t,
            volts: Volts(f64::NAN),
            amps: Amps(f64::NAN),
            raw: None,
            validity: Err(reason),
            temperature: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fe(sensitivity_mv_per_a: f64) -> FrontEnd {
        let mut adc = AdcConfig::default();
        adc.current.sensitivity_mv_per_a = sensitivity_mv_per_a;
        adc.current.range_a = 200.0;
        FrontEnd::new(&adc, 4)
    }

    /// The bench's ±50 A ACS756 (40 mV/A), which these tests work out by
    /// hand.
    fn bench_adc() -> AdcConfig {
        let mut adc = AdcConfig::default();
        adc.current.sensitivity_mv_per_a = 40.0;
        adc.current.range_a = 50.0;
        adc
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn amps_per_count_of_the_three_sensors() {
        // 5 V / (1024 · S): 0.1221, 0.2441 and 0.3671 A per count.
        for (s, per_count) in [(40.0, 0.122_07), (20.0, 0.244_14), (13.3, 0.367_13)] {
            let f = fe(s);
            assert!(
                close(f.amps_per_count(), per_count, 1e-5),
                "{s}: {}",
                f.amps_per_count()
            );
            // Mid-scale (code 511.5, the zero) is 0 A; one count up is
            // one step of current.
            assert!(close(f.amps(511.5).0, 0.0, 1e-12));
            assert!(close(f.amps(512.5).0, per_count, 1e-5));
        }
    }

    #[test]
    fn codes_to_amps_written_out_for_each_sensor() {
        // Code 593 at REFIN 5 V: pin = 593.5 / 1024 · 5 = 2.897949 V;
        // minus the 2.5 V zero, over the sensitivity.
        let pin = 593.5 / 1024.0 * 5.0;
        for s in [40.0, 20.0, 13.3] {
            let expected = (pin - 2.5) / (s / 1000.0);
            assert!(close(fe(s).amps(593.0).0, expected, 1e-9), "{s}");
        }
        assert!(close(fe(40.0).amps(593.0).0, 9.948_73, 1e-4));
        assert!(close(fe(20.0).amps(593.0).0, 19.897_46, 1e-4));
        assert!(close(fe(13.3).amps(593.0).0, 29.921_0, 1e-3));
        // The edge codes: code 0 is the most negative reading the chain
        // can make, 1023 the most positive.
        let f = fe(40.0);
        assert!(close(
            f.amps(0.0).0,
            (0.5 / 1024.0 * 5.0 - 2.5) / 0.04,
            1e-9
        ));
        assert!(close(
            f.amps(1023.0).0,
            (1023.5 / 1024.0 * 5.0 - 2.5) / 0.04,
            1e-9
        ));
    }

    #[test]
    fn ratiometric_sensor_ignores_a_low_reference() {
        // Sensor and REFIN on a 4.8 V rail: sensitivity scales to
        // 40 · 4.8 / 5 mV/A and the zero to 2.4 V, so the code for 10 A is
        // the same as on 5 V and reads back as 10 A.
        let adc = AdcConfig {
            reference_v: 4.8,
            ..bench_adc()
        };
        let f = FrontEnd::new(&adc, 4);
        let pin = 2.4 + 10.0 * 0.040 * 4.8 / 5.0;
        let code = pin / 4.8 * 1024.0 - 0.5;
        assert!(close(f.amps(code).0, 10.0, 1e-9));
    }

    #[test]
    fn non_ratiometric_sensor_uses_its_own_supply() {
        // REFIN from a 4.096 V reference, sensor on 5.0 V: zero at 2.5 V,
        // 40 mV/A.
        let mut adc = AdcConfig {
            reference_v: 4.096,
            ..bench_adc()
        };
        adc.current.ratiometric = false;
        adc.current.supply_v = 5.0;
        let f = FrontEnd::new(&adc, 4);
        let code = (2.5 + 12.0 * 0.040) / 4.096 * 1024.0 - 0.5;
        assert!(close(f.amps(code).0, 12.0, 1e-9));
        assert!(close(f.amps_per_count(), 4.096 / 1024.0 / 0.040, 1e-12));
    }

    #[test]
    fn sign_and_trim() {
        let mut adc = bench_adc();
        adc.current.invert = true;
        adc.current.gain = 1.05;
        adc.current.offset_a = 0.2;
        let f = FrontEnd::new(&adc, 4);
        let code = (2.5 + 10.0 * 0.040) / 5.0 * 1024.0 - 0.5;
        assert!(close(f.amps(code).0, -10.0 * 1.05 + 0.2, 1e-9));

        adc.voltage.gain = 1.01;
        adc.voltage.offset_v = -0.05;
        let f = FrontEnd::new(&adc, 4);
        // Code 731: 731.5 / 1024 · 5 · 4.7 = 16.7875 V nominal.
        let nominal = 731.5 / 1024.0 * 5.0 * 4.7;
        assert!(close(f.pack_volts(731.0).0, 1.01 * nominal - 0.05, 1e-9));
        assert!(close(nominal, 16.787_35, 1e-4));
    }

    fn counts(voltage: u16, current: u16) -> RawCounts {
        RawCounts {
            voltage,
            current,
            temperature: None,
        }
    }

    #[test]
    fn sample_averages_and_keeps_the_raw_mean() {
        let f = fe(40.0);
        let s = f.sample(Seconds(1.5), &[counts(730, 592), counts(732, 594)]);
        assert_eq!(s.validity, Ok(()));
        assert_eq!(s.t, Seconds(1.5));
        assert_eq!(s.raw, Some(counts(731, 593)));
        assert!(close(s.volts.0, f.pack_volts(731.0).0, 1e-12));
        assert!(close(s.amps.0, f.amps(593.0).0, 1e-12));
        assert!(s.is_usable());
    }

    #[test]
    fn plausibility_marks_samples_invalid_with_a_reason() {
        let f = fe(40.0);
        let t = Seconds(0.0);
        let bad = |s: Sample| s.validity.unwrap_err();
        // A rail code in any conversion: 0 is an open input, 1023 over
        // range (the voltage's first).
        for (v, i, reason) in [
            (0, 512, InvalidReason::StuckCode),
            (731, 0, InvalidReason::StuckCode),
            (1023, 512, InvalidReason::VoltageOverRange),
            (1023, 0, InvalidReason::VoltageOverRange),
            (731, 1023, InvalidReason::CurrentOverRange),
            (0, 1023, InvalidReason::CurrentOverRange),
            (2000, 512, InvalidReason::VoltageOverRange),
        ] {
            assert_eq!(
                bad(f.sample(t, &[counts(731, 512), counts(v, i)])),
                reason,
                "{v} {i}"
            );
        }
        // 4S: 2.5 V per cell is 10 V, code 435 ≈ 9.99 V; 4.35 V per cell is
        // 17.4 V, code 759 ≈ 17.43 V.
        assert_eq!(
            bad(f.sample(t, &[counts(435, 512)])),
            InvalidReason::CellVoltageOutOfRange
        );
        assert_eq!(
            bad(f.sample(t, &[counts(759, 512)])),
            InvalidReason::CellVoltageOutOfRange
        );
        assert_eq!(f.sample(t, &[counts(700, 512)]).validity, Ok(()));
        // Beyond the sensor's range: +50 A on a ±50 A part lies between codes
        // 921 (49.99 A) and 922 (50.11 A); code 100 is -50.23 A.
        let f = FrontEnd::new(&bench_adc(), 4);
        assert_eq!(
            bad(f.sample(t, &[counts(700, 922)])),
            InvalidReason::CurrentOutOfRange
        );
        assert_eq!(
            bad(f.sample(t, &[counts(700, 100)])),
            InvalidReason::CurrentOutOfRange
        );
        assert_eq!(f.sample(t, &[counts(700, 920)]).validity, Ok(()));
        // Nothing to average, or a non-finite time.
        assert_eq!(bad(f.sample(t, &[])), InvalidReason::BadResponse);
        assert_eq!(
            bad(f.sample(Seconds(f64::NAN), &[counts(700, 512)])),
            InvalidReason::NotFinite
        );
    }

    #[test]
    fn a_thermistor_gives_the_temperature_and_its_faults_leave_the_sample_valid() {
        use crate::hw::thermistor::TemperatureChannelConfig;
        let adc = AdcConfig {
            temperature: Some(TemperatureChannelConfig::beta_10k(3)),
            ..AdcConfig::default()
        };
        let f = FrontEnd::new(&adc, 4);
        let t = Seconds(0.0);
        let c = |voltage, temperature| RawCounts {
            voltage,
            current: 512,
            temperature: Some(temperature),
        };
        // Codes 510 and 512 average to 511: 9 980.5 Ω, 25.051 °C (worked
        // out in the thermistor's tests).
        let s = f.sample(t, &[c(700, 510), c(700, 512)]);
        assert_eq!(s.validity, Ok(()));
        assert!((s.temperature.unwrap().0 - 25.051).abs() < 1e-3, "{s:?}");
        assert_eq!(s.raw.unwrap().temperature, Some(511));
        // Open, shorted, 139 °C: no temperature, the sample still usable,
        // the code kept.
        for code in [1023, 0, 40] {
            let s = f.sample(t, &[c(700, code)]);
            assert_eq!(s.temperature, None, "{code}");
            assert!(s.is_usable(), "{code}: {s:?}");
            assert_eq!(s.raw.unwrap().temperature, Some(code));
        }
        // An invalid voltage does not take the temperature with it.
        let s = f.sample(t, &[c(1023, 511)]);
        assert_eq!(s.validity, Err(InvalidReason::VoltageOverRange));
        assert!(s.temperature.is_some());
        // Without a thermistor there is no temperature, whatever the codes.
        let plain = FrontEnd::new(&AdcConfig::default(), 4);
        let s = plain.sample(t, &[c(700, 511)]);
        assert_eq!(s.temperature, None);
        assert_eq!(s.raw.unwrap().temperature, None);
    }

    #[test]
    fn where_the_chain_reaches_full_scale() {
        // REFIN 5 V: code 1023 begins at 1023 / 1024 · 5 = 4.9951 V.
        let f = FrontEnd::new(&AdcConfig::default(), 4);
        assert!(close(f.full_scale_pin_v(), 4.995_117, 1e-6));
        // Through the 4.7 divider: 23.477 V; the ACS758 200 A part
        // (10 mV/A around 2.5 V): 249.5 A.
        assert!(close(f.over_range_volts().0, 23.477_05, 1e-4));
        assert!(close(f.over_range_amps().0, 249.511_7, 1e-3));
        assert!(close(f.rail_discharge_amps().0, 249.511_7, 1e-3));
        // Trim moves them with the reading; an inverted sensor reaches its
        // discharge rail at code 0.
        let mut adc = AdcConfig::default();
        adc.voltage.gain = 1.02;
        adc.voltage.offset_v = 0.1;
        adc.current.invert = true;
        let f = FrontEnd::new(&adc, 4);
        assert!(close(f.over_range_volts().0, 23.477_05 * 1.02 + 0.1, 1e-4));
        assert!(close(f.over_range_amps().0, -249.511_7, 1e-3));
        assert!(close(f.rail_discharge_amps().0, 249.511_7, 1e-3));
    }

    #[test]
    fn the_default_sensor_is_the_acs758_200_a_part() {
        // 10 mV/A at 5 V, zero at 2.5 V, ±200 A: one count is 0.488 A.
        let c = CurrentChannelConfig::default();
        assert_eq!((c.sensitivity_mv_per_a, c.range_a), (10.0, 200.0));
        let f = FrontEnd::new(&AdcConfig::default(), 4);
        assert!(close(f.amps_per_count(), 0.488_281, 1e-6));
    }
}
