//! The fake autopilot: an ArduCopter-style hexarotor flight controller,
//! sans-IO.
//!
//! It is the peer socpilot flies against in the simulator, in lockstep (the
//! scenario calls [`AutopilotCore::handle`], [`AutopilotCore::step`] and
//! [`AutopilotCore::telemetry`] directly) or over real sockets
//! ([`super::endpoint`]). It imitates what matters to socpilot of
//! ArduPilot: heartbeat, modes and arming with COMMAND_ACK;
//! the parameter protocol; SET_ATTITUDE_TARGET honoured only in GUIDED /
//! GUIDED_NOGPS with the GUID_OPTIONS thrust-or-climb-rate switch and the
//! GUID_TIMEOUT fallback; RC_CHANNELS_OVERRIDE of the throttle channel with
//! its 0 / `u16::MAX` semantics and timeout; telemetry streams at the
//! intervals MAV_CMD_SET_MESSAGE_INTERVAL asks for; a power-module battery
//! counted in coulombs from 100 % at boot. Its own altitude loop (ALT_HOLD
//! and the guided fallback) is, by SIM_AP_MODEL, either ArduCopter's
//! (AC_PosControl's shaped, cascaded position/velocity/acceleration
//! controller at ArduCopter's default gains, MOT_THST_HOVER feed-forward
//! and learning, AP_Motors' thrust curve, spin range and compensation
//! gain: [`AutopilotParams::arducopter`]) or the classic fake's PID plus
//! a constant MOT_THST_HOVER ([`AutopilotParams::default`]). Two optional
//! sag compensations make the other baselines: ArduPilot's
//! MOT_BAT_VOLT_MAX/MIN (on its resistance-estimated resting voltage) and
//! a PX4-style MC_BAT_SCALE_EN (thrust × V_charged / (V_cell + R·I),
//! clamped to [1, 1.3]).
//!
//! Deterministic: time comes in as `now`, noise comes from the world's
//! sensors, and nothing here reads a clock or a random number generator.
//!
//! Simplifications, on purpose: vertical axis only (attitude set-points are
//! accepted and ignored); no landing detector beyond "below 0.5 m and not
//! climbing"; no arming checks; GUIDED needs no position estimate; the
//! "pilot" in STABILIZE is a throttle stick the scenario sets
//! ([`AutopilotCore::set_pilot_throttle`], 0 by default) — there is no RC
//! receiver, so losing the override falls back to that stick — and the
//! stick (or an RC override) is the thrust demand itself (ArduCopter
//! would curve it around MOT_THST_HOVER); the scenario's altitude target
//! in ALT_HOLD is flown as a position target within the pilot's speed and
//! acceleration limits (ArduCopter's ALT_HOLD takes only climb rates,
//! which an RC override of the throttle still gives); no take-off or
//! landing logic, no spool-up; the EKF's climb rate and vertical
//! acceleration are the world's truth.
//!
//! One file per job: `params` the parameter table and protocol, `modes`
//! arming and flight modes, `commands` the MAVLink it accepts, `flight`
//! who flies and the classic loop, `poscontrol` ArduCopter's vertical
//! position controller (with `crate::control::shaping` its input shaping and `pid` its
//! controller objects), `motors` the motor output stage and hover
//! learning, `battery` its power-module battery and the PX4-style scale,
//! `power_module` the readings its telemetry carries (ArduPilot's monitor),
//! `telemetry` the streams it sends, `script_battery` the battery half of
//! socpilot's script and `batt_monitor` ArduPilot's scripting battery
//! monitor and battery failsafe on it (BATT_MONITOR = 29), `px4` the PX4 flavour
//! ([`Firmware::Px4`]: PX4's modes, OFFBOARD entry and loss, external
//! battery and battery failsafe over the same vehicle).

mod batt_monitor;
mod battery;
mod commands;
mod flight;
mod hover_bridge;
mod modes;
mod motors;
mod params;
mod pid;
mod poscontrol;
mod power_module;
mod px4;
mod script_battery;
mod telemetry;
#[cfg(test)]
mod test_rig;

use crate::link::ids::{ComponentId, Identity, SystemId};
use crate::link::messages::{CopterMode, ParamId};
use crate::units::Seconds;

