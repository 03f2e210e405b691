//! The least-squares fits of the paper's pack characterisation on the
//! bench: a clamped cubic B-spline (Table 1's form),
//! a continuous piecewise-linear function (Table 2's kb segments, without
//! the gaps), and an isotonic (monotone) regression for the OCV table.

use nalgebra::{DMatrix, DVector};

use crate::battery::thrust_curve::CubicBSpline;

/// Why a fit has no unique answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("knots must be finite, strictly increasing and inside ({lo}, {hi}): got {knots:?}")]
    BadKnots { knots: Vec<f64>, lo: f64, hi: f64 },
    #[error("{count} point(s) between {from} and {to} %; the fit needs at least {needed} there")]
    SparseSpan {
        from: f64,
        to: f64,
        count: usize,
        needed: usize,
    },
    #[error("the least-squares problem is singular (the data do not determine every coefficient)")]
    Singular,
}

/// Fewest data points between neighbouring knots.
pub const MIN_POINTS_PER_SPAN: usize = 2;

/// The full clamped knot vector of a cubic spline on `[lo, hi]` with the
/// given interior knots: lo four times, the interior, hi four times.
pub fn clamped_knots(lo: f64, hi: f64, interior: &[f64]) -> Result<Vec<f64>, FitError> {
    check_interior(lo, hi, interior)?;
    let mut k = vec![lo; 4];
    k.extend_from_slice(interior);
    k.extend([hi; 4]);
    Ok(k)
}

fn check_interior(lo: f64, hi: f64, interior: &[f64]) -> Result<(), FitError> {
    let ok = lo.is_finite()
        && hi.is_finite()
        && lo < hi
        && interior.iter().all(|k| k.is_finite() && *k > lo && *k < hi)
        && interior.windows(2).all(|w| w[1] > w[0]);
    if ok {
        Ok(())
    } else {
        Err(FitError::BadKnots {
            knots: interior.to_vec(),
            lo,
            hi,
        })
    }
}

/// Counts points per span `[b[j], b[j+1]]` of the breakpoints `b` (the last
/// span closed) and fails on the first with fewer than `needed`.
fn check_spans(breaks: &[f64], xs: &[f64], needed: usize) -> Result<(), FitError> {
    for j in 0..breaks.len() - 1 {
        let (a, b) = (breaks[j], breaks[j + 1]);
        let last = j + 2 == breaks.len();
        let count = xs
            .iter()
            .filter(|&&x| x >= a && (x < b || (last && x <= b)))
            .count();
        if count < needed {
            return Err(FitError::SparseSpan {
                from: a,
                to: b,
                count,
                needed,
            });
        }
    }
    Ok(())
}

/// The four non-zero cubic B-spline basis values at `x` and the index of
/// the first (The NURBS Book, algorithms A2.1 and A2.2).
pub fn basis(knots: &[f64], x: f64) -> (usize, [f64; 4]) {
    let n = knots.len();
    let x = x.clamp(knots[0], knots[n - 1]);
    let mut s = 3;
    while s < n - 5 && x >= knots[s + 1] {
        s += 1;
    }
    let mut left = [0.0; 4];
    let mut right = [0.0; 4];
    let mut b = [0.0; 4];
    b[0] = 1.0;
    for j in 1..4 {
        left[j] = x - knots[s + 1 - j];
        right[j] = knots[s + j] - x;
        let mut saved = 0.0;
        for r in 0..j {
            let denom = right[r + 1] + left[j - r];
            let temp = if denom > 0.0 { b[r] / denom } else { 0.0 };
            b[r] = saved + right[r + 1] * temp;
            saved = left[j - r] * temp;
        }
        b[j] = saved;
    }
    (s - 3, b)
}

/// A least-squares fit and its residual.
#[derive(Debug, Clone, PartialEq)]
pub struct SplineFit {
    pub spline: CubicBSpline,
    /// RMS of data minus fit, in the data's unit.
    pub rms: f64,
}

