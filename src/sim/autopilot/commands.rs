//! The MAVLink it accepts: COMMAND_LONG (arming, modes, message
//! intervals and requests), SET_MODE, the parameter protocol,
//! SET_ATTITUDE_TARGET in the guided modes and RC_CHANNELS_OVERRIDE of the
//! throttle channel; each command answered with the COMMAND_ACK ArduPilot
//! would send.

use mavlink::MavHeader;
use mavlink::dialects::common::{
    AttitudeTargetTypemask, COMMAND_ACK_DATA, COMMAND_LONG_DATA, MavCmd, MavMessage, MavModeFlag,
    MavResult,
};

use super::{AutopilotCore, AutopilotError, hover_bridge};
use crate::link::ids::Identity;
use crate::link::messages::{
    FORCE_ARM_DISARM_MAGIC, GUID_OPTIONS_THRUST_AS_THRUST, MessageInterval, RC_IGNORE,
    RC_RELEASE_HIGH, RC_RELEASE_LOW, rc_channel_values,
};
use crate::units::Seconds;

/// The throttle pulse at 0 (RC3_MIN), µs.
pub const RC_THROTTLE_MIN_US: u16 = 1100;
/// The throttle pulse at full throttle (RC3_MAX), µs.
pub const RC_THROTTLE_MAX_US: u16 = 1900;

/// A guided set-point, as interpreted when it arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum GuidedSetpoint {
    Thrust(f64),
    ClimbRate(f64),
}

impl AutopilotError {
    /// The COMMAND_ACK result ArduPilot would answer with.
    fn result(&self) -> MavResult {
        match self {
            Self::BadCommand(_) => MavResult::MAV_RESULT_DENIED,
            Self::TemporarilyRejected(_) => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
            _ => MavResult::MAV_RESULT_FAILED,
        }
    }
}

