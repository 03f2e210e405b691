//! A profile's `[temperature]` table from cycler tests at several
//! temperatures: at each, a C/20 discharge (the capacity) and a 1C
//! capacity discharge (the resistance of its first row, 10 s into the step
//! from rest, against the reference temperature's: every resistance of the
//! circuit is scaled by it). The steady-state 1C resistance is reported
//! but not used: it grows less in the cold (×4.5 at −17 °C against ×6.9
//! for the first row at −20 °C on the LG 18650HG2), and a drive cycle's
//! sag is mostly the fast part. Not fitted: the time constants (a row
//! every 10 s does not resolve them) and the OCV: the cold C/20 branches'
//! mean sits 20–60 mV above the 25 °C one at the same SOC, but that is
//! the cold cell's overpotential, not its rested voltage (used as an OCV
//! shift it made the filter several points worse). Pure: the caller reads
//! the logs.

use crate::battery::table::{MonotoneCubic, Table};
use crate::battery::temperature::{TemperaturePoint, TemperatureSpec};

use super::CalibrateError;
use super::cell::near;
use super::cycler::CyclerLog;
use super::pseudo_ocv::{PseudoOcvFit, fit_cycler_pseudo_ocv};

/// The tests at one temperature.
#[derive(Debug, Clone)]
pub struct TemperatureTests {
    /// The chamber's temperature, °C.
    pub t_c: f64,
    pub c20: CyclerLog,
    pub capacity_1c: CyclerLog,
    /// The files, for the table's `source`.
    pub names: Vec<String>,
}

/// What was measured at one temperature, for the report.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    pub t_c: f64,
    /// Mean cell temperature over the C/20 discharge and over the 1C
    /// discharge's resistance window, °C.
    pub c20_cell_c: f64,
    pub one_c_cell_c: f64,
    pub capacity_ah: f64,
    /// Steady-state resistance against the reference's at the same SOC
    /// (median over the SOC both 1C tests reach).
    pub resistance_ratio: f64,
    /// Resistance of the 1C step's first row against the reference's, and
    /// the cell temperature at it.
    pub step_ratio: f64,
    pub step_cell_c: f64,
}

/// The fitted table and what went into it.
#[derive(Debug, Clone)]
pub struct TemperatureFit {
    pub spec: TemperatureSpec,
    pub measured: Vec<Measured>,
}

/// Mean of the cell temperature over rows `first..=last` (the chamber's
/// when the export has none).
fn mean_temperature(log: &CyclerLog, first: usize, last: usize, fallback: f64) -> f64 {
    match &log.temperature_c {
        Some(t) if last < t.len() && first <= last => {
            t[first..=last].iter().sum::<f64>() / (last - first + 1) as f64
        }
        _ => fallback,
    }
}