/// Least-squares cubic B-spline through `(xs, ys)` on `[lo, hi]` with the
/// given interior knots: minimises Σ (y − s(x))² over the coefficients.
/// Points outside `[lo, hi]` are ignored by the caller's contract (they are
/// clamped onto the ends).
pub fn fit_cubic_bspline(
    xs: &[f64],
    ys: &[f64],
    lo: f64,
    hi: f64,
    interior: &[f64],
) -> Result<SplineFit, FitError> {
    let knots = clamped_knots(lo, hi, interior)?;
    let mut breaks = vec![lo];
    breaks.extend_from_slice(interior);
    breaks.push(hi);
    check_spans(&breaks, xs, MIN_POINTS_PER_SPAN)?;
    let m = knots.len() - 4;
    // Normal equations; the basis is a partition of unity with values in
    // [0, 1], so they are well scaled for a handful of coefficients.
    let mut ata = DMatrix::<f64>::zeros(m, m);
    let mut aty = DVector::<f64>::zeros(m);
    for (&x, &y) in xs.iter().zip(ys) {
        let (first, b) = basis(&knots, x);
        for r in 0..4 {
            aty[first + r] += b[r] * y;
            for c in 0..4 {
                ata[(first + r, first + c)] += b[r] * b[c];
            }
        }
    }
    let coefficients = solve_spd(ata, aty)?;
    let spline = CubicBSpline::new(knots, coefficients).map_err(|_| FitError::Singular)?;
    let rms = rms(xs.iter().zip(ys).map(|(&x, &y)| y - spline.eval(x)));
    Ok(SplineFit { spline, rms })
}

/// Solves a symmetric positive definite system, refusing a rank-deficient
/// one instead of returning noise.
fn solve_spd(a: DMatrix<f64>, b: DVector<f64>) -> Result<Vec<f64>, FitError> {
    let svd = a.clone().svd(false, false);
    let (max, min) = svd
        .singular_values
        .iter()
        .fold((0.0f64, f64::MAX), |(hi, lo), &s| (hi.max(s), lo.min(s)));
    if !(max > 0.0 && min / max > 1e-12) {
        return Err(FitError::Singular);
    }
    let chol = a.cholesky().ok_or(FitError::Singular)?;
    let x = chol.solve(&b);
    if x.iter().all(|v| v.is_finite()) {
        Ok(x.iter().copied().collect())
    } else {
        Err(FitError::Singular)
    }
}

/// A continuous piecewise-linear function: values at knots.
#[derive(Debug, Clone, PartialEq)]
pub struct PiecewiseLinear {
    pub knots: Vec<f64>,
    pub values: Vec<f64>,
}

impl PiecewiseLinear {
    /// The value at `x`, linear between knots and continued along the end
    /// segments outside them.
    pub fn eval(&self, x: f64) -> f64 {
        let n = self.knots.len();
        let j = match self.knots.partition_point(|&k| k <= x) {
            0 => 0,
            p if p >= n => n - 2,
            p => p - 1,
        };
        let (x0, x1) = (self.knots[j], self.knots[j + 1]);
        let (y0, y1) = (self.values[j], self.values[j + 1]);
        y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    }

    /// Slope and intercept (α, K of y = α·x + K) of each segment.
    pub fn segments(&self) -> Vec<(f64, f64, f64, f64)> {
        self.knots
            .windows(2)
            .zip(self.values.windows(2))
            .map(|(k, v)| {
                let alpha = (v[1] - v[0]) / (k[1] - k[0]);
                (k[0], k[1], alpha, v[0] - alpha * k[0])
            })
            .collect()
    }
}

