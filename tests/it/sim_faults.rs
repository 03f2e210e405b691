//! Faults scheduled into the lockstep hover: each does to socpilot what it
//! says (the data go bad and come back, messages are dropped both ways, a
//! hung bus delivers nothing until its transfers time out, the 6S pack
//! reads full scale with the load), and the run reports the override's
//! transitions. What the controller makes of the faults is measured, not
//! asserted beyond "it let go and took over again": that is its own
//! business and may change.

use socpilot::battery::profile::Profile;
use socpilot::config::Config;
use socpilot::sample::{InvalidReason, Sample};
use socpilot::sim::faults::{FaultSchedule, FaultSpec};
use socpilot::sim::metrics::TransitionKind;
use socpilot::sim::scenario::{
    ControllerInput, Recording, RunOptions, RunReport, ScenarioKind, SimMode, run_recorded,
};

/// The sim's hover (two maxamps-11000-4s packs) in `mode` for `seconds`
/// with `faults` (`--fault` values); take-off is over after about 12 s.
fn hover(mode: SimMode, seconds: f64, faults: &[&str]) -> RunOptions {
    let mut settings = Config::defaults();
    let mut spec = Profile::builtin("maxamps-11000-4s").unwrap().spec;
    spec.packs_parallel = 2;
    settings.profile = Profile::from_spec(spec).unwrap();
    let mut o = RunOptions::new(ScenarioKind::Hover, mode, settings, 4);
    o.max_duration_s = Some(seconds);
    o.trace_interval_s = 0.0;
    let specs: Vec<FaultSpec> = faults.iter().map(|f| f.parse().unwrap()).collect();
    o.faults = FaultSchedule::from_specs(&specs);
    o
}

/// Each sample the controller was given, with when it got it (the run's
/// time at the latest message or tick before it).
fn arrivals(rec: &Recording) -> Vec<(f64, Sample)> {
    let mut now = 0.0f64;
    let mut out = Vec::new();
    for input in &rec.inputs {
        match input {
            ControllerInput::Message { now: t, .. } | ControllerInput::Tick { now: t, .. } => {
                now = now.max(t.0);
            }
            ControllerInput::Sample(s) => out.push((now, *s)),
            ControllerInput::AltitudeTarget { .. } | ControllerInput::BatteryStatus(_) => {}
        }
    }
    out
}

fn count(samples: &[(f64, Sample)], from: f64, to: f64, f: impl Fn(&Sample) -> bool) -> usize {
    samples
        .iter()
        .filter(|(t, s)| *t >= from && *t < to && f(s))
        .count()
}

/// The report's transitions agree with its counts, and the override was
/// released during `[from, to)` and engaged again after `back`.
fn released_and_back(r: &RunReport, from: f64, to: f64, back: f64) {
    let releases = r
        .transitions
        .iter()
        .filter(|t| t.kind == TransitionKind::Release)
        .count();
    assert_eq!(r.releases as usize, releases, "{r:?}");
    assert!(
        r.transitions
            .iter()
            .any(|t| t.kind == TransitionKind::Release && t.t >= from && t.t < to),
        "{:?}",
        r.transitions
    );
    assert!(
        r.transitions
            .iter()
            .any(|t| t.kind == TransitionKind::Engagement && t.t >= back),
        "{:?}",
        r.transitions
    );
    assert!(r.max_transition_excursion_m.is_some());
    assert!(!r.ground_contact, "{r:?}");
    assert_eq!(r.faults.len(), 1);
    assert!(r.max_fault_excursion_m.is_some());
}

#[test]
fn a_dropout_makes_the_data_stale_then_they_recover_the_same_way_every_time() {
    let opts = hover(SimMode::Setpoint, 55.0, &["dropout:2@30"]);
    let ((a, rec), (b, _)) = std::thread::scope(|s| {
        let other = s.spawn(|| run_recorded(&opts).unwrap());
        (run_recorded(&opts).unwrap(), other.join().unwrap())
    });
    let samples = arrivals(&rec);
    assert!(count(&samples, 29.0, 30.0, Sample::is_usable) > 50);
    assert_eq!(count(&samples, 30.02, 32.0, Sample::is_usable), 0);
    // The sampler says so at once (every attempt failed), then slows to
    // its reconnect backoff, and finds the chip again within a second of
    // the fault's end.
    assert!(
        count(&samples, 30.0, 30.1, |s| s.validity
            == Err(InvalidReason::BusError))
            > 0
    );
    assert!(count(&samples, 32.0, 33.1, Sample::is_usable) > 0);
    released_and_back(&a.report, 30.0, 30.2, 32.0);
    // Deterministic for a seed, faults and all.
    assert_eq!(
        format!("{:?}", a.report.transitions),
        format!("{:?}", b.report.transitions)
    );
    assert_eq!(a.report.faults, b.report.faults);
}

