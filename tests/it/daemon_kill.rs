//! A kill -9 at any moment never leaves a corrupt state file: the real
//! binary, saving every 0.5 s, is SIGKILLed again and again at varied
//! moments after each start; after every kill the state file loads (or is
//! absent) and no temporary files pile up. A last start resumes and stops
//! cleanly on SIGTERM.

#![cfg(unix)]

use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;

/// The state file's name, and the prefix of the temporaries a save uses.
const STATE: &str = "state.json";
const TEMP_PREFIX: &str = ".state.json.";

/// Milliseconds from start to SIGKILL, spread over startup, the first
/// saves and steady running (saves every 500 ms).
const KILL_AFTER_MS: [u64; 15] = [
    37, 61, 89, 113, 149, 197, 241, 293, 347, 419, 487, 557, 631, 709, 800,
];

use crate::support::Gcs;

fn write_config(dir: &Path, state_dir: &Path, gcs: &Gcs) -> std::path::PathBuf {
    let config = dir.join("socpilot.toml");
    let state = state_dir.join(STATE);
    std::fs::write(
        &config,
        format!(
            "[sensor]\nsource = \"sim\"\n\
             [estimator]\nrest_time_s = 0.5\n\
             [mavlink]\nendpoints = [\"udpout:{}\"]\nbattery_status_hz = 5.0\n\
             [persistence]\nstate_file = {:?}\nsave_interval_s = 0.5\n",
            gcs.socket.local_addr().unwrap(),
            state.to_str().unwrap(),
        ),
    )
    .unwrap();
    config
}

fn start(config: &Path, log: Option<&Path>) -> Child {
    let stderr = match log {
        Some(p) => Stdio::from(std::fs::File::create(p).unwrap()),
        None => Stdio::null(),
    };
    Command::new(env!("CARGO_BIN_EXE_socpilot"))
        .args(["run", "--config", config.to_str().unwrap()])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(stderr)
        .spawn()
        .expect("socpilot starts")
}

/// The state directory's temporaries (an interrupted save's leftovers).
fn temporaries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n != STATE)
        .collect()
}

/// Polls `child` until it exits or `within` passes.
fn wait_exit(child: &mut Child, within: Duration) -> Option<std::process::ExitStatus> {
    let deadline = Instant::now() + within;
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return Some(s);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::yield_now();
    }
}

#[test]
fn kill_9_at_any_moment_never_corrupts_the_state_file() {
    let conf_dir = tempfile::tempdir().unwrap();
    let state_dir = tempfile::tempdir().unwrap();
    let path = state_dir.path().join(STATE);
    let gcs = Gcs::new();
    let config = write_config(conf_dir.path(), state_dir.path(), &gcs);

    // First run: until the first save has happened.
    let mut child = start(&config, None);
    let deadline = Instant::now() + Duration::from_secs(10);
    while !path.exists() {
        assert!(Instant::now() < deadline, "no state file within 10 s");
        assert!(child.try_wait().unwrap().is_none(), "socpilot exited");
        gcs.read_until(Instant::now() + Duration::from_millis(20), |_, _| false);
    }
    child.kill().unwrap();
    child.wait().unwrap();

    for (round, after_ms) in KILL_AFTER_MS.iter().enumerate() {
        let mut child = start(&config, None);
        let t0 = Instant::now();
        // Keep the socket drained while the daemon runs up to the kill.
        gcs.read_until(t0 + Duration::from_millis(*after_ms), |_, _| false);
        assert!(
            child.try_wait().unwrap().is_none(),
            "round {round}: socpilot exited before the kill"
        );
        child.kill().unwrap();
        let status = child.wait().unwrap();
        assert_eq!(status.signal(), Some(libc::SIGKILL), "round {round}");
        match socpilot::daemon::state::load(&path) {
            Ok(Some(s)) => assert_eq!(s.profile_name, "zippy-5000-4s", "round {round}"),
            Ok(None) => {}
            Err(e) => panic!("round {round}: killed after {after_ms} ms: corrupt state: {e}"),
        }
        // A save cut short may leave its temporary; the next save removes
        // it, so there is never more than one.
        let temps = temporaries(state_dir.path());
        assert!(
            temps.len() <= 1 && temps.iter().all(|n| n.starts_with(TEMP_PREFIX)),
            "round {round}: {temps:?}"
        );
    }

    // A last start: it takes up the saved state, sends BATTERY_STATUS with
    // a known SOC, and SIGTERM stops it cleanly with the state saved.
    let log = conf_dir.path().join("daemon.log");
    let mut child = start(&config, Some(&log));
    assert!(
        gcs.read_until(Instant::now() + Duration::from_secs(10), |_, m| {
            matches!(m, MavMessage::BATTERY_STATUS(b) if b.battery_remaining >= 0)
        })
        .is_some(),
        "no BATTERY_STATUS after the kills"
    );
    // SAFETY: signalling our own child, which has not been reaped.
    let pid = libc::pid_t::try_from(child.id()).unwrap();
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let status = wait_exit(&mut child, Duration::from_secs(5)).unwrap_or_else(|| {
        let _ = child.kill();
        panic!("no exit within 5 s of SIGTERM")
    });
    let text = std::fs::read_to_string(&log).unwrap();
    assert_eq!(status.code(), Some(0), "{text}");
    assert!(
        !text.contains("ignoring the saved state"),
        "the saved state was unreadable:\n{text}"
    );
    // Seconds old, same boot, the pack still at rest: it resumes.
    assert!(
        text.contains("resumed the saved estimator state"),
        "did not resume after the kills:\n{text}"
    );
    let saved = socpilot::daemon::state::load(&path)
        .unwrap()
        .expect("state saved at shutdown");
    assert_eq!(saved.profile_name, "zippy-5000-4s");
    assert_eq!(temporaries(state_dir.path()), Vec::<String>::new());
}
