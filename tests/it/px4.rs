//! socpilot against the fake autopilot's PX4 flavour: the real daemon and
//! the fake PX4 over loopback UDP, a ground station's commands to each
//! (the pilot's mode changes go to the autopilot's MAVLink handler, its
//! DO_CHANGE_ALTITUDE over UDP to the daemon). PX4 accepts OFFBOARD only
//! while set-points already flow, so socpilot streams the autopilot's own
//! thrust before the switch; without that stream the switch is refused.
//! And the BATTERY_STATUS socpilot sends, as PX4's receiver and failsafe
//! take it.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use mavlink::dialects::common::{MavCmd, MavMessage, MavResult};
use socpilot::control::ThrustMode;
use socpilot::link::ids::{ComponentId, Identity, SystemId};
use socpilot::link::messages::{
    self as msgs, PX4_AUTO_LAND_CUSTOM_MODE, PX4_AUTO_LOITER_CUSTOM_MODE, PX4_AUTO_RTL_CUSTOM_MODE,
    PX4_AUTO_TAKEOFF_CUSTOM_MODE, PX4_OFFBOARD_CUSTOM_MODE, PX4_POSCTL_CUSTOM_MODE,
};
use socpilot::sim::autopilot::{
    AutopilotConfig, AutopilotCore, AutopilotParams, AutopilotStatus, Firmware, ThrottleSource,
    WARNING_CRITICAL,
};

use crate::support::{self, Autopilot, Gcs, says};
use socpilot::config::Config;

const AP: Identity = Identity::new(SystemId(1), ComponentId::AUTOPILOT);
const PILOT: Identity = Identity::new(SystemId::GCS, ComponentId::MISSION_PLANNER);
/// Long enough for a loaded machine; a broken test fails rather than hangs.
const DEADLINE: Duration = Duration::from_secs(30);

/// The fake PX4 set up as docs/px4.md says (COM_OF_LOSS_T 0.5 s so
/// socpilot may engage, BAT1_SOURCE 1 so socpilot's battery is its
/// battery, COM_FLTT_LOW_ACT 0 as PX4 drops socpilot's time remaining), on
/// its runtime.
struct Rig {
    runtime: tokio::runtime::Runtime,
    ap: Autopilot,
    gcs: Gcs,
}

impl Rig {
    fn new(params: impl FnOnce(&mut AutopilotParams)) -> Self {
        Self::with_config(|c| params(&mut c.params))
    }

    fn with_config(config: impl FnOnce(&mut AutopilotConfig)) -> Self {
        let runtime = support::runtime();
        let mut cfg = AutopilotConfig {
            firmware: Firmware::Px4,
            ..AutopilotConfig::default()
        };
        cfg.params.com_of_loss_t_s = 0.5;
        cfg.params.bat1_source = 1;
        cfg.params.com_fltt_low_act = 0;
        config(&mut cfg);
        let ap = Autopilot::start(&runtime, support::udpin(), cfg);
        Self {
            runtime,
            ap,
            gcs: Gcs::new(),
        }
    }

    fn daemon(
        &self,
        mode: ThrustMode,
        f: impl FnOnce(&mut socpilot::config::Settings),
    ) -> support::Daemon {
        let mut s = support::settings(mode, vec![self.ap.endpoint(), self.gcs.endpoint()]);
        f(&mut s);
        support::start_daemon(&self.runtime, s)
    }

    /// Runs `f` on the fake PX4's core; returns what it gives back.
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

