//! How a pack's capacity, resistance, time constants and OCV move with its
//! temperature: a profile's `[temperature]` table of points against the
//! temperature the rest of the profile describes, interpolated linearly
//! between points and clamped outside them. A cold lithium cell delivers
//! less charge before its cut-off and its resistance grows several-fold
//! (Arrhenius-like); a filter that does not know reads that sag as charge
//! it has lost.

use serde::{Deserialize, Serialize};

use crate::battery::table::Table;
use crate::validate::{FieldError, check_range};

/// One temperature's factors against the profile's reference temperature.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TemperaturePoint {
    /// Cell temperature, °C.
    pub t_c: f64,
    /// Low-rate capacity against the profile's `capacity_mah` (0.9 = 10 %
    /// less). SOC is against the capacity at the present temperature.
    pub capacity: f64,
    /// Multiplies the series resistance and the short RC pair's.
    pub resistance: f64,
    /// Multiplies the long RC pair's resistance (the slow, diffusion-like
    /// sag); absent: `resistance`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub long_resistance: Option<f64>,
    /// Multiplies both RC time constants.
    #[serde(default = "one")]
    pub tau: f64,
    /// OCV against the profile's table at the same SOC, `[soc_pct,
    /// volts_per_cell]`; absent: no shift.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ocv_shift: Option<Vec<[f64; 2]>>,
}

fn one() -> f64 {
    1.0
}

/// The `[temperature]` table as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TemperatureSpec {
    /// Where the numbers come from.
    #[serde(default)]
    pub source: Option<String>,
    /// The numbers are a chemistry's typical behaviour, not this pack's
    /// measurement: the estimator lets the resistance adapt as if the
    /// temperature were unknown.
    #[serde(default)]
    pub generic: bool,
    /// The temperature the rest of the profile was measured at, °C (all
    /// factors 1 and no OCV shift there).
    pub reference_c: f64,
    /// Other temperatures, strictly increasing.
    pub points: Vec<TemperaturePoint>,
}

/// The factors at one temperature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Factors {
    pub capacity: f64,
    pub resistance: f64,
    pub long_resistance: f64,
    pub tau: f64,
}

impl Factors {
    pub const ONE: Self = Self {
        capacity: 1.0,
        resistance: 1.0,
        long_resistance: 1.0,
        tau: 1.0,
    };
}

/// A validated `[temperature]` table, the reference point included.
#[derive(Debug, Clone, PartialEq)]
pub struct TemperatureModel {
    pub generic: bool,
    pub reference_c: f64,
    /// (t_c, factors, OCV shift per cell against SOC %), ascending.
    points: Vec<(f64, Factors, Option<Table>)>,
}

impl TemperatureSpec {
    pub fn validate(&self) -> Result<TemperatureModel, FieldError> {
        check_range("reference_c", self.reference_c, -60.0, 100.0)?;
        if self.points.is_empty() {
            return Err(FieldError::new("points", "needs at least one point"));
        }
        let mut points = vec![(self.reference_c, Factors::ONE, None)];
        for (i, p) in self.points.iter().enumerate() {
            let key = |f: &str| format!("points[{i}].{f}");
            check_range(&key("t_c"), p.t_c, -60.0, 100.0)?;
            if p.t_c == self.reference_c {
                return Err(FieldError::new(
                    key("t_c"),
                    "is the reference temperature, where every factor is 1",
                ));
            }
            if i > 0 && p.t_c <= self.points[i - 1].t_c {
                return Err(FieldError::new(key("t_c"), "must strictly increase"));
            }
            check_range(&key("capacity"), p.capacity, 0.2, 1.5)?;
            check_range(&key("resistance"), p.resistance, 0.2, 50.0)?;
            check_range(&key("tau"), p.tau, 0.1, 10.0)?;
            if let Some(r) = p.long_resistance {
                check_range(&key("long_resistance"), r, 0.2, 50.0)?;
            }
            let shift = match &p.ocv_shift {
                Some(pts) => {
                    let t = Table::from_any(pts)
                        .map_err(|e| FieldError::new(key("ocv_shift"), e.to_string()))?;
                    if let Some((soc, v)) = t.points().find(|&(_, v)| !(-0.5..=0.5).contains(&v)) {
                        return Err(FieldError::new(
                            key("ocv_shift"),
                            format!("{v} V at {soc} % is outside ±0.5 V per cell"),
                        ));
                    }
                    Some(t)
                }
                None => None,
            };
            points.push((
                p.t_c,
                Factors {
                    capacity: p.capacity,
                    resistance: p.resistance,
                    long_resistance: p.long_resistance.unwrap_or(p.resistance),
                    tau: p.tau,
                },
                shift,
            ));
        }
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
        Ok(TemperatureModel {
            generic: self.generic,
            reference_c: self.reference_c,
            points,
        })
    }
}

