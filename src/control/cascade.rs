//! socpilot's cascaded altitude loop for set-point mode: the structure of
//! ArduCopter's vertical position controller (a jerk-limited path, a
//! square-root P on position, a PI on climb rate), closed on thrust by
//! inverting the vehicle's vertical dynamics through kb:
//!
//! ```text
//! KbApplication::Output:       u = kb · h0 · (1 + a / g)
//! KbApplication::Feedforward:  u = h0 · (kb + a / g)
//! ```
//!
//! with `a` the vertical acceleration the velocity loop asks for and `h0`
//! the hover thrust at kb = 1, taken from the autopilot's own thrust at
//! engagement. An autopilot's own loop compensates a sagging pack, if at
//! all, in its integrator or through a voltage estimate; here kb scales the
//! whole thrust, so the loop gain from `a` to the vehicle's acceleration
//! stays what it was on a full pack, and every step of a discharge is flown
//! alike. The path's climb and descent limits are symmetric by default, so
//! a step up and a step down are flown alike too.
//!
//! The climb rate is the autopilot's estimate when its telemetry carries
//! one, otherwise the low-passed derivative of the altitude.

use serde::{Deserialize, Serialize};

use super::altitude::ClimbDerivative;
use super::compensator::KbApplication;
use super::limit::{bound, elapsed};
use super::shaping::{shape_pos_vel_accel, sqrt_controller, update_pos_vel_accel};
use crate::validate::{FieldError, check_positive, check_range};

/// Standard gravity, m/s².
const G: f64 = 9.80665;

/// `[altitude.cascade]`: the cascaded loop's gains and path limits. The
/// path is ArduCopter's guided-mode one (1 m/s², 5 m/s³) with a 1.5 m/s
/// speed limit both ways (ArduCopter's WPNAV_SPEED_DN); a climb-rate PI
/// stands in for its acceleration PID. The gains were chosen in the
/// simulator's step test, where the altitude is a noisy barometer: stiffer
/// position and climb-rate loops follow the path closely enough that the
/// noise moves a step's error less. They flew the same steps at
/// `thrust.rate_hz` 20 as at 50, and on altitude telemetry down to 6.7 Hz
/// (below it set-point mode does not engage).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CascadeConfig {
    /// Position gain, (m/s) per m of error. Default `2.0`.
    pub pos_p: f64,
    /// Climb-rate gain, (m/s²) per (m/s) of error. Default `6.0`.
    pub vel_p: f64,
    /// Climb-rate integral gain, (m/s²) per m of accumulated climb-rate
    /// error: it absorbs what `h0` and kb get wrong. Default `4.0`.
    pub vel_i: f64,
    /// Bound on the integral term, m/s². Default `3.0` (a hover thrust 30 %
    /// off).
    pub vel_imax: f64,
    /// Fastest climb the path asks for, m/s. Default `1.5`.
    pub max_climb_mps: f64,
    /// Fastest descent the path asks for, m/s (positive). Default `1.5`.
    pub max_descent_mps: f64,
    /// The path's acceleration limit, m/s². Default `1.0`.
    pub max_accel_mps2: f64,
    /// The path's jerk limit, m/s³. Default `5.0`.
    pub max_jerk_mps3: f64,
}

impl Default for CascadeConfig {
    fn default() -> Self {
        Self {
            pos_p: 2.0,
            vel_p: 6.0,
            vel_i: 4.0,
            vel_imax: 3.0,
            max_climb_mps: 1.5,
            max_descent_mps: 1.5,
            max_accel_mps2: 1.0,
            max_jerk_mps3: 5.0,
        }
    }
}

impl CascadeConfig {
    /// Checks gains and limits; keys are relative to the section.
    pub fn validate(&self) -> Result<(), FieldError> {
        check_range("pos_p", self.pos_p, 0.05, 10.0)?;
        check_range("vel_p", self.vel_p, 0.1, 50.0)?;
        check_range("vel_i", self.vel_i, 0.0, 50.0)?;
        check_range("vel_imax", self.vel_imax, 0.0, G)?;
        check_range("max_climb_mps", self.max_climb_mps, 0.1, 10.0)?;
        check_range("max_descent_mps", self.max_descent_mps, 0.1, 10.0)?;
        check_range("max_accel_mps2", self.max_accel_mps2, 0.1, 0.5 * G)?;
        check_positive("max_jerk_mps3", self.max_jerk_mps3)?;
        check_range("max_jerk_mps3", self.max_jerk_mps3, 0.1, 100.0)
    }
}

