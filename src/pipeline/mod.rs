//! The one sans-IO step from a pack sample to a thrust command:
//! Sample → Estimate → kb(SOC) → eq. 15 / output mode → Command.
//!
//! The daemon and the lockstep simulator both drive this same type, so what
//! the simulator measures is what flies. It enforces the data-side safety
//! rules (fresh, plausible samples; altitude telemetry in set-point mode);
//! the caller reports the autopilot's side (heartbeat, armed, mode) in
//! [`Preconditions`].

use crate::battery::estimator::{Estimate, Estimator, SocStatus};
use crate::battery::table::Table;
use crate::config::Settings;
use crate::control::output::EngageError;
use crate::control::{
    AltitudeLoop, Command, KbCompensator, OutputRequest, ThrustConfig, ThrustMode, ThrustOutput,
};
use crate::sample::Sample;
use crate::units::Seconds;

pub use crate::link::tracker::Preconditions;
pub use reengage::{Gate, Reengagement};

mod reengage;

/// Altitude telemetry for the set-point mode's eq. 15 loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AltitudeInput {
    pub setpoint_m: f64,
    /// When the set-point was given, if known: a loop that shapes a path
    /// starts it then, not at the next tick.
    pub setpoint_at: Option<Seconds>,
    pub altitude_m: f64,
    /// The autopilot's climb-rate estimate, when its telemetry carries one.
    pub climb_mps: Option<f64>,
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
    /// socpilot is stopping.
    ShuttingDown,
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
    /// The autopilot's own sag compensation is on.
    DoubleCompensation,
    /// Set-point mode, and the autopilot's guided timeout (GUID_TIMEOUT,
    /// COM_OF_LOSS_T) is unknown or longer than `safety.max_guid_timeout_s`:
    /// a lost link, or socpilot itself stopping, would leave the vehicle
    /// flying the last set-point for too long.
    GuidedTimeoutTooLong,
    /// Set-point mode on ArduPilot, and GUID_OPTIONS lacks bit 3 (or is
    /// unknown): ArduPilot would fly the thrust as a climb rate.
    ThrustReadAsClimbRate,
    /// Set-point mode, and the autopilot's altitude telemetry comes too
    /// seldom for the altitude loop to hold the vehicle.
    AltitudeTooSlow,
    /// Feed-forward would write a parameter the autopilot saves each time
    /// (PX4 has no bridge), and `thrust.feedforward.via` did not ask for it.
    StorageWear,
    /// The cause of the last release has not been clear for
    /// `safety.reengage_after_s` yet.
    Settling,
    /// `safety.max_releases` releases in this armed period: released until
    /// the vehicle is disarmed.
    ReleaseLimit,
}

impl ReleaseReason {
    /// Whether a release for this reason counts towards
    /// `safety.max_releases` and makes re-engagement wait: a data, link or
    /// sensor fault. The pilot's own reasons (a mode change, a disarm) and
    /// the configuration's do not.
    pub fn counts(self) -> bool {
        matches!(
            self,
            Self::AutopilotLost
                | Self::NoSensorData
                | Self::SensorInvalid
                | Self::SensorStale
                | Self::NoAltitude
        )
    }

    /// Whether the pilot (or a ground station) took the vehicle, so there
    /// is nothing to hand back.
    pub fn is_pilots(self) -> bool {
        matches!(self, Self::Disarmed | Self::WrongMode)
    }
}

impl std::fmt::Display for ReleaseReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::ModeOff => "thrust output off",
            Self::Starting => "starting",
            Self::ShuttingDown => "shutting down",
            Self::AutopilotLost => "autopilot heartbeat lost",
            Self::Disarmed => "vehicle disarmed",
            Self::WrongMode => "not in the required mode",
            Self::NoSensorData => "no sensor data yet",
            Self::SensorInvalid => "sensor sample invalid",
            Self::SensorStale => "sensor data stale",
            Self::NoAltitude => "no altitude telemetry",
            Self::NoStartingValue => "autopilot's value unknown",
            Self::DoubleCompensation => "autopilot compensates sag",
            Self::GuidedTimeoutTooLong => "guided timeout too long",
            Self::ThrustReadAsClimbRate => "GUID_OPTIONS lacks bit 3",
            Self::StorageWear => "writes would wear storage",
            Self::AltitudeTooSlow => "altitude telemetry slow",
            Self::Settling => "waiting for fault to clear",
            Self::ReleaseLimit => "too many releases",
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
    altitude: AltitudeLoop,
    output: ThrustOutput,
    mode: ThrustMode,
    thrust: ThrustConfig,
    kff: f64,
    stale_after_s: f64,
    last_usable: Option<Seconds>,
    last_sample_valid: bool,
    last_tick: Option<Seconds>,
    engagement: Engagement,
    reengage: Reengagement,
}

