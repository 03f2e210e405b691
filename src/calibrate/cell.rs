//! A single cell's profile from its lab tests, with socpilot's own tools
//! only, and the real-data benchmark's inputs: the C/20 discharge and
//! charge give the OCV table (pseudo-OCV, the branches averaged) and the
//! capacity, the first half of a drive cycle the resistances and time
//! constants (`calibrate model`), and the 1C capacity discharge how the
//! steady-state resistance grows towards the empty end, where the first
//! half of the cycle does not go. The second half of the cycle is never
//! fitted on.

use std::path::{Path, PathBuf};

use crate::battery::profile::{ModelSpec, OcvSpec, Profile, ProfileSpec, Thresholds};
use crate::battery::table::MonotoneCubic;
use crate::bench::real_data::Recording;

use super::CalibrateError;
use super::cycler::{self, CyclerLog, Status};
use super::log::{self, Cells, LogError, Request};
use super::model::{self, ModelFit, Trace, VoltageError};
use super::pseudo_ocv::{PseudoOcvFit, fit_cycler_pseudo_ocv};

/// The files of the LG 18650HG2 set, relative to its directory.
pub const C20_FILE: &str = "549_C20DisCh.csv";
pub const CAPACITY_FILE: &str = "551_Cap_1C.csv";
pub const DRIVE_CYCLE_FILE: &str = "551_Mixed1.csv";

/// Reads a drive-cycle CSV (`time_s`, `voltage_v`, `current_a` positive
/// discharging, `soc_ref` as a fraction). Rows whose time does not advance
/// (the cycler repeats the last row) are dropped.
pub fn read_recording(path: &Path) -> Result<Recording, LogError> {
    let cols = log::read_path(
        path,
        &Request {
            required: &[log::TIME, log::VOLTAGE, log::CURRENT, "soc_ref"],
            optional: &["temp_c"],
            text: &[],
            cells: Cells::Finite,
        },
    )?;
    let temp = cols.get("temp_c").map(<[f64]>::to_vec);
    let get = |n: &str| cols.get(n).map(<[f64]>::to_vec).unwrap_or_default();
    let (t, v, i, s) = (
        get(log::TIME),
        get(log::VOLTAGE),
        get(log::CURRENT),
        get("soc_ref"),
    );
    let mut rec = Recording {
        name: path
            .file_stem()
            .map_or_else(String::new, |s| s.to_string_lossy().into_owned()),
        ..Recording::default()
    };
    for k in 0..t.len() {
        if rec.time_s.last().is_some_and(|&last| t[k] <= last) {
            continue;
        }
        rec.time_s.push(t[k]);
        rec.voltage_v.push(v[k]);
        rec.current_a.push(i[k]);
        rec.soc_ref_pct.push(s[k] * 100.0);
        if let Some(temp) = &temp {
            rec.temperature_c.push(temp[k]);
        }
    }
    if rec.time_s.len() < 2 {
        return Err(LogError::TooFewPoints {
            path: cols.path,
            what: "fewer than 2 rows with increasing time".into(),
        });
    }
    Ok(rec)
}

/// Reads `path`, which must be a cycler's export (not a socpilot CSV).
pub fn read_cycler(path: &Path) -> Result<CyclerLog, LogError> {
    match cycler::read_path(path)? {
        cycler::Log::Cycler(c) => Ok(c),
        cycler::Log::Csv(_) => Err(LogError::Unusable {
            path: path.display().to_string(),
            what: "no header row naming Prog Time, Status, Voltage, Current and Step: not a \
                   cycler export"
                .into(),
        }),
    }
}

/// The charge the C/20 discharge delivered, Ah: the cell's low-rate
/// capacity.
pub fn capacity_ah(ocv: &PseudoOcvFit) -> f64 {
    ocv.discharge.charge_c / 3600.0
}

