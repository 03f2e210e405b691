//! SOC accuracy on the real LG 18650HG2 cell (Kollmeyer et al. 2020,
//! doi:10.17632/cp3473x7xv.3): the profile built with socpilot's own tools
//! from the C/20 and capacity tests and the first half of the drive cycle,
//! the cycle replayed with the true and with a biased current sensor, and
//! `calibrate model` on the cycle. Skipped when the data are absent.

use socpilot::battery::estimator::EstimatorConfig;
use socpilot::calibrate::cell;
use socpilot::calibrate::write;

use crate::support::data::measured;
use crate::support::socpilot;

#[test]
fn the_estimator_meets_the_real_cell_target_with_a_biased_sensor() {
    let Some(dir) = measured("lg-hg2") else {
        return;
    };
    let b = cell::run_benchmark(&dir, &EstimatorConfig::default()).unwrap();
    let [truth, biased] = [&b.cases[0], &b.cases[1]];
    // Measured: true current 0.75 RMS / 2.00 max, biased 0.76 / 1.96 pp.
    for r in [truth, biased] {
        assert!(
            r.socpilot.rms_pp <= 1.0 && r.socpilot.max_pp <= 2.5,
            "{r:?}"
        );
        // The held-out second half alone.
        assert!(r.socpilot_second_half.rms_pp <= 1.0, "{r:?}");
    }
    // The biased sensor drifts coulomb counting; the EKF does not follow.
    assert!(biased.coulomb_from_full.rms_pp > 4.0, "{biased:?}");
    assert!(biased.socpilot.rms_pp < biased.coulomb_from_full.rms_pp / 4.0);
    assert!(biased.socpilot.rms_pp < biased.px4_blend.rms_pp);
    // The fitted circuit explains the cycle's voltage far better.
    assert!(
        b.cell.after.rms_v < b.cell.before.rms_v / 3.0,
        "{:?}",
        b.cell
    );
}

#[test]
fn bench_accuracy_data_prints_the_table() {
    let Some(dir) = measured("lg-hg2") else {
        return;
    };
    let out = socpilot(&["bench", "accuracy", "--data", dir.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("551_Mixed1") && stdout.contains("+5 % +50 mA"),
        "{stdout}"
    );
    assert_eq!(stdout.matches(" met").count(), 2, "{stdout}");
    let missing = socpilot(&["bench", "accuracy", "--data", "/nonexistent-socpilot-data"]);
    assert_eq!(missing.status.code(), Some(66));
}

#[test]
fn calibrate_model_on_the_drive_cycle_lowers_the_voltage_error() {
    let (Some(c20), Some(cycle)) = (
        measured("lg-hg2/549_C20DisCh.csv"),
        measured("lg-hg2/551_Mixed1.csv"),
    ) else {
        return;
    };
    let log = cell::read_cycler(&c20).unwrap();
    let ocv = socpilot::calibrate::pseudo_ocv::fit_cycler_pseudo_ocv(&log).unwrap();
    let spec = cell::ocv_profile(&ocv, "lg-hg2").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("lg-hg2-ocv.toml");
    std::fs::write(&base, write::render(&spec, "test base", "C/20").unwrap()).unwrap();
    let fitted = dir.path().join("lg-hg2.toml");
    let out = socpilot(&[
        "calibrate",
        "model",
        cycle.to_str().unwrap(),
        "--base",
        base.to_str().unwrap(),
        "--until-s",
        "3861",
        "-o",
        fitted.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = stdout
        .lines()
        .find(|l| l.starts_with("voltage error"))
        .unwrap_or_else(|| panic!("{stdout}"));
    let mv: Vec<f64> = line
        .split_whitespace()
        .filter_map(|w| w.trim_matches(|c: char| !c.is_ascii_digit()).parse().ok())
        .collect();
    // before RMS, before max, after RMS, after max, the cut-off time.
    assert!(mv.len() >= 4, "{line}");
    assert!(mv[2] < mv[0], "{line}");
    let profile = socpilot::config::load_profile_file(&fitted).unwrap();
    assert!(profile.spec.model.rc_table.is_some());
}

/// The cold set (the same cell at 10, 0, −10 and −20 °C): the profile's
/// `[temperature]` table fitted on the C/20 and 1C tests only, the drive
/// cycles held out. Asserts the targets that are met (0 °C with and
/// without the temperature); −20 °C and the share within 2σ are not met
/// and are reported by `bench accuracy --data` (README, "SOC on a real
/// cell").
#[test]
fn the_cold_drive_cycle_meets_its_target_with_the_temperature() {
    let (Some(root), Some(_)) = (measured(""), measured("lg-hg2-cold/0degC/589_Mixed1.csv")) else {
        return;
    };
    let b = cell::run_temperature_benchmark(&root, &EstimatorConfig::default()).unwrap();
    let row = b.rows.iter().find(|r| r.t_c == 0.0).expect("a 0 °C row");
    assert_eq!(row.fitted_on, "no");
    let [with, truth, without] = [&row.cases[0], &row.cases[1], &row.cases[2]];
    assert!(with.temperature_input && !without.temperature_input);
    assert!(
        with.socpilot.max_pp <= 3.5 && with.socpilot.rms_pp <= 1.5,
        "{with:?}"
    );
    assert!(truth.socpilot.max_pp <= 3.5, "{truth:?}");
    assert!(without.socpilot.max_pp <= 5.0, "{without:?}");
    // The temperature helps where the cold resistance would be read as
    // charge.
    assert!(with.socpilot.rms_pp < without.socpilot.rms_pp, "{row:?}");
    // The fit saw the temperature's capacity: the C/20 shrinks with cold.
    let caps: Vec<f64> = b.fit.measured.iter().map(|m| m.capacity_ah).collect();
    assert!(caps.windows(2).all(|w| w[1] < w[0]), "{caps:?}");
    // The 25 °C cycle is the same with the table as without it.
    let warm = &b.rows[0].cases[0];
    assert!((warm.socpilot.rms_pp - b.base.cases[1].socpilot.rms_pp).abs() < 0.01);
}

#[test]
fn bench_accuracy_data_reports_every_temperature() {
    let (Some(root), Some(_)) = (measured(""), measured("lg-hg2-cold")) else {
        return;
    };
    let out = socpilot(&["bench", "accuracy", "--data", root.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}");
    for name in [
        "551_Mixed1",
        "589_Mixed1",
        "610_Mixed1",
        "571_Cap_1C",
        "596_Cap_1C",
    ] {
        assert!(stdout.contains(name), "{name}: {stdout}");
    }
    assert!(stdout.contains("in 2σ"), "{stdout}");
}
