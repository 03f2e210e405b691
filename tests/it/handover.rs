//! The override's releases and engagements in set-point mode, against the
//! fake ArduCopter: the vehicle is handed to a mode that flies itself
//! (DO_SET_MODE, confirmed by HEARTBEAT) and not left on a stale set-point,
//! re-engagement waits for the fault to stay clear and stops after
//! `safety.max_releases`, and every engagement starts from the autopilot's
//! own thrust.

use mavlink::dialects::common::{MavCmd, MavMessage};
use socpilot::config::{Config, FallbackMode, Settings};
use socpilot::control::ThrustMode;
use socpilot::controller::{Action, Controller};
use socpilot::link::messages::{self as msgs, CopterMode};
use socpilot::pipeline::Engagement;
use socpilot::sample::{InvalidReason, Sample};
use socpilot::sim::autopilot::{AutopilotConfig, AutopilotCore};
use socpilot::sim::endpoint::{Plant, PointMass};
use socpilot::units::{Amps, Seconds, Volts};

const DT: f64 = 0.005;

/// socpilot's controller and the fake ArduCopter flying a point mass, in
/// lockstep; socpilot samples at 100 Hz, ticks at the stream rate.
struct Rig {
    controller: Controller,
    core: AutopilotCore,
    plant: PointMass,
    throttle: f64,
    t: f64,
    next_tick: f64,
    tick: f64,
    /// Whether the pack's samples are good (the fault under test).
    data_good: bool,
    /// The autopilot ignores DO_SET_MODE (a refusing or deaf autopilot).
    deaf_to_modes: bool,
    /// The link carries messages (both ways).
    link_up: bool,
    /// Everything socpilot sent, with the time.
    sent: Vec<(f64, MavMessage)>,
    engaged: Vec<(f64, bool)>,
}

impl Rig {
    fn new(settings: impl FnOnce(&mut Settings), guid_timeout_s: f64) -> Self {
        let mut s = Config::defaults();
        s.config.thrust.mode = ThrustMode::Setpoint;
        s.config.thrust.rate_hz = 50.0;
        settings(&mut s);
        let mut ap = AutopilotConfig::default();
        ap.params.guid_options = msgs::GUID_OPTIONS_THRUST_AS_THRUST;
        ap.params.guid_timeout_s = guid_timeout_s;
        ap.params.mot_thst_hover = s.config.altitude.kff;
        let tick = 1.0 / s.config.thrust.rate_hz;
        let mut rig = Self {
            controller: Controller::new(s, Seconds(0.0)),
            core: AutopilotCore::new(ap),
            plant: PointMass::hexarotor(),
            throttle: 0.0,
            t: 0.0,
            next_tick: 0.0,
            tick,
            data_good: true,
            deaf_to_modes: false,
            link_up: true,
            sent: Vec::new(),
            engaged: Vec::new(),
        };
        // The pilot takes off in ALT_HOLD, then selects GUIDED_NOGPS.
        rig.core.set_mode(Seconds(0.0), CopterMode::AltHold);
        rig.core.arm(Seconds(0.0)).unwrap();
        rig.core.set_altitude_target(5.0);
        let hb = MavMessage::HEARTBEAT(rig.core.heartbeat());
        rig.deliver_to_controller(&hb);
        rig.run(40.0);
        rig.core.set_mode(Seconds(rig.t), CopterMode::GuidedNoGps);
        rig
    }

    fn deliver_to_controller(&mut self, msg: &MavMessage) {
        if !self.link_up {
            return;
        }
        let header = self.core.identity().header();
        let mut actions = Vec::new();
        self.controller
            .on_message(Seconds(self.t), &header, msg, &mut actions);
        self.act(actions);
    }

