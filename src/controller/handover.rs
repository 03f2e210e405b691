//! Handing the vehicle back in set-point mode.
//!
//! An autopilot in GUIDED_NOGPS (or OFFBOARD) flies the last set-point until
//! its own timeout: ArduCopter holds the last attitude and thrust for
//! GUID_TIMEOUT (3 s by default) before it levels and holds altitude. A
//! release that only stops streaming therefore leaves the vehicle on a
//! stale thrust, low or high, for seconds. So on every release socpilot
//! switches the autopilot (MAV_CMD_DO_SET_MODE) to `safety.fallback_mode`,
//! confirms the switch in its HEARTBEAT, retries, and says so if it does
//! not take; until the switch is confirmed it streams the hover thrust
//! (what it hovered with while engaged, low-passed), not the last command,
//! unless the release was for a link fault (the autopilot may already hold
//! altitude itself). With `fallback_mode = "timeout"` it switches nothing
//! and leaves one hover-thrust set-point behind. Either way set-point mode
//! engages only while the autopilot's timeout is known to be short (see
//! `setup`): no DO_SET_MODE gets through a lost link.
//!
//! After a handover for a fault, once the fault has been clear for
//! `safety.reengage_after_s`, socpilot puts the vehicle back into the
//! guided mode (if it is still where socpilot put it) and engages again
//! from the autopilot's own thrust. On PX4 only with
//! `thrust.enter_offboard`, and once the pre-OFFBOARD stream PX4 needs has
//! flowed (see `offboard`).

use mavlink::dialects::common::{COMMAND_ACK_DATA, MavCmd, MavMessage, MavResult, MavSeverity};

use super::{ALTITUDE_MAX_AGE, Action, Controller, THROTTLE_MAX_AGE};
use crate::config::FallbackMode;
use crate::control::ThrustMode;
use crate::link::messages::{self, CopterMode};
use crate::link::tracker::Flavour;
use crate::pipeline::{Engagement, Gate, ReleaseReason};
use crate::units::Seconds;

/// How long to wait for the HEARTBEAT that confirms a mode change before
/// asking again: ArduPilot and PX4 send HEARTBEAT at 1 Hz.
pub(super) const RETRY_AFTER_S: f64 = 1.2;
/// Requests before socpilot gives up and says so.
pub(super) const ATTEMPTS: u32 = 3;
/// How often requests go out while the autopilot is not heard, s: the
/// first one after the link comes back should not wait for a retry.
const UNHEARD_RETRY_S: f64 = 0.25;

/// Where the handover stands.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Handover {
    /// Nothing to hand back or take back.
    Idle,
    /// Released; asking the autopilot to switch to `to`, streaming the
    /// hover thrust until it does.
    Switching {
        to: u32,
        reason: ReleaseReason,
        since: Seconds,
        last_sent: Seconds,
        attempts: u32,
        /// Stream the hover thrust until the switch: only when the link
        /// was fine at the release. After a link fault the autopilot may
        /// already have timed out into holding altitude itself, and an
        /// open-loop thrust arriving with the link would undo that.
        hold: bool,
    },
    /// socpilot put the vehicle in `to` because of a fault.
    HandedOver { to: u32 },
    /// Asking the autopilot to go back into the guided mode.
    Reentering { last_sent: Seconds, attempts: u32 },
}

impl Handover {
    /// Whether engaging must wait: a switch away from guided is under way.
    pub(super) fn holds_off_engagement(&self) -> bool {
        matches!(self, Self::Switching { .. })
    }
}

impl Controller {
    /// The mode name as the autopilot's flavour spells it.
    pub(super) fn mode_name(&self, custom_mode: u32) -> String {
        match self.tracker.flavour() {
            Some(Flavour::Px4) => messages::px4_mode_name(custom_mode),
            _ => CopterMode::from_custom_mode(custom_mode)
                .map_or_else(|| format!("mode {custom_mode}"), |m| m.name().to_string()),
        }
    }

    fn set_mode_message(&self, custom_mode: u32) -> MavMessage {
        match self.tracker.flavour() {
            Some(Flavour::Px4) => messages::do_set_px4_mode(self.autopilot, custom_mode),
            _ => messages::do_set_mode(self.autopilot, custom_mode),
        }
    }

    /// The mode a release hands the vehicle to (`None`: switch nothing).
    fn fallback_target(&self) -> Option<u32> {
        let px4 = self.tracker.flavour() == Some(Flavour::Px4);
        let alt_hold = if px4 {
            messages::PX4_ALTCTL_CUSTOM_MODE
        } else {
            CopterMode::AltHold.custom_mode()
        };
        match self.settings.config.safety.fallback_mode {
            FallbackMode::Timeout => None,
            FallbackMode::AltHold => Some(alt_hold),
            FallbackMode::Previous => Some(
                self.mode_before_guided
                    .filter(|m| Some(*m) != self.required_mode())
                    .unwrap_or(alt_hold),
            ),
        }
    }

