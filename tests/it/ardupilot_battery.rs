//! socpilot as ArduCopter's battery 1 through the Lua bridge
//! (BATT_MONITOR = 29): the real daemon and the fake ArduCopter, which runs
//! the script's battery half and ArduPilot's monitor and battery failsafe
//! on it, over loopback UDP in real time. At boot (no state file) there is
//! no failsafe and no false low or critical, and arming waits for
//! socpilot's battery; a socpilot killed and restarted in the air with its
//! state file trips nothing; a socpilot gone for good ends in ArduPilot's
//! "missing" failsafe, which takes no action (docs/ardupilot.md).

use std::sync::mpsc;
use std::time::{Duration, Instant};

use socpilot::control::ThrustMode;
use socpilot::link::messages::CopterMode;
use socpilot::sim::autopilot::{AutopilotConfig, AutopilotCore, AutopilotStatus, BatteryFailsafe};

use crate::support::{self, Autopilot};

/// Long enough for a loaded machine; a broken test fails rather than hangs.
const DEADLINE: Duration = Duration::from_secs(30);

struct Rig {
    runtime: tokio::runtime::Runtime,
    ap: Autopilot,
    dir: tempfile::TempDir,
}

impl Rig {
    /// The fake ArduCopter with BATT_MONITOR 29 and battery failsafes that
    /// land on a low or critical SOC (a false one would show).
    fn new() -> Self {
        let runtime = support::runtime();
        let mut cfg = AutopilotConfig::default();
        let p = &mut cfg.params;
        p.batt_monitor = 29;
        p.batt_low_mah = 0.2 * p.batt_capacity_mah;
        p.batt_crt_mah = 0.1 * p.batt_capacity_mah;
        p.batt_fs_low_act = 1;
        p.batt_fs_crt_act = 1;
        let ap = Autopilot::start(&runtime, support::udpin(), cfg);
        Self {
            runtime,
            ap,
            dir: tempfile::tempdir().unwrap(),
        }
    }

    /// socpilot with a state file (absent at the first start) saved every
    /// 0.5 s.
    fn daemon(&self) -> support::Daemon {
        let mut s = support::settings(ThrustMode::Off, vec![self.ap.endpoint()]);
        s.config.persistence.state_file = Some(self.dir.path().join("state.json"));
        s.config.persistence.save_interval_s = 0.5;
        support::start_daemon(&self.runtime, s)
    }

    fn on_core<T: Send + 'static>(
        &self,
        f: impl FnOnce(&mut AutopilotCore, socpilot::units::Seconds) -> T + Send + 'static,
    ) -> T {
        let (tx, rx) = mpsc::channel();
        assert!(self.ap.controller.with_core(move |c, now| {
            let _ = tx.send(f(c, now));
        }));
        rx.recv_timeout(DEADLINE).expect("the endpoint runs")
    }

    fn wait_status(&self, what: &str, f: impl FnMut(&AutopilotStatus) -> bool) -> AutopilotStatus {
        let mut status = self.ap.status.clone();
        self.runtime.block_on(async {
            *tokio::time::timeout(DEADLINE, status.wait_for(f))
                .await
                .unwrap_or_else(|_| panic!("timed out waiting for {what}"))
                .unwrap()
        })
    }

    fn fly(&self, seconds: f64) {
        let t0 = self.ap.status.borrow().now.0;
        self.wait_status("simulated time", |s| s.now.0 >= t0 + seconds);
    }

    /// Battery 1 as ArduPilot holds it: (voltage, healthy, failsafe).
    fn battery(&self) -> (f64, bool, BatteryFailsafe) {
        self.on_core(|c, _| c.monitor_battery().expect("BATT_MONITOR 29"))
    }

    /// Waits until socpilot's battery is in and healthy.
    fn wait_healthy(&self) {
        let deadline = Instant::now() + DEADLINE;
        while !self.battery().1 {
            assert!(Instant::now() < deadline, "socpilot's battery never came");
            self.fly(0.1);
        }
    }

    /// Armed in ALT_HOLD and hovering at 3 m.
    fn take_off(&self) {
        self.on_core(|c, now| {
            c.set_mode(now, CopterMode::AltHold);
            c.arm(now).expect("arms on socpilot's battery");
            c.set_altitude_target(3.0);
        });
        self.wait_status("the climb", |s| s.altitude_m > 2.8);
    }

    /// `seconds` of flight, battery 1 healthy and no failsafe throughout.
    fn fly_untroubled(&self, seconds: f64, what: &str) {
        let t0 = self.ap.status.borrow().now.0;
        while self.ap.status.borrow().now.0 < t0 + seconds {
            let (v, healthy, fs) = self.battery();
            assert!(healthy && v > 10.0, "{what}: battery 1 {v} V, unhealthy");
            assert_eq!(fs, BatteryFailsafe::None, "{what}");
            assert_eq!(self.on_core(|c, _| c.failsafe_mode()), None, "{what}");
            self.fly(0.1);
        }
    }
}