impl Pipeline {
    pub fn new(settings: &Settings) -> Self {
        let c = &settings.config;
        Self {
            estimator: {
                let mut e = Estimator::new(&settings.profile, &c.estimator);
                e.set_skewed_readings(c.sensor.source == crate::config::SensorSource::Mavlink);
                e
            },
            kb_table: settings.profile.kb.clone(),
            compensator: KbCompensator::new(&c.compensation),
            altitude: AltitudeLoop::new(&c.altitude, c.compensation.apply_to),
            output: ThrustOutput::new(&c.thrust),
            mode: c.thrust.mode,
            thrust: c.thrust.clone(),
            kff: c.altitude.kff,
            stale_after_s: c.safety.stale_after_ms as f64 / 1000.0,
            last_usable: None,
            last_sample_valid: false,
            last_tick: None,
            engagement: Engagement::Released(ReleaseReason::Starting),
            reengage: Reengagement::new(c.safety.reengage_after_s, c.safety.max_releases),
        }
    }

    /// A new staleness limit, s (the autopilot's power module as the
    /// sensor sends at the rate its link allows, which is learnt).
    pub fn set_stale_after(&mut self, seconds: f64) {
        if seconds.is_finite() && seconds > 0.0 {
            self.stale_after_s = seconds;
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

    /// The estimator, for persistence.
    pub fn estimator(&self) -> &Estimator {
        &self.estimator
    }

    /// The estimator, to restore a saved state into.
    pub fn estimator_mut(&mut self) -> &mut Estimator {
        &mut self.estimator
    }

    /// The battery gain in use.
    pub fn kb(&self) -> f64 {
        self.compensator.kb()
    }

    pub fn engagement(&self) -> Engagement {
        self.engagement
    }

    /// The re-engagement hysteresis: counted releases, how long the data
    /// have been clear.
    pub fn reengagement(&self) -> &Reengagement {
        &self.reengage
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
        let pre = inputs.preconditions;
        let fault = self.fault_reason(inputs);
        self.reengage
            .observe(now, pre.autopilot_alive && !pre.armed, fault.is_some());
        let gated = || match self.reengage.gate(now) {
            Gate::Open => None,
            Gate::Settling { .. } => Some(ReleaseReason::Settling),
            Gate::Exhausted { .. } => Some(ReleaseReason::ReleaseLimit),
        };
        let reason = match self.hold_reason(inputs) {
            Some(r) => Some(r),
            // The hysteresis holds off engaging, never an engaged output.
            None if previous != Engagement::Engaged => gated(),
            None => None,
        };
        let mut command = None;
        match reason {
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
                            let age = alt.setpoint_at.map(|at| now.0 - at.0);
                            OutputRequest::thrust(self.altitude.update(
                                alt.setpoint_m,
                                age,
                                alt.altitude_m,
                                alt.climb_mps,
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
        if let (Engagement::Engaged, Engagement::Released(r)) = (previous, self.engagement) {
            self.reengage.released(r);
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

    /// What would keep the output from engaging at a tick with `inputs`
    /// now (every safety rule and the re-engagement hysteresis), without
    /// ticking; `None` if it would engage. PX4's pre-OFFBOARD stream asks
    /// this with the mode taken as right.
    pub fn engage_blocker(&self, inputs: &TickInputs) -> Option<ReleaseReason> {
        self.hold_reason(inputs)
            .or_else(|| match self.reengage.gate(inputs.now) {
                Gate::Open => None,
                Gate::Settling { .. } => Some(ReleaseReason::Settling),
                Gate::Exhausted { .. } => Some(ReleaseReason::ReleaseLimit),
            })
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
        if p.compensation_conflict {
            return Some(ReleaseReason::DoubleCompensation);
        }
        if p.guided_timeout_too_long {
            return Some(ReleaseReason::GuidedTimeoutTooLong);
        }
        if p.guided_thrust_is_climb_rate {
            return Some(ReleaseReason::ThrustReadAsClimbRate);
        }
        if p.storage_wear {
            return Some(ReleaseReason::StorageWear);
        }
        if p.altitude_too_slow {
            return Some(ReleaseReason::AltitudeTooSlow);
        }
        self.data_fault(inputs)
    }

    /// The counted cause present now, whatever the autopilot's mode: the
    /// hysteresis times how long the data and the link have been good.
    fn fault_reason(&self, inputs: &TickInputs) -> Option<ReleaseReason> {
        if !inputs.preconditions.autopilot_alive {
            return Some(ReleaseReason::AutopilotLost);
        }
        self.data_fault(inputs)
    }

    /// The sensor's and the altitude telemetry's rules.
    fn data_fault(&self, inputs: &TickInputs) -> Option<ReleaseReason> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::control::PwmMap;
    use crate::sample::InvalidReason;
    use crate::units::{Amps, Volts};

    fn settings(mode: ThrustMode) -> Settings {
        let mut s = Config::defaults();
        s.config.thrust.mode = mode;
        s
    }

    fn inputs(t: f64) -> TickInputs {
        TickInputs {
            now: Seconds(t),
            preconditions: Preconditions::ALL,
            altitude: Some(AltitudeInput {
                setpoint_m: 10.0,
                setpoint_at: None,
                altitude_m: 10.0,
                climb_mps: None,
            }),
            current_output: None,
        }
    }

    /// A rested pack at `volts`, sampled and ticked at 50 Hz for `seconds`.
    fn run(p: &mut Pipeline, from: f64, seconds: f64, volts: f64) -> Vec<TickOutput> {
        let mut out = Vec::new();
        let mut t = from;
        while t < from + seconds {
            p.on_sample(&Sample::new(Seconds(t), Volts(volts), Amps(0.0)));
            out.push(p.tick(&inputs(t)));
            t += 0.02;
        }
        out
    }

    #[test]
    fn off_mode_never_commands() {
        let mut p = Pipeline::new(&settings(ThrustMode::Off));
        for o in run(&mut p, 0.0, 10.0, 15.6) {
            assert_eq!(o.command, None);
            assert_eq!(o.engagement, Engagement::Released(ReleaseReason::ModeOff));
        }
    }

    #[test]
    fn kb_follows_soc_slew_limited_once_soc_is_known() {
        let s = settings(ThrustMode::Rc);
        let mut p = Pipeline::new(&s);
        // A rested pack at 50 %: kb(50 %) = 1.21425 for the Zippy.
        let ocv = s.profile.ocv.eval(50.0);
        let out = run(&mut p, 0.0, 30.0, ocv);
        let before_rest: Vec<_> = out.iter().filter(|o| o.estimate.t.0 < 2.9).collect();
        assert!(
            before_rest
                .iter()
                .all(|o| o.kb_raw.is_none() && o.kb == 1.0)
        );
        let last = out.last().unwrap();
        assert!(
            (last.kb_raw.unwrap() - 1.21425).abs() < 0.01,
            "{:?}",
            last.kb_raw
        );
        for w in out.windows(2) {
            assert!((w[1].kb - w[0].kb).abs() <= 0.05 * 0.02 + 1e-12);
        }
        // 27 s of 0.05/s slew from 1.0 reaches the 1.214 target.
        assert!((last.kb - last.kb_raw.unwrap()).abs() < 1e-9, "{}", last.kb);
    }

    #[test]
    fn rc_commands_stay_within_pwm_limits() {
        let s = settings(ThrustMode::Rc);
        let mut p = Pipeline::new(&s);
        let out = run(&mut p, 0.0, 30.0, s.profile.ocv.eval(20.0));
        let map = PwmMap::default();
        let mut seen = 0;
        for o in &out {
            if let Some(Command::RcThrottle { channel, pwm_us }) = o.command {
                seen += 1;
                assert_eq!(channel, 3);
                assert!((1100..=1900).contains(&pwm_us));
            }
        }
        assert_eq!(seen, out.len(), "every engaged tick streams a command");
        let Some(Command::RcThrottle { pwm_us, .. }) = out.last().unwrap().command else {
            panic!()
        };
        let expected = map.pwm_ms(1000.0 * out.last().unwrap().kb) * 1000.0;
        assert!((f64::from(pwm_us) - expected).abs() <= 1.0);
    }

    #[test]
    fn every_failed_precondition_releases_at_once() {
        let s = settings(ThrustMode::Rc);
        let mut p = Pipeline::new(&s);
        run(&mut p, 0.0, 5.0, 15.6);
        assert_eq!(p.engagement(), Engagement::Engaged);
        let t = 5.0;
        type Spoil = fn(&mut TickInputs);
        // The pilot's reasons: the output comes back as soon as they clear.
        let checks: [(Spoil, ReleaseReason); 2] = [
            (|i| i.preconditions.armed = false, ReleaseReason::Disarmed),
            (
                |i| i.preconditions.mode_ok = false,
                ReleaseReason::WrongMode,
            ),
        ];
        for (k, (spoil, reason)) in checks.into_iter().enumerate() {
            let now = t + k as f64 * 0.04;
            p.on_sample(&Sample::new(Seconds(now), Volts(15.6), Amps(0.0)));
            let mut i = inputs(now);
            spoil(&mut i);
            let o = p.tick(&i);
            assert_eq!(o.engagement, Engagement::Released(reason));
            assert!(o.changed);
            assert_eq!(o.command, None);
            p.on_sample(&Sample::new(Seconds(now + 0.02), Volts(15.6), Amps(0.0)));
            let o = p.tick(&inputs(now + 0.02));
            assert_eq!(o.engagement, Engagement::Engaged);
            assert!(o.command.is_some());
        }
        assert_eq!(
            p.reengagement().releases(),
            0,
            "the pilot's releases do not count"
        );
        // A lost autopilot is a link fault: released at once, engaged again
        // only after it has been back for safety.reengage_after_s.
        let now = 5.2;
        p.on_sample(&Sample::new(Seconds(now), Volts(15.6), Amps(0.0)));
        let mut i = inputs(now);
        i.preconditions.autopilot_alive = false;
        i.preconditions.armed = false;
        let o = p.tick(&i);
        assert_eq!(
            o.engagement,
            Engagement::Released(ReleaseReason::AutopilotLost)
        );
        assert_eq!(o.command, None);
        assert_eq!(p.reengagement().releases(), 1, "a lost link is no disarm");
        let out = run(&mut p, now + 0.02, 4.0, 15.6);
        let back = out
            .iter()
            .find(|o| o.engagement == Engagement::Engaged)
            .expect("engaged again");
        assert!(
            back.estimate.t.0 >= now + 0.02 + 3.0 - 0.021,
            "engaged after {} s",
            back.estimate.t.0 - now
        );
        assert!(
            out.iter()
                .take_while(|o| o.engagement != Engagement::Engaged)
                .all(|o| o.engagement == Engagement::Released(ReleaseReason::Settling))
        );
    }

    #[test]
    fn stale_or_invalid_data_release_the_output() {
        let s = settings(ThrustMode::Rc);
        let mut p = Pipeline::new(&s);
        run(&mut p, 0.0, 5.0, 15.6);
        // No sample for longer than stale_after_ms (100 ms).
        let o = p.tick(&inputs(5.05));
        assert_eq!(o.engagement, Engagement::Engaged);
        let o = p.tick(&inputs(5.10));
        assert_eq!(
            o.engagement,
            Engagement::Released(ReleaseReason::SensorStale)
        );
        assert_eq!(o.command, None);
        // An invalid sample releases too, and is not used by the estimator.
        let soc = p.estimate().soc;
        let mut bad = Sample::new(Seconds(5.12), Volts(3.0), Amps(0.0));
        bad.validity = Err(InvalidReason::StuckCode);
        p.on_sample(&bad);
        assert_eq!(p.estimate().soc, soc);
        let o = p.tick(&inputs(5.12));
        assert_eq!(
            o.engagement,
            Engagement::Released(ReleaseReason::SensorInvalid)
        );
        // Fresh data: engaged again once they have stayed good for 3 s.
        let out = run(&mut p, 5.14, 3.2, 15.6);
        let first = out
            .iter()
            .position(|o| o.engagement == Engagement::Engaged)
            .expect("engaged again");
        assert!(
            (out[first].estimate.t.0 - (5.14 + 3.0)).abs() < 0.03,
            "{}",
            out[first].estimate.t.0
        );
        assert_eq!(p.reengagement().releases(), 1);
    }

    /// A sensor on the edge of its range: good and bad samples alternate.
    /// The override may engage at most `max_releases + 1` times in one
    /// armed period, whatever the sequence; and never while the data are bad.
    #[test]
    fn flickering_data_cannot_toggle_the_override() {
        use proptest::prelude::*;
        let s = settings(ThrustMode::Rc);
        let max = s.config.safety.max_releases;
        let runner_cfg = proptest::test_runner::Config {
            cases: 24,
            ..Default::default()
        };
        proptest::proptest!(runner_cfg, |(pattern in proptest::collection::vec((any::<bool>(), 1u32..250), 1..40))| {
            let mut p = Pipeline::new(&s);
            let mut t = 0.0;
            let mut engagements = 0;
            let mut was = false;
            for (good, ticks) in pattern {
                for _ in 0..ticks {
                    let mut sample = Sample::new(Seconds(t), Volts(15.6), Amps(0.0));
                    if !good {
                        sample.validity = Err(InvalidReason::VoltageOverRange);
                    }
                    p.on_sample(&sample);
                    let o = p.tick(&inputs(t));
                    let engaged = o.engagement == Engagement::Engaged;
                    prop_assert!(good || !engaged, "engaged on a bad sample");
                    if engaged && !was {
                        engagements += 1;
                    }
                    was = engaged;
                    t += 0.02;
                }
            }
            prop_assert!(engagements <= max + 1, "{} engagements", engagements);
        });
    }

    #[test]
    fn setpoint_needs_altitude_and_starts_from_the_autopilot_value() {
        let s = settings(ThrustMode::Setpoint);
        let mut p = Pipeline::new(&s);
        p.on_sample(&Sample::new(Seconds(0.0), Volts(16.8), Amps(0.0)));
        let mut i = inputs(0.0);
        i.altitude = None;
        assert_eq!(
            p.tick(&i).engagement,
            Engagement::Released(ReleaseReason::NoAltitude)
        );
        let mut i = inputs(0.02);
        i.current_output = Some(0.42);
        p.on_sample(&Sample::new(Seconds(0.02), Volts(16.8), Amps(0.0)));
        let o = p.tick(&i);
        assert_eq!(o.engagement, Engagement::Engaged);
        let Some(Command::AttitudeThrust { thrust }) = o.command else {
            panic!("{:?}", o.command)
        };
        // Bumpless: the first command is the autopilot's own thrust.
        assert!((f64::from(thrust) - 0.42).abs() < 1e-6, "{thrust}");
    }

    #[test]
    fn feedforward_waits_for_the_current_parameter() {
        let s = settings(ThrustMode::Feedforward);
        let mut p = Pipeline::new(&s);
        p.on_sample(&Sample::new(Seconds(0.0), Volts(15.6), Amps(0.0)));
        assert_eq!(
            p.tick(&inputs(0.0)).engagement,
            Engagement::Released(ReleaseReason::NoStartingValue)
        );
        let mut i = inputs(0.02);
        i.current_output = Some(0.5);
        p.on_sample(&Sample::new(Seconds(0.02), Volts(15.6), Amps(0.0)));
        assert_eq!(p.tick(&i).engagement, Engagement::Engaged);
    }
}