pub use batt_monitor::Failsafe as BatteryFailsafe;
pub use battery::PX4_SCALE_RANGE;
pub use commands::{RC_THROTTLE_MAX_US, RC_THROTTLE_MIN_US};
pub use modes::{LANDED_ALTITUDE_M, LANDED_CLIMB_MPS};
pub use motors::{BATTERY_FILTER_HZ, HOVER_LEARN_TC_S, HOVER_RANGE, POSCONTROL_THROTTLE_CUTOFF_HZ};
pub use params::{AP_MODEL_ARDUCOPTER, AP_MODEL_CLASSIC, AutopilotParams, ScriptParams};
pub use power_module::PowerModuleModel;
pub use px4::{
    ExternalBattery, Firmware, WARNING_CRITICAL, WARNING_EMERGENCY, WARNING_LOW, WARNING_NONE,
};

use battery::Battery;
use commands::GuidedSetpoint;
use motors::Motors;
use poscontrol::PosControlU;
use power_module::PowerModule;
use telemetry::Stream;

/// The sensors the autopilot reads each physics step, from the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutopilotSensors {
    /// Its altitude estimate above home, m (barometer-like: the world adds
    /// noise and drift).
    pub altitude_m: f64,
    /// Its climb-rate estimate, m/s, up positive (an EKF fuses the
    /// accelerometers, so it is far less noisy than a differentiated baro).
    pub climb_rate_mps: f64,
    /// Its vertical acceleration, m/s², up positive, gravity removed (what
    /// ArduCopter's acceleration loop compares with its target).
    pub accel_up_mps2: f64,
    /// Its power module's pack voltage, V.
    pub battery_v: f64,
    /// Its power module's current, A, positive discharging.
    pub battery_a: f64,
}

impl AutopilotSensors {
    /// On the ground with a full 4S pack at rest.
    pub const GROUND: Self = Self {
        altitude_m: 0.0,
        climb_rate_mps: 0.0,
        accel_up_mps2: 0.0,
        battery_v: 16.8,
        battery_a: 0.0,
    };
}

/// Why the fake autopilot refused a request (from MAVLink or a scenario).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AutopilotError {
    #[error("no parameter {0}")]
    UnknownParam(ParamId),
    #[error("{id} = {value} rejected: {reason}")]
    ParamRejected {
        id: ParamId,
        value: f64,
        reason: &'static str,
    },
    #[error("refusing to disarm in flight (force with param2 = 21196)")]
    DisarmInFlight,
    #[error("custom mode {0} is not a mode this autopilot flies")]
    UnknownMode(u32),
    #[error("{0}")]
    BadCommand(&'static str),
    /// Refused for now (PX4: OFFBOARD without set-points, arming on a
    /// low battery).
    #[error("{0}")]
    TemporarilyRejected(&'static str),
    #[error("message {0} cannot be streamed")]
    UnknownStream(u32),
    /// An arming check failed (ArduPilot's PreArm text).
    #[error("{0}")]
    ArmingCheck(String),
}

/// Who decides the throttle right now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ThrottleSource {
    /// Disarmed: motors stopped.
    Disarmed,
    /// STABILIZE without an RC override: the scenario's pilot stick.
    Pilot,
    /// STABILIZE with an RC override of the throttle channel.
    RcOverride,
    /// The autopilot's own altitude loop (ALT_HOLD, or guided with no
    /// fresh set-point).
    OwnLoop,
    /// A fresh SET_ATTITUDE_TARGET in GUIDED / GUIDED_NOGPS (thrust, or a
    /// climb rate the own loop follows).
    Guided,
}

/// The fake autopilot's identity and initial settings.
#[derive(Debug, Clone, PartialEq)]
pub struct AutopilotConfig {
    /// Its own ids. Default system 1, component 1.
    pub identity: Identity,
    /// The companion computer's system id, from which SET_ATTITUDE_TARGET
    /// is accepted (as well as from SYSID_MYGCS). Default 1: a companion
    /// shares its vehicle's system id.
    pub companion_system: SystemId,
    /// Parameter values at boot.
    pub params: AutopilotParams,
    /// Home altitude above mean sea level, m, for the AMSL fields.
    pub home_amsl_m: f64,
    /// How its battery readings are made and sent.
    pub power_module: PowerModuleModel,
    /// Whether it runs socpilot's script, whose hover feed-forward sets
    /// MOT_THST_HOVER without saving it. Default true.
    pub hover_bridge: bool,
    /// The flight stack it shows on the wire. Default ArduCopter.
    pub firmware: Firmware,
    /// Whether an RC receiver gives the pilot's sticks (PX4's manual
    /// control input; PX4 refuses MANUAL, STABILIZED, ALTCTL and POSCTL
    /// without one or a MAVLink joystick). Default true.
    pub rc_receiver: bool,
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            identity: Identity::new(SystemId(1), ComponentId::AUTOPILOT),
            companion_system: SystemId(1),
            params: AutopilotParams::default(),
            home_amsl_m: 100.0,
            power_module: PowerModuleModel::default(),
            hover_bridge: true,
            firmware: Firmware::default(),
            rc_receiver: true,
        }
    }
}