    fn act(&mut self, actions: Vec<Action>) {
        let mut pending = actions;
        while !pending.is_empty() {
            let mut next = Vec::new();
            for a in pending {
                if let Action::Send { from, msg } = a {
                    self.sent.push((self.t, msg.clone()));
                    let is_mode = matches!(&msg, MavMessage::COMMAND_LONG(c)
                        if c.command == MavCmd::MAV_CMD_DO_SET_MODE);
                    if (is_mode && self.deaf_to_modes) || !self.link_up {
                        continue;
                    }
                    for reply in self.core.handle(Seconds(self.t), &from.header(), &msg) {
                        let header = self.core.identity().header();
                        self.controller
                            .on_message(Seconds(self.t), &header, &reply, &mut next);
                    }
                }
            }
            pending = next;
        }
    }

    fn run(&mut self, seconds: f64) {
        let steps = (seconds / DT).round() as usize;
        for k in 0..steps {
            self.t += DT;
            let now = Seconds(self.t);
            let sensors = self.plant.step(DT, self.throttle);
            if k % 2 == 0 {
                let mut sample = Sample::new(now, Volts(16.0), Amps(40.0));
                if !self.data_good {
                    sample.validity = Err(InvalidReason::StuckCode);
                }
                self.controller.on_sample(&sample);
            }
            self.throttle = self.core.step(now, DT, &sensors);
            for m in self.core.telemetry(now) {
                self.deliver_to_controller(&m);
            }
            if self.t + 1e-9 >= self.next_tick {
                self.next_tick += self.tick;
                let mut actions = Vec::new();
                self.controller.control_tick(now, &mut actions);
                let engaged = matches!(self.controller.engagement(), Engagement::Engaged);
                self.engaged.push((self.t, engaged));
                self.act(actions);
            }
        }
    }

    fn engaged(&self) -> bool {
        matches!(self.controller.engagement(), Engagement::Engaged)
    }

    fn sent_since(&self, t0: f64) -> impl Iterator<Item = &(f64, MavMessage)> {
        self.sent.iter().filter(move |(t, _)| *t >= t0)
    }

    fn mode_requests_since(&self, t0: f64) -> Vec<(f64, u32)> {
        self.sent_since(t0)
            .filter_map(|(t, m)| match m {
                MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE => {
                    Some((*t, c.param2 as u32))
                }
                _ => None,
            })
            .collect()
    }

    fn thrusts_since(&self, t0: f64) -> Vec<(f64, f32)> {
        self.sent_since(t0)
            .filter_map(|(t, m)| match m {
                MavMessage::SET_ATTITUDE_TARGET(a) => Some((*t, a.thrust)),
                _ => None,
            })
            .collect()
    }

    /// socpilot's STATUSTEXTs since `t0`, chunks joined.
    fn texts_since(&self, t0: f64) -> Vec<String> {
        let mut joiner = socpilot::link::telemetry::StatusTextJoiner::default();
        self.sent_since(t0)
            .flat_map(|(_, m)| match m {
                MavMessage::STATUSTEXT(s) => joiner.push(1, 191, s),
                _ => Vec::new(),
            })
            .collect()
    }

    /// The mean thrust commanded over the 5 s before `t`.
    fn hover_flown(&self, t: f64) -> f64 {
        let recent: Vec<f64> = self
            .thrusts_since(t - 5.0)
            .into_iter()
            .filter(|(at, _)| *at < t)
            .map(|(_, u)| f64::from(u))
            .collect();
        assert!(!recent.is_empty(), "no thrust commands before {t}");
        recent.iter().sum::<f64>() / recent.len() as f64
    }

    fn engagements(&self) -> usize {
        self.engaged
            .windows(2)
            .filter(|w| !w[0].1 && w[1].1)
            .count()
    }
}

