//! The one sans-IO step from a pack sample to a thrust command:
//! Sample → Estimate → kb(SOC) → eq. 15 / output mode → Command.
//!
//! The daemon and the lockstep simulator both drive this same type, so what
//! the simulator measures is what flies. It enforces the data-side safety
//! rules of DESIGN.md (fresh, plausible samples; altitude telemetry in
//! set-point mode); the caller reports the autopilot's side (heartbeat,
//! armed, mode) in [`Preconditions`].

use crate::battery::estimator::{Estimate, Estimator, SocStatus};
use crate::battery::table::Table;
use crate::config::Settings;
use crate::control::output::EngageError;
use crate::control::{
    AltitudeController, Command, KbCompensator, OutputRequest, ThrustConfig, ThrustMode,
    ThrustOutput,
};
use crate::sample::Sample;
use crate::units::Seconds;

/// What the caller knows about the autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Preconditions {
    /// Its heartbeat arrived within the timeout.
    pub autopilot_alive: bool,
    pub armed: bool,
    /// It is in the mode the configured output needs (e.g. GUIDED_NOGPS
    /// or OFFBOARD for set-point mode).
    pub mode_ok: bool,
}

impl Preconditions {
    /// All true: for the simulator's bench tests and unit tests.
    pub const ALL: Self = Self {
        autopilot_alive: true,
        armed: true,
        mode_ok: true,
    };
}

/// Altitude telemetry for the set-point mode's eq. 15 loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AltitudeInput {
    pub setpoint_m: f64,
    pub altitude_m: f64,
}

/// Everything a control tick needs besides the samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickInputs {
    /// Monotonic time of this tick.
    pub now: Seconds,
    pub preconditions: Preconditions,
    /// Required in set-point mode.
    pub altitude: Option<AltitudeInput>,
    /// The autopilot's current value in the output mode's units (thrust
    /// fraction, hover parameter, throttle µs), to take over from without a
    /// bump. Required to engage in feed-forward mode.
    pub current_output: Option<f64>,
}

/// Why no thrust is being commanded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReleaseReason {
    /// `thrust.mode = "off"`: telemetry only.
    ModeOff,
    /// Nothing has been ticked yet.
    Starting,
    AutopilotLost,
    Disarmed,
    WrongMode,
    /// No usable sample yet.
    NoSensorData,
    /// The latest sample was marked invalid.
    SensorInvalid,
    /// No usable sample within `safety.stale_after_ms`.
    SensorStale,
    /// Set-point mode without altitude telemetry.
    NoAltitude,
    /// Feed-forward mode without the autopilot's current parameter value.
    NoStartingValue,
}

impl std::fmt::Display for ReleaseReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::ModeOff => "thrust output off",
            Self::Starting => "starting",
            Self::AutopilotLost => "autopilot heartbeat lost",
            Self::Disarmed => "vehicle disarmed",
            Self::WrongMode => "autopilot not in the required mode",
            Self::NoSensorData => "no sensor data yet",
            Self::SensorInvalid => "sensor sample invalid",
            Self::SensorStale => "sensor data stale",
            Self::NoAltitude => "no altitude telemetry",
            Self::NoStartingValue => "autopilot's current value unknown",
        })
    }
}

/// Whether thrust is being commanded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engagement {
    Engaged,
    Released(ReleaseReason),
}

/// The result of one control tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    pub estimate: Estimate,
    /// The profile's kb at the estimated SOC, before clamping and slewing;
    /// None while SOC is unknown.
    pub kb_raw: Option<f64>,
    /// The gain in use (clamped, slew-limited).
    pub kb: f64,
    pub engagement: Engagement,
    /// Set on the tick where the engagement changed (for STATUSTEXT).
    pub changed: bool,
    /// The message to send now, if any.
    pub command: Option<Command>,
}

/// The pipeline for one pack and one output.
#[derive(Debug, Clone)]
pub struct Pipeline {
    estimator: Estimator,
    kb_table: Table,
    compensator: KbCompensator,
    altitude: AltitudeController,
    output: ThrustOutput,
    mode: ThrustMode,
    thrust: ThrustConfig,
    kff: f64,
    stale_after_s: f64,
    last_usable: Option<Seconds>,
    last_sample_valid: bool,
    last_tick: Option<Seconds>,
    engagement: Engagement,
}

impl Pipeline {
    pub fn new(settings: &Settings) -> Self {
        let c = &settings.config;
        Self {
            estimator: Estimator::new(&settings.profile, &c.estimator),
            kb_table: settings.profile.kb.clone(),
            compensator: KbCompensator::new(&c.compensation),
            altitude: AltitudeController::new(&c.altitude, c.compensation.apply_to),
            output: ThrustOutput::new(&c.thrust),
            mode: c.thrust.mode,
            thrust: c.thrust.clone(),
            kff: c.altitude.kff,
            stale_after_s: c.safety.stale_after_ms as f64 / 1000.0,
            last_usable: None,
            last_sample_valid: false,
            last_tick: None,
            engagement: Engagement::Released(ReleaseReason::Starting),
        }
    }