/// Least-squares continuous piecewise-linear fit of `(xs, ys)` with knots at
/// `lo`, the interior knots and `hi` (hat-function basis). Returns the fit
/// and its RMS residual.
pub fn fit_piecewise_linear(
    xs: &[f64],
    ys: &[f64],
    lo: f64,
    hi: f64,
    interior: &[f64],
) -> Result<(PiecewiseLinear, f64), FitError> {
    let knots = pwl_knots(xs, lo, hi, interior)?;
    let (ata, aty) = pwl_normal_equations(&knots, xs, ys, None);
    let values = solve_spd(ata, aty)?;
    let pwl = PiecewiseLinear { knots, values };
    let rms = rms(xs.iter().zip(ys).map(|(&x, &y)| y - pwl.eval(x)));
    Ok((pwl, rms))
}

/// As [`fit_piecewise_linear`], with the knot values constrained to never
/// increase (kb against SOC): where the free fit rises between neighbouring
/// knots, the pair with the largest rise is tied to one value and the
/// problem solved again, until no rise is left (an active-set search in the
/// manner of pool-adjacent-violators). `weights` (one per point; `None`:
/// all 1) weigh the squared residuals. Returns the fit, its unweighted RMS
/// residual and the knots tied to a neighbour.
pub fn fit_piecewise_linear_nonincreasing(
    xs: &[f64],
    ys: &[f64],
    weights: Option<&[f64]>,
    lo: f64,
    hi: f64,
    interior: &[f64],
) -> Result<(PiecewiseLinear, f64, Vec<f64>), FitError> {
    let knots = pwl_knots(xs, lo, hi, interior)?;
    let (ata, aty) = pwl_normal_equations(&knots, xs, ys, weights);
    let m = knots.len();
    // group[i]: the tied block of knot i (blocks are contiguous).
    let mut group: Vec<usize> = (0..m).collect();
    loop {
        let g = group[m - 1] + 1;
        let mut red = DMatrix::<f64>::zeros(g, g);
        let mut rhs = DVector::<f64>::zeros(g);
        for r in 0..m {
            rhs[group[r]] += aty[r];
            for c in 0..m {
                red[(group[r], group[c])] += ata[(r, c)];
            }
        }
        let z = solve_spd(red, rhs)?;
        let worst = (0..g.saturating_sub(1))
            .map(|b| (b, z[b + 1] - z[b]))
            .filter(|&(_, rise)| rise > 0.0)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match worst {
            None => {
                let values: Vec<f64> = group.iter().map(|&b| z[b]).collect();
                let tied = (0..m)
                    .filter(|&i| {
                        (i > 0 && group[i - 1] == group[i])
                            || (i + 1 < m && group[i + 1] == group[i])
                    })
                    .map(|i| knots[i])
                    .collect();
                let pwl = PiecewiseLinear { knots, values };
                let rms = rms(xs.iter().zip(ys).map(|(&x, &y)| y - pwl.eval(x)));
                return Ok((pwl, rms, tied));
            }
            Some((b, _)) => {
                for gi in &mut group {
                    if *gi > b {
                        *gi -= 1;
                    }
                }
            }
        }
    }
}

/// The knots `lo`, `interior`, `hi`, checked against the data `xs`.
fn pwl_knots(xs: &[f64], lo: f64, hi: f64, interior: &[f64]) -> Result<Vec<f64>, FitError> {
    check_interior(lo, hi, interior)?;
    let mut knots = vec![lo];
    knots.extend_from_slice(interior);
    knots.push(hi);
    check_spans(&knots, xs, MIN_POINTS_PER_SPAN)?;
    Ok(knots)
}