/// What went into the cell's profile, for the report.
#[derive(Debug, Clone)]
pub struct CellProfile {
    pub profile: Profile,
    pub ocv: PseudoOcvFit,
    pub fit: ModelFit,
    /// The drive cycle's first half, which the fit saw.
    pub fitted_until_s: f64,
    /// Voltage error over the whole cycle of the profile without and with
    /// the fitted table.
    pub before: VoltageError,
    pub after: VoltageError,
}

/// A one-cell profile with only the C/20 table and capacity: the
/// circuit is still the published cell's (eqs. 1–5).
pub fn ocv_profile(ocv: &PseudoOcvFit, name: &str) -> Result<ProfileSpec, CalibrateError> {
    let base =
        Profile::builtin("zippy-5000-4s").map_err(|e| CalibrateError::Usage(e.to_string()))?;
    let capacity_mah = (capacity_ah(ocv) * 10_000.0).round() / 10.0;
    Ok(ProfileSpec {
        name: name.to_string(),
        description: Some(format!(
            "one cell from its C/20 discharge and charge (pseudo-OCV) and capacity ({capacity_mah} mAh)"
        )),
        cells_series: 1,
        packs_parallel: 1,
        capacity_mah,
        cell_v_min: 2.5,
        cell_v_max: 4.2,
        max_current_a: 20.0,
        thresholds: Thresholds {
            low_pct: 30.0,
            critical_pct: 15.0,
            emergency_pct: 10.0,
        },
        ocv: OcvSpec {
            points: ocv
                .points
                .iter()
                .map(|p| [p[0], (p[1] * 1e5).round() / 1e5])
                .collect(),
            hysteresis: None,
            hysteresis_switch_pct: 2.0,
            uncertainty_v_per_cell: None,
        },
        kb: base.spec.kb.clone(),
        model: ModelSpec {
            source: Some("the published cell's eqs. 1-5 until `calibrate model`".into()),
            cell_capacity_mah: capacity_mah,
            resistance_scale: 1.0,
            ocv_raise_v: 0.0,
            rc_table: None,
            ..base.spec.model.clone()
        },
        thrust_curve: None,
        actuator: None,
        temperature: None,
    })
}

/// Steady-state resistance against SOC from a constant-current discharge:
/// (OCV − V) / I at each row, SOC counted over `capacity_ah`.
fn steady_resistance(log: &CyclerLog, ocv: &MonotoneCubic, capacity_ah: f64) -> Vec<(f64, f64)> {
    let Some((first, last)) = log.longest(Status::Discharge) else {
        return Vec::new();
    };
    let Some(moved) = log.moved_ah(first, last) else {
        return Vec::new();
    };
    let s = &log.samples;
    let mut out: Vec<(f64, f64)> = (first..=last)
        .zip(&moved)
        .filter(|(i, _)| s.current_a[*i].abs() > 0.5)
        .map(|(i, q)| {
            let soc = 100.0 * (1.0 - q / capacity_ah);
            let amps = s.current_a[i].abs();
            (soc, (ocv.eval(soc) - s.voltage_v[i]) / amps)
        })
        // The first minutes are the RC pairs charging, not steady state.
        .skip(30)
        .filter(|(_, r)| r.is_finite() && *r > 0.0)
        .collect();
    out.sort_by(|a, b| a.0.total_cmp(&b.0));
    out
}

/// Mean of `pts` within ±2.5 % SOC of `soc` (None when there are none).
pub(super) fn near(pts: &[(f64, f64)], soc: f64) -> Option<f64> {
    let sel: Vec<f64> = pts
        .iter()
        .filter(|p| (p.0 - soc).abs() <= 2.5)
        .map(|p| p.1)
        .collect();
    (!sel.is_empty()).then(|| sel.iter().sum::<f64>() / sel.len() as f64)
}