impl TemperatureModel {
    /// The two points around `t_c` and the weight of the upper one
    /// (clamped at the ends; a non-finite temperature is the reference).
    fn bracket(&self, t_c: f64) -> (usize, usize, f64) {
        let t = if t_c.is_finite() {
            t_c
        } else {
            self.reference_c
        };
        let n = self.points.len();
        if t <= self.points[0].0 {
            return (0, 0, 0.0);
        }
        if t >= self.points[n - 1].0 {
            return (n - 1, n - 1, 0.0);
        }
        let hi = self.points.partition_point(|p| p.0 <= t).min(n - 1);
        let lo = hi - 1;
        let w = (t - self.points[lo].0) / (self.points[hi].0 - self.points[lo].0);
        (lo, hi, w)
    }

    /// Capacity, resistance and time-constant factors at `t_c`. The
    /// resistance is interpolated in its logarithm (Arrhenius: log R is
    /// nearly linear in temperature).
    pub fn factors(&self, t_c: f64) -> Factors {
        let (lo, hi, w) = self.bracket(t_c);
        let (a, b) = (self.points[lo].1, self.points[hi].1);
        let lin = |x: f64, y: f64| x + w * (y - x);
        let log = |x: f64, y: f64| (x.ln() + w * (y.ln() - x.ln())).exp();
        Factors {
            capacity: lin(a.capacity, b.capacity),
            resistance: log(a.resistance, b.resistance),
            long_resistance: log(a.long_resistance, b.long_resistance),
            tau: log(a.tau, b.tau),
        }
    }

    /// OCV shift per cell at `t_c` and `soc_pct`, and its slope per % SOC.
    pub fn ocv_shift(&self, t_c: f64, soc_pct: f64) -> (f64, f64) {
        let (lo, hi, w) = self.bracket(t_c);
        let at = |k: usize| {
            self.points[k]
                .2
                .as_ref()
                .map_or((0.0, 0.0), |t| (t.eval(soc_pct), t.slope(soc_pct)))
        };
        let (a, b) = (at(lo), at(hi));
        (a.0 + w * (b.0 - a.0), a.1 + w * (b.1 - a.1))
    }

    /// The coldest and warmest temperatures the table knows.
    pub fn span_c(&self) -> (f64, f64) {
        (self.points[0].0, self.points[self.points.len() - 1].0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> TemperatureSpec {
        TemperatureSpec {
            source: None,
            generic: false,
            reference_c: 25.0,
            points: vec![
                TemperaturePoint {
                    t_c: -20.0,
                    capacity: 0.8,
                    resistance: 8.0,
                    long_resistance: None,
                    tau: 2.0,
                    ocv_shift: Some(vec![[0.0, -0.02], [100.0, 0.0]]),
                },
                TemperaturePoint {
                    t_c: 0.0,
                    capacity: 0.9,
                    resistance: 2.0,
                    long_resistance: None,
                    tau: 1.0,
                    ocv_shift: None,
                },
            ],
        }
    }

    #[test]
    fn factors_interpolate_between_points_and_clamp_outside() {
        let m = spec().validate().unwrap();
        assert_eq!(m.factors(25.0), Factors::ONE);
        assert_eq!(m.factors(40.0), Factors::ONE);
        assert_eq!(m.factors(f64::NAN), Factors::ONE);
        let cold = m.factors(-30.0);
        for (got, want) in [
            (cold.capacity, 0.8),
            (cold.resistance, 8.0),
            (cold.long_resistance, 8.0),
            (cold.tau, 2.0),
        ] {
            assert!((got - want).abs() < 1e-12, "{got} against {want}");
        }
        let mid = m.factors(-10.0);
        assert!((mid.capacity - 0.85).abs() < 1e-12);
        // Geometric between 8 and 2.
        assert!((mid.resistance - 4.0).abs() < 1e-12);
        let warm = m.factors(12.5);
        assert!((warm.resistance - 2f64.sqrt()).abs() < 1e-12);
        // The OCV shift: half of −20 °C's at −10 °C, none from 0 °C up.
        let (dv, slope) = m.ocv_shift(-10.0, 0.0);
        assert!((dv + 0.01).abs() < 1e-12 && slope > 0.0);
        assert_eq!(m.ocv_shift(10.0, 0.0), (0.0, 0.0));
    }

    #[test]
    fn bad_points_are_refused() {
        let mut s = spec();
        s.points.swap(0, 1);
        assert_eq!(s.validate().unwrap_err().key, "points[1].t_c");
        let mut s = spec();
        s.points[1].t_c = 25.0;
        assert!(s.validate().is_err());
        let mut s = spec();
        s.points[0].resistance = 0.0;
        assert_eq!(s.validate().unwrap_err().key, "points[0].resistance");
        let mut s = spec();
        s.points.clear();
        assert!(s.validate().is_err());
    }
}