/// A snapshot of the autopilot's state for scenarios, tests and the
/// real-time endpoint's observers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutopilotStatus {
    /// The time of the last call into the core.
    pub now: Seconds,
    pub armed: bool,
    pub mode: CopterMode,
    pub source: ThrottleSource,
    /// The ESC output, 0–1 of the PWM range, after compensation, the
    /// thrust curve and the spin range.
    pub throttle: f64,
    /// The thrust demand before compensation (after ArduCopter's throttle
    /// filter: CTUN.ThO).
    pub demand: f64,
    /// The own loop's altitude target, m.
    pub altitude_target_m: f64,
    /// Its altitude estimate, m.
    pub altitude_m: f64,
    /// MOT_THST_HOVER.
    pub hover_thrust: f64,
    /// Its coulomb-counted remaining charge, %.
    pub soc_pct: f64,
    /// The thrust gain of the sag compensations (1 when off): 1 / lift_max
    /// of MOT_BAT_VOLT_MAX times the PX4-style scale.
    pub compensation_gain: f64,
    /// The PX4 flavour's custom mode (None on ArduCopter).
    pub px4_mode: Option<u32>,
}

/// The fake autopilot.
#[derive(Debug, Clone)]
pub struct AutopilotCore {
    config: AutopilotConfig,
    params: AutopilotParams,
    /// The first `now` seen: its boot.
    boot: Option<f64>,
    /// The latest `now` seen (calls with an earlier one are treated as now).
    now: f64,
    armed: bool,
    mode: CopterMode,
    sensors: AutopilotSensors,
    // Own altitude loop: the target it flies to, the classic integrator,
    // ArduCopter's position controller.
    target_m: f64,
    integral: f64,
    pos: PosControlU,
    // Inputs from the link.
    guided: Option<(GuidedSetpoint, f64)>,
    rc_override: Option<(u16, f64)>,
    pilot_throttle: f64,
    /// Its battery: charge counted, readings filtered.
    battery: Battery,
    /// Its power module's readings, as its telemetry carries them.
    power_module: PowerModule,
    /// The motor output stage.
    motors: Motors,
    // Output.
    demand: f64,
    throttle: f64,
    gain: f64,
    source: ThrottleSource,
    streams: Vec<Stream>,
    /// socpilot's script's hover feed-forward.
    hover_bridge: hover_bridge::HoverBridge,
    /// Parameter writes saved to storage (ArduPilot saves each PARAM_SET
    /// that changes a value); kept across reboots, as wear is.
    param_saves: u64,
    /// The PX4 flavour's state (None on ArduCopter).
    px4: Option<px4::Px4State>,
    /// BATT_MONITOR = 29: socpilot's script, ArduPilot's monitor on it,
    /// the battery failsafe's mode.
    ap_battery: batt_monitor::ScriptingBattery,
}

impl AutopilotCore {
    /// A freshly booted autopilot: disarmed, STABILIZE, on the ground, the
    /// battery at 100 % by definition (coulomb counting from boot).
    pub fn new(config: AutopilotConfig) -> Self {
        let params = config.params.clone();
        let power_module = PowerModule::new(config.power_module);
        let pos = PosControlU::new(&params);
        let firmware = config.firmware;
        Self {
            config,
            params,
            boot: None,
            now: 0.0,
            armed: false,
            mode: CopterMode::Stabilize,
            sensors: AutopilotSensors::GROUND,
            target_m: 0.0,
            integral: 0.0,
            pos,
            guided: None,
            rc_override: None,
            pilot_throttle: 0.0,
            battery: Battery::FULL,
            power_module,
            motors: Motors::IDLE,
            demand: 0.0,
            throttle: 0.0,
            gain: 1.0,
            source: ThrottleSource::Disarmed,
            hover_bridge: hover_bridge::HoverBridge::default(),
            param_saves: 0,
            streams: Stream::defaults(firmware),
            px4: (firmware == Firmware::Px4).then(px4::Px4State::new),
            ap_battery: batt_monitor::ScriptingBattery::default(),
        }
    }

