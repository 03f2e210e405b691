//! The parameter table: the typed [`AutopilotParams`], each also reachable
//! by its ArduPilot (or PX4) name through the MAVLink parameter protocol.

use mavlink::dialects::common::{
    MavMessage, MavParamType, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA, PARAM_VALUE_DATA,
};

use super::flight::HOVER_RANGE;
use super::{AutopilotCore, AutopilotError};
use crate::link::messages::{self as msgs, ParamId, params};

/// The fake autopilot's parameters, typed. Each is also reachable through
/// the MAVLink parameter protocol under its ArduPilot (or PX4) name, in
/// ArduPilot's units (cm, cm/s, cm/s², d% where ArduPilot uses them).
///
/// Two sets of defaults: [`Default`] is the classic fake (a PID altitude
/// loop, linear motors: the bench and PX4-style baseline, and what the
/// unit tests fly), [`AutopilotParams::arducopter`] is ArduCopter 4.7's
/// own (AC_PosControl at its default gains, AP_Motors' thrust curve and
/// spin range, hover learning on).
#[derive(Debug, Clone, PartialEq)]
pub struct AutopilotParams {
    /// SIM_AP_MODEL: whose altitude control and motor output it runs —
    /// 0 the classic fake (the SIM_ALT_* PID), 1 ArduCopter's
    /// (AC_PosControl's cascade, AP_MotorsMulticopter's throttle filter,
    /// air-density compensation and resistance-estimated resting voltage).
    pub sim_ap_model: u8,
    /// MOT_THST_HOVER: hover throttle, the altitude loop's feed-forward.
    /// Default 0.5 (the world hovers at about 50 % on a full pack).
    pub mot_thst_hover: f64,
    /// MOT_HOVER_LEARN: 0 off (default, so the classical baseline stays
    /// classical), 1 learn, 2 learn and save (ArduCopter's default).
    pub mot_hover_learn: u8,
    /// MOT_BAT_VOLT_MAX: ArduPilot voltage compensation, upper pack voltage;
    /// 0 (default) = off.
    pub mot_bat_volt_max: f64,
    /// MOT_BAT_VOLT_MIN: its lower pack voltage. Default 0.
    pub mot_bat_volt_min: f64,
    /// MOT_THST_EXPO: thrust curve expo. Default 0 (linear): the paper's
    /// actuator maps throttle to thrust itself, and the autopilot should
    /// not linearise a curve it does not know; ArduCopter's 0.65 matches
    /// the SITL-style motors of the hover world.
    pub mot_thst_expo: f64,
    /// MOT_SPIN_MIN: ESC output at zero thrust, 0–1 of the PWM range.
    /// Default 0 (classic); ArduCopter 0.15.
    pub mot_spin_min: f64,
    /// MOT_SPIN_MAX: ESC output at full thrust. Default 1 (classic);
    /// ArduCopter 0.95.
    pub mot_spin_max: f64,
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
    /// PILOT_SPEED_DN: ALT_HOLD's descent rate limit, cm/s; 0 (default)
    /// uses PILOT_SPEED_UP.
    pub pilot_speed_dn_cms: f64,
    /// PILOT_ACCEL_Z: ALT_HOLD's vertical acceleration limit, cm/s².
    /// Default 250.
    pub pilot_accel_z_cmss: f64,
    /// WPNAV_SPEED_UP: GUIDED's climb rate limit, cm/s. Default 250.
    pub wpnav_speed_up_cms: f64,
    /// WPNAV_SPEED_DN: GUIDED's descent rate limit, cm/s. Default 150.
    pub wpnav_speed_dn_cms: f64,
    /// WPNAV_ACCEL_Z: GUIDED's vertical acceleration limit, cm/s².
    /// Default 100.
    pub wpnav_accel_z_cmss: f64,
    /// PSC_POSZ_P: altitude error → climb rate, 1/s. Default 1.
    pub psc_posz_p: f64,
    /// PSC_VELZ_P: climb-rate error → acceleration, 1/s. Default 5.
    pub psc_velz_p: f64,
    /// PSC_VELZ_I. Default 0.
    pub psc_velz_i: f64,
    /// PSC_VELZ_IMAX: cm/s². Default 1000.
    pub psc_velz_imax: f64,
    /// PSC_VELZ_D. Default 0.
    pub psc_velz_d: f64,
    /// PSC_VELZ_FF. Default 0.
    pub psc_velz_ff: f64,
    /// PSC_VELZ_FLTE: climb-rate error filter, Hz. Default 5.
    pub psc_velz_flte: f64,
    /// PSC_VELZ_FLTD: its derivative filter, Hz. Default 5.
    pub psc_velz_fltd: f64,
    /// PSC_ACCZ_P: acceleration error → thrust, d% per cm/s². Default 0.5.
    pub psc_accz_p: f64,
    /// PSC_ACCZ_I. Default 1.
    pub psc_accz_i: f64,
    /// PSC_ACCZ_D. Default 0.
    pub psc_accz_d: f64,
    /// PSC_ACCZ_FF. Default 0.
    pub psc_accz_ff: f64,
    /// PSC_ACCZ_IMAX: d% (800 = 0.8 of full thrust; raised in flight to
    /// MOT_THST_HOVER if that is more). Default 800.
    pub psc_accz_imax: f64,
    /// PSC_ACCZ_FLTT: acceleration target filter, Hz. Default 0 (off).
    pub psc_accz_fltt: f64,
    /// PSC_ACCZ_FLTE: acceleration error filter, Hz. Default 20.
    pub psc_accz_flte: f64,
    /// PSC_ACCZ_FLTD: its derivative filter, Hz. Default 0 (off).
    pub psc_accz_fltd: f64,
    /// PSC_JERK_Z: jerk limit of the vertical input shaping, m/s³.
    /// Default 5.
    pub psc_jerk_z: f64,
    /// COM_OF_LOSS_T (PX4): OFFBOARD needs a set-point younger than this
    /// to be entered, and leaves on COM_OBL_RC_ACT when none is, s.
    /// Default 1 (PX4's).
    pub com_of_loss_t_s: f64,
    /// COM_OBL_RC_ACT (PX4): where a lost offboard stream goes: 0 POSCTL
    /// (default), 1 ALTCTL, 2 STABILIZED, 3 AUTO.RTL, 4 AUTO.LAND, 5
    /// AUTO.LOITER, 6 terminate, 7 disarm.
    pub com_obl_rc_act: u8,
    /// BAT1_SOURCE (PX4): 0 its power module (default), 1 external
    /// (MAVLink BATTERY_STATUS from a companion), 2 ESCs (not modelled:
    /// as 0).
    pub bat1_source: u8,
    /// BAT_LOW_THR (PX4): remaining fraction below which the battery is
    /// low. Default 0.15.
    pub bat_low_thr: f64,
    /// BAT_CRIT_THR (PX4): critical. Default 0.07.
    pub bat_crit_thr: f64,
    /// BAT_EMERGEN_THR (PX4): emergency. Default 0.05.
    pub bat_emergen_thr: f64,
    /// COM_LOW_BAT_ACT (PX4): 0 warn (default), 1 return, 2 land, 3 return
    /// at critical and land at emergency.
    pub com_low_bat_act: u8,
    /// MIS_TAKEOFF_ALT (PX4): AUTO.TAKEOFF's altitude, m. Default 2.5.
    pub mis_takeoff_alt_m: f64,
    /// MPC_LAND_SPEED (PX4): AUTO.LAND's descent rate, m/s. Default 0.7.
    pub mpc_land_speed_mps: f64,
    /// BATT_MONITOR (ArduPilot): the battery monitor's backend: 4 analog
    /// voltage and current (default: the fake's power module), 29 the
    /// scripting backend that socpilot's script feeds.
    pub batt_monitor: u8,
    /// BATT_LOW_VOLT (ArduPilot): low failsafe pack voltage, V. Default 10.5
    /// (ArduPilot's).
    pub batt_low_volt: f64,
    /// BATT_CRT_VOLT (ArduPilot): critical failsafe pack voltage, V; 0 off
    /// (default).
    pub batt_crt_volt: f64,
    /// BATT_LOW_MAH (ArduPilot): low failsafe remaining mAh; 0 off (default).
    pub batt_low_mah: f64,
    /// BATT_CRT_MAH (ArduPilot): critical failsafe remaining mAh; 0 off
    /// (default).
    pub batt_crt_mah: f64,
    /// BATT_FS_LOW_ACT (ArduCopter): 0 none (default), 1 land, 2 RTL, 3
    /// SmartRTL or RTL, 4 SmartRTL or land, 5 terminate, 6 auto DO_LAND_START
    /// or RTL, 7 brake or land.
    pub batt_fs_low_act: u8,
    /// BATT_FS_CRT_ACT (ArduCopter): as BATT_FS_LOW_ACT, for critical.
    /// Default 0.
    pub batt_fs_crt_act: u8,
    /// BATT_FS_VOLTSRC (ArduPilot): 0 raw voltage (default), 1 sag-corrected.
    pub batt_fs_voltsrc: u8,
    /// BATT_LOW_TIMER (ArduPilot): seconds the voltage must stay below a
    /// threshold before the failsafe triggers. Default 10.
    pub batt_low_timer_s: f64,
    /// BATT_ARM_VOLT (ArduPilot): arming refused below this voltage; 0 off
    /// (default).
    pub batt_arm_volt: f64,
    /// BATT_ARM_MAH (ArduPilot): arming refused below this remaining mAh; 0
    /// off (default).
    pub batt_arm_mah: f64,
    /// SCR_ENABLE (ArduPilot): scripting on. Default 1 in the fake, whose
    /// SD card holds socpilot's script whenever `hover_bridge` is set.
    pub scr_enable: u8,
    /// The script's own parameters (SOCP_*), present only while it runs.
    pub socp: ScriptParams,
    /// COM_FLTT_LOW_ACT (PX4): the remaining-flight-time failsafe's action:
    /// 0 none, 1 warning, 3 return (default, PX4's).
    pub com_fltt_low_act: u8,
    /// COM_RC_IN_MODE (PX4): 0 RC only (default), 1 MAVLink joystick only,
    /// 2 either with fallback, 3 either, 4 stick input disabled.
    pub com_rc_in_mode: u8,
    /// COM_SPOOLUP_TIME (PX4): after arming, an unhealthy battery disarms
    /// for this long instead of only warning, s. Default 1.
    pub com_spoolup_time_s: f64,
    /// MAV_0_FORWARD (PX4): forwarding on instance 0 (the telemetry radio).
    /// Default 1 (PX4's).
    pub mav_0_forward: u8,
    /// MAV_1_FORWARD (PX4): forwarding on instance 1 (the companion).
    /// Default 0 (PX4's).
    pub mav_1_forward: u8,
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
            sim_ap_model: AP_MODEL_CLASSIC,
            mot_thst_hover: 0.5,
            mot_hover_learn: 0,
            mot_bat_volt_max: 0.0,
            mot_bat_volt_min: 0.0,
            mot_thst_expo: 0.0,
            mot_spin_min: 0.0,
            mot_spin_max: 1.0,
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
            pilot_speed_dn_cms: 0.0,
            pilot_accel_z_cmss: 250.0,
            wpnav_speed_up_cms: 250.0,
            wpnav_speed_dn_cms: 150.0,
            wpnav_accel_z_cmss: 100.0,
            psc_posz_p: 1.0,
            psc_velz_p: 5.0,
            psc_velz_i: 0.0,
            psc_velz_imax: 1000.0,
            psc_velz_d: 0.0,
            psc_velz_ff: 0.0,
            psc_velz_flte: 5.0,
            psc_velz_fltd: 5.0,
            psc_accz_p: 0.5,
            psc_accz_i: 1.0,
            psc_accz_d: 0.0,
            psc_accz_ff: 0.0,
            psc_accz_imax: 800.0,
            psc_accz_fltt: 0.0,
            psc_accz_flte: 20.0,
            psc_accz_fltd: 0.0,
            psc_jerk_z: 5.0,
            com_of_loss_t_s: 1.0,
            com_obl_rc_act: 0,
            bat1_source: 0,
            bat_low_thr: 0.15,
            bat_crit_thr: 0.07,
            bat_emergen_thr: 0.05,
            com_low_bat_act: 0,
            mis_takeoff_alt_m: 2.5,
            mpc_land_speed_mps: 0.7,
            batt_monitor: 4,
            batt_low_volt: 10.5,
            batt_crt_volt: 0.0,
            batt_low_mah: 0.0,
            batt_crt_mah: 0.0,
            batt_fs_low_act: 0,
            batt_fs_crt_act: 0,
            batt_fs_voltsrc: 0,
            batt_low_timer_s: 10.0,
            batt_arm_volt: 0.0,
            batt_arm_mah: 0.0,
            scr_enable: 1,
            socp: ScriptParams::default(),
            com_fltt_low_act: 3,
            com_rc_in_mode: 0,
            com_spoolup_time_s: 1.0,
            mav_0_forward: 1,
            mav_1_forward: 0,
            alt_p: 0.12,
            alt_i: 0.03,
            alt_d: 0.08,
            alt_imax: 0.2,
        }
    }
}