/// Builds the LG 18650HG2 profile from `dir` (see the module doc).
pub fn build_profile(dir: &Path) -> Result<(CellProfile, Recording), CalibrateError> {
    let file = |name: &str| -> PathBuf { dir.join(name) };
    let c20 = read_cycler(&file(C20_FILE))?;
    let ocv = fit_cycler_pseudo_ocv(&c20)?;
    let cap = read_cycler(&file(CAPACITY_FILE))?;
    let rec = read_recording(&file(DRIVE_CYCLE_FILE))?;

    let base = ocv_profile(&ocv, "lg-hg2")?;
    let base_profile =
        Profile::from_spec(base.clone()).map_err(|error| CalibrateError::InvalidResult {
            path: file(C20_FILE).display().to_string(),
            error,
        })?;
    let curve = MonotoneCubic::new(&base_profile.ocv);
    let steady = steady_resistance(&cap, &curve, capacity_ah(&ocv));

    let half = rec.time_s[0] + 0.5 * rec.duration_s();
    let train = rec.window(f64::NEG_INFINITY, half);
    let soc_train = model::counted_soc(
        &train.time_s,
        &train.current_a,
        100.0,
        base_profile.charge_capacity_c(),
    );
    let trace = Trace {
        time_s: &train.time_s,
        voltage_v: &train.voltage_v,
        current_a: &train.current_a,
        soc_pct: &soc_train,
    };
    let fit = model::fit(&trace, &curve, 10.0);
    let extend = |soc: f64, from: f64| match (near(&steady, soc), near(&steady, from)) {
        (Some(a), Some(b)) if b > 0.0 => (a / b).clamp(0.5, 10.0),
        _ => 1.0,
    };
    let spec = model::with_rc_table(
        &base,
        &fit,
        &format!(
            "calibrate model on {DRIVE_CYCLE_FILE} before {half:.0} s; below it scaled by the \
             steady-state resistance of {CAPACITY_FILE}"
        ),
        &extend,
    )
    .ok_or_else(|| {
        CalibrateError::Log(LogError::Unusable {
            path: file(DRIVE_CYCLE_FILE).display().to_string(),
            what: "no SOC bin had enough samples to fit".into(),
        })
    })?;
    let invalid = |error| CalibrateError::InvalidResult {
        path: file(DRIVE_CYCLE_FILE).display().to_string(),
        error,
    };
    let fitted = Profile::from_spec(spec.clone()).map_err(invalid)?;
    let mut spec = spec;
    spec.ocv.hysteresis = Some(hysteresis(&ocv, &fitted));
    let profile = Profile::from_spec(spec).map_err(invalid)?;
    let soc_all = model::counted_soc(
        &rec.time_s,
        &rec.current_a,
        100.0,
        profile.charge_capacity_c(),
    );
    let whole = Trace {
        time_s: &rec.time_s,
        voltage_v: &rec.voltage_v,
        current_a: &rec.current_a,
        soc_pct: &soc_all,
    };
    let before = model::voltage_error(&base_profile, &whole);
    let after = model::voltage_error(&profile, &whole);
    Ok((
        CellProfile {
            profile,
            ocv,
            fit,
            fitted_until_s: half,
            before,
            after,
        },
        rec,
    ))
}

/// The real-data benchmark: the profile built from `dir`, and the drive
/// cycle replayed with the true current and with the issue's biased sensor.
#[derive(Debug, Clone)]
pub struct RealBenchmark {
    pub cell: CellProfile,
    pub cases: Vec<crate::bench::real_data::RealCase>,
}

/// Runs the real-data benchmark on the LG 18650HG2 files in `dir`.
pub fn run_benchmark(
    dir: &Path,
    cfg: &crate::battery::estimator::EstimatorConfig,
) -> Result<RealBenchmark, CalibrateError> {
    use crate::bench::real_data::{SensorBias, replay};
    let (cell, rec) = build_profile(dir)?;
    let cases = [SensorBias::NONE, SensorBias::ISSUE]
        .into_iter()
        .map(|b| replay(&cell.profile, cfg, &rec, b))
        .collect();
    Ok(RealBenchmark { cell, cases })
}

