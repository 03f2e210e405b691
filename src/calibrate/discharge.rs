//! `calibrate discharge`: from a constant-throttle discharge log to the
//! pack's thrust curve and kb(SOC) (the paper's bench test). Current is
//! integrated to SOC (eqs. 16–17), thrust is fitted against SOC with a
//! least-squares cubic B-spline (Table 1's form), normalised to the full
//! pack and inverted to the thrust bonus kb(SOC) = T_full / T(SOC), and
//! kb is replaced by a continuous piecewise-linear function (Table 2's
//! form, without the paper's gaps at the seams).
//!
//! T_full is by default the thrust measured in the first seconds under load
//! on the full pack, the state a controller is tuned in (kb = 1 there).
//! Table 1's spline cannot follow the fast fall of the first minute (the
//! short RC pair charging, a fraction of a percent of SOC), so its value at
//! 100 % sits below that (0.3 % on the simulated MaxAmps pack); normalising
//! by it (`Normalise::Spline`, the paper's literal recipe) leaves kb that
//! much low at every SOC.

use super::CalibrateError;
use super::capacity::{PackEnd, charge_drawn_c, pack_end, soc_pct};
use super::fit::{self, FitError, PiecewiseLinear, SplineFit};
use super::log::{LogError, Samples};

/// Settings of a discharge calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct DischargeOptions {
    /// SOC when the log starts, %.
    pub start_soc_pct: f64,
    /// Qc given by the user, C; without it the log's own (when it reaches
    /// the end of the pack), else `rated_c`.
    pub capacity_c: Option<f64>,
    /// The base profile's rated capacity (packs in parallel included), C.
    pub rated_c: f64,
    /// The end of the pack: loaded voltage below this, V.
    pub cutoff_v: f64,
    /// Rows with more current than this are the discharge, A.
    pub min_current_a: f64,
    /// Rows this soon after the load comes on are skipped (motor spin-up).
    pub settle_s: f64,
    /// Interior knots of the thrust spline, % (Table 1: 10 and 90).
    pub spline_knots: Vec<f64>,
    /// Interior knots of the piecewise-linear kb, % (Table 2: 10, 50, 90).
    pub kb_knots: Vec<f64>,
    /// What kb = 1 means.
    pub normalise: Normalise,
}

/// The thrust kb normalises to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Normalise {
    /// The mean thrust over the first [`FULL_WINDOW_S`] under load (or the
    /// first [`FULL_WINDOW_SOC_PCT`] of SOC, if sooner), when the log starts
    /// on a full pack (else as `Spline`).
    Start,
    /// The spline's value at 100 % SOC.
    Spline,
}

/// Flights end here (in the paper, because the current sensor's ±5 %
/// leaves no margin below), so fit figures are also given from here up.
pub const FLOWN_FROM_PCT: f64 = 10.0;

/// How long the full pack's thrust is averaged for [`Normalise::Start`], s.
pub const FULL_WINDOW_S: f64 = 5.0;

/// The most SOC the full pack's thrust is averaged over, %: a small pack
/// at a high C rate drains percents in [`FULL_WINDOW_S`], and its thrust
/// falls with them.
pub const FULL_WINDOW_SOC_PCT: f64 = 0.25;

impl DischargeOptions {
    /// The paper's fit on a pack of `rated_c` coulombs with `cutoff_v`.
    pub fn paper(rated_c: f64, cutoff_v: f64) -> Self {
        Self {
            start_soc_pct: 100.0,
            capacity_c: None,
            rated_c,
            cutoff_v,
            min_current_a: 1.0,
            settle_s: 1.0,
            spline_knots: vec![10.0, 90.0],
            kb_knots: vec![10.0, 50.0, 90.0],
            normalise: Normalise::Start,
        }
    }
}

/// Where the capacity used for SOC came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CapacitySource {
    /// `--capacity-mah`.
    Given,
    /// The charge drawn until the log reached the end of the pack.
    Measured,
    /// The base profile's rated capacity (the log stops before the end).
    Rated,
}

