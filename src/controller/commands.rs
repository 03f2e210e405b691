//! The commands socpilot serves: MAV_CMD_REQUEST_MESSAGE for its battery
//! messages and MAV_CMD_DO_CHANGE_ALTITUDE for set-point mode, each
//! acknowledged with COMMAND_ACK.

use mavlink::MavHeader;
use mavlink::dialects::common::{
    COMMAND_ACK_DATA, COMMAND_INT_DATA, COMMAND_LONG_DATA, MavCmd, MavFrame, MavMessage, MavResult,
};

use super::{Action, Controller, Observation};
use crate::control::ThrustMode;
use crate::link::ids::{ComponentId, Identity};
use crate::units::Seconds;

/// Altitude targets a ground station may set, metres relative to home.
const ALTITUDE_TARGET_RANGE_M: std::ops::RangeInclusive<f64> = -500.0..=5000.0;

/// BATTERY_STATUS's message id.
const MSG_BATTERY_STATUS: u32 = 147;
/// BATTERY_INFO's message id.
const MSG_BATTERY_INFO: u32 = 372;

impl Controller {
    /// A command from an allowed sender: served when it is addressed to
    /// one of socpilot's components, acknowledged from that component.
    pub(super) fn on_command(
        &mut self,
        now: Seconds,
        header: &MavHeader,
        c: &COMMAND_LONG_DATA,
        out: &mut Vec<Action>,
    ) {
        let ours = c.target_system == self.companion.system.get()
            && (c.target_component == ComponentId::ONBOARD_COMPUTER.get()
                || c.target_component == ComponentId::BATTERY.get());
        if !ours {
            return;
        }
        let result = match c.command {
            MavCmd::MAV_CMD_REQUEST_MESSAGE => match c.param1 as u32 {
                MSG_BATTERY_STATUS => {
                    self.battery_status(now, out);
                    MavResult::MAV_RESULT_ACCEPTED
                }
                MSG_BATTERY_INFO => {
                    self.battery_info(out);
                    MavResult::MAV_RESULT_ACCEPTED
                }
                _ => MavResult::MAV_RESULT_UNSUPPORTED,
            },
            MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE => self.on_change_altitude(now, c.param1, c.param2),
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        out.push(Action::Observe(Observation::Command {
            from: *header,
            command: c.command,
            result: Some(result),
        }));
        let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: c.command,
            result,
            target_system: u8::try_from(header.system_id).unwrap_or(0),
            target_component: header.component_id,
            ..Default::default()
        });
        self.send(
            Identity::new(self.companion.system, ComponentId(c.target_component)),
            ack,
            out,
        );
    }

    /// A ground station's altitude target for set-point mode: relative to
    /// home (the frame of GLOBAL_POSITION_INT's relative_alt, which the
    /// altitude loop flies on), finite and in a sane range.
    fn on_change_altitude(&mut self, now: Seconds, altitude_m: f32, frame: f32) -> MavResult {
        if self.settings.config.thrust.mode != ThrustMode::Setpoint {
            return MavResult::MAV_RESULT_UNSUPPORTED;
        }
        // MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6) is its deprecated synonym.
        let relative = [MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT as u8, 6];
        let frame_ok = frame.is_finite() && frame >= 0.0 && relative.contains(&(frame as u8));
        let altitude = f64::from(altitude_m);
        if !frame_ok || !altitude.is_finite() || !ALTITUDE_TARGET_RANGE_M.contains(&altitude) {
            tracing::warn!(altitude_m, frame, "altitude target refused");
            return MavResult::MAV_RESULT_DENIED;
        }
        tracing::info!(altitude_m, "altitude target");
        self.altitude_target_m = Some((altitude, now));
        MavResult::MAV_RESULT_ACCEPTED
    }
}

/// A COMMAND_INT as the COMMAND_LONG with the same parameters (x and y
/// as plain numbers): the commands socpilot serves read only params 1–2.
pub(super) fn command_int_as_long(c: &COMMAND_INT_DATA) -> COMMAND_LONG_DATA {
    COMMAND_LONG_DATA {
        param1: c.param1,
        param2: c.param2,
        param3: c.param3,
        param4: c.param4,
        param5: c.x as f32,
        param6: c.y as f32,
        param7: c.z,
        command: c.command,
        target_system: c.target_system,
        target_component: c.target_component,
        confirmation: 0,
    }
}
