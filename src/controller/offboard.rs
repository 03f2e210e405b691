//! PX4's way into OFFBOARD in set-point mode.
//!
//! PX4 accepts OFFBOARD only while an offboard set-point stream is already
//! flowing: commander's offboard check marks the signal lost unless a
//! set-point (each SET_ATTITUDE_TARGET makes one) is younger than
//! COM_OF_LOSS_T, and a DO_SET_MODE to OFFBOARD is then answered
//! TEMPORARILY_REJECTED. Outside OFFBOARD PX4 takes note of the set-points
//! and flies none of them. So while the vehicle is armed and in the air
//! (its land detector's EXTENDED_SYS_STATE) and every rule that would let
//! the override engage holds but the mode, socpilot streams
//! SET_ATTITUDE_TARGET at `thrust.rate_hz` carrying the autopilot's own
//! present thrust (VFR_HUD), slew-limited and within `thrust.min..max`:
//! whenever the pilot switches, PX4 first flies the thrust it was already
//! flying, and the pipeline engages from it. The stream stops on the
//! ground, on disarm, whenever a rule fails (stale data, MC_BAT_SCALE_EN,
//! a too-long COM_OF_LOSS_T, the release hysteresis and limit), while a
//! handover switches the vehicle away from OFFBOARD, and on every release
//! for `safety.reengage_after_s` (the pilot's own mode change too: PX4
//! sees the offboard signal go, and the pilot may select OFFBOARD again
//! once it is back). PX4's own COM_OF_LOSS_T fallback thus covers a
//! DO_SET_MODE that does not get through.
//!
//! With `thrust.enter_offboard` socpilot also asks for OFFBOARD itself,
//! once per armed period, after [`PRESTREAM_S`] of the stream and only
//! from a mode where the vehicle holds itself (ALTCTL, POSCTL,
//! AUTO.LOITER: never during a take-off, landing, return or mission). The
//! pilot takes the vehicle back by selecting another mode; socpilot then
//! releases and does not ask again in that flight (nor once the vehicle
//! has been in OFFBOARD by anyone's choice).

use mavlink::dialects::common::MavSeverity;

use super::handover::{ATTEMPTS, Handover, RETRY_AFTER_S};
use super::{Action, Controller, THROTTLE_MAX_AGE};
use crate::control::ThrustMode;
use crate::link::messages::{self, PX4_OFFBOARD_CUSTOM_MODE};
use crate::link::tracker::Flavour;
use crate::pipeline::{Engagement, TickInputs};
use crate::units::Seconds;

/// How long the stream flows before socpilot asks for OFFBOARD itself, s:
/// PX4 needs one set-point younger than COM_OF_LOSS_T; a second of them
/// is what PX4's documentation asks of offboard programs.
pub(super) const PRESTREAM_S: f64 = 1.0;

/// Said once per flight when the stream starts: the pilot may switch.
pub(super) const READY_TEXT: &str = "OFFBOARD ready: streaming set-points";
/// Said when socpilot asks for OFFBOARD itself.
pub(super) const ASKING_TEXT: &str = "asking for OFFBOARD (enter_offboard)";

/// How old the land detector's report may be, s (asked for at 5 Hz).
const IN_AIR_MAX_AGE: Seconds = Seconds(1.0);

/// A pre-stream set-point older than this is not slewed from, s.
const SLEW_FROM_MAX_AGE_S: f64 = 0.5;

/// The modes socpilot requests OFFBOARD from: the vehicle holds itself.
const ENTRY_MODES: [u32; 3] = [
    messages::PX4_ALTCTL_CUSTOM_MODE,
    messages::PX4_POSCTL_CUSTOM_MODE,
    messages::PX4_AUTO_LOITER_CUSTOM_MODE,
];

/// socpilot's own OFFBOARD request (`thrust.enter_offboard`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
enum Request {
    /// Not asked in this armed period.
    #[default]
    NotYet,
    /// Asked from `from`; waiting for the HEARTBEAT that confirms it.
    Asking {
        from: u32,
        last_sent: Seconds,
        attempts: u32,
    },
    /// Asked, or the vehicle was in OFFBOARD: not again until disarmed.
    Done,
}

/// The pre-OFFBOARD stream and the request.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct Offboard {
    /// Since when the stream has flowed without a gap.
    streaming_since: Option<Seconds>,
    /// "OFFBOARD ready" was said in this armed period.
    said_ready: bool,
    request: Request,
    /// The override was engaged at the last tick.
    was_engaged: bool,
    /// No stream before this: a release happened.
    paused_until: Option<Seconds>,
}

impl Offboard {
    /// How long the stream has flowed at `now`, s (0 when it does not).
    pub(super) fn streamed_for(&self, now: Seconds) -> f64 {
        self.streaming_since.map_or(0.0, |t| (now.0 - t.0).max(0.0))
    }

    /// Whether the stream flows.
    pub(super) fn streaming(&self) -> bool {
        self.streaming_since.is_some()
    }
}

