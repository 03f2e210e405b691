//! The altitude loop of eq. 15: PID plus constant feed-forward, scaled by the
//! battery gain kb as the paper proposes.
//!
//! ```text
//! KbApplication::Output:       u = (kp·e + kI·∫e + kD·de/dt + kff) · kb
//! KbApplication::Feedforward:  u =  kp·e + kI·∫e + kD·de/dt + kff · kb
//! ```
//!
//! with `e = setpoint − altitude` and `u` a thrust fraction in `[0, 1]`.
//! Three standard refinements keep it flyable: the derivative acts on the
//! measured climb rate (through a first-order low-pass) instead of on `e`, so
//! a set-point step causes no kick; the integrator is stored in output units
//! and bounded by `integral_limit`, and does not integrate further into
//! saturation (conditional integration); and [`AltitudeController::reset`]
//! back-computes the integrator so engagement is bumpless.

use serde::{Deserialize, Serialize};

use super::cascade::{CascadeConfig, CascadeController};
use super::compensator::KbApplication;
use super::limit::{bound, elapsed};
use crate::validate::{FieldError, check_interval, check_positive, check_range};

/// `altitude.law`: which loop set-point mode flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AltitudeLaw {
    /// The cascaded loop ([`super::cascade`]): a shaped path, position and
    /// climb-rate loops, thrust through kb. The default: it flies steps as
    /// an autopilot's own loop does and keeps them alike over a discharge.
    #[default]
    Cascade,
    /// The paper's eq. 15: one PID on the altitude error plus a constant
    /// feed-forward, its output scaled by kb.
    Eq15,
}

/// `[altitude]`: which loop, its gains and limits. All outputs are thrust
/// fractions (0 = motors idle, 1 = full throttle). `kp`…`integral_limit`
/// are eq. 15's; `[altitude.cascade]` the cascaded loop's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AltitudeConfig {
    /// The loop: `cascade` (default) or `eq15`.
    pub law: AltitudeLaw,
    /// Proportional gain, thrust fraction per metre of error. Default `0.5` (tuned in the simulator's hover flight: gusts of 1 m/s RMS held within 0.35 m).
    pub kp: f64,
    /// Integral gain, thrust fraction per metre·second. Default `0.1`.
    pub ki: f64,
    /// Derivative gain, thrust fraction per m/s of climb rate. Default `0.4`.
    pub kd: f64,
    /// Feed-forward: the hover thrust fraction on a full pack. Default `0.5`.
    pub kff: f64,
    /// Bound on the integral term kI·∫e, in output units. Default `0.2`,
    /// enough to absorb a 20 % sag on its own if kb were wrong (0.5 · 0.25).
    pub integral_limit: f64,
    /// Cut-off of the first-order low-pass on the measured climb rate, in Hz.
    /// Default `5.0`: well above the loop's ~0.25 Hz bandwidth, well below
    /// the sample noise of a barometer differentiated at 20–50 Hz.
    pub derivative_filter_hz: f64,
    /// Lowest output. Default `0.0`.
    pub output_min: f64,
    /// Highest output. Default `1.0`.
    pub output_max: f64,
    /// The cascaded loop's gains and path limits.
    pub cascade: CascadeConfig,
}

impl Default for AltitudeConfig {
    fn default() -> Self {
        Self {
            kp: 0.5,
            ki: 0.1,
            kd: 0.4,
            kff: 0.5,
            integral_limit: 0.2,
            derivative_filter_hz: 5.0,
            output_min: 0.0,
            output_max: 1.0,
            law: AltitudeLaw::default(),
            cascade: CascadeConfig::default(),
        }
    }
}

