//! What socpilot asks of an autopilot that connects (the streams and
//! parameters its output mode needs), and what it makes of the parameters
//! it reads back: the autopilot's own sag compensation, which would apply
//! kb twice, and the hover thrust to restore on release.

use std::time::Duration;

use mavlink::dialects::common::MavSeverity;

use super::{Action, Controller, MAVLINK_SAMPLE_PERIOD_MS};
use crate::config::SensorSource;
use crate::config::Settings;
use crate::control::{FeedforwardVia, ThrustMode};
use crate::link::messages::{self, MessageInterval, ParamId, params};
use crate::link::tracker::Flavour;
use crate::units::Seconds;

/// SYS_STATUS's message id.
const MSG_SYS_STATUS: u32 = 1;
const MSG_BATTERY_STATUS: u32 = 147;
/// GLOBAL_POSITION_INT's message id: the altitude for eq. 15.
const MSG_GLOBAL_POSITION_INT: u32 = 33;
/// VFR_HUD's message id: the throttle to engage from.
const MSG_VFR_HUD: u32 = 74;
/// EXTENDED_SYS_STATE's message id: the land detector, which gates PX4's
/// pre-OFFBOARD stream.
const MSG_EXTENDED_SYS_STATE: u32 = 245;

/// How often an unknown guided timeout is asked for again, s.
const GUIDED_TIMEOUT_ASK_EVERY_S: f64 = 2.0;

/// How often every parameter socpilot decides on is read again, s. The
/// autopilots announce a change with PARAM_VALUE, but PX4 answers a ground
/// station's PARAM_SET on that station's link only (its other links hear
/// of it only while the value is unsaved), and a PARAM_VALUE can be lost:
/// reading again bounds how long a change goes unseen.
pub(super) const PARAM_REFRESH_S: f64 = 10.0;

/// A cold pack's loss of usable capacity worth saying at arming.
const COLD_LOSS_SAID: f64 = 0.05;

/// What socpilot says while PX4 would act on a remaining flight time of 0.
pub const FLIGHT_TIME_TRAP_TEXT: &str = "PX4 ignores socpilot's time remaining and will \
    return after take-off: set COM_FLTT_LOW_ACT 0";

/// The parameters whose values decide what socpilot may do on `flavour`
/// (the guided timeout and GUID_OPTIONS only in set-point mode, the hover
/// parameter only in feed-forward mode).
fn watched_params(mode: ThrustMode, flavour: Flavour, hover: ParamId) -> Vec<ParamId> {
    let ardupilot = flavour != Flavour::Px4;
    let px4 = !matches!(flavour, Flavour::ArduPilot);
    let mut wanted = Vec::new();
    if ardupilot {
        wanted.extend([params::MOT_BAT_VOLT_MAX, params::MOT_HOVER_LEARN]);
    }
    if px4 {
        wanted.extend([
            params::MC_BAT_SCALE_EN,
            params::COM_FLTT_LOW_ACT,
            params::BAT1_SOURCE,
        ]);
    }
    match mode {
        ThrustMode::Feedforward => wanted.push(hover),
        ThrustMode::Setpoint => {
            wanted.push(guided_timeout_param(flavour));
            if ardupilot {
                wanted.push(params::GUID_OPTIONS);
            }
        }
        _ => {}
    }
    wanted
}

/// PX4's parameters behind its remaining-flight-time failsafe, as last
/// read: socpilot is its battery and the action is not "none".
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct FlightTimeTrap {
    low_act: Option<f32>,
    source: Option<f32>,
    /// Said since the autopilot connected.
    said: bool,
}

impl FlightTimeTrap {
    /// Whether PX4 would return after take-off on socpilot's battery.
    fn armed(&self) -> bool {
        self.source == Some(1.0) && self.low_act.is_some_and(|a| a != 0.0)
    }
}

/// The autopilot's guided (offboard) set-point timeout parameter.
pub fn guided_timeout_param(flavour: Flavour) -> ParamId {
    match flavour {
        Flavour::Px4 => params::COM_OF_LOSS_T,
        _ => params::GUID_TIMEOUT,
    }
}

