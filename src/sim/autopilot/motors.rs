//! The motor output stage, as AP_MotorsMulticopter computes it
//! (libraries/AP_Motors/AP_MotorsMulticopter.cpp and the throttle part of
//! AP_MotorsMatrix::output_armed_stabilizing): the throttle filter, the
//! battery and air-density compensation gain, the thrust limits the
//! position controller's anti-windup reads, the thrust curve
//! linearisation and the spin range, and MOT_THST_HOVER learning.
//!
//! Thrust in, ESC output out: "thrust" is the 0–1 demand the altitude loop
//! (or a guided set-point, or the pilot) asks for; the output is the 0–1
//! fraction of the ESC's PWM range.

use super::{AutopilotParams, AutopilotSensors};
use crate::control::shaping::lowpass_alpha;

/// Cut-off of the filtered resting voltage that scales the thrust, Hz
/// (AP_MOTORS_BATT_VOLT_FILT_HZ).
pub const BATTERY_FILTER_HZ: f64 = 0.5;
/// Time constant of the hover-throttle learner, s (ArduPilot's
/// AP_MOTORS_THST_HOVER_TC).
pub const HOVER_LEARN_TC_S: f64 = 10.0;
/// The range MOT_THST_HOVER is used (and learnt) in by ArduPilot
/// (AP_MOTORS_THST_HOVER_MIN/MAX).
pub const HOVER_RANGE: (f64, f64) = (0.125, 0.6875);
/// The throttle filter the position controller asks for, Hz
/// (POSCONTROL_THROTTLE_CUTOFF_FREQ_HZ).
pub const POSCONTROL_THROTTLE_CUTOFF_HZ: f64 = 2.0;

/// Whether the thrust sat at either end last time (AP_Motors `limit`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(super) struct ThrottleLimits {
    pub lower: bool,
    pub upper: bool,
}

/// The output stage's state.
#[derive(Debug, Clone)]
pub(super) struct Motors {
    /// `_throttle_in`: the last thrust demand set.
    throttle_in: f64,
    /// `_throttle_filter`: the demand after the throttle filter
    /// (`get_throttle()`, CTUN.ThO).
    throttle: f64,
    /// The filter's cut-off, Hz (0: none), as the last source set it.
    cutoff_hz: f64,
    /// `_batt_voltage_filt`: resting voltage / MOT_BAT_VOLT_MAX, filtered;
    /// 1 with the compensation off.
    volt_ratio: f64,
    /// `_lift_max`: the thrust available at that voltage, full = 1.
    lift_max: f64,
    limits: ThrottleLimits,
}

impl Motors {
    /// At boot: nothing commanded, full lift.
    pub(super) const IDLE: Self = Self {
        throttle_in: 0.0,
        throttle: 0.0,
        cutoff_hz: 0.0,
        volt_ratio: 1.0,
        lift_max: 1.0,
        limits: ThrottleLimits {
            lower: true,
            upper: true,
        },
    };

    /// `AC_AttitudeControl::set_throttle_out(throttle, true, cutoff)` for
    /// a level vehicle (the angle boost is 1): the demand and the throttle
    /// filter it goes through.
    pub(super) fn set_throttle_out(&mut self, throttle: f64, cutoff_hz: f64) {
        if throttle.is_finite() {
            self.throttle_in = throttle;
        }
        self.cutoff_hz = cutoff_hz.max(0.0);
    }

    /// `get_throttle_in()`: the demand last set, before the filter.
    pub(super) fn throttle_in(&self) -> f64 {
        self.throttle_in
    }

    /// `get_throttle()`: the filtered demand.
    pub(super) fn throttle(&self) -> f64 {
        self.throttle
    }

    pub(super) fn limits(&self) -> ThrottleLimits {
        self.limits
    }

    /// `update_lift_max_from_batt_voltage`: with MOT_BAT_VOLT_MAX set, the
    /// `resting_v` (clamped to MOT_BAT_VOLT_MIN…MAX, MIN at least 60 % of
    /// MAX) over MAX, low-passed at 0.5 Hz; the lift available follows the
    /// thrust curve.
    fn update_lift_max(&mut self, p: &AutopilotParams, resting_v: f64, dt: f64) {
        let (vmax, vmin) = (p.mot_bat_volt_max, p.mot_bat_volt_min);
        if vmax <= 0.0 || vmin >= vmax || resting_v < 0.25 * vmin {
            self.volt_ratio = 1.0;
            self.lift_max = 1.0;
            return;
        }
        let vmin = vmin.max(vmax * 0.6);
        let target = resting_v.clamp(vmin, vmax) / vmax;
        self.volt_ratio += lowpass_alpha(dt, BATTERY_FILTER_HZ) * (target - self.volt_ratio);
        let expo = p.mot_thst_expo.clamp(-1.0, 1.0);
        let v = self.volt_ratio;
        self.lift_max = v * (1.0 - expo) + expo * v * v;
    }

