//! `socpilot calibrate flight` as a user runs it: kb from the hover
//! throttle of flight logs, checked against a known kb (the simulator's
//! hover in calm air and in gusts, a DataFlash binary log of a simulated
//! pack), on the two real ArduCopter logs when they are there, and on bad
//! input.
//!
//! The simulated flights use small copies of the MaxAmps pack (2200 and
//! 5500 mAh, resistances scaled so that they sag per amp like the 11 Ah
//! pack), so each hover lasts a few simulated minutes; the full-size
//! figures are in the README.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use socpilot::battery::model::{Mismatch, PackModel, PackState};
use socpilot::battery::profile::Profile;
use socpilot::replay::dataflash_bin::write::{bat, bat_fmt, fmt, record};

use crate::support::cli::{arg, fails, ok};
use crate::support::data::measured;
use crate::support::socpilot;

/// The simulated hovers, made once.
struct Fixture {
    dir: tempfile::TempDir,
}

impl Fixture {
    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }
}

/// The built-in MaxAmps profile as a pack of `capacity_mah` (capacity and
/// resistance scale divided alike: the same sag per amp, a faster drain).
fn small_profile_text(name: &str, capacity_mah: f64) -> String {
    let scale = 0.2 * capacity_mah / 11_000.0;
    let builtin =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("config/batteries/maxamps-11000-4s.toml");
    let text = std::fs::read_to_string(builtin).unwrap();
    let out: Vec<String> = text
        .lines()
        .map(|line| match line {
            l if l.starts_with("name = ") => format!("name = \"{name}\""),
            l if l.starts_with("capacity_mah = ") => format!("capacity_mah = {capacity_mah:?}"),
            l if l.starts_with("resistance_scale = ") => format!("resistance_scale = {scale:?}"),
            l => l.to_string(),
        })
        .collect();
    let out = out.join("\n") + "\n";
    assert!(out.contains(&format!("capacity_mah = {capacity_mah:?}")));
    out
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let f = Fixture {
            dir: tempfile::tempdir().unwrap(),
        };
        for (name, cap) in [("calm.toml", 2200.0), ("gusty.toml", 5500.0)] {
            let text = small_profile_text(&format!("small-{cap}-4s"), cap);
            std::fs::write(f.path(name), text).unwrap();
        }
        let (calm, gusty) = (f.path("calm.csv"), f.path("gusty.csv"));
        let (calm_p, gusty_p) = (f.path("calm.toml"), f.path("gusty.toml"));
        let sitl = f.path("sitl.csv");
        // Three simulations, two at a time (the machine has two cores): the
        // hover flies two packs in parallel (the paper's), at seed 1; the
        // calm and gusty ones on the paper's actuator, whose kb the truth
        // below is, the third calm on ArduPilot SITL's motor law (thrust ∝
        // V² on its expo curve), the flights' default.
        let hover = |profile: &Path, csv: &Path, calm: bool, paper: bool| {
            let mut args = vec!["sim", "--scenario", "hover", "--mode", "off"];
            if calm {
                args.extend(["--gust-ms", "0"]);
            }
            if paper {
                args.extend(["--motors", "paper"]);
            }
            args.extend(["--battery", arg(profile), "--csv", arg(csv)]);
            ok(&args);
        };
        std::thread::scope(|scope| {
            scope.spawn(|| hover(&calm_p, &sitl, true, false));
            scope.spawn(|| hover(&calm_p, &calm, true, true));
        });
        hover(&gusty_p, &gusty, false, true);
        f
    })
}

/// `calibrate flight` of a fixture hover (two packs in parallel on
/// `profile`) with `extra` options; its standard output.
fn calibrate_hover(log: &Path, profile: &Path, extra: &[&str]) -> String {
    let mut args = vec![
        "calibrate",
        "flight",
        arg(log),
        "--profile",
        arg(profile),
        "--parallel",
        "2",
    ];
    args.extend_from_slice(extra);
    ok(&args)
}

fn json(text: &str) -> serde_json::Value {
    serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("{e}: {text}"))
}