impl AltitudeConfig {
    /// Checks gains and limits; keys are relative to the section.
    pub fn validate(&self) -> Result<(), FieldError> {
        check_range("kp", self.kp, 0.0, f64::MAX)?;
        check_range("ki", self.ki, 0.0, f64::MAX)?;
        check_range("kd", self.kd, 0.0, f64::MAX)?;
        check_range("kff", self.kff, 0.0, 1.0)?;
        check_range("integral_limit", self.integral_limit, 0.0, 1.0)?;
        check_positive("derivative_filter_hz", self.derivative_filter_hz)?;
        check_interval(
            ("output_min", self.output_min),
            ("output_max", self.output_max),
            0.0,
            1.0,
        )?;
        self.cascade.validate().map_err(|e| e.within("cascade"))
    }
}

/// The loop `altitude.law` selects, behind one interface.
#[derive(Debug, Clone, PartialEq)]
pub enum AltitudeLoop {
    Eq15(AltitudeController),
    Cascade(CascadeController),
}

impl AltitudeLoop {
    pub fn new(config: &AltitudeConfig, apply: KbApplication) -> Self {
        match config.law {
            AltitudeLaw::Eq15 => Self::Eq15(AltitudeController::new(config, apply)),
            AltitudeLaw::Cascade => Self::Cascade(CascadeController::new(
                &config.cascade,
                apply,
                config.output_min,
                config.output_max,
                config.derivative_filter_hz,
            )),
        }
    }

    /// Advances the loop; see [`AltitudeController::update_with_climb`]
    /// and [`CascadeController::update`].
    /// `setpoint_age_s`: how long ago the set-point was given, if known.
    pub fn update(
        &mut self,
        setpoint_m: f64,
        setpoint_age_s: Option<f64>,
        altitude_m: f64,
        climb_mps: Option<f64>,
        dt_s: f64,
        kb: f64,
    ) -> f64 {
        match self {
            Self::Eq15(c) => c.update_with_climb(setpoint_m, altitude_m, climb_mps, dt_s, kb),
            Self::Cascade(c) => {
                c.update_since(setpoint_m, setpoint_age_s, altitude_m, climb_mps, dt_s, kb)
            }
        }
    }

    /// Bumpless engagement from the thrust the autopilot flies with.
    pub fn reset(&mut self, initial_output: f64) {
        match self {
            Self::Eq15(c) => c.reset(initial_output),
            Self::Cascade(c) => c.reset(initial_output),
        }
    }

    pub fn output(&self) -> f64 {
        match self {
            Self::Eq15(c) => c.output(),
            Self::Cascade(c) => c.output(),
        }
    }
}

/// The eq. 15 altitude controller's state.
///
/// Before the first update [`output`](Self::output) is `kff` clamped to the
/// output limits (the uncompensated hover guess); engage it with
/// [`reset`](Self::reset) to start from the autopilot's own thrust instead.
#[derive(Debug, Clone, PartialEq)]
pub struct AltitudeController {
    config: AltitudeConfig,
    apply: KbApplication,
    /// kI·∫e in output units (before kb).
    integral: f64,
    /// The climb rate feeding the D term (the autopilot's, when given).
    climb: ClimbDerivative,
    output: f64,
    /// Output the next valid update must reproduce (set by `reset`).
    pending_reset: Option<f64>,
}

impl AltitudeController {
    /// A controller with zero integrator and no climb-rate history. The
    /// config should have passed [`AltitudeConfig::validate`]; an invalid one
    /// still never makes this panic.
    pub fn new(config: &AltitudeConfig, apply: KbApplication) -> Self {
        Self {
            config: *config,
            apply,
            integral: 0.0,
            climb: ClimbDerivative::default(),
            output: bound(config.kff, config.output_min, config.output_max),
            pending_reset: None,
        }
    }