    /// `get_compensation_gain`: 1 / lift_max, and (ArduCopter's
    /// AP_MOTORS_DENSITY_COMP) 1 / the air density ratio.
    pub(super) fn compensation_gain(&self, air_density_ratio: Option<f64>) -> f64 {
        if self.lift_max <= 0.0 {
            return 1.0;
        }
        let mut gain = 1.0 / self.lift_max;
        if let Some(r) = air_density_ratio
            && r > 0.3
            && r < 1.5
        {
            gain /= r.clamp(0.5, 1.25);
        }
        gain
    }

    /// `apply_thrust_curve_and_volt_scaling`: the actuator fraction that
    /// gives `thrust` on a thrust curve (1 − expo)·u + expo·u², scaled by
    /// the filtered voltage.
    fn thrust_curve(&self, p: &AutopilotParams, thrust: f64) -> f64 {
        let expo = p.mot_thst_expo.clamp(-1.0, 1.0);
        if expo.abs() < 0.001 {
            return thrust;
        }
        let disc = (1.0 - expo) * (1.0 - expo) + 4.0 * expo * self.lift_max * thrust;
        let v = if self.volt_ratio != 0.0 {
            self.volt_ratio
        } else {
            1.0
        };
        (((expo - 1.0) + disc.max(0.0).sqrt()) / (2.0 * expo * v)).clamp(0.0, 1.0)
    }

    /// One output cycle (`AP_MotorsMulticopter::output`): filter the
    /// demand over `dt`, update the lift from `resting_v`, scale by the
    /// compensation gain (and `extra_scale`, the PX4-style battery scale),
    /// note the limits, linearise and map into MOT_SPIN_MIN…MAX. Returns
    /// the ESC output, 0 when disarmed.
    pub(super) fn output(
        &mut self,
        p: &AutopilotParams,
        armed: bool,
        resting_v: f64,
        air_density_ratio: Option<f64>,
        extra_scale: f64,
        dt: f64,
    ) -> f64 {
        if armed {
            let a = lowpass_alpha(dt, self.cutoff_hz);
            self.throttle += a * (self.throttle_in - self.throttle);
            self.throttle = self.throttle.clamp(0.0, 1.0);
        } else {
            self.throttle = 0.0;
        }
        self.update_lift_max(p, resting_v, dt);
        if !armed {
            self.limits = ThrottleLimits {
                lower: true,
                upper: true,
            };
            return 0.0;
        }
        let gain = self.compensation_gain(air_density_ratio);
        let max = gain;
        let mut thrust = self.throttle * gain * extra_scale;
        self.limits = ThrottleLimits::default();
        if thrust <= 0.0 {
            thrust = 0.0;
            self.limits.lower = true;
        }
        if thrust >= max {
            thrust = max;
            self.limits.upper = true;
        }
        let curve = self.thrust_curve(p, thrust.clamp(0.0, 1.0));
        (p.mot_spin_min + (p.mot_spin_max - p.mot_spin_min) * curve).clamp(0.0, 1.0)
    }

    /// The battery part of the gain (1 / lift_max): what MOT_BAT_VOLT_MAX
    /// adds to the thrust, for the status.
    pub(super) fn battery_gain(&self) -> f64 {
        self.compensation_gain(None)
    }
}

/// `update_throttle_hover`: MOT_THST_HOVER follows the filtered demand
/// with a 10 s time constant, within [`HOVER_RANGE`].
pub(super) fn learn_hover(hover: f64, throttle: f64, dt: f64) -> f64 {
    (hover + dt / (dt + HOVER_LEARN_TC_S) * (throttle - hover)).clamp(HOVER_RANGE.0, HOVER_RANGE.1)
}

/// The air density at `altitude_amsl_m` over the sea-level standard, by
/// the ISA troposphere (what AP_Baro's density ratio is on a standard day).
pub(super) fn air_density_ratio(altitude_amsl_m: f64) -> f64 {
    let theta = (1.0 - altitude_amsl_m / 44_330.8).max(0.1);
    theta.powf(4.2559)
}

