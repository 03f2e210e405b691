//! The fake autopilot: an ArduCopter-style hexarotor flight controller,
//! sans-IO.
//!
//! It is the peer socpilot flies against in the simulator, in lockstep (the
//! scenario calls [`AutopilotCore::handle`], [`AutopilotCore::step`] and
//! [`AutopilotCore::telemetry`] directly) or over real sockets
//! ([`super::endpoint`]). It imitates what matters to socpilot of
//! ArduPilot (REFERENCE.md): heartbeat, modes and arming with COMMAND_ACK;
//! the parameter protocol; SET_ATTITUDE_TARGET honoured only in GUIDED /
//! GUIDED_NOGPS with the GUID_OPTIONS thrust-or-climb-rate switch and the
//! GUID_TIMEOUT fallback; RC_CHANNELS_OVERRIDE of the throttle channel with
//! its 0 / `u16::MAX` semantics and timeout; telemetry streams at the
//! intervals MAV_CMD_SET_MESSAGE_INTERVAL asks for; a power-module battery
//! counted in coulombs from 100 % at boot. Its own altitude loop (ALT_HOLD
//! and the guided fallback) is a PID plus the constant feed-forward
//! MOT_THST_HOVER, tuned on a full pack: the classical baseline that
//! degrades as the pack drains. Two optional sag compensations make the
//! other baselines: ArduPilot's MOT_BAT_VOLT_MAX/MIN and a PX4-style
//! MC_BAT_SCALE_EN (thrust × V_charged / (V_cell + R·I), clamped to
//! [1, 1.3]).
//!
//! Deterministic: time comes in as `now`, noise comes from the world's
//! sensors, and nothing here reads a clock or a random number generator.
//!
//! Simplifications, on purpose: vertical axis only (attitude set-points are
//! accepted and ignored); no landing detector beyond "below 0.5 m and not
//! climbing"; no arming checks; GUIDED needs no position estimate; the
//! "pilot" in STABILIZE is a throttle stick the scenario sets
//! ([`AutopilotCore::set_pilot_throttle`], 0 by default) — there is no RC
//! receiver, so losing the override falls back to that stick.

use mavlink::MavHeader;
use mavlink::dialects::common::{
    ALTITUDE_DATA, ATTITUDE_DATA, AttitudeTargetTypemask, BATTERY_STATUS_DATA, COMMAND_ACK_DATA,
    COMMAND_LONG_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MESSAGE_INTERVAL_DATA,
    MavAutopilot, MavBatteryChargeState, MavBatteryFault, MavBatteryFunction, MavBatteryMode,
    MavBatteryType, MavCmd, MavMessage, MavModeFlag, MavParamType, MavResult, MavState,
    MavSysStatusSensor, MavSysStatusSensorExtended, MavType, PARAM_VALUE_DATA, SYS_STATUS_DATA,
    VFR_HUD_DATA,
};

use crate::link::ids::{ComponentId, Identity, SystemId};
use crate::link::messages::{
    CopterMode, FORCE_ARM_DISARM_MAGIC, GUID_OPTIONS_THRUST_AS_THRUST, MAVLINK_VERSION,
    MessageInterval, ParamId, RC_IGNORE, RC_RELEASE_HIGH, RC_RELEASE_LOW, params,
    rc_channel_values,
};
use crate::units::Seconds;

/// The throttle pulse at 0 (RC3_MIN), µs.
pub const RC_THROTTLE_MIN_US: u16 = 1100;
/// The throttle pulse at full throttle (RC3_MAX), µs.
pub const RC_THROTTLE_MAX_US: u16 = 1900;
/// Above this altitude (or climbing faster than [`LANDED_CLIMB_MPS`]) the
/// vehicle counts as flying: a plain disarm is refused.
pub const LANDED_ALTITUDE_M: f64 = 0.5;
/// See [`LANDED_ALTITUDE_M`].
pub const LANDED_CLIMB_MPS: f64 = 0.5;
/// Cut-off of the autopilot's battery voltage/current filter, Hz
/// (ArduPilot's AP_MOTORS_BATT_VOLT_FILT_HZ).
pub const BATTERY_FILTER_HZ: f64 = 0.5;
/// Time constant of the hover-throttle learner, s (ArduPilot's
/// AP_MOTORS_THST_HOVER_TC).
pub const HOVER_LEARN_TC_S: f64 = 10.0;
/// The range MOT_THST_HOVER is used (and learnt) in by ArduPilot.
pub const HOVER_RANGE: (f64, f64) = (0.125, 0.6875);
/// PX4's battery scale limits.
pub const PX4_SCALE_RANGE: (f64, f64) = (1.0, 1.3);

/// The sensors the autopilot reads each physics step, from the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutopilotSensors {
    /// Its altitude estimate above home, m (barometer-like: the world adds
    /// noise and drift).
    pub altitude_m: f64,
    /// Its climb-rate estimate, m/s, up positive (an EKF fuses the
    /// accelerometers, so it is far less noisy than a differentiated baro).
    pub climb_rate_mps: f64,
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
        battery_v: 16.8,
        battery_a: 0.0,
    };
}

/// The fake autopilot's parameters, typed. Each is also reachable through
/// the MAVLink parameter protocol under its ArduPilot (or PX4) name.
#[derive(Debug, Clone, PartialEq)]
pub struct AutopilotParams {
    /// MOT_THST_HOVER: hover throttle, the altitude loop's feed-forward.
    /// Default 0.5 (the world hovers at about 50 % on a full pack).
    pub mot_thst_hover: f64,
    /// MOT_HOVER_LEARN: 0 off (default, so the classical baseline stays
    /// classical), 1 learn, 2 learn and save.
    pub mot_hover_learn: u8,
    /// MOT_BAT_VOLT_MAX: ArduPilot voltage compensation, upper pack voltage;
    /// 0 (default) = off.
    pub mot_bat_volt_max: f64,
    /// MOT_BAT_VOLT_MIN: its lower pack voltage. Default 0.
    pub mot_bat_volt_min: f64,
    /// MOT_THST_EXPO: thrust curve expo. Default 0 (linear): the world's
    /// actuator model maps throttle to thrust itself, and the autopilot
    /// should not linearise a curve it does not know.
    pub mot_thst_expo: f64,
    /// MC_BAT_SCALE_EN: PX4-style thrust scaling by voltage. Default off.
    pub mc_bat_scale_en: bool,
    /// BAT_V_CHARGED: full cell voltage for that scaling, V. Default 4.05
    /// (PX4's BAT1_V_CHARGED default).
    pub bat_v_charged: f64,
    /// BAT_R_INTERNAL: internal resistance per cell, Ω, for the load
    /// correction of both compensations. Default 0.005.
    pub bat_r_internal: f64,
    /// BAT_N_CELLS: cells in series. Default 4.
    pub bat_n_cells: u8,
    /// BATT_CAPACITY: pack capacity for coulomb counting, mAh. Default
    /// 22000 (two 11 Ah packs in parallel, the paper's flight).
    pub batt_capacity_mah: f64,
    /// GUID_OPTIONS: bit 3 (8) makes SET_ATTITUDE_TARGET thrust a thrust;
    /// otherwise it is a climb rate (0.5 = hold). Default 0, as ArduPilot.
    pub guid_options: u32,
    /// GUID_TIMEOUT: guided set-points older than this are dropped and the
    /// autopilot holds altitude itself, s. Default 3.
    pub guid_timeout_s: f64,
    /// RC_OVERRIDE_TIME: RC overrides older than this are dropped, s;
    /// 0 disables overrides, negative never times out. Default 3.
    pub rc_override_time_s: f64,
    /// RCMAP_THROTTLE: the throttle channel. Default 3.
    pub rcmap_throttle: u8,
    /// SYSID_MYGCS: RC overrides are accepted only from this system (and
    /// SET_ATTITUDE_TARGET from it or the companion). Default 255.
    pub sysid_mygcs: u8,
    /// PILOT_SPEED_UP: climb rate at full stick / full guided climb, cm/s.
    /// Default 250.
    pub pilot_speed_up_cms: f64,
    /// SIM_ALT_P: altitude loop, thrust per metre. Default 0.12.
    pub alt_p: f64,
    /// SIM_ALT_I: thrust per metre·second. Default 0.03.
    pub alt_i: f64,
    /// SIM_ALT_D: thrust per m/s of climb (on the measured climb rate).
    /// Default 0.08.
    pub alt_d: f64,
    /// SIM_ALT_IMAX: integrator bound, thrust. Default 0.2.
    pub alt_imax: f64,
}

