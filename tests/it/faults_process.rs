//! Process faults (issue 7): the daemon SIGKILLed at random moments of a
//! simulated flight and restarted, against an uninterrupted twin.
//!
//! The pack must go on discharging while the daemon is dead, so it lives
//! outside the killed process: two identical fake autopilots in this test,
//! started on one clock origin, each hovering a point mass on a 22 Ah pack
//! (the paper's two maxamps-11000-4s in parallel), and two real `socpilot
//! run` binaries with `sensor.source = "mavlink"` (SOC from the autopilot's
//! SYS_STATUS voltage and current), one per autopilot. One is killed with
//! SIGKILL again and again, at seeded-random moments, and restarted on the
//! same state file after a seeded-random pause (systemd's RestartSec is
//! 2 s); the other runs throughout. After every kill the state file loads;
//! every restart resumes it (same boot, seconds old: resumed under load,
//! without a rested voltage); and the SOC of the killed one, from its state
//! file, stays within 0.5 pp of the twin's after each restart and at the
//! end.

#![cfg(unix)]

use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use socpilot::link::messages::CopterMode;
use socpilot::sim::autopilot::{AutopilotConfig, AutopilotCore, AutopilotSensors};
use socpilot::sim::endpoint::{Endpoint, EndpointConfig, Plant, PointMass};
use socpilot::units::Seconds;

use crate::support::{self, Autopilot};

const SEED: u64 = 7;
const KILLS: usize = 6;
/// When the autopilots arm and climb to a 3 m hover (simulated s).
const ARM_AT_S: f64 = 2.0;

/// The point mass, armed at [`ARM_AT_S`] in ALT_HOLD for a 3 m hover: the
/// same simulated moment for both autopilots, whatever the host does.
struct Hover {
    mass: PointMass,
    armed: bool,
}

impl Plant for Hover {
    fn step(&mut self, dt: f64, throttle: f64) -> AutopilotSensors {
        self.mass.step(dt, throttle)
    }

    fn drive(&mut self, now: Seconds, core: &mut AutopilotCore) {
        if !self.armed && now.0 >= ARM_AT_S {
            core.set_mode(now, CopterMode::AltHold);
            core.arm(now).expect("arms");
            core.set_altitude_target(3.0);
            self.armed = true;
        }
    }
}

fn write_config(dir: &Path, name: &str, autopilot: std::net::SocketAddr) -> (PathBuf, PathBuf) {
    let config = dir.join(format!("{name}.toml"));
    let state = dir.join(format!("{name}-state.json"));
    std::fs::write(
        &config,
        format!(
            "[battery]\nprofile = \"maxamps-11000-4s\"\npacks_parallel = 2\n\
             [estimator]\nrest_time_s = 0.5\n\
             [sensor]\nsource = \"mavlink\"\n\
             [mavlink]\nendpoints = [\"udpout:{autopilot}\"]\n\
             [persistence]\nstate_file = {:?}\nsave_interval_s = 0.5\n",
            state.to_str().unwrap(),
        ),
    )
    .unwrap();
    (config, state)
}

fn start(config: &Path, log: &Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_socpilot"))
        .args(["run", "--config", config.to_str().unwrap()])
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::from(std::fs::File::create(log).unwrap()))
        .spawn()
        .expect("socpilot starts")
}

/// SOC (%) and wall save time of the state file at `path`; panics if it
/// is unreadable (corrupt).
fn soc(path: &Path, what: &str) -> Option<(f64, f64)> {
    match socpilot::daemon::state::load(path) {
        Ok(Some(s)) => Some((
            s.estimator.soc_fraction().expect("a SOC in the state") * 100.0,
            s.saved_wall_unix_s,
        )),
        Ok(None) => None,
        Err(e) => panic!("{what}: corrupt state file: {e}"),
    }
}

fn wall_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

fn sigterm_and_wait(child: &mut Child, log: &Path) {
    // SAFETY: signalling our own child, which has not been reaped.
    let pid = libc::pid_t::try_from(child.id()).unwrap();
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            assert_eq!(
                s.code(),
                Some(0),
                "{}",
                std::fs::read_to_string(log).unwrap_or_default()
            );
            return;
        }
        assert!(Instant::now() < deadline, "no exit within 5 s of SIGTERM");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Waits until `path` holds a state saved after `since` (wall s).
