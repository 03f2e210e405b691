//! The PX4 flavour: the same vehicle and altitude loop behind PX4's
//! MAVLink face, as far as socpilot meets it.
//!
//! - HEARTBEAT as MAV_AUTOPILOT_PX4 with PX4's custom modes (main mode in
//!   bits 16–23, AUTO's sub mode in 24–31); DO_SET_MODE takes them as
//!   param2 / param3 (commander's handle_command).
//! - OFFBOARD is entered only while an offboard set-point arrived within
//!   COM_OF_LOSS_T (commander's offboardCheck.cpp), else the switch is
//!   answered TEMPORARILY_REJECTED. SET_ATTITUDE_TARGET is noted in any
//!   mode and flown (its thrust as thrust) only in OFFBOARD, as the
//!   receiver publishes the attitude set-point only there. In OFFBOARD
//!   without a set-point for COM_OF_LOSS_T it leaves for COM_OBL_RC_ACT's
//!   mode (failsafe.cpp's fromOffboardLossActParam; POSCTL by default),
//!   which stays the mode when the set-points come back.
//! - BAT1_SOURCE = 1: BATTERY_STATUS from another component of its system
//!   is its battery, decoded as mavlink_receiver.cpp's
//!   handle_message_battery_status does: `voltages[]` summed up to the
//!   first UINT16_MAX (at most 10, `voltages_ext` ignored), current and
//!   remaining divided by 100 (so −1 reads −0.01), consumed mAh and the
//!   temperature as sent; id, charge state, time remaining, mode and fault
//!   bits dropped; the warning from the remaining fraction against
//!   BAT_EMERGEN_THR, BAT_CRIT_THR, BAT_LOW_THR. It is re-reported as the
//!   BATTERY_STATUS stream does (id = uORB id 0 − 1 = 255, the cells as
//!   received, charge state from the warning, energy unknown, time
//!   remaining 1 s from the receiver's zeroed field) and in SYS_STATUS.
//! - The battery failsafe (batteryCheck.cpp, failsafe.cpp): the warning
//!   only rises while armed; one worse than at arming takes
//!   COM_LOW_BAT_ACT's action (critical: return or land, emergency: land
//!   or return), and arming is refused from critical on.
//! - Commander's disarmed emergency (battery_status_check): a warning
//!   that becomes EMERGENCY while disarmed requests a shutdown in 60 s
//!   ("Dangerously low battery! Shutting system down in 60 seconds"),
//!   which nothing takes back: at its time it powers off ("Powering off
//!   NOW") and from then on sends, answers and flies nothing.
//! - The remaining-flight-time check (batteryCheck.cpp rtlEstimateCheck,
//!   failsafe.cpp): armed, with an RTL time estimate (2 s after take-off
//!   here, as seen on SITL) and a finite remaining time that the estimate
//!   reaches, `battery_low_remaining_time` takes COM_FLTT_LOW_ACT's action
//!   (0 none, 1 warn, 3 return). The receiver leaves an external battery's
//!   time remaining at 0, so with socpilot as the battery it fires at
//!   every take-off unless COM_FLTT_LOW_ACT = 0.
//! - An external battery not updated for 5 s is unhealthy
//!   (`battery_unhealthy`): arming refused, a disarm within
//!   COM_SPOOLUP_TIME of arming, a warning in flight.
//! - Modes that need a manual control input (MANUAL, STABILIZED, ALTCTL,
//!   POSCTL) are refused without one ("Switching to … is currently not
//!   available"): an RC receiver (`AutopilotConfig::rc_receiver`) or
//!   MANUAL_CONTROL from a ground station within the last 0.5 s, by
//!   COM_RC_IN_MODE. A failsafe that falls back to one of them anyway
//!   (COM_OBL_RC_ACT 0–2) shows that mode and descends at MPC_LAND_SPEED,
//!   as PX4 v1.16-dev SITL was seen to sink in POSCTL without RC.
//! - AUTO.TAKEOFF climbs to MIS_TAKEOFF_ALT and then holds in
//!   AUTO.LOITER; ALTCTL, POSCTL and AUTO.LOITER hold altitude with the
//!   own loop; AUTO.LAND and AUTO.RTL descend where they are at
//!   MPC_LAND_SPEED (vertical axis only) and disarm on the ground;
//!   MANUAL and STABILIZED are the pilot's stick; EXTENDED_SYS_STATE
//!   reports the land detector.
//!
//! Not modelled: arming checks beyond the battery and the manual input,
//! the RC-loss failsafe, position validity, ArduPilot's parameters (still
//! answered).

use mavlink::dialects::common::{
    BATTERY_STATUS_DATA, MavBatteryChargeState, MavBatteryFault, MavBatteryFunction,
    MavBatteryMode, MavBatteryType, MavSeverity,
};

use super::{AutopilotCore, AutopilotError};
use crate::link::ids::Identity;
use crate::link::messages::{
    self as msgs, CopterMode, PX4_ALTCTL_CUSTOM_MODE, PX4_AUTO_LAND_CUSTOM_MODE,
    PX4_AUTO_LOITER_CUSTOM_MODE, PX4_AUTO_RTL_CUSTOM_MODE, PX4_AUTO_TAKEOFF_CUSTOM_MODE,
    PX4_MANUAL_CUSTOM_MODE, PX4_OFFBOARD_CUSTOM_MODE, PX4_POSCTL_CUSTOM_MODE,
    PX4_STABILIZED_CUSTOM_MODE,
};
use crate::units::Seconds;

/// Which flight stack the fake autopilot shows on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Firmware {
    /// ArduCopter (the default).
    #[default]
    ArduCopter,
    /// PX4 (see the `px4` module).
    Px4,
}

/// uORB battery_status warning levels.
pub const WARNING_NONE: u8 = 0;
pub const WARNING_LOW: u8 = 1;
pub const WARNING_CRITICAL: u8 = 2;
pub const WARNING_EMERGENCY: u8 = 3;