/// The parameters socpilot's ArduPilot script adds (table key 87, prefix
/// SOCP_), with the script's defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptParams {
    /// SOCP_ENABLE: 0 hands nothing over. Default 1.
    pub enable: u8,
    /// SOCP_BATT: the ArduPilot battery instance fed (1 = BATT_). Default 1.
    pub batt: u8,
    /// SOCP_SYSID: socpilot's system id; 0 (default) the vehicle's own.
    pub sysid: u8,
    /// SOCP_COMPID: socpilot's battery component. Default 180.
    pub compid: u8,
    /// SOCP_MAV_ID: the BATTERY_STATUS id taken; -1 any. Default 0.
    pub mav_id: i16,
    /// SOCP_TIMEOUT: ms without a message before the battery is unhealthy
    /// (until then the script hands the last state over again). Default
    /// 5000: a socpilot restart (systemd's RestartSec 2 s, its start, one
    /// 2 Hz period) stays within it.
    pub timeout_ms: f64,
    /// SOCP_MAH_SRC: 0 consumed mAh from SOC (default), 1 socpilot's count.
    pub mah_src: u8,
    /// SOCP_HOVER: 1 applies socpilot's hover feed-forward (default).
    pub hover: u8,
}

impl Default for ScriptParams {
    fn default() -> Self {
        Self {
            enable: 1,
            batt: 1,
            sysid: 0,
            compid: 180,
            mav_id: 0,
            timeout_ms: 5000.0,
            mah_src: 0,
            hover: 1,
        }
    }
}