    /// Parameter writes it has saved to storage since it was made.
    pub fn param_saves(&self) -> u64 {
        self.param_saves
    }

    /// MOT_THST_HOVER as it flies now.
    pub fn hover_param(&self) -> f64 {
        self.params.mot_thst_hover
    }

    /// Its MAVLink ids: the header to send its messages with.
    pub fn identity(&self) -> Identity {
        self.config.identity
    }

    /// Restarts it at `now`: disarmed, STABILIZE, boot time from zero,
    /// battery back to 100 %, streams at their defaults, overrides and
    /// set-points dropped. Parameters are kept (they live in its storage).
    pub fn reboot(&mut self, now: Seconds) {
        // What the script set was never saved: storage holds the own value.
        let mut bridge = std::mem::take(&mut self.hover_bridge);
        bridge.on_value(&mut self.params, false, 0.0, self.now);
        let params = std::mem::take(&mut self.params);
        let sensors = self.sensors;
        let saves = self.param_saves;
        *self = Self::new(self.config.clone());
        self.params = params;
        self.param_saves = saves;
        self.sensors = sensors;
        self.boot = now.0.is_finite().then_some(now.0);
        self.now = now.0;
    }

    /// Advances its clock to `now` (never backwards) and returns it.
    pub(super) fn clock(&mut self, now: Seconds) -> f64 {
        if now.0.is_finite() {
            if self.boot.is_none() {
                self.boot = Some(now.0);
                self.now = now.0;
            }
            self.now = self.now.max(now.0);
        }
        self.now
    }

    /// Its time since boot, ms.
    pub fn time_boot_ms(&self) -> u32 {
        let s = self.now - self.boot.unwrap_or(self.now);
        (s * 1000.0).round().clamp(0.0, f64::from(u32::MAX)) as u32
    }

    // ----- State for scenarios and tests -------------------------------

    /// Whether the motors are armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The flight mode.
    pub fn mode(&self) -> CopterMode {
        self.mode
    }

    /// Who decided the last throttle (own loop, guided, RC override, …).
    pub fn throttle_source(&self) -> ThrottleSource {
        self.source
    }

    /// The last throttle [`step`](Self::step) returned.
    pub fn throttle(&self) -> f64 {
        self.throttle
    }

    /// MOT_THST_HOVER now (changed by PARAM_SET or the learner).
    pub fn hover_thrust(&self) -> f64 {
        self.params.mot_thst_hover
    }

    /// Remaining charge by coulomb counting from 100 % at boot, %.
    pub fn soc_pct(&self) -> f64 {
        self.battery.soc_pct(self.params.batt_capacity_mah)
    }

    /// Charge drawn since boot, mAh.
    pub fn consumed_mah(&self) -> f64 {
        self.battery.consumed_mah()
    }

    /// Its estimate of the pack's resistance, Ω, and the resting voltage
    /// it makes of the last reading, V (AP_BattMonitor's, what
    /// MOT_BAT_VOLT_MAX compensates with under ArduCopter's model).
    pub fn battery_resistance(&self) -> (f64, f64) {
        (self.battery.resistance_ohm(), self.battery.resting_v())
    }

    /// The own loop's altitude target, m.
    pub fn altitude_target(&self) -> f64 {
        self.target_m
    }

    /// The own loop's integrator, thrust fraction: the classic PID's, or
    /// ArduCopter's acceleration-loop I term (what makes up for a hover
    /// feed-forward that is off, e.g. as the pack sags).
    pub fn loop_integrator(&self) -> f64 {
        if self.params.is_arducopter() {
            self.pos.accel_integrator()
        } else {
            self.integral
        }
    }

    /// The parameters now.
    pub fn params(&self) -> &AutopilotParams {
        &self.params
    }

    /// Everything above in one value.
    pub fn status(&self) -> AutopilotStatus {
        AutopilotStatus {
            now: Seconds(self.now),
            armed: self.armed,
            mode: self.mode,
            source: self.source,
            throttle: self.throttle,
            demand: self.demand,
            altitude_target_m: self.target_m,
            altitude_m: self.sensors.altitude_m,
            hover_thrust: self.params.mot_thst_hover,
            soc_pct: self.soc_pct(),
            compensation_gain: self.gain,
            px4_mode: self.px4_mode(),
        }
    }

    // ----- Scenario controls (what a pilot or GCS would do; arming and
    // modes are in `modes`) ---------------------------------------------