/// Commander's shutdown delay after a disarmed emergency, s.
pub const EMERGENCY_SHUTDOWN_S: f64 = 60.0;
/// batteryCheck.cpp: a battery not published for this long is unhealthy, s.
const BATTERY_STALE_S: f64 = 5.0;
/// After take-off, when the RTL time estimate first counts (as seen on
/// SITL: the failsafe 2–3 s after "Takeoff detected"), s.
const RTL_ESTIMATE_AFTER_TAKEOFF_S: f64 = 2.0;
/// COM_RC_LOSS_T's default: a manual control input older than this is
/// lost, s.
const MANUAL_INPUT_LOSS_S: f64 = 0.5;

/// How close to MIS_TAKEOFF_ALT a take-off counts as done, m.
const TAKEOFF_REACHED_M: f64 = 0.15;

/// A BATTERY_STATUS from a companion, as PX4's receiver decodes it.
#[derive(Debug, Clone, PartialEq)]
pub struct ExternalBattery {
    /// `voltage_cell_v`: `voltages[]` up to the first UINT16_MAX, V.
    pub cells_v: Vec<f64>,
    /// Their sum, V.
    pub voltage_v: f64,
    /// `current_battery` / 100, A (−1 reads −0.01).
    pub current_a: f64,
    /// `battery_remaining` / 100 (−1 reads −0.01).
    pub remaining: f64,
    /// `current_consumed`, mAh.
    pub discharged_mah: f64,
    /// `temperature` as sent (cdegC, read as °C).
    pub temperature: f64,
    /// `time_remaining_s`: left at the message struct's 0 by the receiver
    /// (finite, so the remaining-flight-time check takes it).
    pub time_remaining_s: f64,
    /// The warning from `remaining` and the thresholds.
    pub warning: u8,
    /// When it arrived.
    pub at: f64,
}

/// The PX4 flavour's own state.
#[derive(Debug, Clone, PartialEq, Default)]
pub(super) struct Px4State {
    /// The HEARTBEAT custom mode.
    pub(super) mode: u32,
    /// The last offboard set-point (its thrust) and when it arrived.
    setpoint: Option<(f64, f64)>,
    pub(super) external: Option<ExternalBattery>,
    /// A new external reading not re-reported yet.
    pub(super) external_unsent: bool,
    /// The failsafe's battery warning.
    warning: u8,
    warning_at_arming: u8,
    /// The highest warning a failsafe action was taken for.
    acted_on: u8,
    was_armed: bool,
    /// When it last armed.
    armed_at: Option<f64>,
    /// When the land detector last saw it take off (armed and flying).
    airborne_since: Option<f64>,
    /// The remaining-flight-time failsafe is raised (acted on once).
    low_remaining_time: bool,
    /// The battery-unhealthy warning has been said this time.
    unhealthy_said: bool,
    /// When a disarmed emergency's shutdown takes effect (irrevocable).
    pub(super) shutdown_at: Option<f64>,
    /// Powered off: silent and inert until rebooted.
    pub(super) powered_off: bool,
    /// When the last MANUAL_CONTROL came.
    manual_control_at: Option<f64>,
    /// STATUSTEXTs to send with the next telemetry.
    pub(super) texts: Vec<(MavSeverity, String)>,
    pub(super) text_ids: crate::link::telemetry::StatusTextIds,
}

impl Px4State {
    pub(super) fn new() -> Self {
        Self {
            mode: PX4_MANUAL_CUSTOM_MODE,
            ..Self::default()
        }
    }
}

/// The behaviour of the core's own modes a PX4 mode is flown with.
fn flown_as(custom_mode: u32) -> Option<CopterMode> {
    match custom_mode {
        PX4_MANUAL_CUSTOM_MODE | PX4_STABILIZED_CUSTOM_MODE => Some(CopterMode::Stabilize),
        PX4_ALTCTL_CUSTOM_MODE
        | PX4_POSCTL_CUSTOM_MODE
        | PX4_AUTO_LOITER_CUSTOM_MODE
        | PX4_AUTO_TAKEOFF_CUSTOM_MODE
        | PX4_AUTO_LAND_CUSTOM_MODE
        | PX4_AUTO_RTL_CUSTOM_MODE => Some(CopterMode::AltHold),
        PX4_OFFBOARD_CUSTOM_MODE => Some(CopterMode::GuidedNoGps),
        _ => None,
    }
}

/// The mode's name as PX4's messages say it.
fn px4_mode_title(custom_mode: u32) -> &'static str {
    match custom_mode {
        PX4_MANUAL_CUSTOM_MODE => "Manual",
        PX4_STABILIZED_CUSTOM_MODE => "Stabilized",
        PX4_ALTCTL_CUSTOM_MODE => "Altitude",
        PX4_POSCTL_CUSTOM_MODE => "Position",
        _ => "this mode",
    }
}

/// DO_SET_MODE's param2 (main mode) and param3 (sub mode) as a HEARTBEAT
/// custom mode; PX4 reads them as uint8 and the sub mode only for AUTO.
pub(super) fn custom_mode_of(main: f32, sub: f32) -> Option<u32> {
    let byte = |x: f32| (x.is_finite() && (0.0..256.0).contains(&x)).then_some(x as u32);
    let main = byte(main)?;
    let sub = if main == 4 { byte(sub)? } else { 0 };
    Some((sub << 24) | (main << 16))
}

impl AutopilotCore {
    /// Which flight stack it shows.
    pub fn firmware(&self) -> Firmware {
        self.config.firmware
    }

    /// Its PX4 custom mode (the PX4 flavour only).
    pub fn px4_mode(&self) -> Option<u32> {
        self.px4.as_ref().map(|p| p.mode)
    }

    /// The last BATTERY_STATUS from a companion, as decoded (PX4 flavour).
    pub fn external_battery(&self) -> Option<&ExternalBattery> {
        self.px4.as_ref().and_then(|p| p.external.as_ref())
    }

    /// The failsafe's battery warning (PX4 flavour; [`WARNING_NONE`] …
    /// [`WARNING_EMERGENCY`]).
    pub fn battery_warning(&self) -> u8 {
        self.px4.as_ref().map_or(WARNING_NONE, |p| p.warning)
    }