impl Default for AutopilotParams {
    fn default() -> Self {
        Self {
            mot_thst_hover: 0.5,
            mot_hover_learn: 0,
            mot_bat_volt_max: 0.0,
            mot_bat_volt_min: 0.0,
            mot_thst_expo: 0.0,
            mc_bat_scale_en: false,
            bat_v_charged: 4.05,
            bat_r_internal: 0.005,
            bat_n_cells: 4,
            batt_capacity_mah: 22000.0,
            guid_options: 0,
            guid_timeout_s: 3.0,
            rc_override_time_s: 3.0,
            rcmap_throttle: 3,
            sysid_mygcs: 255,
            pilot_speed_up_cms: 250.0,
            alt_p: 0.12,
            alt_i: 0.03,
            alt_d: 0.08,
            alt_imax: 0.2,
        }
    }
}

/// One parameter of the table: name, wire type, accepted range, accessors.
struct ParamSpec {
    id: ParamId,
    /// REAL32, or an integer type (values must then be whole numbers).
    param_type: MavParamType,
    min: f64,
    max: f64,
    get: fn(&AutopilotParams) -> f64,
    set: fn(&mut AutopilotParams, f64),
}

const REAL: MavParamType = MavParamType::MAV_PARAM_TYPE_REAL32;
const INT8: MavParamType = MavParamType::MAV_PARAM_TYPE_INT8;
const INT16: MavParamType = MavParamType::MAV_PARAM_TYPE_INT16;
const INT32: MavParamType = MavParamType::MAV_PARAM_TYPE_INT32;

/// The parameter table, in PARAM_REQUEST_LIST order.
const PARAMS: &[ParamSpec] = &[
    ParamSpec {
        id: params::MOT_THST_HOVER,
        param_type: REAL,
        min: HOVER_RANGE.0,
        max: HOVER_RANGE.1,
        get: |p| p.mot_thst_hover,
        set: |p, v| p.mot_thst_hover = v,
    },
    ParamSpec {
        id: params::MOT_HOVER_LEARN,
        param_type: INT8,
        min: 0.0,
        max: 2.0,
        get: |p| f64::from(p.mot_hover_learn),
        set: |p, v| p.mot_hover_learn = v as u8,
    },
    ParamSpec {
        id: params::MOT_BAT_VOLT_MAX,
        param_type: REAL,
        min: 0.0,
        max: 100.0,
        get: |p| p.mot_bat_volt_max,
        set: |p, v| p.mot_bat_volt_max = v,
    },
    ParamSpec {
        id: params::MOT_BAT_VOLT_MIN,
        param_type: REAL,
        min: 0.0,
        max: 100.0,
        get: |p| p.mot_bat_volt_min,
        set: |p, v| p.mot_bat_volt_min = v,
    },
    ParamSpec {
        id: ParamId::known("MOT_THST_EXPO"),
        param_type: REAL,
        min: 0.0,
        max: 1.0,
        get: |p| p.mot_thst_expo,
        set: |p, v| p.mot_thst_expo = v,
    },
    ParamSpec {
        id: params::MC_BAT_SCALE_EN,
        param_type: INT32,
        min: 0.0,
        max: 1.0,
        get: |p| f64::from(u8::from(p.mc_bat_scale_en)),
        set: |p, v| p.mc_bat_scale_en = v != 0.0,
    },
    ParamSpec {
        id: ParamId::known("BAT_V_CHARGED"),
        param_type: REAL,
        min: 3.0,
        max: 4.5,
        get: |p| p.bat_v_charged,
        set: |p, v| p.bat_v_charged = v,
    },
    ParamSpec {
        id: ParamId::known("BAT_R_INTERNAL"),
        param_type: REAL,
        min: 0.0,
        max: 0.5,
        get: |p| p.bat_r_internal,
        set: |p, v| p.bat_r_internal = v,
    },
    ParamSpec {
        id: ParamId::known("BAT_N_CELLS"),
        param_type: INT32,
        min: 1.0,
        max: 14.0,
        get: |p| f64::from(p.bat_n_cells),
        set: |p, v| p.bat_n_cells = v as u8,
    },
    ParamSpec {
        id: ParamId::known("BATT_CAPACITY"),
        param_type: INT32,
        min: 1.0,
        max: 1_000_000.0,
        get: |p| p.batt_capacity_mah,
        set: |p, v| p.batt_capacity_mah = v,
    },
    ParamSpec {
        id: params::GUID_OPTIONS,
        param_type: INT32,
        min: 0.0,
        max: 65535.0,
        get: |p| f64::from(p.guid_options),
        set: |p, v| p.guid_options = v as u32,
    },
    ParamSpec {
        id: params::GUID_TIMEOUT,
        param_type: REAL,
        min: 0.1,
        max: 5.0,
        get: |p| p.guid_timeout_s,
        set: |p, v| p.guid_timeout_s = v,
    },
    ParamSpec {
        id: params::RC_OVERRIDE_TIME,
        param_type: REAL,
        min: -1.0,
        max: 120.0,
        get: |p| p.rc_override_time_s,
        set: |p, v| p.rc_override_time_s = v,
    },
    ParamSpec {
        id: params::RCMAP_THROTTLE,
        param_type: INT8,
        min: 1.0,
        max: 18.0,
        get: |p| f64::from(p.rcmap_throttle),
        set: |p, v| p.rcmap_throttle = v as u8,
    },
    ParamSpec {
        id: params::SYSID_MYGCS,
        param_type: INT16,
        min: 1.0,
        max: 255.0,
        get: |p| f64::from(p.sysid_mygcs),
        set: |p, v| p.sysid_mygcs = v as u8,
    },
    ParamSpec {
        id: ParamId::known("PILOT_SPEED_UP"),
        param_type: INT16,
        min: 10.0,
        max: 1000.0,
        get: |p| p.pilot_speed_up_cms,
        set: |p, v| p.pilot_speed_up_cms = v,
    },
    ParamSpec {
        id: ParamId::known("SIM_ALT_P"),
        param_type: REAL,
        min: 0.0,
        max: 5.0,
        get: |p| p.alt_p,
        set: |p, v| p.alt_p = v,
    },
    ParamSpec {
        id: ParamId::known("SIM_ALT_I"),
        param_type: REAL,
        min: 0.0,
        max: 5.0,
        get: |p| p.alt_i,
        set: |p, v| p.alt_i = v,
    },
    ParamSpec {
        id: ParamId::known("SIM_ALT_D"),
        param_type: REAL,
        min: 0.0,
        max: 5.0,
        get: |p| p.alt_d,
        set: |p, v| p.alt_d = v,
    },
    ParamSpec {
        id: ParamId::known("SIM_ALT_IMAX"),
        param_type: REAL,
        min: 0.0,
        max: 1.0,
        get: |p| p.alt_imax,
        set: |p, v| p.alt_imax = v,
    },
];

