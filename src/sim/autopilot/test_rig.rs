//! The rig the unit tests fly the core with: a point mass at 200 Hz, a
//! clock, and the message helpers several files' tests share.

use mavlink::dialects::common::{COMMAND_ACK_DATA, MavMessage, MavParamType, PARAM_SET_DATA};

use super::{AutopilotConfig, AutopilotCore, AutopilotParams};
use crate::link::ids::{ComponentId, Identity, SystemId};
use crate::link::messages::{self as msgs, AttitudeHold, CopterMode};
use crate::sim::endpoint::{Plant, PointMass};
use crate::units::Seconds;

pub(super) const AP: Identity = Identity::new(SystemId(1), ComponentId::AUTOPILOT);
pub(super) const GCS: Identity = Identity::new(SystemId::GCS, ComponentId::MISSION_PLANNER);
pub(super) const COMPANION: Identity = Identity::new(SystemId(1), ComponentId::ONBOARD_COMPUTER);
pub(super) const DT: f64 = 0.005;

/// The core flying a point mass at 200 Hz, with a clock.
pub(super) struct Rig {
    pub(super) core: AutopilotCore,
    pub(super) plant: PointMass,
    pub(super) t: f64,
    pub(super) throttle: f64,
}

impl Rig {
    pub(super) fn new() -> Self {
        Self::with(AutopilotParams::default())
    }

    pub(super) fn with(params: AutopilotParams) -> Self {
        Self::flying(params, PointMass::hexarotor())
    }

    /// ArduCopter's own control (hovering at 0.4) on SITL-style motors.
    pub(super) fn arducopter() -> Self {
        Self::flying(
            AutopilotParams::arducopter(0.4),
            PointMass::sitl_hexarotor(),
        )
    }

    /// The PX4 flavour with `params`, on the hexarotor point mass.
    pub(super) fn px4(params: AutopilotParams) -> Self {
        Self {
            core: AutopilotCore::new(AutopilotConfig {
                params,
                firmware: super::Firmware::Px4,
                ..AutopilotConfig::default()
            }),
            plant: PointMass::hexarotor(),
            t: 0.0,
            throttle: 0.0,
        }
    }

    pub(super) fn flying(params: AutopilotParams, plant: PointMass) -> Self {
        Self {
            core: AutopilotCore::new(AutopilotConfig {
                params,
                ..AutopilotConfig::default()
            }),
            plant,
            t: 0.0,
            throttle: 0.0,
        }
    }

    pub(super) fn send(&mut self, from: Identity, msg: MavMessage) -> Vec<MavMessage> {
        self.core.handle(Seconds(self.t), &from.header(), &msg)
    }

    /// Runs `seconds` of physics; returns the telemetry sent.
    pub(super) fn run(&mut self, seconds: f64) -> Vec<MavMessage> {
        let mut out = Vec::new();
        for _ in 0..(seconds / DT).round() as usize {
            self.t += DT;
            let s = self.plant.step(DT, self.throttle);
            self.throttle = self.core.step(Seconds(self.t), DT, &s);
            out.extend(self.core.telemetry(Seconds(self.t)));
        }
        out
    }

    /// Runs `seconds` while sending `msg` from `from` at 20 Hz.
    pub(super) fn run_sending(&mut self, seconds: f64, from: Identity, msg: &MavMessage) {
        for _ in 0..(seconds / 0.05).round() as usize {
            self.send(from, msg.clone());
            self.run(0.05);
        }
    }

    pub(super) fn arm_in(&mut self, mode: CopterMode) {
        self.core.set_mode(Seconds(self.t), mode);
        self.core.arm(Seconds(self.t)).unwrap();
    }

    /// Armed in ALT_HOLD, hovering at `alt` m, settled.
    pub(super) fn hovering(alt: f64) -> Self {
        let mut rig = Self::new();
        rig.arm_in(CopterMode::AltHold);
        rig.core.set_altitude_target(alt);
        rig.run(60.0);
        assert!(
            (rig.plant.altitude_m - alt).abs() < 0.05,
            "{}",
            rig.plant.altitude_m
        );
        rig
    }
}

pub(super) fn only_ack(replies: &[MavMessage]) -> &COMMAND_ACK_DATA {
    match replies {
        [MavMessage::COMMAND_ACK(a)] => a,
        other => panic!("expected one COMMAND_ACK, got {other:?}"),
    }
}

pub(super) fn set_param(name: &str, value: f32) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

pub(super) fn thrust_msg(thrust: f32) -> MavMessage {
    msgs::attitude_thrust(AP, 0, thrust, AttitudeHold::level(0.0)).unwrap()
}