fn num(v: &serde_json::Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// The written table `kb.table` of a `--json` result at `soc`.
fn table_at(fit: &serde_json::Value, soc: f64) -> f64 {
    let t: Vec<(f64, f64)> = fit["kb"]["table"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (num(&p[0]), num(&p[1])))
        .collect();
    for w in t.windows(2) {
        if soc <= w[1].0 {
            return w[0].1 + (soc - w[0].0) / (w[1].0 - w[0].0) * (w[1].1 - w[0].1);
        }
    }
    t[t.len() - 1].1
}

/// The simulated vehicle's own kb against the fit's over the covered SOC
/// range, in steps of 2 %: the largest difference.
///
/// The simulator's actuators push bench(u)·(V/V_ref)^n at throttle u on
/// terminal voltage V (src/sim/actuator.rs), so at one command the thrust
/// at SOC s over the thrust at SOC s0 is (V(s)/V(s0))^n: kb(s)/kb(s0) =
/// (V(s0)/V(s))^n, with the trace's true voltage and true SOC. A flight
/// tells kb relative to the top of what it covers; the truth is anchored
/// where the fit is, at that top, to the same value.
fn truth_error(trace: &Path, fit: &serde_json::Value, n: f64) -> f64 {
    let mut rdr = csv::Reader::from_path(trace).unwrap();
    let rows: Vec<(f64, f64)> = rdr
        .deserialize::<socpilot::sim::trace::TraceRow>()
        .map(|r| r.unwrap())
        .filter(|r| r.altitude_m > 2.0)
        .map(|r| (r.soc_true_pct, r.voltage_v))
        .collect();
    let inverse = |s: f64| {
        let mut v: Vec<f64> = rows
            .iter()
            .filter(|(soc, _)| (soc - s).abs() < 0.5)
            .map(|(_, volts)| volts.powf(-n))
            .collect();
        assert!(!v.is_empty(), "no trace rows at {s} %");
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let lo = num(&fit["kb"]["soc_range"][0]);
    let hi = num(&fit["kb"]["soc_range"][1]);
    let anchor = num(&fit["kb"]["anchor_kb"]);
    let at_hi = inverse(hi);
    let mut worst: f64 = 0.0;
    let mut s = hi;
    while s >= lo {
        let truth = anchor * inverse(s) / at_hi;
        worst = worst.max((table_at(fit, s) - truth).abs());
        s -= 2.0;
    }
    worst
}

fn thrust_exponent(profile: &Path) -> f64 {
    socpilot::config::load_profile_file(profile)
        .unwrap()
        .actuator()
        .thrust_exponent
}

/// In calm air the hover's kb is the vehicle's within 0.005 over the whole
/// flight (100 → 10 %), and the profile written carries it and nothing else
/// new.
#[test]
fn a_calm_hover_gives_the_simulated_kb_within_0_005() {
    let f = fixture();
    let (log, profile) = (f.path("calm.csv"), f.path("calm.toml"));
    let out = f.path("calm-kb.toml");
    let fit = json(&calibrate_hover(
        &log,
        &profile,
        &["--json", "-o", arg(&out)],
    ));
    let (lo, hi) = (
        num(&fit["kb"]["soc_range"][0]),
        num(&fit["kb"]["soc_range"][1]),
    );
    assert!(lo < 20.0 && hi > 90.0, "covered {lo}–{hi} %");
    let err = truth_error(&log, &fit, thrust_exponent(&profile));
    eprintln!("calm: kb within {err:.4} of the truth over {lo:.1}–{hi:.1} %");
    assert!(err <= 0.005, "{err}");
    // The estimator's SOC against the simulator's truth, at the hover.
    let vs = num(&fit["logs"][0]["estimator_vs_reference"]["max_pp"]);
    assert!(vs < 1.5, "{vs}");
    // The anchor is the base's kb at the top of the range.
    let base = socpilot::config::load_profile_file(&profile).unwrap();
    assert!((num(&fit["kb"]["anchor_kb"]) - base.kb_at(hi)).abs() < 1e-9);
    // What was written loads, with only kb (and nothing else) changed.
    let written = socpilot::config::load_profile_file(&out).unwrap();
    assert_ne!(written.spec.kb, base.spec.kb);
    let mut same = written.spec.clone();
    same.kb = base.spec.kb.clone();
    assert_eq!(same, base.spec);
    assert!((written.kb_at(50.0) - table_at(&fit, 50.0)).abs() < 1e-9);
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(
        text.starts_with("# Pack profile written by socpilot calibrate flight from calm.csv"),
        "{text}"
    );
    let listed = ok(&["profiles", "--file", arg(&out)]);
    assert!(listed.contains("small-2200-4s"), "{listed}");
}

/// On SITL's motor law the ESC output is not the thrust: with the
/// vehicle's thrust curve given (MOT_THST_EXPO 0.65, MOT_SPIN_MIN/MAX
/// 0.15/0.95, SITL's defaults) the fit undoes it, and the kb is the
/// motor's (V(s0)/V(s))² within 0.005; read as linear, the same log gives
/// a kb several times further off.
#[test]
fn a_sitl_motor_hover_gives_its_kb_through_the_thrust_curve() {
    let f = fixture();
    let (log, profile) = (f.path("sitl.csv"), f.path("calm.toml"));
    let fit_with = |extra: &[&str]| {
        let mut args = vec!["--json"];
        args.extend_from_slice(extra);
        json(&calibrate_hover(&log, &profile, &args))
    };
    let curve = fit_with(&["--expo", "0.65", "--spin-min", "0.15", "--spin-max", "0.95"]);
    let err = truth_error(&log, &curve, 2.0);
    let linear = fit_with(&["--expo", "0", "--spin-min", "0", "--spin-max", "1"]);
    let err_linear = truth_error(&log, &linear, 2.0);
    let (lo, hi) = (
        num(&curve["kb"]["soc_range"][0]),
        num(&curve["kb"]["soc_range"][1]),
    );
    eprintln!(
        "SITL motor: kb within {err:.4} of the truth over {lo:.1}–{hi:.1} %; \
         read as linear {err_linear:.4}"
    );
    assert!(err <= 0.005, "{err}");
    assert!(err_linear > 3.0 * err, "{err_linear} vs {err}");
}

/// In the simulator's default gusts (1 m/s RMS vertical) a 2 % bin's
/// median thrust wanders by about 2 %: the kb is within 0.05, and the
/// figure is drawn.
#[test]
fn a_gusty_hover_gives_it_within_0_05_and_draws_the_fit() {
    let f = fixture();
    let (log, profile) = (f.path("gusty.csv"), f.path("gusty.toml"));
    let fig = f.path("gusty.svg");
    let text = calibrate_hover(&log, &profile, &["--plot", arg(&fig)]);
    for what in [
        "steady hover samples",
        "left out:",
        "kb from",
        "residual RMS",
        "anchor: kb(",
        "outside ",
        "kb at 100/90/50/10/0 %",
        "plot: ",
    ] {
        assert!(text.contains(what), "{what}: {text}");
    }
    let svg = std::fs::read_to_string(&fig).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    assert!(svg.contains("monotone fit") && svg.contains("median of each 2 % bin"));
    let fit = json(&ok(&[
        "calibrate",
        "flight",
        arg(&log),
        "--profile",
        arg(&profile),
        "--parallel",
        "2",
        "--json",
    ]));
    let err = truth_error(&log, &fit, thrust_exponent(&profile));
    eprintln!("gusts: kb within {err:.4} of the truth");
    assert!(err <= 0.05, "{err}");
}

/// A DataFlash binary log of a simulated 4S pack hovering 10 minutes at a
/// throttle that follows the zippy profile's own kb: the fit gives that kb
/// back (through BAT, CTUN ThO, ATT, EV and MODE records).
#[test]
fn a_binary_dataflash_hover_gives_back_the_kb_it_was_flown_with() {
    let profile = Profile::builtin("zippy-5000-4s").unwrap();
    let model = PackModel::new(&profile, Mismatch::NONE);
    let mut pack = PackState::rested(1.0);
    let mut log = bat_fmt();
    log.extend(fmt(11, "CTUN", "Qffh", "TimeUS,ThO,Alt,CRt"));
    log.extend(fmt(12, "ATT", "Qcc", "TimeUS,Roll,Pitch"));
    log.extend(fmt(13, "EV", "QB", "TimeUS,Id"));
    log.extend(fmt(14, "MODE", "QMB", "TimeUS,Mode,ModeNum"));
    let us = |t: f64| ((t + 100.0) * 1e6) as u64;
    let ev = |t: f64, id: u8| {
        let mut p = us(t).to_le_bytes().to_vec();
        p.push(id);
        record(13, &p)
    };
    log.extend(ev(1.0, 10));
    let mut p = us(1.5).to_le_bytes().to_vec();
    p.extend([2u8, 2]);
    log.extend(record(14, &p));
    let dt = 0.1;
    let mut used_ah = 0.0;
    for k in 0..6200 {
        let t = f64::from(k) * dt;
        let flying = (5.0..605.0).contains(&t);
        let alt = if flying { (t - 5.0).min(5.0) } else { 0.0 };
        let climb = if (5.0..10.0).contains(&t) { 1.0 } else { 0.0 };
        let amps = if flying { 20.0 } else { 0.5 };
        let thrust = if flying {
            0.4 * profile.kb_at(pack.soc * 100.0)
        } else {
            0.0
        };
        let volts = pack.terminal_voltage(&model, amps);
        log.extend(bat(us(t), volts as f32, amps as f32, used_ah as f32, 0));
        let mut c = us(t + 0.01).to_le_bytes().to_vec();
        c.extend_from_slice(&(thrust as f32).to_le_bytes());
        c.extend_from_slice(&(alt as f32).to_le_bytes());
        c.extend_from_slice(&((climb * 100.0) as i16).to_le_bytes());
        log.extend(record(11, &c));
        // A gentle sway, 2° on each axis (in centidegrees).
        let mut a = us(t + 0.02).to_le_bytes().to_vec();
        let sway = (200.0 * (t * 0.3).sin()) as i16;
        a.extend_from_slice(&sway.to_le_bytes());
        a.extend_from_slice(&(-sway).to_le_bytes());
        log.extend(record(12, &a));
        pack.step(&model, amps, dt);
        used_ah += amps * dt / 3600.0;
    }
    log.extend(ev(615.0, 11));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("00000001.BIN");
    std::fs::write(&path, &log).unwrap();
    let fit = json(&ok(&[
        "calibrate",
        "flight",
        arg(&path),
        "--profile",
        "zippy-5000-4s",
        "--json",
    ]));
    let l = &fit["logs"][0];
    assert_eq!(l["format"], "DataFlash binary");
    assert!(
        l["throttle_from"].as_str().unwrap().starts_with("CTUN ThO"),
        "{l}"
    );
    let (lo, hi) = (
        num(&fit["kb"]["soc_range"][0]),
        num(&fit["kb"]["soc_range"][1]),
    );
    assert!(lo < 45.0 && hi > 95.0, "{lo}–{hi}");
    let mut worst: f64 = 0.0;
    let mut s = hi;
    while s >= lo {
        let want = profile.kb_at(s) / profile.kb_at(hi);
        let got = table_at(&fit, s) / table_at(&fit, hi);
        worst = worst.max((got - want).abs());
        s -= 1.0;
    }
    eprintln!("binary log: kb ratio within {worst:.4} over {lo:.1}–{hi:.1} %");
    assert!(worst <= 0.01, "{worst}");
    // Take-off and landing are left out, by their reasons.
    let reasons: Vec<&str> = l["rejected"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["reason"].as_str().unwrap())
        .collect();
    for r in ["disarmed", "idle", "takeoff_landing"] {
        assert!(reasons.contains(&r), "{r}: {reasons:?}");
    }
}

/// The two real ArduCopter flights (3S 5100 mAh, one pack, 3.6 min apart):
/// each gives hover records, CTUN and RCOU (through the thrust curve) tell
/// the same ratio, and the fit covers both flights' SOC. Their figures are
/// in the README; these logs hold under a minute of hover each, so the
/// test asserts consistency, not a kb.
#[test]
fn the_real_arducopter_logs_give_a_consistent_hover_ratio() {
    let (Some(a), Some(b)) = (
        measured("ardupilot-logs/2015-10-11_19-53-46.log"),
        measured("ardupilot-logs/2015-10-11_19-59-09.log"),
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let pack = dir.path().join("pack.toml");
    ok(&[
        "profiles",
        "new",
        "--cells",
        "3",
        "--capacity-mah",
        "5100",
        "--chemistry",
        "lipo",
        "-o",
        arg(&pack),
    ]);
    let run = |throttle: &str| {
        json(&ok(&[
            "calibrate",
            "flight",
            arg(&a),
            arg(&b),
            "--profile",
            arg(&pack),
            "--same-pack",
            "--throttle",
            throttle,
            "--json",
        ]))
    };
    let (ctun, rcou) = (run("ctun"), run("rcou"));
    for l in ctun["logs"].as_array().unwrap() {
        assert!(num(&l["hover_samples"]) > 100.0, "{l}");
        assert!(
            l["throttle_from"]
                .as_str()
                .unwrap()
                .starts_with("CTUN ThrOut"),
            "{l}"
        );
    }
    let first_end = num(&ctun["logs"][0]["hover_soc_pct"][1]);
    let second_start = num(&ctun["logs"][1]["hover_soc_pct"][0]);
    assert!(second_start < first_end, "{second_start} {first_end}");
    let (lo, hi) = (
        num(&ctun["kb"]["soc_range"][0]),
        num(&ctun["kb"]["soc_range"][1]),
    );
    assert!(lo <= second_start && hi > second_start, "{lo}–{hi}");
    // The same flights read two ways: the thrust ratio over the range
    // agrees within 5 % (RCOU goes through THR_MIN and MOT_THST_MAX, the
    // firmware's curve of the day).
    let ratio = |f: &serde_json::Value| table_at(f, lo) / table_at(f, hi);
    let (rc, rr) = (ratio(&ctun), ratio(&rcou));
    eprintln!("ArduCopter logs: kb({lo:.1})/kb({hi:.1}) = {rc:.4} (CTUN), {rr:.4} (RCOU)");
    assert!(rc >= 1.0 && rr >= 1.0, "{rc} {rr}");
    assert!((rc - rr).abs() < 0.05, "{rc} {rr}");
}

const HEAD: &str = "FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns\n";
const CURR: &str = "FMT, 168, 25, CURR, QhhhHfh, TimeUS,Throttle,Volt,Curr,Vcc,CurrTot,Volt2\n";

/// A DataFlash text log of `secs` at 10 Hz: CTUN with `ctun_fmt` and the
/// row `ctun(t)`, CURR when `curr`.
fn text_log(ctun_fmt: &str, ctun: impl Fn(f64) -> String, curr: bool, secs: u32) -> String {
    let mut s = format!("{HEAD}{CURR}{ctun_fmt}");
    for k in 0..secs * 10 {
        let t = f64::from(k) * 0.1;
        let us = (t * 1e6) as u64 + 1_000_000;
        if curr {
            s.push_str(&format!("CURR, {us}, 0, 1620, 1500, 5000, 0, 0\n"));
        }
        s.push_str(&format!("CTUN, {}, {}\n", us + 100, ctun(t)));
    }
    s
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn flight(args: &[&str]) -> std::process::Output {
    let mut all = vec!["calibrate", "flight"];
    all.extend_from_slice(args);
    socpilot(&all)
}

/// Each missing piece is named with the message or column it was looked
/// for in; a log that is all ground says why no record was hover; exit 65.
#[test]
fn bad_logs_say_what_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let no_thr = write(
        d,
        "nothr.log",
        &text_log(
            "FMT, 4, 20, CTUN, Qfh, TimeUS,Alt,CRt\n",
            |_| "5.0, 0".into(),
            true,
            60,
        ),
    );
    fails(
        &flight(&[arg(&no_thr), "--profile", "zippy-5000-4s"]),
        65,
        "nothr.log: missing throttle: no CTUN ThO (or ThrOut) field (its fields: \
         TimeUS,Alt,CRt) and no RCOU message",
    );
    let ctun = "FMT, 4, 25, CTUN, Qffh, TimeUS,ThO,Alt,CRt\n";
    let no_volt = write(
        d,
        "novolt.log",
        &text_log(ctun, |_| "0.45, 5.0, 0".into(), false, 60),
    );
    fails(
        &flight(&[arg(&no_volt)]),
        65,
        "novolt.log: missing voltage: no BAT or CURR messages (is a battery monitor \
         configured? BATT_MONITOR)",
    );
    // Both at once, in one message.
    let neither = write(
        d,
        "neither.log",
        &text_log(
            "FMT, 4, 20, CTUN, Qfh, TimeUS,Alt,CRt\n",
            |_| "5.0, 0".into(),
            false,
            10,
        ),
    );
    let out = flight(&[arg(&neither)]);
    fails(&out, 65, "missing throttle:");
    fails(&out, 65, "; voltage: no BAT or CURR messages");
    // On the ground all along.
    let ground = write(
        d,
        "ground.log",
        &text_log(ctun, |_| "0.02, 0.0, 0".into(), true, 60),
    );
    fails(
        &flight(&[arg(&ground), "--profile", "zippy-5000-4s"]),
        65,
        "no steady hover to calibrate from: ",
    );
    fails(
        &flight(&[arg(&ground), "--profile", "zippy-5000-4s"]),
        65,
        "of 600 throttle records, 600 thrust below 0.05 (idle)",
    );
    // A CSV without the flight's columns.
    let csv = write(
        d,
        "bench.csv",
        "time_s,voltage_v,current_a\n0,16.2,15\n1,16.2,15\n2,16.1,15\n",
    );
    fails(
        &flight(&[arg(&csv), "--profile", "zippy-5000-4s"]),
        65,
        "bench.csv: missing throttle: no column thrust_command; altitude: no column \
         altitude_m; the header has: time_s, voltage_v, current_a",
    );
    // Hover within one SOC bin only: too little range, said so.
    let short = write(
        d,
        "short.log",
        &text_log(ctun, |_| "0.45, 5.0, 0".into(), true, 30),
    );
    fails(
        &flight(&[
            arg(&short),
            "--profile",
            "zippy-5000-4s",
            "--bin-pct",
            "20",
            "--knot-pct",
            "20",
        ]),
        65,
        "too little SOC range for kb's slope",
    );
    // Not a flight log at all.
    let junk = write(d, "junk.bin", "\u{1}\u{2}\u{3}\u{0}\u{ff}");
    fails(&flight(&[arg(&junk)]), 65, "junk.bin: unknown log format");
}

/// A file that is not there is 66; a bad value, or a profile of another
/// cell count, is a usage error (2); an unknown profile is 78.
#[test]
fn unreadable_files_bad_flags_and_profiles_get_their_codes() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.bin");
    fails(&flight(&[arg(&missing)]), 66, "nope.bin: cannot read");
    let ctun = "FMT, 4, 25, CTUN, Qffh, TimeUS,ThO,Alt,CRt\n";
    let log = write(
        dir.path(),
        "f.log",
        &text_log(ctun, |_| "0.45, 5.0, 0".into(), true, 10),
    );
    fails(
        &flight(&[arg(&log), "--bin-pct", "0"]),
        2,
        "--bin-pct must be 0.1 to 20, got 0",
    );
    fails(
        &flight(&[arg(&log), "--max-climb-mps=0"]),
        2,
        "--max-climb-mps must be 0.01 to 20, got 0",
    );
    fails(
        &flight(&[arg(&log), "--plot", "x.pdf"]),
        2,
        "a plot file must end in .svg or .png",
    );
    // 16.2 V on a 10S profile: 1.62 V a cell.
    let ten = dir.path().join("ten.toml");
    ok(&[
        "profiles",
        "new",
        "--cells",
        "10",
        "--capacity-mah",
        "5000",
        "--chemistry",
        "lipo",
        "-o",
        arg(&ten),
    ]);
    fails(
        &flight(&[arg(&log), "--profile", arg(&ten)]),
        2,
        "the pack reads 16.20 V, 1.62 V a cell for the profile's 10 cells",
    );
    fails(
        &flight(&[arg(&log), "--profile", "no-such-pack"]),
        78,
        "--profile no-such-pack: neither a built-in profile",
    );
}