    /// Advances the loop by `dt_s` and returns the thrust fraction, within
    /// `[output_min, output_max]`.
    ///
    /// A non-finite set-point, altitude or kb, or a kb ≤ 0 (which would turn
    /// the loop's sign around), holds the last output; only the time since the
    /// last altitude sample advances, so the climb rate after the gap is the
    /// true average rate.
    /// A non-finite or non-positive `dt_s` means no time passed: the output
    /// follows the current error through the P term, but the integrator and
    /// the climb-rate filter do not advance.
    pub fn update(&mut self, setpoint_m: f64, altitude_m: f64, dt_s: f64, kb: f64) -> f64 {
        self.update_with_climb(setpoint_m, altitude_m, None, dt_s, kb)
    }

    /// As [`update`](Self::update), with the autopilot's own climb-rate
    /// estimate when it has one (its EKF fuses the accelerometers, so it is
    /// far cleaner than a differentiated barometer). A missing or
    /// non-finite rate falls back to the filtered derivative.
    pub fn update_with_climb(
        &mut self,
        setpoint_m: f64,
        altitude_m: f64,
        climb_mps: Option<f64>,
        dt_s: f64,
        kb: f64,
    ) -> f64 {
        let dt = elapsed(dt_s);
        if !(setpoint_m.is_finite() && altitude_m.is_finite() && kb.is_finite() && kb > 0.0) {
            self.climb = self.climb.waited(dt);
            return self.output;
        }
        let cfg = self.config;
        let mut climb = self
            .climb
            .advanced(altitude_m, dt, cfg.derivative_filter_hz);
        if let Some(rate) = climb_mps.filter(|r| r.is_finite()) {
            climb.rate = rate;
        }
        let climb_rate = climb.rate;
        let e = setpoint_m - altitude_m;
        let p = cfg.kp * e;
        let d = -cfg.kd * climb_rate;
        let limit = cfg.integral_limit;
        let integral = match self.pending_reset {
            Some(u0) => {
                let u0 = bound(u0, cfg.output_min, cfg.output_max);
                let i = match self.apply {
                    KbApplication::Output => u0 / kb - p - d - cfg.kff,
                    KbApplication::Feedforward => u0 - p - d - cfg.kff * kb,
                };
                bound(i, -limit, limit)
            }
            None if dt > 0.0 => {
                let candidate = bound(self.integral + cfg.ki * e * dt, -limit, limit);
                let u = self.combine(p, candidate, d, kb);
                let winding_up = (u > cfg.output_max && candidate > self.integral)
                    || (u < cfg.output_min && candidate < self.integral);
                if winding_up { self.integral } else { candidate }
            }
            None => self.integral,
        };

        let u = self.combine(p, integral, d, kb);
        if !(u.is_finite() && integral.is_finite() && climb_rate.is_finite()) {
            // Only reachable through overflow on absurd inputs: hold.
            self.climb = self.climb.waited(dt);
            return self.output;
        }
        self.climb = climb;
        self.integral = integral;
        self.pending_reset = None;
        self.output = bound(u, cfg.output_min, cfg.output_max);
        self.output
    }

    /// Prepares bumpless engagement from `initial_output` (the thrust the
    /// autopilot is flying with): clears the climb-rate history, and the next
    /// valid update back-computes the integrator so that it returns exactly
    /// `initial_output` (clamped to the output limits) for the error and kb
    /// it sees. The error is not known until then, which is why the
    /// back-computation waits. If `integral_limit` is too small to reach it
    /// the first output is as close as the limit allows; the output slew in
    /// [`ThrustOutput`](super::ThrustOutput) covers the rest. A non-finite
    /// `initial_output` clears the state without a back-computation (the
    /// integrator starts from zero).
    pub fn reset(&mut self, initial_output: f64) {
        let cfg = self.config;
        self.integral = 0.0;
        self.climb = ClimbDerivative::default();
        if initial_output.is_finite() {
            self.output = bound(initial_output, cfg.output_min, cfg.output_max);
            self.pending_reset = Some(initial_output);
        } else {
            self.pending_reset = None;
        }
    }

    /// The last output.
    pub fn output(&self) -> f64 {
        self.output
    }