fn wait_saved_after(path: &Path, since: f64, within: Duration, what: &str) -> (f64, f64) {
    let deadline = Instant::now() + within;
    loop {
        if let Some((soc, at)) = soc(path, what)
            && at > since
        {
            return (soc, at);
        }
        assert!(
            Instant::now() < deadline,
            "{what}: no save within {within:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn sigkill_during_a_flight_loses_no_more_than_half_a_point_of_soc() {
    let rt = support::runtime();
    let dir = tempfile::tempdir().unwrap();
    let origin = std::time::Instant::now();
    let mut autopilots = Vec::new();
    for _ in 0..2 {
        let endpoint = Endpoint::new(
            AutopilotCore::new(AutopilotConfig::default()),
            Hover {
                mass: PointMass::hexarotor(),
                armed: false,
            },
            EndpointConfig {
                origin: Some(origin),
                ..EndpointConfig::default()
            },
        )
        .unwrap();
        autopilots.push(Autopilot::spawn(&rt, support::udpin(), endpoint));
    }
    let (ref_config, ref_state) = write_config(dir.path(), "twin", autopilots[0].addr());
    let (config, state) = write_config(dir.path(), "killed", autopilots[1].addr());
    let ref_log = dir.path().join("twin.log");
    let mut twin = start(&ref_config, &ref_log);
    let mut log = dir.path().join("killed-0.log");
    let mut child = start(&config, &log);
    let mut logs = vec![log.clone()];

    // Both have rested-voltage SOCs before the take-off.
    let t0 = wall_s();
    wait_saved_after(&ref_state, t0, Duration::from_secs(10), "twin");
    wait_saved_after(&state, t0, Duration::from_secs(10), "killed");
    // Airborne and settled in the hover before the first kill.
    let airborne = Duration::from_secs_f64(ARM_AT_S + 3.0);
    std::thread::sleep(airborne.saturating_sub(origin.elapsed()));
    let seed = std::env::var("SOCPILOT_FAULT_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(SEED);
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut diffs = Vec::new();
    let mut dead_total = 0.0;
    for k in 0..KILLS {
        // Up for a random while (startup included in the first tenth of a
        // second of some), then killed at an arbitrary point of its cycle.
        let up = rng.random_range(1.2..3.5);
        let dead = rng.random_range(0.1..2.0);
        std::thread::sleep(Duration::from_secs_f64(up));
        // The comparison before the kill: both states as last saved.
        let (s_killed, at_killed) = soc(&state, "killed").expect("saved");
        let (s_twin, at_twin) = soc(&ref_state, "twin").expect("saved");
        assert!(
            child.try_wait().unwrap().is_none(),
            "kill {k}: it exited by itself"
        );
        child.kill().unwrap();
        let status = child.wait().unwrap();
        assert_eq!(status.signal(), Some(libc::SIGKILL), "kill {k}");
        let killed_at = wall_s();
        // The state file after the kill: never corrupt.
        soc(&state, &format!("after kill {k}")).expect("a state file");
        diffs.push((s_killed - s_twin, at_killed - at_twin));
        std::thread::sleep(Duration::from_secs_f64(dead));
        log = dir.path().join(format!("killed-{}.log", k + 1));
        child = start(&config, &log);
        logs.push(log.clone());
        dead_total += wall_s() - killed_at;
        eprintln!(
            "kill {k}: after {up:.2} s up, dead {dead:.2} s; SOC before it {s_killed:.3} % vs \
             twin {s_twin:.3} % (saves {:.2} s apart)",
            at_killed - at_twin
        );
    }
    // A last stretch, then both stop cleanly and save.
    let restarted = wall_s();
    wait_saved_after(&state, restarted, Duration::from_secs(10), "killed, last");
    std::thread::sleep(Duration::from_secs(2));
    sigterm_and_wait(&mut child, &log);
    sigterm_and_wait(&mut twin, &ref_log);
    drop(autopilots);
    let (s_killed, at_killed) = soc(&state, "killed, final").unwrap();
    let (s_twin, at_twin) = soc(&ref_state, "twin, final").unwrap();
    let final_diff = s_killed - s_twin;
    // Every restart took up the saved state under load.
    let mut resumed = 0;
    for (i, l) in logs.iter().enumerate().skip(1) {
        let text = std::fs::read_to_string(l).unwrap();
        if text.contains("resumed the saved estimator state") {
            resumed += 1;
        } else {
            panic!("restart {i} did not resume:\n{text}");
        }
        assert!(
            !text.contains("ignoring the saved state"),
            "restart {i}:\n{text}"
        );
    }
    let worst = diffs
        .iter()
        .skip(1)
        .map(|d| d.0.abs())
        .fold(final_diff.abs(), f64::max);
    eprintln!(
        "final: killed {s_killed:.3} %, twin {s_twin:.3} % (saves {:.2} s apart): {final_diff:+.3} pp \
         after {KILLS} kills, {dead_total:.1} s dead in all; per kill {diffs:?}",
        at_killed - at_twin
    );
    eprintln!(
        "FIGURES sigkill (seed {seed}): injected {KILLS}, crashes 0 (of the survivors), corrupt state files 0, \
         restarts resumed {resumed}/{KILLS}, worst SOC gap {worst:.3} pp, final {final_diff:+.3} pp"
    );
    assert!(
        worst <= 0.5,
        "SOC {worst:.3} pp away from the uninterrupted run"
    );
}
