//! The real daemon against the fake autopilot over UDP on loopback: ids and
//! heartbeats, BATTERY_STATUS, the RC override and its safety gates, the
//! double-compensation refusal, persistence across a restart.

use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;
use socpilot::config::SensorSource;
use socpilot::config::Settings;
use socpilot::control::ThrustMode;
use socpilot::link::messages::CopterMode;
use socpilot::sim::autopilot::AutopilotConfig;
use socpilot::sim::endpoint::Listen;

use crate::support::{self, Autopilot, Daemon, Gcs, overriding, releasing, says};

/// [`support::settings`], keeping the state in `state` (saved every 0.5 s).
fn settings(
    mode: ThrustMode,
    endpoints: Vec<String>,
    state: Option<std::path::PathBuf>,
) -> Settings {
    let mut s = support::settings(mode, endpoints);
    s.config.persistence.state_file = state;
    s.config.persistence.save_interval_s = 0.5;
    s
}

/// The fake autopilot and the runtime it (and the daemon) run on.
struct Rig {
    ap: Autopilot,
    runtime: tokio::runtime::Runtime,
}

/// The fake autopilot on a loopback UDP port, its configuration changed by
/// `params`.
fn autopilot(params: impl FnOnce(&mut AutopilotConfig)) -> Rig {
    autopilot_on(support::udpin(), params)
}

/// The fake autopilot on `listen`.
fn autopilot_on(listen: Listen, params: impl FnOnce(&mut AutopilotConfig)) -> Rig {
    let runtime = support::runtime();
    let mut cfg = AutopilotConfig::default();
    params(&mut cfg);
    let ap = Autopilot::start(&runtime, listen, cfg);
    Rig { ap, runtime }
}

impl Rig {
    /// The daemon's settings in `mode`, sending to the autopilot and to
    /// `gcs`, without a state file.
    fn settings(&self, mode: ThrustMode, gcs: &Gcs) -> Settings {
        settings(mode, vec![self.ap.endpoint(), gcs.endpoint()], None)
    }

    /// The daemon with `s`, on the rig's runtime.
    fn start_daemon(&self, s: Settings) -> Daemon {
        support::start_daemon(&self.runtime, s)
    }

    /// The daemon with `s` on a simulated chip of the test's own; returns
    /// the chip's fault control too.
    fn start_on_chip(&self, s: Settings) -> (Daemon, socpilot::sim::ad7997::SimControl) {
        let (chip, control) = chip(&s);
        let daemon = support::start_daemon_in(
            &self.runtime,
            s,
            socpilot::daemon::service::Runtime {
                samples: Some(socpilot::daemon::service::sample_bus(chip)),
                ephemeral: true,
                ..Default::default()
            },
        );
        (daemon, control)
    }

    /// Disarms the autopilot (forced, as in the air).
    fn disarm(&self) {
        self.ap.controller.with_core(|c, now| {
            let _ = c.disarm(now, true);
        });
    }
}

/// After a disarm the daemon must hand the throttle back and keep off it:
/// a release within 2 s, then not one override for 500 ms (none may follow
/// on a stale "armed"). `how` names the link the disarm came over.
fn assert_released_after_disarm(gcs: &Gcs, how: &str) {
    let released = gcs.wait_for(Duration::from_secs(2), |_, m| releasing(m));
    assert!(released.is_some(), "no release after the disarm {how}");
    let t0 = Instant::now();
    let late = gcs.wait_for(Duration::from_millis(500), |_, m| overriding(m));
    assert!(
        late.is_none(),
        "override after disarm ({:?} later)",
        t0.elapsed()
    );
}