    /// Changes to PX4 mode `custom_mode` as a DO_SET_MODE would: OFFBOARD
    /// only with a set-point younger than COM_OF_LOSS_T. The PX4 flavour
    /// only; on the ArduCopter one an unknown mode.
    pub fn set_px4_mode(&mut self, now: Seconds, custom_mode: u32) -> Result<(), AutopilotError> {
        let now = self.clock(now);
        if self.px4.is_none() || flown_as(custom_mode).is_none() {
            return Err(AutopilotError::UnknownMode(custom_mode));
        }
        if msgs::px4_mode_needs_manual_input(custom_mode) && !self.px4_manual_input(now) {
            let text = format!(
                "Switching to {} is currently not available",
                px4_mode_title(custom_mode)
            );
            self.px4_say(MavSeverity::MAV_SEVERITY_CRITICAL, text);
            return Err(AutopilotError::TemporarilyRejected(
                "the mode needs a manual control input",
            ));
        }
        let Some(px4) = &self.px4 else {
            return Err(AutopilotError::UnknownMode(custom_mode));
        };
        if custom_mode == PX4_OFFBOARD_CUSTOM_MODE {
            let fresh = px4
                .setpoint
                .is_some_and(|(_, at)| now - at <= self.params.com_of_loss_t_s);
            if !fresh {
                return Err(AutopilotError::TemporarilyRejected(
                    "no offboard set-points within COM_OF_LOSS_T",
                ));
            }
        }
        self.enter_px4_mode(now, custom_mode);
        Ok(())
    }

    /// Switches to a PX4 mode without the checks (failsafes do).
    fn enter_px4_mode(&mut self, now: f64, custom_mode: u32) {
        let Some(mode) = flown_as(custom_mode) else {
            return;
        };
        let Some(px4) = self.px4.as_mut() else {
            return;
        };
        if px4.mode == custom_mode {
            return;
        }
        tracing::debug!(
            from = %msgs::px4_mode_name(px4.mode),
            to = %msgs::px4_mode_name(custom_mode),
            "fake PX4 mode change"
        );
        px4.mode = custom_mode;
        let setpoint = px4.setpoint;
        self.set_mode(Seconds(now), mode);
        match custom_mode {
            PX4_AUTO_TAKEOFF_CUSTOM_MODE => self.target_m = self.params.mis_takeoff_alt_m,
            // OFFBOARD flies the newest set-point at once.
            PX4_OFFBOARD_CUSTOM_MODE => {
                self.guided =
                    setpoint.map(|(t, at)| (super::commands::GuidedSetpoint::Thrust(t), at));
            }
            _ => {}
        }
    }

    /// A SET_ATTITUDE_TARGET from `sender`: noted in any mode (it keeps
    /// the offboard signal alive), flown only in OFFBOARD.
    pub(super) fn px4_attitude_target(&mut self, now: f64, sender: Identity, thrust: f64) {
        let from_ok = sender.system == self.config.companion_system
            || sender.system.get() == self.params.sysid_mygcs;
        let Some(px4) = self.px4.as_mut() else {
            return;
        };
        if !from_ok {
            return;
        }
        let thrust = thrust.clamp(0.0, 1.0);
        px4.setpoint = Some((thrust, now));
        if px4.mode == PX4_OFFBOARD_CUSTOM_MODE {
            self.guided = Some((super::commands::GuidedSetpoint::Thrust(thrust), now));
        }
    }

    /// A BATTERY_STATUS from `sender`: with BAT1_SOURCE = 1, from another
    /// component of its own system, its battery.
    pub(super) fn px4_battery_status(
        &mut self,
        now: f64,
        sender: Identity,
        b: &BATTERY_STATUS_DATA,
    ) {
        let me = self.config.identity;
        if self.px4.is_none()
            || self.params.bat1_source != 1
            || sender.system != me.system
            || sender.component == me.component
        {
            return;
        }
        let cells_v: Vec<f64> = b
            .voltages
            .iter()
            .take_while(|&&mv| mv < u16::MAX)
            .map(|&mv| f64::from(mv) / 1000.0)
            .collect();
        let remaining = f64::from(b.battery_remaining) / 100.0;
        let warning = self.px4_warning_at(remaining);
        let reading = ExternalBattery {
            voltage_v: cells_v.iter().sum(),
            cells_v,
            current_a: f64::from(b.current_battery) / 100.0,
            remaining,
            discharged_mah: f64::from(b.current_consumed),
            temperature: f64::from(b.temperature),
            time_remaining_s: 0.0,
            warning,
            at: now,
        };
        if let Some(px4) = self.px4.as_mut() {
            px4.external = Some(reading);
            px4.external_unsent = true;
        }
    }

    /// Arming refused from a critical battery on (PX4's low-battery arming
    /// check).
    pub(super) fn px4_may_arm(&self) -> Result<(), AutopilotError> {
        if self.px4.is_none() {
            return Ok(());
        }
        if self.px4_current_warning() >= WARNING_CRITICAL {
            return Err(AutopilotError::TemporarilyRejected("low battery"));
        }
        if self.px4_battery_unhealthy(self.now) {
            return Err(AutopilotError::TemporarilyRejected("battery unhealthy"));
        }
        Ok(())
    }

    /// batteryCheck.cpp's `battery_unhealthy`, as far as an external
    /// battery makes it: reported once, then not for 5 s. One that never
    /// reported is not published at all, and no check fails for it.
    fn px4_battery_unhealthy(&self, now: f64) -> bool {
        self.params.bat1_source == 1
            && self
                .external_battery()
                .is_some_and(|e| now - e.at > BATTERY_STALE_S)
    }

    /// Whether a manual control input is there, by COM_RC_IN_MODE: the RC
    /// receiver, MAVLink MANUAL_CONTROL (a joystick) within
    /// COM_RC_LOSS_T, either, or none at all.
    fn px4_manual_input(&self, now: f64) -> bool {
        let joystick = self
            .px4
            .as_ref()
            .and_then(|p| p.manual_control_at)
            .is_some_and(|at| now - at <= MANUAL_INPUT_LOSS_S);
        let rc = self.config.rc_receiver;
        match self.params.com_rc_in_mode {
            0 => rc,
            1 => joystick,
            2 | 3 => rc || joystick,
            _ => false,
        }
    }

    /// A MANUAL_CONTROL from a ground station (a joystick).
    pub(super) fn px4_manual_control(&mut self, now: f64) {
        if let Some(px4) = self.px4.as_mut() {
            px4.manual_control_at = Some(now);
        }
    }