/// Largest fall of the fitted thrust towards higher SOC that is smoothed
/// over (as a fraction of the full-pack thrust) rather than refused.
pub const DIP_TOLERANCE: f64 = 0.01;

/// Steps of the SOC grid kb is evaluated and fitted on (0.1 %).
const GRID: usize = 1000;

/// A fitted discharge.
#[derive(Debug, Clone, PartialEq)]
pub struct DischargeFit {
    pub capacity_c: f64,
    pub capacity_source: CapacitySource,
    /// Where the log reached the end of the pack, if it did.
    pub end: Option<PackEnd>,
    /// Rows fitted.
    pub used: usize,
    /// Loaded rows left out because their SOC is outside 0–100 %.
    pub outside: usize,
    /// SOC span of the fitted rows, %.
    pub soc_range: (f64, f64),
    /// Thrust against SOC and its RMS residual, g.
    pub thrust: SplineFit,
    /// Thrust of the full pack, g: the normalisation (kb = 1).
    pub thrust_full_g: f64,
    /// How `thrust_full_g` was had (`Start` falls back to `Spline` on a log
    /// that does not start full).
    pub normalised: Normalise,
    /// The spline at 100 % SOC, g.
    pub spline_full_g: f64,
    /// Largest dip of the spline smoothed over, g (0 when monotone).
    pub dip_g: f64,
    /// Median commanded throttle of the fitted rows, when logged.
    pub throttle: Option<f64>,
    /// kb = T_full / T(SOC) from the spline, on a 0.1 % grid.
    pub kb_curve: Vec<(f64, f64)>,
    /// The piecewise-linear kb.
    pub kb: PiecewiseLinear,
    /// RMS of the piecewise-linear kb against the curve.
    pub kb_rms: f64,
    /// Knots whose kb the monotone constraint tied to a neighbour's (a
    /// knee too sharp for the knots; empty normally).
    pub kb_tied: Vec<f64>,
    /// RMS over SOC of the thrust the linear kb would hold, against the
    /// full-pack thrust, % (T·kb_pwl / T_full − 1).
    pub compensated_rms_pct: f64,
    /// The same over the SOC a flight uses, [`FLOWN_FROM_PCT`] to 100 %.
    pub compensated_flown_rms_pct: f64,
    /// The fitted rows (SOC %, thrust g), thinned to at most a few
    /// thousand, for plots.
    pub points: Vec<(f64, f64)>,
}

