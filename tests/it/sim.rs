//! The simulator end to end: short scenarios through the library and the
//! binary, determinism, and the output files.

use std::process::Command;

use socpilot::battery::profile::Profile;
use socpilot::config::Config;
use socpilot::control::{AltitudeLaw, FeedforwardVia};
use socpilot::sim::scenario::{RunOptions, ScenarioKind, SimMode, run};

fn settings(profile: &str, parallel: u32) -> socpilot::config::Settings {
    let mut s = Config::defaults();
    let mut spec = Profile::builtin(profile).unwrap().spec;
    spec.packs_parallel = parallel;
    s.profile = Profile::from_spec(spec).unwrap();
    s
}

fn short(scenario: ScenarioKind, mode: SimMode, seed: u64, minutes: f64) -> RunOptions {
    let (profile, parallel) = match scenario {
        ScenarioKind::Hover | ScenarioKind::Steps => ("maxamps-11000-4s", 2),
        _ => ("zippy-5000-4s", 1),
    };
    let mut o = RunOptions::new(scenario, mode, settings(profile, parallel), seed);
    o.max_duration_s = Some(minutes * 60.0);
    o
}

/// `f` of every item, each on a thread of its own: the simulator's runs
/// are independent and deterministic, and CPU-bound in a debug build, so
/// they take the cores the tests beside them leave idle while they wait.
fn side_by_side<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    std::thread::scope(|scope| {
        let runs: Vec<_> = items.iter().map(|i| scope.spawn(|| f(i))).collect();
        runs.into_iter().map(|r| r.join().unwrap()).collect()
    })
}

#[test]
fn a_short_hover_takes_off_and_holds_in_every_mode() {
    let modes = SimMode::for_scenario(ScenarioKind::Hover);
    let reports = side_by_side(modes, |&mode| {
        run(&short(ScenarioKind::Hover, mode, 3, 4.0))
            .unwrap()
            .report
    });
    for (&mode, r) in modes.iter().zip(reports) {
        let max = r.alt_max_abs_err_m.expect("airborne");
        assert!(max < 1.0, "{mode:?}: {r:?}");
        assert!(r.alt_rms_err_m.unwrap() < 0.4, "{mode:?}: {r:?}");
        // One set-point step (at 3 min) was flown and measured.
        assert_eq!(r.steps.len(), 1, "{mode:?}: {r:?}");
        assert!(r.soc_max_abs_err_pp.unwrap() < 1.5, "{mode:?}: {r:?}");
        assert!(r.final_soc_pct < 100.0 && r.final_soc_pct > 70.0);
        assert!(r.thrust_error_pct.is_none());
    }
}

/// The step test against ArduCopter 4.7 SITL's own figures (10 ↔ 12 m
/// every 15 s, IAE over 10 s): ArduPilot's loop about 3.4 m·s per step
/// with 0.07–0.10 m overshoot and steps alike within a few percent, its
/// voltage compensation keeping the hover demand flat; the paper's eq. 15
/// set-point faster (about 2.6 m·s) with more overshoot, as SITL flew it.
/// socpilot's default set-point loop (the cascade) flies the steps as
/// ArduPilot's does, with less overshoot than ArduPilot's own. Eight
/// minutes (about 30 steps) of the discharge; the README has the whole one.
#[test]
fn the_step_test_flies_as_ardupilot_sitl_does() {
    let cases = [
        (SimMode::Off, AltitudeLaw::Cascade),
        (SimMode::ApVolt, AltitudeLaw::Cascade),
        (SimMode::Setpoint, AltitudeLaw::Eq15),
        (SimMode::Setpoint, AltitudeLaw::Cascade),
    ];
    let reports = side_by_side(&cases, |&(mode, law)| {
        let mut opts = short(ScenarioKind::Steps, mode, 1, 8.0);
        opts.settings.config.altitude.law = law;
        run(&opts).unwrap().report
    });
    for (&(mode, law), r) in cases.iter().zip(&reports) {
        let s = r.step_summary.expect("steps flown");
        assert!(s.count >= 25, "{mode:?}: {s:?}");
        assert!(r.steps.iter().all(|st| (st.to_m - st.from_m).abs() == 2.0));
        match (mode, law) {
            (SimMode::Setpoint, AltitudeLaw::Eq15) => {
                assert!((2.3..2.95).contains(&s.iae_min_m_s), "{s:?}");
                assert!(s.iae_max_m_s < 3.0, "{s:?}");
                assert!((0.12..0.25).contains(&s.overshoot_max_m), "{s:?}");
            }
            (SimMode::Setpoint, AltitudeLaw::Cascade) => {
                assert!((3.1..3.5).contains(&s.iae_min_m_s), "{s:?}");
                assert!(s.spread < 1.03, "{s:?}");
                assert!(s.overshoot_max_m < 0.05, "{s:?}");
            }
            _ => {
                assert!((3.2..3.6).contains(&s.iae_min_m_s), "{mode:?}: {s:?}");
                assert!(s.iae_max_m_s < 3.6, "{mode:?}: {s:?}");
                assert!(s.spread < 1.05, "{mode:?}: {s:?}");
                assert!((0.03..0.12).contains(&s.overshoot_max_m), "{mode:?}: {s:?}");
            }
        }
        assert!(!r.ground_contact, "{mode:?}");
    }
    // The sag shows in the hover demand without compensation (and
    // MOT_HOVER_LEARN follows it); MOT_BAT_VOLT_MAX keeps it flatter.
    let (off, volt) = (
        reports[0].hover_trend.unwrap(),
        reports[1].hover_trend.unwrap(),
    );
    let rise = |h: socpilot::sim::metrics::HoverTrend| h.demand_last - h.demand_first;
    assert!(rise(off) > 0.01, "{off:?}");
    assert!(rise(volt) < 0.5 * rise(off), "{volt:?} vs {off:?}");
    assert!(off.mot_thst_hover_last > off.mot_thst_hover_first);
    let summary = |i: usize| reports[i].step_summary.unwrap();
    // Eq. 15 is quicker than ArduPilot's own loop, with more overshoot.
    assert!(summary(2).iae_mean_m_s < summary(0).iae_mean_m_s - 0.4);
    // The cascade overshoots less than ArduPilot with MOT_BAT_VOLT_MAX.
    assert!(summary(3).overshoot_max_m < summary(1).overshoot_max_m);
}