#[test]
fn heartbeats_and_battery_status_from_the_right_ids() {
    let rig = autopilot(|_| {});
    let gcs = Gcs::new();
    let daemon = rig.start_daemon(rig.settings(ThrustMode::Off, &gcs));
    for (component, mav_type) in [
        (
            191u8,
            mavlink::dialects::common::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        ),
        (180u8, mavlink::dialects::common::MavType::MAV_TYPE_BATTERY),
    ] {
        let hb = gcs.wait_for(Duration::from_secs(5), |h, m| {
            h.component_id == component && matches!(m, MavMessage::HEARTBEAT(_))
        });
        let Some((h, MavMessage::HEARTBEAT(hb))) = hb else {
            panic!("no heartbeat from {component}")
        };
        assert_eq!(h.system_id, 1);
        assert_eq!(hb.mavtype, mav_type);
        assert_eq!(
            hb.autopilot,
            mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_INVALID
        );
    }
    // A BATTERY_STATUS once SOC is known (after the rest time): a full 4S
    // pack, about 16.8 V in voltages[0], the rest UINT16_MAX.
    let bs = gcs.wait_for(Duration::from_secs(10), |h, m| {
        h.component_id == 180
            && matches!(m, MavMessage::BATTERY_STATUS(b) if b.battery_remaining >= 0)
    });
    let Some((_, MavMessage::BATTERY_STATUS(b))) = bs else {
        panic!("no BATTERY_STATUS")
    };
    assert!(
        (16_000..=17_000).contains(&b.voltages[0]),
        "{:?}",
        b.voltages
    );
    assert!(b.voltages[1..].iter().all(|&v| v == u16::MAX));
    assert!(b.battery_remaining >= 95, "{}", b.battery_remaining);
    daemon.stop(&rig.runtime);
}

#[test]
fn rc_override_only_while_armed_and_released_cleanly() {
    let rig = autopilot(|c| c.params.sysid_mygcs = 1);
    let gcs = Gcs::new();
    let daemon = rig.start_daemon(rig.settings(ThrustMode::Rc, &gcs));
    // Disarmed: no override at all.
    assert!(
        gcs.wait_for(Duration::from_secs(2), |_, m| matches!(
            m,
            MavMessage::RC_CHANNELS_OVERRIDE(_)
        ))
        .is_none(),
        "override while disarmed"
    );
    rig.ap.arm_stabilize();
    let Some((_, MavMessage::RC_CHANNELS_OVERRIDE(o))) =
        gcs.wait_for(Duration::from_secs(5), |_, m| overriding(m))
    else {
        panic!("no override when armed")
    };
    assert!((1100..=1900).contains(&o.chan3_raw), "{}", o.chan3_raw);
    assert_eq!(o.chan1_raw, u16::MAX, "other channels are ignored, never 0");
    // Disarm: the override stops (within a control period or two) and the
    // channel is released.
    let mut status = rig.ap.status.clone();
    rig.disarm();
    rig.runtime.block_on(status.wait_for(|s| !s.armed)).unwrap();
    assert_released_after_disarm(&gcs, "over UDP");
    daemon.stop(&rig.runtime);
}

#[test]
fn double_compensation_is_refused() {
    let rig = autopilot(|c| {
        c.params.sysid_mygcs = 1;
        c.params.mot_bat_volt_max = 16.8;
    });
    let gcs = Gcs::new();
    let daemon = rig.start_daemon(rig.settings(ThrustMode::Rc, &gcs));
    rig.ap.arm_stabilize();
    let warning = gcs.wait_for(Duration::from_secs(5), |_, m| {
        says(m, "double compensation")
    });
    assert!(warning.is_some(), "no STATUSTEXT about double compensation");
    assert!(
        gcs.wait_for(Duration::from_secs(2), |_, m| overriding(m))
            .is_none(),
        "override despite the autopilot's own compensation"
    );
    daemon.stop(&rig.runtime);
}

#[test]
fn state_is_saved_on_shutdown_and_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("state.json");
    let rig = autopilot(|_| {});
    let gcs = Gcs::new();
    // The daemon on the state file until it reports a SOC, then shut down.
    let run_until_soc = || {
        let daemon = rig.start_daemon(settings(
            ThrustMode::Off,
            vec![rig.ap.endpoint(), gcs.endpoint()],
            Some(path.clone()),
        ));
        assert!(
            gcs.wait_for(
                Duration::from_secs(10),
                |_, m| matches!(m, MavMessage::BATTERY_STATUS(b) if b.battery_remaining >= 0)
            )
            .is_some()
        );
        daemon.stop(&rig.runtime);
    };
    run_until_soc();
    let saved = socpilot::daemon::state::load(&path)
        .unwrap()
        .expect("state saved at shutdown");
    assert_eq!(saved.profile_name, "zippy-5000-4s");
    // A corrupt file is reported and ignored: the daemon still starts.
    std::fs::write(&path, b"{ not json").unwrap();
    run_until_soc();
    assert!(
        socpilot::daemon::state::load(&path).unwrap().is_some(),
        "rewritten"
    );
}

