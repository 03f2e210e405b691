//! The thrust command for each output mode, and the bench thrust→PWM map
//! (measured in the paper's bench test).
//!
//! Whatever the mode, [`ThrustOutput`] enforces socpilot's safety rules for
//! thrust: every command lies within its configured bounds, changes at a
//! limited rate, and starts from the autopilot's own value ([`engage`]), so
//! taking over and handing back are bumpless. It never emits until engaged,
//! and never in `off` mode. *When* to engage and release (fresh heartbeat,
//! armed, right flight mode, plausible sensor data) is the pipeline's
//! decision; this type only shapes the numbers.
//!
//! [`engage`]: ThrustOutput::engage

use serde::{Deserialize, Serialize};

use super::limit::{bound, elapsed, slew, to_f32_within};
use crate::validate::{FieldError, check_interval, check_positive, check_range};

/// Shortest pulse any PWM configuration may allow, in ms. Servo-style pulses
/// are nominally 1–2 ms; outside 0.8–2.2 ms autopilots and ESCs reject or
/// misread them.
pub const PWM_FLOOR_MS: f64 = 0.8;
/// Longest pulse any PWM configuration may allow, in ms (see [`PWM_FLOOR_MS`]).
pub const PWM_CEILING_MS: f64 = 2.2;

/// `thrust.mode`: how (and whether) socpilot commands thrust.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ThrustMode {
    /// Telemetry only; never emits a command. The default, so a fresh
    /// install cannot move the motors.
    #[default]
    Off,
    /// socpilot runs eq. 15 itself and streams SET_ATTITUDE_TARGET thrust.
    Setpoint,
    /// socpilot scales the autopilot's hover-thrust parameter by kb.
    Feedforward,
    /// RC_CHANNELS_OVERRIDE on the throttle channel: base thrust × kb through
    /// the thrust→PWM map (the paper's bench experiment).
    Rc,
}

impl ThrustMode {
    /// The mode in words, for the pilot's ground station.
    pub fn words(self) -> &'static str {
        match self {
            Self::Off => "telemetry only",
            Self::Setpoint => "set-point",
            Self::Feedforward => "hover feed-forward",
            Self::Rc => "RC throttle",
        }
    }
}

/// The actuator's thrust→PWM map, `PWM[ms] = a·T[g] + k`, measured on a
/// bench supply and linear on 300–1700 g (the paper's bench test), with the
/// ESC's pulse range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PwmMap {
    /// Slope `a`, ms per gram. Default `4.0323e-4` (T-motor MT2814, 12×3.8").
    pub a_ms_per_g: f64,
    /// Offset `k`, ms. Default `1.1722`.
    pub k_ms: f64,
    /// Shortest pulse ever sent, ms. Default `1.1` (the ESC's range).
    pub min_ms: f64,
    /// Longest pulse ever sent, ms. Default `1.9`.
    pub max_ms: f64,
}

impl Default for PwmMap {
    fn default() -> Self {
        Self {
            a_ms_per_g: 4.0323e-4,
            k_ms: 1.1722,
            min_ms: 1.1,
            max_ms: 1.9,
        }
    }
}

impl PwmMap {
    /// Pulse width in ms for `thrust_g` grams, clamped to `[min_ms, max_ms]`
    /// (±∞ map to the limits). A NaN thrust has no pulse width and gives NaN,
    /// so it cannot be mistaken for a throttle setting; [`ThrustOutput`]
    /// never passes one.
    pub fn pwm_ms(&self, thrust_g: f64) -> f64 {
        if thrust_g.is_nan() {
            return f64::NAN;
        }
        bound(
            self.a_ms_per_g * thrust_g + self.k_ms,
            self.min_ms,
            self.max_ms,
        )
    }

    /// The inverse: thrust in grams for a pulse of `pwm_ms`, with the pulse
    /// first clamped to `[min_ms, max_ms]` (the map produces nothing outside
    /// them). NaN gives NaN.
    pub fn thrust_g(&self, pwm_ms: f64) -> f64 {
        if pwm_ms.is_nan() {
            return f64::NAN;
        }
        (bound(pwm_ms, self.min_ms, self.max_ms) - self.k_ms) / self.a_ms_per_g
    }

    /// Checks slope and limits; keys are relative to the section.
    pub fn validate(&self) -> Result<(), FieldError> {
        check_positive("a_ms_per_g", self.a_ms_per_g)?;
        check_range("k_ms", self.k_ms, f64::MIN, f64::MAX)?;
        check_interval(
            ("min_ms", self.min_ms),
            ("max_ms", self.max_ms),
            PWM_FLOOR_MS,
            PWM_CEILING_MS,
        )?;
        Ok(())
    }
}

/// `thrust.feedforward.via`: how the hover-thrust value reaches the
/// autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeedforwardVia {
    /// NAMED_VALUE_FLOAT `SOCP_HOVER` to socpilot's ArduPilot script, which
    /// sets the parameter in RAM without saving it and puts the vehicle's
    /// own value back when socpilot stops, the link is lost, or the vehicle
    /// disarms or reboots. ArduPilot only; the default.
    #[default]
    Bridge,
    /// PARAM_SET: ArduPilot and PX4 save every one to their parameter
    /// storage (flash or FRAM, which wears), and a crash of socpilot leaves
    /// the last value saved. Only on request.
    ParamSet,
}