impl AutopilotCore {
    /// Handles one received message; returns the replies to send (with
    /// [`identity`](Self::identity) as sender). Messages for another system
    /// or component, and its own echoes, are ignored; so is anything it
    /// does not implement.
    pub fn handle(
        &mut self,
        now: Seconds,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Vec<MavMessage> {
        let now = self.clock(now);
        let me = self.config.identity;
        let Some(sender) = Identity::of_sender(header) else {
            return Vec::new();
        };
        if sender == me || !me.is_addressed_by(msg) || self.powered_off() {
            return Vec::new();
        }
        #[allow(deprecated)] // SET_MODE: superseded, but still sent by GCSs
        match msg {
            MavMessage::COMMAND_LONG(c) => self.handle_command(now, sender, c),
            MavMessage::SET_MODE(m) => {
                let result = if m
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
                {
                    if self.px4.is_some() {
                        self.set_px4_mode(Seconds(now), m.custom_mode)
                    } else {
                        self.set_custom_mode(now, m.custom_mode)
                    }
                } else {
                    Err(AutopilotError::BadCommand("SET_MODE without a custom mode"))
                };
                // ArduPilot acks SET_MODE with COMMAND_ACK; there is no
                // MAV_CMD for message 11, so DO_SET_MODE stands in.
                vec![ack(sender, MavCmd::MAV_CMD_DO_SET_MODE, result)]
            }
            MavMessage::PARAM_REQUEST_LIST(_) => self.param_list(),
            MavMessage::PARAM_REQUEST_READ(r) => self.param_read(r),
            MavMessage::PARAM_SET(s) => self.param_set(s),
            MavMessage::SET_ATTITUDE_TARGET(t) => {
                self.handle_attitude_target(now, sender, t.type_mask, t.thrust);
                Vec::new()
            }
            MavMessage::BATTERY_STATUS(b) => {
                self.px4_battery_status(now, sender, b);
                self.script_battery_status(now, sender, b);
                Vec::new()
            }
            MavMessage::MANUAL_CONTROL(_) => {
                self.px4_manual_control(now);
                Vec::new()
            }
            MavMessage::RC_CHANNELS_OVERRIDE(o) => {
                self.handle_rc_override(now, sender, &rc_channel_values(o));
                Vec::new()
            }
            MavMessage::NAMED_VALUE_FLOAT(_)
                if self.config.hover_bridge
                    && self.px4.is_none()
                    && sender.system == self.config.companion_system =>
            {
                if let Some(v) = hover_bridge::HoverBridge::value_of(msg) {
                    self.hover_bridge
                        .on_value(&mut self.params, self.armed, v, now);
                }
                Vec::new()
            }
            _ => Vec::new(),
        }
    }

    #[allow(deprecated)] // GET_MESSAGE_INTERVAL: superseded, still sent by GCSs
    fn handle_command(
        &mut self,
        now: f64,
        sender: Identity,
        c: &COMMAND_LONG_DATA,
    ) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let result = match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if c.param1 == 1.0 {
                    self.arm(Seconds(now))
                } else if c.param1 == 0.0 {
                    self.disarm(Seconds(now), c.param2 == FORCE_ARM_DISARM_MAGIC)
                } else {
                    Err(AutopilotError::BadCommand("param1 must be 0 or 1"))
                }
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let base = c.param1;
                if !(base.is_finite() && base >= 0.0 && (base as u32) & 1 == 1) {
                    Err(AutopilotError::BadCommand(
                        "base mode without the custom-mode flag",
                    ))
                } else if !(c.param2.is_finite() && c.param2 >= 0.0) {
                    Err(AutopilotError::BadCommand("custom mode not a number"))
                } else if self.px4.is_some() {
                    // PX4: main mode in param2, sub mode in param3.
                    match super::px4::custom_mode_of(c.param2, c.param3) {
                        Some(m) => self.set_px4_mode(Seconds(now), m),
                        None => Err(AutopilotError::BadCommand("main or sub mode not a byte")),
                    }
                } else {
                    self.set_custom_mode(now, c.param2 as u32)
                }
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                match (message_id(c.param1), MessageInterval::from_param(c.param2)) {
                    (Some(id), Some(interval)) => self.set_interval(id, interval),
                    _ => Err(AutopilotError::BadCommand("bad message id or interval")),
                }
            }
            // Both answer with one message about a stream it sends.
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL | MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                match message_id(c.param1) {
                    Some(id) => {
                        let reply = if c.command == MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL {
                            self.interval_msg(id)
                        } else {
                            self.build(id, now)
                        };
                        match reply {
                            Some(m) => {
                                out.push(m);
                                Ok(())
                            }
                            None => Err(AutopilotError::UnknownStream(id)),
                        }
                    }
                    None => Err(AutopilotError::BadCommand("bad message id")),
                }
            }
            other => {
                tracing::debug!(?other, "unsupported command");
                out.insert(
                    0,
                    ack_result(sender, other, MavResult::MAV_RESULT_UNSUPPORTED),
                );
                return out;
            }
        };
        if let Err(e) = &result {
            tracing::debug!(command = ?c.command, "refused: {e}");
        }
        out.insert(0, ack(sender, c.command, result));
        out
    }

    fn handle_attitude_target(
        &mut self,
        now: f64,
        sender: Identity,
        mask: AttitudeTargetTypemask,
        thrust: f32,
    ) {
        let from_ok = sender.system == self.config.companion_system
            || sender.system.get() == self.params.sysid_mygcs;
        let unusable = mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
            || mask.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET)
            || !thrust.is_finite();
        if self.px4.is_some() && !unusable {
            self.px4_attitude_target(now, sender, f64::from(thrust));
            return;
        }
        if !self.mode.is_guided() || !from_ok || unusable {
            tracing::trace!(mode = %self.mode, %sender, "SET_ATTITUDE_TARGET ignored");
            return;
        }
        let thrust = f64::from(thrust).clamp(0.0, 1.0);
        let setpoint = if self.params.guid_options & GUID_OPTIONS_THRUST_AS_THRUST != 0 {
            GuidedSetpoint::Thrust(thrust)
        } else {
            GuidedSetpoint::ClimbRate((thrust - 0.5) * 2.0 * self.params.pilot_speed_up_cms / 100.0)
        };
        self.guided = Some((setpoint, now));
    }

    fn handle_rc_override(&mut self, now: f64, sender: Identity, values: &[u16; 18]) {
        if sender.system.get() != self.params.sysid_mygcs || self.params.rc_override_time_s == 0.0 {
            tracing::trace!(%sender, "RC_CHANNELS_OVERRIDE ignored");
            return;
        }
        let ch = self.params.rcmap_throttle;
        let Some(&v) = values.get(usize::from(ch).wrapping_sub(1)) else {
            return;
        };
        let (ignore, release) = if ch <= 8 {
            (v == RC_IGNORE, v == RC_RELEASE_LOW)
        } else {
            (v == RC_IGNORE || v == 0, v == RC_RELEASE_HIGH)
        };
        if ignore {
            return;
        }
        self.rc_override = if release { None } else { Some((v, now)) };
    }

    pub(super) fn rc_override_active(&self, now: f64) -> Option<f64> {
        let (pwm, at) = self.rc_override?;
        let timeout = self.params.rc_override_time_s;
        if timeout == 0.0 || (timeout > 0.0 && now - at > timeout) {
            return None;
        }
        let span = f64::from(RC_THROTTLE_MAX_US - RC_THROTTLE_MIN_US);
        Some(((f64::from(pwm) - f64::from(RC_THROTTLE_MIN_US)) / span).clamp(0.0, 1.0))
    }
}