/// AᵀWA and AᵀWy of the hat-function least-squares problem on `knots`.
fn pwl_normal_equations(
    knots: &[f64],
    xs: &[f64],
    ys: &[f64],
    weights: Option<&[f64]>,
) -> (DMatrix<f64>, DVector<f64>) {
    let m = knots.len();
    let (lo, hi) = (knots[0], knots[m - 1]);
    let mut ata = DMatrix::<f64>::zeros(m, m);
    let mut aty = DVector::<f64>::zeros(m);
    for (k, (&x, &y)) in xs.iter().zip(ys).enumerate() {
        let wk = weights.map_or(1.0, |w| w[k]);
        let x = x.clamp(lo, hi);
        let j = match knots.partition_point(|&k| k <= x) {
            0 => 0,
            p if p >= m => m - 2,
            p => p - 1,
        };
        let t = (x - knots[j]) / (knots[j + 1] - knots[j]);
        let w = [(j, 1.0 - t), (j + 1, t)];
        for &(r, wr) in &w {
            aty[r] += wk * wr * y;
            for &(c, wc) in &w {
                ata[(r, c)] += wk * wr * wc;
            }
        }
    }
    (ata, aty)
}

/// Weighted isotonic regression (pool adjacent violators): the
/// non-decreasing sequence closest to `ys` in weighted least squares.
pub fn isotonic_increasing(ys: &[f64], weights: &[f64]) -> Vec<f64> {
    // Blocks of (mean, weight, count).
    let mut blocks: Vec<(f64, f64, usize)> = Vec::with_capacity(ys.len());
    for (&y, &w) in ys.iter().zip(weights) {
        blocks.push((y, w, 1));
        while blocks.len() > 1 && blocks[blocks.len() - 2].0 > blocks[blocks.len() - 1].0 {
            let (m2, w2, n2) = blocks.pop().unwrap_or((0.0, 0.0, 0));
            let last = blocks.len() - 1;
            let (m1, w1, n1) = blocks[last];
            let w = w1 + w2;
            blocks[last] = ((m1 * w1 + m2 * w2) / w, w, n1 + n2);
        }
    }
    blocks
        .into_iter()
        .flat_map(|(m, _, n)| std::iter::repeat_n(m, n))
        .collect()
}