/// `thrust.feedforward`: writing the autopilot's hover-thrust parameter.
///
/// The new hover thrust applies at once, and a PARAM_SET is saved to
/// storage, so writes are rationed (dead band, minimum interval) and each
/// one changes the value by at most `max_step`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeedforwardConfig {
    /// Parameter to write; `None` (the default) lets the link pick it per
    /// autopilot flavour (ArduPilot MOT_THST_HOVER, PX4 MPC_THR_HOVER).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub param_name: Option<String>,
    /// How the value reaches the autopilot: `bridge` (default) or
    /// `param_set`.
    pub via: FeedforwardVia,
    /// Hover thrust fraction on a full pack; the value written is base × kb.
    /// Default `0.5`.
    pub base: f64,
    /// Smallest change worth a write, relative to the last value sent.
    /// Default `0.005`.
    pub dead_band: f64,
    /// Largest change per write, in thrust fraction. Default `0.01`: with
    /// the 1 s interval the parameter moves at most 0.01/s, so a write is a
    /// small feed-forward step even when the autopilot's own value differs
    /// from `base` at engagement.
    pub max_step: f64,
    /// Shortest time between writes, ms. Default `1000`.
    pub min_interval_ms: u64,
    /// Lowest value ever written. Default `0.2` (ArduPilot's range for
    /// MOT_THST_HOVER starts there).
    pub min: f64,
    /// Highest value ever written. Default `0.8`.
    pub max: f64,
}

impl Default for FeedforwardConfig {
    fn default() -> Self {
        Self {
            param_name: None,
            via: FeedforwardVia::default(),
            base: 0.5,
            dead_band: 0.005,
            max_step: 0.01,
            min_interval_ms: 1000,
            min: 0.2,
            max: 0.8,
        }
    }
}

impl FeedforwardConfig {
    /// Shortest `min_interval_ms` accepted: faster writes would wear the
    /// autopilot's parameter storage for no control benefit, as kb moves
    /// over minutes.
    pub const MIN_INTERVAL_FLOOR_MS: u64 = 100;

    /// Checks bounds and rates; keys are relative to the section. Whether
    /// `param_name` is a valid MAVLink parameter id is a wire-format
    /// question, checked by the config layer through the link.
    pub fn validate(&self) -> Result<(), FieldError> {
        check_interval(("min", self.min), ("max", self.max), 0.0, 1.0)?;
        check_range("base", self.base, self.min, self.max)?;
        check_range("dead_band", self.dead_band, 0.0, self.max - self.min)?;
        check_positive("max_step", self.max_step)?;
        check_range("max_step", self.max_step, 0.0, self.max - self.min)?;
        if self.min_interval_ms < Self::MIN_INTERVAL_FLOOR_MS {
            return Err(FieldError::new(
                "min_interval_ms",
                format!(
                    "{} ms is below the {} ms minimum",
                    self.min_interval_ms,
                    Self::MIN_INTERVAL_FLOOR_MS
                ),
            ));
        }
        Ok(())
    }
}

/// `thrust.rc`: RC_CHANNELS_OVERRIDE on the throttle channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RcConfig {
    /// Throttle channel, 1 to 18. Default `3` (the usual throttle channel).
    pub channel: u8,
    /// Thrust wanted on a full pack, in grams; the pulse sent is
    /// PwmMap(base_thrust_g × kb). Default `1000.0`, the paper's bench point
    /// (about 1.58 ms). Keep base × kb_max inside the map's linear 300–1700 g.
    pub base_thrust_g: f64,
}

impl Default for RcConfig {
    fn default() -> Self {
        Self {
            channel: 3,
            base_thrust_g: 1000.0,
        }
    }
}

impl RcConfig {
    /// Checks the thrust; keys are relative to the section. Whether
    /// `channel` exists in RC_CHANNELS_OVERRIDE is a wire-format question,
    /// checked by the config layer through the link.
    pub fn validate(&self) -> Result<(), FieldError> {
        check_positive("base_thrust_g", self.base_thrust_g)?;
        Ok(())
    }
}

