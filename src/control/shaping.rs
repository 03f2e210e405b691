//! ArduPilot's kinematic input shaping and square-root controller
//! (libraries/AP_Math/control.cpp), one axis, in SI units: the jerk- and
//! acceleration-limited path the position controller is asked to follow,
//! so that an altitude step becomes a trajectory the vehicle can fly.
//! socpilot's cascaded altitude loop flies its set-point steps on it, and
//! the simulator's ArduCopter flies its own.
//!
//! Written from the C++ as ArduCopter 4.7 has it (`sqrt_controller`,
//! `inv_sqrt_controller`, `shape_accel`, `shape_vel_accel`,
//! `shape_pos_vel_accel`, `update_vel_accel`, `update_pos_vel_accel`;
//! `shape_pos_vel_accel` brakes at half the acceleration limit, before the
//! 2026 rewrite of ArduPilot PR 31848 that brakes at the full limit),
//! keeping their arguments and branch structure so the two can be read
//! side by side.

/// ArduPilot's `calc_lowpass_alpha_dt` (AP_Math/AP_Math.cpp): the weight of
/// a new sample in a first-order low-pass at `cutoff_hz` sampled every
/// `dt` s; 1 (no filtering) for a zero cut-off.
pub fn lowpass_alpha(dt: f64, cutoff_hz: f64) -> f64 {
    if !(dt.is_finite() && cutoff_hz.is_finite()) || dt < 0.0 || cutoff_hz < 0.0 {
        return 1.0;
    }
    if cutoff_hz == 0.0 {
        return 1.0;
    }
    if dt == 0.0 {
        return 0.0;
    }
    let rc = 1.0 / (2.0 * std::f64::consts::PI * cutoff_hz);
    dt / (dt + rc)
}

/// `sqrt_controller`: a P controller near the set-point that becomes
/// sqrt(2·a·Δ) beyond `second_ord_lim / p²`, so the rate it asks for can be
/// stopped within the second-order limit; clamped so the last step does not
/// overshoot the error.
pub fn sqrt_controller(error: f64, p: f64, second_ord_lim: f64, dt: f64) -> f64 {
    let correction_rate = if second_ord_lim <= 0.0 {
        error * p
    } else if p == 0.0 {
        if error > 0.0 {
            (2.0 * second_ord_lim * error).max(0.0).sqrt()
        } else if error < 0.0 {
            -(2.0 * second_ord_lim * -error).max(0.0).sqrt()
        } else {
            0.0
        }
    } else {
        let linear_dist = second_ord_lim / (p * p);
        if error > linear_dist {
            (2.0 * second_ord_lim * (error - linear_dist / 2.0))
                .max(0.0)
                .sqrt()
        } else if error < -linear_dist {
            -(2.0 * second_ord_lim * (-error - linear_dist / 2.0))
                .max(0.0)
                .sqrt()
        } else {
            error * p
        }
    };
    if dt > 0.0 {
        correction_rate.clamp(-error.abs() / dt, error.abs() / dt)
    } else {
        correction_rate
    }
}

/// `inv_sqrt_controller`: the error at which [`sqrt_controller`] asks for
/// `output` (used to turn speed limits into position-error limits).
pub fn inv_sqrt_controller(output: f64, p: f64, d_max: f64) -> f64 {
    if d_max > 0.0 && p == 0.0 {
        return output * output / (2.0 * d_max);
    }
    if d_max <= 0.0 && p != 0.0 {
        return output / p;
    }
    if d_max <= 0.0 && p == 0.0 {
        return 0.0;
    }
    let linear_velocity = d_max / p;
    if output.abs() < linear_velocity {
        return output / p;
    }
    let linear_dist = d_max / (p * p);
    let stopping_dist = linear_dist * 0.5 + output * output / (2.0 * d_max);
    if output > 0.0 {
        stopping_dist
    } else {
        -stopping_dist
    }
}

/// `shape_accel`: moves `accel` towards `accel_desired` by at most
/// `jerk_max · dt`.
pub fn shape_accel(accel_desired: f64, accel: &mut f64, jerk_max: f64, dt: f64) {
    if jerk_max <= 0.0 || dt <= 0.0 {
        return;
    }
    let delta = (accel_desired - *accel).clamp(-jerk_max * dt, jerk_max * dt);
    *accel += delta;
}