    /// Queues a STATUSTEXT (PX4 flavour).
    fn px4_say(&mut self, severity: MavSeverity, text: impl Into<String>) {
        if let Some(px4) = self.px4.as_mut() {
            let text = text.into();
            tracing::debug!(%text, "fake PX4 says");
            px4.texts.push((severity, text));
        }
    }

    /// PX4's `battery_unhealthy` now (an external battery silent for 5 s).
    pub fn battery_unhealthy(&self) -> bool {
        self.px4.is_some() && self.px4_battery_unhealthy(self.now)
    }

    /// Whether it has powered itself off (a disarmed battery emergency).
    pub fn powered_off(&self) -> bool {
        self.px4.as_ref().is_some_and(|p| p.powered_off)
    }

    /// When its requested shutdown takes effect, if one is pending.
    pub fn shutdown_at(&self) -> Option<Seconds> {
        self.px4.as_ref().and_then(|p| p.shutdown_at).map(Seconds)
    }

    /// The battery's warning now: the external one's with BAT1_SOURCE = 1
    /// (none before it has reported), else from its own coulomb count.
    fn px4_current_warning(&self) -> u8 {
        if self.params.bat1_source == 1 {
            return self.external_battery().map_or(WARNING_NONE, |e| e.warning);
        }
        self.px4_warning_at(self.soc_pct() / 100.0)
    }

    /// PX4's warning for a `remaining` fraction: BAT_EMERGEN_THR,
    /// BAT_CRIT_THR and BAT_LOW_THR, most severe first.
    fn px4_warning_at(&self, remaining: f64) -> u8 {
        let p = &self.params;
        if remaining < p.bat_emergen_thr {
            WARNING_EMERGENCY
        } else if remaining < p.bat_crit_thr {
            WARNING_CRITICAL
        } else if remaining < p.bat_low_thr {
            WARNING_LOW
        } else {
            WARNING_NONE
        }
    }

    /// The climb rate AUTO.LAND and AUTO.RTL descend at, m/s (up
    /// positive); `None` in other modes.
    pub(super) fn px4_descent(&self) -> Option<f64> {
        let mode = self.px4_mode()?;
        let descends = mode == PX4_AUTO_LAND_CUSTOM_MODE
            || mode == PX4_AUTO_RTL_CUSTOM_MODE
            // A manual mode a failsafe fell back to without a manual
            // input: it cannot hold, and sinks.
            || (msgs::px4_mode_needs_manual_input(mode) && !self.px4_manual_input(self.now));
        descends.then(|| -self.params.mpc_land_speed_mps)
    }

    /// Each physics step, before flying it: the offboard-loss fallback,
    /// the take-off's end, the landing's disarm, the battery failsafe.
    pub(super) fn px4_step(&mut self, now: f64) {
        let Some(px4) = self.px4.as_mut() else {
            return;
        };
        if px4.powered_off {
            self.armed = false;
            return;
        }
        if px4.shutdown_at.is_some_and(|at| now >= at) {
            px4.powered_off = true;
            px4.texts.push((
                MavSeverity::MAV_SEVERITY_EMERGENCY,
                "Powering off NOW".into(),
            ));
            tracing::debug!("fake PX4: powered off");
            self.armed = false;
            return;
        }
        let mode = px4.mode;
        if mode == PX4_OFFBOARD_CUSTOM_MODE
            && px4
                .setpoint
                .is_none_or(|(_, at)| now - at > self.params.com_of_loss_t_s)
        {
            let to = match self.params.com_obl_rc_act {
                1 => Some(PX4_ALTCTL_CUSTOM_MODE),
                2 => Some(PX4_STABILIZED_CUSTOM_MODE),
                3 => Some(PX4_AUTO_RTL_CUSTOM_MODE),
                4 => Some(PX4_AUTO_LAND_CUSTOM_MODE),
                5 => Some(PX4_AUTO_LOITER_CUSTOM_MODE),
                6 | 7 => None,
                _ => Some(PX4_POSCTL_CUSTOM_MODE),
            };
            tracing::debug!(?to, "fake PX4: offboard set-points lost");
            match to {
                Some(m) => self.enter_px4_mode(now, m),
                None => {
                    // Terminate or disarm: the motors stop.
                    self.armed = false;
                    self.enter_px4_mode(now, PX4_MANUAL_CUSTOM_MODE);
                }
            }
        }
        let mode = self.px4_mode().unwrap_or(mode);
        if mode == PX4_AUTO_TAKEOFF_CUSTOM_MODE
            && self.armed
            && (self.sensors.altitude_m - self.params.mis_takeoff_alt_m).abs() < TAKEOFF_REACHED_M
        {
            self.enter_px4_mode(now, PX4_AUTO_LOITER_CUSTOM_MODE);
        }
        if self.px4_descent().is_some() && self.armed && !self.flying() {
            tracing::debug!("fake PX4: landed, disarming");
            self.armed = false;
        }
        self.px4_battery_failsafe(now);
        self.px4_battery_health(now);
        self.px4_remaining_time(now);
    }

    /// `battery_unhealthy` (failsafe.cpp): a disarm within
    /// COM_SPOOLUP_TIME of arming, a warning afterwards.
    fn px4_battery_health(&mut self, now: f64) {
        let unhealthy = self.px4_battery_unhealthy(now);
        let armed = self.armed;
        let spoolup = self.params.com_spoolup_time_s;
        let Some(px4) = self.px4.as_mut() else {
            return;
        };
        if !unhealthy {
            px4.unhealthy_said = false;
            return;
        }
        if !px4.unhealthy_said {
            px4.unhealthy_said = true;
            px4.texts.push((
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Battery unhealthy".into(),
            ));
        }
        if armed && px4.armed_at.is_some_and(|at| now - at < spoolup) {
            tracing::debug!("fake PX4: battery unhealthy in spool-up, disarming");
            self.armed = false;
        }
    }