/// The resting-voltage estimate the classic fake uses: the terminal
/// voltage plus the sag BAT_R_INTERNAL (per cell) would cause.
pub(super) fn classic_resting_v(p: &AutopilotParams, s: &AutopilotSensors) -> f64 {
    s.battery_v + s.battery_a * p.bat_r_internal * f64::from(p.bat_n_cells)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arducopter() -> AutopilotParams {
        AutopilotParams::arducopter(0.4)
    }

    /// Runs the stage to steady state on fixed readings.
    fn settle(m: &mut Motors, p: &AutopilotParams, demand: f64, resting_v: f64) -> f64 {
        m.set_throttle_out(demand, POSCONTROL_THROTTLE_CUTOFF_HZ);
        let mut out = 0.0;
        for _ in 0..4000 {
            out = m.output(p, true, resting_v, None, 1.0, 0.0025);
        }
        out
    }

    #[test]
    fn the_thrust_curve_inverts_the_expo() {
        let p = arducopter();
        let mut m = Motors::IDLE;
        for demand in [0.1, 0.39, 0.6, 0.9] {
            let out = settle(&mut m, &p, demand, 16.8);
            // The ESC output back to the motor command, through the curve.
            let c = (out - 0.15) / 0.8;
            let thrust = 0.35 * c + 0.65 * c * c;
            assert!((thrust - demand).abs() < 1e-9, "{demand}: {thrust}");
        }
        // No thrust idles at MOT_SPIN_MIN; the limits say so.
        assert!((settle(&mut m, &p, -0.1, 16.8) - 0.15).abs() < 1e-12);
        assert!(m.limits().lower && !m.limits().upper);
        assert!((settle(&mut m, &p, 1.5, 16.8) - 0.95).abs() < 1e-12);
        assert!(m.limits().upper);
        // Classic defaults: the identity.
        let classic = AutopilotParams::default();
        let mut m = Motors::IDLE;
        m.set_throttle_out(0.37, 0.0);
        assert_eq!(m.output(&classic, true, 16.8, None, 1.0, 0.002), 0.37);
        // Disarmed: nothing out.
        assert_eq!(m.output(&classic, false, 16.8, None, 1.0, 0.002), 0.0);
    }

    #[test]
    fn voltage_compensation_raises_thrust_by_one_over_lift_max() {
        let p = AutopilotParams {
            mot_bat_volt_max: 16.8,
            mot_bat_volt_min: 13.2,
            ..arducopter()
        };
        let mut m = Motors::IDLE;
        let out = settle(&mut m, &p, 0.4, 14.0);
        let v = 14.0 / 16.8;
        let lift = v * 0.35 + 0.65 * v * v;
        assert!((m.battery_gain() - 1.0 / lift).abs() < 1e-6);
        // On the SITL motor at that voltage (thrust = Vs² · ((1 − e)c + e c²))
        // it recovers most of the sag, not all: the linear part of the curve
        // comes back only × Vs (ArduPilot's lift_max model); uncompensated
        // the thrust would be Vs² of it.
        let c = (out - 0.15) / 0.8;
        let thrust = v * v * (0.35 * c + 0.65 * c * c);
        let uncompensated = v * v;
        assert!((thrust / 0.4 - 0.918).abs() < 0.005, "{thrust}");
        assert!(uncompensated < 0.7);
        // Below MOT_BAT_VOLT_MIN it stops compensating further.
        let low = settle(&mut Motors::IDLE.clone(), &p, 0.4, 10.0);
        let floor = settle(&mut Motors::IDLE.clone(), &p, 0.4, 13.2);
        assert!((low - floor).abs() < 1e-9);
        // Thinner air asks for more.
        let mut m = Motors::IDLE;
        assert!((m.compensation_gain(Some(air_density_ratio(1000.0))) - 1.0 / 0.9075).abs() < 1e-3);
        m.lift_max = 0.0;
        assert_eq!(m.compensation_gain(None), 1.0);
    }

    #[test]
    fn the_throttle_filter_is_the_position_controllers() {
        let p = arducopter();
        let mut m = Motors::IDLE;
        m.set_throttle_out(0.5, POSCONTROL_THROTTLE_CUTOFF_HZ);
        let dt = 0.0025;
        // One time constant of 2 Hz: 80 ms.
        for _ in 0..32 {
            m.output(&p, true, 16.8, None, 1.0, dt);
        }
        let frac = m.throttle() / 0.5;
        assert!((0.6..0.67).contains(&frac), "{frac}");
        assert_eq!(m.throttle_in(), 0.5);
        let h = learn_hover(0.4, 0.5, 0.01);
        assert!((h - (0.4 + 0.01 / 10.01 * 0.1)).abs() < 1e-12);
        assert_eq!(learn_hover(0.6, 1.0, 100.0), HOVER_RANGE.1);
    }
}