    /// Feeds one sample to the estimator.
    pub fn on_sample(&mut self, sample: &Sample) -> &Estimate {
        self.last_sample_valid = sample.is_usable();
        if self.last_sample_valid {
            self.last_usable = Some(sample.t);
        }
        self.estimator.update(sample)
    }

    pub fn estimate(&self) -> &Estimate {
        self.estimator.estimate()
    }

    pub fn engagement(&self) -> Engagement {
        self.engagement
    }

    /// One control tick: updates kb, checks every precondition, engages or
    /// releases the output, and returns the command to send.
    pub fn tick(&mut self, inputs: &TickInputs) -> TickOutput {
        let now = inputs.now;
        let dt = match self.last_tick {
            Some(t) if now.0 > t.0 => now.0 - t.0,
            _ => 0.0,
        };
        if self.last_tick.is_none_or(|t| now.0 > t.0) {
            self.last_tick = Some(now);
        }
        let estimate = *self.estimator.estimate();
        let kb_raw =
            (estimate.status != SocStatus::Unknown).then(|| self.kb_table.eval(estimate.soc.0));
        let kb = self.compensator.update(kb_raw, dt);

        let previous = self.engagement;
        let mut command = None;
        match self.hold_reason(inputs) {
            Some(reason) => self.release(reason),
            None => {
                if !matches!(self.engagement, Engagement::Engaged) {
                    match self.engage(inputs, kb) {
                        Ok(()) => self.engagement = Engagement::Engaged,
                        Err(reason) => self.release(reason),
                    }
                }
                if self.engagement == Engagement::Engaged {
                    let request = match self.mode {
                        ThrustMode::Setpoint => {
                            let alt = inputs.altitude.expect("checked by hold_reason");
                            OutputRequest::thrust(self.altitude.update(
                                alt.setpoint_m,
                                alt.altitude_m,
                                dt,
                                kb,
                            ))
                        }
                        _ => OutputRequest::kb(kb),
                    };
                    command = self.output.update(request, dt, (now.0 * 1000.0) as u64);
                }
            }
        }
        TickOutput {
            estimate,
            kb_raw,
            kb,
            engagement: self.engagement,
            changed: self.engagement != previous,
            command,
        }
    }

    /// The first safety rule that fails, if any.
    fn hold_reason(&self, inputs: &TickInputs) -> Option<ReleaseReason> {
        let p = inputs.preconditions;
        if self.mode == ThrustMode::Off {
            return Some(ReleaseReason::ModeOff);
        }
        if !p.autopilot_alive {
            return Some(ReleaseReason::AutopilotLost);
        }
        if !p.armed {
            return Some(ReleaseReason::Disarmed);
        }
        if !p.mode_ok {
            return Some(ReleaseReason::WrongMode);
        }
        let Some(last) = self.last_usable else {
            return Some(ReleaseReason::NoSensorData);
        };
        if !self.last_sample_valid {
            return Some(ReleaseReason::SensorInvalid);
        }
        if inputs.now.0 - last.0 > self.stale_after_s {
            return Some(ReleaseReason::SensorStale);
        }
        if self.mode == ThrustMode::Setpoint
            && inputs
                .altitude
                .is_none_or(|a| !a.setpoint_m.is_finite() || !a.altitude_m.is_finite())
        {
            return Some(ReleaseReason::NoAltitude);
        }
        None
    }

    /// Takes over from the autopilot's current value without a bump.
    fn engage(&mut self, inputs: &TickInputs, kb: f64) -> Result<(), ReleaseReason> {
        let start = match (self.mode, inputs.current_output) {
            (_, Some(v)) if v.is_finite() => v,
            (ThrustMode::Feedforward, _) => return Err(ReleaseReason::NoStartingValue),
            // Without the autopilot's value, start from what eq. 15's
            // feed-forward or the PWM map asks for now.
            (ThrustMode::Setpoint, _) => self.kff * kb,
            (ThrustMode::Rc, _) => {
                let t = &self.thrust;
                t.pwm.pwm_ms(t.rc.base_thrust_g * kb) * 1000.0
            }
            (ThrustMode::Off, _) => return Err(ReleaseReason::ModeOff),
        };
        if self.mode == ThrustMode::Setpoint {
            self.altitude.reset(start);
        }
        self.output.engage(start).map_err(|e| match e {
            EngageError::ModeOff => ReleaseReason::ModeOff,
            EngageError::NotFinite(_) => ReleaseReason::NoStartingValue,
        })
    }

    fn release(&mut self, reason: ReleaseReason) {
        self.output.release();
        self.engagement = Engagement::Released(reason);
    }
}