/// SIM_AP_MODEL 0: the classic fake's PID altitude loop.
pub const AP_MODEL_CLASSIC: u8 = 0;
/// SIM_AP_MODEL 1: ArduCopter's AC_PosControl and AP_Motors.
pub const AP_MODEL_ARDUCOPTER: u8 = 1;

impl AutopilotParams {
    /// ArduCopter 4.7's defaults for what this autopilot models
    /// (AC_PosControl.cpp's POSCONTROL_* gains, AP_MotorsMulticopter's
    /// MOT_THST_EXPO 0.65, MOT_SPIN_MIN 0.15, MOT_SPIN_MAX 0.95,
    /// MOT_HOVER_LEARN 2), hovering at `hover` (MOT_THST_HOVER, as learnt on
    /// this vehicle); the rest as [`Default`].
    pub fn arducopter(hover: f64) -> Self {
        Self {
            sim_ap_model: AP_MODEL_ARDUCOPTER,
            mot_thst_hover: hover.clamp(HOVER_RANGE.0, HOVER_RANGE.1),
            mot_hover_learn: 2,
            mot_thst_expo: 0.65,
            mot_spin_min: 0.15,
            mot_spin_max: 0.95,
            ..Self::default()
        }
    }

    /// Whether ArduCopter's own altitude control and motor output run.
    pub fn is_arducopter(&self) -> bool {
        self.sim_ap_model == AP_MODEL_ARDUCOPTER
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
    /// One of socpilot's script's (SOCP_*): listed only while it runs.
    script: bool,
}

const REAL: MavParamType = MavParamType::MAV_PARAM_TYPE_REAL32;
const INT8: MavParamType = MavParamType::MAV_PARAM_TYPE_INT8;
const INT16: MavParamType = MavParamType::MAV_PARAM_TYPE_INT16;
const INT32: MavParamType = MavParamType::MAV_PARAM_TYPE_INT32;

impl ParamSpec {
    const fn new(
        id: ParamId,
        param_type: MavParamType,
        (min, max): (f64, f64),
        get: fn(&AutopilotParams) -> f64,
        set: fn(&mut AutopilotParams, f64),
    ) -> Self {
        Self {
            id,
            param_type,
            min,
            max,
            get,
            set,
            script: false,
        }
    }
}

/// One [`ParamSpec`] for the field `$field` and its accessors: an `f64`
/// field as it is, `as bool` or `as` an integer type for the others.
macro_rules! param {
    ($id:expr, $type:expr, $range:expr, $field:ident) => {
        ParamSpec::new($id, $type, $range, |p| p.$field, |p, v| p.$field = v)
    };
    ($id:expr, $type:expr, $range:expr, $field:ident as bool) => {
        ParamSpec::new(
            $id,
            $type,
            $range,
            |p| f64::from(u8::from(p.$field)),
            |p, v| p.$field = v != 0.0,
        )
    };
    ($id:expr, $type:expr, $range:expr, $field:ident as $int:ty) => {
        ParamSpec::new(
            $id,
            $type,
            $range,
            |p| f64::from(p.$field),
            |p, v| p.$field = v as $int,
        )
    };
}

/// One [`ParamSpec`] of socpilot's script's table ([`ScriptParams`]).
macro_rules! script {
    ($id:expr, $type:expr, $range:expr, $field:ident) => {
        ParamSpec {
            script: true,
            ..ParamSpec::new(
                $id,
                $type,
                $range,
                |p| p.socp.$field,
                |p, v| p.socp.$field = v,
            )
        }
    };
    ($id:expr, $type:expr, $range:expr, $field:ident as $int:ty) => {
        ParamSpec {
            script: true,
            ..ParamSpec::new(
                $id,
                $type,
                $range,
                |p| f64::from(p.socp.$field),
                |p, v| p.socp.$field = v as $int,
            )
        }
    };
}

/// The parameter table, in PARAM_REQUEST_LIST order: name, wire type,
/// accepted range, field.
#[rustfmt::skip]
const PARAMS: &[ParamSpec] = &[
    param!(params::MOT_THST_HOVER, REAL, HOVER_RANGE, mot_thst_hover),
    param!(params::MOT_HOVER_LEARN, INT8, (0.0, 2.0), mot_hover_learn as u8),
    param!(params::MOT_BAT_VOLT_MAX, REAL, (0.0, 100.0), mot_bat_volt_max),
    param!(params::MOT_BAT_VOLT_MIN, REAL, (0.0, 100.0), mot_bat_volt_min),
    param!(ParamId::known("MOT_THST_EXPO"), REAL, (0.0, 1.0), mot_thst_expo),
    param!(params::MC_BAT_SCALE_EN, INT32, (0.0, 1.0), mc_bat_scale_en as bool),
    param!(ParamId::known("BAT_V_CHARGED"), REAL, (3.0, 4.5), bat_v_charged),
    param!(ParamId::known("BAT_R_INTERNAL"), REAL, (0.0, 0.5), bat_r_internal),
    param!(ParamId::known("BAT_N_CELLS"), INT32, (1.0, 14.0), bat_n_cells as u8),
    param!(ParamId::known("BATT_CAPACITY"), INT32, (1.0, 1_000_000.0), batt_capacity_mah),
    param!(params::GUID_OPTIONS, INT32, (0.0, 65535.0), guid_options as u32),
    param!(params::GUID_TIMEOUT, REAL, (0.1, 5.0), guid_timeout_s),
    param!(params::RC_OVERRIDE_TIME, REAL, (-1.0, 120.0), rc_override_time_s),
    param!(params::RCMAP_THROTTLE, INT8, (1.0, 18.0), rcmap_throttle as u8),
    param!(params::SYSID_MYGCS, INT16, (1.0, 255.0), sysid_mygcs as u8),
    param!(ParamId::known("PILOT_SPEED_UP"), INT16, (10.0, 1000.0), pilot_speed_up_cms),
    param!(ParamId::known("SIM_ALT_P"), REAL, (0.0, 5.0), alt_p),
    param!(ParamId::known("SIM_ALT_I"), REAL, (0.0, 5.0), alt_i),
    param!(ParamId::known("SIM_ALT_D"), REAL, (0.0, 5.0), alt_d),
    param!(ParamId::known("SIM_ALT_IMAX"), REAL, (0.0, 1.0), alt_imax),
    param!(ParamId::known("SIM_AP_MODEL"), INT8, (0.0, 1.0), sim_ap_model as u8),
    param!(ParamId::known("MOT_SPIN_MIN"), REAL, (0.0, 0.5), mot_spin_min),
    param!(ParamId::known("MOT_SPIN_MAX"), REAL, (0.5, 1.0), mot_spin_max),
    param!(ParamId::known("PILOT_SPEED_DN"), INT16, (0.0, 500.0), pilot_speed_dn_cms),
    param!(ParamId::known("PILOT_ACCEL_Z"), INT16, (50.0, 500.0), pilot_accel_z_cmss),
    param!(ParamId::known("WPNAV_SPEED_UP"), REAL, (10.0, 1000.0), wpnav_speed_up_cms),
    param!(ParamId::known("WPNAV_SPEED_DN"), REAL, (10.0, 500.0), wpnav_speed_dn_cms),
    param!(ParamId::known("WPNAV_ACCEL_Z"), REAL, (50.0, 500.0), wpnav_accel_z_cmss),
    param!(ParamId::known("PSC_POSZ_P"), REAL, (0.0, 10.0), psc_posz_p),
    param!(ParamId::known("PSC_VELZ_P"), REAL, (0.0, 20.0), psc_velz_p),
    param!(ParamId::known("PSC_VELZ_I"), REAL, (0.0, 10.0), psc_velz_i),
    param!(ParamId::known("PSC_VELZ_IMAX"), REAL, (0.0, 4000.0), psc_velz_imax),
    param!(ParamId::known("PSC_VELZ_D"), REAL, (0.0, 10.0), psc_velz_d),
    param!(ParamId::known("PSC_VELZ_FF"), REAL, (0.0, 10.0), psc_velz_ff),
    param!(ParamId::known("PSC_VELZ_FLTE"), REAL, (0.0, 100.0), psc_velz_flte),
    param!(ParamId::known("PSC_VELZ_FLTD"), REAL, (0.0, 100.0), psc_velz_fltd),
    param!(ParamId::known("PSC_ACCZ_P"), REAL, (0.0, 5.0), psc_accz_p),
    param!(ParamId::known("PSC_ACCZ_I"), REAL, (0.0, 10.0), psc_accz_i),
    param!(ParamId::known("PSC_ACCZ_D"), REAL, (0.0, 5.0), psc_accz_d),
    param!(ParamId::known("PSC_ACCZ_FF"), REAL, (0.0, 5.0), psc_accz_ff),
    param!(ParamId::known("PSC_ACCZ_IMAX"), REAL, (0.0, 1000.0), psc_accz_imax),
    param!(ParamId::known("PSC_ACCZ_FLTT"), REAL, (0.0, 100.0), psc_accz_fltt),
    param!(ParamId::known("PSC_ACCZ_FLTE"), REAL, (0.0, 100.0), psc_accz_flte),
    param!(ParamId::known("PSC_ACCZ_FLTD"), REAL, (0.0, 100.0), psc_accz_fltd),
    param!(ParamId::known("PSC_JERK_Z"), REAL, (1.0, 50.0), psc_jerk_z),
    param!(params::COM_OF_LOSS_T, REAL, (0.0, 60.0), com_of_loss_t_s),
    param!(ParamId::known("COM_OBL_RC_ACT"), INT32, (0.0, 7.0), com_obl_rc_act as u8),
    param!(ParamId::known("BAT1_SOURCE"), INT32, (0.0, 2.0), bat1_source as u8),
    param!(ParamId::known("BAT_LOW_THR"), REAL, (0.12, 0.5), bat_low_thr),
    param!(ParamId::known("BAT_CRIT_THR"), REAL, (0.05, 0.25), bat_crit_thr),
    param!(ParamId::known("BAT_EMERGEN_THR"), REAL, (0.03, 0.1), bat_emergen_thr),
    param!(ParamId::known("COM_LOW_BAT_ACT"), INT32, (0.0, 3.0), com_low_bat_act as u8),
    param!(ParamId::known("MIS_TAKEOFF_ALT"), REAL, (0.0, 80.0), mis_takeoff_alt_m),
    param!(ParamId::known("MPC_LAND_SPEED"), REAL, (0.6, 3.0), mpc_land_speed_mps),
    param!(ParamId::known("BATT_MONITOR"), INT8, (0.0, 40.0), batt_monitor as u8),
    param!(ParamId::known("BATT_LOW_VOLT"), REAL, (0.0, 120.0), batt_low_volt),
    param!(ParamId::known("BATT_CRT_VOLT"), REAL, (0.0, 120.0), batt_crt_volt),
    param!(ParamId::known("BATT_LOW_MAH"), REAL, (0.0, 1_000_000.0), batt_low_mah),
    param!(ParamId::known("BATT_CRT_MAH"), REAL, (0.0, 1_000_000.0), batt_crt_mah),
    param!(ParamId::known("BATT_FS_LOW_ACT"), INT8, (0.0, 7.0), batt_fs_low_act as u8),
    param!(ParamId::known("BATT_FS_CRT_ACT"), INT8, (0.0, 7.0), batt_fs_crt_act as u8),
    param!(ParamId::known("BATT_FS_VOLTSRC"), INT8, (0.0, 1.0), batt_fs_voltsrc as u8),
    param!(ParamId::known("BATT_LOW_TIMER"), INT8, (0.0, 120.0), batt_low_timer_s),
    param!(ParamId::known("BATT_ARM_VOLT"), REAL, (0.0, 120.0), batt_arm_volt),
    param!(ParamId::known("BATT_ARM_MAH"), INT32, (0.0, 1_000_000.0), batt_arm_mah),
    param!(ParamId::known("SCR_ENABLE"), INT8, (0.0, 2.0), scr_enable as u8),
    param!(ParamId::known("COM_FLTT_LOW_ACT"), INT32, (0.0, 3.0), com_fltt_low_act as u8),
    param!(ParamId::known("COM_RC_IN_MODE"), INT32, (0.0, 4.0), com_rc_in_mode as u8),
    param!(ParamId::known("COM_SPOOLUP_TIME"), REAL, (0.0, 30.0), com_spoolup_time_s),
    param!(ParamId::known("MAV_0_FORWARD"), INT32, (0.0, 1.0), mav_0_forward as u8),
    param!(ParamId::known("MAV_1_FORWARD"), INT32, (0.0, 1.0), mav_1_forward as u8),
    // PX4's names for what the fake keeps under the generic ones.
    param!(ParamId::known("BAT1_N_CELLS"), INT32, (1.0, 14.0), bat_n_cells as u8),
    param!(ParamId::known("BAT1_CAPACITY"), REAL, (1.0, 1_000_000.0), batt_capacity_mah),
    // socpilot's script's table, present only while the script runs.
    script!(ParamId::known("SOCP_ENABLE"), INT8, (0.0, 1.0), enable as u8),
    script!(ParamId::known("SOCP_BATT"), INT8, (1.0, 16.0), batt as u8),
    script!(ParamId::known("SOCP_SYSID"), INT16, (0.0, 255.0), sysid as u8),
    script!(ParamId::known("SOCP_COMPID"), INT16, (1.0, 255.0), compid as u8),
    script!(ParamId::known("SOCP_MAV_ID"), INT16, (-1.0, 255.0), mav_id as i16),
    script!(ParamId::known("SOCP_TIMEOUT"), INT32, (100.0, 600_000.0), timeout_ms),
    script!(ParamId::known("SOCP_MAH_SRC"), INT8, (0.0, 1.0), mah_src as u8),
    script!(ParamId::known("SOCP_HOVER"), INT8, (0.0, 1.0), hover as u8),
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

/// The table index of the parameter called `id`.
fn index_of(id: &ParamId) -> Option<usize> {
    PARAMS.iter().position(|s| s.id == *id)
}

fn spec(id: &ParamId) -> Option<&'static ParamSpec> {
    index_of(id).map(|i| &PARAMS[i])
}

/// The parameter protocol: PARAM_REQUEST_LIST, PARAM_REQUEST_READ and
/// PARAM_SET, each answered with PARAM_VALUE.
impl AutopilotCore {
    /// Whether socpilot's script runs (ArduCopter with scripting on and the
    /// script installed): its SOCP_* parameters exist only then.
    pub fn script_runs(&self) -> bool {
        self.config.hover_bridge && self.px4.is_none() && self.params.scr_enable != 0
    }

