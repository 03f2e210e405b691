//! Vertical dynamics of the simulated multirotor, its vertical gusts and
//! the barometer its autopilot reads.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::validate::{FieldError, check_range};

/// Standard gravity, m/s².
pub const G: f64 = 9.80665;

/// Airframe parameters beyond the actuators.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AirframeConfig {
    /// Number of actuators (6: a hexarotor).
    pub motors: u32,
    /// Take-off mass; None sizes it so that hover needs `hover_throttle`
    /// on a full pack.
    pub mass_kg: Option<f64>,
    /// Throttle that holds a hover on a full pack when the mass is sized.
    pub hover_throttle: f64,
    /// Rotor inflow damping of vertical motion relative to the air, per
    /// second (force = −mass · this · relative climb rate).
    pub vertical_damping_per_s: f64,
    /// Body drag area Cd·A, m², for the quadratic drag term.
    pub drag_area_m2: f64,
}

impl Default for AirframeConfig {
    fn default() -> Self {
        Self {
            motors: 6,
            mass_kg: None,
            hover_throttle: 0.5,
            vertical_damping_per_s: 0.5,
            drag_area_m2: 0.1,
        }
    }
}

impl AirframeConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        if !(1..=16).contains(&self.motors) {
            return Err(FieldError::new("motors", "must be 1 to 16"));
        }
        if let Some(m) = self.mass_kg {
            check_range("mass_kg", m, 0.05, 100.0)?;
        }
        check_range("hover_throttle", self.hover_throttle, 0.1, 0.9)?;
        check_range(
            "vertical_damping_per_s",
            self.vertical_damping_per_s,
            0.0,
            10.0,
        )?;
        check_range("drag_area_m2", self.drag_area_m2, 0.0, 5.0)
    }
}

/// The vehicle's vertical state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Vertical {
    /// Height above ground, m.
    pub altitude_m: f64,
    /// Climb rate, m/s.
    pub climb_mps: f64,
    /// Vertical acceleration of the last step, m/s².
    pub accel_mps2: f64,
}

/// A point mass moving vertically under thrust, gravity, drag and the
/// ground.
#[derive(Debug, Clone)]
pub struct Vehicle {
    mass_kg: f64,
    damping: f64,
    drag_area: f64,
    state: Vertical,
}

/// Air density at sea level, kg/m³.
const RHO: f64 = 1.225;

impl Vehicle {
    pub fn new(mass_kg: f64, cfg: &AirframeConfig) -> Self {
        Self {
            mass_kg,
            damping: cfg.vertical_damping_per_s,
            drag_area: cfg.drag_area_m2,
            state: Vertical::default(),
        }
    }

    pub fn mass_kg(&self) -> f64 {
        self.mass_kg
    }

    pub fn state(&self) -> Vertical {
        self.state
    }

    /// Advances by `dt` under `thrust_g` (total, grams-force) with a
    /// vertical wind `wind_mps` (positive up). On the ground the vehicle
    /// rests until thrust exceeds its weight.
    pub fn step(&mut self, dt: f64, thrust_g: f64, wind_mps: f64) -> Vertical {
        if dt.is_nan() || dt <= 0.0 {
            return self.state;
        }
        let thrust_n = thrust_g.max(0.0) / 1000.0 * G;
        let v = self.state.climb_mps;
        let rel = v - if wind_mps.is_finite() { wind_mps } else { 0.0 };
        let drag =
            -self.mass_kg * self.damping * rel - 0.5 * RHO * self.drag_area * rel * rel.abs();
        let accel = (thrust_n + drag) / self.mass_kg - G;
        let on_ground = self.state.altitude_m <= 0.0;
        if on_ground && accel <= 0.0 && v <= 0.0 {
            self.state = Vertical {
                altitude_m: 0.0,
                climb_mps: 0.0,
                accel_mps2: 0.0,
            };
            return self.state;
        }
        // Semi-implicit Euler: stable for the stiff-ish damping at any
        // physics rate used here.
        let climb = v + accel * dt;
        let mut altitude = self.state.altitude_m + climb * dt;
        let mut climb = climb;
        if altitude < 0.0 {
            // Touchdown: the ground stops it.
            altitude = 0.0;
            climb = 0.0;
        }
        self.state = Vertical {
            altitude_m: altitude,
            climb_mps: climb,
            accel_mps2: accel,
        };
        self.state
    }
}

/// A first-order Gauss–Markov process: zero mean, standard deviation
/// `sigma`, correlation time `tau_s`. Used for vertical gusts and for the
/// barometer's drift.
#[derive(Debug, Clone)]
pub struct GaussMarkov {
    sigma: f64,
    tau_s: f64,
    value: f64,
}