#[test]
fn a_fault_hands_the_vehicle_to_the_pilots_mode_and_it_comes_back_after_the_fault_clears() {
    let mut rig = Rig::new(|_| {}, 0.5);
    rig.run(10.0);
    assert!(rig.engaged(), "engaged in GUIDED_NOGPS");
    let alt_before = rig.plant.altitude_m;
    let fault_at = rig.t;
    let hover = rig.hover_flown(fault_at);
    rig.data_good = false;
    rig.run(2.0);
    assert!(!rig.engaged());
    // DO_SET_MODE to ALT_HOLD (the mode the pilot came from) at once, and
    // the vehicle is in it within a heartbeat.
    let requests = rig.mode_requests_since(fault_at);
    assert_eq!(
        requests.first().map(|r| r.1),
        Some(CopterMode::AltHold.custom_mode())
    );
    assert!(requests[0].0 - fault_at <= 0.1, "{requests:?}");
    assert_eq!(rig.core.mode(), CopterMode::AltHold);
    // Until the switch, the set-point was the hover thrust, not a stale one.
    let released_at = requests[0].0;
    for (t, thrust) in rig.thrusts_since(released_at) {
        assert!(
            (f64::from(thrust) - hover).abs() < 0.02,
            "thrust {thrust} at {t} during the handover, hover {hover}"
        );
    }
    let texts = rig.texts_since(fault_at).join("\n");
    assert!(texts.contains("override off"), "{texts}");
    assert!(texts.contains("handed the vehicle to ALT_HOLD"), "{texts}");
    // Data good again: after reengage_after_s (3 s) socpilot puts the
    // vehicle back into GUIDED_NOGPS and engages, bumplessly.
    let clear_at = rig.t;
    rig.data_good = true;
    rig.run(2.5);
    assert!(
        !rig.engaged(),
        "re-engaged before the fault stayed clear 3 s"
    );
    rig.run(3.0);
    assert!(rig.engaged(), "not engaged 5.5 s after the fault cleared");
    let back = rig.mode_requests_since(clear_at);
    assert_eq!(
        back.first().map(|r| r.1),
        Some(CopterMode::GuidedNoGps.custom_mode())
    );
    assert!(back[0].0 - clear_at >= 3.0, "{back:?}");
    let own = rig.core.throttle();
    let first = rig.thrusts_since(back[0].0)[0].1;
    assert!(
        (f64::from(first) - own).abs() < 0.02,
        "first command {first} against the autopilot's {own}"
    );
    // No jump after it either: the integrator took the autopilot's thrust.
    let after: Vec<f32> = rig
        .thrusts_since(back[0].0)
        .into_iter()
        .take(100)
        .map(|(_, u)| u)
        .collect();
    for w in after.windows(2) {
        assert!((w[1] - w[0]).abs() < 0.01, "{after:?}");
    }
    assert!(
        (rig.plant.altitude_m - alt_before).abs() < 0.5,
        "{} m from {alt_before} m",
        rig.plant.altitude_m
    );
}

#[test]
fn an_autopilot_that_does_not_switch_is_asked_again_and_the_failure_said() {
    let mut rig = Rig::new(|_| {}, 0.5);
    rig.run(10.0);
    assert!(rig.engaged());
    rig.deaf_to_modes = true;
    let fault_at = rig.t;
    let hover = rig.hover_flown(fault_at);
    rig.data_good = false;
    rig.run(6.0);
    let requests = rig.mode_requests_since(fault_at);
    assert_eq!(requests.len(), 3, "{requests:?}");
    let texts = rig.texts_since(fault_at).join("\n");
    assert!(texts.contains("ALT_HOLD not confirmed"), "{texts}");
    // It stopped streaming after giving up: the autopilot's own timeout
    // takes over from a hover set-point.
    let last = rig.thrusts_since(fault_at).last().copied().unwrap();
    assert!(last.0 < fault_at + 4.0, "{last:?}");
    assert!((f64::from(last.1) - hover).abs() < 0.02, "{last:?} {hover}");
}

#[test]
fn after_max_releases_the_override_stays_off_until_disarm() {
    let mut rig = Rig::new(|_| {}, 0.5);
    rig.run(10.0);
    for _ in 0..5 {
        rig.data_good = false;
        rig.run(1.0);
        rig.data_good = true;
        rig.run(6.0);
    }
    assert_eq!(rig.engagements(), 3, "the first engagement and two more");
    assert_eq!(rig.controller.releases(), 3);
    assert!(!rig.engaged());
    let texts = rig.texts_since(0.0).concat();
    assert!(texts.contains("released 3 times"), "{texts}");
    assert!(texts.contains("until disarmed"), "{texts}");
}