/// `[thrust]`: the output mode and its limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ThrustConfig {
    /// Output mode. Default `off`.
    pub mode: ThrustMode,
    /// How often the caller should call [`ThrustOutput::update`] in the
    /// streaming modes (`setpoint`, `rc`), Hz; each call emits one command.
    /// Default `20.0`. At least 2 Hz, the slowest stream PX4 accepts in
    /// OFFBOARD; at most 100 Hz, to keep the link free.
    pub rate_hz: f64,
    /// Lowest thrust fraction sent in `setpoint` mode. Default `0.0`.
    pub min: f64,
    /// Highest thrust fraction sent in `setpoint` mode. Default `0.9`,
    /// leaving the autopilot headroom for attitude control.
    pub max: f64,
    /// Largest change of the command, thrust fraction per second. Default
    /// `3.0`. In `rc` mode it is a fraction of the PWM range per second
    /// (3.0 · 0.8 ms = 2.4 ms/s by default); `feedforward` writes are limited
    /// by `feedforward.max_step` instead.
    pub slew_per_s: f64,
    /// PX4 in `setpoint` mode: request OFFBOARD (MAV_CMD_DO_SET_MODE) once
    /// the set-point stream PX4 needs before that switch has flowed for a
    /// second in the air, once per armed period and only from ALTCTL,
    /// POSCTL or AUTO.LOITER; and let `safety.reenter_guided` take the
    /// vehicle back into OFFBOARD after a fault. Default `false`: the
    /// pilot selects OFFBOARD. Ignored in other modes and on ArduPilot.
    pub enter_offboard: bool,
    /// Hover-parameter writes (`feedforward` mode).
    pub feedforward: FeedforwardConfig,
    /// Throttle override (`rc` mode).
    pub rc: RcConfig,
    /// Thrust→PWM map (`rc` mode).
    pub pwm: PwmMap,
}

impl Default for ThrustConfig {
    fn default() -> Self {
        Self {
            mode: ThrustMode::Off,
            rate_hz: 20.0,
            min: 0.0,
            max: 0.9,
            slew_per_s: 3.0,
            enter_offboard: false,
            feedforward: FeedforwardConfig::default(),
            rc: RcConfig::default(),
            pwm: PwmMap::default(),
        }
    }
}

impl ThrustConfig {
    /// Checks every subsection, whatever the mode, so a config that is wrong
    /// for another mode is caught before someone switches to it. Keys are
    /// relative to the section (`feedforward.base`, `pwm.min_ms`).
    pub fn validate(&self) -> Result<(), FieldError> {
        check_range("rate_hz", self.rate_hz, 2.0, 100.0)?;
        check_interval(("min", self.min), ("max", self.max), 0.0, 1.0)?;
        check_positive("slew_per_s", self.slew_per_s)?;
        self.feedforward
            .validate()
            .map_err(|e| e.within("feedforward"))?;
        self.rc.validate().map_err(|e| e.within("rc"))?;
        self.pwm.validate().map_err(|e| e.within("pwm"))?;
        Ok(())
    }

    /// The streaming period `1 / rate_hz` in whole milliseconds (at least 1).
    pub fn period_ms(&self) -> u64 {
        ((1000.0 / self.rate_hz).round() as u64).max(1)
    }
}

/// A thrust message for the link layer to encode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// SET_ATTITUDE_TARGET thrust, 0 to 1 (`setpoint` mode).
    AttitudeThrust { thrust: f32 },
    /// PARAM_SET of the hover-thrust parameter (`feedforward` mode); the
    /// link resolves the name from `thrust.feedforward.param_name` or the
    /// autopilot flavour.
    HoverThrustParam { value: f32 },
    /// RC_CHANNELS_OVERRIDE of one channel, pulse in µs (`rc` mode).
    RcThrottle { channel: u8, pwm_us: u16 },
}

/// What the pipeline offers [`ThrustOutput::update`] each tick. Fill what you
/// have; each mode reads its own field and a missing or non-finite value
/// holds the last output.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OutputRequest {
    /// The eq. 15 output, thrust fraction (`setpoint` mode).
    pub thrust: Option<f64>,
    /// The slewed battery gain (`feedforward` and `rc` modes).
    pub kb: Option<f64>,
}

impl OutputRequest {
    /// A request carrying the eq. 15 output.
    pub fn thrust(thrust: f64) -> Self {
        Self {
            thrust: Some(thrust),
            kb: None,
        }
    }

    /// A request carrying the battery gain.
    pub fn kb(kb: f64) -> Self {
        Self {
            thrust: None,
            kb: Some(kb),
        }
    }
}

/// Why [`ThrustOutput::engage`] refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum EngageError {
    #[error("thrust output mode is off")]
    ModeOff,
    #[error("starting value {0} is not a finite number")]
    NotFinite(f64),
}

/// The engaged state: the value the autopilot currently holds, in the mode's
/// units (setpoint: thrust fraction, feedforward: parameter value, rc: ms).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Engaged {
    value: f64,
    /// Feedforward only: when the last write went out (None: none yet).
    last_sent_ms: Option<u64>,
}

/// Shapes the requested thrust into bounded, slew-limited commands.
///
/// Released (emitting nothing) until [`engage`](Self::engage) supplies the
/// autopilot's current value to start from; [`release`](Self::release) forgets
/// it again, so the next engagement starts from whatever the autopilot is
/// doing then rather than from a stale value.
#[derive(Debug, Clone, PartialEq)]
pub struct ThrustOutput {
    config: ThrustConfig,
    engaged: Option<Engaged>,
}

impl ThrustOutput {
    /// A released output for `config`, which should have passed
    /// [`ThrustConfig::validate`]. An invalid config still never makes this
    /// panic, and the hard envelopes (thrust 0–1, PWM 0.8–2.2 ms) hold even
    /// then.
    pub fn new(config: &ThrustConfig) -> Self {
        Self {
            config: config.clone(),
            engaged: None,
        }
    }