/// `shape_vel_accel`: the jerk-limited acceleration that takes `vel` to
/// `vel_desired` (with `accel_desired` fed forward).
#[allow(clippy::too_many_arguments)] // the C++ signature, kept to read side by side
pub fn shape_vel_accel(
    vel_desired: f64,
    accel_desired: f64,
    vel: f64,
    accel: &mut f64,
    accel_min: f64,
    accel_max: f64,
    jerk_max: f64,
    dt: f64,
    limit_total_accel: bool,
) {
    if accel_min >= 0.0 || accel_max <= 0.0 || jerk_max <= 0.0 {
        return;
    }
    let vel_error = vel_desired - vel;
    let kpa = if vel_error > 0.0 {
        jerk_max / accel_max
    } else {
        jerk_max / -accel_min
    };
    let mut accel_target = sqrt_controller(vel_error, kpa, jerk_max, dt);
    accel_target = accel_target.clamp(accel_min, accel_max);
    accel_target += accel_desired;
    if limit_total_accel {
        accel_target = accel_target.clamp(accel_min, accel_max);
    }
    shape_accel(accel_target, accel, jerk_max, dt);
}

/// `shape_pos_vel_accel`: the jerk-limited acceleration that takes `pos`
/// (moving at `vel`) to `pos_desired` within the speed and acceleration
/// limits (zero speed limits are off): a square-root velocity from the
/// position error, braking at half the acceleration limit, then
/// [`shape_vel_accel`] to that velocity.
#[allow(clippy::too_many_arguments)] // the C++ signature, kept to read side by side
pub fn shape_pos_vel_accel(
    pos_desired: f64,
    vel_desired: f64,
    accel_desired: f64,
    pos: f64,
    vel: f64,
    accel: &mut f64,
    vel_min: f64,
    vel_max: f64,
    accel_min: f64,
    accel_max: f64,
    jerk_max: f64,
    dt: f64,
    limit_total: bool,
) {
    if vel_min > 0.0 || vel_max < 0.0 || accel_min >= 0.0 || accel_max <= 0.0 || jerk_max <= 0.0 {
        return;
    }
    let pos_error = pos_desired - pos;
    // The braking side's limit: the acceleration opposes the error.
    let (accel_tc_max, kpv) = if pos_error > 0.0 {
        (-0.5 * accel_min, 0.5 * jerk_max / -accel_min)
    } else {
        (0.5 * accel_max, 0.5 * jerk_max / accel_max)
    };
    let mut vel_target = sqrt_controller(pos_error, kpv, accel_tc_max, dt);
    if vel_min < 0.0 || vel_max > 0.0 {
        vel_target = vel_target.clamp(vel_min, vel_max);
    }
    vel_target += vel_desired;
    if limit_total {
        vel_target = vel_target.clamp(vel_min, vel_max);
    }
    shape_vel_accel(
        vel_target,
        accel_desired,
        vel,
        accel,
        accel_min,
        accel_max,
        jerk_max,
        dt,
        limit_total,
    );
}

/// `update_vel_accel`: integrates the velocity by `accel·dt`, except in the
/// direction of an active `limit` when that would grow the error.
pub fn update_vel_accel(vel: &mut f64, accel: f64, dt: f64, limit: f64, vel_error: f64) {
    let mut delta_vel = accel * dt;
    if delta_vel * limit > 0.0 && vel_error * limit > 0.0 {
        if *vel * limit < 0.0 {
            delta_vel = delta_vel.clamp(-vel.abs(), vel.abs());
        } else {
            delta_vel = 0.0;
        }
    }
    *vel += delta_vel;
}