impl AutopilotParams {
    /// Every parameter's MAVLink name, in PARAM_REQUEST_LIST order.
    pub fn names() -> impl Iterator<Item = ParamId> {
        PARAMS.iter().map(|s| s.id)
    }

    /// The value of the parameter called `id`, as the protocol reports it.
    pub fn get(&self, id: &ParamId) -> Option<f64> {
        spec(id).map(|s| (s.get)(self))
    }

    /// Sets the parameter called `id`, checking its range (and that an
    /// integer parameter gets a whole number); returns the value stored.
    pub fn set(&mut self, id: &ParamId, value: f64) -> Result<f64, AutopilotError> {
        let s = spec(id).ok_or(AutopilotError::UnknownParam(*id))?;
        let reject = |reason| AutopilotError::ParamRejected {
            id: *id,
            value,
            reason,
        };
        if !value.is_finite() {
            return Err(reject("not a finite number"));
        }
        let value = if s.param_type == REAL {
            value
        } else {
            let whole = value.round();
            if (value - whole).abs() > 1e-3 {
                return Err(reject("not a whole number"));
            }
            whole
        };
        if !(s.min..=s.max).contains(&value) {
            return Err(reject("out of range"));
        }
        (s.set)(self, value);
        Ok((s.get)(self))
    }
}

fn spec(id: &ParamId) -> Option<&'static ParamSpec> {
    PARAMS.iter().find(|s| s.id == *id)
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
    #[error("message {0} cannot be streamed")]
    UnknownStream(u32),
}

impl AutopilotError {
    /// The COMMAND_ACK result ArduPilot would answer with.
    fn result(&self) -> MavResult {
        match self {
            Self::BadCommand(_) => MavResult::MAV_RESULT_DENIED,
            _ => MavResult::MAV_RESULT_FAILED,
        }
    }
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
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            identity: Identity::new(SystemId(1), ComponentId::AUTOPILOT),
            companion_system: SystemId(1),
            params: AutopilotParams::default(),
            home_amsl_m: 100.0,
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
    /// The motors' throttle, 0–1, after compensation.
    pub throttle: f64,
    /// The thrust demand before compensation.
    pub demand: f64,
    /// The own loop's altitude target, m.
    pub altitude_target_m: f64,
    /// Its altitude estimate, m.
    pub altitude_m: f64,
    /// MOT_THST_HOVER.
    pub hover_thrust: f64,
    /// Its coulomb-counted remaining charge, %.
    pub soc_pct: f64,
    /// Throttle / demand from the sag compensations (1 when off).
    pub compensation_gain: f64,
}

/// A guided set-point, as interpreted when it arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
enum GuidedSetpoint {
    Thrust(f64),
    ClimbRate(f64),
}

/// A telemetry stream.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Stream {
    message_id: u32,
    default: Option<f64>,
    /// Interval in s; None = disabled.
    interval: Option<f64>,
    /// When it is next due; None = at the next telemetry call.
    next_due: Option<f64>,
}

const MSG_HEARTBEAT: u32 = 0;
const MSG_SYS_STATUS: u32 = 1;
const MSG_ATTITUDE: u32 = 30;
const MSG_GLOBAL_POSITION_INT: u32 = 33;
const MSG_VFR_HUD: u32 = 74;
const MSG_ALTITUDE: u32 = 141;
const MSG_BATTERY_STATUS: u32 = 147;

/// Streams and their default intervals (s; None = off until asked for).
const STREAMS: [(u32, Option<f64>); 7] = [
    (MSG_HEARTBEAT, Some(1.0)),
    (MSG_SYS_STATUS, Some(1.0)),
    (MSG_BATTERY_STATUS, Some(1.0)),
    (MSG_GLOBAL_POSITION_INT, Some(0.25)),
    (MSG_VFR_HUD, Some(0.25)),
    (MSG_ALTITUDE, None),
    (MSG_ATTITUDE, None),
];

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
    // Own altitude loop.
    target_m: f64,
    integral: f64,
    // Inputs from the link.
    guided: Option<(GuidedSetpoint, f64)>,
    rc_override: Option<(u16, f64)>,
    pilot_throttle: f64,
    // Battery.
    consumed_mah: f64,
    energy_hj: f64,
    filtered_v: Option<f64>,
    filtered_a: f64,
    /// ArduPilot's filtered, normalised resting voltage (1 = off / full).
    volt_ratio: f64,
    // Output.
    demand: f64,
    throttle: f64,
    gain: f64,
    source: ThrottleSource,
    streams: Vec<Stream>,
}

