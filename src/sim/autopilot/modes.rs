//! Arming and flight modes: what a pilot, a GCS or a COMMAND_LONG can
//! switch, and the in-flight check a plain disarm must pass.

use super::{AutopilotCore, AutopilotError};
use crate::link::messages::CopterMode;
use crate::units::Seconds;

/// Above this altitude (or climbing faster than [`LANDED_CLIMB_MPS`]) the
/// vehicle counts as flying: a plain disarm is refused.
pub const LANDED_ALTITUDE_M: f64 = 0.5;
/// See [`LANDED_ALTITUDE_M`].
pub const LANDED_CLIMB_MPS: f64 = 0.5;

impl AutopilotCore {
    /// Arms the motors. Its own loop starts from the current altitude.
    pub fn arm(&mut self, now: Seconds) -> Result<(), AutopilotError> {
        self.clock(now);
        if !self.armed {
            self.px4_may_arm()?;
            self.scripting_battery_may_arm()?;
            self.armed = true;
            self.integral = 0.0;
            self.target_m = self.sensors.altitude_m;
            if self.params.is_arducopter() {
                let est = self.estimate();
                self.pos.init(&self.params, &est, 0.0);
            }
            tracing::debug!(mode = %self.mode, "fake autopilot armed");
        }
        Ok(())
    }

    /// Disarms; refused while flying unless `force`.
    pub fn disarm(&mut self, now: Seconds, force: bool) -> Result<(), AutopilotError> {
        self.clock(now);
        if self.armed && !force && self.flying() {
            return Err(AutopilotError::DisarmInFlight);
        }
        if self.armed {
            tracing::debug!("fake autopilot disarmed");
        }
        self.armed = false;
        Ok(())
    }

    /// Changes flight mode. Entering a mode with an altitude loop holds
    /// the current altitude (as ArduPilot does): call
    /// [`set_altitude_target`](Self::set_altitude_target) after this.
    pub fn set_mode(&mut self, now: Seconds, mode: CopterMode) {
        self.clock(now);
        // Any mode change ends a battery failsafe's LAND or RTL.
        self.ap_battery.mode = None;
        if mode == self.mode {
            return;
        }
        tracing::debug!(from = %self.mode, to = %mode, "fake autopilot mode change");
        self.mode = mode;
        self.guided = None;
        if mode != CopterMode::Stabilize {
            self.engage_own_loop();
        }
    }

    /// Changes to the mode with ArduCopter number `custom_mode`.
    pub(super) fn set_custom_mode(
        &mut self,
        now: f64,
        custom_mode: u32,
    ) -> Result<(), AutopilotError> {
        let mode = CopterMode::from_custom_mode(custom_mode)
            .ok_or(AutopilotError::UnknownMode(custom_mode))?;
        self.set_mode(Seconds(now), mode);
        Ok(())
    }

    pub(super) fn flying(&self) -> bool {
        self.sensors.altitude_m > LANDED_ALTITUDE_M
            || self.sensors.climb_rate_mps.abs() > LANDED_CLIMB_MPS
    }
}

#[cfg(test)]
#[allow(deprecated)] // SET_MODE, GET_MESSAGE_INTERVAL: still sent by GCSs
mod tests {
    use super::*;
    use crate::link::messages::{self as msgs, ArmAction};
    use crate::sim::autopilot::test_rig::*;
    use crate::sim::autopilot::{AutopilotSensors, ThrottleSource};
    use mavlink::dialects::common::{
        HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavState,
        MavType, SET_MODE_DATA,
    };

    fn heartbeat_of(msgs: &[MavMessage]) -> &HEARTBEAT_DATA {
        msgs.iter()
            .rev()
            .find_map(|m| match m {
                MavMessage::HEARTBEAT(h) => Some(h),
                _ => None,
            })
            .expect("a heartbeat")
    }
    #[test]
    fn heartbeat_is_an_ardupilot_hexarotor_with_modes_and_armed_flag() {
        let mut rig = Rig::new();
        let first = rig.core.telemetry(Seconds(0.0));
        let h = heartbeat_of(&first);
        assert_eq!(h.mavtype, MavType::MAV_TYPE_HEXAROTOR);
        assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
        assert!(
            h.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        );
        assert!(
            !h.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
        );
        assert_eq!(h.custom_mode, 0, "boots in STABILIZE");
        assert_eq!(h.system_status, MavState::MAV_STATE_STANDBY);

        let ack = rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Arm));
        let a = only_ack(&ack);
        assert_eq!(a.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
        assert_eq!(a.result, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(
            (a.target_system, a.target_component),
            (255, 190),
            "acked to the sender"
        );
        for mode in CopterMode::ALL {
            let ack = rig.send(COMPANION, msgs::do_set_mode(AP, mode.custom_mode()));
            assert_eq!(only_ack(&ack).result, MavResult::MAV_RESULT_ACCEPTED);
            let h = heartbeat_of(&rig.run(1.0)).clone();
            assert_eq!(h.custom_mode, mode.custom_mode());
            assert!(
                h.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
            );
            assert_eq!(
                h.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED),
                mode.is_guided()
            );
            assert_eq!(h.system_status, MavState::MAV_STATE_ACTIVE);
            assert_eq!(rig.core.mode(), mode);
        }
    }

    #[test]
    fn mode_changes_refuse_unknown_modes() {
        let mut rig = Rig::new();
        let ack = rig.send(GCS, msgs::do_set_mode(AP, 3)); // AUTO: not flown here
        assert_eq!(only_ack(&ack).result, MavResult::MAV_RESULT_FAILED);
        let no_flag = msgs::command_long(
            AP,
            MavCmd::MAV_CMD_DO_SET_MODE,
            [0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        assert_eq!(
            only_ack(&rig.send(GCS, no_flag)).result,
            MavResult::MAV_RESULT_DENIED
        );
        assert_eq!(rig.core.mode(), CopterMode::Stabilize);
        // The legacy SET_MODE message works too, acked as DO_SET_MODE.
        let set_mode = MavMessage::SET_MODE(SET_MODE_DATA {
            custom_mode: 2,
            target_system: 1,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        });
        let a = only_ack(&rig.send(GCS, set_mode)).clone();
        assert_eq!(
            (a.command, a.result),
            (MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED)
        );
        assert_eq!(rig.core.mode(), CopterMode::AltHold);
    }

    #[test]
    fn disarm_is_refused_in_flight_unless_forced() {
        let mut rig = Rig::hovering(3.0);
        let ack = rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Disarm));
        assert_eq!(only_ack(&ack).result, MavResult::MAV_RESULT_FAILED);
        assert!(rig.core.armed());
        let ack = rig.send(GCS, msgs::arm_disarm(AP, ArmAction::ForceDisarm));
        assert_eq!(only_ack(&ack).result, MavResult::MAV_RESULT_ACCEPTED);
        assert!(!rig.core.armed());
        assert_eq!(
            rig.core
                .step(Seconds(rig.t + DT), DT, &AutopilotSensors::GROUND),
            0.0
        );
        assert_eq!(rig.core.throttle_source(), ThrottleSource::Disarmed);
        // On the ground a plain disarm is fine; a nonsense param1 is not.
        let mut rig = Rig::new();
        rig.arm_in(CopterMode::Stabilize);
        let bad = msgs::command_long(
            AP,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        assert_eq!(
            only_ack(&rig.send(GCS, bad)).result,
            MavResult::MAV_RESULT_DENIED
        );
        let ack = rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Disarm));
        assert_eq!(only_ack(&ack).result, MavResult::MAV_RESULT_ACCEPTED);
    }
}