    /// Takes over from the autopilot's current value, in the mode's units:
    /// `setpoint` the thrust fraction it is flying with, `feedforward` the
    /// hover parameter as read back, `rc` the throttle channel's pulse in µs.
    /// A value outside the bounds is clamped into them (bounds win over
    /// bumplessness). Re-engaging while engaged restarts from `initial`.
    pub fn engage(&mut self, initial: f64) -> Result<(), EngageError> {
        if !initial.is_finite() {
            return Err(EngageError::NotFinite(initial));
        }
        let value = match self.config.mode {
            ThrustMode::Off => return Err(EngageError::ModeOff),
            ThrustMode::Setpoint => {
                let (lo, hi) = self.setpoint_bounds();
                bound(initial, lo, hi)
            }
            ThrustMode::Feedforward => {
                let (lo, hi) = self.feedforward_bounds();
                bound(initial, lo, hi)
            }
            ThrustMode::Rc => {
                let (lo, hi) = self.pwm_bounds_ms();
                bound(initial / 1000.0, lo, hi)
            }
        };
        self.engaged = Some(Engaged {
            value,
            last_sent_ms: None,
        });
        Ok(())
    }

    /// Stops commanding and forgets the slew state; nothing is emitted until
    /// the next [`engage`](Self::engage). The autopilot keeps the last value
    /// it received (in `feedforward` mode, the last parameter written).
    pub fn release(&mut self) {
        self.engaged = None;
    }

    /// Whether commands are being produced.
    pub fn is_engaged(&self) -> bool {
        self.engaged.is_some()
    }

    /// The configured mode.
    pub fn mode(&self) -> ThrustMode {
        self.config.mode
    }

    /// Advances by `dt_s` and returns the command to send now, if any.
    ///
    /// - `setpoint`: `request.thrust` clamped to `[min, max]`, slewed;
    ///   one command per call (the stream must not stop).
    /// - `feedforward`: `feedforward.base × request.kb` clamped to the
    ///   feed-forward bounds; a write only when it differs from the last
    ///   value sent by at least `dead_band` and `min_interval_ms` has passed
    ///   since the last write, moving by at most `max_step`.
    /// - `rc`: PwmMap(`rc.base_thrust_g × request.kb`), slewed, one command
    ///   per call.
    ///
    /// A missing, non-finite (or, for kb, non-positive) request holds the
    /// last value: streaming modes repeat it, feedforward writes nothing. A
    /// non-finite or non-positive `dt_s` allows no movement. `now_ms` is a
    /// monotonic time used only by feedforward's interval; if it goes
    /// backwards the interval restarts from it.
    pub fn update(&mut self, request: OutputRequest, dt_s: f64, now_ms: u64) -> Option<Command> {
        let dt = elapsed(dt_s);
        let mode = self.config.mode;
        let state = self.engaged?;
        let (state, command) = match mode {
            ThrustMode::Off => return None,
            ThrustMode::Setpoint => self.setpoint(state, request.thrust, dt),
            ThrustMode::Feedforward => self.feedforward(state, request.kb, now_ms),
            ThrustMode::Rc => self.rc(state, request.kb, dt),
        };
        self.engaged = Some(state);
        command
    }

    fn setpoint(
        &self,
        mut st: Engaged,
        thrust: Option<f64>,
        dt: f64,
    ) -> (Engaged, Option<Command>) {
        let (lo, hi) = self.setpoint_bounds();
        if let Some(u) = thrust.filter(|u| u.is_finite()) {
            st.value = slew(st.value, bound(u, lo, hi), self.config.slew_per_s * dt);
        }
        st.value = bound(st.value, lo, hi);
        let thrust = to_f32_within(st.value, lo, hi);
        (st, Some(Command::AttitudeThrust { thrust }))
    }

    fn feedforward(
        &self,
        mut st: Engaged,
        kb: Option<f64>,
        now_ms: u64,
    ) -> (Engaged, Option<Command>) {
        let ff = &self.config.feedforward;
        let (lo, hi) = self.feedforward_bounds();
        let Some(kb) = valid_gain(kb) else {
            return (st, None);
        };
        let target = bound(ff.base * kb, lo, hi);
        if !target.is_finite() {
            return (st, None);
        }
        let diff = (target - st.value).abs();
        if diff == 0.0 || diff < ff.dead_band {
            return (st, None);
        }
        if let Some(last) = st.last_sent_ms {
            match now_ms.checked_sub(last) {
                None => {
                    // The clock went backwards: restart the interval.
                    st.last_sent_ms = Some(now_ms);
                    return (st, None);
                }
                Some(since) if since < ff.min_interval_ms => return (st, None),
                Some(_) => {}
            }
        }
        st.value = bound(slew(st.value, target, ff.max_step), lo, hi);
        st.last_sent_ms = Some(now_ms);
        let value = to_f32_within(st.value, lo, hi);
        (st, Some(Command::HoverThrustParam { value }))
    }