#[test]
fn a_link_loss_drops_every_message_both_ways_for_its_window() {
    let (result, rec) = run_recorded(&hover(SimMode::Setpoint, 52.0, &["link-loss:2@30"])).unwrap();
    let received: Vec<f64> = rec
        .inputs
        .iter()
        .filter_map(|i| match i {
            ControllerInput::Message { now, .. } => Some(now.0),
            _ => None,
        })
        .collect();
    assert!(received.iter().any(|&t| (29.0..30.0).contains(&t)));
    assert!(!received.iter().any(|&t| (30.0..32.0).contains(&t)));
    assert!(received.iter().any(|&t| (32.0..33.0).contains(&t)));
    assert!(rec.lost.iter().all(|m| (30.0..32.0).contains(&m.now.0)));
    assert!(rec.lost.iter().any(|m| !m.to_autopilot), "telemetry lost");
    assert!(
        rec.lost.iter().any(|m| m.to_autopilot),
        "socpilot's commands lost"
    );
    released_and_back(&result.report, 30.0, 32.0, 32.0);
}

#[test]
fn a_hung_bus_delivers_nothing_until_its_transfers_time_out() {
    let (result, rec) = run_recorded(&hover(SimMode::Setpoint, 55.0, &["hung-bus:5@30"])).unwrap();
    let samples = arrivals(&rec);
    // The tick that meets the held bus blocks for each attempt (the
    // sampler's two retries: three transfers of Linux's 1 s timeout), so
    // nothing at all arrives for 3 s, and then a bus error.
    assert!(count(&samples, 29.0, 30.0, Sample::is_usable) > 50);
    assert_eq!(count(&samples, 30.02, 33.0, |_| true), 0);
    let first = samples.iter().find(|(t, _)| *t >= 30.02).unwrap();
    assert_eq!(first.1.validity, Err(InvalidReason::BusError), "{first:?}");
    assert_eq!(count(&samples, 30.02, 35.0, Sample::is_usable), 0);
    assert!(count(&samples, 35.0, 36.5, Sample::is_usable) > 0);
    released_and_back(&result.report, 30.0, 30.2, 35.0);
}

#[test]
fn the_saturating_sensor_reads_full_scale_with_the_load_and_comes_back() {
    let (result, rec) = run_recorded(&hover(SimMode::Setpoint, 110.0, &["saturating"])).unwrap();
    let r = &result.report;
    assert!(r.battery.starts_with("maxamps-11000-6s"), "{}", r.battery);
    assert!(r.final_soc_pct < 90.0, "starts part-discharged: {r:?}");
    let samples = arrivals(&rec);
    let saturated = |s: &Sample| {
        s.validity == Err(InvalidReason::VoltageOverRange)
            && s.raw.is_some_and(|c| c.voltage >= 1020)
    };
    // Full scale on the ground, then in and out of it with the load.
    assert!(count(&samples, 0.0, 5.0, saturated) > 400);
    assert!(count(&samples, 80.0, 110.0, saturated) > 0);
    assert!(count(&samples, 80.0, 110.0, Sample::is_usable) > 0);
    let releases = r
        .transitions
        .iter()
        .filter(|t| t.kind == TransitionKind::Release)
        .count();
    assert_eq!(r.releases as usize, releases, "{r:?}");
    assert!(r.faults.is_empty());
    // Counted as over range, and the hysteresis keeps the flicker from
    // toggling the override: at most safety.max_releases releases.
    assert!(r.over_range_samples.is_some_and(|n| n > 400), "{r:?}");
    assert!(r.releases <= 3, "{} releases", r.releases);
}