/// The cascaded loop's state.
#[derive(Debug, Clone, PartialEq)]
pub struct CascadeController {
    config: CascadeConfig,
    apply: KbApplication,
    output_min: f64,
    output_max: f64,
    derivative_filter_hz: f64,
    /// The shaped path: altitude, climb rate, acceleration. None until the
    /// first valid update (which starts it where the vehicle is).
    path: Option<(f64, f64, f64)>,
    /// The set-point of the last valid update.
    setpoint: Option<f64>,
    /// The climb-rate PI's integral, m/s².
    integral: f64,
    /// Hover thrust at kb = 1 (None: taken at the next valid update).
    hover: Option<f64>,
    /// Output the next valid update must reproduce (set by `reset`).
    pending_reset: Option<f64>,
    /// The climb rate when derived from the altitude.
    derived: ClimbDerivative,
    output: f64,
    /// The acceleration asked for in the last update, m/s².
    accel_target: f64,
}

impl CascadeController {
    /// A controller that has flown nothing; `output_min`…`output_max` and
    /// the derivative filter are the `[altitude]` section's.
    pub fn new(
        config: &CascadeConfig,
        apply: KbApplication,
        output_min: f64,
        output_max: f64,
        derivative_filter_hz: f64,
    ) -> Self {
        Self {
            config: *config,
            apply,
            output_min,
            output_max,
            derivative_filter_hz,
            path: None,
            setpoint: None,
            integral: 0.0,
            hover: None,
            pending_reset: None,
            derived: ClimbDerivative::default(),
            output: output_min,
            accel_target: 0.0,
        }
    }

    /// Prepares bumpless engagement from `initial_output` (the thrust the
    /// autopilot is flying with): the next valid update starts the path at
    /// the vehicle and takes the hover thrust that reproduces it.
    pub fn reset(&mut self, initial_output: f64) {
        self.path = None;
        self.setpoint = None;
        self.integral = 0.0;
        self.hover = None;
        self.derived = ClimbDerivative::default();
        self.accel_target = 0.0;
        if initial_output.is_finite() {
            self.output = bound(initial_output, self.output_min, self.output_max);
            self.pending_reset = Some(self.output);
        } else {
            self.pending_reset = None;
        }
    }

    /// The last output.
    pub fn output(&self) -> f64 {
        self.output
    }

    /// The hover thrust at kb = 1 in use, once engaged.
    pub fn hover(&self) -> Option<f64> {
        self.hover
    }

    /// The altitude the path is at, m (what the loop is tracking now).
    pub fn path_altitude(&self) -> Option<f64> {
        self.path.map(|p| p.0)
    }

    /// Advances the loop by `dt_s` towards `setpoint_m` and returns the
    /// thrust fraction. Non-finite inputs or a kb ≤ 0 hold the last output;
    /// a non-positive `dt_s` recomputes the output without advancing time.
    pub fn update(
        &mut self,
        setpoint_m: f64,
        altitude_m: f64,
        climb_mps: Option<f64>,
        dt_s: f64,
        kb: f64,
    ) -> f64 {
        self.update_since(setpoint_m, None, altitude_m, climb_mps, dt_s, kb)
    }