    /// rtlEstimateCheck and COM_FLTT_LOW_ACT: the RTL time estimate (here
    /// the time to descend from where it is) against the worst battery's
    /// remaining time, acted on once each time it is raised.
    fn px4_remaining_time(&mut self, now: f64) {
        let remaining_s = if self.params.bat1_source == 1 {
            self.external_battery().map(|e| e.time_remaining_s)
        } else {
            // battery.cpp's estimate on its own count.
            let amps = self.battery.filtered_a();
            (amps > 0.1)
                .then(|| self.soc_pct() / 100.0 * self.params.batt_capacity_mah * 3.6 / amps)
        };
        let rtl_s = self.sensors.altitude_m.max(0.0) / self.params.mpc_land_speed_mps;
        let act = self.params.com_fltt_low_act;
        let armed = self.armed;
        let flying = self.flying();
        let Some(px4) = self.px4.as_mut() else {
            return;
        };
        if !armed {
            px4.airborne_since = None;
        } else if flying {
            px4.airborne_since.get_or_insert(now);
        }
        let estimate_valid = px4
            .airborne_since
            .is_some_and(|t| now - t >= RTL_ESTIMATE_AFTER_TAKEOFF_S);
        let low =
            armed && estimate_valid && remaining_s.is_some_and(|t| t.is_finite() && rtl_s >= t);
        if !low {
            px4.low_remaining_time = false;
            return;
        }
        if px4.low_remaining_time {
            return;
        }
        px4.low_remaining_time = true;
        match act {
            1 => px4.texts.push((
                MavSeverity::MAV_SEVERITY_WARNING,
                "Remaining flight time low".into(),
            )),
            3 => {
                px4.texts.push((
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Failsafe activated: remaining flight time low, RTL: start return".into(),
                ));
                tracing::debug!("fake PX4: remaining flight time low, returning");
                self.enter_px4_mode(now, PX4_AUTO_RTL_CUSTOM_MODE);
            }
            _ => {}
        }
    }

    fn px4_battery_failsafe(&mut self, now: f64) {
        let current = self.px4_current_warning();
        let armed = self.armed;
        let flying = self.flying();
        let act = self.params.com_low_bat_act;
        let Some(px4) = self.px4.as_mut() else {
            return;
        };
        let before = px4.warning;
        px4.warning = if armed {
            px4.warning.max(current)
        } else {
            current
        };
        if armed && !px4.was_armed {
            px4.warning_at_arming = px4.warning;
            px4.acted_on = px4.warning;
            px4.armed_at = Some(now);
        }
        px4.was_armed = armed;
        let w = px4.warning;
        // Commander's battery_status_check: an emergency on the ground
        // asks for a shutdown, which nothing cancels.
        if w != before && w == WARNING_EMERGENCY && !armed && px4.shutdown_at.is_none() {
            px4.shutdown_at = Some(now + EMERGENCY_SHUTDOWN_S);
            px4.texts.push((
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Dangerously low battery! Shutting system down in 60 seconds".into(),
            ));
            tracing::debug!("fake PX4: disarmed battery emergency, shutdown requested");
        }
        if !(armed && flying && w > px4.warning_at_arming && w > px4.acted_on) {
            return;
        }
        px4.acted_on = w;
        let to = match (w, act) {
            (WARNING_CRITICAL, 1 | 3) | (WARNING_EMERGENCY, 1) => Some(PX4_AUTO_RTL_CUSTOM_MODE),
            (WARNING_CRITICAL, 2) | (WARNING_EMERGENCY, 2 | 3) => Some(PX4_AUTO_LAND_CUSTOM_MODE),
            _ => None,
        };
        if let Some(m) = to {
            tracing::debug!(warning = w, "fake PX4: battery failsafe");
            self.enter_px4_mode(now, m);
        }
    }

    /// The re-reported external battery (BAT1_SOURCE = 1), as PX4's
    /// BATTERY_STATUS stream sends it.
    pub(super) fn px4_external_battery_status(&self) -> Option<BATTERY_STATUS_DATA> {
        let e = self.external_battery()?;
        let mut voltages = [u16::MAX; 10];
        let mut voltages_ext = [0u16; 4];
        if e.cells_v.is_empty() || e.cells_v[0] < 0.0001 {
            // No cells: the total, split in UINT16_MAX − 1 parts.
            let mut rest = (e.voltage_v * 1000.0) as i64;
            for slot in voltages.iter_mut() {
                if rest <= 0 {
                    break;
                }
                let part = rest.min(i64::from(u16::MAX - 1));
                *slot = part as u16;
                rest -= part;
            }
        } else {
            for (i, v) in e.cells_v.iter().enumerate().take(14) {
                let mv = (v * 1000.0).clamp(0.0, f64::from(u16::MAX)) as u16;
                if i < 10 {
                    voltages[i] = mv;
                } else {
                    voltages_ext[i - 10] = mv;
                }
            }
        }
        let charge_state = match self.battery_warning() {
            WARNING_NONE => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
            WARNING_LOW => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_LOW,
            WARNING_CRITICAL => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_CRITICAL,
            _ => MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_EMERGENCY,
        };
        let temperature = e.temperature * 100.0;
        Some(BATTERY_STATUS_DATA {
            current_consumed: e.discharged_mah as i32,
            energy_consumed: -1,
            // PX4 scales an unscaled figure by 100 again; what does not
            // fit an int16 is sent as unknown here.
            temperature: if temperature.abs() < f64::from(i16::MAX) {
                temperature as i16
            } else {
                i16::MAX
            },
            voltages,
            current_battery: (e.current_a * 100.0) as i16,
            // uORB id 0 (never set for an external battery), minus 1.
            id: 0u8.wrapping_sub(1),
            battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
            mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
            battery_remaining: (e.remaining * 100.0).round() as i8,
            // time_remaining_s is left 0 by the receiver: finite, so
            // max(0, 1) s.
            time_remaining: 1,
            charge_state,
            voltages_ext,
            mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
            fault_bitmask: MavBatteryFault::empty(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::{ArmAction, PX4_OFFBOARD_CUSTOM_MODE as OFFBOARD};
    use crate::sim::autopilot::test_rig::*;
    use crate::sim::autopilot::{AutopilotParams, ThrottleSource};
    use mavlink::dialects::common::{MavAutopilot, MavLandedState, MavMessage, MavResult};

    fn set_mode(rig: &mut Rig, custom_mode: u32) -> MavResult {
        only_ack(&rig.send(GCS, msgs::do_set_px4_mode(AP, custom_mode))).result
    }

    /// Armed, taken off in AUTO.TAKEOFF and holding in AUTO.LOITER.
    fn airborne(params: AutopilotParams) -> Rig {
        let mut rig = Rig::px4(params);
        assert_eq!(
            only_ack(&rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Arm))).result,
            MavResult::MAV_RESULT_ACCEPTED
        );
        assert_eq!(
            set_mode(&mut rig, PX4_AUTO_TAKEOFF_CUSTOM_MODE),
            MavResult::MAV_RESULT_ACCEPTED
        );
        rig.run(30.0);
        assert_eq!(rig.core.px4_mode(), Some(PX4_AUTO_LOITER_CUSTOM_MODE));
        assert!(
            (rig.plant.altitude_m - 2.5).abs() < 0.2,
            "{}",
            rig.plant.altitude_m
        );
        rig
    }

    #[test]
    fn takes_off_and_reports_px4_modes_and_the_land_detector() {
        let mut rig = Rig::px4(AutopilotParams::default());
        let h = rig.core.heartbeat();
        assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4);
        assert_eq!(h.custom_mode, PX4_MANUAL_CUSTOM_MODE);
        let landed = |sent: &[MavMessage]| {
            sent.iter().rev().find_map(|m| match m {
                MavMessage::EXTENDED_SYS_STATE(e) => Some(e.landed_state),
                _ => None,
            })
        };
        assert_eq!(
            landed(&rig.run(1.0)),
            Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)
        );
        let mut rig = airborne(AutopilotParams::default());
        assert_eq!(
            landed(&rig.run(1.0)),
            Some(MavLandedState::MAV_LANDED_STATE_IN_AIR)
        );
        assert_eq!(
            rig.core.heartbeat().custom_mode,
            PX4_AUTO_LOITER_CUSTOM_MODE
        );
        // Not a mode it flies: refused; ArduCopter's numbering means nothing.
        assert_eq!(
            set_mode(&mut rig, msgs::PX4_AUTO_MISSION_CUSTOM_MODE),
            MavResult::MAV_RESULT_FAILED
        );
        // AUTO.LAND descends and disarms on the ground.
        assert_eq!(
            set_mode(&mut rig, PX4_AUTO_LAND_CUSTOM_MODE),
            MavResult::MAV_RESULT_ACCEPTED
        );
        rig.run(10.0);
        assert!(!rig.core.armed());
        assert!(rig.plant.altitude_m < 0.1);
    }