/// Feed-forward on ArduPilot goes through socpilot's script, which sets
/// MOT_THST_HOVER without saving it: the hover value follows kb through
/// the discharge and the parameter storage is never written. Asked for,
/// PARAM_SET does the same job and saves every write.
#[test]
fn feed_forward_through_the_bridge_saves_nothing() {
    let vias = [FeedforwardVia::Bridge, FeedforwardVia::ParamSet];
    let reports = side_by_side(&vias, |&via| {
        let mut opts = short(ScenarioKind::Steps, SimMode::Feedforward, 1, 8.0);
        opts.settings.config.thrust.feedforward.via = via;
        run(&opts).unwrap().report
    });
    for (via, r) in vias.iter().zip(&reports) {
        let h = r.hover_trend.expect("hovered");
        assert!(
            h.mot_thst_hover_last > h.mot_thst_hover_first + 0.01,
            "{via:?}: {h:?}"
        );
        assert_eq!(r.releases, 0, "{via:?}");
    }
    assert_eq!(reports[0].param_saves, Some(0));
    let saves = reports[1].param_saves.unwrap();
    assert!(saves >= 3, "{saves}");
    eprintln!("param saves in 8 simulated minutes: bridge 0, PARAM_SET {saves}");
}

#[test]
fn runs_are_deterministic_for_a_seed() {
    let [a, b, c]: [_; 3] = side_by_side(&[5, 5, 6], |&seed| {
        run(&short(ScenarioKind::Hover, SimMode::Setpoint, seed, 1.5)).unwrap()
    })
    .try_into()
    .unwrap();
    // NaN marks "unknown" in the trace, so compare the printed rows.
    let rows = |r: &socpilot::sim::scenario::RunResult| format!("{:?}", r.trace);
    assert!(rows(&a) == rows(&b), "same seed, different runs");
    assert_eq!(a.report.alt_rms_err_m, b.report.alt_rms_err_m);
    assert!(rows(&a) != rows(&c), "another seed, the same run");
}

#[test]
fn the_bench_compensation_beats_the_constant_throttle() {
    // Ten minutes of the Zippy bench: the uncompensated thrust has already
    // fallen several percent; socpilot's RC override holds it.
    let [off, rc]: [_; 2] = side_by_side(&[SimMode::Off, SimMode::Rc], |&mode| {
        run(&short(ScenarioKind::Bench, mode, 1, 10.0)).unwrap()
    })
    .try_into()
    .unwrap();
    let off = off.report;
    let rc_err = rc.report.thrust_rms_pct.unwrap();
    assert!(rc_err < 3.0, "{:?}", rc.report);
    assert!(
        off.thrust_rms_pct.unwrap() > 2.0 * rc_err,
        "{off:?} vs {:?}",
        rc.report
    );
    // kb rose with the discharge.
    let last = rc.trace.last().unwrap();
    assert!(last.kb > 1.02, "{last:?}");
}

#[test]
fn modes_that_do_not_apply_are_refused() {
    let e = run(&short(ScenarioKind::Hover, SimMode::Rc, 1, 1.0)).unwrap_err();
    assert!(e.to_string().contains("does not apply"), "{e}");
    let e = run(&short(ScenarioKind::Bench, SimMode::Setpoint, 1, 1.0)).unwrap_err();
    assert!(e.to_string().contains("bench"), "{e}");
}