    /// The table indices of the parameters it has now, in list order.
    fn listed(&self) -> Vec<usize> {
        let script = self.script_runs();
        (0..PARAMS.len())
            .filter(|&i| script || !PARAMS[i].script)
            .collect()
    }

    /// Every parameter, in table order.
    pub(super) fn param_list(&self) -> Vec<MavMessage> {
        let listed = self.listed();
        (0..listed.len())
            .map(|wire| self.param_value_msg(&listed, wire))
            .collect()
    }

    /// The parameter asked for by index, or by name when the index is
    /// negative; nothing if there is no such parameter.
    pub(super) fn param_read(&self, r: &PARAM_REQUEST_READ_DATA) -> Vec<MavMessage> {
        let listed = self.listed();
        let wire = if r.param_index >= 0 {
            Some(r.param_index as usize).filter(|&i| i < listed.len())
        } else {
            ParamId::from_wire(&r.param_id).and_then(|id| wire_index(&listed, &id))
        };
        wire.map(|w| self.param_value_msg(&listed, w))
            .into_iter()
            .collect()
    }

    /// Sets a parameter and echoes the value it holds then (the old one if
    /// the new one was refused); no echo for an unknown name.
    pub(super) fn param_set(&mut self, s: &PARAM_SET_DATA) -> Vec<MavMessage> {
        let Some(id) = ParamId::from_wire(&s.param_id) else {
            return Vec::new();
        };
        let listed = self.listed();
        let Some(wire) = wire_index(&listed, &id) else {
            tracing::debug!(%id, "PARAM_SET of an unknown parameter: no echo");
            return Vec::new();
        };
        let index = listed[wire];
        let before = (PARAMS[index].get)(&self.params);
        let (wire_type, encoding) = self.param_wire(&PARAMS[index]);
        if self.px4.is_some() && s.param_type != wire_type {
            // mavlink_parameters.cpp: "param types mismatch", no answer.
            tracing::debug!(%id, "PARAM_SET of the wrong type: no echo");
            return Vec::new();
        }
        let value = msgs::param_value_decoded(s.param_value, s.param_type, encoding);
        match self.params.set(&id, value) {
            // ArduPilot saves a PARAM_SET that changes the stored value.
            Ok(_) if (PARAMS[index].get)(&self.params) != before => self.param_saves += 1,
            Ok(_) => {}
            Err(e) => tracing::debug!("{e}; echoing the old value"),
        }
        // SCR_ENABLE can add or remove the script's table (the real one
        // needs a reboot; the fake applies it at once).
        let listed = self.listed();
        wire_index(&listed, &id)
            .map(|w| self.param_value_msg(&listed, w))
            .into_iter()
            .collect()
    }

