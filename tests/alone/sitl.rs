//! The real-time SITL: the unchanged companion service flies a short hover
//! against the fake autopilot over UDP on loopback and must score like the
//! lockstep run of the same scenario, seed and world.
//!
//! Tolerances (stated in the README): altitude RMS within 0.03 m, altitude
//! max within 0.10 m, SOC max and RMS error within 0.25 pp, final SOC
//! within 0.3 pp, the same set-point steps flown with IAE within 10 %. What real sockets,
//! threads and timers add (a few ms of latency, the order of events inside
//! a control period) must stay inside those, so the test runs with no
//! other beside it (in `tests/alone/`).

use std::process::Command;

use socpilot::battery::profile::Profile;
use socpilot::config::Config;
use socpilot::sim::scenario::{RunOptions, ScenarioKind, SimMode, run};

fn hover(minutes: f64) -> RunOptions {
    let mut s = Config::defaults();
    let mut spec = Profile::builtin("maxamps-11000-4s").unwrap().spec;
    spec.packs_parallel = 2;
    s.profile = Profile::from_spec(spec).unwrap();
    let mut o = RunOptions::new(ScenarioKind::Hover, SimMode::Setpoint, s, 1);
    o.max_duration_s = Some(minutes * 60.0);
    o
}

fn close(what: &str, a: Option<f64>, b: Option<f64>, tol: f64) {
    let (a, b) = (a.expect(what), b.expect(what));
    assert!(
        (a - b).abs() <= tol,
        "{what}: lockstep {a}, real time {b}, tolerance {tol}"
    );
}

#[test]
fn a_real_time_hover_scores_like_the_lockstep_one() {
    let _alone = crate::alone();
    // Four minutes: take-off, hold, and the first 1 m step at 3 min, which
    // reaches the service as MAV_CMD_DO_CHANGE_ALTITUDE.
    let opts = hover(4.0);
    let lockstep = run(&opts).unwrap().report;
    // 10x: a debug build on a shared 2-core host still keeps up.
    let rt = socpilot::sim::realtime::run(&opts, 10.0).unwrap();
    let (r, h) = (&rt.run.report, &rt.honesty);
    eprintln!("lockstep {lockstep:?}\nreal time {r:?}\n{h:?}");

    // The service really flew it over the wire.
    assert!(h.speedup_achieved > 8.0, "{h:?}");
    assert_eq!(
        h.altitude_targets_sent, 2,
        "take-off target and one step: {h:?}"
    );
    assert_eq!(h.altitude_targets_accepted, 2, "{h:?}");
    // BATTERY_STATUS at 2 Hz of simulated time reached the ground station.
    let expected = 2.0 * r.sim_s;
    assert!(
        (h.battery_status_received as f64) > 0.9 * expected,
        "{} of about {expected}",
        h.battery_status_received
    );
    assert!((h.control_ticks_per_s - 50.0).abs() < 5.0, "{h:?}");

    // The same flight.
    assert_eq!(r.steps.len(), lockstep.steps.len());
    assert_eq!(r.steps.len(), 1);
    close("alt rms", lockstep.alt_rms_err_m, r.alt_rms_err_m, 0.03);
    close(
        "alt max",
        lockstep.alt_max_abs_err_m,
        r.alt_max_abs_err_m,
        0.10,
    );
    close(
        "soc max",
        lockstep.soc_max_abs_err_pp,
        r.soc_max_abs_err_pp,
        0.25,
    );
    close("soc rms", lockstep.soc_rms_err_pp, r.soc_rms_err_pp, 0.25);
    close(
        "final soc",
        Some(lockstep.final_soc_pct),
        Some(r.final_soc_pct),
        0.3,
    );
    // The step itself: the same response within 10 % of its IAE.
    let (a, b) = (&lockstep.steps[0], &r.steps[0]);
    assert!((a.to_m - b.to_m).abs() < 1e-9, "{a:?} {b:?}");
    assert!(
        (a.iae_m_s - b.iae_m_s).abs() <= 0.1 * a.iae_m_s,
        "{a:?} {b:?}"
    );
}

#[test]
fn the_command_line_checks_the_speedup() {
    // Its descriptors would count in faults_i2c's.
    let _alone = crate::alone();
    let bin = env!("CARGO_BIN_EXE_socpilot");
    let out = Command::new(bin)
        .args(["sim", "--realtime", "--speedup", "0", "--mode", "off"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("speedup must be between 1 and 200"));
    // --speedup means nothing without --realtime.
    let out = Command::new(bin)
        .args(["sim", "--speedup", "5"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(String::from_utf8_lossy(&out.stderr).contains("--realtime"));
}