    /// As [`update`](Self::update), knowing that the set-point was given
    /// `setpoint_age_s` ago: a new set-point given within this step moves
    /// the path only from then, so how a step is flown does not depend on
    /// where between two ticks it arrived.
    pub fn update_since(
        &mut self,
        setpoint_m: f64,
        setpoint_age_s: Option<f64>,
        altitude_m: f64,
        climb_mps: Option<f64>,
        dt_s: f64,
        kb: f64,
    ) -> f64 {
        let dt = elapsed(dt_s);
        if !(setpoint_m.is_finite() && altitude_m.is_finite() && kb.is_finite() && kb > 0.0) {
            self.derived = self.derived.waited(dt);
            return self.output;
        }
        self.derived = self
            .derived
            .advanced(altitude_m, dt, self.derivative_filter_hz);
        let climb = climb_mps
            .filter(|c| c.is_finite())
            .unwrap_or(self.derived.rate);
        let c = self.config;
        let (mut pos, mut vel, mut acc) = self.path.unwrap_or((altitude_m, climb, 0.0));
        if self.path.is_some() && dt > 0.0 {
            let fresh = setpoint_age_s.filter(|a| {
                a.is_finite() && *a >= 0.0 && *a < dt && self.setpoint != Some(setpoint_m)
            });
            let mut legs = [(self.setpoint.unwrap_or(setpoint_m), dt), (setpoint_m, 0.0)];
            if let Some(age) = fresh {
                legs = [(legs[0].0, dt - age), (setpoint_m, age)];
            }
            for (target, leg) in legs {
                if leg <= 0.0 {
                    continue;
                }
                update_pos_vel_accel(&mut pos, &mut vel, acc, leg, 0.0, 0.0, 0.0);
                shape_pos_vel_accel(
                    target,
                    0.0,
                    0.0,
                    pos,
                    vel,
                    &mut acc,
                    -c.max_descent_mps,
                    c.max_climb_mps,
                    -c.max_accel_mps2,
                    c.max_accel_mps2,
                    c.max_jerk_mps3,
                    leg,
                    false,
                );
            }
        }
        // Position: square-root P, its correction within the speed limits.
        let speed = c.max_climb_mps.max(c.max_descent_mps);
        let correction =
            sqrt_controller(pos - altitude_m, c.pos_p, c.max_accel_mps2, dt).clamp(-speed, speed);
        let vel_error = vel + correction - climb;
        let p_accel = c.vel_p * vel_error;
        let candidate = if dt > 0.0 {
            bound(
                self.integral + c.vel_i * vel_error * dt,
                -c.vel_imax,
                c.vel_imax,
            )
        } else {
            self.integral
        };
        let accel_of = |i: f64| bound(acc + p_accel + i, -0.9 * G, G);
        let hover = match (self.pending_reset, self.hover) {
            (Some(u0), _) => {
                let shape = self.shape(kb, accel_of(0.0));
                (shape > 0.0).then(|| u0 / shape)
            }
            (None, Some(h)) => Some(h),
            (None, None) => None,
        };
        let Some(hover) = hover.filter(|h| h.is_finite() && *h > 0.0) else {
            return self.output;
        };
        let integral = if self.pending_reset.is_some() {
            0.0
        } else {
            let u = hover * self.shape(kb, accel_of(candidate));
            let winding_up = (u > self.output_max && candidate > self.integral)
                || (u < self.output_min && candidate < self.integral);
            if winding_up { self.integral } else { candidate }
        };
        let accel = accel_of(integral);
        let u = hover * self.shape(kb, accel);
        if !u.is_finite() {
            return self.output;
        }
        self.path = Some((pos, vel, acc));
        self.setpoint = Some(setpoint_m);
        self.hover = Some(hover);
        self.integral = integral;
        self.pending_reset = None;
        self.accel_target = accel;
        self.output = bound(u, self.output_min, self.output_max);
        self.output
    }