#[test]
fn a_pilots_mode_change_is_not_a_fault() {
    let mut rig = Rig::new(|_| {}, 0.5);
    rig.run(10.0);
    assert!(rig.engaged());
    let at = rig.t;
    rig.core.set_mode(Seconds(rig.t), CopterMode::AltHold);
    rig.run(2.0);
    assert!(!rig.engaged());
    assert!(
        rig.mode_requests_since(at).is_empty(),
        "nothing to hand back"
    );
    assert_eq!(rig.controller.releases(), 0);
    // The pilot selects guided again: engaged at once.
    rig.core.set_mode(Seconds(rig.t), CopterMode::GuidedNoGps);
    rig.run(1.5);
    assert!(rig.engaged());
}

#[test]
fn set_point_mode_needs_a_short_guided_timeout() {
    // ArduCopter's default GUID_TIMEOUT, 3 s: a lost link would leave the
    // vehicle on the last set-point that long. Refused whatever the
    // fallback, and the parameter to set named.
    for fallback in [FallbackMode::Previous, FallbackMode::Timeout] {
        let mut rig = Rig::new(|s| s.config.safety.fallback_mode = fallback, 3.0);
        rig.run(10.0);
        assert!(!rig.engaged(), "{fallback:?}");
        let texts = rig.texts_since(0.0).concat();
        assert!(
            texts.contains("GUID_TIMEOUT = 3 s") && texts.contains("max_guid_timeout_s"),
            "{texts}"
        );
        // Set on the autopilot (its PARAM_VALUE echo reaches socpilot):
        // engaged.
        let set = msgs::param_set(rig.core.identity(), &msgs::params::GUID_TIMEOUT, 0.5).unwrap();
        let replies = rig.core.handle(
            Seconds(rig.t),
            &socpilot::link::ids::Identity::new(
                socpilot::link::ids::SystemId::GCS,
                socpilot::link::ids::ComponentId::MISSION_PLANNER,
            )
            .header(),
            &set,
        );
        for r in replies {
            rig.deliver_to_controller(&r);
        }
        rig.run(2.0);
        assert!(
            rig.engaged(),
            "{fallback:?}: not engaged with GUID_TIMEOUT 0.5"
        );
    }
    // The timeout fallback switches nothing on a release and leaves a
    // hover set-point behind.
    let mut rig = Rig::new(
        |s| s.config.safety.fallback_mode = FallbackMode::Timeout,
        0.5,
    );
    rig.run(10.0);
    assert!(rig.engaged());
    let at = rig.t;
    let hover = rig.hover_flown(at);
    rig.data_good = false;
    rig.run(2.0);
    assert!(rig.mode_requests_since(at).is_empty());
    let thrusts = rig.thrusts_since(at);
    let last = thrusts.last().unwrap();
    assert!((f64::from(last.1) - hover).abs() < 0.02, "{last:?} {hover}");
    assert!(last.0 < at + 0.2, "streaming went on: {last:?}");
}