    /// commander's offboard check: OFFBOARD only with set-points younger
    /// than COM_OF_LOSS_T; outside OFFBOARD they are not flown; without
    /// them OFFBOARD falls back to COM_OBL_RC_ACT's mode and stays there.
    #[test]
    fn offboard_needs_a_set_point_stream_and_falls_back_without_one() {
        let mut rig = airborne(AutopilotParams {
            com_of_loss_t_s: 0.5,
            ..AutopilotParams::default()
        });
        assert_eq!(
            set_mode(&mut rig, OFFBOARD),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        assert_eq!(rig.core.px4_mode(), Some(PX4_AUTO_LOITER_CUSTOM_MODE));
        // Streamed outside OFFBOARD: noted, not flown.
        rig.run_sending(1.0, COMPANION, &thrust_msg(0.9));
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
        assert!(rig.core.throttle() < 0.8);
        // Too old by now.
        rig.run(0.6);
        assert_eq!(
            set_mode(&mut rig, OFFBOARD),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        let hover = rig.core.throttle() as f32;
        rig.run_sending(0.5, COMPANION, &thrust_msg(hover));
        assert_eq!(set_mode(&mut rig, OFFBOARD), MavResult::MAV_RESULT_ACCEPTED);
        rig.run_sending(2.0, COMPANION, &thrust_msg(hover));
        assert_eq!(rig.core.px4_mode(), Some(OFFBOARD));
        assert_eq!(rig.core.throttle_source(), ThrottleSource::Guided);
        assert!((rig.core.throttle() - f64::from(hover)).abs() < 1e-6);
        // The stream stops: POSCTL (COM_OBL_RC_ACT 0) after COM_OF_LOSS_T,
        // and set-points coming back do not return it to OFFBOARD.
        rig.run(0.4);
        assert_eq!(rig.core.px4_mode(), Some(OFFBOARD));
        rig.run(0.15);
        assert_eq!(rig.core.px4_mode(), Some(PX4_POSCTL_CUSTOM_MODE));
        rig.run_sending(1.0, COMPANION, &thrust_msg(hover));
        assert_eq!(rig.core.px4_mode(), Some(PX4_POSCTL_CUSTOM_MODE));
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
        // COM_OBL_RC_ACT 5: AUTO.LOITER.
        rig.core
            .set_param(&crate::link::ParamId::known("COM_OBL_RC_ACT"), 5.0)
            .unwrap();
        assert_eq!(set_mode(&mut rig, OFFBOARD), MavResult::MAV_RESULT_ACCEPTED);
        rig.run(0.6);
        assert_eq!(rig.core.px4_mode(), Some(PX4_AUTO_LOITER_CUSTOM_MODE));
    }

    fn battery_status(remaining: i8, voltages: &[u16], ext: [u16; 4]) -> MavMessage {
        let mut v = [u16::MAX; 10];
        v[..voltages.len()].copy_from_slice(voltages);
        MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
            current_consumed: 1234,
            energy_consumed: 99,
            temperature: i16::MAX,
            voltages: v,
            current_battery: 2050,
            id: 0,
            battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
            mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
            battery_remaining: remaining,
            time_remaining: 600,
            charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_FAILED,
            voltages_ext: ext,
            mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
            fault_bitmask: MavBatteryFault::MAV_BATTERY_FAULT_DEEP_DISCHARGE,
        })
    }

    /// socpilot as battery 1, set up as docs/px4.md says (the
    /// remaining-flight-time failsafe off: PX4 drops socpilot's time).
    fn external() -> AutopilotParams {
        AutopilotParams {
            bat1_source: 1,
            com_fltt_low_act: 0,
            ..AutopilotParams::default()
        }
    }