/// `(soc_pct, ohm)` of a constant-current discharge: (OCV − V) / I per row
/// after the first five minutes (the RC pairs charging), SOC counted over
/// `capacity_ah`; with the mean cell temperature over those rows.
fn steady_resistance(
    log: &CyclerLog,
    ocv: &MonotoneCubic,
    capacity_ah: f64,
    chamber_c: f64,
) -> (Vec<(f64, f64)>, f64) {
    let Some((first, last)) = log.main_discharge() else {
        return (Vec::new(), chamber_c);
    };
    let s = &log.samples;
    let t0 = s.time_s[first];
    let mut q = 0.0;
    let mut out = Vec::new();
    let mut rows = Vec::new();
    for i in first..=last {
        if i > first {
            q += 0.5 * (s.current_a[i] + s.current_a[i - 1]) * (s.time_s[i] - s.time_s[i - 1])
                / 3600.0;
        }
        let amps = s.current_a[i];
        if s.time_s[i] - t0 < 300.0 || amps < 0.5 {
            continue;
        }
        let soc = 100.0 * (1.0 - q / capacity_ah);
        let r = (ocv.eval(soc) - s.voltage_v[i]) / amps;
        if r.is_finite() && r > 0.0 {
            out.push((soc, r));
            rows.push(i);
        }
    }
    let cell = match (rows.first(), rows.last()) {
        (Some(&a), Some(&b)) => mean_temperature(log, a, b, chamber_c),
        _ => chamber_c,
    };
    (out, cell)
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// The 1C step's resistance at its first row: the voltage drop from the
/// row before over the current, with the cell temperature there and the
/// time into the step, s.
fn step_resistance(log: &CyclerLog, chamber_c: f64) -> Option<(f64, f64, f64)> {
    let (first, _) = log.main_discharge()?;
    let s = &log.samples;
    let before = first.checked_sub(1)?;
    let r = (s.voltage_v[before] - s.voltage_v[first]) / s.current_a[first];
    let cell = mean_temperature(log, first, first, chamber_c);
    let dt = log.step_time_s[first].max(1.0);
    (r.is_finite() && r > 0.0).then_some((r, cell, dt))
}

/// The pseudo-OCV and capacity of one set of tests.
fn c20(tests: &TemperatureTests) -> Result<(PseudoOcvFit, f64), CalibrateError> {
    let ocv = fit_cycler_pseudo_ocv(&tests.c20)?;
    let cap = ocv.discharge.charge_c / 3600.0;
    Ok((ocv, cap))
}

fn cubic(points: &[[f64; 2]]) -> Option<MonotoneCubic> {
    Table::new(points, crate::battery::table::Monotonicity::Increasing)
        .ok()
        .map(|t| MonotoneCubic::new(&t))
}

/// Log-linear interpolation of `(t_c, ln y)` points (sorted), clamped.
fn log_interp(pts: &[(f64, f64)], t: f64) -> f64 {
    let n = pts.len();
    let k = pts.partition_point(|p| p.0 <= t);
    let y = if k == 0 {
        pts[0].1
    } else if k >= n {
        pts[n - 1].1
    } else {
        let (a, b) = (pts[k - 1], pts[k]);
        a.1 + (t - a.0) / (b.0 - a.0) * (b.1 - a.1)
    };
    y.exp()
}

/// Fits the `[temperature]` table of `others` against `reference` (the
/// temperature the profile's OCV, capacity and circuit were measured at).
/// Each point is at the mean cell temperature of its C/20 discharge; the
/// first-row resistance ratio, measured at the 1C test's own cell
/// temperature (the 10 °C set's 1C started at 3.6 °C), is interpolated in
/// its logarithm (Arrhenius) to it. The RC time constants take the same
/// factor: the processes behind them (charge transfer, diffusion) slow
/// down in the cold much as the resistances grow, and a cold cell
/// recovering at a warm one's pace would have its slow recovery in every
/// rest read as lost charge.
pub fn fit(
    reference: &TemperatureTests,
    others: &[TemperatureTests],
) -> Result<TemperatureFit, CalibrateError> {
    let (ref_ocv, ref_cap) = c20(reference)?;
    let ref_curve = cubic(&ref_ocv.points).ok_or_else(|| {
        CalibrateError::Usage("the reference C/20 table is not increasing".into())
    })?;
    let (ref_r, ref_r_c) =
        steady_resistance(&reference.capacity_1c, &ref_curve, ref_cap, reference.t_c);
    let no_step = |t: f64| CalibrateError::Usage(format!("the 1C test at {t} °C has no step"));
    let (ref_step, ref_step_c, _) = step_resistance(&reference.capacity_1c, reference.t_c)
        .ok_or_else(|| no_step(reference.t_c))?;
    let ref_c20_c = tests_c20_temperature(reference);
    let mut measured = vec![Measured {
        t_c: reference.t_c,
        c20_cell_c: ref_c20_c,
        one_c_cell_c: ref_r_c,
        capacity_ah: ref_cap,
        resistance_ratio: 1.0,
        step_ratio: 1.0,
        step_cell_c: ref_step_c,
    }];
    for tests in others {
        let (ocv, cap) = c20(tests)?;
        let curve = cubic(&ocv.points).ok_or_else(|| {
            CalibrateError::Usage(format!(
                "the C/20 table at {} °C is not increasing",
                tests.t_c
            ))
        })?;
        let (r, r_c) = steady_resistance(&tests.capacity_1c, &curve, cap, tests.t_c);
        let ratios: Vec<f64> = (20..=90)
            .step_by(5)
            .filter_map(|soc| {
                let soc = f64::from(soc);
                Some(near(&r, soc)? / near(&ref_r, soc)?)
            })
            .collect();
        let resistance_ratio = median(ratios).ok_or_else(|| {
            CalibrateError::Usage(format!(
                "the 1C tests at {} °C and {} °C share no SOC",
                tests.t_c, reference.t_c
            ))
        })?;
        let (step, step_c, _) =
            step_resistance(&tests.capacity_1c, tests.t_c).ok_or_else(|| no_step(tests.t_c))?;
        measured.push(Measured {
            t_c: tests.t_c,
            c20_cell_c: tests_c20_temperature(tests),
            one_c_cell_c: r_c,
            capacity_ah: cap,
            resistance_ratio,
            step_ratio: step / ref_step,
            step_cell_c: step_c,
        });
    }
    let sorted = |f: fn(&Measured) -> (f64, f64)| {
        let mut v: Vec<(f64, f64)> = measured.iter().map(f).collect();
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        v
    };
    let first_row = sorted(|m| (m.step_cell_c, m.step_ratio.ln()));
    let round = |x: f64, d: i32| (x * 10f64.powi(d)).round() / 10f64.powi(d);
    let reference_c = round(ref_c20_c, 1);
    let mut points: Vec<TemperaturePoint> = measured[1..]
        .iter()
        .map(|m| {
            let r = log_interp(&first_row, m.c20_cell_c) / log_interp(&first_row, ref_c20_c);
            TemperaturePoint {
                t_c: round(m.c20_cell_c, 1),
                capacity: round(m.capacity_ah / ref_cap, 4),
                resistance: round(r, 3),
                long_resistance: None,
                tau: round(r, 3),
                ocv_shift: None,
            }
        })
        .collect();
    points.sort_by(|a, b| a.t_c.total_cmp(&b.t_c));
    let files: Vec<String> = std::iter::once(reference)
        .chain(others)
        .flat_map(|t| t.names.iter().cloned())
        .collect();
    let spec = TemperatureSpec {
        source: Some(format!(
            "socpilot calibrate temperature: capacity from each C/20, every resistance scaled \
             by the 1C test's first-row resistance, against {} °C's ({}); time constants and \
             OCV not fitted",
            reference.t_c,
            files.join(", ")
        )),
        generic: false,
        reference_c,
        points,
    };
    spec.validate()
        .map_err(|e| CalibrateError::Usage(format!("the fitted temperature table: {e}")))?;
    Ok(TemperatureFit { spec, measured })
}

fn tests_c20_temperature(tests: &TemperatureTests) -> f64 {
    match tests.c20.main_discharge() {
        Some((a, b)) => mean_temperature(&tests.c20, a, b, tests.t_c),
        None => tests.t_c,
    }
}