#[test]
fn the_square_run_rests_and_the_discharge_run_logs() {
    let sq = run(&short(ScenarioKind::Square, SimMode::Off, 1, 3.0)).unwrap();
    // One minute on, one off: current both above 5 A and near zero.
    assert!(sq.trace.iter().any(|r| r.current_a > 5.0));
    assert!(
        sq.trace
            .iter()
            .any(|r| r.time_s > 70.0 && r.current_a.abs() < 0.5)
    );
    let d = run(&short(ScenarioKind::Discharge, SimMode::Off, 1, 2.0)).unwrap();
    let loaded: Vec<_> = d.trace.iter().filter(|r| r.time_s > 10.0).collect();
    assert!(
        loaded
            .iter()
            .all(|r| r.current_a > 5.0 && r.thrust_g > 500.0)
    );
}

fn socpilot(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_socpilot"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn cli_json_csv_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("run.csv");
    let svg = dir.path().join("run.svg");
    let out = socpilot(&[
        "sim",
        "--mode",
        "setpoint",
        "--duration-min",
        "1",
        "--json",
        "--csv",
        csv.to_str().unwrap(),
        "--plot",
        svg.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    for key in [
        "scenario",
        "battery",
        "mode",
        "seed",
        "thrust_error_pct",
        "thrust_rms_pct",
        "alt_max_abs_err_m",
        "alt_rms_err_m",
        "alt_consistency",
        "soc_max_abs_err_pp",
        "soc_rms_err_pp",
        "final_soc_pct",
        "sim_s",
        "wall_s",
        "releases",
        "max_transition_excursion_m",
        "ground_contact",
    ] {
        assert!(v.get(key).is_some(), "missing {key} in {v}");
    }
    assert_eq!(v["mode"], "setpoint");
    assert!(v["thrust_error_pct"].is_null());
    // The step test's summary is in the JSON too.
    let out = socpilot(&[
        "sim",
        "--scenario",
        "steps",
        "--mode",
        "ap-volt",
        "--duration-min",
        "2",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let steps: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (&steps["scenario"], &steps["mode"]),
        (&"steps".into(), &"ap-volt".into())
    );
    for key in [
        "count",
        "iae_min_m_s",
        "iae_max_m_s",
        "spread",
        "overshoot_first_m",
        "overshoot_last_m",
    ] {
        assert!(steps["step_summary"][key].is_number(), "{key} in {steps}");
    }
    assert!(
        steps["hover_trend"]["mot_thst_hover_first"].is_number(),
        "{steps}"
    );
    assert!(steps["steps"][0]["complete"].is_boolean(), "{steps}");
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.starts_with("time_s,soc_true_pct,soc_est_pct,kb,voltage_v,current_a"));
    assert!(text.lines().count() > 500);
    assert!(std::fs::read_to_string(&svg).unwrap().starts_with("<svg"));
}

#[test]
fn cli_compare_gives_an_array_of_modes_and_bad_options_fail_cleanly() {
    let out = socpilot(&[
        "sim",
        "--scenario",
        "bench",
        "--duration-min",
        "0.5",
        "--compare",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let modes: Vec<_> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["mode"].clone())
        .collect();
    assert_eq!(modes, ["off", "px4", "rc"]);

    let out = socpilot(&["sim", "--battery", "no-such-pack"]);
    assert_eq!(out.status.code(), Some(78));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no-such-pack"));
    let out = socpilot(&["sim", "--scenario", "hover", "--mode", "rc"]);
    assert_eq!(out.status.code(), Some(2));
    let out = socpilot(&["sim", "--duration-min", "1", "--plot", "/tmp/x.pdf"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains(".svg or .png"));
}

#[test]
fn cli_fault_reports_the_transitions_and_bad_fault_values_exit_2() {
    let out = socpilot(&[
        "sim",
        "--mode",
        "setpoint",
        "--duration-min",
        "0.75",
        "--fault",
        "dropout:2@25",
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["releases"].as_u64().unwrap() >= 1, "{v}");
    assert!(v["max_transition_excursion_m"].as_f64().unwrap() >= 0.0);
    assert_eq!(v["ground_contact"], false);
    let transitions = v["transitions"].as_array().unwrap();
    for t in transitions {
        for key in ["t", "kind", "excursion_m"] {
            assert!(t.get(key).is_some(), "{key} in {t}");
        }
    }
    assert!(transitions.iter().any(|t| t["kind"] == "release"), "{v}");
    assert_eq!(v["faults"][0]["kind"], "dropout");
    assert_eq!(v["faults"][0]["start_s"], 25.0);
    assert!(v["max_fault_excursion_m"].as_f64().is_some());

    for (args, says) in [
        (
            &["--fault", "brownout:1@20"][..],
            "unknown fault kind 'brownout'",
        ),
        (&["--fault", "dropout:2"], "KIND:DURATION_S@START_S"),
        (&["--fault", "dropout:-1@20"], "duration must be"),
        (&["--fault", "saturating:1@20"], "whole flight"),
        (
            &["--scenario", "bench", "--fault", "dropout:1@20"],
            "hover scenario",
        ),
    ] {
        let mut all = vec!["sim", "--duration-min", "0.5"];
        all.extend_from_slice(args);
        let out = socpilot(&all);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
}