#[test]
fn a_bad_config_exits_78_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[mavlink]\nsystem_id = 0\n").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_socpilot"))
        .args(["run", "--config", path.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(78));
    assert!(String::from_utf8_lossy(&out.stderr).contains("mavlink.system_id"));
}

#[test]
fn setpoint_mode_streams_thrust_only_in_guided() {
    let rig = autopilot(|c| {
        c.params.guid_options = 8;
        c.params.guid_timeout_s = 0.5;
    });
    let gcs = Gcs::new();
    let daemon = rig.start_daemon(rig.settings(ThrustMode::Setpoint, &gcs));
    let thrust = |m: &MavMessage| matches!(m, MavMessage::SET_ATTITUDE_TARGET(_));
    rig.ap.controller.with_core(|c, now| {
        c.set_mode(now, CopterMode::AltHold);
        let _ = c.arm(now);
        c.set_altitude_target(3.0);
    });
    // Armed in ALT_HOLD: not the mode set-point mode needs.
    assert!(
        gcs.wait_for(Duration::from_secs(2), |_, m| thrust(m))
            .is_none()
    );
    rig.ap
        .controller
        .with_core(|c, now| c.set_mode(now, CopterMode::GuidedNoGps));
    let Some((h, MavMessage::SET_ATTITUDE_TARGET(t))) =
        gcs.wait_for(Duration::from_secs(5), |_, m| thrust(m))
    else {
        panic!("no SET_ATTITUDE_TARGET in GUIDED_NOGPS")
    };
    assert_eq!((h.system_id, h.component_id), (1, 191));
    assert!((0.0..=0.9).contains(&t.thrust), "{}", t.thrust);
    // The autopilot flies on socpilot's thrust.
    let mut status = rig.ap.status.clone();
    rig.runtime
        .block_on(status.wait_for(|s| s.source == socpilot::sim::autopilot::ThrottleSource::Guided))
        .unwrap();
    daemon.stop(&rig.runtime);
}

#[test]
fn feedforward_writes_the_hover_parameter_in_small_steps() {
    // Through socpilot's ArduPilot script (the fake runs its model): the
    // value is set without a save, and the vehicle's own comes back when
    // the daemon stops.
    let rig = autopilot(|c| c.params.mot_thst_hover = 0.45);
    let gcs = Gcs::new();
    let daemon = rig.start_daemon(rig.settings(ThrustMode::Feedforward, &gcs));
    rig.ap.controller.with_core(|c, now| {
        c.set_mode(now, CopterMode::AltHold);
        let _ = c.arm(now);
    });
    let sent = gcs.wait_for(
        Duration::from_secs(8),
        |_, m| matches!(m, MavMessage::NAMED_VALUE_FLOAT(v) if &v.name[..] == b"SOCP_HOVER"),
    );
    let Some((_, MavMessage::NAMED_VALUE_FLOAT(v))) = sent else {
        panic!("no SOCP_HOVER")
    };
    // From the autopilot's 0.45 towards base 0.5 × kb, at most 0.01 a write.
    assert!(v.value > 0.45 && v.value <= 0.4601, "{}", v.value);
    let mut status = rig.ap.status.clone();
    rig.runtime
        .block_on(status.wait_for(|s| s.hover_thrust > 0.455))
        .unwrap();
    daemon.stop(&rig.runtime);
    rig.runtime
        .block_on(status.wait_for(|s| (s.hover_thrust - 0.45).abs() < 1e-6))
        .unwrap();
    assert_eq!(param_saves(&rig), 0, "the script never saves");
}