impl AutopilotCore {
    /// A freshly booted autopilot: disarmed, STABILIZE, on the ground, the
    /// battery at 100 % by definition (coulomb counting from boot).
    pub fn new(config: AutopilotConfig) -> Self {
        let params = config.params.clone();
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
            guided: None,
            rc_override: None,
            pilot_throttle: 0.0,
            consumed_mah: 0.0,
            energy_hj: 0.0,
            filtered_v: None,
            filtered_a: 0.0,
            volt_ratio: 1.0,
            demand: 0.0,
            throttle: 0.0,
            gain: 1.0,
            source: ThrottleSource::Disarmed,
            streams: STREAMS
                .iter()
                .map(|&(message_id, default)| Stream {
                    message_id,
                    default,
                    interval: default,
                    next_due: None,
                })
                .collect(),
        }
    }

    /// Its MAVLink ids: the header to send its messages with.
    pub fn identity(&self) -> Identity {
        self.config.identity
    }

    /// Restarts it at `now`: disarmed, STABILIZE, boot time from zero,
    /// battery back to 100 %, streams at their defaults, overrides and
    /// set-points dropped. Parameters are kept (they live in its storage).
    pub fn reboot(&mut self, now: Seconds) {
        let params = std::mem::take(&mut self.params);
        let sensors = self.sensors;
        *self = Self::new(self.config.clone());
        self.params = params;
        self.sensors = sensors;
        self.boot = now.0.is_finite().then_some(now.0);
        self.now = now.0;
    }

    /// Advances its clock to `now` (never backwards) and returns it.
    fn clock(&mut self, now: Seconds) -> f64 {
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
        (100.0 - self.consumed_mah / self.params.batt_capacity_mah * 100.0).clamp(0.0, 100.0)
    }

    /// Charge drawn since boot, mAh.
    pub fn consumed_mah(&self) -> f64 {
        self.consumed_mah
    }

    /// The own loop's altitude target, m.
    pub fn altitude_target(&self) -> f64 {
        self.target_m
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
        }
    }

    // ----- Scenario controls (what a pilot or GCS would do) ------------

    /// Arms the motors. Its own loop starts from the current altitude.
    pub fn arm(&mut self, now: Seconds) -> Result<(), AutopilotError> {
        self.clock(now);
        if !self.armed {
            self.armed = true;
            self.integral = 0.0;
            self.target_m = self.sensors.altitude_m;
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

    fn flying(&self) -> bool {
        self.sensors.altitude_m > LANDED_ALTITUDE_M
            || self.sensors.climb_rate_mps.abs() > LANDED_CLIMB_MPS
    }

    /// Hands the throttle to the own loop without a bump: hold the current
    /// altitude, integrator back-computed so the output starts at the
    /// current demand (from zero if the motors were stopped).
    fn engage_own_loop(&mut self) {
        self.target_m = self.sensors.altitude_m;
        let imax = self.params.alt_imax;
        self.integral = if self.armed && self.source != ThrottleSource::Disarmed {
            let d = -self.params.alt_d * self.sensors.climb_rate_mps;
            (self.demand - self.params.mot_thst_hover - d).clamp(-imax, imax)
        } else {
            0.0
        };
    }

    // ----- MAVLink in ----------------------------------------------------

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
        if sender == me || !me.is_addressed_by(msg) {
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
                    self.set_custom_mode(now, m.custom_mode)
                } else {
                    Err(AutopilotError::BadCommand("SET_MODE without a custom mode"))
                };
                // ArduPilot acks SET_MODE with COMMAND_ACK; there is no
                // MAV_CMD for message 11, so DO_SET_MODE stands in.
                vec![ack(sender, MavCmd::MAV_CMD_DO_SET_MODE, result)]
            }
            MavMessage::PARAM_REQUEST_LIST(_) => {
                (0..PARAMS.len()).map(|i| self.param_value_msg(i)).collect()
            }
            MavMessage::PARAM_REQUEST_READ(r) => {
                let index = if r.param_index >= 0 {
                    Some(r.param_index as usize).filter(|&i| i < PARAMS.len())
                } else {
                    ParamId::from_wire(&r.param_id)
                        .and_then(|id| PARAMS.iter().position(|s| s.id == id))
                };
                index.map(|i| self.param_value_msg(i)).into_iter().collect()
            }
            MavMessage::PARAM_SET(s) => {
                let Some(id) = ParamId::from_wire(&s.param_id) else {
                    return Vec::new();
                };
                let Some(index) = PARAMS.iter().position(|p| p.id == id) else {
                    tracing::debug!(%id, "PARAM_SET of an unknown parameter: no echo");
                    return Vec::new();
                };
                if let Err(e) = self.params.set(&id, f64::from(s.param_value)) {
                    tracing::debug!("{e}; echoing the old value");
                }
                vec![self.param_value_msg(index)]
            }
            MavMessage::SET_ATTITUDE_TARGET(t) => {
                self.handle_attitude_target(now, sender, t.type_mask, t.thrust);
                Vec::new()
            }
            MavMessage::RC_CHANNELS_OVERRIDE(o) => {
                self.handle_rc_override(now, sender, &rc_channel_values(o));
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
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL => match message_id(c.param1) {
                Some(id) => match self.streams.iter().find(|s| s.message_id == id) {
                    Some(s) => {
                        out.push(MavMessage::MESSAGE_INTERVAL(MESSAGE_INTERVAL_DATA {
                            interval_us: s.interval.map_or(-1, |i| (i * 1e6) as i32),
                            message_id: id as u16,
                        }));
                        Ok(())
                    }
                    None => Err(AutopilotError::UnknownStream(id)),
                },
                None => Err(AutopilotError::BadCommand("bad message id")),
            },
            MavCmd::MAV_CMD_REQUEST_MESSAGE => match message_id(c.param1) {
                Some(id) => match self.build(id, now) {
                    Some(m) => {
                        out.push(m);
                        Ok(())
                    }
                    None => Err(AutopilotError::UnknownStream(id)),
                },
                None => Err(AutopilotError::BadCommand("bad message id")),
            },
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

    fn set_custom_mode(&mut self, now: f64, custom_mode: u32) -> Result<(), AutopilotError> {
        let mode = CopterMode::from_custom_mode(custom_mode)
            .ok_or(AutopilotError::UnknownMode(custom_mode))?;
        self.set_mode(Seconds(now), mode);
        Ok(())
    }

    fn set_interval(&mut self, id: u32, interval: MessageInterval) -> Result<(), AutopilotError> {
        let s = self
            .streams
            .iter_mut()
            .find(|s| s.message_id == id)
            .ok_or(AutopilotError::UnknownStream(id))?;
        s.interval = match interval {
            MessageInterval::Default => s.default,
            MessageInterval::Disabled => None,
            MessageInterval::Every(d) => Some(d.as_secs_f64()),
        };
        // Sent at the next telemetry call, then every interval from there.
        s.next_due = None;
        Ok(())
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

    fn rc_override_active(&self, now: f64) -> Option<f64> {
        let (pwm, at) = self.rc_override?;
        let timeout = self.params.rc_override_time_s;
        if timeout == 0.0 || (timeout > 0.0 && now - at > timeout) {
            return None;
        }
        let span = f64::from(RC_THROTTLE_MAX_US - RC_THROTTLE_MIN_US);
        Some(((f64::from(pwm) - f64::from(RC_THROTTLE_MIN_US)) / span).clamp(0.0, 1.0))
    }

    // ----- Physics step ----------------------------------------------------

    /// Advances the autopilot by `dt` seconds to `now` with the world's
    /// `sensors`; returns the motors' throttle, 0–1. Non-finite sensor
    /// values keep the previous ones; a non-finite or negative `dt` counts
    /// as no time.
    pub fn step(&mut self, now: Seconds, dt: f64, sensors: &AutopilotSensors) -> f64 {
        let now = self.clock(now);
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
        self.read_sensors(sensors);
        self.count_battery(dt);

        // Expire set-points and overrides.
        if let Some((_, at)) = self.guided
            && now - at > self.params.guid_timeout_s
        {
            tracing::debug!("guided set-point timed out: holding altitude");
            self.guided = None;
            if self.source == ThrottleSource::Guided {
                self.engage_own_loop();
            }
        }
        if self.rc_override.is_some() && self.rc_override_active(now).is_none() {
            tracing::debug!("RC override timed out");
            self.rc_override = None;
        }

        let (demand, source) = if !self.armed {
            self.integral = 0.0;
            self.target_m = self.sensors.altitude_m;
            (0.0, ThrottleSource::Disarmed)
        } else {
            match self.mode {
                CopterMode::Stabilize => match self.rc_override_active(now) {
                    Some(t) => (t, ThrottleSource::RcOverride),
                    None => (self.pilot_throttle, ThrottleSource::Pilot),
                },
                CopterMode::AltHold => {
                    if let Some(stick) = self.rc_override_active(now) {
                        self.target_m += self.stick_climb_rate(stick) * dt;
                    }
                    (self.own_loop(dt), ThrottleSource::OwnLoop)
                }
                CopterMode::Guided | CopterMode::GuidedNoGps => match self.guided {
                    Some((GuidedSetpoint::Thrust(t), _)) => (t, ThrottleSource::Guided),
                    Some((GuidedSetpoint::ClimbRate(c), _)) => {
                        self.target_m += c * dt;
                        (self.own_loop(dt), ThrottleSource::Guided)
                    }
                    None => (self.own_loop(dt), ThrottleSource::OwnLoop),
                },
            }
        };
        self.source = source;
        self.demand = demand;
        self.learn_hover(dt);
        let throttle = self.compensate(demand);
        self.gain = if demand > 1e-9 {
            throttle / demand
        } else {
            self.compensation_gain()
        };
        self.throttle = if self.armed { throttle } else { 0.0 };
        self.throttle
    }

    fn read_sensors(&mut self, s: &AutopilotSensors) {
        let keep = |new: f64, old: f64| if new.is_finite() { new } else { old };
        self.sensors = AutopilotSensors {
            altitude_m: keep(s.altitude_m, self.sensors.altitude_m),
            climb_rate_mps: keep(s.climb_rate_mps, self.sensors.climb_rate_mps),
            battery_v: keep(s.battery_v, self.sensors.battery_v),
            battery_a: keep(s.battery_a, self.sensors.battery_a),
        };
    }

    fn count_battery(&mut self, dt: f64) {
        let (v, a) = (self.sensors.battery_v, self.sensors.battery_a);
        self.consumed_mah += a * dt / 3.6;
        self.energy_hj += v * a * dt / 100.0;
        let alpha = 1.0 - (-dt * 2.0 * std::f64::consts::PI * BATTERY_FILTER_HZ).exp();
        match self.filtered_v {
            None => {
                self.filtered_v = Some(v);
                self.filtered_a = a;
            }
            Some(fv) => {
                self.filtered_v = Some(fv + alpha * (v - fv));
                self.filtered_a += alpha * (a - self.filtered_a);
            }
        }
        // ArduPilot: normalised resting voltage, filtered (1 = off).
        let p = &self.params;
        let (vmax, vmin) = (p.mot_bat_volt_max, p.mot_bat_volt_min);
        if vmax <= 0.0 || vmin >= vmax {
            self.volt_ratio = 1.0;
        } else {
            let r_pack = p.bat_r_internal * f64::from(p.bat_n_cells);
            let resting = v + a * r_pack;
            let target = resting.clamp(vmin, vmax) / vmax;
            self.volt_ratio += alpha * (target - self.volt_ratio);
        }
    }

    /// The climb rate an ALT_HOLD throttle stick asks for: ±10 % dead band
    /// around mid-stick, PILOT_SPEED_UP at the ends.
    fn stick_climb_rate(&self, stick: f64) -> f64 {
        let speed = self.params.pilot_speed_up_cms / 100.0;
        if stick > 0.6 {
            speed * (stick - 0.6) / 0.4
        } else if stick < 0.4 {
            speed * (stick - 0.4) / 0.4
        } else {
            0.0
        }
    }

    /// The classical altitude loop: PID on the altitude error, derivative on
    /// the measured climb rate, plus the constant feed-forward
    /// MOT_THST_HOVER; conditional integration against wind-up.
    fn own_loop(&mut self, dt: f64) -> f64 {
        let p = &self.params;
        let e = self.target_m - self.sensors.altitude_m;
        let prop = p.alt_p * e;
        let deriv = -p.alt_d * self.sensors.climb_rate_mps;
        let ff = p.mot_thst_hover;
        let candidate = (self.integral + p.alt_i * e * dt).clamp(-p.alt_imax, p.alt_imax);
        let u = ff + prop + candidate + deriv;
        let winding =
            (u > 1.0 && candidate > self.integral) || (u < 0.0 && candidate < self.integral);
        if !winding {
            self.integral = candidate;
        }
        (ff + prop + self.integral + deriv).clamp(0.0, 1.0)
    }

    /// ArduPilot's MOT_HOVER_LEARN: in a steady hover, MOT_THST_HOVER
    /// follows the thrust demand with a 10 s time constant.
    fn learn_hover(&mut self, dt: f64) {
        let steady = self.armed
            && matches!(
                self.source,
                ThrottleSource::OwnLoop | ThrottleSource::Guided
            )
            && self.sensors.altitude_m > LANDED_ALTITUDE_M
            && self.sensors.climb_rate_mps.abs() < 0.6;
        if self.params.mot_hover_learn != 0 && steady && dt > 0.0 {
            let h = self.params.mot_thst_hover;
            let learnt = h + dt / (dt + HOVER_LEARN_TC_S) * (self.demand - h);
            self.params.mot_thst_hover = learnt.clamp(HOVER_RANGE.0, HOVER_RANGE.1);
        }
    }

    /// PX4's scale: V_charged / (V_cell + R·I), clamped to [1, 1.3], on the
    /// filtered readings; 1 when MC_BAT_SCALE_EN is off.
    fn px4_scale(&self) -> f64 {
        let p = &self.params;
        if !p.mc_bat_scale_en {
            return 1.0;
        }
        let v = self.filtered_v.unwrap_or(self.sensors.battery_v);
        let cell = v / f64::from(p.bat_n_cells.max(1)) + p.bat_r_internal * self.filtered_a;
        if cell > 0.0 {
            (p.bat_v_charged / cell).clamp(PX4_SCALE_RANGE.0, PX4_SCALE_RANGE.1)
        } else {
            PX4_SCALE_RANGE.1
        }
    }

    /// The gain the compensations would apply to a small demand.
    fn compensation_gain(&self) -> f64 {
        self.px4_scale() / self.volt_ratio.max(1e-3)
    }

    /// Thrust demand → motor throttle: PX4-style scale, then ArduPilot's
    /// thrust curve and voltage scaling (apply_thrust_curve_and_volt_scaling
    /// after the 1/lift_max compensation gain).
    fn compensate(&self, demand: f64) -> f64 {
        let thrust = demand * self.px4_scale();
        let v = self.volt_ratio.max(1e-3);
        let expo = self.params.mot_thst_expo;
        let lift_max = v * (1.0 - expo) + expo * v * v;
        let thrust = thrust / lift_max;
        let throttle = if expo.abs() < 1e-6 {
            lift_max * thrust
        } else {
            let disc = (1.0 - expo).powi(2) + 4.0 * expo * lift_max * thrust;
            ((expo - 1.0) + disc.max(0.0).sqrt()) / (2.0 * expo)
        };
        (throttle / v).clamp(0.0, 1.0)
    }

    // ----- MAVLink out -----------------------------------------------------

    /// The telemetry due at `now`: HEARTBEAT at 1 Hz; SYS_STATUS and
    /// BATTERY_STATUS at 1 Hz; GLOBAL_POSITION_INT and VFR_HUD at 4 Hz;
    /// ALTITUDE and ATTITUDE off — each until MAV_CMD_SET_MESSAGE_INTERVAL
    /// says otherwise. Scheduled on `now`, so a lockstep run is exact and
    /// a real-time one drifts only with its clock.
    pub fn telemetry(&mut self, now: Seconds) -> Vec<MavMessage> {
        let now = self.clock(now);
        let mut due = Vec::new();
        for s in &mut self.streams {
            let Some(interval) = s.interval else {
                continue;
            };
            // A µs of slack: `now` accumulated from steps is not exact.
            if s.next_due.is_none_or(|t| t <= now + 1e-6) {
                due.push(s.message_id);
                let next = s.next_due.unwrap_or(now) + interval;
                // Behind by more than an interval: restart from now rather
                // than send a burst.
                s.next_due = Some(if next <= now + 1e-6 {
                    now + interval
                } else {
                    next
                });
            }
        }
        due.into_iter()
            .filter_map(|id| self.build(id, now))
            .collect()
    }

    /// Builds message `id` from the current state, if it is one it sends.
    fn build(&self, id: u32, now: f64) -> Option<MavMessage> {
        let s = &self.sensors;
        let alt_amsl = self.config.home_amsl_m + s.altitude_m;
        Some(match id {
            MSG_HEARTBEAT => MavMessage::HEARTBEAT(self.heartbeat()),
            MSG_SYS_STATUS => {
                let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_BATTERY
                    | MavSysStatusSensor::MAV_SYS_STATUS_AHRS;
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: sensors,
                    load: 250,
                    voltage_battery: millivolts(s.battery_v),
                    current_battery: centiamps(s.battery_a),
                    drop_rate_comm: 0,
                    errors_comm: 0,
                    errors_count1: 0,
                    errors_count2: 0,
                    errors_count3: 0,
                    errors_count4: 0,
                    battery_remaining: self.soc_pct().round() as i8,
                    onboard_control_sensors_present_extended: MavSysStatusSensorExtended::empty(),
                    onboard_control_sensors_enabled_extended: MavSysStatusSensorExtended::empty(),
                    onboard_control_sensors_health_extended: MavSysStatusSensorExtended::empty(),
                })
            }
            MSG_BATTERY_STATUS => {
                let mut voltages = [u16::MAX; 10];
                voltages[0] = millivolts(s.battery_v);
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    current_consumed: self.consumed_mah.round() as i32,
                    energy_consumed: self.energy_hj.round() as i32,
                    temperature: i16::MAX,
                    voltages,
                    current_battery: centiamps(s.battery_a),
                    id: 0,
                    battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                    mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                    battery_remaining: self.soc_pct().round() as i8,
                    time_remaining: 0,
                    charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
                    voltages_ext: [0; 4],
                    mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
                    fault_bitmask: MavBatteryFault::empty(),
                })
            }
            MSG_GLOBAL_POSITION_INT => MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: self.time_boot_ms(),
                lat: 0,
                lon: 0,
                alt: (alt_amsl * 1000.0).round() as i32,
                relative_alt: (s.altitude_m * 1000.0).round() as i32,
                vx: 0,
                vy: 0,
                vz: (-s.climb_rate_mps * 100.0).round() as i16,
                hdg: u16::MAX,
            }),
            MSG_VFR_HUD => MavMessage::VFR_HUD(VFR_HUD_DATA {
                airspeed: 0.0,
                groundspeed: 0.0,
                alt: alt_amsl as f32,
                climb: s.climb_rate_mps as f32,
                heading: 0,
                throttle: (self.throttle * 100.0).round() as u16,
            }),
            MSG_ALTITUDE => MavMessage::ALTITUDE(ALTITUDE_DATA {
                time_usec: ((now - self.boot.unwrap_or(now)).max(0.0) * 1e6).round() as u64,
                altitude_monotonic: alt_amsl as f32,
                altitude_amsl: alt_amsl as f32,
                altitude_local: s.altitude_m as f32,
                altitude_relative: s.altitude_m as f32,
                altitude_terrain: -1000.0,
                bottom_clearance: -1.0,
            }),
            MSG_ATTITUDE => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: self.time_boot_ms(),
                roll: 0.0,
                pitch: 0.0,
                yaw: 0.0,
                rollspeed: 0.0,
                pitchspeed: 0.0,
                yawspeed: 0.0,
            }),
            _ => return None,
        })
    }

    fn heartbeat(&self) -> HEARTBEAT_DATA {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED;
        if self.mode.is_guided() {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        HEARTBEAT_DATA {
            custom_mode: self.mode.custom_mode(),
            mavtype: MavType::MAV_TYPE_HEXAROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode,
            system_status: if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: MAVLINK_VERSION,
        }
    }

    fn param_value_msg(&self, index: usize) -> MavMessage {
        let s = &PARAMS[index];
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: (s.get)(&self.params) as f32,
            param_count: PARAMS.len() as u16,
            param_index: index as u16,
            param_id: s.id.to_wire(),
            param_type: s.param_type,
        })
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