/// The benchmark's table with what the profile was built from.
pub fn render_benchmark(b: &RealBenchmark) -> String {
    let mut s = crate::bench::real_data::render_table(&b.cases);
    s.push_str(&format!(
        "profile: C/20 pseudo-OCV ({:.4} Ah), R/RC fitted on the cycle before {:.0} s; \
         cycle voltage error {:.1} mV RMS ({:.0} max) with the published cell's circuit, \
         {:.1} mV RMS ({:.0} max) fitted\n",
        capacity_ah(&b.cell.ocv),
        b.cell.fitted_until_s,
        b.cell.before.rms_v * 1000.0,
        b.cell.before.max_v * 1000.0,
        b.cell.after.rms_v * 1000.0,
        b.cell.after.max_v * 1000.0,
    ));
    s
}

/// The OCV hysteresis of the cell: half the gap between the C/20 branches
/// less the branches' own IR drop at their currents (the fitted
/// steady-state resistance), never negative.
pub fn hysteresis(ocv: &PseudoOcvFit, fitted: &Profile) -> Vec<[f64; 2]> {
    let model =
        crate::battery::model::PackModel::new(fitted, crate::battery::model::Mismatch::NONE);
    let charge_a = ocv.charge.as_ref().map_or(0.0, |c| c.mean_current_a);
    let i = 0.5 * (ocv.discharge.mean_current_a + charge_a);
    ocv.half_gap
        .iter()
        .map(|h| {
            let ir = i * model.elements(h[0] / 100.0).r_total();
            [h[0], ((h[1] - ir).max(0.0) * 1e5).round() / 1e5]
        })
        .collect()
}

/// The folder names of the cold set and their chamber temperatures.
pub const COLD_FOLDERS: [(&str, f64); 4] = [
    ("10degC", 10.0),
    ("0degC", 0.0),
    ("n10degC", -10.0),
    ("n20degC", -20.0),
];

/// The chamber temperature a folder's name says (`10degC`, `n10degC` for
/// −10 °C, `25degC`), or None.
pub fn folder_temperature(name: &str) -> Option<f64> {
    let n = name.strip_suffix("degC")?;
    let (sign, digits) = match n.strip_prefix('n') {
        Some(d) => (-1.0, d),
        None => (1.0, n),
    };
    digits.parse::<f64>().ok().map(|t| sign * t)
}

/// The one file in `dir` whose name ends with `suffix`.
pub fn find_file(dir: &Path, suffix: &str) -> Result<Option<PathBuf>, CalibrateError> {
    let entries = std::fs::read_dir(dir).map_err(|e| {
        CalibrateError::Log(LogError::Unusable {
            path: dir.display().to_string(),
            what: e.to_string(),
        })
    })?;
    let mut found: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().ends_with(suffix))
        })
        .collect();
    found.sort();
    Ok(found.into_iter().next())
}

/// The C/20 and 1C tests in `dir` (`*_C20DisCh.csv`, `*_Cap_1C.csv`) at
/// `t_c`.
pub fn read_temperature_tests(
    dir: &Path,
    t_c: f64,
) -> Result<super::temperature::TemperatureTests, CalibrateError> {
    let need = |suffix: &str| -> Result<PathBuf, CalibrateError> {
        find_file(dir, suffix)?.ok_or_else(|| {
            CalibrateError::Log(LogError::Unusable {
                path: dir.display().to_string(),
                what: format!("no *{suffix} file"),
            })
        })
    };
    let (c20, cap) = (need("_C20DisCh.csv")?, need("_Cap_1C.csv")?);
    let name = |p: &Path| {
        p.file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
    };
    Ok(super::temperature::TemperatureTests {
        t_c,
        names: vec![name(&c20), name(&cap)],
        c20: read_cycler(&c20)?,
        capacity_1c: read_cycler(&cap)?,
    })
}