    fn rc(&self, mut st: Engaged, kb: Option<f64>, dt: f64) -> (Engaged, Option<Command>) {
        let cfg = &self.config;
        let (lo, hi) = self.pwm_bounds_ms();
        if let Some(kb) = valid_gain(kb) {
            let target = cfg.pwm.pwm_ms(cfg.rc.base_thrust_g * kb);
            let rate_ms = cfg.slew_per_s * (cfg.pwm.max_ms - cfg.pwm.min_ms);
            if target.is_finite() {
                st.value = slew(st.value, bound(target, lo, hi), rate_ms * dt);
            }
        }
        st.value = bound(st.value, lo, hi);
        // Round to whole µs, then keep the rounded pulse inside the limits.
        let us = bound(
            (st.value * 1000.0).round(),
            (lo * 1000.0).ceil(),
            (hi * 1000.0).floor(),
        );
        let command = Command::RcThrottle {
            channel: cfg.rc.channel,
            pwm_us: us as u16,
        };
        (st, Some(command))
    }

    /// Configured setpoint bounds inside the 0–1 envelope.
    fn setpoint_bounds(&self) -> (f64, f64) {
        envelope(self.config.min, self.config.max, 0.0, 1.0)
    }

    /// Configured feed-forward bounds inside the 0–1 envelope.
    fn feedforward_bounds(&self) -> (f64, f64) {
        let ff = &self.config.feedforward;
        envelope(ff.min, ff.max, 0.0, 1.0)
    }

    /// Configured PWM limits inside the 0.8–2.2 ms envelope.
    fn pwm_bounds_ms(&self) -> (f64, f64) {
        let pwm = &self.config.pwm;
        envelope(pwm.min_ms, pwm.max_ms, PWM_FLOOR_MS, PWM_CEILING_MS)
    }
}

/// A usable battery gain: finite and positive.
fn valid_gain(kb: Option<f64>) -> Option<f64> {
    kb.filter(|kb| kb.is_finite() && *kb > 0.0)
}

