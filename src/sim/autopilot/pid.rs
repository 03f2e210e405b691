//! ArduPilot's controller objects, as the vertical position controller uses
//! them: `AC_P_1D` (position → velocity, through the square-root
//! controller), `AC_PID_Basic` (velocity → acceleration, error and
//! derivative filters) and `AC_PID` (acceleration → thrust, target, error
//! and derivative filters). Each keeps the C++ anti-windup: with `limit`
//! set, the integrator may only shrink.

use crate::control::shaping::{inv_sqrt_controller, lowpass_alpha, sqrt_controller};

/// `AC_P_1D`: P on the position error through [`sqrt_controller`], the
/// error bounded so the correction stays within the speed limits.
#[derive(Debug, Clone, Default)]
pub(super) struct P1d {
    error: f64,
    error_min: f64,
    error_max: f64,
    d1_max: f64,
}

impl P1d {
    /// `set_limits(output_min, output_max, D_Out_max, 0)`: correction
    /// speeds (min negative) and the acceleration they may take, with
    /// gain `kp`.
    pub(super) fn set_limits(&mut self, kp: f64, output_min: f64, output_max: f64, d_max: f64) {
        self.d1_max = d_max.max(0.0);
        self.error_min = 0.0;
        self.error_max = 0.0;
        if output_min < 0.0 && kp > 0.0 {
            self.error_min = inv_sqrt_controller(output_min, kp, self.d1_max);
        }
        if output_max > 0.0 && kp > 0.0 {
            self.error_max = inv_sqrt_controller(output_max, kp, self.d1_max);
        }
    }

    /// `update_all`: the correction rate for `target` against
    /// `measurement`; a target too far away is pulled in (as the C++ does
    /// through its reference argument).
    pub(super) fn update_all(
        &mut self,
        kp: f64,
        target: &mut f64,
        measurement: f64,
        dt: f64,
    ) -> f64 {
        self.error = *target - measurement;
        if self.error_min < 0.0 && self.error < self.error_min {
            self.error = self.error_min;
            *target = measurement + self.error;
        } else if self.error_max > 0.0 && self.error > self.error_max {
            self.error = self.error_max;
            *target = measurement + self.error;
        }
        sqrt_controller(self.error, kp, self.d1_max, dt)
    }

    pub(super) fn error(&self) -> f64 {
        self.error
    }
}

/// Gains of an ArduPilot PID, in the units its caller works in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PidGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    pub kff: f64,
    pub imax: f64,
    /// Target, error and derivative filter cut-offs, Hz (0: none).
    pub filt_t_hz: f64,
    pub filt_e_hz: f64,
    pub filt_d_hz: f64,
}

/// `AC_PID_Basic` (velocity loop) and `AC_PID` (acceleration loop): the
/// same state; [`Pid::update_basic`] and [`Pid::update_full`] differ as the
/// two classes do (target filter, and how `limit` is given).
#[derive(Debug, Clone)]
pub(super) struct Pid {
    target: f64,
    error: f64,
    derivative: f64,
    integrator: f64,
    reset_filter: bool,
}

impl Default for Pid {
    fn default() -> Self {
        Self {
            target: 0.0,
            error: 0.0,
            derivative: 0.0,
            integrator: 0.0,
            reset_filter: true,
        }
    }
}

impl Pid {
    /// `AC_PID_Basic::update_all(target, measurement, dt, limit_neg,
    /// limit_pos)`: the integrator does not grow negative while
    /// `limit_neg`, nor positive while `limit_pos`.
    pub(super) fn update_basic(
        &mut self,
        g: &PidGains,
        target: f64,
        measurement: f64,
        dt: f64,
        limit_neg: bool,
        limit_pos: bool,
    ) -> f64 {
        if !(target.is_finite() && measurement.is_finite()) {
            return 0.0;
        }
        self.target = target;
        self.filter_error(g, measurement, dt);
        if g.ki != 0.0 {
            if !((limit_neg && self.error < 0.0) || (limit_pos && self.error > 0.0)) {
                self.integrator = (self.integrator + self.error * g.ki * dt).clamp(-g.imax, g.imax);
            }
        } else {
            self.integrator = 0.0;
        }
        self.error * g.kp + self.integrator + self.derivative * g.kd + self.target * g.kff
    }