    /// A HEARTBEAT reported a new mode: remember where the pilot came from
    /// before guided flight, and follow a handover's confirmation.
    pub(super) fn on_mode_changed(&mut self, custom_mode: u32, out: &mut Vec<Action>) {
        let guided = self.required_mode();
        if Some(custom_mode) == guided && self.last_mode != guided {
            self.mode_before_guided = self.last_mode;
        }
        self.last_mode = Some(custom_mode);
        match self.handover {
            Handover::Switching { to, reason, .. } if custom_mode == to => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    &format!("handed the vehicle to {}", self.mode_name(to)),
                    out,
                );
                self.handover = if reason.counts() && self.settings.config.safety.reenter_guided {
                    Handover::HandedOver { to }
                } else {
                    Handover::Idle
                };
            }
            // Someone else chose a mode: the pilot's choice stands.
            Handover::Switching { .. } if Some(custom_mode) != guided => {
                self.handover = Handover::Idle;
            }
            Handover::HandedOver { to } if custom_mode != to => self.handover = Handover::Idle,
            Handover::Reentering { .. } if Some(custom_mode) == guided => {
                self.handover = Handover::Idle;
            }
            Handover::Reentering { .. } => {}
            _ => {}
        }
    }

    /// PX4 answered a mode change. A handover to a mode that needs a
    /// manual control input (ALTCTL, POSCTL: the default fallback without
    /// a previous mode) is refused on a vehicle without RC; rather than
    /// retrying it and leaving the vehicle to PX4's offboard-loss fallback
    /// (POSCTL again, which sinks without RC), socpilot hands it to
    /// AUTO.LOITER at once, which needs none.
    pub(super) fn on_command_ack(
        &mut self,
        now: Seconds,
        ack: &COMMAND_ACK_DATA,
        out: &mut Vec<Action>,
    ) {
        let Handover::Switching {
            to,
            reason,
            since,
            hold,
            ..
        } = self.handover
        else {
            return;
        };
        if ack.command != MavCmd::MAV_CMD_DO_SET_MODE
            || matches!(
                ack.result,
                MavResult::MAV_RESULT_ACCEPTED | MavResult::MAV_RESULT_IN_PROGRESS
            )
            || self.tracker.flavour() != Some(Flavour::Px4)
            || !messages::px4_mode_needs_manual_input(to)
        {
            return;
        }
        let loiter = messages::PX4_AUTO_LOITER_CUSTOM_MODE;
        self.statustext(
            MavSeverity::MAV_SEVERITY_WARNING,
            &format!(
                "PX4 refused {} (no RC?): handing the vehicle to {} instead",
                self.mode_name(to),
                self.mode_name(loiter)
            ),
            out,
        );
        self.send(self.companion, self.set_mode_message(loiter), out);
        self.handover = Handover::Switching {
            to: loiter,
            reason,
            since,
            last_sent: now,
            attempts: 1,
            hold,
        };
    }

    /// The override let go for `reason` in set-point mode, at `now`.
    pub(super) fn hand_back(&mut self, now: Seconds, reason: ReleaseReason, out: &mut Vec<Action>) {
        if reason.is_pilots() || reason == ReleaseReason::ModeOff {
            // The pilot took the vehicle, or it is on the ground.
            self.handover = Handover::Idle;
            return;
        }
        match self.fallback_target() {
            None => {
                // Timeout fallback: the autopilot flies the last set-point
                // for its (checked, short) timeout; make that the hover.
                self.send_hover_thrust(now, out);
                self.handover = Handover::Idle;
            }
            Some(to) => {
                let hold = !matches!(
                    reason,
                    ReleaseReason::AutopilotLost | ReleaseReason::NoAltitude
                );
                self.send(self.companion, self.set_mode_message(to), out);
                if hold {
                    self.send_hover_thrust(now, out);
                }
                self.handover = Handover::Switching {
                    to,
                    reason,
                    since: now,
                    last_sent: now,
                    attempts: 1,
                    hold,
                };
            }
        }
    }

    /// One tick of the handover: streams the hover thrust and retries while
    /// switching; puts the vehicle back into guided flight once the fault
    /// has stayed clear.
    pub(super) fn drive_handover(&mut self, now: Seconds, out: &mut Vec<Action>) {
        let in_guided =
            self.required_mode().is_some() && self.tracker.custom_mode() == self.required_mode();
        match self.handover {
            Handover::Idle => {}
            Handover::Switching {
                to,
                reason,
                since,
                last_sent,
                attempts,
                hold,
            } => {
                // While the autopilot is not heard (its altitude stream,
                // 50 Hz in set-point mode, has stopped), requests may be
                // lost: they go on more often and without counting, so the
                // switch happens as soon as the link is back.
                let heard = self.tracker.is_alive(now)
                    && self.tracker.altitude(now, ALTITUDE_MAX_AGE).is_some();
                let retry = if heard {
                    RETRY_AFTER_S
                } else {
                    UNHEARD_RETRY_S
                };
                if now.0 - last_sent.0 >= retry {
                    if heard && attempts >= ATTEMPTS {
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            &format!(
                                "{} not confirmed after {ATTEMPTS} requests: the autopilot \
                                 flies the last set-point until its guided timeout",
                                self.mode_name(to)
                            ),
                            out,
                        );
                        self.handover = Handover::Idle;
                        return;
                    }
                    self.send(self.companion, self.set_mode_message(to), out);
                    self.handover = Handover::Switching {
                        to,
                        reason,
                        since,
                        last_sent: now,
                        attempts: if heard { attempts + 1 } else { attempts },
                        hold,
                    };
                }
                // The hover thrust is open loop: held only for as long as
                // a switch may take, never for a whole outage.
                if hold && in_guided && now.0 - since.0 < f64::from(ATTEMPTS) * RETRY_AFTER_S {
                    self.send_hover_thrust(now, out);
                }
            }
            Handover::HandedOver { .. } => {
                if self.may_reenter(now) {
                    self.reenter(now, 1, out);
                }
            }
            Handover::Reentering {
                last_sent,
                attempts,
            } => {
                if !self.may_reenter(now) {
                    self.handover = Handover::Idle;
                } else if now.0 - last_sent.0 >= RETRY_AFTER_S {
                    if attempts >= ATTEMPTS {
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            "the autopilot did not go back into guided flight; \
                             select it again to resume",
                            out,
                        );
                        self.handover = Handover::Idle;
                    } else {
                        self.reenter(now, attempts + 1, out);
                    }
                }
            }
        }
    }

    fn reenter(&mut self, now: Seconds, attempt: u32, out: &mut Vec<Action>) {
        let Some(guided) = self.required_mode() else {
            self.handover = Handover::Idle;
            return;
        };
        if attempt == 1 {
            self.statustext(
                MavSeverity::MAV_SEVERITY_NOTICE,
                &format!("fault clear: back to {}", self.mode_name(guided)),
                out,
            );
        }
        self.send(self.companion, self.set_mode_message(guided), out);
        self.handover = Handover::Reentering {
            last_sent: now,
            attempts: attempt,
        };
    }

    /// Whether socpilot may take the vehicle back into guided flight now:
    /// every rule that would let it engage holds, the hysteresis included.
    /// PX4 refuses OFFBOARD without a set-point stream already flowing, so
    /// it is taken back only with `thrust.enter_offboard` (socpilot asks
    /// for OFFBOARD at all only then) and once the pre-OFFBOARD stream has
    /// flowed for [`PRESTREAM_S`](super::offboard::PRESTREAM_S).
    fn may_reenter(&self, now: Seconds) -> bool {
        let pre = self.tracker.preconditions(now, None);
        let flavour_ok = match self.tracker.flavour() {
            Some(Flavour::ArduPilot) => true,
            Some(Flavour::Px4) => {
                self.settings.config.thrust.enter_offboard
                    && self.offboard.streamed_for(now) + 1e-9 >= super::offboard::PRESTREAM_S
            }
            _ => false,
        };
        flavour_ok
            && pre.armed
            && self.engagement_allowed
            && self.double_compensation.is_none()
            && self.pipeline.reengagement().gate(now) == Gate::Open
            && self.pipeline.reengagement().clear_for(now)
                >= self.settings.config.safety.reengage_after_s
            && self.tracker.throttle(now, THROTTLE_MAX_AGE).is_some()
            && !matches!(self.pipeline.engagement(), Engagement::Engaged)
    }

    /// A set-point of the hover thrust, moved from the last command at the
    /// configured slew rate: what the autopilot should fly until it has
    /// switched, or for its timeout.
    fn send_hover_thrust(&mut self, now: Seconds, out: &mut Vec<Action>) {
        let t = &self.settings.config.thrust;
        if t.mode != ThrustMode::Setpoint {
            return;
        }
        // The thrust it hovered with while engaged; without that, eq. 15's
        // feed-forward at the present kb.
        let hover = self
            .hover_thrust
            .unwrap_or(self.settings.config.altitude.kff * self.pipeline.kb());
        self.send_slewed_thrust(now, hover, f64::INFINITY, out);
    }
}
