//! The wall clock stepping forwards and backwards (an NTP step, a board
//! without a real-time clock setting its time late) does not touch the
//! estimator, which runs on the monotonic clock, nor the state it resumes.
//!
//! The real binary runs under libfaketime (Debian's `faketime` package),
//! whose wall clock the test steps while it runs (monotonic clocks left
//! alone), next to a reference daemon on the true clock, both on the same
//! simulated pack and load. Without libfaketime the test says so and does
//! nothing, unless SOCPILOT_REQUIRE_FAKETIME is set (as `.ci/run` does,
//! after installing it), where its absence fails the test.

#![cfg(unix)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;

use crate::support::Gcs;

const LIBFAKETIME: [&str; 2] = [
    "/usr/lib/x86_64-linux-gnu/faketime/libfaketimeMT.so.1",
    "/usr/lib/aarch64-linux-gnu/faketime/libfaketimeMT.so.1",
];

fn libfaketime() -> Option<PathBuf> {
    LIBFAKETIME.iter().map(PathBuf::from).find(|p| p.exists())
}

fn config(dir: &Path, name: &str, gcs: &Gcs) -> PathBuf {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(
        &path,
        format!(
            "[sensor]\nsource = \"sim\"\n\
             [mavlink]\nendpoints = [\"udpout:{}\"]\nbattery_status_hz = 5.0\n\
             [persistence]\nstate_file = {:?}\nsave_interval_s = 0.5\n",
            gcs.socket.local_addr().unwrap(),
            dir.join(format!("{name}.state.json")).to_str().unwrap(),
        ),
    )
    .unwrap();
    path
}

fn start(config: &Path, log: &Path, faketime: Option<(&Path, &Path)>) -> Child {
    let mut c = Command::new(env!("CARGO_BIN_EXE_socpilot"));
    c.args(["run", "--config", config.to_str().unwrap()])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::from(std::fs::File::create(log).unwrap()));
    if let Some((lib, offset_file)) = faketime {
        c.env("LD_PRELOAD", lib)
            .env("FAKETIME_TIMESTAMP_FILE", offset_file)
            .env("FAKETIME_NO_CACHE", "1")
            .env("FAKETIME_DONT_FAKE_MONOTONIC", "1");
    }
    c.spawn().expect("socpilot starts")
}

/// (arrival, battery_remaining %, consumed mAh) of every BATTERY_STATUS.
type Reports = mpsc::Receiver<(Instant, i8, i32)>;

fn listen(gcs: Gcs, until: Instant) -> Reports {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        gcs.read_until(until, |h, m| {
            if let MavMessage::BATTERY_STATUS(b) = m
                && h.component_id == 180
            {
                let _ = tx.send((Instant::now(), b.battery_remaining, b.current_consumed));
            }
            false
        });
    });
    rx
}

/// Waits for `child` to exit after SIGTERM.
fn terminate(child: &mut Child) {
    // SAFETY: kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let deadline = Instant::now() + Duration::from_secs(10);
    while child.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "no exit after SIGTERM");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn wall_clock_steps_change_nothing_the_estimator_computes() {
    let Some(lib) = libfaketime() else {
        assert!(
            std::env::var_os("SOCPILOT_REQUIRE_FAKETIME").is_none(),
            "SOCPILOT_REQUIRE_FAKETIME is set but libfaketime is not installed"
        );
        eprintln!("libfaketime not installed (apt install faketime): clock-step test not run");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let offset = dir.path().join("faketime");
    std::fs::write(&offset, "+0\n").unwrap();
    let (gcs_a, gcs_b) = (Gcs::new(), Gcs::new());
    let (cfg_a, cfg_b) = (
        config(dir.path(), "stepped", &gcs_a),
        config(dir.path(), "reference", &gcs_b),
    );
    let (log_a, log_b) = (dir.path().join("a.log"), dir.path().join("b.log"));
    let t0 = Instant::now();
    let at = |s: u64| t0 + Duration::from_secs(s);
    let end = at(18);
    let mut a = start(&cfg_a, &log_a, Some((&lib, &offset)));
    let mut b = start(&cfg_b, &log_b, None);
    let rx_a = listen(gcs_a, end);
    let rx_b = listen(gcs_b, at(14));

    // The simulated load starts 10 s in. Step the wall clock a day ahead,
    // then three days back (before every save so far); at 14 s stop the
    // daemon while its clock reads three days ago and start it again on
    // the true time: three days "later" by the wall clock.
    let mut steps = vec![(at(4), "+1d"), (at(8), "-3d")];
    let mut restarted_at = None;
    let mut a_reports = Vec::new();
    while Instant::now() < end {
        if let Some(&(when, to)) = steps.first()
            && Instant::now() >= when
        {
            std::fs::write(&offset, format!("{to}\n")).unwrap();
            steps.remove(0);
        }
        if restarted_at.is_none() && Instant::now() >= at(14) {
            terminate(&mut a);
            terminate(&mut b);
            std::fs::write(&offset, "+0\n").unwrap();
            restarted_at = Some(Instant::now());
            a = start(&cfg_a, &dir.path().join("a2.log"), Some((&lib, &offset)));
        }
        while let Ok(r) = rx_a.try_recv() {
            a_reports.push(r);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    terminate(&mut a);
    let _ = b.wait(); // terminated at the restart
    a_reports.extend(rx_a.try_iter());
    let b_reports: Vec<_> = rx_b.try_iter().collect();
    let restart = restarted_at.unwrap();
    let (before, after): (Vec<&(Instant, i8, i32)>, Vec<_>) =
        a_reports.iter().partition(|r| r.0 < restart);

    // Telemetry never stopped while the clock jumped.
    let worst = before
        .windows(2)
        .map(|w| (w[1].0 - w[0].0).as_secs_f64())
        .fold(0.0, f64::max);
    assert!(before.len() > 40, "{} reports", before.len());
    assert!(worst < 1.0, "a {worst:.2} s gap in BATTERY_STATUS");

    // Through the steps it counted the same charge as the daemon on the
    // true clock.
    let (_, soc_a, mah_a) = **before.last().unwrap();
    let (_, soc_b, mah_b) = *b_reports.last().expect("reports from the reference");
    eprintln!("before the restart: stepped {soc_a} % {mah_a} mAh; reference {soc_b} % {mah_b} mAh");
    assert!(mah_b > 5, "the load never started: {mah_b} mAh");
    assert!(
        (mah_a - mah_b).abs() <= 2 + mah_b / 20,
        "consumed {mah_a} mAh against {mah_b} mAh"
    );
    assert!((i32::from(soc_a) - i32::from(soc_b)).abs() <= 1);

    // Started again three wall-clock days "after" its last save, it
    // resumed: the boot clock measured the true age, and the count goes
    // on from where it was.
    let log2 = std::fs::read_to_string(dir.path().join("a2.log")).unwrap();
    assert!(
        log2.contains("resumed the saved estimator state"),
        "no resume after the clock step:\n{log2}"
    );
    // (Before its first sample it says -1, "not counted".)
    let (_, _, first_after) = **after
        .iter()
        .find(|r| r.2 >= 0)
        .expect("counted reports after the restart");
    eprintln!("after the restart: {first_after} mAh");
    assert!(
        (first_after - mah_a).abs() <= 2,
        "the count restarted at {first_after} mAh, not {mah_a}"
    );
    for log in [&log_a, &log_b] {
        let text = std::fs::read_to_string(log).unwrap();
        assert!(!text.contains("panicked"), "{text}");
    }
}
