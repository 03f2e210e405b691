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
        let mut wanted = vec![
            params::MOT_BAT_VOLT_MAX,
            params::MC_BAT_SCALE_EN,
            params::MOT_HOVER_LEARN,
        ];
        if mode == ThrustMode::Feedforward {
            wanted.push(self.ctx.hover_param);
        }
        if mode == ThrustMode::Setpoint {
            // How long the autopilot flies the last set-point: needed by
            // the "timeout" fallback, worth knowing for any.
            wanted.push(guided_timeout_param(flavour));
        }
        for id in wanted {
            self.send(
                self.companion,
                messages::param_request_read(target, &id),
                out,
            );
        }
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

    /// In set-point mode, asks for the guided timeout again every few
    /// seconds until it is known: engaging waits for it, and one lost
    /// PARAM_VALUE must not keep the override off for the flight.
    pub(super) fn ask_guided_timeout(&mut self, now: Seconds, out: &mut Vec<Action>) {
        if self.settings.config.thrust.mode != ThrustMode::Setpoint
            || self.guided_timeout_s.is_some()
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
        let id = guided_timeout_param(flavour);
        self.send(
            self.companion,
            messages::param_request_read(self.autopilot, &id),
            out,
        );
    }
}