    /// The type and encoding a parameter goes out with: PX4 has only
    /// INT32 and REAL32 and copies an integer's bytes into the float;
    /// ArduPilot keeps the type and converts the value.
    fn param_wire(&self, s: &ParamSpec) -> (MavParamType, msgs::ParamEncoding) {
        match (self.px4.is_some(), s.param_type) {
            (false, t) => (t, msgs::ParamEncoding::CCast),
            (true, REAL) => (REAL, msgs::ParamEncoding::Bytewise),
            (true, _) => (INT32, msgs::ParamEncoding::Bytewise),
        }
    }

    fn param_value_msg(&self, listed: &[usize], wire: usize) -> MavMessage {
        let s = &PARAMS[listed[wire]];
        let (param_type, encoding) = self.param_wire(s);
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: msgs::param_value_encoded((s.get)(&self.params), param_type, encoding),
            param_count: listed.len() as u16,
            param_index: wire as u16,
            param_id: s.id.to_wire(),
            param_type,
        })
    }
}

/// Where the parameter `id` is in the `listed` table indices.
fn wire_index(listed: &[usize], id: &ParamId) -> Option<usize> {
    let index = index_of(id)?;
    listed.iter().position(|&i| i == index)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages as msgs;
    use crate::sim::autopilot::test_rig::*;

    fn echoed(replies: &[MavMessage]) -> Option<(String, f32)> {
        match replies {
            [] => None,
            [MavMessage::PARAM_VALUE(v)] => {
                Some((v.param_id.to_str().unwrap().to_string(), v.param_value))
            }
            other => panic!("{other:?}"),
        }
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
            "SIM_AP_MODEL",
            "MOT_THST_EXPO",
            "MOT_SPIN_MIN",
            "MOT_SPIN_MAX",
            "PSC_POSZ_P",
            "PSC_VELZ_P",
            "PSC_VELZ_FLTE",
            "PSC_ACCZ_P",
            "PSC_ACCZ_I",
            "PSC_ACCZ_IMAX",
            "PSC_ACCZ_FLTE",
            "PSC_JERK_Z",
            "PILOT_SPEED_DN",
            "PILOT_ACCEL_Z",
            "WPNAV_SPEED_UP",
            "WPNAV_SPEED_DN",
            "WPNAV_ACCEL_Z",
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

    /// The SOCP_* names a parameter list holds.
    fn script_names(list: &[MavMessage]) -> Vec<String> {
        list.iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_VALUE(v) => ParamId::from_wire(&v.param_id),
                _ => None,
            })
            .map(|id| id.to_string())
            .filter(|n| n.starts_with("SOCP_"))
            .collect()
    }

    #[test]
    fn the_scripts_table_exists_only_while_the_script_runs() {
        let mut rig = Rig::new();
        let list = rig.send(GCS, msgs::param_request_list(AP));
        assert_eq!(script_names(&list).len(), 8, "ArduCopter with the script");
        // Scripting off: the table is gone, indices stay dense.
        let off = rig.send(GCS, set_param("SCR_ENABLE", 0.0));
        assert!(script_names(&off).is_empty());
        let list = rig.send(GCS, msgs::param_request_list(AP));
        assert!(script_names(&list).is_empty());
        assert_eq!(list.len(), PARAMS.len() - 8);
        for (i, m) in list.iter().enumerate() {
            let MavMessage::PARAM_VALUE(v) = m else {
                panic!("{m:?}")
            };
            assert_eq!(
                (usize::from(v.param_index), v.param_count),
                (i, list.len() as u16)
            );
        }
        assert!(
            rig.send(GCS, set_param("SOCP_TIMEOUT", 5000.0)).is_empty(),
            "no such parameter now: no echo"
        );
        // PX4 has no script.
        let mut px4 = Rig::px4(AutopilotParams::default());
        let list = px4.send(GCS, msgs::param_request_list(AP));
        assert!(script_names(&list).is_empty());
        let names: Vec<String> = list
            .iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_VALUE(v) => ParamId::from_wire(&v.param_id),
                _ => None,
            })
            .map(|id| id.to_string())
            .collect();
        for wanted in [
            "COM_FLTT_LOW_ACT",
            "BAT1_N_CELLS",
            "BAT1_CAPACITY",
            "MAV_1_FORWARD",
        ] {
            assert!(names.iter().any(|n| n == wanted), "{wanted}");
        }
    }

    #[test]
    fn arducopters_defaults_in_its_units() {
        let p = AutopilotParams::arducopter(0.39);
        let get = |n: &str| p.get(&ParamId::new(n).unwrap()).unwrap();
        assert_eq!(get("SIM_AP_MODEL"), 1.0);
        assert_eq!(get("MOT_THST_HOVER"), 0.39);
        assert_eq!(get("MOT_HOVER_LEARN"), 2.0);
        assert_eq!(
            (
                get("MOT_THST_EXPO"),
                get("MOT_SPIN_MIN"),
                get("MOT_SPIN_MAX")
            ),
            (0.65, 0.15, 0.95)
        );
        assert_eq!((get("PSC_POSZ_P"), get("PSC_VELZ_P")), (1.0, 5.0));
        assert_eq!(
            (get("PSC_ACCZ_P"), get("PSC_ACCZ_I"), get("PSC_ACCZ_D")),
            (0.5, 1.0, 0.0)
        );
        assert_eq!((get("PSC_ACCZ_IMAX"), get("PSC_ACCZ_FLTE")), (800.0, 20.0));
        assert_eq!(
            (get("PILOT_SPEED_UP"), get("PILOT_ACCEL_Z")),
            (250.0, 250.0)
        );
        assert_eq!(
            (
                get("WPNAV_SPEED_UP"),
                get("WPNAV_SPEED_DN"),
                get("WPNAV_ACCEL_Z")
            ),
            (250.0, 150.0, 100.0)
        );
        assert!(p.is_arducopter() && !AutopilotParams::default().is_arducopter());
        // A PARAM_SET switches models, as on the bench.
        let mut rig = Rig::new();
        let echo = rig.send(GCS, set_param("SIM_AP_MODEL", 1.0));
        assert_eq!(echoed(&echo), Some(("SIM_AP_MODEL".into(), 1.0)));
        assert!(rig.core.params().is_arducopter());
        assert_eq!(
            echoed(&rig.send(GCS, set_param("SIM_AP_MODEL", 2.0))),
            Some(("SIM_AP_MODEL".into(), 1.0))
        );
    }
}