    /// The thrust per unit hover thrust for acceleration `a` and gain `kb`.
    fn shape(&self, kb: f64, a: f64) -> f64 {
        match self.apply {
            KbApplication::Output => kb * (1.0 + a / G),
            KbApplication::Feedforward => kb + a / G,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A vertical point mass whose thrust per unit command falls with
    /// `gain` (a sagging pack), behind a 50 ms motor lag and a 60 ms link.
    struct Vehicle {
        z: f64,
        v: f64,
        thrust: f64,
        delay: std::collections::VecDeque<f64>,
        hover: f64,
        gain: f64,
    }

    impl Vehicle {
        fn new(z: f64, hover: f64, gain: f64) -> Self {
            Self {
                z,
                v: 0.0,
                thrust: hover / gain,
                delay: std::iter::repeat_n(hover / gain, 3).collect(),
                hover,
                gain,
            }
        }

        fn step(&mut self, u: f64, dt: f64) {
            self.delay.push_back(u);
            let u = self.delay.pop_front().unwrap();
            self.thrust += (u - self.thrust) * (1.0 - (-dt / 0.05).exp());
            let a = (self.thrust * self.gain / self.hover - 1.0) * G;
            self.v += a * dt;
            self.z += self.v * dt;
        }
    }

    /// The default loop, kb on its output, thrust within `lo..hi`.
    fn controller(lo: f64, hi: f64) -> CascadeController {
        CascadeController::new(
            &CascadeConfig::default(),
            KbApplication::Output,
            lo,
            hi,
            5.0,
        )
    }

    /// Engages on a full pack, lets it sag to `gain` of its thrust per
    /// command while kb moves to `kb`, then flies a 2 m step at 50 Hz;
    /// returns the step's IAE over 10 s and its overshoot.
    fn step(gain: f64, kb: f64, up: bool) -> (f64, f64) {
        let dt = 0.02;
        let (from, to) = if up { (10.0, 12.0) } else { (12.0, 10.0) };
        let mut v = Vehicle::new(from, 0.4, 1.0);
        let mut c = controller(0.0, 1.0);
        c.reset(0.4);
        for i in 0..1500 {
            // The sag over 20 s, kb following it.
            let f = (f64::from(i) / 1000.0).min(1.0);
            v.gain = 1.0 + (gain - 1.0) * f;
            let u = c.update(from, v.z, Some(v.v), dt, 1.0 + (kb - 1.0) * f);
            v.step(u, dt);
        }
        let (mut iae, mut over) = (0.0, 0.0f64);
        for _ in 0..500 {
            let u = c.update(to, v.z, Some(v.v), dt, kb);
            v.step(u, dt);
            iae += (to - v.z).abs() * dt;
            over = over.max(if up { v.z - to } else { to - v.z });
        }
        (iae, over)
    }

    #[test]
    fn engagement_is_bumpless() {
        let mut c = controller(0.0, 1.0);
        c.reset(0.47);
        let u = c.update(10.0, 10.0, Some(0.0), 0.02, 1.1);
        assert!((u - 0.47).abs() < 1e-12, "{u}");
        assert!((c.hover().unwrap() - 0.47 / 1.1).abs() < 1e-12);
        // A target away from the vehicle: the path starts at the vehicle.
        c.reset(0.47);
        let u = c.update(15.0, 10.0, Some(0.0), 0.02, 1.1);
        assert!((u - 0.47).abs() < 1e-12, "{u}");
        assert_eq!(c.path_altitude(), Some(10.0));
    }

    #[test]
    fn a_right_kb_flies_every_step_of_a_discharge_alike() {
        // Thrust per command down to 0.78 of a full pack's, kb its inverse.
        let full = step(1.0, 1.0, true);
        for gain in [0.9, 0.78] {
            let sagged = step(gain, 1.0 / gain, true);
            assert!(
                (sagged.0 / full.0 - 1.0).abs() < 1e-3,
                "{sagged:?} {full:?}"
            );
        }
        // Up and down alike too, and no overshoot to speak of.
        let down = step(1.0, 1.0, false);
        assert!((down.0 / full.0 - 1.0).abs() < 0.01, "{down:?} {full:?}");
        assert!(full.1 < 0.05 && down.1 < 0.05, "{full:?} {down:?}");
        // Without kb the sag shows: the integrator hides the offset, not
        // the lost gain.
        let uncompensated = step(0.78, 1.0, true);
        let compensated = step(0.78, 1.0 / 0.78, true);
        eprintln!("full {full:?} kb {compensated:?} no kb {uncompensated:?}");
        assert!(
            (uncompensated.0 / full.0 - 1.0).abs() > 3.0 * (compensated.0 / full.0 - 1.0).abs(),
            "{uncompensated:?} {compensated:?} {full:?}"
        );
        assert!(
            uncompensated.1 > 3.0 * compensated.1.max(1e-3),
            "{uncompensated:?} {compensated:?}"
        );
    }

    #[test]
    fn bad_inputs_hold_and_the_output_stays_bounded() {
        let mut c = controller(0.1, 0.8);
        c.reset(0.5);
        let u = c.update(10.0, 10.0, None, 0.02, 1.0);
        for (sp, alt, kb) in [
            (f64::NAN, 10.0, 1.0),
            (10.0, f64::INFINITY, 1.0),
            (10.0, 10.0, 0.0),
            (10.0, 10.0, -1.0),
        ] {
            assert_eq!(c.update(sp, alt, None, 0.02, kb), u);
        }
        // A huge error saturates at the bounds, and the integrator does not
        // wind up there.
        for _ in 0..500 {
            let u = c.update(1000.0, 10.0, Some(0.0), 0.02, 1.0);
            assert!((0.1..=0.8).contains(&u), "{u}");
        }
        for _ in 0..500 {
            let u = c.update(-1000.0, 10.0, Some(0.0), 0.02, 1.0);
            assert!((0.1..=0.8).contains(&u), "{u}");
        }
        assert!(CascadeConfig::default().validate().is_ok());
        let bad = CascadeConfig {
            max_accel_mps2: 0.0,
            ..CascadeConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "max_accel_mps2");
    }
}