/// A cycler test as a recording: from the first row to the end of the
/// rest after its main discharge, SOC counted against `capacity_ah` from
/// full, the cell's temperature per row.
pub fn cycler_recording(log: &CyclerLog, capacity_ah: f64, name: &str) -> Recording {
    let s = &log.samples;
    let end = log
        .main_discharge()
        .map(|(_, last)| {
            (last + 1..s.time_s.len())
                .take_while(|&i| s.current_a[i] < 0.05)
                .last()
                .unwrap_or(last)
        })
        .unwrap_or(s.time_s.len() - 1);
    let mut rec = Recording {
        name: name.to_string(),
        ..Recording::default()
    };
    let mut q = 0.0;
    for i in 0..=end {
        if i > 0 {
            q += 0.5 * (s.current_a[i] + s.current_a[i - 1]) * (s.time_s[i] - s.time_s[i - 1]);
        }
        rec.time_s.push(s.time_s[i]);
        rec.voltage_v.push(s.voltage_v[i]);
        rec.current_a.push(s.current_a[i]);
        rec.soc_ref_pct
            .push(100.0 * (1.0 - q / 3600.0 / capacity_ah));
        if let Some(t) = &log.temperature_c {
            rec.temperature_c.push(t[i]);
        }
    }
    rec
}

/// One temperature's rows of the benchmark.
#[derive(Debug, Clone)]
pub struct TemperatureRows {
    /// The chamber's temperature, °C.
    pub t_c: f64,
    /// What the fit saw of the recording replayed.
    pub fitted_on: String,
    /// Biased sensor with the temperature, true current with it, biased
    /// without it.
    pub cases: Vec<crate::bench::real_data::RealCase>,
}

/// The benchmark at every temperature of the data.
#[derive(Debug, Clone)]
pub struct TemperatureBenchmark {
    pub base: RealBenchmark,
    pub fit: super::temperature::TemperatureFit,
    pub profile: Profile,
    pub rows: Vec<TemperatureRows>,
}

/// Builds the 25 °C profile from `root/lg-hg2` as [`build_profile`] does,
/// adds the `[temperature]` table fitted on the C/20 and 1C tests of
/// `root/lg-hg2` and every folder of `root/lg-hg2-cold`, and replays every
/// drive cycle (held out: the fit never sees one) and, where a temperature
/// has none, its 1C test (which the fit saw).
pub fn run_temperature_benchmark(
    root: &Path,
    cfg: &crate::battery::estimator::EstimatorConfig,
) -> Result<TemperatureBenchmark, CalibrateError> {
    use crate::bench::real_data::{SensorBias, replay_with};
    let warm = root.join("lg-hg2");
    let base = run_benchmark(&warm, cfg)?;
    let reference = read_temperature_tests(&warm, 25.0)?;
    let cold = root.join("lg-hg2-cold");
    let mut others = Vec::new();
    let mut dirs = Vec::new();
    for (folder, t) in COLD_FOLDERS {
        let dir = cold.join(folder);
        if dir.is_dir() {
            others.push(read_temperature_tests(&dir, t)?);
            dirs.push((dir, t));
        }
    }
    let fit = super::temperature::fit(&reference, &others)?;
    let mut spec = base.cell.profile.spec.clone();
    spec.temperature = Some(fit.spec.clone());
    let profile = Profile::from_spec(spec).map_err(|error| CalibrateError::InvalidResult {
        path: cold.display().to_string(),
        error,
    })?;
    let mut rows = Vec::new();
    let mut replay_all = |rec: &Recording, t_c: f64, fitted_on: String| {
        let cases = [
            (SensorBias::ISSUE, true),
            (SensorBias::NONE, true),
            (SensorBias::ISSUE, false),
        ]
        .into_iter()
        .map(|(b, temp)| replay_with(&profile, cfg, rec, b, temp))
        .collect();
        rows.push(TemperatureRows {
            t_c,
            fitted_on,
            cases,
        });
    };
    let (_, rec25) = build_profile(&warm)?;
    replay_all(
        &rec25,
        25.0,
        format!("first half (before {:.0} s)", base.cell.fitted_until_s),
    );
    for ((dir, t), tests) in dirs.iter().zip(&others) {
        match find_file(dir, "_Mixed1.csv")? {
            Some(path) => replay_all(&read_recording(&path)?, *t, "no".into()),
            None => {
                let cap = fit
                    .measured
                    .iter()
                    .find(|m| m.t_c == *t)
                    .map_or(1.0, |m| m.capacity_ah);
                let name = tests.names[1].trim_end_matches(".csv").to_string();
                replay_all(
                    &cycler_recording(&tests.capacity_1c, cap, &name),
                    *t,
                    "yes (1C test)".into(),
                );
            }
        }
    }
    Ok(TemperatureBenchmark {
        base,
        fit,
        profile,
        rows,
    })
}