    /// The own loop's altitude target, m above home (ALT_HOLD, and guided
    /// while it holds altitude itself). Non-finite values are ignored.
    pub fn set_altitude_target(&mut self, altitude_m: f64) {
        if altitude_m.is_finite() {
            self.target_m = altitude_m;
        }
    }

    /// The simulated pilot's throttle stick in STABILIZE, 0–1 (what the
    /// autopilot flies when no RC override is active).
    pub fn set_pilot_throttle(&mut self, throttle: f64) {
        if throttle.is_finite() {
            self.pilot_throttle = throttle.clamp(0.0, 1.0);
        }
    }

    /// Sets a parameter as PARAM_SET would; returns the value stored.
    pub fn set_param(&mut self, id: &ParamId, value: f64) -> Result<f64, AutopilotError> {
        self.params.set(id, value)
    }

    /// A parameter's value.
    pub fn param(&self, id: &ParamId) -> Option<f64> {
        self.params.get(id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::{self as msgs, CopterMode};
    use crate::sim::autopilot::test_rig::*;
    use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, SET_ATTITUDE_TARGET_DATA};

    #[test]
    fn reboot_restarts_time_battery_and_state_but_keeps_params() {
        let mut rig = Rig::hovering(2.0);
        rig.core
            .set_param(&msgs::params::GUID_OPTIONS, 8.0)
            .unwrap();
        assert!(rig.core.time_boot_ms() > 50_000);
        rig.core.reboot(Seconds(rig.t));
        assert_eq!(rig.core.time_boot_ms(), 0);
        assert!(!rig.core.armed());
        assert_eq!(rig.core.mode(), CopterMode::Stabilize);
        assert_eq!(rig.core.soc_pct(), 100.0);
        assert_eq!(rig.core.params().guid_options, 8);
        let sent = rig.run(1.0);
        let MavMessage::GLOBAL_POSITION_INT(p) = sent
            .iter()
            .find(|m| matches!(m, MavMessage::GLOBAL_POSITION_INT(_)))
            .unwrap()
        else {
            unreachable!()
        };
        assert!(p.time_boot_ms <= 1000);
    }

    #[test]
    fn garbage_inputs_do_not_break_it() {
        let mut rig = Rig::hovering(3.0);
        let before = rig.core.status();
        let nan = AutopilotSensors {
            altitude_m: f64::NAN,
            climb_rate_mps: f64::INFINITY,
            accel_up_mps2: f64::NAN,
            battery_v: f64::NAN,
            battery_a: f64::NAN,
        };
        for dt in [f64::NAN, -1.0, 0.0, DT] {
            let u = rig.core.step(Seconds(rig.t), dt, &nan);
            assert!((0.0..=1.0).contains(&u));
        }
        assert!(rig.core.soc_pct().is_finite());
        assert_eq!(rig.core.status().altitude_m, before.altitude_m);
        // Time going backwards or NaN is "no time".
        rig.core
            .step(Seconds(f64::NAN), DT, &AutopilotSensors::GROUND);
        rig.core.step(Seconds(0.0), DT, &AutopilotSensors::GROUND);
        assert_eq!(rig.core.status().now, Seconds(rig.t));
        // A PARAM_SET with an unreadable id, a COMMAND_LONG with NaN params.
        let MavMessage::PARAM_SET(mut s) = set_param("MOT_THST_HOVER", 0.4) else {
            unreachable!()
        };
        s.param_id = mavlink::types::CharArray::new([0xFF; 16]);
        assert!(rig.send(GCS, MavMessage::PARAM_SET(s)).is_empty());
        let nan_mode = msgs::command_long(AP, MavCmd::MAV_CMD_DO_SET_MODE, [f32::NAN; 7]);
        assert_eq!(
            only_ack(&rig.send(GCS, nan_mode)).result,
            MavResult::MAV_RESULT_DENIED
        );
        let nan_interval =
            msgs::command_long(AP, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, [f32::NAN; 7]);
        assert_eq!(
            only_ack(&rig.send(GCS, nan_interval)).result,
            MavResult::MAV_RESULT_DENIED
        );
        // NaN thrust in guided is ignored.
        rig.core.set_mode(Seconds(rig.t), CopterMode::GuidedNoGps);
        let MavMessage::SET_ATTITUDE_TARGET(t) = thrust_msg(0.5) else {
            unreachable!()
        };
        rig.send(
            COMPANION,
            MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                thrust: f32::NAN,
                ..t
            }),
        );
        rig.run(0.1);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
    }
}