/// Boot without a state file: unhealthy and arming refused until
/// socpilot's battery is in, then no failsafe and no false low or
/// critical; socpilot killed in the air and back (with its state file)
/// after systemd's RestartSec of 2 s: healthy throughout, nothing trips.
#[test]
fn boot_and_a_restart_in_the_air_trip_nothing() {
    let rig = Rig::new();
    let refused = rig.on_core(|c, now| c.arm(now).map_err(|e| e.to_string()));
    assert_eq!(refused, Err("PreArm: Battery 1 unhealthy".to_string()));
    let daemon = rig.daemon();
    rig.wait_healthy();
    rig.fly_untroubled(2.0, "on the ground after boot");
    rig.take_off();
    rig.fly_untroubled(2.0, "hovering");
    let state = rig.dir.path().join("state.json");
    let deadline = Instant::now() + DEADLINE;
    while !state.exists() {
        assert!(Instant::now() < deadline, "no state file saved");
        rig.fly(0.1);
    }
    // SIGKILL, systemd's RestartSec = 2 s, the same state file.
    daemon.kill(&rig.runtime);
    rig.fly_untroubled(2.0, "socpilot down");
    let daemon = rig.daemon();
    rig.fly_untroubled(6.0, "socpilot restarted");
    let s = rig.ap.status.borrow().to_owned();
    assert!(s.armed && s.mode == CopterMode::AltHold);
    assert!((s.altitude_m - 3.0).abs() < 0.3, "{} m", s.altitude_m);
    daemon.stop(&rig.runtime);
}

/// socpilot stopped for good in the air: healthy for SOCP_TIMEOUT (5 s),
/// then unhealthy with the last figures, then after ArduPilot's 5 s the
/// "missing" failsafe, which takes no action: still armed, still in its
/// mode, hovering. On the ground the unhealthy battery refuses arming.
#[test]
fn socpilot_gone_for_good_is_the_missing_failsafe_without_an_action() {
    let rig = Rig::new();
    let daemon = rig.daemon();
    rig.wait_healthy();
    rig.take_off();
    rig.fly_untroubled(1.0, "hovering");
    daemon.stop(&rig.runtime);
    rig.fly_untroubled(4.0, "within SOCP_TIMEOUT");
    rig.fly(2.0);
    let (v, healthy, fs) = rig.battery();
    assert!(!healthy && v > 10.0, "unhealthy with the last voltage: {v}");
    assert_eq!(fs, BatteryFailsafe::None, "not yet missing");
    rig.fly(5.0);
    assert_eq!(rig.battery().2, BatteryFailsafe::Unhealthy);
    assert_eq!(rig.on_core(|c, _| c.failsafe_mode()), None, "no action");
    let s = rig.ap.status.borrow().to_owned();
    assert!(s.armed && s.mode == CopterMode::AltHold);
    assert!((s.altitude_m - 3.0).abs() < 0.3, "{} m", s.altitude_m);
    // The pilot lands and disarms; the battery refuses the next arming.
    rig.on_core(|c, _| c.set_altitude_target(0.0));
    rig.wait_status("the landing", |s| s.altitude_m < 0.2);
    rig.fly(1.0);
    let refused = rig.on_core(|c, now| {
        c.disarm(now, false).expect("disarms on the ground");
        c.arm(now).map_err(|e| e.to_string())
    });
    assert_eq!(refused, Err("PreArm: Battery 1 unhealthy".to_string()));
}