fn millivolts(v: f64) -> u16 {
    (v * 1000.0).round().clamp(0.0, 65534.0) as u16
}

/// Current in cA; −1 means "unknown" on the wire, so a tiny charging
/// current is reported as 0 rather than as that.
fn centiamps(a: f64) -> i16 {
    match (a * 100.0)
        .round()
        .clamp(-f64::from(i16::MAX), f64::from(i16::MAX)) as i16
    {
        -1 => 0,
        ca => ca,
    }
}

#[cfg(test)]
#[allow(deprecated)] // SET_MODE, GET_MESSAGE_INTERVAL: still sent by GCSs
mod tests {
    use super::*;
    use crate::link::messages::{
        self as msgs, ArmAction, AttitudeHold, CopterMode, MessageInterval,
    };
    use crate::sim::endpoint::{Plant, PointMass};
    use mavlink::dialects::common::{
        PARAM_REQUEST_READ_DATA, PARAM_SET_DATA, SET_ATTITUDE_TARGET_DATA, SET_MODE_DATA,
    };
    use std::time::Duration;

    const AP: Identity = Identity::new(SystemId(1), ComponentId::AUTOPILOT);
    const GCS: Identity = Identity::new(SystemId::GCS, ComponentId::MISSION_PLANNER);
    const COMPANION: Identity = Identity::new(SystemId(1), ComponentId::ONBOARD_COMPUTER);
    const DT: f64 = 0.005;