    /// `AC_PID::update_all(target, measurement, dt, limit)` (no slew
    /// limiter: PSC_ACCZ_SMAX is 0 by default); the feed-forward term is
    /// [`Pid::ff`], added by the caller as AC_PosControl does.
    pub(super) fn update_full(
        &mut self,
        g: &PidGains,
        target: f64,
        measurement: f64,
        dt: f64,
        limit: bool,
    ) -> f64 {
        if !(target.is_finite() && measurement.is_finite()) {
            return 0.0;
        }
        if self.reset_filter {
            self.target = target;
        } else {
            self.target += lowpass_alpha(dt, g.filt_t_hz) * (target - self.target);
        }
        self.filter_error(g, measurement, dt);
        if g.ki != 0.0 && dt > 0.0 {
            let shrinking = (self.integrator > 0.0 && self.error < 0.0)
                || (self.integrator < 0.0 && self.error > 0.0);
            if !limit || shrinking {
                self.integrator = (self.integrator + self.error * g.ki * dt).clamp(-g.imax, g.imax);
            }
        } else {
            self.integrator = 0.0;
        }
        self.error * g.kp + self.integrator + self.derivative * g.kd
    }

    /// The error (and its derivative) low-passed; the first sample after a
    /// reset is taken as it is.
    fn filter_error(&mut self, g: &PidGains, measurement: f64, dt: f64) {
        let raw = self.target - measurement;
        if self.reset_filter {
            self.reset_filter = false;
            self.error = raw;
            self.derivative = 0.0;
        } else {
            let last = self.error;
            self.error += lowpass_alpha(dt, g.filt_e_hz) * (raw - self.error);
            if dt > 0.0 {
                let d = (self.error - last) / dt;
                self.derivative += lowpass_alpha(dt, g.filt_d_hz) * (d - self.derivative);
            }
        }
    }

    /// `get_ff`: the feed-forward on the (filtered) target.
    pub(super) fn ff(&self, g: &PidGains) -> f64 {
        self.target * g.kff
    }

    pub(super) fn error(&self) -> f64 {
        self.error
    }

    pub(super) fn integrator(&self) -> f64 {
        self.integrator
    }

    /// `set_integrator(i)`, within ±`imax`.
    pub(super) fn set_integrator(&mut self, i: f64, imax: f64) {
        self.integrator = i.clamp(-imax, imax);
    }

    /// `reset_filter`: the next sample restarts the filters.
    pub(super) fn reset_filter(&mut self) {
        self.reset_filter = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const G: PidGains = PidGains {
        kp: 0.5,
        ki: 1.0,
        kd: 0.0,
        kff: 0.0,
        imax: 0.8,
        filt_t_hz: 0.0,
        filt_e_hz: 20.0,
        filt_d_hz: 0.0,
    };

    #[test]
    fn the_integrator_only_shrinks_while_limited() {
        let mut pid = Pid::default();
        let dt = 0.01;
        for _ in 0..100 {
            pid.update_full(&G, 1.0, 0.0, dt, false);
        }
        let i = pid.integrator();
        assert!(i > 0.9 * 0.8 && i <= 0.8, "{i}");
        // Limited: a positive error does not grow it, a negative one shrinks it.
        pid.set_integrator(0.3, G.imax);
        pid.update_full(&G, 1.0, 0.0, dt, true);
        assert_eq!(pid.integrator(), 0.3);
        for _ in 0..10 {
            pid.update_full(&G, -1.0, 0.0, dt, true);
        }
        assert!(pid.integrator() < 0.3);
        // The basic PID: limit_pos stops positive growth only.
        let mut basic = Pid::default();
        basic.update_basic(&G, 1.0, 0.0, dt, false, true);
        assert_eq!(basic.integrator(), 0.0);
        basic.update_basic(&G, -1.0, 0.0, dt, false, true);
        assert!(basic.integrator() < 0.0);
    }

    #[test]
    fn the_error_filter_lags_a_step() {
        let mut pid = Pid::default();
        let g = PidGains { ki: 0.0, ..G };
        let dt = 0.0025;
        pid.update_full(&g, 0.0, 0.0, dt, false);
        // One time constant of a 20 Hz filter is 8 ms: ~63 % there.
        let mut out = 0.0;
        for _ in 0..((1.0 / (2.0 * std::f64::consts::PI * 20.0)) / dt).round() as usize {
            out = pid.update_full(&g, 1.0, 0.0, dt, false);
        }
        let frac = out / g.kp;
        assert!((0.55..0.7).contains(&frac), "{frac}");
    }

    #[test]
    fn p1d_pulls_a_far_target_in() {
        let mut p = P1d::default();
        // 2.5 m/s up, 1.5 m/s down, 1 m/s² at kp 1.
        p.set_limits(1.0, -1.5, 2.5, 1.0);
        let mut target = 20.0;
        let v = p.update_all(1.0, &mut target, 0.0, 0.0);
        assert!((v - 2.5).abs() < 1e-9, "{v}");
        assert!(target < 20.0 && (p.error() - target).abs() < 1e-12);
        let mut target = -20.0;
        let v = p.update_all(1.0, &mut target, 0.0, 0.0);
        assert!((v + 1.5).abs() < 1e-9, "{v}");
    }
}