    /// The STATUSTEXTs in `sent`, joined.
    fn texts(sent: &[MavMessage]) -> Vec<String> {
        let mut joiner = crate::link::telemetry::StatusTextJoiner::default();
        sent.iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some(joiner.push(1, 1, t)),
                _ => None,
            })
            .flatten()
            .collect()
    }

    /// The receiver leaves an external battery's time remaining at 0, so
    /// the RTL time estimate, once there after take-off, always reaches
    /// it: COM_FLTT_LOW_ACT 3 (PX4's default) returns, 1 warns, 0 does
    /// nothing; the pilot's mode change afterwards stands.
    #[test]
    fn the_remaining_flight_time_failsafe_fires_on_an_external_battery() {
        for (act, returns, warns) in [(3u8, true, true), (1, false, true), (0, false, false)] {
            let mut rig = Rig::px4(AutopilotParams {
                com_fltt_low_act: act,
                ..external()
            });
            rig.send(COMPANION, battery_status(80, &[16_000], [0; 4]));
            assert_eq!(
                only_ack(&rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Arm))).result,
                MavResult::MAV_RESULT_ACCEPTED
            );
            set_mode(&mut rig, PX4_AUTO_TAKEOFF_CUSTOM_MODE);
            let mut sent = Vec::new();
            let mut returned_at = None;
            for k in 0..40 {
                rig.send(COMPANION, battery_status(80, &[16_000], [0; 4]));
                sent.extend(rig.run(0.25));
                if returned_at.is_none() && rig.core.px4_mode() == Some(PX4_AUTO_RTL_CUSTOM_MODE) {
                    returned_at = Some(k);
                }
            }
            assert_eq!(returned_at.is_some(), returns, "COM_FLTT_LOW_ACT {act}");
            let said = texts(&sent);
            assert_eq!(
                said.iter().any(|t| t.contains("flight time low")),
                warns,
                "COM_FLTT_LOW_ACT {act}: {said:?}"
            );
            if returns {
                // The pilot takes over: not returned again while it lasts.
                assert_eq!(
                    set_mode(&mut rig, PX4_AUTO_LOITER_CUSTOM_MODE),
                    MavResult::MAV_RESULT_ACCEPTED
                );
                for _ in 0..8 {
                    rig.send(COMPANION, battery_status(80, &[16_000], [0; 4]));
                    rig.run(0.25);
                }
                assert_eq!(rig.core.px4_mode(), Some(PX4_AUTO_LOITER_CUSTOM_MODE));
            }
        }
    }

    /// Commander: an emergency while disarmed asks for a shutdown in 60 s,
    /// and a good reading afterwards does not cancel it; then it is gone.
    #[test]
    fn a_disarmed_emergency_powers_px4_off_and_cannot_be_taken_back() {
        let mut rig = Rig::px4(external());
        rig.send(COMPANION, battery_status(-1, &[16_000], [0; 4]));
        let sent = rig.run(1.0);
        assert_eq!(rig.core.battery_warning(), WARNING_EMERGENCY);
        assert!(
            texts(&sent)
                .iter()
                .any(|t| t.contains("Shutting system down in 60 seconds")),
            "{:?}",
            texts(&sent)
        );
        let at = rig.core.shutdown_at().expect("shutdown requested").0;
        // socpilot's SOC arrives: the warning clears, the shutdown stays.
        for _ in 0..130 {
            rig.send(COMPANION, battery_status(100, &[16_800], [0; 4]));
            rig.run(0.5);
        }
        assert_eq!(rig.core.battery_warning(), WARNING_NONE);
        assert!(rig.t > at && rig.core.powered_off());
        assert!(rig.run(2.0).is_empty(), "silent once off");
        assert!(
            rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Arm))
                .is_empty()
        );
        // Armed, an emergency lands instead (COM_LOW_BAT_ACT), no shutdown.
        let mut rig = airborne(AutopilotParams {
            com_low_bat_act: 3,
            ..external()
        });
        rig.send(COMPANION, battery_status(3, &[14_000], [0; 4]));
        rig.run(1.0);
        assert_eq!(rig.core.px4_mode(), Some(PX4_AUTO_LAND_CUSTOM_MODE));
        assert_eq!(rig.core.shutdown_at(), None);
    }

    /// MANUAL, STABILIZED, ALTCTL and POSCTL need a manual control input:
    /// without RC they are refused unless a joystick (MANUAL_CONTROL) is
    /// there and COM_RC_IN_MODE takes it; the automatic modes are not.
    #[test]
    fn manual_modes_need_a_manual_control_input() {
        let mut rig = Rig::px4(AutopilotParams::default());
        rig.core.config.rc_receiver = false;
        for mode in [
            PX4_POSCTL_CUSTOM_MODE,
            PX4_ALTCTL_CUSTOM_MODE,
            PX4_STABILIZED_CUSTOM_MODE,
        ] {
            assert_eq!(
                set_mode(&mut rig, mode),
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            );
        }
        let said = texts(&rig.run(0.1));
        assert!(
            said.iter()
                .any(|t| t == "Switching to Position is currently not available"),
            "{said:?}"
        );
        assert_eq!(
            set_mode(&mut rig, PX4_AUTO_LOITER_CUSTOM_MODE),
            MavResult::MAV_RESULT_ACCEPTED
        );
        // A joystick: COM_RC_IN_MODE 0 (RC only) ignores it, 3 takes it.
        let joystick = MavMessage::MANUAL_CONTROL(mavlink::dialects::common::MANUAL_CONTROL_DATA {
            target: 1,
            z: 500,
            ..Default::default()
        });
        rig.send(GCS, joystick.clone());
        assert_eq!(
            set_mode(&mut rig, PX4_POSCTL_CUSTOM_MODE),
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        rig.core.params.com_rc_in_mode = 3;
        rig.send(GCS, joystick.clone());
        assert_eq!(
            set_mode(&mut rig, PX4_POSCTL_CUSTOM_MODE),
            MavResult::MAV_RESULT_ACCEPTED
        );
        // Without RC, OFFBOARD's loss falls back to POSCTL and sinks.
        let mut rig = airborne(AutopilotParams {
            com_of_loss_t_s: 0.5,
            ..AutopilotParams::default()
        });
        rig.core.config.rc_receiver = false;
        let start = rig.plant.altitude_m;
        rig.run_sending(1.0, COMPANION, &thrust_msg(0.5));
        assert_eq!(set_mode(&mut rig, OFFBOARD), MavResult::MAV_RESULT_ACCEPTED);
        rig.run(4.0);
        assert_eq!(rig.core.px4_mode(), Some(PX4_POSCTL_CUSTOM_MODE));
        assert!(
            rig.plant.altitude_m < start - 1.0,
            "{} m",
            rig.plant.altitude_m
        );
    }

    /// An external battery silent for 5 s is unhealthy: arming refused, a
    /// disarm within COM_SPOOLUP_TIME of arming, only a warning in flight.
    #[test]
    fn a_silent_external_battery_is_unhealthy() {
        let mut rig = Rig::px4(external());
        rig.send(COMPANION, battery_status(80, &[16_000], [0; 4]));
        rig.run(5.5);
        let ack = rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Arm));
        assert_eq!(
            only_ack(&ack).result,
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        rig.send(COMPANION, battery_status(80, &[16_000], [0; 4]));
        let ack = rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Arm));
        assert_eq!(only_ack(&ack).result, MavResult::MAV_RESULT_ACCEPTED);
        // Silent from here: unhealthy 5 s later, past the spool-up, in flight.
        set_mode(&mut rig, PX4_AUTO_TAKEOFF_CUSTOM_MODE);
        let sent = rig.run(8.0);
        assert!(rig.core.armed(), "a warning only");
        assert!(texts(&sent).iter().any(|t| t == "Battery unhealthy"));
        // Within the spool-up time it disarms.
        let mut rig = Rig::px4(AutopilotParams {
            com_spoolup_time_s: 10.0,
            ..external()
        });
        rig.send(COMPANION, battery_status(80, &[16_000], [0; 4]));
        rig.run(4.9);
        rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Arm));
        assert!(rig.core.armed());
        rig.run(0.5);
        assert!(!rig.core.armed(), "disarmed in the spool-up");
    }

    /// The receiver's decode and the stream's re-report: cells summed up
    /// to the first UINT16_MAX, `voltages_ext` ignored, id 255, charge
    /// state from the remaining fraction only.
    #[test]
    fn an_external_battery_is_decoded_and_re_reported_as_px4_does() {
        let mut rig = Rig::px4(external());
        let sent = rig.run(1.0);
        assert!(
            !sent
                .iter()
                .any(|m| matches!(m, MavMessage::BATTERY_STATUS(_))),
            "no battery before the companion's"
        );
        rig.send(
            COMPANION,
            battery_status(42, &[15_000, 1_234], [999, 0, 0, 0]),
        );
        let e = rig.core.external_battery().unwrap().clone();
        assert!((e.voltage_v - 16.234).abs() < 1e-9, "{e:?}");
        assert_eq!(e.cells_v.len(), 2);
        assert!((e.current_a - 20.5).abs() < 1e-9 && (e.remaining - 0.42).abs() < 1e-9);
        assert_eq!(e.warning, WARNING_NONE, "FAILED and DEEP_DISCHARGE dropped");
        let sent = rig.run(1.0);
        let reports: Vec<_> = sent
            .iter()
            .filter_map(|m| match m {
                MavMessage::BATTERY_STATUS(b) => Some(b.clone()),
                _ => None,
            })
            .collect();
        assert_eq!(reports.len(), 1, "once per reading");
        let b = &reports[0];
        assert_eq!(b.id, 255);
        assert_eq!(&b.voltages[..3], &[15_000, 1_234, u16::MAX]);
        assert_eq!(b.voltages_ext, [0; 4]);
        assert_eq!(
            (b.battery_remaining, b.current_battery, b.current_consumed),
            (42, 2050, 1234)
        );
        assert_eq!(b.energy_consumed, -1);
        assert_eq!(
            b.charge_state,
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK
        );
        let sys = sent
            .iter()
            .rev()
            .find_map(|m| match m {
                MavMessage::SYS_STATUS(s) => Some(s.clone()),
                _ => None,
            })
            .unwrap();
        assert_eq!((sys.voltage_battery, sys.battery_remaining), (16_234, 42));
        // From the autopilot's own component, or another system: not taken.
        rig.send(AP, battery_status(10, &[15_000], [0; 4]));
        assert!((rig.core.external_battery().unwrap().remaining - 0.42).abs() < 1e-9);
        // An unknown remaining (−1) reads −1 %: an emergency.
        rig.send(COMPANION, battery_status(-1, &[15_000], [0; 4]));
        assert_eq!(
            rig.core.external_battery().unwrap().warning,
            WARNING_EMERGENCY
        );
    }

    /// COM_LOW_BAT_ACT 3: critical returns, emergency lands; the warning
    /// only rises while armed; arming is refused from critical on.
    #[test]
    fn the_battery_failsafe_acts_on_the_external_remaining() {
        let mut rig = airborne(AutopilotParams {
            com_low_bat_act: 3,
            ..external()
        });
        let feed = |rig: &mut Rig, pct: i8, secs: f64| {
            for _ in 0..(secs / 0.5) as usize {
                rig.send(COMPANION, battery_status(pct, &[15_000], [0; 4]));
                rig.run(0.5);
            }
        };
        feed(&mut rig, 50, 1.0);
        feed(&mut rig, 12, 1.0);
        assert_eq!(rig.core.battery_warning(), WARNING_LOW);
        assert_eq!(
            rig.core.px4_mode(),
            Some(PX4_AUTO_LOITER_CUSTOM_MODE),
            "low: a warning"
        );
        feed(&mut rig, 6, 1.0);
        assert_eq!(rig.core.battery_warning(), WARNING_CRITICAL);
        assert_eq!(rig.core.px4_mode(), Some(PX4_AUTO_RTL_CUSTOM_MODE));
        // Back above the threshold: still critical while armed.
        feed(&mut rig, 50, 1.0);
        assert_eq!(rig.core.battery_warning(), WARNING_CRITICAL);
        feed(&mut rig, 4, 0.5);
        assert_eq!(rig.core.px4_mode(), Some(PX4_AUTO_LAND_CUSTOM_MODE));
        feed(&mut rig, 4, 10.0);
        assert!(!rig.core.armed(), "landed and disarmed");
        let ack = rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Arm));
        assert_eq!(
            only_ack(&ack).result,
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED
        );
        feed(&mut rig, 50, 0.5);
        assert_eq!(
            rig.core.battery_warning(),
            WARNING_NONE,
            "disarmed: as it is"
        );
        let ack = rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Arm));
        assert_eq!(only_ack(&ack).result, MavResult::MAV_RESULT_ACCEPTED);
    }
}