    /// The core flying a point mass at 200 Hz, with a clock.
    struct Rig {
        core: AutopilotCore,
        plant: PointMass,
        t: f64,
        throttle: f64,
    }

    impl Rig {
        fn new() -> Self {
            Self::with(AutopilotParams::default())
        }

        fn with(params: AutopilotParams) -> Self {
            Self {
                core: AutopilotCore::new(AutopilotConfig {
                    params,
                    ..AutopilotConfig::default()
                }),
                plant: PointMass::hexarotor(),
                t: 0.0,
                throttle: 0.0,
            }
        }

        fn send(&mut self, from: Identity, msg: MavMessage) -> Vec<MavMessage> {
            self.core.handle(Seconds(self.t), &from.header(), &msg)
        }

        /// Runs `seconds` of physics; returns the telemetry sent.
        fn run(&mut self, seconds: f64) -> Vec<MavMessage> {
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
        fn run_sending(&mut self, seconds: f64, from: Identity, msg: &MavMessage) {
            for _ in 0..(seconds / 0.05).round() as usize {
                self.send(from, msg.clone());
                self.run(0.05);
            }
        }

        fn arm_in(&mut self, mode: CopterMode) {
            self.core.set_mode(Seconds(self.t), mode);
            self.core.arm(Seconds(self.t)).unwrap();
        }

        /// Armed in ALT_HOLD, hovering at `alt` m, settled.
        fn hovering(alt: f64) -> Self {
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

    fn only_ack(replies: &[MavMessage]) -> &COMMAND_ACK_DATA {
        match replies {
            [MavMessage::COMMAND_ACK(a)] => a,
            other => panic!("expected one COMMAND_ACK, got {other:?}"),
        }
    }

    fn heartbeat_of(msgs: &[MavMessage]) -> &HEARTBEAT_DATA {
        msgs.iter()
            .rev()
            .find_map(|m| match m {
                MavMessage::HEARTBEAT(h) => Some(h),
                _ => None,
            })
            .expect("a heartbeat")
    }

    fn set_param(name: &str, value: f32) -> MavMessage {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }

    fn echoed(replies: &[MavMessage]) -> Option<(String, f32)> {
        match replies {
            [] => None,
            [MavMessage::PARAM_VALUE(v)] => {
                Some((v.param_id.to_str().unwrap().to_string(), v.param_value))
            }
            other => panic!("{other:?}"),
        }
    }

    fn thrust_msg(thrust: f32) -> MavMessage {
        msgs::attitude_thrust(AP, 0, thrust, AttitudeHold::level(0.0)).unwrap()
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
    fn parameter_protocol() {
        let mut rig = Rig::new();
        // List: every parameter, indexed, with the count.
        let list = rig.send(GCS, msgs::param_request_list(AP));
        assert_eq!(list.len(), PARAMS.len());
        for (i, m) in list.iter().enumerate() {
            let MavMessage::PARAM_VALUE(v) = m else {
                panic!("{m:?}")
            };
            assert_eq!(
                (usize::from(v.param_index), usize::from(v.param_count)),
                (i, PARAMS.len())
            );
        }
        let names: Vec<String> = AutopilotParams::names().map(|n| n.to_string()).collect();
        for required in [
            "MOT_THST_HOVER",
            "MOT_BAT_VOLT_MAX",
            "MOT_BAT_VOLT_MIN",
            "MC_BAT_SCALE_EN",
            "BAT_V_CHARGED",
            "BAT_R_INTERNAL",
            "GUID_OPTIONS",
            "GUID_TIMEOUT",
            "RC_OVERRIDE_TIME",
            "RCMAP_THROTTLE",
            "SIM_ALT_P",
            "SIM_ALT_I",
            "SIM_ALT_D",
        ] {
            assert!(names.iter().any(|n| n == required), "{required} missing");
        }
        // Read by name and by index.
        let read = rig.send(
            GCS,
            msgs::param_request_read(AP, &msgs::params::MOT_THST_HOVER),
        );
        assert_eq!(echoed(&read), Some(("MOT_THST_HOVER".into(), 0.5)));
        let by_index = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: 0,
            target_system: 1,
            target_component: 1,
            param_id: "IGNORED".into(),
        });
        assert_eq!(
            echoed(&rig.send(GCS, by_index)),
            Some(("MOT_THST_HOVER".into(), 0.5))
        );
        let unknown = msgs::param_request_read(AP, &ParamId::new("NO_SUCH").unwrap());
        assert_eq!(echoed(&rig.send(GCS, unknown)), None);
        // Set: echo of the new value, which takes effect.
        let echo = rig.send(COMPANION, set_param("MOT_THST_HOVER", 0.55));
        assert_eq!(echoed(&echo), Some(("MOT_THST_HOVER".into(), 0.55)));
        assert_eq!(rig.core.hover_thrust(), 0.55f32 as f64);
        // Out of range, NaN, or not whole for an integer: the old value.
        for (name, bad) in [
            ("MOT_THST_HOVER", 0.95),
            ("MOT_THST_HOVER", f32::NAN),
            ("RCMAP_THROTTLE", 3.5),
            ("RCMAP_THROTTLE", 0.0),
        ] {
            let old = rig.core.param(&ParamId::new(name).unwrap()).unwrap() as f32;
            assert_eq!(
                echoed(&rig.send(GCS, set_param(name, bad))),
                Some((name.into(), old))
            );
        }
        // Integer parameters take whole numbers sent as floats.
        assert_eq!(
            echoed(&rig.send(GCS, set_param("GUID_OPTIONS", 8.0))),
            Some(("GUID_OPTIONS".into(), 8.0))
        );
        assert_eq!(rig.core.params().guid_options, 8);
        // Unknown name: no echo at all.
        assert_eq!(
            echoed(&rig.send(GCS, set_param("NO_SUCH_PARAM", 1.0))),
            None
        );
        // The scenario API agrees.
        assert!(matches!(
            rig.core.set_param(&ParamId::new("NO_SUCH").unwrap(), 1.0),
            Err(AutopilotError::UnknownParam(_))
        ));
        assert_eq!(
            rig.core.set_param(&msgs::params::MOT_BAT_VOLT_MAX, 16.8),
            Ok(16.8)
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

    #[test]
    fn guided_falls_back_to_its_own_loop_after_guid_timeout() {
        let mut rig = Rig::hovering(5.0);
        rig.core
            .set_param(&msgs::params::GUID_OPTIONS, 8.0)
            .unwrap();
        rig.core.set_mode(Seconds(rig.t), CopterMode::GuidedNoGps);
        // A companion flies it at a hover-ish thrust, then goes silent.
        let hover = rig.core.throttle() as f32;
        rig.run_sending(5.0, COMPANION, &thrust_msg(hover));
        let alt = rig.plant.altitude_m;
        let last = rig.core.throttle();
        rig.run(2.9);
        assert_eq!(
            rig.core.throttle_source(),
            ThrottleSource::Guided,
            "within GUID_TIMEOUT"
        );
        assert_eq!(rig.core.throttle(), last);
        rig.run(0.2);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
        // Bumpless, and it holds where it was.
        assert!(
            (rig.core.throttle() - last).abs() < 0.02,
            "{} -> {}",
            last,
            rig.core.throttle()
        );
        rig.run(20.0);
        assert!((rig.plant.altitude_m - rig.core.altitude_target()).abs() < 0.1);
        assert!(
            (rig.core.altitude_target() - alt).abs() < 0.5,
            "{alt} {}",
            rig.core.altitude_target()
        );
        // GUID_TIMEOUT is a parameter.
        rig.core
            .set_param(&msgs::params::GUID_TIMEOUT, 0.5)
            .unwrap();
        rig.run_sending(1.0, COMPANION, &thrust_msg(hover));
        rig.run(0.6);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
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

    fn count(msgs: &[MavMessage], id: u32) -> usize {
        msgs.iter()
            .filter(|m| mavlink::Message::message_id(*m) == id)
            .count()
    }

    #[test]
    fn telemetry_at_default_and_requested_intervals() {
        let mut rig = Rig::new();
        let mut sent = rig.core.telemetry(Seconds(0.0));
        sent.extend(rig.run(10.0));
        // t = 0 … 10 s inclusive.
        assert_eq!(count(&sent, MSG_HEARTBEAT), 11);
        assert_eq!(count(&sent, MSG_SYS_STATUS), 11);
        assert_eq!(count(&sent, MSG_BATTERY_STATUS), 11);
        assert_eq!(count(&sent, MSG_GLOBAL_POSITION_INT), 41);
        assert_eq!(count(&sent, MSG_VFR_HUD), 41);
        assert_eq!(count(&sent, MSG_ALTITUDE), 0);

        let every = |ms| MessageInterval::Every(Duration::from_millis(ms));
        let ack = rig.send(
            COMPANION,
            msgs::set_message_interval(AP, MSG_ALTITUDE, every(20)),
        );
        assert_eq!(only_ack(&ack).result, MavResult::MAV_RESULT_ACCEPTED);
        rig.send(
            COMPANION,
            msgs::set_message_interval(AP, MSG_GLOBAL_POSITION_INT, MessageInterval::Disabled),
        );
        let sent = rig.run(10.0);
        assert_eq!(count(&sent, MSG_ALTITUDE), 500);
        assert_eq!(count(&sent, MSG_GLOBAL_POSITION_INT), 0);
        assert_eq!(count(&sent, MSG_HEARTBEAT), 10);
        // ALTITUDE's timestamps are 20 ms apart in its boot time.
        let stamps: Vec<u64> = sent
            .iter()
            .filter_map(|m| match m {
                MavMessage::ALTITUDE(a) => Some(a.time_usec),
                _ => None,
            })
            .collect();
        assert!(
            stamps.windows(2).all(|w| w[1] - w[0] == 20_000),
            "{:?}",
            &stamps[..5]
        );
        // Back to the default.
        rig.send(
            COMPANION,
            msgs::set_message_interval(AP, MSG_GLOBAL_POSITION_INT, MessageInterval::Default),
        );
        assert_eq!(count(&rig.run(10.0), MSG_GLOBAL_POSITION_INT), 40);
        // Unknown streams are refused.
        let ack = rig.send(COMPANION, msgs::set_message_interval(AP, 9999, every(100)));
        assert_eq!(only_ack(&ack).result, MavResult::MAV_RESULT_FAILED);
        // GET_MESSAGE_INTERVAL and REQUEST_MESSAGE answer with the message.
        let get = msgs::command_long(
            AP,
            MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL,
            [141.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        match rig.send(COMPANION, get).as_slice() {
            [MavMessage::COMMAND_ACK(a), MavMessage::MESSAGE_INTERVAL(i)] => {
                assert_eq!(a.result, MavResult::MAV_RESULT_ACCEPTED);
                assert_eq!((i.message_id, i.interval_us), (141, 20_000));
            }
            other => panic!("{other:?}"),
        }
        match rig
            .send(COMPANION, msgs::request_message(AP, MSG_BATTERY_STATUS))
            .as_slice()
        {
            [MavMessage::COMMAND_ACK(a), MavMessage::BATTERY_STATUS(_)] => {
                assert_eq!(a.result, MavResult::MAV_RESULT_ACCEPTED)
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn battery_counts_coulombs_from_100_percent_at_boot() {
        let mut rig = Rig::new();
        // A part-charged pack still reads 100 % at boot, like ArduPilot.
        rig.plant.consumed_mah = 11_000.0;
        rig.arm_in(CopterMode::Stabilize);
        rig.core.set_pilot_throttle(0.5);
        rig.run(360.0);
        // 40 A for 0.1 h = 4000 mAh of 22000.
        assert!(
            (rig.core.consumed_mah() - 4000.0).abs() < 1.0,
            "{}",
            rig.core.consumed_mah()
        );
        assert!((rig.core.soc_pct() - (100.0 - 4000.0 / 220.0)).abs() < 0.01);
        let status = rig.core.build(MSG_BATTERY_STATUS, rig.t).unwrap();
        let MavMessage::BATTERY_STATUS(b) = status else {
            unreachable!()
        };
        assert_eq!(b.current_consumed, 4000);
        assert_eq!(b.current_battery, 4000);
        assert_eq!(b.voltages[0], millivolts(rig.plant.ocv() - 0.8));
        assert!(b.voltages[1..].iter().all(|&v| v == u16::MAX));
        assert_eq!(b.voltages_ext, [0; 4]);
        assert_eq!(b.battery_remaining, 82);
        assert_eq!(b.fault_bitmask, MavBatteryFault::empty());
        assert_eq!(b.temperature, i16::MAX);
        assert!(b.energy_consumed > 0);
        let MavMessage::SYS_STATUS(s) = rig.core.build(MSG_SYS_STATUS, rig.t).unwrap() else {
            unreachable!()
        };
        assert_eq!((s.current_battery, s.battery_remaining), (4000, 82));
        assert_eq!(
            s.onboard_control_sensors_present_extended,
            MavSysStatusSensorExtended::empty()
        );
    }

    #[test]
    fn own_loop_is_the_classical_baseline() {
        let mut rig = Rig::new();
        rig.arm_in(CopterMode::AltHold);
        rig.core.set_altitude_target(5.0);
        let sent = rig.run(40.0);
        assert!((rig.plant.altitude_m - 5.0).abs() < 0.05);
        // The feed-forward is MOT_THST_HOVER; the integrator makes up the rest.
        let last_alt = sent.iter().rev().find_map(|m| match m {
            MavMessage::GLOBAL_POSITION_INT(p) => Some(p.relative_alt),
            _ => None,
        });
        assert!((last_alt.unwrap() - 5000).abs() < 50);
        // A drained pack sags: the same loop needs its integrator more.
        let i_full = rig.core.integral;
        rig.plant.consumed_mah = 18_000.0;
        rig.run(60.0);
        assert!((rig.plant.altitude_m - 5.0).abs() < 0.05);
        assert!(
            rig.core.integral > i_full + 0.05,
            "{} vs {}",
            rig.core.integral,
            i_full
        );
    }

    fn steady_sensors(v: f64, a: f64) -> AutopilotSensors {
        AutopilotSensors {
            altitude_m: 5.0,
            climb_rate_mps: 0.0,
            battery_v: v,
            battery_a: a,
        }
    }

    /// Runs the core alone in STABILIZE at a pilot demand of 0.5 on fixed
    /// battery readings; returns throttle / demand.
    fn gain_at(params: AutopilotParams, v: f64, a: f64) -> f64 {
        let mut core = AutopilotCore::new(AutopilotConfig {
            params,
            ..Default::default()
        });
        core.arm(Seconds(0.0)).unwrap();
        core.set_pilot_throttle(0.5);
        let mut u = 0.0;
        for i in 1..=2000 {
            u = core.step(Seconds(i as f64 * DT), DT, &steady_sensors(v, a));
        }
        u / 0.5
    }

    #[test]
    fn sag_compensations() {
        let off = AutopilotParams::default();
        assert_eq!(gain_at(off.clone(), 14.0, 40.0), 1.0);
        // ArduPilot: throttle / (resting voltage / MOT_BAT_VOLT_MAX).
        let ardu = AutopilotParams {
            mot_bat_volt_max: 16.8,
            mot_bat_volt_min: 13.2,
            ..off.clone()
        };
        let resting = 14.0 + 40.0 * 0.005 * 4.0;
        assert!((gain_at(ardu.clone(), 14.0, 40.0) - 16.8 / resting).abs() < 1e-3);
        // Clamped at MOT_BAT_VOLT_MIN.
        assert!((gain_at(ardu, 12.0, 0.0) - 16.8 / 13.2).abs() < 1e-3);
        // PX4-style: V_charged / (V_cell + R·I), in [1, 1.3].
        let px4 = AutopilotParams {
            mc_bat_scale_en: true,
            ..off
        };
        let cell = 14.0 / 4.0 + 0.005 * 40.0;
        assert!((gain_at(px4.clone(), 14.0, 40.0) - 4.05 / cell).abs() < 1e-3);
        assert_eq!(gain_at(px4.clone(), 16.8, 0.0), 1.0);
        assert!((gain_at(px4, 11.0, 40.0) - 1.3).abs() < 1e-9);
    }

    #[test]
    fn hover_learning_when_enabled() {
        let mut rig = Rig::hovering(5.0);
        assert_eq!(rig.core.hover_thrust(), 0.5, "off by default");
        rig.core
            .set_param(&msgs::params::MOT_HOVER_LEARN, 2.0)
            .unwrap();
        let demand = rig.core.status().demand;
        rig.run(60.0);
        assert!(
            (rig.core.hover_thrust() - demand).abs() < 0.005,
            "{} vs {demand}",
            rig.core.hover_thrust()
        );
    }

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