/// A COMMAND_LONG param1 as a message id.
fn message_id(param: f32) -> Option<u32> {
    (param.is_finite() && param >= 0.0 && param.fract() == 0.0 && param < 16_777_216.0)
        .then_some(param as u32)
}

fn ack(to: Identity, command: MavCmd, result: Result<(), AutopilotError>) -> MavMessage {
    let result = match result {
        Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
        Err(e) => e.result(),
    };
    ack_result(to, command, result)
}

fn ack_result(to: Identity, command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: to.system.get(),
        target_component: to.component.get(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::ids::{ComponentId, SystemId};
    use crate::link::messages::{self as msgs, ArmAction, CopterMode, ParamId};
    use crate::sim::autopilot::test_rig::*;
    use crate::sim::autopilot::{AutopilotParams, ThrottleSource};

    #[test]
    fn unsupported_commands_are_acked_as_such() {
        let mut rig = Rig::new();
        let takeoff = msgs::command_long(AP, MavCmd::MAV_CMD_NAV_TAKEOFF, [0.0; 7]);
        assert_eq!(
            only_ack(&rig.send(GCS, takeoff)).result,
            MavResult::MAV_RESULT_UNSUPPORTED
        );
    }
    #[test]
    fn messages_for_others_are_ignored() {
        let mut rig = Rig::new();
        let other_system = Identity::new(SystemId(2), ComponentId::AUTOPILOT);
        let other_component = Identity::new(SystemId(1), ComponentId(2));
        for target in [other_system, other_component] {
            assert!(
                rig.send(GCS, msgs::arm_disarm(target, ArmAction::Arm))
                    .is_empty()
            );
            assert!(rig.send(GCS, msgs::param_request_list(target)).is_empty());
            assert!(
                rig.send(GCS, set_param_to(target, "MOT_THST_HOVER", 0.3))
                    .is_empty()
            );
        }
        assert!(!rig.core.armed());
        assert_eq!(rig.core.hover_thrust(), 0.5);
        // Broadcast targets are for everyone.
        let everyone = Identity::new(SystemId::BROADCAST, ComponentId::ALL);
        assert_eq!(
            only_ack(&rig.send(GCS, msgs::arm_disarm(everyone, ArmAction::Arm))).result,
            MavResult::MAV_RESULT_ACCEPTED
        );
        // Its own echoes, and senders with MAVLink 2 system ids > 255, are ignored.
        assert!(rig.send(AP, msgs::param_request_list(AP)).is_empty());
        let big = MavHeader {
            system_id: 300,
            component_id: 1,
            sequence: 0,
        };
        assert!(
            rig.core
                .handle(Seconds(0.0), &big, &msgs::param_request_list(AP))
                .is_empty()
        );
    }

    fn set_param_to(target: Identity, name: &str, value: f32) -> MavMessage {
        msgs::param_set(target, &ParamId::new(name).unwrap(), value).unwrap()
    }

    #[test]
    fn attitude_targets_count_only_in_guided_from_the_companion_or_gcs() {
        let mut rig = Rig::with(AutopilotParams {
            guid_options: GUID_OPTIONS_THRUST_AS_THRUST,
            ..AutopilotParams::default()
        });
        rig.core.set_altitude_target(0.0);
        rig.arm_in(CopterMode::AltHold);
        rig.core.set_altitude_target(2.0);
        rig.run(20.0);
        // In ALT_HOLD the set-point is ignored.
        rig.run_sending(1.0, COMPANION, &thrust_msg(0.9));
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
        rig.core.set_mode(Seconds(rig.t), CopterMode::GuidedNoGps);
        // From another system: ignored.
        let stranger = Identity::new(SystemId(42), ComponentId::ONBOARD_COMPUTER);
        rig.run_sending(1.0, stranger, &thrust_msg(0.9));
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
        // "Throttle ignored" in the type mask: ignored.
        let MavMessage::SET_ATTITUDE_TARGET(mut t) = thrust_msg(0.9) else {
            unreachable!()
        };
        t.type_mask |= AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE;
        rig.run_sending(0.5, COMPANION, &MavMessage::SET_ATTITUDE_TARGET(t));
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
        // From the companion: thrust as thrust.
        rig.run_sending(0.5, COMPANION, &thrust_msg(0.61));
        assert_eq!(rig.core.throttle_source(), ThrottleSource::Guided);
        assert!(
            (rig.core.throttle() - 0.61).abs() < 1e-6,
            "{}",
            rig.core.throttle()
        );
        // From the GCS too.
        rig.run_sending(0.5, GCS, &thrust_msg(0.4));
        assert!((rig.core.throttle() - 0.4).abs() < 1e-6);
        // Leaving guided drops the set-point.
        rig.core.set_mode(Seconds(rig.t), CopterMode::AltHold);
        rig.run(0.1);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
    }

    #[test]
    fn without_guid_options_bit_3_thrust_is_a_climb_rate() {
        let mut rig = Rig::hovering(5.0);
        rig.core.set_mode(Seconds(rig.t), CopterMode::GuidedNoGps);
        // 0.5 = hold.
        rig.run_sending(5.0, COMPANION, &thrust_msg(0.5));
        assert_eq!(rig.core.throttle_source(), ThrottleSource::Guided);
        assert!(
            (rig.plant.altitude_m - 5.0).abs() < 0.1,
            "{}",
            rig.plant.altitude_m
        );
        // 0.7 = (0.7 − 0.5) · 2 · 2.5 m/s = 1 m/s up.
        let before = rig.core.altitude_target();
        rig.run_sending(4.0, COMPANION, &thrust_msg(0.7));
        assert!(
            (rig.core.altitude_target() - before - 4.0).abs() < 0.1,
            "{}",
            rig.core.altitude_target()
        );
        assert!(rig.core.throttle() < 0.7, "not taken as a thrust");
        rig.run_sending(10.0, COMPANION, &thrust_msg(0.5));
        assert!(
            (rig.plant.altitude_m - 9.0).abs() < 0.3,
            "{}",
            rig.plant.altitude_m
        );
    }
    fn rc(channel: u8, value: u16) -> MavMessage {
        let mut values = [RC_IGNORE; 18];
        values[usize::from(channel) - 1] = value;
        let MavMessage::RC_CHANNELS_OVERRIDE(mut m) = msgs::rc_throttle(AP, 1, 1500).unwrap()
        else {
            unreachable!()
        };
        (m.chan1_raw, m.chan2_raw, m.chan3_raw, m.chan4_raw) =
            (values[0], values[1], values[2], values[3]);
        (m.chan9_raw, m.chan10_raw) = (values[8], values[9]);
        MavMessage::RC_CHANNELS_OVERRIDE(m)
    }

    #[test]
    fn rc_override_drives_the_throttle_in_stabilize_with_timeout() {
        let mut rig = Rig::new();
        rig.arm_in(CopterMode::Stabilize);
        rig.core.set_pilot_throttle(0.1);
        rig.run(0.1);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::Pilot);
        assert!((rig.core.throttle() - 0.1).abs() < 1e-9);
        // 1500 µs on channel 3 = 50 %.
        rig.send(GCS, msgs::rc_throttle(AP, 3, 1500).unwrap());
        rig.run(0.1);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::RcOverride);
        assert!((rig.core.throttle() - 0.5).abs() < 1e-9);
        // u16::MAX = ignore: the override stays, its timer is not refreshed.
        rig.run(2.0);
        rig.send(GCS, rc(3, u16::MAX));
        rig.run(0.8);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::RcOverride);
        rig.run(0.2);
        assert_eq!(
            rig.core.throttle_source(),
            ThrottleSource::Pilot,
            "timed out after 3 s"
        );
        // 0 = release at once.
        rig.send(GCS, msgs::rc_throttle(AP, 3, 1900).unwrap());
        rig.run(0.1);
        assert!((rig.core.throttle() - 1.0).abs() < 1e-9);
        rig.send(GCS, msgs::rc_release(AP, 3).unwrap());
        rig.run(0.01);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::Pilot);
        // Other channels do not matter; pulses are clamped to 1100–1900.
        rig.send(GCS, rc(1, 1900));
        rig.run(0.1);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::Pilot);
        rig.send(GCS, msgs::rc_throttle(AP, 3, 1000).unwrap());
        rig.run(0.01);
        assert_eq!(rig.core.throttle(), 0.0);
        // Only from SYSID_MYGCS.
        rig.send(GCS, msgs::rc_release(AP, 3).unwrap());
        rig.send(COMPANION, msgs::rc_throttle(AP, 3, 1700).unwrap());
        rig.run(0.1);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::Pilot);
        rig.core.set_param(&msgs::params::SYSID_MYGCS, 1.0).unwrap();
        rig.send(COMPANION, msgs::rc_throttle(AP, 3, 1700).unwrap());
        rig.run(0.1);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::RcOverride);
    }

    #[test]
    fn rc_override_time_and_high_channel_semantics() {
        let mut rig = Rig::new();
        rig.arm_in(CopterMode::Stabilize);
        // RC_OVERRIDE_TIME = 0 disables overrides.
        rig.core
            .set_param(&msgs::params::RC_OVERRIDE_TIME, 0.0)
            .unwrap();
        rig.send(GCS, msgs::rc_throttle(AP, 3, 1500).unwrap());
        rig.run(0.1);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::Pilot);
        // Negative: never times out.
        rig.core
            .set_param(&msgs::params::RC_OVERRIDE_TIME, -1.0)
            .unwrap();
        rig.send(GCS, msgs::rc_throttle(AP, 3, 1500).unwrap());
        rig.run(30.0);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::RcOverride);
        // Throttle on channel 9: 0 is "ignore" there, u16::MAX − 1 releases.
        rig.core
            .set_param(&msgs::params::RCMAP_THROTTLE, 9.0)
            .unwrap();
        rig.send(GCS, msgs::rc_release(AP, 3).unwrap()); // channel 3 no longer matters
        rig.send(GCS, msgs::rc_throttle(AP, 9, 1300).unwrap());
        rig.run(0.1);
        assert!((rig.core.throttle() - 0.25).abs() < 1e-9);
        rig.send(GCS, rc(9, 0));
        rig.run(0.1);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::RcOverride);
        rig.send(GCS, msgs::rc_release(AP, 9).unwrap());
        rig.run(0.01);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::Pilot);
    }

    #[test]
    fn rc_throttle_in_alt_hold_is_a_climb_stick() {
        let mut rig = Rig::hovering(3.0);
        rig.core
            .set_param(&msgs::params::SYSID_MYGCS, 255.0)
            .unwrap();
        let target = rig.core.altitude_target();
        // Mid-stick holds; full stick climbs at PILOT_SPEED_UP.
        rig.send(GCS, msgs::rc_throttle(AP, 3, 1500).unwrap());
        rig.run(1.0);
        assert_eq!(rig.core.altitude_target(), target);
        rig.send(GCS, msgs::rc_throttle(AP, 3, 1900).unwrap());
        rig.run(1.0);
        assert!((rig.core.altitude_target() - target - 2.5).abs() < 0.02);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
    }
}