    /// The pilot's DO_SET_MODE, as a ground station's message to the
    /// autopilot: its COMMAND_ACK result.
    fn pilot_selects(&self, custom_mode: u32) -> MavResult {
        let msg = msgs::do_set_px4_mode(AP, custom_mode);
        self.on_core(move |c, now| {
            c.handle(now, &PILOT.header(), &msg)
                .into_iter()
                .find_map(|m| match m {
                    MavMessage::COMMAND_ACK(a) => Some(a.result),
                    _ => None,
                })
                .expect("a COMMAND_ACK")
        })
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

    fn status(&self) -> AutopilotStatus {
        *self.ap.status.borrow()
    }

    /// Armed and taken off in AUTO.TAKEOFF; holding in AUTO.LOITER.
    fn take_off(&self) {
        self.on_core(|c, now| {
            c.arm(now).expect("arms");
            c.set_px4_mode(now, PX4_AUTO_TAKEOFF_CUSTOM_MODE).unwrap();
        });
        self.wait_status("the take-off", |s| {
            s.px4_mode == Some(PX4_AUTO_LOITER_CUSTOM_MODE)
        });
    }

    /// Waits until simulated time has moved on by `seconds`.
    fn fly(&self, seconds: f64) -> AutopilotStatus {
        let t0 = self.status().now.0;
        self.wait_status("simulated time", |s| s.now.0 >= t0 + seconds)
    }

    /// The ground station's STATUSTEXT containing `what`, within `within`.
    fn heard(&self, within: Duration, what: &str) -> bool {
        self.gcs.wait_for(within, |_, m| says(m, what)).is_some()
    }

    /// A SET_ATTITUDE_TARGET from socpilot within `within`.
    fn setpoint_within(&self, within: Duration) -> Option<f32> {
        match self.gcs.wait_for(within, |_, m| {
            matches!(m, MavMessage::SET_ATTITUDE_TARGET(_))
        }) {
            Some((_, MavMessage::SET_ATTITUDE_TARGET(t))) => Some(t.thrust),
            _ => None,
        }
    }

    /// Sends `msg` to the daemon from the ground station's socket, to the
    /// address the daemon's datagrams come from.
    fn to_daemon(&self, msg: &MavMessage) {
        let mut buf = [0u8; 2048];
        let deadline = Instant::now() + DEADLINE;
        let from = loop {
            assert!(Instant::now() < deadline, "nothing from the daemon");
            if let Ok((_, addr)) = self.gcs.socket.recv_from(&mut buf) {
                break addr;
            }
        };
        let mut bytes = Vec::new();
        mavlink::write_v2_msg(&mut bytes, PILOT.header(), msg).unwrap();
        self.gcs.socket.send_to(&bytes, from).unwrap();
    }
}

/// The whole PX4 sequence: nothing streamed on the ground; take-off in
/// AUTO.TAKEOFF; once airborne socpilot streams the autopilot's own thrust
/// (PX4 flies none of it); the pilot's switch to OFFBOARD is accepted and
/// socpilot holds, then climbs to a DO_CHANGE_ALTITUDE target; the pilot
/// takes the vehicle back with POSCTL and the stream stops; later the
/// pilot may select OFFBOARD again; AUTO.LAND and the disarm stop it.
#[test]
fn the_pilot_switches_a_px4_into_offboard_and_back() {
    let rig = Rig::new(|_| {});
    let daemon = rig.daemon(ThrustMode::Setpoint, |_| {});
    // socpilot's battery reaches PX4 (the link is up) before anything else.
    rig.wait_for_external_battery();
    assert!(
        rig.setpoint_within(Duration::from_millis(1500)).is_none(),
        "a set-point on the ground"
    );

    rig.take_off();
    assert!(rig.heard(Duration::from_secs(5), "OFFBOARD ready"));
    rig.fly(2.0);
    let streamed = rig.latest_setpoint().expect("pre-stream");
    let s = rig.status();
    assert_eq!(s.source, ThrottleSource::OwnLoop, "PX4 flies its own loop");
    assert!(
        (f64::from(streamed) - s.throttle).abs() < 0.03,
        "streamed {streamed}, the autopilot flies {}",
        s.throttle
    );

    assert_eq!(
        rig.pilot_selects(PX4_OFFBOARD_CUSTOM_MODE),
        MavResult::MAV_RESULT_ACCEPTED
    );
    rig.wait_status("socpilot's thrust flown", |s| {
        s.px4_mode == Some(PX4_OFFBOARD_CUSTOM_MODE) && s.source == ThrottleSource::Guided
    });
    assert!(rig.heard(Duration::from_secs(3), "override on"));
    // The hold: no jump at the switch, the take-off altitude kept.
    let held = rig.fly(5.0);
    assert_eq!(held.px4_mode, Some(PX4_OFFBOARD_CUSTOM_MODE));
    assert!(
        (held.altitude_m - 2.5).abs() < 0.3,
        "{} m in the hold",
        held.altitude_m
    );

    rig.to_daemon(&msgs::command_long(
        Identity::new(SystemId(1), ComponentId::ONBOARD_COMPUTER),
        MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE,
        [4.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ));
    let ack = rig.gcs.wait_for(Duration::from_secs(3), |_, m| {
        matches!(m, MavMessage::COMMAND_ACK(a) if a.command == MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE)
    });
    assert!(
        matches!(ack, Some((_, MavMessage::COMMAND_ACK(ref a))) if a.result == MavResult::MAV_RESULT_ACCEPTED),
        "{ack:?}"
    );
    let climbed = rig.wait_status("the climb to 4 m", |s| (s.altitude_m - 4.0).abs() < 0.15);
    assert_eq!(climbed.px4_mode, Some(PX4_OFFBOARD_CUSTOM_MODE));
    assert_eq!(climbed.source, ThrottleSource::Guided);

    // The pilot takes it back: socpilot releases, asks nothing, and the
    // stream stops for safety.reengage_after_s (3 s).
    assert_eq!(
        rig.pilot_selects(PX4_POSCTL_CUSTOM_MODE),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(rig.heard(Duration::from_secs(3), "override off"));
    let released = Instant::now();
    let late = rig.gcs.wait_for(Duration::from_millis(1500), |_, m| {
        matches!(m, MavMessage::SET_ATTITUDE_TARGET(_))
            || matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE)
    });
    assert!(
        late.is_none(),
        "{late:?} {:?} after the release",
        released.elapsed()
    );
    assert_eq!(rig.status().px4_mode, Some(PX4_POSCTL_CUSTOM_MODE));

    // Back after the pause: the pilot may select OFFBOARD again.
    assert!(rig.setpoint_within(Duration::from_secs(5)).is_some());
    // The autopilot's copy of that datagram may still be on its way.
    rig.fly(0.3);
    assert_eq!(
        rig.pilot_selects(PX4_OFFBOARD_CUSTOM_MODE),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(rig.heard(Duration::from_secs(3), "override on"));

    // Landing: the stream stops with the disarm on the ground.
    assert_eq!(
        rig.pilot_selects(PX4_AUTO_LAND_CUSTOM_MODE),
        MavResult::MAV_RESULT_ACCEPTED
    );
    rig.wait_status("the landing", |s| !s.armed);
    // What was in flight when it touched down drains first.
    rig.gcs.wait_for(Duration::from_millis(300), |_, _| false);
    assert!(
        rig.setpoint_within(Duration::from_millis(1500)).is_none(),
        "a set-point after the landing"
    );
    daemon.stop(&rig.runtime);
}

impl Rig {
    /// Waits until PX4 has socpilot's battery with a known SOC (PX4 reads
    /// an unknown one, −1, as −1 %: an emergency that refuses arming).
    fn wait_for_external_battery(&self) {
        let deadline = Instant::now() + DEADLINE;
        while self.on_core(|c, _| c.external_battery().is_none_or(|e| e.remaining < 0.0)) {
            assert!(
                Instant::now() < deadline,
                "socpilot's BATTERY_STATUS never came"
            );
            self.fly(0.1);
        }
    }

    /// The newest set-point socpilot has sent (what is queued is read
    /// first, then half a second more).
    fn latest_setpoint(&self) -> Option<f32> {
        let mut last = None;
        self.gcs.wait_for(Duration::from_millis(500), |_, m| {
            if let MavMessage::SET_ATTITUDE_TARGET(t) = m {
                last = Some(t.thrust);
            }
            false
        });
        last
    }
}

/// Without socpilot's stream (telemetry only) PX4 refuses OFFBOARD, as
/// the real one did.
#[test]
fn without_the_stream_px4_refuses_offboard() {
    let rig = Rig::new(|_| {});
    let daemon = rig.daemon(ThrustMode::Off, |_| {});
    rig.wait_for_external_battery();
    rig.take_off();
    rig.fly(2.0);
    assert_eq!(
        rig.pilot_selects(PX4_OFFBOARD_CUSTOM_MODE),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    assert_eq!(rig.status().px4_mode, Some(PX4_AUTO_LOITER_CUSTOM_MODE));
    daemon.stop(&rig.runtime);
}

/// MC_BAT_SCALE_EN = 1 (PX4's own sag compensation): socpilot says why it
/// refuses, streams nothing, so OFFBOARD stays refused.
#[test]
fn mc_bat_scale_en_refuses_the_override_and_the_stream() {
    let rig = Rig::new(|p| p.mc_bat_scale_en = true);
    let daemon = rig.daemon(ThrustMode::Setpoint, |_| {});
    rig.wait_for_external_battery();
    assert!(
        rig.heard(DEADLINE, "MC_BAT_SCALE_EN = 1"),
        "no STATUSTEXT naming MC_BAT_SCALE_EN"
    );
    rig.take_off();
    assert!(
        rig.setpoint_within(Duration::from_secs(2)).is_none(),
        "streamed with MC_BAT_SCALE_EN on"
    );
    assert_eq!(
        rig.pilot_selects(PX4_OFFBOARD_CUSTOM_MODE),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED
    );
    daemon.stop(&rig.runtime);
}

/// Feed-forward on PX4: there is no script to set MPC_THR_HOVER without
/// saving it, and every PARAM_SET is saved, so socpilot refuses unless
/// `thrust.feedforward.via = "param_set"` asks for it, says why, and sends
/// no hover value at all, armed and flying.
#[test]
fn feed_forward_is_refused_on_px4_unless_param_set_is_asked_for() {
    let rig = Rig::new(|_| {});
    let daemon = rig.daemon(ThrustMode::Feedforward, |_| {});
    assert!(
        rig.heard(DEADLINE, "feed-forward refused: PX4 saves"),
        "no STATUSTEXT saying why"
    );
    rig.wait_for_external_battery();
    rig.take_off();
    let hover = rig.gcs.wait_for(Duration::from_secs(3), |_, m| {
        matches!(m, MavMessage::PARAM_SET(_))
            || matches!(m, MavMessage::NAMED_VALUE_FLOAT(v) if &v.name[..] == b"SOCP_HOVER")
    });
    assert!(hover.is_none(), "a hover value sent: {hover:?}");
    daemon.stop(&rig.runtime);
}

/// `thrust.enter_offboard`: socpilot asks for OFFBOARD itself after a
/// second of its stream in AUTO.LOITER (not during the take-off), once:
/// after the pilot's POSCTL it does not ask again.
#[test]
fn enter_offboard_requests_it_once_per_flight() {
    let rig = Rig::new(|_| {});
    let daemon = rig.daemon(ThrustMode::Setpoint, |s| {
        s.config.thrust.enter_offboard = true
    });
    rig.wait_for_external_battery();
    rig.on_core(|c, now| {
        c.arm(now).expect("arms");
        c.set_px4_mode(now, PX4_AUTO_TAKEOFF_CUSTOM_MODE).unwrap();
    });
    // Not asked during the take-off (AUTO.TAKEOFF is no entry mode): the
    // take-off ends in AUTO.LOITER, and socpilot switches it from there.
    let loiter = rig.wait_status("the take-off", |s| {
        s.px4_mode == Some(PX4_AUTO_LOITER_CUSTOM_MODE)
            || s.px4_mode == Some(PX4_OFFBOARD_CUSTOM_MODE)
    });
    assert_eq!(loiter.px4_mode, Some(PX4_AUTO_LOITER_CUSTOM_MODE));
    rig.wait_status("socpilot's OFFBOARD", |s| {
        s.px4_mode == Some(PX4_OFFBOARD_CUSTOM_MODE)
    });
    assert!(rig.heard(Duration::from_secs(3), "asking for OFFBOARD"));
    assert!(rig.heard(Duration::from_secs(3), "override on"));
    assert_eq!(
        rig.pilot_selects(PX4_POSCTL_CUSTOM_MODE),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(rig.heard(Duration::from_secs(3), "override off"));
    // The stream comes back after the pause; no request with it.
    assert!(rig.setpoint_within(Duration::from_secs(6)).is_some());
    let asked = rig.gcs.wait_for(
        Duration::from_secs(2),
        |_, m| matches!(m, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE),
    );
    assert!(asked.is_none(), "asked again: {asked:?}");
    assert_eq!(rig.status().px4_mode, Some(PX4_POSCTL_CUSTOM_MODE));
    daemon.stop(&rig.runtime);
}

/// socpilot's BATTERY_STATUS as PX4's receiver takes it: the pack voltage
/// is the sum of `voltages[]`, the remaining fraction sets the warning,
/// and COM_LOW_BAT_ACT acts on it (here: return at critical). No sockets:
/// the message socpilot builds, handed to the fake PX4's handler.
#[test]
fn px4_battery_failsafes_act_on_socpilots_soc() {
    use socpilot::battery::estimator::{ChargeState, Estimate, Faults, SocStatus};
    use socpilot::link::telemetry::{self, BatteryReport, DataHealth};
    use socpilot::units::{Amps, Percent, Seconds, Volts};
    let settings = socpilot::config::Config::defaults();
    let estimate = |soc: f64| Estimate {
        t: Seconds(0.0),
        status: SocStatus::Tracking,
        soc: Percent(soc),
        soc_std: Percent(1.0),
        consumed_mah: 4000.0,
        energy_wh: 60.0,
        ocv: Volts(15.2),
        r_internal_ohm: 0.02,
        current_bias: Amps(0.0),
        volts: Volts(14.8),
        amps: Amps(20.0),
        time_remaining_s: Some(300.0),
        charge_state: ChargeState::Ok,
        faults: Faults::empty(),
    };
    let socpilot_says = |e: &Estimate, data| {
        telemetry::battery_status(&BatteryReport {
            id: 0,
            estimate: e,
            profile: &settings.profile,
            cell_volts: None,
            data,
            temperature: None,
        })
    };
    let mut cfg = AutopilotConfig {
        firmware: Firmware::Px4,
        ..AutopilotConfig::default()
    };
    cfg.params.bat1_source = 1;
    cfg.params.com_fltt_low_act = 0;
    cfg.params.com_low_bat_act = 3;
    let mut core = AutopilotCore::new(cfg);
    let battery = Identity::new(SystemId(1), ComponentId::BATTERY);
    let mut plant = socpilot::sim::endpoint::PointMass::hexarotor();
    let mut t = 0.0;
    let mut throttle = 0.0;
    let mut fly = |core: &mut AutopilotCore, seconds: f64, msg: &MavMessage| {
        use socpilot::sim::endpoint::Plant;
        for k in 0..(seconds / 0.005) as usize {
            t += 0.005;
            if k % 100 == 0 {
                core.handle(Seconds(t), &battery.header(), msg);
            }
            let s = plant.step(0.005, throttle);
            throttle = core.step(Seconds(t), 0.005, &s);
            core.telemetry(Seconds(t));
        }
    };
    let ok = socpilot_says(&estimate(60.0), DataHealth::Fresh);
    core.handle(Seconds(0.0), &battery.header(), &ok);
    let e = core.external_battery().unwrap().clone();
    assert!((e.voltage_v - 14.8).abs() < 1e-3, "{e:?}");
    assert!((e.remaining - 0.60).abs() < 1e-9 && (e.current_a - 20.0).abs() < 1e-9);
    assert_eq!(e.discharged_mah, 4000.0);
    // Stale data: the voltage goes (0 V to PX4), the SOC stays; PX4 drops
    // the FAILED charge state, so no failsafe follows from it.
    core.handle(
        Seconds(0.0),
        &battery.header(),
        &socpilot_says(&estimate(60.0), DataHealth::Stale),
    );
    let e = core.external_battery().unwrap().clone();
    assert_eq!(e.voltage_v, 0.0);
    assert_eq!(e.warning, socpilot::sim::autopilot::WARNING_NONE);
    // Flying, socpilot's SOC falls below BAT_CRIT_THR (7 %): PX4 returns.
    core.arm(Seconds(0.0)).unwrap();
    core.set_px4_mode(Seconds(0.0), PX4_AUTO_TAKEOFF_CUSTOM_MODE)
        .unwrap();
    fly(&mut core, 20.0, &ok);
    assert_eq!(core.px4_mode(), Some(PX4_AUTO_LOITER_CUSTOM_MODE));
    fly(
        &mut core,
        2.0,
        &socpilot_says(&estimate(6.4), DataHealth::Fresh),
    );
    assert_eq!(core.battery_warning(), WARNING_CRITICAL);
    assert_eq!(core.px4_mode(), Some(PX4_AUTO_RTL_CUSTOM_MODE));
}

/// PX4 and socpilot boot together, socpilot without a state file and with
/// the default rest time: socpilot sends no BATTERY_STATUS until it knows
/// the SOC, so PX4 never reads the "unknown" −1 as −1 % (an emergency that
/// powers a disarmed PX4 off 60 s later, irrevocably). Then a take-off and
/// a hover without a failsafe.
#[test]
fn px4_and_socpilot_boot_together_without_an_emergency_or_a_failsafe() {
    let rig = Rig::new(|_| {});
    let daemon = rig.daemon(ThrustMode::Setpoint, |s| {
        s.config.estimator.rest_time_s = Config::defaults().config.estimator.rest_time_s;
        assert!(s.config.persistence.state_file.is_none());
    });
    // Every reading PX4 takes, from the first: never an emergency.
    let deadline = Instant::now() + DEADLINE;
    loop {
        let (reading, shutdown) =
            rig.on_core(|c, _| (c.external_battery().cloned(), c.shutdown_at()));
        assert_eq!(shutdown, None, "PX4 asked to power off: {reading:?}");
        if let Some(e) = reading {
            assert!(e.remaining > 0.5, "PX4's first reading: {e:?}");
            assert_ne!(e.warning, socpilot::sim::autopilot::WARNING_EMERGENCY);
            break;
        }
        assert!(
            Instant::now() < deadline,
            "socpilot's BATTERY_STATUS never came"
        );
        rig.fly(0.05);
    }
    rig.take_off();
    let hover = rig.fly(10.0);
    assert!(hover.armed);
    assert_eq!(
        hover.px4_mode,
        Some(PX4_AUTO_LOITER_CUSTOM_MODE),
        "no failsafe"
    );
    assert!(
        (hover.altitude_m - 2.5).abs() < 0.3,
        "{} m",
        hover.altitude_m
    );
    assert_eq!(rig.on_core(|c, _| c.shutdown_at()), None);
    daemon.stop(&rig.runtime);
}

/// PX4's remaining-flight-time failsafe acts on a time of 0 for socpilot's
/// battery: with COM_FLTT_LOW_ACT 3 (PX4's default) the vehicle returns
/// right after take-off. socpilot says so at connection and at arming.
#[test]
fn socpilot_warns_of_px4s_remaining_flight_time_trap() {
    let rig = Rig::new(|p| p.com_fltt_low_act = 3);
    let daemon = rig.daemon(ThrustMode::Off, |_| {});
    assert!(
        rig.heard(DEADLINE, "PX4 ignores socpilot"),
        "said at connection"
    );
    rig.wait_for_external_battery();
    rig.on_core(|c, now| {
        c.arm(now).expect("arms");
        c.set_px4_mode(now, PX4_AUTO_TAKEOFF_CUSTOM_MODE).unwrap();
    });
    assert!(
        rig.heard(Duration::from_secs(5), "PX4 ignores socpilot"),
        "said at arming"
    );
    // As PX4 does: the return a few seconds after take-off.
    rig.wait_status("the return", |s| {
        s.px4_mode == Some(PX4_AUTO_RTL_CUSTOM_MODE)
    });
    daemon.stop(&rig.runtime);
}

/// A parameter changed after socpilot read it, without socpilot's link
/// hearing of it (PX4 answers a ground station's PARAM_SET on that
/// station's link): socpilot reads its parameters again, so a fixed
/// COM_OF_LOSS_T lets the override engage without a restart, and one made
/// too long again releases it, hands the vehicle back and says why.
#[test]
fn a_parameter_changed_from_the_ground_is_followed() {
    let rig = Rig::new(|p| p.com_of_loss_t_s = 2.0);
    let daemon = rig.daemon(ThrustMode::Setpoint, |_| {});
    assert!(rig.heard(DEADLINE, "COM_OF_LOSS_T = 2 s"));
    rig.wait_for_external_battery();
    rig.take_off();
    assert!(
        rig.setpoint_within(Duration::from_secs(2)).is_none(),
        "streamed with COM_OF_LOSS_T too long"
    );
    // Set from elsewhere: no PARAM_VALUE reaches socpilot.
    rig.on_core(|c, _| {
        c.set_param(&msgs::params::COM_OF_LOSS_T, 0.5).unwrap();
    });
    assert!(
        rig.heard(Duration::from_secs(15), "OFFBOARD ready"),
        "the fix seen on the next read"
    );
    rig.fly(1.0);
    assert_eq!(
        rig.pilot_selects(PX4_OFFBOARD_CUSTOM_MODE),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(rig.heard(Duration::from_secs(3), "override on"));
    // Made too long again while engaged: released and handed back.
    rig.on_core(|c, _| {
        c.set_param(&msgs::params::COM_OF_LOSS_T, 3.0).unwrap();
    });
    assert!(rig.heard(Duration::from_secs(15), "COM_OF_LOSS_T = 3 s"));
    let back = rig.wait_status("the handover", |s| {
        s.px4_mode != Some(PX4_OFFBOARD_CUSTOM_MODE)
    });
    assert_eq!(
        back.px4_mode,
        Some(PX4_AUTO_LOITER_CUSTOM_MODE),
        "the mode before OFFBOARD"
    );
    assert!(back.armed);
    daemon.stop(&rig.runtime);
}

/// A vehicle without RC: PX4 refuses ALTCTL (the `alt_hold` fallback), so
/// socpilot hands it to AUTO.LOITER instead of leaving it to PX4's
/// offboard-loss fallback, which sinks in POSCTL without RC.
#[test]
fn without_rc_a_refused_fallback_becomes_auto_loiter() {
    let rig = Rig::with_config(|c| c.rc_receiver = false);
    let daemon = rig.daemon(ThrustMode::Setpoint, |s| {
        s.config.safety.fallback_mode = socpilot::config::FallbackMode::AltHold;
    });
    rig.wait_for_external_battery();
    rig.take_off();
    assert!(rig.heard(Duration::from_secs(5), "OFFBOARD ready"));
    rig.fly(1.0);
    assert_eq!(
        rig.pilot_selects(PX4_OFFBOARD_CUSTOM_MODE),
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert!(rig.heard(Duration::from_secs(3), "override on"));
    let engaged = rig.fly(2.0);
    // PX4's own sag compensation turned on: socpilot must let go.
    rig.on_core(|c, _| {
        c.set_param(&msgs::params::MC_BAT_SCALE_EN, 1.0).unwrap();
    });
    assert!(rig.heard(Duration::from_secs(15), "no RC?"));
    let back = rig.wait_status("the handover", |s| {
        s.px4_mode == Some(PX4_AUTO_LOITER_CUSTOM_MODE)
    });
    assert!(back.armed);
    let later = rig.fly(5.0);
    assert_eq!(later.px4_mode, Some(PX4_AUTO_LOITER_CUSTOM_MODE));
    assert!(
        (later.altitude_m - engaged.altitude_m).abs() < 0.4,
        "{} m, held at {} m",
        later.altitude_m,
        engaged.altitude_m
    );
    daemon.stop(&rig.runtime);
}

/// socpilot killed in the air and restarted by systemd (RestartSec 2 s)
/// with its state file: PX4 hears its battery again within its 5 s, so the
/// battery never goes unhealthy and nothing trips. Then socpilot gone for
/// good: after 5 s PX4's "Battery unhealthy", a warning only: the vehicle
/// flies on in its mode (docs/px4.md, case by case).
#[test]
fn a_px4_rides_out_a_socpilot_restart_and_only_warns_when_it_is_gone() {
    let rig = Rig::new(|_| {});
    let dir = tempfile::tempdir().unwrap();
    let state = dir.path().join("state.json");
    let with_state = |s: &mut socpilot::config::Settings| {
        s.config.persistence.state_file = Some(state.clone());
        s.config.persistence.save_interval_s = 0.5;
    };
    let daemon = rig.daemon(ThrustMode::Off, with_state);
    rig.wait_for_external_battery();
    rig.take_off();
    let deadline = Instant::now() + DEADLINE;
    while !state.exists() {
        assert!(Instant::now() < deadline, "no state file saved");
        rig.fly(0.1);
    }
    daemon.kill(&rig.runtime);
    let t0 = rig.status().now.0;
    rig.fly(2.0);
    let daemon = rig.daemon(ThrustMode::Off, with_state);
    // socpilot's next reading, a resumed SOC (no rest needed).
    let deadline = Instant::now() + DEADLINE;
    while rig.on_core(move |c, _| c.external_battery().is_none_or(|e| e.at < t0 + 2.0)) {
        assert!(
            Instant::now() < deadline,
            "socpilot's battery did not come back"
        );
        assert!(
            !rig.on_core(|c, _| c.battery_unhealthy()),
            "unhealthy in the restart"
        );
        rig.fly(0.05);
    }
    let back = rig.on_core(|c, _| c.external_battery().cloned()).unwrap();
    assert!(back.at - t0 < 5.0, "back after {} s", back.at - t0);
    assert!(back.remaining > 0.5, "{back:?}");
    for _ in 0..30 {
        assert!(!rig.on_core(|c, _| c.battery_unhealthy()));
        rig.fly(0.1);
    }
    let s = rig.status();
    assert!(s.armed && s.px4_mode == Some(PX4_AUTO_LOITER_CUSTOM_MODE));
    // Gone for good.
    daemon.stop(&rig.runtime);
    rig.fly(6.0);
    assert!(rig.on_core(|c, _| c.battery_unhealthy()));
    let s = rig.fly(3.0);
    assert!(s.armed, "a warning, no action");
    assert_eq!(s.px4_mode, Some(PX4_AUTO_LOITER_CUSTOM_MODE));
    assert!((s.altitude_m - 2.5).abs() < 0.3, "{} m", s.altitude_m);
}