/// The parameter feed-forward mode writes: the configured one, else the
/// flavour's hover thrust.
fn hover_param(settings: &Settings, flavour: Flavour) -> ParamId {
    match (&settings.config.thrust.feedforward.param_name, flavour) {
        (Some(name), _) => ParamId::new(name).unwrap_or(params::MOT_THST_HOVER),
        (None, Flavour::Px4) => params::MPC_THR_HOVER,
        _ => params::MOT_THST_HOVER,
    }
}

impl Controller {
    /// Asks for what the output mode needs, and checks for the
    /// autopilot's own sag compensation.
    pub(super) fn on_autopilot_connected(&mut self, flavour: Flavour, out: &mut Vec<Action>) {
        tracing::info!(?flavour, "autopilot connected");
        self.battery_info(out);
        let target = self.autopilot;
        let mode = self.settings.config.thrust.mode;
        let every = |ms| MessageInterval::Every(Duration::from_millis(ms));
        if self.settings.config.sensor.source == SensorSource::Mavlink {
            // The autopilot's power module is the sensor: BATTERY_STATUS
            // (and SYS_STATUS, for autopilots without it) at 20 Hz, well
            // inside the staleness limit. The module reads at 10 Hz or
            // less, so some readings come twice; that costs nothing.
            for id in [MSG_BATTERY_STATUS, MSG_SYS_STATUS] {
                let m = messages::set_message_interval(target, id, every(MAVLINK_SAMPLE_PERIOD_MS));
                self.send(self.companion, m, out);
            }
        }
        self.ctx.hover_param = hover_param(&self.settings, flavour);
        if mode == ThrustMode::Feedforward
            && flavour == Flavour::Px4
            && self.settings.config.thrust.feedforward.via == FeedforwardVia::Bridge
        {
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                "feed-forward refused: PX4 saves every parameter write; \
                 use set-point mode, or thrust.feedforward.via = param_set",
                out,
            );
        }
        // Another autopilot, or the same one rebooted: ask again.
        self.guided_timeout_s = None;
        self.guid_options = None;
        self.flight_time_trap = FlightTimeTrap::default();
        self.params_refreshed = None;
        self.request_watched_params(flavour, out);
        if mode == ThrustMode::Setpoint {
            // The altitude at 50 Hz for eq. 15, the throttle at 10 Hz; on
            // PX4 the land detector at 5 Hz (no set-point goes out on the
            // ground).
            let mut streams = vec![(MSG_GLOBAL_POSITION_INT, 20), (MSG_VFR_HUD, 100)];
            if flavour == Flavour::Px4 {
                streams.push((MSG_EXTENDED_SYS_STATE, 200));
            }
            for (id, ms) in streams {
                let m = messages::set_message_interval(target, id, every(ms));
                self.send(self.companion, m, out);
            }
        }
    }

    /// A parameter the autopilot reported.
    pub(super) fn on_param(&mut self, id: &ParamId, value: f32, out: &mut Vec<Action>) {
        let mode = self.settings.config.thrust.mode;
        let conflict = if *id == params::MOT_BAT_VOLT_MAX && value > 0.0 {
            Some(format!(
                "MOT_BAT_VOLT_MAX = {value}: the autopilot compensates sag itself"
            ))
        } else if *id == params::MC_BAT_SCALE_EN && value != 0.0 {
            Some("MC_BAT_SCALE_EN = 1: the autopilot scales thrust by voltage itself".to_string())
        } else if *id == params::MOT_HOVER_LEARN && value != 0.0 && mode == ThrustMode::Feedforward
        {
            // The learner follows the sagging pack itself, fights the
            // writes, and saves what it learnt on disarm.
            Some(format!(
                "MOT_HOVER_LEARN = {value}: the autopilot learns the hover thrust itself"
            ))
        } else {
            None
        };
        if let Some(c) = conflict {
            if mode != ThrustMode::Off && self.double_compensation.is_none() {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("{c}; thrust compensation refused (double compensation)"),
                    out,
                );
            }
            self.double_compensation = Some(c);
        } else if (*id == params::MOT_BAT_VOLT_MAX
            || *id == params::MC_BAT_SCALE_EN
            || *id == params::MOT_HOVER_LEARN)
            && self
                .double_compensation
                .as_deref()
                .is_some_and(|c| c.starts_with(id.as_str()))
        {
            self.double_compensation = None;
        }
        if *id == params::GUID_TIMEOUT || *id == params::COM_OF_LOSS_T {
            self.on_guided_timeout(id, f64::from(value), out);
        }
        if *id == params::GUID_OPTIONS {
            self.on_guid_options(value, out);
        }
        if *id == params::COM_FLTT_LOW_ACT || *id == params::BAT1_SOURCE {
            if *id == params::COM_FLTT_LOW_ACT {
                self.flight_time_trap.low_act = Some(value);
            } else {
                self.flight_time_trap.source = Some(value);
            }
            if !self.flight_time_trap.armed() {
                self.flight_time_trap.said = false;
            } else if !self.flight_time_trap.said {
                self.say_flight_time_trap(out);
            }
        }
        if *id == self.ctx.hover_param && self.hover_param_original.is_none() {
            self.hover_param_original = Some(value);
        }
    }

    /// The autopilot's guided timeout: how long it flies the last
    /// set-point when nothing more comes (a lost link, socpilot stopped,
    /// a DO_SET_MODE that does not get through). Set-point mode engages
    /// only while it is at most `safety.max_guid_timeout_s`.
    fn on_guided_timeout(&mut self, id: &ParamId, value: f64, out: &mut Vec<Action>) {
        self.guided_timeout_s = Some(value);
        let max = self.settings.config.safety.max_guid_timeout_s;
        let too_long = value.is_nan() || value > max;
        if self.settings.config.thrust.mode != ThrustMode::Setpoint || !too_long {
            self.guided_timeout_said = false;
            return;
        }
        if !self.guided_timeout_said {
            self.guided_timeout_said = true;
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!(
                    "{id} = {value} s: a lost link would leave the vehicle on the last \
                     set-point that long; set {id} to {max} or less \
                     (safety.max_guid_timeout_s); thrust override refused"
                ),
                out,
            );
        }
    }

    /// GUID_OPTIONS (ArduPilot, set-point mode): without bit 3 ArduPilot
    /// reads SET_ATTITUDE_TARGET's thrust as a climb rate (0.5 = hold), so
    /// socpilot's thrust would be flown as a climb or a descent. Said when
    /// it becomes so and when it is fixed.
    fn on_guid_options(&mut self, value: f32, out: &mut Vec<Action>) {
        let bits = if value.is_finite() && value >= 0.0 {
            value as u32
        } else {
            0
        };
        let was_ok = self.guid_options.map(guid_options_ok);
        self.guid_options = Some(bits);
        if self.settings.config.thrust.mode != ThrustMode::Setpoint
            || self.tracker.flavour() == Some(Flavour::Px4)
        {
            return;
        }
        match (was_ok, guid_options_ok(bits)) {
            (Some(false), true) => self.statustext(
                MavSeverity::MAV_SEVERITY_INFO,
                &format!("GUID_OPTIONS = {bits}: thrust set-points are thrust now"),
                out,
            ),
            (Some(true) | None, false) => self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!(
                    "GUID_OPTIONS = {bits}: ArduPilot reads the set-point's thrust as a \
                     climb rate; add 8 (bit 3); thrust override refused"
                ),
                out,
            ),
            _ => {}
        }
    }

    /// Set-point mode on ArduPilot with GUID_OPTIONS unknown or without
    /// bit 3: the override must not engage.
    pub(super) fn guided_thrust_is_climb_rate(&self) -> bool {
        self.settings.config.thrust.mode == ThrustMode::Setpoint
            && self.tracker.flavour() != Some(Flavour::Px4)
            && !self.guid_options.is_some_and(guid_options_ok)
    }

    /// The remaining-flight-time trap's warning; also at every arming.
    pub(super) fn say_flight_time_trap(&mut self, out: &mut Vec<Action>) {
        if self.tracker.flavour() != Some(Flavour::Px4) || !self.flight_time_trap.armed() {
            return;
        }
        self.flight_time_trap.said = true;
        self.statustext(
            MavSeverity::MAV_SEVERITY_WARNING,
            FLIGHT_TIME_TRAP_TEXT,
            out,
        );
    }

    /// At arming: a pack cold enough to deliver noticeably less than at
    /// its profile's reference temperature is said before take-off, with
    /// how much less at 1C (the pack's capacity in amperes, a multirotor's
    /// typical hover load).
    pub(super) fn say_cold_pack(&mut self, out: &mut Vec<Action>) {
        let one_c = self.settings.profile.capacity_ah();
        let Some((t, loss)) = self.pipeline.estimator().cold_capacity_loss(one_c) else {
            return;
        };
        if loss < COLD_LOSS_SAID {
            return;
        }
        self.statustext(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!(
                "pack at {t:.0} °C: {:.0} % less usable capacity (at 1C)",
                loss * 100.0
            ),
            out,
        );
    }

    /// Reads every watched parameter again every [`PARAM_REFRESH_S`], so
    /// a fix from the ground station takes effect without a restart, and a
    /// change for the worse releases, whether or not socpilot's link heard
    /// the autopilot announce it.
    pub(super) fn refresh_params(&mut self, now: Seconds, out: &mut Vec<Action>) {
        if !self.tracker.is_alive(now) {
            return;
        }
        let Some(flavour) = self.tracker.flavour() else {
            return;
        };
        match self.params_refreshed {
            None => self.params_refreshed = Some(now),
            Some(at) if now.0 - at.0 >= PARAM_REFRESH_S => {
                self.params_refreshed = Some(now);
                self.request_watched_params(flavour, out);
            }
            Some(_) => {}
        }
    }

    fn request_watched_params(&mut self, flavour: Flavour, out: &mut Vec<Action>) {
        let mode = self.settings.config.thrust.mode;
        for id in watched_params(mode, flavour, self.ctx.hover_param) {
            self.send(
                self.companion,
                messages::param_request_read(self.autopilot, &id),
                out,
            );
        }
    }

    /// In set-point mode, asks for the guided timeout (and ArduPilot's
    /// GUID_OPTIONS) again every few seconds until known: engaging waits for it, and one lost
    /// PARAM_VALUE must not keep the override off for the flight.
    pub(super) fn ask_guided_timeout(&mut self, now: Seconds, out: &mut Vec<Action>) {
        let guid_options_missing =
            self.tracker.flavour() != Some(Flavour::Px4) && self.guid_options.is_none();
        if self.settings.config.thrust.mode != ThrustMode::Setpoint
            || (self.guided_timeout_s.is_some() && !guid_options_missing)
            || !self.tracker.is_alive(now)
            || self
                .guided_timeout_asked
                .is_some_and(|at| now.0 - at.0 < GUIDED_TIMEOUT_ASK_EVERY_S)
        {
            return;
        }
        let Some(flavour) = self.tracker.flavour() else {
            return;
        };
        self.guided_timeout_asked = Some(now);
        let mut ids = Vec::new();
        if self.guided_timeout_s.is_none() {
            ids.push(guided_timeout_param(flavour));
        }
        if guid_options_missing {
            ids.push(params::GUID_OPTIONS);
        }
        for id in ids {
            self.send(
                self.companion,
                messages::param_request_read(self.autopilot, &id),
                out,
            );
        }
    }
}

/// Whether GUID_OPTIONS makes SET_ATTITUDE_TARGET's thrust a thrust.
fn guid_options_ok(bits: u32) -> bool {
    bits & messages::GUID_OPTIONS_THRUST_AS_THRUST != 0
}