/// `update_pos_vel_accel`: integrates position and velocity, with the same
/// limit handling.
pub fn update_pos_vel_accel(
    pos: &mut f64,
    vel: &mut f64,
    accel: f64,
    dt: f64,
    limit: f64,
    pos_error: f64,
    vel_error: f64,
) {
    let mut delta_pos = *vel * dt + accel * 0.5 * dt * dt;
    if delta_pos * limit > 0.0 && pos_error * limit > 0.0 {
        delta_pos = 0.0;
    }
    *pos += delta_pos;
    update_vel_accel(vel, accel, dt, limit, vel_error);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sqrt_controller_is_linear_near_the_target_and_sqrt_beyond() {
        // p = 1, a = 1: linear within 1 m.
        assert!((sqrt_controller(0.5, 1.0, 1.0, 0.0) - 0.5).abs() < 1e-12);
        let far = sqrt_controller(3.0, 1.0, 1.0, 0.0);
        assert!((far - (2.0f64 * (3.0 - 0.5)).sqrt()).abs() < 1e-12);
        assert_eq!(sqrt_controller(-3.0, 1.0, 1.0, 0.0), -far);
        // Continuous at the switch, and never past the error in one step.
        let at = sqrt_controller(1.0, 1.0, 1.0, 0.0);
        assert!((at - 1.0).abs() < 1e-12);
        assert!((sqrt_controller(0.001, 200.0, 1000.0, 0.01) - 0.1).abs() < 1e-12);
        // The inverse gives the error back.
        for e in [0.2, 0.9, 1.5, 4.0] {
            let v = sqrt_controller(e, 1.0, 1.0, 0.0);
            assert!((inv_sqrt_controller(v, 1.0, 1.0) - e).abs() < 1e-9, "{e}");
        }
    }

    /// The shaped path of a 2 m step at ArduCopter's guided defaults (1 m/s²,
    /// 5 m/s³, 2.5 m/s up): reaches the target without overshoot, within
    /// the limits.
    #[test]
    fn a_shaped_step_respects_its_limits() {
        let dt = 1.0 / 400.0;
        let (mut pos, mut vel, mut accel) = (10.0, 0.0, 0.0);
        let (mut max_v, mut max_a, mut max_pos) = (0.0f64, 0.0f64, 0.0f64);
        let mut prev_accel = 0.0;
        let mut max_jerk = 0.0f64;
        for _ in 0..(10.0 / dt) as usize {
            update_pos_vel_accel(&mut pos, &mut vel, accel, dt, 0.0, 0.0, 0.0);
            shape_pos_vel_accel(
                12.0, 0.0, 0.0, pos, vel, &mut accel, -1.5, 2.5, -1.0, 1.0, 5.0, dt, false,
            );
            max_v = max_v.max(vel.abs());
            max_a = max_a.max(accel.abs());
            max_pos = max_pos.max(pos);
            max_jerk = max_jerk.max((accel - prev_accel).abs() / dt);
            prev_accel = accel;
        }
        assert!((pos - 12.0).abs() < 1e-3, "{pos}");
        // The small overshoot ArduPilot PR 31848 later removed.
        assert!(max_pos < 12.0 + 0.02, "{max_pos}");
        assert!(max_a <= 1.0 + 1e-9 && max_a > 0.5, "{max_a}");
        assert!(max_jerk <= 5.0 + 1e-6, "{max_jerk}");
        // Braking at half the limit: slower than a triangle at 1 m/s².
        assert!(max_v > 0.8 && max_v < 1.2, "{max_v}");
    }

    #[test]
    fn limits_stop_the_path_growing_the_error() {
        // Limited upwards with a positive error: neither moves up.
        let (mut pos, mut vel) = (0.0, 1.0);
        update_pos_vel_accel(&mut pos, &mut vel, 1.0, 0.1, 1.0, 1.0, 1.0);
        assert_eq!((pos, vel), (0.0, 1.0));
        // Moving against the limit: the velocity may fall back to zero.
        let mut vel = -0.05;
        update_vel_accel(&mut vel, 1.0, 0.1, 1.0, 1.0);
        assert_eq!(vel, 0.0);
        assert_eq!(lowpass_alpha(0.01, 0.0), 1.0);
        let a = lowpass_alpha(0.01, 5.0);
        assert!((a - 0.01 / (0.01 + 1.0 / (10.0 * std::f64::consts::PI))).abs() < 1e-12);
    }
}