/// The per-temperature table.
pub fn render_temperature_benchmark(b: &TemperatureBenchmark) -> String {
    use crate::bench::accuracy::ErrorStats;
    let mut s = String::from(
        "\nSOC error at every temperature, percentage points (max / RMS), the profile with its \
         [temperature] table\n",
    );
    s.push_str(&format!(
        "{:>6} {:<14} {:<15} {:<16} {:<5} | {:>15} | {:>15} | {:>15} | {:>15} | {:>6} | target\n",
        "temp",
        "recording",
        "fitted on",
        "current sensor",
        "temp",
        "CC from 100 %",
        "PX4-style blend",
        "socpilot EKF",
        "EKF 2nd half",
        "in 2σ"
    ));
    let cell = |e: &ErrorStats| format!("{:>6.2} / {:<6.2}", e.max_pp, e.rms_pp);
    for row in &b.rows {
        for r in &row.cases {
            let sensor = r.sensor.label();
            s.push_str(&format!(
                "{:>4.0} C {:<14} {:<15} {:<16} {:<5} | {} | {} | {} | {} | {:>5.1}% | {}\n",
                row.t_c,
                r.recording,
                row.fitted_on,
                sensor,
                if r.temperature_input { "yes" } else { "no" },
                cell(&r.coulomb_from_full),
                cell(&r.px4_blend),
                cell(&r.socpilot),
                cell(&r.socpilot_second_half),
                100.0 * r.within_2sigma,
                target_word(row.t_c, r)
            ));
        }
    }
    s.push_str("fitted temperature table (cell temperature of each C/20):\n");
    for m in &b.fit.measured {
        s.push_str(&format!(
            "  {:>4.0} C chamber: C/20 {:.4} Ah at {:.1} C; 1C steady resistance x{:.2} at \
             {:.1} C, first row x{:.2} at {:.1} C\n",
            m.t_c,
            m.capacity_ah,
            m.c20_cell_c,
            m.resistance_ratio,
            m.one_c_cell_c,
            m.step_ratio,
            m.step_cell_c
        ));
    }
    s
}

/// The issue's target for a row: with the temperature, max ≤ 2.5 / RMS ≤
/// 1.0 pp at 10 °C and above, ≤ 3.5 / 1.5 below, and 95 % of the samples
/// within 2σ; without it, max ≤ 5 pp. The true current has no target.
pub fn meets_temperature_target(t_c: f64, r: &crate::bench::real_data::RealCase) -> Option<bool> {
    if r.sensor == crate::bench::real_data::SensorBias::NONE {
        return None;
    }
    let e = &r.socpilot;
    Some(if !r.temperature_input {
        e.max_pp <= 5.0
    } else if t_c >= 10.0 {
        e.max_pp <= 2.5 && e.rms_pp <= 1.0 && r.within_2sigma >= 0.95
    } else {
        e.max_pp <= 3.5 && e.rms_pp <= 1.5 && r.within_2sigma >= 0.95
    })
}

fn target_word(t_c: f64, r: &crate::bench::real_data::RealCase) -> &'static str {
    match meets_temperature_target(t_c, r) {
        Some(true) => "met",
        Some(false) => "MISSED",
        None => "-",
    }
}
