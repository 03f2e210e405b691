//! A pack's thrust-versus-SOC curve at a constant throttle, as the paper's
//! Table 1 gives it: a cubic B-spline over SOC with interior knots at 10 %
//! and 90 %. The simulator calibrates its actuator against it; the
//! calibration tool fits one from a bench log.

use serde::{Deserialize, Serialize};

use crate::validate::{FieldError, check_range};

/// A clamped B-spline of degree 3 (order 4).
#[derive(Debug, Clone, PartialEq)]
pub struct CubicBSpline {
    knots: Vec<f64>,
    coefficients: Vec<f64>,
}

/// The paper's knot vector for Table 1: 0,0,0,0,10,90,100,100,100,100.
pub const TABLE1_KNOTS: [f64; 10] = [0.0, 0.0, 0.0, 0.0, 10.0, 90.0, 100.0, 100.0, 100.0, 100.0];

impl CubicBSpline {
    /// A spline from its full knot vector (clamped: the first and last knot
    /// repeated four times) and `knots.len() - 4` coefficients.
    pub fn new(knots: Vec<f64>, coefficients: Vec<f64>) -> Result<Self, String> {
        if knots.len() < 8 {
            return Err(format!("needs at least 8 knots, got {}", knots.len()));
        }
        if coefficients.len() + 4 != knots.len() {
            return Err(format!(
                "{} knots need {} coefficients, got {}",
                knots.len(),
                knots.len() - 4,
                coefficients.len()
            ));
        }
        if knots.iter().chain(&coefficients).any(|v| !v.is_finite()) {
            return Err("knots and coefficients must be finite".into());
        }
        if knots.windows(2).any(|w| w[1] < w[0]) {
            return Err("knots must not decrease".into());
        }
        let n = knots.len();
        if knots[0..4].iter().any(|&k| k != knots[0])
            || knots[n - 4..].iter().any(|&k| k != knots[n - 1])
        {
            return Err("the first and last knot must each appear four times".into());
        }
        if knots[n - 1] <= knots[0] {
            return Err("the knots must span a range".into());
        }
        Ok(Self {
            knots,
            coefficients,
        })
    }

    /// The value at `x`, clamped to the knot range (de Boor's algorithm).
    pub fn eval(&self, x: f64) -> f64 {
        let k = &self.knots;
        let n = k.len();
        let (lo, hi) = (k[0], k[n - 1]);
        let x = if x.is_nan() { lo } else { x.clamp(lo, hi) };
        // Span index s with k[s] <= x < k[s+1], s in [3, n-5].
        let mut s = 3;
        while s < n - 5 && x >= k[s + 1] {
            s += 1;
        }
        let mut d: [f64; 4] = std::array::from_fn(|j| self.coefficients[j + s - 3]);
        for r in 1..4 {
            for j in (r..4).rev() {
                let i = j + s - 3;
                let denom = k[i + 4 - r] - k[i];
                let alpha = if denom > 0.0 { (x - k[i]) / denom } else { 0.0 };
                d[j] = (1.0 - alpha) * d[j - 1] + alpha * d[j];
            }
        }
        d[3]
    }

    pub fn knots(&self) -> &[f64] {
        &self.knots
    }

    pub fn coefficients(&self) -> &[f64] {
        &self.coefficients
    }
}

/// `[thrust_curve]` of a profile: thrust in grams against SOC in percent at
/// a constant throttle (the paper's Table 1 form).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThrustCurveSpec {
    /// Where the numbers come from.
    #[serde(default)]
    pub source: Option<String>,
    /// Throttle of the constant-throttle discharge, 0..1 (the paper: 0.55).
    pub throttle: f64,
    /// Full clamped knot vector over SOC %.
    pub knots_pct: Vec<f64>,
    /// Spline coefficients, grams.
    pub coefficients_g: Vec<f64>,
}

impl ThrustCurveSpec {
    pub fn validate(&self) -> Result<CubicBSpline, FieldError> {
        check_range("throttle", self.throttle, 0.05, 1.0)?;
        let spline = CubicBSpline::new(self.knots_pct.clone(), self.coefficients_g.clone())
            .map_err(|e| FieldError::new("coefficients_g", e))?;
        if self.knots_pct[0] != 0.0 || self.knots_pct[self.knots_pct.len() - 1] != 100.0 {
            return Err(FieldError::new("knots_pct", "must span SOC 0 to 100 %"));
        }
        if self.coefficients_g.iter().any(|&c| c <= 0.0) {
            return Err(FieldError::new("coefficients_g", "thrust must be positive"));
        }
        Ok(spline)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn maxamps() -> CubicBSpline {
        CubicBSpline::new(
            TABLE1_KNOTS.to_vec(),
            vec![615.45, 791.79, 819.87, 836.18, 955.19, 1006.53],
        )
        .unwrap()
    }

    #[test]
    fn a_clamped_spline_interpolates_its_end_coefficients() {
        let s = maxamps();
        assert!((s.eval(0.0) - 615.45).abs() < 1e-9);
        assert!((s.eval(100.0) - 1006.53).abs() < 1e-9);
        assert_eq!(s.eval(-5.0), s.eval(0.0));
        assert_eq!(s.eval(f64::NAN), s.eval(0.0));
    }

    #[test]
    fn matches_the_basis_function_sum() {
        // Cox–de Boor recursion, written independently of de Boor's
        // algorithm above.
        fn basis(k: &[f64], i: usize, p: usize, x: f64) -> f64 {
            if p == 0 {
                let last = x == k[k.len() - 1] && k[i] < x && x <= k[i + 1];
                return if (k[i] <= x && x < k[i + 1]) || last {
                    1.0
                } else {
                    0.0
                };
            }
            let mut v = 0.0;
            if k[i + p] > k[i] {
                v += (x - k[i]) / (k[i + p] - k[i]) * basis(k, i, p - 1, x);
            }
            if k[i + p + 1] > k[i + 1] {
                v += (k[i + p + 1] - x) / (k[i + p + 1] - k[i + 1]) * basis(k, i + 1, p - 1, x);
            }
            v
        }
        let s = maxamps();
        for x in [0.0, 3.0, 10.0, 37.5, 50.0, 89.9, 90.0, 95.0, 100.0] {
            let expected: f64 = (0..6)
                .map(|i| s.coefficients()[i] * basis(s.knots(), i, 3, x))
                .sum();
            assert!(
                (s.eval(x) - expected).abs() < 1e-9,
                "at {x}: {} vs {expected}",
                s.eval(x)
            );
        }
    }

    #[test]
    fn rejects_malformed_splines() {
        assert!(CubicBSpline::new(TABLE1_KNOTS.to_vec(), vec![1.0; 5]).is_err());
        let mut k = TABLE1_KNOTS.to_vec();
        k[4] = 95.0;
        k[5] = 90.0;
        assert!(CubicBSpline::new(k, vec![1.0; 6]).is_err());
        assert!(CubicBSpline::new(TABLE1_KNOTS.to_vec(), vec![f64::NAN; 6]).is_err());
    }
}