impl Controller {
    /// One tick of PX4's pre-OFFBOARD stream and of socpilot's own
    /// request, after the pipeline's tick with `inputs`.
    pub(super) fn drive_offboard(
        &mut self,
        now: Seconds,
        inputs: &TickInputs,
        out: &mut Vec<Action>,
    ) {
        if self.settings.config.thrust.mode != ThrustMode::Setpoint
            || self.tracker.flavour() != Some(Flavour::Px4)
        {
            self.offboard = Offboard::default();
            return;
        }
        let pre = inputs.preconditions;
        if !pre.armed {
            // Disarmed (or not heard): a new flight may ask again.
            self.offboard.request = Request::NotYet;
            self.offboard.said_ready = false;
        }
        let mode = self.tracker.custom_mode();
        let in_offboard = pre.autopilot_alive && mode == Some(PX4_OFFBOARD_CUSTOM_MODE);
        if in_offboard {
            self.offboard.request = Request::Done;
        }
        let engaged = matches!(self.pipeline.engagement(), Engagement::Engaged);
        if self.offboard.was_engaged && !engaged {
            let pause = self.settings.config.safety.reengage_after_s;
            self.offboard.paused_until = Some(Seconds(now.0 + pause));
        }
        self.offboard.was_engaged = engaged;
        let throttle = self.tracker.throttle(now, THROTTLE_MAX_AGE);
        let stream = !engaged
            && !in_offboard
            && self.offboard.paused_until.is_none_or(|t| now.0 >= t.0)
            && self.tracker.in_air(now, IN_AIR_MAX_AGE)
            && throttle.is_some()
            && self.prestream_blocker(inputs).is_none();
        let Some(throttle) = throttle.filter(|_| stream) else {
            if self.offboard.streaming_since.take().is_some() {
                tracing::info!("pre-OFFBOARD stream stopped");
            }
            if let Request::Asking { .. } = self.offboard.request {
                // Interrupted before PX4 switched: ask again once the
                // stream is back.
                self.offboard.request = Request::NotYet;
            }
            return;
        };
        if self.offboard.streaming_since.is_none() {
            tracing::info!(throttle, "pre-OFFBOARD stream started");
            self.offboard.streaming_since = Some(now);
            if !self.offboard.said_ready {
                self.offboard.said_ready = true;
                self.statustext(MavSeverity::MAV_SEVERITY_INFO, READY_TEXT, out);
            }
        }
        self.send_present_thrust(now, throttle, out);
        self.request_offboard(now, mode, out);
    }

    /// What keeps the pre-OFFBOARD stream off: every rule that would keep
    /// the override from engaging, the mode taken as right.
    fn prestream_blocker(&self, inputs: &TickInputs) -> Option<crate::pipeline::ReleaseReason> {
        let mut i = *inputs;
        i.preconditions.mode_ok = i.preconditions.autopilot_alive
            && self.engagement_allowed
            && !self.handover.holds_off_engagement();
        self.pipeline.engage_blocker(&i)
    }

    /// A set-point carrying the autopilot's own thrust `throttle`, within
    /// the configured bounds and moved from the last set-point at the
    /// configured slew rate.
    fn send_present_thrust(&mut self, now: Seconds, throttle: f64, out: &mut Vec<Action>) {
        self.send_slewed_thrust(now, throttle, SLEW_FROM_MAX_AGE_S, out);
    }

    /// `thrust.enter_offboard`: asks for OFFBOARD once the stream has
    /// flowed long enough, retries, and says so if PX4 does not switch.
    fn request_offboard(&mut self, now: Seconds, mode: Option<u32>, out: &mut Vec<Action>) {
        if !self.settings.config.thrust.enter_offboard {
            return;
        }
        match self.offboard.request {
            Request::NotYet => {
                let Some(from) = mode.filter(|m| ENTRY_MODES.contains(m)) else {
                    return;
                };
                if self.offboard.streamed_for(now) + 1e-9 < PRESTREAM_S
                    || self.handover != Handover::Idle
                {
                    return;
                }
                self.statustext(MavSeverity::MAV_SEVERITY_NOTICE, ASKING_TEXT, out);
                self.send_offboard_request(out);
                self.offboard.request = Request::Asking {
                    from,
                    last_sent: now,
                    attempts: 1,
                };
            }
            Request::Asking {
                from,
                last_sent,
                attempts,
            } => {
                if mode != Some(from) {
                    // Someone chose another mode: the pilot's choice stands.
                    self.offboard.request = Request::Done;
                } else if now.0 - last_sent.0 >= RETRY_AFTER_S {
                    if attempts >= ATTEMPTS {
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!(
                                "OFFBOARD not confirmed after {ATTEMPTS} requests; \
                                 select it to engage"
                            ),
                            out,
                        );
                        self.offboard.request = Request::Done;
                    } else {
                        self.send_offboard_request(out);
                        self.offboard.request = Request::Asking {
                            from,
                            last_sent: now,
                            attempts: attempts + 1,
                        };
                    }
                }
            }
            Request::Done => {}
        }
    }

    fn send_offboard_request(&self, out: &mut Vec<Action>) {
        let m = messages::do_set_px4_mode(self.autopilot, PX4_OFFBOARD_CUSTOM_MODE);
        self.send(self.companion, m, out);
    }
}