/// Fits a discharge log. `s` must carry `thrust_g`.
pub fn fit_discharge(s: &Samples, opts: &DischargeOptions) -> Result<DischargeFit, CalibrateError> {
    let path = s.path.clone();
    let too_few = |what: String| LogError::TooFewPoints {
        path: path.clone(),
        what,
    };
    let Some(thrust) = s.thrust_g.as_deref() else {
        return Err(LogError::MissingColumn {
            path,
            column: super::log::THRUST.into(),
            found: String::new(),
        }
        .into());
    };
    let q = charge_drawn_c(s);
    let end = pack_end(s, &q, opts.cutoff_v, opts.min_current_a);
    let (capacity_c, capacity_source) = match (opts.capacity_c, end) {
        (Some(c), _) => (c, CapacitySource::Given),
        (None, Some(e)) if e.charge_c > 0.0 => (
            e.charge_c * 100.0 / opts.start_soc_pct,
            CapacitySource::Measured,
        ),
        _ => (opts.rated_c, CapacitySource::Rated),
    };
    let soc = soc_pct(&q, opts.start_soc_pct, capacity_c);
    let stop = end.map_or(s.len(), |e| e.index);

    // Loaded rows, past the spin-up, before the end of the pack.
    let mut onset = f64::NEG_INFINITY;
    let mut was_loaded = false;
    let mut rows = Vec::new();
    let mut outside = 0;
    for i in 0..stop {
        let loaded = s.current_a[i] > opts.min_current_a;
        if loaded && !was_loaded {
            onset = s.time_s[i];
        }
        was_loaded = loaded;
        if !loaded || s.time_s[i] - onset < opts.settle_s || thrust[i] <= 0.0 {
            continue;
        }
        if !(0.0..=100.0).contains(&soc[i]) {
            outside += 1;
            continue;
        }
        rows.push(i);
    }
    if rows.len() < 10 {
        return Err(too_few(format!(
            "{} loaded rows in lines {}–{} (current_a above {} A with positive thrust_g, SOC \
             0–100 %); a discharge fit needs a whole constant-throttle discharge",
            rows.len(),
            s.lines[0],
            s.lines[s.len() - 1],
            opts.min_current_a
        ))
        .into());
    }
    let throttle = match &s.throttle {
        Some(th) => {
            let (lo, hi) = rows.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &i| {
                (lo.min(th[i]), hi.max(th[i]))
            });
            if hi - lo > 0.02 {
                let at = |v: f64| {
                    rows.iter()
                        .find(|&&i| th[i] == v)
                        .map_or(0, |&i| s.lines[i])
                };
                return Err(LogError::Unusable {
                    path: s.path.clone(),
                    what: format!(
                        "not a constant-throttle discharge: thrust_command varies from {lo} \
                         (line {}) to {hi} (line {}) while the pack is loaded",
                        at(lo),
                        at(hi)
                    ),
                }
                .into());
            }
            let mut v: Vec<f64> = rows.iter().map(|&i| th[i]).collect();
            v.sort_by(f64::total_cmp);
            Some(v[v.len() / 2])
        }
        None => None,
    };
    let xs: Vec<f64> = rows.iter().map(|&i| soc[i]).collect();
    let ys: Vec<f64> = rows.iter().map(|&i| thrust[i]).collect();
    let soc_range = xs
        .iter()
        .fold((f64::MAX, f64::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x)));
    let fit_err = |e: FitError| -> CalibrateError {
        match e {
            FitError::SparseSpan { .. } => too_few(format!(
                "{e} of SOC (the fitted rows, lines {}–{}, span SOC {:.1} to {:.1} %, with \
                 capacity {:.0} mAh {}); the log must cover the whole discharge",
                s.lines[rows[0]],
                s.lines[rows[rows.len() - 1]],
                soc_range.0,
                soc_range.1,
                capacity_c / 3.6,
                match capacity_source {
                    CapacitySource::Given => "from --capacity-mah",
                    CapacitySource::Measured => "measured",
                    CapacitySource::Rated => "rated",
                }
            ))
            .into(),
            FitError::Singular => too_few(format!("{e}")).into(),
            FitError::BadKnots { .. } => CalibrateError::Usage(format!("knots: {e}")),
        }
    };
    let spline =
        fit::fit_cubic_bspline(&xs, &ys, 0.0, 100.0, &opts.spline_knots).map_err(fit_err)?;

    // Invert: the spline must fall with SOC. Dips up to DIP_TOLERANCE of
    // the full thrust are smoothed by the running maximum from 0 % up.
    let grid: Vec<f64> = (0..=GRID).map(|k| 100.0 * k as f64 / GRID as f64).collect();
    let raw: Vec<f64> = grid.iter().map(|&x| spline.spline.eval(x)).collect();
    let full = raw.iter().copied().fold(f64::MIN, f64::max);
    let line_near = |soc_pct: f64| {
        rows.iter()
            .min_by(|&&a, &&b| {
                (soc[a] - soc_pct)
                    .abs()
                    .total_cmp(&(soc[b] - soc_pct).abs())
            })
            .map_or(0, |&i| s.lines[i])
    };
    if let Some(k) = raw.iter().position(|&t| t <= 0.0) {
        return Err(CalibrateError::NotInvertible {
            path: s.path.clone(),
            detail: format!(
                "the thrust_g fit is {:.1} g at {:.1} % SOC (near line {}): kb = T(100 %)/T(SOC) \
                 needs positive thrust",
                raw[k],
                grid[k],
                line_near(grid[k])
            ),
        });
    }
    let mut mono = raw.clone();
    let mut dip_g = 0.0f64;
    let mut peak_at = 0;
    let mut worst = (0usize, 0usize);
    for k in 1..mono.len() {
        if mono[k] < mono[k - 1] {
            let dip = mono[k - 1] - raw[k];
            if dip > dip_g {
                dip_g = dip;
                worst = (peak_at, k);
            }
            mono[k] = mono[k - 1];
        } else {
            peak_at = k;
        }
    }
    if dip_g > DIP_TOLERANCE * full {
        let (a, b) = worst;
        return Err(CalibrateError::NotInvertible {
            path: s.path.clone(),
            detail: format!(
                "the thrust_g fit is not monotone in SOC: {:.1} g at {:.1} % (near line {}) \
                 but {:.1} g at {:.1} % (near line {}), a fall of {:.1} g ({:.1} % of the \
                 full-pack {:.1} g, more than {} %); kb(SOC) would not fall as SOC rises. \
                 Is the log a constant-throttle discharge?",
                raw[a],
                grid[a],
                line_near(grid[a]),
                raw[b],
                grid[b],
                line_near(grid[b]),
                dip_g,
                100.0 * dip_g / full,
                full,
                DIP_TOLERANCE * 100.0
            ),
        });
    }
    let spline_full_g = mono[GRID];
    let start_window: Vec<f64> = rows
        .iter()
        .take_while(|&&i| {
            s.time_s[i] - s.time_s[rows[0]] <= FULL_WINDOW_S
                && soc[rows[0]] - soc[i] <= FULL_WINDOW_SOC_PCT
        })
        .map(|&i| thrust[i])
        .collect();
    let (thrust_full_g, normalised) =
        if opts.normalise == Normalise::Start && opts.start_soc_pct >= 99.9 {
            let mean = start_window.iter().sum::<f64>() / start_window.len() as f64;
            (mean, Normalise::Start)
        } else {
            (spline_full_g, Normalise::Spline)
        };
    let kb_curve: Vec<(f64, f64)> = grid
        .iter()
        .zip(&mono)
        .map(|(&x, &t)| (x, thrust_full_g / t))
        .collect();
    let (kx, ky): (Vec<f64>, Vec<f64>) = kb_curve.iter().copied().unzip();
    // What a wrong kb costs is the thrust it gets wrong, T·kb_pwl/T_full − 1
    // = kb_pwl/kb − 1: least squares in that relative error weighs each
    // point by 1/kb², so the steep knee below 10 % (kb up to 2) pulls the
    // flown segments less than a plain fit lets it.
    let weights: Vec<f64> = ky.iter().map(|k| 1.0 / (k * k)).collect();
    let (kb, kb_rms, kb_tied) = fit::fit_piecewise_linear_nonincreasing(
        &kx,
        &ky,
        Some(&weights),
        0.0,
        100.0,
        &opts.kb_knots,
    )
    .map_err(fit_err)?;
    let held = |from: f64| {
        fit::rms(
            grid.iter()
                .zip(&mono)
                .filter(|(x, _)| **x >= from)
                .map(|(&x, &t)| 100.0 * (t * kb.eval(x) / thrust_full_g - 1.0)),
        )
    };
    let compensated_rms_pct = held(0.0);
    let compensated_flown_rms_pct = held(FLOWN_FROM_PCT);
    let stride = (xs.len() / 3000).max(1);
    let points = xs
        .iter()
        .zip(&ys)
        .step_by(stride)
        .map(|(&x, &y)| (x, y))
        .collect();
    Ok(DischargeFit {
        capacity_c,
        capacity_source,
        end,
        used: rows.len(),
        outside,
        soc_range,
        thrust: spline,
        thrust_full_g,
        normalised,
        spline_full_g,
        dip_g,
        throttle,
        kb_curve,
        kb,
        kb_rms,
        kb_tied,
        compensated_rms_pct,
        compensated_flown_rms_pct,
        points,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic bench log: constant `amps` from t = 5 s, thrust
    /// `thrust(soc)` with SOC falling from 100 %, a pack of `capacity_c`
    /// whose voltage crosses 12 V at 0 %.
    fn log(capacity_c: f64, amps: f64, thrust: impl Fn(f64) -> f64) -> Samples {
        let dt = 1.0;
        let run = capacity_c / amps;
        let n = (run / dt) as usize + 40;
        let mut s = Samples {
            path: "bench.csv".into(),
            time_s: vec![],
            current_a: vec![],
            voltage_v: vec![],
            thrust_g: Some(vec![]),
            throttle: Some(vec![]),
            lines: vec![],
        };
        for k in 0..n {
            let t = k as f64 * dt;
            let on = t >= 5.0;
            let soc = 100.0 - 100.0 * (amps * (t - 5.0).max(0.0)) / capacity_c;
            s.time_s.push(t);
            s.current_a.push(if on { amps } else { 0.0 });
            s.voltage_v
                .push(12.0 + 4.8 * soc / 100.0 + if on { 0.0 } else { 0.2 });
            s.thrust_g
                .as_mut()
                .unwrap()
                .push(if on { thrust(soc) } else { 0.0 });
            s.throttle
                .as_mut()
                .unwrap()
                .push(if on { 0.55 } else { 0.0 });
            s.lines.push(k as u64 + 2);
        }
        s
    }

    fn table1_maxamps() -> crate::battery::thrust_curve::CubicBSpline {
        crate::battery::thrust_curve::CubicBSpline::new(
            crate::battery::thrust_curve::TABLE1_KNOTS.to_vec(),
            vec![615.45, 791.79, 819.87, 836.18, 955.19, 1006.53],
        )
        .unwrap()
    }

    /// Sampling Table 1's MaxAmps curve gives Table 1's coefficients back,
    /// and a kb close to Table 2's MaxAmps segments.
    #[test]
    fn recovers_table_1_and_approximates_table_2() {
        let truth = table1_maxamps();
        let s = log(39_600.0, 10.0, |soc| truth.eval(soc));
        let opts = DischargeOptions::paper(39_600.0, 12.0);
        let f = fit_discharge(&s, &opts).unwrap();
        assert_eq!(f.capacity_source, CapacitySource::Measured);
        assert!((f.capacity_c - 39_600.0).abs() < 40.0, "{}", f.capacity_c);
        for (got, want) in f
            .thrust
            .spline
            .coefficients()
            .iter()
            .zip(truth.coefficients())
        {
            assert!((got - want).abs() < 2.0, "{got} vs {want}");
        }
        assert!(f.thrust.rms < 1.0, "{}", f.thrust.rms);
        assert_eq!(f.throttle, Some(0.55));
        // The inversion is T(100 %)/T(SOC) of the curve itself.
        for &(x, kb) in f.kb_curve.iter().step_by(50) {
            let want = truth.eval(100.0) / truth.eval(x);
            assert!((kb / want - 1.0).abs() < 5e-3, "{x} %: {kb} vs {want}");
        }
        // Close to Table 2's MaxAmps segments where the paper's own lines
        // agree with its Table 1 (kb(100) 1.0, kb(50) 1.187, kb(10) 1.248;
        // Table 1 itself inverts to 1.2025 at 50 % and 1.635 at 0 %).
        assert!((f.kb.eval(100.0) - 1.0).abs() < 0.015, "{:?}", f.kb);
        assert!((f.kb.eval(50.0) - 1.187).abs() < 0.03, "{:?}", f.kb);
        assert!((f.kb.eval(10.0) - 1.248).abs() < 0.03, "{:?}", f.kb);
        assert!(f.kb_rms < 0.02 && f.compensated_rms_pct < 1.5, "{f:?}");
        assert_eq!(f.dip_g, 0.0);
    }

    #[test]
    fn capacity_from_flag_or_rated() {
        let s = log(18_000.0, 10.0, |soc| 600.0 + 4.0 * soc);
        let mut opts = DischargeOptions::paper(18_000.0, 11.0);
        // The log never drops below 11 V: the rated capacity.
        let f = fit_discharge(&s, &opts).unwrap();
        assert_eq!(f.capacity_source, CapacitySource::Rated);
        assert!(f.end.is_none());
        opts.capacity_c = Some(18_500.0);
        let f = fit_discharge(&s, &opts).unwrap();
        assert_eq!(f.capacity_source, CapacitySource::Given);
        // Linear thrust: kb = 1000 / (600 + 4 SOC).
        assert!(
            (f.kb_curve[500].1 - 1000.0 / 800.0).abs() < 0.01,
            "{:?}",
            f.kb_curve[500]
        );
    }

    #[test]
    fn refuses_a_curve_that_cannot_be_inverted() {
        // Thrust that peaks at 50 % and falls towards the full pack.
        let s = log(18_000.0, 10.0, |soc| 1000.0 - 0.2 * (soc - 50.0).powi(2));
        let e = fit_discharge(&s, &DischargeOptions::paper(18_000.0, 12.0)).unwrap_err();
        assert!(matches!(e, CalibrateError::NotInvertible { .. }), "{e}");
        let msg = e.to_string();
        assert!(
            msg.contains("not monotone") && msg.contains("near line"),
            "{msg}"
        );
        // A log that stops at 60 %: too few points below.
        let mut short = log(18_000.0, 10.0, |soc| 600.0 + 4.0 * soc);
        let keep = 800;
        for v in [
            &mut short.time_s,
            &mut short.current_a,
            &mut short.voltage_v,
            short.thrust_g.as_mut().unwrap(),
            short.throttle.as_mut().unwrap(),
        ] {
            v.truncate(keep);
        }
        short.lines.truncate(keep);
        let e = fit_discharge(&short, &DischargeOptions::paper(18_000.0, 12.0)).unwrap_err();
        assert!(e.to_string().contains("too few points"), "{e}");
        // A varying throttle is no discharge test.
        let mut varying = log(18_000.0, 10.0, |soc| 600.0 + 4.0 * soc);
        let th = varying.throttle.as_mut().unwrap();
        th[300] = 0.7;
        let e = fit_discharge(&varying, &DischargeOptions::paper(18_000.0, 12.0)).unwrap_err();
        assert!(e.to_string().contains("line 302"), "{e}");
    }

    /// On a pack that drains 0.5 % a second, the full-pack thrust is
    /// averaged over 0.25 % of SOC, not 5 s (2.5 %, 10 g lower here).
    #[test]
    fn the_full_pack_window_is_short_on_a_fast_pack() {
        let s = log(1_980.0, 10.0, |soc| 600.0 + 4.0 * soc);
        let f = fit_discharge(&s, &DischargeOptions::paper(1_980.0, 12.0)).unwrap();
        assert_eq!(f.normalised, Normalise::Start);
        // The first row past the spin-up is at 99.5 %: 998 g.
        assert!((f.thrust_full_g - 998.0).abs() < 1.0, "{}", f.thrust_full_g);
        assert!((f.kb.eval(99.5) - 1.0).abs() < 0.01, "{:?}", f.kb);
    }

    /// A slight wiggle (under 1 % of full thrust) is smoothed, not refused.
    #[test]
    fn tolerates_small_dips() {
        let s = log(18_000.0, 10.0, |soc| {
            600.0 + 4.0 * soc
                - if (70.0..80.0).contains(&soc) {
                    5.0
                } else {
                    0.0
                }
        });
        let f = fit_discharge(&s, &DischargeOptions::paper(18_000.0, 12.0)).unwrap();
        assert!(f.dip_g <= DIP_TOLERANCE * f.thrust_full_g);
        assert!(f.kb_curve.windows(2).all(|w| w[1].1 <= w[0].1));
        assert!(
            (f.kb.eval(50.0) - 1000.0 / 800.0).abs() < 0.02,
            "{:?}",
            f.kb
        );
    }
}