impl GaussMarkov {
    pub fn new(sigma: f64, tau_s: f64) -> Self {
        Self {
            sigma: sigma.max(0.0),
            tau_s: tau_s.max(1e-3),
            value: 0.0,
        }
    }

    pub fn value(&self) -> f64 {
        self.value
    }

    /// Advances by `dt` (exact discretisation, any step size).
    pub fn step<R: Rng>(&mut self, dt: f64, rng: &mut R) -> f64 {
        if self.sigma == 0.0 || dt.is_nan() || dt <= 0.0 {
            return self.value;
        }
        let a = (-dt / self.tau_s).exp();
        let n: f64 = StandardNormal.sample(rng);
        self.value = a * self.value + self.sigma * (1.0 - a * a).sqrt() * n;
        self.value
    }
}

/// Barometer-like altitude as an autopilot's estimator reports it: the
/// truth plus a slowly wandering offset and the barometer's white noise,
/// the noise smoothed by the estimator's fusion with the accelerometers
/// (modelled as a first-order low-pass).
#[derive(Debug, Clone)]
pub struct Barometer {
    drift: GaussMarkov,
    noise_m: f64,
    smoothed_noise: f64,
}

/// Time constant of the estimator's smoothing of barometer noise.
const BARO_SMOOTHING_S: f64 = 0.1;

impl Barometer {
    pub fn new(noise_m: f64, drift_m: f64, drift_tau_s: f64) -> Self {
        Self {
            drift: GaussMarkov::new(drift_m, drift_tau_s),
            noise_m: noise_m.max(0.0),
            smoothed_noise: 0.0,
        }
    }

    /// The drift part of the last reading: what separates the altitude the
    /// autopilot believes (less its white noise) from the truth.
    pub fn drift_m(&self) -> f64 {
        self.drift.value()
    }

    /// One reading of `altitude_m` after `dt` since the last.
    pub fn read<R: Rng>(&mut self, altitude_m: f64, dt: f64, rng: &mut R) -> f64 {
        let drift = self.drift.step(dt, rng);
        let n: f64 = StandardNormal.sample(rng);
        if dt > 0.0 {
            let a = 1.0 - (-dt / BARO_SMOOTHING_S).exp();
            self.smoothed_noise += a * (self.noise_m * n - self.smoothed_noise);
        }
        altitude_m + drift + self.smoothed_noise
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::StdRng;

    #[test]
    fn hover_thrust_holds_and_the_ground_stops_a_fall() {
        let cfg = AirframeConfig::default();
        let mut v = Vehicle::new(5.0, &cfg);
        // Less than the weight on the ground: stays put.
        for _ in 0..100 {
            v.step(0.01, 4000.0, 0.0);
        }
        assert_eq!(v.state().altitude_m, 0.0);
        // More than the weight: climbs; the damping limits the climb rate to
        // (excess accel) / damping.
        for _ in 0..3000 {
            v.step(0.01, 5500.0, 0.0);
        }
        let excess = 5.5 * G / 5.0 - G;
        let terminal = v.state().climb_mps;
        assert!(
            terminal > 0.0 && terminal < excess / 0.5 + 1e-6,
            "{terminal}"
        );
        // Exactly the weight: no acceleration once the drag is gone.
        let mut w = Vehicle::new(5.0, &cfg);
        w.state.altitude_m = 3.0;
        for _ in 0..1000 {
            w.step(0.01, 5000.0, 0.0);
        }
        assert!((w.state().altitude_m - 3.0).abs() < 1e-9);
        // Cut the thrust: it falls and lands, never below the ground.
        for _ in 0..1000 {
            let s = w.step(0.01, 0.0, 0.0);
            assert!(s.altitude_m >= 0.0);
        }
        assert_eq!(w.state().altitude_m, 0.0);
    }

    #[test]
    fn an_updraft_lifts_a_hovering_vehicle() {
        let cfg = AirframeConfig::default();
        let mut v = Vehicle::new(5.0, &cfg);
        v.state.altitude_m = 5.0;
        for _ in 0..500 {
            v.step(0.01, 5000.0, 1.0);
        }
        assert!(v.state().climb_mps > 0.5);
    }

    #[test]
    fn gauss_markov_has_its_sigma() {
        let mut g = GaussMarkov::new(1.0, 2.0);
        let mut rng = StdRng::seed_from_u64(3);
        let n = 200_000;
        let mut sum_sq = 0.0;
        for _ in 0..n {
            let x = g.step(0.05, &mut rng);
            sum_sq += x * x;
        }
        let rms = (sum_sq / f64::from(n)).sqrt();
        assert!((rms - 1.0).abs() < 0.05, "{rms}");
    }
}