/// `[lo, hi]` narrowed to the hard envelope `[floor, ceiling]`; a NaN bound
/// falls back to the envelope, and reversed bounds collapse onto the
/// envelope-limited `hi`, so the result is always a usable range.
fn envelope(lo: f64, hi: f64, floor: f64, ceiling: f64) -> (f64, f64) {
    let hi = bound(hi, floor, ceiling);
    let lo = bound(lo, floor, hi);
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DT: f64 = 0.05;

    /// The slew rate these tests were written around.
    fn config(mode: ThrustMode) -> ThrustConfig {
        ThrustConfig {
            mode,
            slew_per_s: 0.5,
            ..ThrustConfig::default()
        }
    }

    fn engaged(mode: ThrustMode, initial: f64) -> ThrustOutput {
        let mut out = ThrustOutput::new(&config(mode));
        out.engage(initial).unwrap();
        out
    }

    fn thrust_of(c: Option<Command>) -> f64 {
        match c {
            Some(Command::AttitudeThrust { thrust }) => f64::from(thrust),
            other => panic!("expected AttitudeThrust, got {other:?}"),
        }
    }

    fn pwm_of(c: Option<Command>) -> u16 {
        match c {
            Some(Command::RcThrottle { channel: 3, pwm_us }) => pwm_us,
            other => panic!("expected RcThrottle on channel 3, got {other:?}"),
        }
    }

    fn param_of(c: Option<Command>) -> Option<f64> {
        match c {
            None => None,
            Some(Command::HoverThrustParam { value }) => Some(f64::from(value)),
            other => panic!("expected HoverThrustParam, got {other:?}"),
        }
    }

    #[test]
    fn defaults_are_valid_and_off() {
        let c = ThrustConfig::default();
        c.validate().unwrap();
        assert_eq!(c.mode, ThrustMode::Off);
        assert_eq!(c.period_ms(), 50);
        let ff = &c.feedforward;
        assert_eq!(ff.param_name, None);
        assert_eq!(
            (ff.base, ff.dead_band, ff.min, ff.max),
            (0.5, 0.005, 0.2, 0.8)
        );
        assert_eq!(ff.min_interval_ms, 1000);
        assert_eq!((c.rc.channel, c.rc.base_thrust_g), (3, 1000.0));
    }

    #[test]
    fn validate_names_the_key() {
        let bad = |f: fn(&mut ThrustConfig), key: &str| {
            let mut c = ThrustConfig::default();
            f(&mut c);
            let err = c.validate().unwrap_err();
            assert_eq!(err.key, key, "{err}");
        };
        bad(|c| c.rate_hz = 0.0, "rate_hz");
        bad(|c| c.rate_hz = 1000.0, "rate_hz");
        bad(|c| c.min = 0.95, "min");
        bad(|c| c.max = 1.5, "max");
        bad(|c| c.slew_per_s = 0.0, "slew_per_s");
        bad(|c| c.slew_per_s = f64::NAN, "slew_per_s");
        bad(|c| c.feedforward.base = 0.9, "feedforward.base");
        bad(|c| c.feedforward.min = 0.8, "feedforward.min");
        bad(|c| c.feedforward.dead_band = -0.1, "feedforward.dead_band");
        bad(|c| c.feedforward.max_step = 0.0, "feedforward.max_step");
        bad(
            |c| c.feedforward.min_interval_ms = 10,
            "feedforward.min_interval_ms",
        );
        bad(|c| c.rc.base_thrust_g = -1.0, "rc.base_thrust_g");
        bad(|c| c.pwm.a_ms_per_g = 0.0, "pwm.a_ms_per_g");
        bad(|c| c.pwm.k_ms = f64::NAN, "pwm.k_ms");
        bad(|c| c.pwm.min_ms = 0.5, "pwm.min_ms");
        bad(|c| c.pwm.max_ms = 2.5, "pwm.max_ms");
        bad(|c| c.pwm.min_ms = 1.95, "pwm.min_ms");

        let mut c = ThrustConfig::default();
        c.feedforward.param_name = Some("MPC_THR_HOVER".into());
        c.rc.channel = 18;
        c.validate().unwrap();
    }

    #[test]
    fn config_parses_from_toml() {
        let c: ThrustConfig = toml::from_str(
            "mode = \"feedforward\"\nmax = 0.8\n\
             [feedforward]\nparam_name = \"MOT_THST_HOVER\"\nbase = 0.4\n\
             [rc]\nchannel = 4\n[pwm]\nmax_ms = 1.8\n",
        )
        .unwrap();
        assert_eq!(c.mode, ThrustMode::Feedforward);
        assert_eq!(c.max, 0.8);
        assert_eq!(c.feedforward.param_name.as_deref(), Some("MOT_THST_HOVER"));
        assert_eq!((c.feedforward.base, c.feedforward.min), (0.4, 0.2));
        assert_eq!((c.rc.channel, c.pwm.max_ms, c.pwm.min_ms), (4, 1.8, 1.1));
        c.validate().unwrap();
        for bad in [
            "mode = \"rc_override\"",
            "rate = 20.0",
            "[rc]\ntimeout_ms = 100",
            "[rc]\nchannel = 300",
        ] {
            assert!(toml::from_str::<ThrustConfig>(bad).is_err(), "{bad}");
        }
        let back = toml::to_string(&ThrustConfig::default()).unwrap();
        assert_eq!(
            toml::from_str::<ThrustConfig>(&back).unwrap(),
            ThrustConfig::default()
        );
    }

    #[test]
    fn off_never_emits() {
        let mut out = ThrustOutput::new(&config(ThrustMode::Off));
        assert_eq!(out.engage(0.5), Err(EngageError::ModeOff));
        assert!(!out.is_engaged());
        let req = OutputRequest {
            thrust: Some(0.5),
            kb: Some(1.2),
        };
        for i in 0..100 {
            assert_eq!(out.update(req, DT, i * 50), None);
        }
    }

    #[test]
    fn nothing_before_engage_or_after_release() {
        for mode in [
            ThrustMode::Setpoint,
            ThrustMode::Feedforward,
            ThrustMode::Rc,
        ] {
            let mut out = ThrustOutput::new(&config(mode));
            let req = OutputRequest {
                thrust: Some(0.5),
                kb: Some(1.2),
            };
            assert_eq!(out.update(req, DT, 0), None, "{mode:?}");
            assert!(matches!(
                out.engage(f64::NAN),
                Err(EngageError::NotFinite(v)) if v.is_nan()
            ));
            assert_eq!(out.update(req, DT, 0), None, "{mode:?}");
            out.engage(if mode == ThrustMode::Rc { 1500.0 } else { 0.5 })
                .unwrap();
            out.release();
            assert!(!out.is_engaged());
            assert_eq!(out.update(req, DT, 5000), None, "{mode:?}");
        }
    }

    #[test]
    fn setpoint_is_bounded() {
        let mut out = engaged(ThrustMode::Setpoint, 0.5);
        let mut last = 0.0;
        for _ in 0..100 {
            last = thrust_of(out.update(OutputRequest::thrust(2.0), DT, 0));
            assert!(last <= 0.9);
        }
        assert!((last - 0.9).abs() < 1e-6);
        for _ in 0..100 {
            last = thrust_of(out.update(OutputRequest::thrust(-1.0), DT, 0));
            assert!(last >= 0.0);
        }
        assert_eq!(last, 0.0);
        // A starting value outside the bounds is clamped.
        let mut out = engaged(ThrustMode::Setpoint, 0.97);
        assert!(thrust_of(out.update(OutputRequest::thrust(0.97), DT, 0)) <= 0.9);
    }

    #[test]
    fn setpoint_is_slew_limited_and_bumpless() {
        let mut out = engaged(ThrustMode::Setpoint, 0.42);
        let mut prev = 0.42;
        // Step requests, then a reversal, at irregular steps.
        for i in 0..200 {
            let dt = [0.05, 0.01, 0.2][i % 3];
            let req = if i < 100 { 0.8 } else { 0.1 };
            let t = thrust_of(out.update(OutputRequest::thrust(req), dt, 0));
            assert!(
                (t - prev).abs() <= 0.5 * dt + 1e-6,
                "step {i}: {prev} -> {t}"
            );
            prev = t;
        }
        // Re-engagement starts from the autopilot's new value.
        out.release();
        out.engage(0.3).unwrap();
        let t = thrust_of(out.update(OutputRequest::thrust(0.8), DT, 0));
        assert!((t - 0.325).abs() < 1e-6, "{t}");
    }

    #[test]
    fn setpoint_holds_and_keeps_streaming_on_bad_input() {
        let mut out = engaged(ThrustMode::Setpoint, 0.5);
        for _ in 0..20 {
            out.update(OutputRequest::thrust(0.6), DT, 0);
        }
        let held = thrust_of(out.update(OutputRequest::thrust(0.6), DT, 0));
        for req in [
            OutputRequest::thrust(f64::NAN),
            OutputRequest::thrust(f64::INFINITY),
            OutputRequest::default(),
            OutputRequest::kb(1.2),
        ] {
            assert_eq!(thrust_of(out.update(req, DT, 0)), held, "{req:?}");
        }
        for dt in [f64::NAN, -1.0, 0.0] {
            assert_eq!(
                thrust_of(out.update(OutputRequest::thrust(0.9), dt, 0)),
                held
            );
        }
    }

    #[test]
    fn feedforward_dead_band_interval_and_step() {
        let mut out = engaged(ThrustMode::Feedforward, 0.5);
        let mut t = 0;
        let mut send = |out: &mut ThrustOutput, kb: f64, advance_ms: u64| {
            t += advance_ms;
            param_of(out.update(OutputRequest::kb(kb), DT, t))
        };
        // Inside the dead band (0.5 · 1.008 = 0.504): nothing.
        assert_eq!(send(&mut out, 1.008, 50), None);
        // Outside it: written at once (no previous write to wait for).
        let v = send(&mut out, 1.02, 50).unwrap();
        assert!((v - 0.51).abs() < 1e-6, "{v}");
        // Change again within the interval: held back until 1 s has passed.
        assert_eq!(send(&mut out, 1.04, 500), None);
        assert_eq!(send(&mut out, 1.04, 499), None);
        let v = send(&mut out, 1.04, 1).unwrap();
        assert!((v - 0.52).abs() < 1e-6, "{v}");
        // A big jump in kb moves the parameter by max_step per write.
        let mut prev = v;
        for _ in 0..10 {
            let v = send(&mut out, 1.5, 1000).unwrap();
            assert!((v - prev - 0.01).abs() < 1e-6, "{prev} -> {v}");
            prev = v;
        }
        // Within the dead band of the target nothing more is written.
        let mut out = engaged(ThrustMode::Feedforward, 0.748);
        assert_eq!(send(&mut out, 1.5, 5000), None);
        // Non-finite or non-positive kb writes nothing.
        for kb in [f64::NAN, f64::INFINITY, 0.0, -1.0] {
            assert_eq!(send(&mut out, kb, 5000), None);
        }
        assert_eq!(
            param_of(out.update(OutputRequest::default(), DT, 1_000_000)),
            None
        );
    }

    #[test]
    fn feedforward_is_clamped() {
        let mut out = engaged(ThrustMode::Feedforward, 0.79);
        let v = param_of(out.update(OutputRequest::kb(3.0), DT, 0)).unwrap();
        assert!((v - 0.8).abs() < 1e-6 && v <= 0.8, "{v}");
        assert_eq!(param_of(out.update(OutputRequest::kb(3.0), DT, 5000)), None);
        let mut out = engaged(ThrustMode::Feedforward, 0.21);
        let v = param_of(out.update(OutputRequest::kb(0.1), DT, 0)).unwrap();
        assert!((v - 0.2).abs() < 1e-6 && v >= 0.2, "{v}");
        // An autopilot value outside the bounds is clamped at engagement.
        let mut out = engaged(ThrustMode::Feedforward, 0.9);
        let v = param_of(out.update(OutputRequest::kb(1.0), DT, 0)).unwrap();
        assert!((v - 0.79).abs() < 1e-6, "{v}");
    }

    #[test]
    fn feedforward_survives_a_clock_going_backwards() {
        let mut out = engaged(ThrustMode::Feedforward, 0.5);
        assert!(param_of(out.update(OutputRequest::kb(1.1), DT, 10_000)).is_some());
        assert_eq!(param_of(out.update(OutputRequest::kb(1.1), DT, 20)), None);
        assert_eq!(param_of(out.update(OutputRequest::kb(1.1), DT, 1019)), None);
        assert!(param_of(out.update(OutputRequest::kb(1.1), DT, 1020)).is_some());
    }

    #[test]
    fn pwm_map_matches_the_bench() {
        let map = PwmMap::default();
        map.validate().unwrap();
        let ms = map.pwm_ms(1000.0);
        assert!((ms - 1.5754).abs() < 1e-4, "{ms}");
        assert!((map.thrust_g(ms) - 1000.0).abs() < 1e-9);
        for t in [300.0, 800.0, 1700.0] {
            assert!((map.thrust_g(map.pwm_ms(t)) - t).abs() < 1e-9);
        }
        assert_eq!(map.pwm_ms(5000.0), 1.9);
        assert_eq!(map.pwm_ms(-500.0), 1.1);
        assert_eq!(map.pwm_ms(f64::INFINITY), 1.9);
        assert_eq!(map.pwm_ms(f64::NEG_INFINITY), 1.1);
        assert!(map.pwm_ms(f64::NAN).is_nan());
        assert!((map.thrust_g(2.5) - map.thrust_g(1.9)).abs() < 1e-9);
        assert!(map.thrust_g(f64::NAN).is_nan());
    }

    #[test]
    fn rc_maps_base_thrust_times_kb() {
        let mut out = engaged(ThrustMode::Rc, 1575.0);
        assert_eq!(pwm_of(out.update(OutputRequest::kb(1.0), DT, 0)), 1575);
        // kb = 1.25 → 1250 g → 1.6762 ms, reached by slewing at 0.4 ms/s.
        let mut prev = 1575;
        for _ in 0..20 {
            let us = pwm_of(out.update(OutputRequest::kb(1.25), DT, 0));
            assert!(us.abs_diff(prev) <= 21, "{prev} -> {us}"); // 20 µs + rounding
            prev = us;
        }
        assert_eq!(prev, 1676);
    }

    #[test]
    fn rc_respects_pwm_limits() {
        let mut out = engaged(ThrustMode::Rc, 1850.0);
        let mut us = 0;
        for _ in 0..100 {
            us = pwm_of(out.update(OutputRequest::kb(3.0), DT, 0));
            assert!(us <= 1900);
        }
        assert_eq!(us, 1900);
        // An out-of-range starting pulse is clamped.
        let mut out = engaged(ThrustMode::Rc, 2100.0);
        assert_eq!(pwm_of(out.update(OutputRequest::default(), DT, 0)), 1900);
        let mut out = engaged(ThrustMode::Rc, 900.0);
        assert_eq!(pwm_of(out.update(OutputRequest::kb(f64::NAN), DT, 0)), 1100);
    }

    #[test]
    fn invalid_config_keeps_the_hard_envelope() {
        let mut cfg = config(ThrustMode::Rc);
        cfg.pwm.min_ms = f64::NAN;
        cfg.pwm.max_ms = 9.0;
        cfg.slew_per_s = f64::INFINITY;
        let mut out = ThrustOutput::new(&cfg);
        out.engage(5000.0).unwrap();
        assert_eq!(pwm_of(out.update(OutputRequest::kb(1e9), DT, 0)), 2200);
        let mut cfg = config(ThrustMode::Setpoint);
        cfg.min = 2.0;
        cfg.max = -1.0;
        let mut out = ThrustOutput::new(&cfg);
        out.engage(0.5).unwrap();
        let t = thrust_of(out.update(OutputRequest::thrust(0.5), DT, 0));
        assert!((0.0..=1.0).contains(&t));
    }

    fn any_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(0.0),
            -5.0f64..5.0,
        ]
    }

    proptest! {
        #[test]
        fn commands_stay_within_bounds_and_slew(
            mode in prop_oneof![
                Just(ThrustMode::Setpoint),
                Just(ThrustMode::Feedforward),
                Just(ThrustMode::Rc),
            ],
            initial in prop_oneof![Just(f64::NAN), -10.0f64..3000.0],
            steps in prop::collection::vec(
                (
                    prop::option::of(any_f64()),
                    prop::option::of(any_f64()),
                    prop_oneof![Just(f64::NAN), Just(-1.0), Just(1e300), 0.0f64..0.5],
                    0u64..3000,
                ),
                0..200,
            ),
        ) {
            let cfg = config(mode);
            let mut out = ThrustOutput::new(&cfg);
            if out.engage(initial).is_err() {
                prop_assert!(initial.is_nan());
            }
            let mut now = 0u64;
            let mut prev: Option<(f64, u64)> = None;
            for (thrust, kb, dt, advance) in steps {
                now += advance;
                let req = OutputRequest { thrust, kb };
                let Some(cmd) = out.update(req, dt, now) else { continue };
                let allowed = cfg.slew_per_s * elapsed(dt);
                match cmd {
                    Command::AttitudeThrust { thrust } => {
                        let t = f64::from(thrust);
                        prop_assert!((cfg.min..=cfg.max).contains(&t), "{t}");
                        if let Some((p, _)) = prev {
                            prop_assert!((t - p).abs() <= allowed + 1e-6);
                        }
                        prev = Some((t, now));
                    }
                    Command::HoverThrustParam { value } => {
                        let ff = &cfg.feedforward;
                        let v = f64::from(value);
                        prop_assert!((ff.min..=ff.max).contains(&v), "{v}");
                        if let Some((p, at)) = prev {
                            prop_assert!((v - p).abs() <= ff.max_step + 1e-6);
                            prop_assert!(now - at >= ff.min_interval_ms);
                        }
                        prev = Some((v, now));
                    }
                    Command::RcThrottle { channel, pwm_us } => {
                        prop_assert_eq!(channel, cfg.rc.channel);
                        prop_assert!((1100..=1900).contains(&pwm_us), "{pwm_us}");
                        let us = f64::from(pwm_us);
                        if let Some((p, _)) = prev {
                            let allowed_us = allowed * 800.0 + 1.0;
                            prop_assert!((us - p).abs() <= allowed_us, "{p} -> {us}");
                        }
                        prev = Some((us, now));
                    }
                }
            }
        }
    }
}
