//! The pack thermistor (`[adc.temperature]`): an NTC in a divider on a
//! spare AD7997 input, from code to resistance to °C, and the faults a
//! thermistor shows.
//!
//! The divider is fed from REFIN, so the code is a ratio of resistances
//! and the reference's own tolerance cancels: with the NTC at the bottom
//! (to ground, a fixed pull-up to REFIN) the pin is at
//! `R_ntc / (R_ntc + R_fixed)` of REFIN; with it on top (to REFIN, the
//! fixed resistor to ground) at `R_fixed / (R_ntc + R_fixed)`. A code
//! stands for the middle of its step, as in the front-end.
//!
//! An open NTC pulls the pin to one rail and a shorted one to the other
//! (bottom position: open reads full scale, shorted code 0), so a rail code
//! is a fault, never a temperature; so is a value outside `min_c`..`max_c`.
//! The verdict is on the tick's mean code rounded to a whole code (what
//! `Sample::raw` keeps, so whoever reads the raw code reaches the same
//! verdict); the temperature is from the unrounded mean.

use serde::{Deserialize, Serialize};

use crate::hw::ad7997::{Channel, MAX_CODE};
use crate::units::{Celsius, Ohms};
use crate::validate::{FieldError, check_interval, check_range};

/// Codes of a 10-bit converter.
const STEPS: f64 = 1024.0;
/// 0 °C in kelvin.
const ZERO_C_K: f64 = 273.15;
/// The β model's reference temperature, 25 °C.
const T25_K: f64 = ZERO_C_K + 25.0;

/// Where the NTC sits in its divider.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Position {
    /// NTC from the pin to ground, `fixed_ohm` from REFIN to the pin (a
    /// pull-up): open reads full scale, shorted code 0.
    #[default]
    Bottom,
    /// NTC from REFIN to the pin, `fixed_ohm` from the pin to ground: open
    /// reads code 0, shorted full scale.
    Top,
}

/// `[adc.temperature]`: the pack thermistor. Absent: no thermistor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TemperatureChannelConfig {
    /// Input carrying the divider's midpoint, 1–8 (not the voltage's or the
    /// current's).
    pub channel: u8,
    /// The NTC's β (K), with `r25_ohm`; or give `table` instead.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub beta: Option<f64>,
    /// The NTC's resistance at 25 °C, with `beta`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub r25_ohm: Option<f64>,
    /// The NTC's datasheet table, `[°C, Ω]` points in rising temperature
    /// (interpolated in log resistance), instead of `beta`; it must cover
    /// `min_c` to `max_c`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub table: Option<Vec<[f64; 2]>>,
    /// The divider's fixed resistor: the pull-up to REFIN with the NTC at
    /// the bottom, the resistor to ground with it on top.
    pub fixed_ohm: f64,
    /// Where the NTC sits.
    #[serde(default)]
    pub position: Position,
    /// The plausible range: outside it a reading is a fault.
    #[serde(default = "default_min_c")]
    pub min_c: f64,
    #[serde(default = "default_max_c")]
    pub max_c: f64,
}

fn default_min_c() -> f64 {
    -40.0
}

fn default_max_c() -> f64 {
    85.0
}

impl TemperatureChannelConfig {
    /// A 10 kΩ, β 3435 K NTC at the bottom of a 10 kΩ divider on `channel`
    /// (the common hobby part; tests and the simulator's default).
    pub fn beta_10k(channel: u8) -> Self {
        Self {
            channel,
            beta: Some(3435.0),
            r25_ohm: Some(10_000.0),
            table: None,
            fixed_ohm: 10_000.0,
            position: Position::Bottom,
            min_c: default_min_c(),
            max_c: default_max_c(),
        }
    }

    /// The input as a channel.
    pub fn input(&self) -> Result<Channel, FieldError> {
        Channel::from_number(self.channel).ok_or_else(|| {
            FieldError::new(
                "channel",
                format!("must be 1 to 8 (VIN1 to VIN8), got {}", self.channel),
            )
        })
    }