#[test]
fn a_link_loss_hands_the_vehicle_over_as_soon_as_the_link_is_back() {
    for outage_s in [1.0, 5.0] {
        let mut rig = Rig::new(|_| {}, 0.5);
        rig.run(10.0);
        assert!(rig.engaged());
        let alt = rig.plant.altitude_m;
        let lost_at = rig.t;
        rig.link_up = false;
        let mut worst: f64 = 0.0;
        for _ in 0..(outage_s / 0.1) as usize {
            rig.run(0.1);
            worst = worst.max((rig.plant.altitude_m - alt).abs());
        }
        assert!(!rig.engaged(), "{outage_s} s: engaged on a dead link");
        let back_at = rig.t;
        rig.link_up = true;
        for _ in 0..30 {
            rig.run(0.1);
            worst = worst.max((rig.plant.altitude_m - alt).abs());
        }
        assert_eq!(rig.core.mode(), CopterMode::AltHold, "{outage_s} s");
        // Requests went on through the outage, so the switch came with the
        // link.
        let requests = rig.mode_requests_since(lost_at);
        assert!(
            requests
                .iter()
                .any(|(t, _)| *t >= back_at && *t < back_at + 1.3),
            "{outage_s} s: {requests:?}"
        );
        assert!(
            worst < 0.5,
            "{outage_s} s: {worst} m from the held altitude"
        );
        // And back into guided flight once the link has been good for 3 s.
        rig.run(5.0);
        assert!(rig.engaged(), "{outage_s} s: not engaged again");
    }
}

#[test]
fn the_fallback_is_the_pilots_previous_mode_unless_configured() {
    for (fallback, expected) in [
        (FallbackMode::Previous, CopterMode::Stabilize),
        (FallbackMode::AltHold, CopterMode::AltHold),
    ] {
        let mut rig = Rig::new(|s| s.config.safety.fallback_mode = fallback, 0.5);
        // The pilot flew STABILIZE (stick at hover) before selecting guided.
        rig.core.set_pilot_throttle(rig.core.throttle());
        rig.core.set_mode(Seconds(rig.t), CopterMode::Stabilize);
        rig.run(1.5);
        rig.core.set_mode(Seconds(rig.t), CopterMode::GuidedNoGps);
        rig.run(10.0);
        assert!(rig.engaged());
        let at = rig.t;
        rig.data_good = false;
        rig.run(2.0);
        let requests = rig.mode_requests_since(at);
        assert_eq!(
            requests.first().map(|r| r.1),
            Some(expected.custom_mode()),
            "{fallback:?}"
        );
        assert_eq!(rig.core.mode(), expected, "{fallback:?}");
    }
}

/// Altitude telemetry slower than the altitude loop can fly on (here a
/// ground station turned GLOBAL_POSITION_INT down to 4 Hz): the override
/// lets go, hands the vehicle to the pilot's mode, and says why; at 50 Hz
/// again it may engage.
#[test]
fn slow_altitude_telemetry_releases_set_point_mode_and_says_why() {
    let mut rig = Rig::new(|_| {}, 0.5);
    rig.run(5.0);
    assert!(rig.engaged());
    let gcs = socpilot::link::ids::Identity::new(
        socpilot::link::ids::SystemId::GCS,
        socpilot::link::ids::ComponentId::MISSION_PLANNER,
    );
    let ap = rig.core.identity();
    let interval = |ms| {
        msgs::set_message_interval(
            ap,
            33,
            msgs::MessageInterval::Every(std::time::Duration::from_millis(ms)),
        )
    };
    let slow = interval(250);
    let at = rig.t;
    rig.core.handle(Seconds(rig.t), &gcs.header(), &slow);
    rig.run(5.0);
    assert!(!rig.engaged(), "still engaged on 4 Hz altitude");
    let texts = rig.texts_since(at).concat();
    assert!(
        texts.contains("altitude at 4 Hz: set-point needs 7 Hz")
            && texts.contains("override off: altitude telemetry slow"),
        "{texts}"
    );
    assert!(
        rig.mode_requests_since(at)
            .iter()
            .any(|(_, m)| *m == CopterMode::AltHold.custom_mode()),
        "not handed to the pilot's mode"
    );
    // Said once, not on every tick.
    assert_eq!(texts.matches("set-point needs").count(), 1, "{texts}");
    let fast = interval(20);
    rig.core.handle(Seconds(rig.t), &gcs.header(), &fast);
    rig.core.set_mode(Seconds(rig.t), CopterMode::GuidedNoGps);
    rig.run(6.0);
    assert!(rig.engaged(), "not engaged again at 50 Hz");
}