    /// The integral term kI·∫e in output units (before kb), for telemetry.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// The low-passed climb rate in m/s that feeds the D term.
    pub fn climb_rate(&self) -> f64 {
        self.climb.rate
    }

    fn combine(&self, p: f64, i: f64, d: f64, kb: f64) -> f64 {
        match self.apply {
            KbApplication::Output => (p + i + d + self.config.kff) * kb,
            KbApplication::Feedforward => p + i + d + self.config.kff * kb,
        }
    }
}

/// The altitude's derivative through a first-order low-pass, for a loop
/// without the autopilot's climb rate. The time since the last altitude
/// counts the updates whose inputs were rejected too, so the rate after a
/// gap is the true average rate, not inflated.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct ClimbDerivative {
    /// The low-passed climb rate, m/s.
    pub(crate) rate: f64,
    /// The last altitude taken, m.
    prev: Option<f64>,
    /// Seconds since it was.
    since_s: f64,
}

impl ClimbDerivative {
    /// The state after `dt` seconds without an altitude.
    pub(crate) fn waited(self, dt: f64) -> Self {
        Self {
            since_s: add_time(self.since_s, dt),
            ..self
        }
    }

    /// The state after `dt` seconds and the altitude `altitude_m`, through
    /// a low-pass at `cutoff_hz`. With no time since the last altitude the
    /// last one (and its time) is kept.
    pub(crate) fn advanced(self, altitude_m: f64, dt: f64, cutoff_hz: f64) -> Self {
        let since = add_time(self.since_s, dt);
        match self.prev {
            None => Self {
                prev: Some(altitude_m),
                since_s: 0.0,
                ..self
            },
            Some(prev) if since > 0.0 => {
                let raw = (altitude_m - prev) / since;
                let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz);
                let alpha = since / (tau + since);
                Self {
                    rate: self.rate + alpha * (raw - self.rate),
                    prev: Some(altitude_m),
                    since_s: 0.0,
                }
            }
            Some(_) => Self {
                since_s: since,
                ..self
            },
        }
    }
}