    /// Checks every key; the error names it relative to `[adc.temperature]`.
    /// (That the channel differs from the others is `[adc]`'s check.)
    pub fn validate(&self) -> Result<(), FieldError> {
        self.input()?;
        check_range("fixed_ohm", self.fixed_ohm, 10.0, 10e6)?;
        check_interval(("min_c", self.min_c), ("max_c", self.max_c), -55.0, 150.0)?;
        let ntc = self.ntc()?;
        let t = Thermistor {
            ntc,
            fixed_ohm: self.fixed_ohm,
            position: self.position,
            min_c: self.min_c,
            max_c: self.max_c,
        };
        // Both ends of the range must read off the rails, or a pack there
        // reads as an open or shorted thermistor.
        for (key, c) in [("min_c", self.min_c), ("max_c", self.max_c)] {
            let code = t.code_at(Celsius(c)).floor();
            if !(code > 0.0 && code < f64::from(MAX_CODE)) {
                let r = t.resistance_at(Celsius(c)).0;
                return Err(FieldError::new(
                    "fixed_ohm",
                    format!(
                        "{} Ω puts {key} {c} °C (NTC {r:.0} Ω) at code {code}, a rail, where an \
                         open or shorted thermistor reads: choose a fixed resistor near the \
                         NTC's resistance in mid-range",
                        self.fixed_ohm
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The NTC model the keys describe.
    fn ntc(&self) -> Result<Ntc, FieldError> {
        match (self.beta, self.r25_ohm, &self.table) {
            (None, None, None) => Err(FieldError::new(
                "beta",
                "describe the NTC: beta and r25_ohm (its β in K and its resistance at 25 °C), \
                 or table = [[°C, Ω], ...]",
            )),
            (Some(_), _, Some(_)) | (_, Some(_), Some(_)) => Err(FieldError::new(
                "table",
                "give either beta and r25_ohm or a table, not both",
            )),
            (Some(_), None, None) => Err(FieldError::new(
                "r25_ohm",
                "missing: beta needs the NTC's resistance at 25 °C",
            )),
            (None, Some(_), None) => Err(FieldError::new(
                "beta",
                "missing: r25_ohm needs the NTC's β (K)",
            )),
            (Some(beta), Some(r25), None) => {
                check_range("beta", beta, 1000.0, 10_000.0)?;
                check_range("r25_ohm", r25, 10.0, 10e6)?;
                Ok(Ntc::Beta { beta, r25 })
            }
            (None, None, Some(points)) => self.table_ntc(points),
        }
    }

    fn table_ntc(&self, points: &[[f64; 2]]) -> Result<Ntc, FieldError> {
        let bad = |m: String| Err(FieldError::new("table", m));
        if points.len() < 2 {
            return bad(format!(
                "needs at least two [°C, Ω] points, got {}",
                points.len()
            ));
        }
        for (i, [c, r]) in points.iter().copied().enumerate() {
            let n = i + 1;
            if !(c.is_finite() && (-100.0..=250.0).contains(&c)) {
                return bad(format!("point {n}: {c} °C is not -100 to 250 °C"));
            }
            if !(r.is_finite() && r > 0.0) {
                return bad(format!("point {n}: {r} Ω must be a positive resistance"));
            }
            if i > 0 {
                let [pc, pr] = points[i - 1];
                if c <= pc {
                    return bad(format!(
                        "point {n}: {c} °C must be above the point before ({pc} °C): \
                         list the points in rising temperature"
                    ));
                }
                if r >= pr {
                    return bad(format!(
                        "point {n}: {r} Ω must be below the point before ({pr} Ω): an NTC's \
                         resistance falls as it warms"
                    ));
                }
            }
        }
        let (first, last) = (points[0][0], points[points.len() - 1][0]);
        if first > self.min_c || last < self.max_c {
            return bad(format!(
                "covers {first} to {last} °C, not the plausible range min_c..max_c \
                 ({} to {} °C): extend the table or narrow the range",
                self.min_c, self.max_c
            ));
        }
        Ok(Ntc::Table(
            points.iter().map(|[c, r]| (*c, r.ln())).collect(),
        ))
    }
}

/// Resistance against temperature.
#[derive(Debug, Clone, PartialEq)]
enum Ntc {
    /// `1/T = 1/T25 + ln(R/R25)/β`.
    Beta { beta: f64, r25: f64 },
    /// (°C, ln Ω) points, rising in temperature, interpolated linearly in
    /// ln Ω (and extrapolated from the end segments, only ever beyond the
    /// plausible range).
    Table(Vec<(f64, f64)>),
}

/// Linear interpolation of `y` at `x` on the segment from `a` to `b`.
fn lerp(a: (f64, f64), b: (f64, f64), x: f64) -> f64 {
    a.1 + (x - a.0) * (b.1 - a.1) / (b.0 - a.0)
}

impl Ntc {
    fn celsius(&self, ohm: f64) -> f64 {
        match self {
            Self::Beta { beta, r25 } => 1.0 / (1.0 / T25_K + (ohm / r25).ln() / beta) - ZERO_C_K,
            Self::Table(points) => {
                let ln_r = ohm.ln();
                // Falling ln Ω: the first segment whose far end is at or
                // below ln_r, else the last one.
                let i = points
                    .windows(2)
                    .position(|w| ln_r >= w[1].1)
                    .unwrap_or(points.len() - 2);
                let (a, b) = (points[i], points[i + 1]);
                lerp((a.1, a.0), (b.1, b.0), ln_r)
            }
        }
    }

    fn ohm(&self, celsius: f64) -> f64 {
        match self {
            Self::Beta { beta, r25 } => {
                r25 * (beta * (1.0 / (celsius + ZERO_C_K) - 1.0 / T25_K)).exp()
            }
            Self::Table(points) => {
                let i = points
                    .windows(2)
                    .position(|w| celsius <= w[1].0)
                    .unwrap_or(points.len() - 2);
                lerp(points[i], points[i + 1], celsius).exp()
            }
        }
    }
}

/// Why a thermistor reading gives no temperature. The sample's voltage and
/// current stand; only its temperature is unknown.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TemperatureFault {
    /// The NTC is disconnected: its input at the rail an open NTC pulls it
    /// to (full scale at the bottom of the divider, 0 on top).
    #[error("pack thermistor open (code {code}): check its wiring to adc.temperature.channel")]
    Open { code: u16 },
    /// The NTC (or its wiring) is shorted: its input at the other rail.
    #[error("pack thermistor shorted (code {code}): check its wiring to adc.temperature.channel")]
    Short { code: u16 },
    /// A temperature outside `min_c`..`max_c` (or no number at all).
    #[error(
        "pack thermistor reads {celsius:.1} °C, outside adc.temperature.min_c..max_c \
         ({min_c} to {max_c} °C)"
    )]
    OutOfRange {
        celsius: f64,
        min_c: f64,
        max_c: f64,
    },
}

/// What a thermistor reading measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThermistorReading {
    pub ohm: Ohms,
    pub celsius: Celsius,
}

/// The thermistor of a validated `[adc.temperature]`: codes to °C.
#[derive(Debug, Clone, PartialEq)]
pub struct Thermistor {
    ntc: Ntc,
    fixed_ohm: f64,
    position: Position,
    min_c: f64,
    max_c: f64,
}

impl Thermistor {
    /// The thermistor `cfg` describes; the error of a configuration that
    /// does not validate.
    pub fn new(cfg: &TemperatureChannelConfig) -> Result<Self, FieldError> {
        cfg.validate()?;
        Ok(Self {
            ntc: cfg.ntc()?,
            fixed_ohm: cfg.fixed_ohm,
            position: cfg.position,
            min_c: cfg.min_c,
            max_c: cfg.max_c,
        })
    }

    /// The plausible range, `min_c` to `max_c`.
    pub fn range(&self) -> (Celsius, Celsius) {
        (Celsius(self.min_c), Celsius(self.max_c))
    }

    /// The NTC's resistance for a pin at `fraction` of REFIN.
    pub fn resistance_for(&self, fraction: f64) -> Ohms {
        let x = fraction;
        Ohms(match self.position {
            Position::Bottom => self.fixed_ohm * x / (1.0 - x),
            Position::Top => self.fixed_ohm * (1.0 - x) / x,
        })
    }

    /// The NTC's resistance for a (mean) code.
    pub fn resistance(&self, code: f64) -> Ohms {
        self.resistance_for((code + 0.5) / STEPS)
    }

    /// The temperature at which the NTC has resistance `ohm`.
    pub fn celsius(&self, ohm: Ohms) -> Celsius {
        Celsius(self.ntc.celsius(ohm.0))
    }

    /// The NTC's resistance at `t`.
    pub fn resistance_at(&self, t: Celsius) -> Ohms {
        Ohms(self.ntc.ohm(t.0))
    }

    /// The pin's fraction of REFIN at `t`.
    pub fn fraction_at(&self, t: Celsius) -> f64 {
        let r = self.resistance_at(t).0;
        match self.position {
            Position::Bottom => r / (r + self.fixed_ohm),
            Position::Top => self.fixed_ohm / (r + self.fixed_ohm),
        }
    }

    /// The ideal converter's input at `t`, in codes (its floor is the code
    /// it reads).
    pub fn code_at(&self, t: Celsius) -> f64 {
        self.fraction_at(t) * STEPS
    }

    /// The reading for a tick's mean code: a rail is open or shorted (by
    /// the rounded mean), a temperature outside the range a fault.
    pub fn read(&self, mean_code: f64) -> Result<ThermistorReading, TemperatureFault> {
        let code = mean_code.round().clamp(0.0, f64::from(MAX_CODE)) as u16;
        let (at_full_scale, at_zero) = (code >= MAX_CODE, code == 0);
        let open_at_full_scale = self.position == Position::Bottom;
        if at_full_scale || at_zero {
            return Err(if at_full_scale == open_at_full_scale {
                TemperatureFault::Open { code }
            } else {
                TemperatureFault::Short { code }
            });
        }
        let ohm = self.resistance(mean_code);
        let celsius = self.celsius(ohm);
        if !(celsius.0.is_finite() && celsius.0 >= self.min_c && celsius.0 <= self.max_c) {
            return Err(TemperatureFault::OutOfRange {
                celsius: celsius.0,
                min_c: self.min_c,
                max_c: self.max_c,
            });
        }
        Ok(ThermistorReading { ohm, celsius })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    fn beta() -> Thermistor {
        Thermistor::new(&TemperatureChannelConfig::beta_10k(3)).unwrap()
    }

    /// A 10 kΩ NTC's datasheet table, five points (rounded).
    fn table_cfg() -> TemperatureChannelConfig {
        TemperatureChannelConfig {
            beta: None,
            r25_ohm: None,
            table: Some(vec![
                [-40.0, 332_094.0],
                [0.0, 32_554.0],
                [25.0, 10_000.0],
                [50.0, 3_605.0],
                [85.0, 1_071.0],
            ]),
            ..TemperatureChannelConfig::beta_10k(3)
        }
    }

    #[test]
    fn beta_model_against_hand_computed_values() {
        let t = beta();
        // At 25 °C the NTC is r25.
        assert!(close(t.resistance_at(Celsius(25.0)).0, 10_000.0, 1e-9));
        // 0 °C: 10 k · exp(3435 · (1/273.15 − 1/298.15)) = 28 704 Ω.
        assert!(close(t.resistance_at(Celsius(0.0)).0, 28_704.3, 0.1));
        // 60 °C: 10 k · exp(3435 · (1/333.15 − 1/298.15)) = 2 981 Ω.
        assert!(close(t.resistance_at(Celsius(60.0)).0, 2_980.9, 0.1));
        assert!(close(t.celsius(Ohms(28_704.3)).0, 0.0, 0.001));
        assert!(close(t.celsius(Ohms(2_980.9)).0, 60.0, 0.001));
    }

    #[test]
    fn bottom_divider_codes_to_degrees() {
        let t = beta();
        // Code 511: pin at 511.5 / 1024 of REFIN, R = 10 k · 511.5 / 512.5
        // = 9 980.5 Ω, 1/T = 1/298.15 + ln(0.99805)/3435: 25.051 °C.
        let r = t.read(511.0).unwrap();
        assert!(close(r.ohm.0, 9_980.49, 0.01), "{r:?}");
        assert!(close(r.celsius.0, 25.051, 0.001), "{r:?}");
        // Code 757: R = 10 k · 757.5 / 266.5 = 28 424 Ω: 0.213 °C.
        let r = t.read(757.0).unwrap();
        assert!(close(r.ohm.0, 28_424.0, 1.0), "{r:?}");
        assert!(close(r.celsius.0, 0.213, 0.001), "{r:?}");
    }

    #[test]
    fn top_divider_codes_to_degrees() {
        let t = Thermistor::new(&TemperatureChannelConfig {
            position: Position::Top,
            ..TemperatureChannelConfig::beta_10k(3)
        })
        .unwrap();
        // Code 266: R = 10 k · (1 − 266.5/1024) / (266.5/1024) = 28 424 Ω,
        // the bottom divider's code 757 mirrored: 0.213 °C.
        let r = t.read(266.0).unwrap();
        assert!(close(r.ohm.0, 28_424.0, 1.0), "{r:?}");
        assert!(close(r.celsius.0, 0.213, 0.001), "{r:?}");
        // Warmer is a higher code on top.
        assert!(t.code_at(Celsius(40.0)) > t.code_at(Celsius(20.0)));
    }

    #[test]
    fn table_interpolates_in_log_resistance() {
        let t = Thermistor::new(&table_cfg()).unwrap();
        // On a point: exact.
        assert!(close(t.celsius(Ohms(10_000.0)).0, 25.0, 1e-9));
        assert!(close(t.resistance_at(Celsius(50.0)).0, 3_605.0, 1e-6));
        // Between 25 and 50 °C at 6 000 Ω: ln(6000/10000) / ln(3605/10000)
        // = 0.5007 of the way, 37.517 °C.
        assert!(close(t.celsius(Ohms(6_000.0)).0, 37.517, 0.001));
        // And back.
        assert!(close(t.resistance_at(Celsius(37.5)).0, 6_004.2, 0.5));
        // The bottom divider's code 511 (9 980.5 Ω): ln(0.99805)/ln(0.3605)
        // · 25 + 25 = 25.048 °C.
        assert!(close(t.read(511.0).unwrap().celsius.0, 25.048, 0.001));
    }

    #[test]
    fn rails_are_open_or_shorted_by_position_and_the_range_is_checked() {
        let bottom = beta();
        assert_eq!(
            bottom.read(1023.0),
            Err(TemperatureFault::Open { code: 1023 })
        );
        // A mean that rounds to full scale is open too.
        assert_eq!(
            bottom.read(1022.75),
            Err(TemperatureFault::Open { code: 1023 })
        );
        assert_eq!(bottom.read(0.0), Err(TemperatureFault::Short { code: 0 }));
        let top = Thermistor::new(&TemperatureChannelConfig {
            position: Position::Top,
            ..TemperatureChannelConfig::beta_10k(3)
        })
        .unwrap();
        assert_eq!(top.read(0.0), Err(TemperatureFault::Open { code: 0 }));
        assert_eq!(
            top.read(1023.0),
            Err(TemperatureFault::Short { code: 1023 })
        );
        // Code 40: R = 10 k · 40.5 / 983.5 = 411.8 Ω: 139.2 °C.
        let Err(TemperatureFault::OutOfRange { celsius, .. }) = bottom.read(40.0) else {
            panic!("{:?}", bottom.read(40.0))
        };
        assert!(close(celsius, 139.15, 0.01), "{celsius}");
        let e = bottom.read(40.0).unwrap_err().to_string();
        assert!(
            e.contains("adc.temperature.min_c..max_c") && e.contains("-40"),
            "{e}"
        );
        assert!(
            TemperatureFault::Open { code: 1023 }
                .to_string()
                .contains("open")
        );
    }

    #[test]
    fn bad_keys_are_named() {
        type Edit = fn(&mut TemperatureChannelConfig);
        let cases: [(Edit, &str); 12] = [
            (|c| c.channel = 9, "channel"),
            (|c| c.fixed_ohm = 0.0, "fixed_ohm"),
            (|c| c.min_c = -80.0, "min_c"),
            (|c| c.max_c = -50.0, "min_c"),
            (|c| c.beta = None, "beta"),
            (|c| c.r25_ohm = None, "r25_ohm"),
            (|c| c.beta = Some(100.0), "beta"),
            (|c| c.r25_ohm = Some(f64::NAN), "r25_ohm"),
            (|c| c.table = Some(vec![[0.0, 1.0], [1.0, 0.5]]), "table"),
            (
                |c| {
                    c.beta = None;
                    c.r25_ohm = None;
                },
                "beta",
            ),
            // A 100 Ω pull-up on a 10 kΩ NTC: -40 °C at full scale.
            (|c| c.fixed_ohm = 100.0, "fixed_ohm"),
            (|c| c.fixed_ohm = 5e6, "fixed_ohm"),
        ];
        for (edit, key) in cases {
            let mut c = TemperatureChannelConfig::beta_10k(3);
            edit(&mut c);
            let e = c.validate().unwrap_err();
            assert_eq!(e.key, key, "{e}");
        }
        let mut c = table_cfg();
        c.table.as_mut().unwrap()[2] = [-1.0, 10_000.0];
        assert!(
            c.validate()
                .unwrap_err()
                .message
                .contains("rising temperature")
        );
        let mut c = table_cfg();
        c.table.as_mut().unwrap()[2] = [25.0, 40_000.0];
        assert!(
            c.validate()
                .unwrap_err()
                .message
                .contains("falls as it warms")
        );
        let mut c = table_cfg();
        c.max_c = 100.0;
        assert!(
            c.validate()
                .unwrap_err()
                .message
                .contains("covers -40 to 85")
        );
        let mut c = table_cfg();
        c.table = Some(vec![[25.0, 10_000.0]]);
        assert_eq!(c.validate().unwrap_err().key, "table");
        table_cfg().validate().unwrap();
    }
}