/// The crash path: the real binary, SIGKILLed while its hover value is
/// applied, sends nothing more; the script gives the vehicle its own value
/// back after its timeout, and nothing was ever saved.
#[cfg(unix)]
#[test]
fn a_killed_daemons_hover_value_is_given_back_by_the_script() {
    let rig = autopilot(|c| c.params.mot_thst_hover = 0.45);
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("socpilot.toml");
    std::fs::write(
        &config,
        format!(
            "[sensor]\nsource = \"sim\"\n\
             [estimator]\nrest_time_s = 0.5\n\
             [sampling]\nrate_hz = 100.0\n\
             [thrust]\nmode = \"feedforward\"\n\
             [mavlink]\nendpoints = [{:?}]\n",
            rig.ap.endpoint()
        ),
    )
    .unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_socpilot"))
        .args(["run", "--config", config.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("socpilot starts");
    rig.ap.controller.with_core(|c, now| {
        c.set_mode(now, CopterMode::AltHold);
        let _ = c.arm(now);
    });
    let mut status = rig.ap.status.clone();
    let applied = rig.runtime.block_on(async {
        tokio::time::timeout(
            Duration::from_secs(15),
            status.wait_for(|s| s.hover_thrust > 0.455),
        )
        .await
        .is_ok_and(|r| r.is_ok())
    });
    if !applied {
        let _ = child.kill();
        panic!("socpilot's hover value never applied");
    }
    child.kill().expect("SIGKILL");
    let _ = child.wait();
    let killed_at = Instant::now();
    let back = rig.runtime.block_on(async {
        tokio::time::timeout(
            Duration::from_secs(8),
            status.wait_for(|s| (s.hover_thrust - 0.45).abs() < 1e-6),
        )
        .await
        .is_ok_and(|r| r.is_ok())
    });
    assert!(back, "the own value back after the script's timeout");
    let back_after = killed_at.elapsed();
    // Not before the script's SOCP_TIMEOUT (5 s, less the last value's age).
    assert!(back_after > Duration::from_secs(1), "{back_after:?}");
    assert_eq!(param_saves(&rig), 0);
}

#[test]
fn feedforward_by_param_set_when_asked_for() {
    let rig = autopilot(|c| c.params.mot_thst_hover = 0.45);
    let gcs = Gcs::new();
    let mut s = rig.settings(ThrustMode::Feedforward, &gcs);
    s.config.thrust.feedforward.via = socpilot::control::FeedforwardVia::ParamSet;
    let daemon = rig.start_daemon(s);
    rig.ap.controller.with_core(|c, now| {
        c.set_mode(now, CopterMode::AltHold);
        let _ = c.arm(now);
    });
    let set = gcs.wait_for(Duration::from_secs(6), |_, m| {
        matches!(m, MavMessage::PARAM_SET(_))
    });
    let Some((_, MavMessage::PARAM_SET(p))) = set else {
        panic!("no PARAM_SET")
    };
    let name = String::from_utf8_lossy(&p.param_id.to_vec())
        .trim_end_matches('\0')
        .to_string();
    assert_eq!(name, "MOT_THST_HOVER");
    assert!(
        p.param_value > 0.45 && p.param_value <= 0.4601,
        "{}",
        p.param_value
    );
    let mut status = rig.ap.status.clone();
    rig.runtime
        .block_on(status.wait_for(|s| s.hover_thrust > 0.455))
        .unwrap();
    daemon.stop(&rig.runtime);
    assert!(param_saves(&rig) >= 1);
}

/// The fake autopilot's count of parameter writes saved to storage.
fn param_saves(rig: &Rig) -> u64 {
    let (tx, rx) = std::sync::mpsc::channel();
    rig.ap.controller.with_core(move |c, _| {
        let _ = tx.send(c.param_saves());
    });
    rx.recv_timeout(Duration::from_secs(5))
        .expect("the autopilot answers")
}

#[test]
fn a_lost_autopilot_stops_the_override() {
    let rig = autopilot(|c| c.params.sysid_mygcs = 1);
    let gcs = Gcs::new();
    let mut s = rig.settings(ThrustMode::Rc, &gcs);
    s.config.mavlink.heartbeat_timeout_ms = 1000;
    let daemon = rig.start_daemon(s);
    rig.ap.arm_stabilize();
    assert!(
        gcs.wait_for(Duration::from_secs(5), |_, m| overriding(m))
            .is_some()
    );
    // The autopilot goes away: no heartbeat any more.
    let stopped_at = Instant::now();
    rig.ap.stop(&rig.runtime);
    // Overrides stop within the heartbeat timeout plus a control period or
    // two, with a STATUSTEXT saying why.
    let why = gcs.wait_for(Duration::from_secs(3), |_, m| says(m, "override off"));
    assert!(why.is_some(), "no STATUSTEXT on release");
    let released_after = stopped_at.elapsed();
    assert!(
        released_after < Duration::from_millis(1500),
        "{released_after:?}"
    );
    assert!(
        gcs.wait_for(Duration::from_millis(500), |_, m| overriding(m))
            .is_none()
    );
    daemon.stop(&rig.runtime);
}

#[test]
fn the_autopilot_power_module_can_be_the_sensor() {
    let rig = autopilot(|_| {});
    let gcs = Gcs::new();
    let mut s = rig.settings(ThrustMode::Off, &gcs);
    s.config.sensor.source = SensorSource::Mavlink;
    let daemon = rig.start_daemon(s);
    // The point-mass plant's pack at rest: about 16.8 V, reported from
    // SYS_STATUS and not stale (asked for at 20 Hz).
    let bs = gcs.wait_for(Duration::from_secs(10), |h, m| {
        h.component_id == 180
            && matches!(m, MavMessage::BATTERY_STATUS(b) if b.battery_remaining >= 0
                && b.charge_state == mavlink::dialects::common::MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK)
    });
    let Some((_, MavMessage::BATTERY_STATUS(b))) = bs else {
        panic!("no fresh BATTERY_STATUS from SYS_STATUS")
    };
    assert!(
        (15_500..=17_000).contains(&b.voltages[0]),
        "{:?}",
        b.voltages
    );
    daemon.stop(&rig.runtime);
}

/// A simulated AD7997 on a full pack at rest, with its fault switch.
fn chip(
    s: &Settings,
) -> (
    socpilot::sim::ad7997::SimAd7997<std::sync::Arc<socpilot::hw::clock::ManualClock>>,
    socpilot::sim::ad7997::SimControl,
) {
    use socpilot::sim::ad7997::{SimAd7997, SimPack, sensor_chain};
    let pack = SimPack::new(
        &s.profile,
        socpilot::battery::model::Mismatch::NONE,
        1.0,
        socpilot::units::Seconds(0.0),
        Box::new(|_| 0.0),
    );
    let chain = sensor_chain(&s.config.adc, &socpilot::sim::sensors::SensorModel::ideal());
    let clock = std::sync::Arc::new(socpilot::hw::clock::ManualClock::new(0.0));
    SimAd7997::new(&s.config.adc, chain, pack, clock, 1)
}

/// The daemon in RC mode on a simulated chip of the test's own, the
/// autopilot armed and the override flowing: where the sensor-fault tests
/// start from. Returns the chip's fault control too.
fn overriding_on_a_sim_chip() -> (Rig, Gcs, support::Daemon, socpilot::sim::ad7997::SimControl) {
    let rig = autopilot(|c| c.params.sysid_mygcs = 1);
    let gcs = Gcs::new();
    let (daemon, control) = rig.start_on_chip(rig.settings(ThrustMode::Rc, &gcs));
    rig.ap.arm_stabilize();
    assert!(
        gcs.wait_for(Duration::from_secs(5), |_, m| overriding(m))
            .is_some(),
        "no override on a healthy sensor"
    );
    (rig, gcs, daemon, control)
}

/// Waits (2 s at most) for the RC channel's release after a fault at
/// `fault_at`: how long after it the last override command and the
/// release came.
fn release_after(gcs: &Gcs, fault_at: Instant) -> (Duration, Duration) {
    let mut last_command = fault_at;
    let release = gcs.wait_for(Duration::from_secs(2), |_, m| {
        if overriding(m) {
            last_command = Instant::now();
        }
        releasing(m)
    });
    assert!(release.is_some(), "the RC channel was not released");
    (last_command.duration_since(fault_at), fault_at.elapsed())
}

#[test]
fn a_dead_sensor_stops_the_override_and_it_comes_back() {
    use socpilot::sim::ad7997::Fault;
    let (rig, gcs, daemon, control) = overriding_on_a_sim_chip();
    // The chip stops answering: the data turn stale 100 ms after the last
    // good sample, and the override must stop within 100 ms of that.
    control.inject(Fault::NoAcknowledge, None);
    let (stopped_after, released_after) = release_after(&gcs, Instant::now());
    eprintln!("last command {stopped_after:?}, release {released_after:?} after the sensor died");
    assert!(
        stopped_after <= Duration::from_millis(200),
        "commands went on {stopped_after:?} after the sensor died"
    );
    // No command while the sensor is dead; a STATUSTEXT says why.
    let mut said_stale = false;
    let late = gcs.wait_for(Duration::from_millis(600), |_, m| {
        if let MavMessage::STATUSTEXT(t) = m {
            let text = String::from_utf8_lossy(&t.text.to_vec()).to_string();
            said_stale |= text.contains("stale");
        }
        overriding(m)
    });
    assert!(late.is_none(), "override on stale data");
    // BATTERY_STATUS says the data are bad (not a silent last value).
    let bs = gcs.wait_for(Duration::from_secs(2), |h, m| {
        h.component_id == 180 && matches!(m, MavMessage::BATTERY_STATUS(_))
    });
    let Some((_, MavMessage::BATTERY_STATUS(b))) = bs else {
        panic!("no BATTERY_STATUS while stale")
    };
    assert_ne!(
        b.charge_state,
        mavlink::dialects::common::MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
        "{b:?}"
    );
    // The chip answers again: the sampler recovers by itself and the
    // override resumes.
    control.clear_faults();
    let back = gcs.wait_for(Duration::from_secs(5), |_, m| {
        if let MavMessage::STATUSTEXT(t) = m {
            let text = String::from_utf8_lossy(&t.text.to_vec()).to_string();
            said_stale |= text.contains("stale");
        }
        overriding(m)
    });
    assert!(back.is_some(), "no override after the sensor came back");
    assert!(said_stale, "no STATUSTEXT about stale data");
    daemon.stop(&rig.runtime);
}

/// Set-point mode over real sockets: a dead sensor makes the daemon hand
/// the vehicle to the pilot's ALT_HOLD with DO_SET_MODE (the autopilot's
/// HEARTBEAT confirms it), and once the sensor has answered again for
/// `safety.reengage_after_s` the daemon puts it back into GUIDED_NOGPS and
/// streams thrust again.
#[test]
fn a_dead_sensor_in_setpoint_mode_hands_the_vehicle_back_and_takes_it_again() {
    use socpilot::sim::ad7997::Fault;
    let rig = autopilot(|c| {
        c.params.guid_options = 8;
        c.params.guid_timeout_s = 0.5;
    });
    let gcs = Gcs::new();
    let mut s = rig.settings(ThrustMode::Setpoint, &gcs);
    s.config.safety.reengage_after_s = 1.0;
    let (daemon, control) = rig.start_on_chip(s);
    rig.ap.controller.with_core(|c, now| {
        c.set_mode(now, CopterMode::AltHold);
        let _ = c.arm(now);
        c.set_altitude_target(3.0);
    });
    rig.ap
        .controller
        .with_core(|c, now| c.set_mode(now, CopterMode::GuidedNoGps));
    let thrust = |m: &MavMessage| matches!(m, MavMessage::SET_ATTITUDE_TARGET(_));
    assert!(
        gcs.wait_for(Duration::from_secs(5), |_, m| thrust(m))
            .is_some(),
        "no set-point in GUIDED_NOGPS"
    );
    let set_mode = |m: &MavMessage, mode: CopterMode| {
        matches!(m, MavMessage::COMMAND_LONG(c)
            if c.command == mavlink::dialects::common::MavCmd::MAV_CMD_DO_SET_MODE
                && c.param2 == mode.custom_mode() as f32)
    };
    control.inject(Fault::NoAcknowledge, None);
    let fault_at = Instant::now();
    assert!(
        gcs.wait_for(Duration::from_secs(2), |_, m| set_mode(
            m,
            CopterMode::AltHold
        ))
        .is_some(),
        "no DO_SET_MODE to ALT_HOLD"
    );
    eprintln!(
        "DO_SET_MODE ALT_HOLD {:?} after the sensor died",
        fault_at.elapsed()
    );
    let mut status = rig.ap.status.clone();
    rig.runtime
        .block_on(status.wait_for(|s| s.mode == CopterMode::AltHold))
        .unwrap();
    let mut handed = false;
    let confirmed = gcs.wait_for(Duration::from_secs(3), |_, m| {
        handed |= says(m, "handed the vehicle to ALT_HOLD");
        handed
    });
    assert!(confirmed.is_some(), "no STATUSTEXT confirming the handover");
    control.clear_faults();
    let cleared = Instant::now();
    assert!(
        gcs.wait_for(Duration::from_secs(6), |_, m| set_mode(
            m,
            CopterMode::GuidedNoGps
        ))
        .is_some(),
        "not taken back into GUIDED_NOGPS"
    );
    let back = cleared.elapsed();
    assert!(
        back >= Duration::from_secs(1),
        "back after {back:?}, before the hysteresis"
    );
    assert!(
        gcs.wait_for(Duration::from_secs(3), |_, m| thrust(m))
            .is_some(),
        "no set-point after the return"
    );
    rig.runtime
        .block_on(status.wait_for(|s| s.source == socpilot::sim::autopilot::ThrottleSource::Guided))
        .unwrap();
    daemon.stop(&rig.runtime);
}

/// A device holding SCL low blocks the sampler inside its I2C transfer for
/// a whole driver timeout, so no sample, good or bad, reaches the service:
/// only the service's own staleness check can stop the override, and it
/// must within the same bound as for a dead sensor.
#[test]
fn a_hung_i2c_bus_stops_the_override_while_the_sampler_is_still_blocked() {
    use socpilot::sim::ad7997::Fault;
    let (rig, gcs, daemon, control) = overriding_on_a_sim_chip();
    // Each transfer now blocks for 1.5 s before it fails.
    let hang = Duration::from_millis(1500);
    control.inject(
        Fault::Hang {
            wall_ms: hang.as_millis() as u32,
        },
        None,
    );
    let (stopped_after, released_after) = release_after(&gcs, Instant::now());
    eprintln!("last command {stopped_after:?}, release {released_after:?} after the bus hung");
    assert!(
        released_after < hang,
        "released only after {released_after:?}: the first failed transfer did it, not the staleness check"
    );
    assert!(
        stopped_after <= Duration::from_millis(200),
        "commands went on {stopped_after:?} after the bus hung"
    );
    // The bus frees itself: the sampler's next transfer works and the
    // override resumes.
    control.clear_faults();
    let back = gcs.wait_for(Duration::from_secs(10), |_, m| overriding(m));
    assert!(back.is_some(), "no override after the bus came back");
    daemon.stop(&rig.runtime);
}

#[test]
fn the_override_reaches_the_autopilot_over_a_serial_cable() {
    use socpilot::sim::autopilot::ThrottleSource;
    // The companion's UART and the autopilot's TELEM port, joined by a
    // null-modem cable made of two pseudo-terminals.
    let cable = support::NullModem::new();
    let rig = autopilot_on(
        Listen::bind(&format!("serial:{}:921600", cable.b)).unwrap(),
        |c| c.params.sysid_mygcs = 1,
    );
    let gcs = Gcs::new();
    let daemon = rig.start_daemon(settings(
        ThrustMode::Rc,
        vec![format!("serial:{}:921600", cable.a), gcs.endpoint()],
        None,
    ));
    // The autopilot's heartbeat crossed the cable: the daemon knows it and
    // asked for its sag-compensation parameters, so a STATUSTEXT about the
    // connection is not needed; arm and wait for the override to arrive.
    rig.ap.arm_stabilize();
    let mut status = rig.ap.status.clone();
    let got = rig.runtime.block_on(async {
        tokio::time::timeout(
            Duration::from_secs(10),
            // Drop the watch guard at once: holding it would block the
            // fake autopilot's next status update.
            async {
                status
                    .wait_for(|s| s.source == ThrottleSource::RcOverride)
                    .await
                    .map(|_| ())
            },
        )
        .await
    });
    assert!(
        matches!(got, Ok(Ok(_))),
        "the autopilot never flew on the serial override: {:?}",
        *rig.ap.status.borrow()
    );
    // Disarm: the heartbeat saying so crosses the cable, and the release
    // comes back within 100 ms of it (plus one heartbeat period at most).
    rig.disarm();
    assert_released_after_disarm(&gcs, "over serial");
    daemon.stop(&rig.runtime);
}