/// Root mean square of the values (0 for none).
pub fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    if n == 0 { 0.0 } else { (sum / n as f64).sqrt() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::battery::thrust_curve::TABLE1_KNOTS;

    /// Table 1's MaxAmps spline sampled without noise is recovered exactly
    /// by the least-squares fit on the same knots.
    #[test]
    fn recovers_table_1_from_its_own_samples() {
        let truth = CubicBSpline::new(
            TABLE1_KNOTS.to_vec(),
            vec![615.45, 791.79, 819.87, 836.18, 955.19, 1006.53],
        )
        .unwrap();
        let xs: Vec<f64> = (0..=1000).map(|i| f64::from(i) / 10.0).collect();
        let ys: Vec<f64> = xs.iter().map(|&x| truth.eval(x)).collect();
        let fit = fit_cubic_bspline(&xs, &ys, 0.0, 100.0, &[10.0, 90.0]).unwrap();
        assert_eq!(fit.spline.knots(), &TABLE1_KNOTS);
        for (got, want) in fit.spline.coefficients().iter().zip(truth.coefficients()) {
            assert!((got - want).abs() < 1e-6, "{got} vs {want}");
        }
        assert!(fit.rms < 1e-6);
    }

    /// With noise, the fit's residual is the noise's RMS and the curve stays
    /// within a fraction of it; the basis is a partition of unity.
    #[test]
    fn noisy_fit_is_least_squares() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let f = |x: f64| 800.0 + 2.0 * x - 300.0 * (-x / 4.0).exp();
        let xs: Vec<f64> = (0..5000).map(|_| rng.random_range(0.0..100.0)).collect();
        let noise: Vec<f64> = (0..5000).map(|_| rng.random_range(-10.0..10.0)).collect();
        let ys: Vec<f64> = xs.iter().zip(&noise).map(|(&x, n)| f(x) + n).collect();
        let fit = fit_cubic_bspline(&xs, &ys, 0.0, 100.0, &[10.0, 90.0]).unwrap();
        let noise_rms = rms(noise.iter().copied());
        assert!(
            fit.rms >= noise_rms * 0.95 && fit.rms < noise_rms * 1.3,
            "{}",
            fit.rms
        );
        // Perturbing any coefficient makes the residual worse.
        for i in 0..6 {
            let mut c = fit.spline.coefficients().to_vec();
            c[i] += 1.0;
            let s = CubicBSpline::new(fit.spline.knots().to_vec(), c).unwrap();
            let r = rms(xs.iter().zip(&ys).map(|(&x, &y)| y - s.eval(x)));
            assert!(r > fit.rms, "coefficient {i}");
        }
        for x in [0.0, 5.0, 10.0, 55.0, 99.0, 100.0] {
            let (_, b) = basis(fit.spline.knots(), x);
            assert!((b.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn spline_fit_refuses_sparse_or_bad_knots() {
        let xs: Vec<f64> = (0..50).map(|i| 20.0 + f64::from(i)).collect();
        let ys = vec![1.0; 50];
        assert!(matches!(
            fit_cubic_bspline(&xs, &ys, 0.0, 100.0, &[10.0, 90.0]),
            Err(FitError::SparseSpan { from, to, count: 0, .. }) if from == 0.0 && to == 10.0
        ));
        assert!(matches!(
            fit_cubic_bspline(&xs, &ys, 0.0, 100.0, &[90.0, 10.0]),
            Err(FitError::BadKnots { .. })
        ));
        assert!(matches!(
            fit_cubic_bspline(&xs, &ys, 0.0, 100.0, &[0.0]),
            Err(FitError::BadKnots { .. })
        ));
        // All points at one x: enough per span is impossible.
        assert!(fit_cubic_bspline(&[5.0; 20], &[1.0; 20], 0.0, 100.0, &[]).is_err());
    }

    #[test]
    fn piecewise_linear_recovers_a_continuous_broken_line() {
        let pwl_true = PiecewiseLinear {
            knots: vec![0.0, 10.0, 50.0, 90.0, 100.0],
            values: vec![1.57, 1.25, 1.19, 1.07, 1.0],
        };
        let xs: Vec<f64> = (0..=1000).map(|i| f64::from(i) / 10.0).collect();
        let ys: Vec<f64> = xs.iter().map(|&x| pwl_true.eval(x)).collect();
        let (fit, r) = fit_piecewise_linear(&xs, &ys, 0.0, 100.0, &[10.0, 50.0, 90.0]).unwrap();
        for (a, b) in fit.values.iter().zip(&pwl_true.values) {
            assert!((a - b).abs() < 1e-9);
        }
        assert!(r < 1e-9);
        let segs = fit.segments();
        assert_eq!(segs.len(), 4);
        // Continuous: each segment's line meets the next at the seam.
        for w in segs.windows(2) {
            let seam = w[0].1;
            assert!((w[0].2 * seam + w[0].3 - (w[1].2 * seam + w[1].3)).abs() < 1e-12);
        }
        // Segment 4 of the truth: alpha -0.007, K 1.7.
        assert!((segs[3].2 + 0.007).abs() < 1e-9 && (segs[3].3 - 1.7).abs() < 1e-9);
    }

    /// Weights decide which points the line follows: zero weight on a
    /// block of outliers recovers the line through the rest exactly.
    #[test]
    fn weighted_fit_follows_the_weighted_points() {
        let xs: Vec<f64> = (0..=1000).map(|i| f64::from(i) / 10.0).collect();
        let line = |x: f64| 1.5 - 0.005 * x;
        let ys: Vec<f64> = xs
            .iter()
            .map(|&x| if x < 5.0 { line(x) + 0.5 } else { line(x) })
            .collect();
        let w: Vec<f64> = xs
            .iter()
            .map(|&x| if x < 5.0 { 0.0 } else { 1.0 })
            .collect();
        let (fit, _, tied) =
            fit_piecewise_linear_nonincreasing(&xs, &ys, Some(&w), 0.0, 100.0, &[10.0, 50.0])
                .unwrap();
        for (k, v) in fit.knots.iter().zip(&fit.values) {
            assert!((v - line(*k)).abs() < 1e-9, "{k}: {v}");
        }
        assert!(tied.is_empty());
        let (plain, _, _) =
            fit_piecewise_linear_nonincreasing(&xs, &ys, None, 0.0, 100.0, &[10.0, 50.0]).unwrap();
        assert!(plain.values[0] > line(0.0) + 0.1, "{:?}", plain.values);
    }

    #[test]
    fn piecewise_linear_is_the_least_squares_line_on_a_curve() {
        // One segment over a parabola: the LS line of x² on [0, 1] is
        // x - 1/6.
        let xs: Vec<f64> = (0..=10_000).map(|i| f64::from(i) / 10_000.0).collect();
        let ys: Vec<f64> = xs.iter().map(|x| x * x).collect();
        let (fit, _) = fit_piecewise_linear(&xs, &ys, 0.0, 1.0, &[]).unwrap();
        assert!((fit.values[0] + 1.0 / 6.0).abs() < 1e-3, "{:?}", fit.values);
        assert!((fit.values[1] - 5.0 / 6.0).abs() < 1e-3, "{:?}", fit.values);
    }

    /// A curve with a sharp knee near 0: the free fit rises between knots,
    /// the constrained one does not, and is the free fit when that already
    /// falls.
    #[test]
    fn nonincreasing_fit_ties_rising_knots() {
        let xs: Vec<f64> = (0..=1000).map(|i| f64::from(i) / 10.0).collect();
        let knee = |x: f64| 1.3 - 0.002 * x + 0.8 * (-x / 0.7).exp();
        let ys: Vec<f64> = xs.iter().map(|&x| knee(x)).collect();
        let interior = [5.0, 10.0, 50.0, 90.0];
        let (free, free_rms) = fit_piecewise_linear(&xs, &ys, 0.0, 100.0, &interior).unwrap();
        assert!(
            free.values.windows(2).any(|w| w[1] > w[0]),
            "the fixture should make the free fit rise: {:?}",
            free.values
        );
        let (mono, rms, tied) =
            fit_piecewise_linear_nonincreasing(&xs, &ys, None, 0.0, 100.0, &interior).unwrap();
        assert!(
            mono.values.windows(2).all(|w| w[1] <= w[0]),
            "{:?}",
            mono.values
        );
        assert!(rms >= free_rms && rms < 0.05, "{rms} vs {free_rms}");
        assert!(!tied.is_empty());
        // Already falling: identical to the free fit, nothing tied.
        let line: Vec<f64> = xs.iter().map(|x| 2.0 - 0.01 * x).collect();
        let (a, _) = fit_piecewise_linear(&xs, &line, 0.0, 100.0, &[10.0, 50.0]).unwrap();
        let (b, _, t) =
            fit_piecewise_linear_nonincreasing(&xs, &line, None, 0.0, 100.0, &[10.0, 50.0])
                .unwrap();
        assert_eq!(a, b);
        assert!(t.is_empty());
    }

    #[test]
    fn isotonic_pools_violators() {
        assert_eq!(
            isotonic_increasing(&[1.0, 3.0, 2.0, 4.0], &[1.0; 4]),
            vec![1.0, 2.5, 2.5, 4.0]
        );
        assert_eq!(
            isotonic_increasing(&[3.0, 2.0, 1.0], &[1.0; 3]),
            vec![2.0, 2.0, 2.0]
        );
        let w = isotonic_increasing(&[1.0, 0.0], &[3.0, 1.0]);
        assert!((w[0] - 0.75).abs() < 1e-12 && w[0] == w[1]);
        let already = [1.0, 1.0, 2.0, 5.0];
        assert_eq!(isotonic_increasing(&already, &[1.0; 4]), already.to_vec());
    }
}