/// `a + b` seconds, saturating at `f64::MAX` so a run of huge steps cannot
/// reach infinity and wedge the climb-rate filter.
fn add_time(a: f64, b: f64) -> f64 {
    (a + b).min(f64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const G: f64 = 9.81;
    const DT: f64 = 0.02;

    /// The soft gains these tests were written around (the defaults are
    /// tuned for the simulated hexarotor and may change).
    fn config() -> AltitudeConfig {
        AltitudeConfig {
            kp: 0.12,
            ki: 0.03,
            kd: 0.08,
            ..AltitudeConfig::default()
        }
    }

    /// Vertical dynamics of a multirotor: a first-order actuator (eq. 12
    /// without the delay, Tp = 50 ms) driving a point mass. Full throttle on
    /// a full pack gives 2 g, so the default kff = 0.5 hovers; an emptier
    /// pack multiplies the thrust by `battery_factor`.
    #[derive(Debug, Clone)]
    struct Vehicle {
        z: f64,
        v: f64,
        thrust: f64,
        battery_factor: f64,
        on_ground: bool,
    }

    impl Vehicle {
        const TP: f64 = 0.05;
        const THRUST_PER_U: f64 = 2.0 * G;

        /// In hover at `z` with the actuator settled on `u`.
        fn hovering(z: f64, u: f64, battery_factor: f64) -> Self {
            Self {
                z,
                v: 0.0,
                thrust: u,
                battery_factor,
                on_ground: false,
            }
        }

        fn step(&mut self, u: f64, dt: f64) {
            self.thrust += (u - self.thrust) * (1.0 - (-dt / Self::TP).exp());
            let a = self.thrust * Self::THRUST_PER_U * self.battery_factor - G;
            self.v += a * dt;
            self.z += self.v * dt;
            if self.on_ground && self.z < 0.0 {
                self.z = 0.0;
                self.v = 0.0;
            }
        }
    }

    /// Flies `seconds` at set-point `sp` with a constant `kb`; returns the
    /// altitude and command traces.
    fn fly(
        ctl: &mut AltitudeController,
        veh: &mut Vehicle,
        sp: f64,
        kb: f64,
        seconds: f64,
    ) -> (Vec<f64>, Vec<f64>) {
        let steps = (seconds / DT).round() as usize;
        let (mut zs, mut us) = (Vec::with_capacity(steps), Vec::with_capacity(steps));
        for _ in 0..steps {
            let u = ctl.update(sp, veh.z, DT, kb);
            veh.step(u, DT);
            zs.push(veh.z);
            us.push(u);
        }
        (zs, us)
    }

    #[test]
    fn defaults_are_valid() {
        config().validate().unwrap();
    }

    #[test]
    fn validate_rejects_nonsense() {
        let bad = |f: fn(&mut AltitudeConfig), key: &str| {
            let mut c = config();
            f(&mut c);
            let err = c.validate().unwrap_err();
            assert_eq!(err.key, key, "{err}");
        };
        bad(|c| c.kp = -0.1, "kp");
        bad(|c| c.ki = f64::NAN, "ki");
        bad(|c| c.kd = f64::INFINITY, "kd");
        bad(|c| c.kff = 1.2, "kff");
        bad(|c| c.integral_limit = -0.1, "integral_limit");
        bad(|c| c.derivative_filter_hz = 0.0, "derivative_filter_hz");
        bad(|c| c.output_min = -0.1, "output_min");
        bad(|c| c.output_max = 1.1, "output_max");
        bad(|c| c.output_min = 1.0, "output_min");
        bad(
            |c| {
                c.output_min = 0.5;
                c.output_max = 0.5;
            },
            "output_min",
        );
    }

    #[test]
    fn config_parses_from_toml() {
        let c: AltitudeConfig = toml::from_str("kp = 0.2\noutput_max = 0.8").unwrap();
        assert_eq!((c.kp, c.output_max), (0.2, 0.8));
        assert_eq!(c.ki, AltitudeConfig::default().ki);
        assert!(toml::from_str::<AltitudeConfig>("k_p = 0.2").is_err());
    }

    #[test]
    fn zero_error_gives_kff_times_kb() {
        for apply in [KbApplication::Output, KbApplication::Feedforward] {
            let mut ctl = AltitudeController::new(&config(), apply);
            for _ in 0..100 {
                let u = ctl.update(10.0, 10.0, DT, 1.25);
                assert!((u - 0.625).abs() < 1e-12, "{apply:?}: {u}");
            }
        }
    }

    #[test]
    fn converges_to_the_setpoint() {
        for apply in [KbApplication::Output, KbApplication::Feedforward] {
            let mut ctl = AltitudeController::new(&config(), apply);
            let mut veh = Vehicle::hovering(0.0, 0.5, 1.0);
            let (zs, _) = fly(&mut ctl, &mut veh, 3.0, 1.0, 40.0);
            let last = zs.last().copied().unwrap();
            assert!((last - 3.0).abs() < 0.01, "{apply:?}: {last}");
            assert!(veh.v.abs() < 0.01);
        }
    }

    #[test]
    fn integrator_removes_an_uncompensated_sag() {
        // Empty pack, no compensation: the integrator must find the missing
        // 0.125 of thrust on its own (within its 0.2 limit).
        let mut ctl = AltitudeController::new(&config(), KbApplication::Output);
        let mut veh = Vehicle::hovering(5.0, 0.5, 0.8);
        let (zs, _) = fly(&mut ctl, &mut veh, 5.0, 1.0, 120.0);
        assert!((zs.last().unwrap() - 5.0).abs() < 0.01);
        assert!((ctl.integral() - 0.125).abs() < 1e-3, "{}", ctl.integral());
    }

    /// The paper's point: with the plant's thrust 20 % down and kb = 1/0.8,
    /// the closed loop behaves exactly as on a full pack.
    #[test]
    fn compensated_empty_pack_matches_full_pack() {
        let run = |battery_factor: f64, kb: f64| {
            let mut ctl = AltitudeController::new(&config(), KbApplication::Output);
            let mut veh = Vehicle::hovering(0.0, 0.5 * kb, battery_factor);
            let (mut zs, mut us) = fly(&mut ctl, &mut veh, 0.0, kb, 2.0);
            let (z2, u2) = fly(&mut ctl, &mut veh, 2.0, kb, 30.0);
            zs.extend(z2);
            us.extend(u2);
            (zs, us)
        };
        let (z_full, u_full) = run(1.0, 1.0);
        let (z_empty, u_empty) = run(0.8, 1.0 / 0.8);
        let (z_uncomp, _) = run(0.8, 1.0);

        // No saturation anywhere, or the comparison would prove nothing.
        let cfg = config();
        for u in u_full.iter().chain(&u_empty) {
            assert!(*u > cfg.output_min && *u < cfg.output_max, "{u}");
        }
        let max_diff = z_full
            .iter()
            .zip(&z_empty)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(max_diff < 1e-9, "compensated differs by {max_diff} m");
        // The step did happen, and without compensation it looks different.
        assert!((z_full.last().unwrap() - 2.0).abs() < 0.02);
        let uncomp_diff = z_full
            .iter()
            .zip(&z_uncomp)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            uncomp_diff > 0.3,
            "uncompensated differs by only {uncomp_diff} m"
        );
    }

    #[test]
    fn feedforward_compensation_holds_hover_without_the_integrator() {
        // The block-diagram variant: kb on kff alone restores hover exactly.
        let mut ctl = AltitudeController::new(&config(), KbApplication::Feedforward);
        let mut veh = Vehicle::hovering(5.0, 0.625, 0.8);
        let (zs, _) = fly(&mut ctl, &mut veh, 5.0, 1.25, 20.0);
        assert!(zs.iter().all(|z| (z - 5.0).abs() < 1e-9));
        assert!(ctl.integral().abs() < 1e-9);
    }

    #[test]
    fn no_windup_after_long_saturation() {
        // output_max = 0.7 saturates on a 2 m step (0.5 + 0.12 · 2 > 0.7).
        let cfg = AltitudeConfig {
            output_max: 0.7,
            ..config()
        };
        // Tied down on the ground for `hold_s`, asked to climb (saturated
        // throughout), then released; returns the overshoot above 2 m.
        let overshoot = |hold_s: f64, wound_integral: Option<f64>| {
            let mut ctl = AltitudeController::new(&cfg, KbApplication::Output);
            for _ in 0..(hold_s / DT).round() as usize {
                assert_eq!(ctl.update(2.0, 0.0, DT, 1.0), 0.7);
            }
            assert!(
                ctl.integral().abs() < 1e-9,
                "wound up to {}",
                ctl.integral()
            );
            if let Some(i) = wound_integral {
                ctl.integral = i;
            }
            let mut veh = Vehicle {
                on_ground: true,
                ..Vehicle::hovering(0.0, 0.7, 1.0)
            };
            let (zs, _) = fly(&mut ctl, &mut veh, 2.0, 1.0, 60.0);
            assert!((zs.last().unwrap() - 2.0).abs() < 0.01);
            zs.iter().fold(f64::MIN, |m, z| m.max(*z)) - 2.0
        };
        let fresh = overshoot(0.0, None);
        let held = overshoot(60.0, None);
        // A minute of saturation adds nothing to the loop's own overshoot.
        assert!(
            held <= fresh + 1e-6,
            "overshoot {held} m vs {fresh} m fresh"
        );
        assert!(held < 0.7, "overshoot {held} m");
        // Plain integration would have reached the 0.2 limit within 4 s of
        // the hold (ki · e = 0.06/s); that state overshoots clearly more,
        // so the comparison above has teeth.
        let wound = overshoot(0.0, Some(cfg.integral_limit));
        assert!(wound > held + 0.3, "wound {wound} m vs {held} m");
    }

    #[test]
    fn integral_limit_bounds_the_integrator() {
        // Unsaturated but stuck: the integral clamp is what stops it.
        let mut ctl = AltitudeController::new(&config(), KbApplication::Output);
        for _ in 0..10_000 {
            let u = ctl.update(1.0, 0.0, DT, 1.0);
            assert!(u <= 1.0);
        }
        assert!((ctl.integral() - 0.2).abs() < 1e-12);
        for _ in 0..10_000 {
            ctl.update(-1.0, 0.0, DT, 1.0);
        }
        assert!((ctl.integral() + 0.2).abs() < 1e-12);
    }

    #[test]
    fn setpoint_step_causes_no_derivative_kick() {
        let cfg = config();
        let mut ctl = AltitudeController::new(&cfg, KbApplication::Output);
        for _ in 0..100 {
            ctl.update(5.0, 5.0, DT, 1.2);
        }
        let before = ctl.output();
        let after = ctl.update(6.0, 5.0, DT, 1.2);
        // Only P and one step of I respond; a derivative on e would add
        // kd · 1 m / 0.02 s = 4 (saturating the output).
        let expected = (cfg.kp * 1.0 + cfg.ki * 1.0 * DT) * 1.2;
        assert!(
            (after - before - expected).abs() < 1e-12,
            "{before} -> {after}"
        );
    }

    #[test]
    fn derivative_damps_a_measured_climb() {
        let mut ctl = AltitudeController::new(&config(), KbApplication::Output);
        let mut z = 0.0;
        for _ in 0..200 {
            z += 1.0 * DT; // climbing at 1 m/s
            ctl.update(z, z, DT, 1.0);
        }
        assert!((ctl.climb_rate() - 1.0).abs() < 1e-6);
        assert!((ctl.output() - (0.5 - 0.08)).abs() < 1e-6);
    }

    #[test]
    fn non_finite_inputs_hold_the_last_output() {
        let mut ctl = AltitudeController::new(&config(), KbApplication::Output);
        for _ in 0..50 {
            ctl.update(3.0, 2.0, DT, 1.1);
        }
        let held = ctl.output();
        let integral = ctl.integral();
        let nan = f64::NAN;
        let inf = f64::INFINITY;
        for (sp, alt, kb) in [
            (nan, 2.0, 1.1),
            (3.0, nan, 1.1),
            (3.0, 2.0, nan),
            (inf, 2.0, 1.1),
            (3.0, -inf, 1.1),
            (3.0, 2.0, inf),
            (3.0, 2.0, 0.0),
            (3.0, 2.0, -1.0),
            (1e308, -1e308, 1.1),
        ] {
            assert_eq!(ctl.update(sp, alt, DT, kb), held, "({sp}, {alt}, {kb})");
            assert_eq!(ctl.integral(), integral);
        }
    }

    #[test]
    fn gap_in_altitude_does_not_inflate_the_climb_rate() {
        let mut ctl = AltitudeController::new(&config(), KbApplication::Output);
        let mut z = 0.0;
        for _ in 0..200 {
            z += 0.5 * DT;
            ctl.update(z, z, DT, 1.0);
        }
        // Half a second of invalid readings while still climbing at 0.5 m/s.
        for _ in 0..25 {
            z += 0.5 * DT;
            ctl.update(z, f64::NAN, DT, 1.0);
        }
        z += 0.5 * DT;
        ctl.update(z, z, DT, 1.0);
        assert!(
            (ctl.climb_rate() - 0.5).abs() < 1e-6,
            "{}",
            ctl.climb_rate()
        );
    }

    #[test]
    fn bad_dt_advances_nothing() {
        let mut ctl = AltitudeController::new(&config(), KbApplication::Output);
        ctl.update(3.0, 2.0, DT, 1.0);
        let integral = ctl.integral();
        for dt in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let u = ctl.update(3.0, 2.0, dt, 1.0);
            assert_eq!(ctl.integral(), integral, "dt = {dt}");
            assert!((u - (0.12 + integral + 0.5)).abs() < 1e-12);
        }
        // A huge finite step is bounded like any other.
        let u = ctl.update(3.0, 2.0, 1e300, 1.0);
        assert!((0.0..=1.0).contains(&u));
        assert!(ctl.integral() <= 0.2);
    }

    #[test]
    fn endless_gap_does_not_wedge_the_loop() {
        let mut ctl = AltitudeController::new(&config(), KbApplication::Output);
        ctl.update(1.0, 1.0, DT, 1.0);
        for _ in 0..10 {
            ctl.update(1.0, f64::NAN, f64::MAX, 1.0);
        }
        let u = ctl.update(2.0, 1.0, f64::MAX, 1.0);
        assert!(u > 0.5, "{u}");
        assert!(ctl.climb_rate().is_finite());
    }

    #[test]
    fn reset_is_bumpless() {
        for apply in [KbApplication::Output, KbApplication::Feedforward] {
            let mut ctl = AltitudeController::new(&config(), apply);
            for _ in 0..100 {
                ctl.update(10.0, 0.0, DT, 1.0);
            }
            ctl.reset(0.58);
            assert_eq!(ctl.output(), 0.58);
            // NaN before the first valid sample does not consume the reset.
            assert_eq!(ctl.update(f64::NAN, 4.6, DT, 1.3), 0.58);
            let first = ctl.update(5.0, 4.6, DT, 1.3);
            assert!((first - 0.58).abs() < 1e-12, "{apply:?}: {first}");
            let second = ctl.update(5.0, 4.6, DT, 1.3);
            assert!(
                (second - first).abs() < 0.01,
                "{apply:?}: {first} -> {second}"
            );
        }
    }

    #[test]
    fn reset_out_of_reach_gets_as_close_as_the_limit_allows() {
        let mut ctl = AltitudeController::new(&config(), KbApplication::Output);
        ctl.reset(0.95);
        let u = ctl.update(0.0, 0.0, DT, 1.0);
        assert!((u - 0.7).abs() < 1e-12, "{u}"); // kff + integral_limit
        ctl.reset(f64::NAN);
        assert_eq!(ctl.integral(), 0.0);
    }

    proptest! {
        #[test]
        fn output_always_within_limits(
            steps in prop::collection::vec(
                (
                    prop_oneof![Just(f64::NAN), Just(f64::INFINITY), -1e6f64..1e6],
                    prop_oneof![Just(f64::NAN), Just(f64::NEG_INFINITY), -1e6f64..1e6],
                    prop_oneof![Just(f64::NAN), Just(-1.0), Just(1e300), 0.0f64..1.0],
                    prop_oneof![Just(f64::NAN), Just(0.0), -2.0f64..3.0],
                    prop::option::of(prop_oneof![Just(f64::NAN), -1.0f64..2.0]),
                ),
                0..200,
            ),
            feedforward in any::<bool>(),
        ) {
            let cfg = AltitudeConfig { output_min: 0.1, output_max: 0.9, ..config() };
            let apply = if feedforward { KbApplication::Feedforward } else { KbApplication::Output };
            let mut ctl = AltitudeController::new(&cfg, apply);
            for (sp, alt, dt, kb, reset) in steps {
                if let Some(u0) = reset {
                    ctl.reset(u0);
                }
                let u = ctl.update(sp, alt, dt, kb);
                prop_assert!(u.is_finite());
                prop_assert!((0.1..=0.9).contains(&u), "{u}");
                prop_assert!(ctl.integral().abs() <= cfg.integral_limit);
            }
        }
    }
}
