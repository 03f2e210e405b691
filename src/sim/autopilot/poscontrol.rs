//! ArduCopter's vertical position controller (the U axis of
//! libraries/AC_AttitudeControl/AC_PosControl.cpp) in SI units: a
//! kinematic input shaper turns the altitude (or climb-rate) target into a
//! jerk-limited path; `update_z_controller` then runs the cascade — the
//! square-root P on position (PSC_POSZ_P), P on climb rate (PSC_VELZ_*,
//! filtered), PID on acceleration (PSC_ACCZ_*) into thrust — plus the
//! MOT_THST_HOVER feed-forward.
//!
//! The parameters keep ArduPilot's units (cm, cm/s, cm/s², d%); they are
//! converted here: the velocity PID's gains are unit-free (cm → cm), its
//! IMAX is cm/s²; the acceleration PID maps cm/s² to d% (0.1 % of full
//! thrust), so in m/s² → thrust its gains are ×0.1 and IMAX ×0.001.

use super::AutopilotParams;
use super::pid::{P1d, Pid, PidGains};
use crate::control::shaping::{shape_pos_vel_accel, shape_vel_accel, update_pos_vel_accel};

/// POSCONTROL_OVERSPEED_GAIN_Z: how hard a path faster than the (new)
/// speed limit is brought back.
const OVERSPEED_GAIN_Z: f64 = 2.0;
/// The shaper's acceleration is never asked below −7.5 m/s² (the C++'s
/// `constrain_float(accel, 0, 750)` on the downward limit).
const ACCEL_DOWN_CAP_MPS2: f64 = 7.5;
const G: f64 = 9.80665;

/// What the controller reads of the vehicle: the EKF's altitude, climb
/// rate and vertical acceleration (gravity removed, up positive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct VerticalEstimate {
    pub altitude_m: f64,
    pub climb_mps: f64,
    pub accel_mps2: f64,
}

/// The kinematic limits a flight mode sets
/// (`set_max_speed_accel_U` and `set_correction_speed_accel_U`), SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ShapingLimits {
    /// Descent limit, m/s, negative.
    pub vel_down: f64,
    pub vel_up: f64,
    pub accel: f64,
}

impl ShapingLimits {
    /// ALT_HOLD's: PILOT_SPEED_DN (0: PILOT_SPEED_UP), PILOT_SPEED_UP,
    /// PILOT_ACCEL_Z.
    pub(super) fn pilot(p: &AutopilotParams) -> Self {
        let dn = if p.pilot_speed_dn_cms > 0.0 {
            p.pilot_speed_dn_cms
        } else {
            p.pilot_speed_up_cms
        };
        Self {
            vel_down: -dn / 100.0,
            vel_up: p.pilot_speed_up_cms / 100.0,
            accel: p.pilot_accel_z_cmss / 100.0,
        }
    }

    /// GUIDED's: WPNAV_SPEED_DN, WPNAV_SPEED_UP, WPNAV_ACCEL_Z.
    pub(super) fn guided(p: &AutopilotParams) -> Self {
        Self {
            vel_down: -p.wpnav_speed_dn_cms / 100.0,
            vel_up: p.wpnav_speed_up_cms / 100.0,
            accel: p.wpnav_accel_z_cmss / 100.0,
        }
    }
}

/// The U-axis controller's state.
#[derive(Debug, Clone)]
pub(super) struct PosControlU {
    /// The shaped path: `_pos_desired`, `_vel_desired`, `_accel_desired`.
    pos_desired: f64,
    vel_desired: f64,
    accel_desired: f64,
    /// `_vel_target`, `_accel_target` of the last update.
    vel_target: f64,
    accel_target: f64,
    p_pos: P1d,
    pid_vel: Pid,
    pid_accel: Pid,
    /// PSC_ACCZ_IMAX as raised to the hover throttle, thrust fraction.
    accel_imax: f64,
    /// `_limit_vector.z`: +1 thrust saturated high, −1 low, 0 free.
    limit: f64,
    limits: ShapingLimits,
    jerk_max: f64,
    /// Whether it ran in the last step (`is_active_U`).
    active: bool,
    ran: bool,
}

impl PosControlU {
    pub(super) fn new(p: &AutopilotParams) -> Self {
        let mut c = Self {
            pos_desired: 0.0,
            vel_desired: 0.0,
            accel_desired: 0.0,
            vel_target: 0.0,
            accel_target: 0.0,
            p_pos: P1d::default(),
            pid_vel: Pid::default(),
            pid_accel: Pid::default(),
            accel_imax: p.psc_accz_imax * 0.001,
            limit: 0.0,
            limits: ShapingLimits::guided(p),
            jerk_max: p.psc_jerk_z,
            active: false,
            ran: false,
        };
        c.set_limits(p, ShapingLimits::guided(p));
        c
    }

    fn vel_gains(p: &AutopilotParams) -> PidGains {
        PidGains {
            kp: p.psc_velz_p,
            ki: p.psc_velz_i,
            kd: p.psc_velz_d,
            kff: p.psc_velz_ff,
            imax: p.psc_velz_imax / 100.0,
            filt_t_hz: 0.0,
            filt_e_hz: p.psc_velz_flte,
            filt_d_hz: p.psc_velz_fltd,
        }
    }

    fn accel_gains(&self, p: &AutopilotParams) -> PidGains {
        PidGains {
            kp: p.psc_accz_p * 0.1,
            ki: p.psc_accz_i * 0.1,
            kd: p.psc_accz_d * 0.1,
            kff: p.psc_accz_ff * 0.1,
            imax: self.accel_imax,
            filt_t_hz: p.psc_accz_fltt,
            filt_e_hz: p.psc_accz_flte,
            filt_d_hz: p.psc_accz_fltd,
        }
    }

    /// `set_max_speed_accel_U` and `set_correction_speed_accel_U`: the
    /// mode's speeds and acceleration; the jerk is PSC_JERK_Z, no more than
    /// the acceleration PID's filters can follow.
    pub(super) fn set_limits(&mut self, p: &AutopilotParams, limits: ShapingLimits) {
        self.limits = limits;
        let mut jerk = p.psc_jerk_z;
        let a = G.min(limits.accel);
        for hz in [p.psc_accz_fltt, p.psc_accz_flte] {
            if hz > 0.0 {
                jerk = jerk.min(a * (2.0 * std::f64::consts::PI * hz) / 5.0);
            }
        }
        self.jerk_max = jerk;
        self.p_pos
            .set_limits(p.psc_posz_p, limits.vel_down, limits.vel_up, limits.accel);
    }

    /// `init_U_controller`: the path starts where the vehicle is, moving as
    /// it moves; the acceleration integrator takes the thrust now flown
    /// (`throttle_in`) less the hover feed-forward, so the hand-over is
    /// bumpless.
    pub(super) fn init(&mut self, p: &AutopilotParams, est: &VerticalEstimate, throttle_in: f64) {
        self.pos_desired = est.altitude_m;
        self.vel_desired = est.climb_mps;
        self.vel_target = est.climb_mps;
        self.pid_vel.reset_filter();
        self.pid_vel.set_integrator(0.0, f64::MAX);
        let a = self.limits.accel;
        self.accel_desired = est.accel_mps2.clamp(-a, a);
        self.accel_target = self.accel_desired;
        self.pid_accel.reset_filter();
        self.accel_imax = self.accel_imax.max(p.mot_thst_hover);
        self.pid_accel
            .set_integrator(throttle_in - p.mot_thst_hover, self.accel_imax);
        self.active = true;
    }

    /// Whether it ran in the last step (ArduPilot's `is_active_U`): a mode
    /// change then keeps its state.
    pub(super) fn is_active(&self) -> bool {
        self.active || self.ran
    }

    /// Whether it has run in the current step.
    pub(super) fn is_running(&self) -> bool {
        self.ran
    }

    /// Marks the start of a step: whatever ran last step is the history.
    pub(super) fn begin_step(&mut self) {
        self.active = self.ran;
        self.ran = false;
    }

    /// The shaped path's altitude, m.
    pub(super) fn pos_desired(&self) -> f64 {
        self.pos_desired
    }

    /// The shaped path's climb rate, m/s (hover learning waits for 0).
    pub(super) fn vel_desired(&self) -> f64 {
        self.vel_desired
    }

    /// The acceleration integrator, thrust fraction.
    pub(super) fn accel_integrator(&self) -> f64 {
        self.pid_accel.integrator()
    }

    /// The acceleration limits for the path (more if over speed, as
    /// AC_PosControl's `input_pos_vel_accel_z` allows).
    fn accel_limits(&self) -> (f64, f64) {
        let mut accel = self.limits.accel;
        if self.vel_desired < self.limits.vel_down && self.limits.vel_down != 0.0 {
            accel *= OVERSPEED_GAIN_Z * self.vel_desired / self.limits.vel_down;
        }
        if self.vel_desired > self.limits.vel_up && self.limits.vel_up != 0.0 {
            accel *= OVERSPEED_GAIN_Z * self.vel_desired / self.limits.vel_up;
        }
        (-accel.clamp(0.0, ACCEL_DOWN_CAP_MPS2), accel)
    }

    /// `input_pos_vel_accel_U(pos, 0, 0)`: moves the path one step towards
    /// the altitude `target_m`.
    pub(super) fn input_pos(&mut self, target_m: f64, dt: f64) {
        let (accel_min, accel_max) = self.accel_limits();
        update_pos_vel_accel(
            &mut self.pos_desired,
            &mut self.vel_desired,
            self.accel_desired,
            dt,
            self.limit,
            self.p_pos.error(),
            self.pid_vel.error(),
        );
        shape_pos_vel_accel(
            target_m,
            0.0,
            0.0,
            self.pos_desired,
            self.vel_desired,
            &mut self.accel_desired,
            self.limits.vel_down,
            self.limits.vel_up,
            accel_min,
            accel_max,
            self.jerk_max,
            dt,
            false,
        );
    }

    /// `input_vel_accel_U(climb, 0)` (`set_pos_target_U_from_climb_rate`):
    /// moves the path one step towards climbing at `climb_mps`.
    pub(super) fn input_vel(&mut self, climb_mps: f64, dt: f64) {
        let (accel_min, accel_max) = self.accel_limits();
        update_pos_vel_accel(
            &mut self.pos_desired,
            &mut self.vel_desired,
            self.accel_desired,
            dt,
            self.limit,
            self.p_pos.error(),
            self.pid_vel.error(),
        );
        let climb = climb_mps.clamp(self.limits.vel_down, self.limits.vel_up);
        shape_vel_accel(
            climb,
            0.0,
            self.vel_desired,
            &mut self.accel_desired,
            accel_min,
            accel_max,
            self.jerk_max,
            dt,
            false,
        );
    }

    /// `update_U_controller`: the cascade on the shaped path; returns the
    /// thrust demand (before the throttle filter). `lower` and `upper` are
    /// the motors' saturation of the last output.
    pub(super) fn update(
        &mut self,
        p: &AutopilotParams,
        est: &VerticalEstimate,
        lower: bool,
        upper: bool,
        dt: f64,
    ) -> f64 {
        self.ran = true;
        // Position: square-root P, target pulled in within the speed limits.
        let mut pos_target = self.pos_desired;
        let mut vel_target =
            self.p_pos
                .update_all(p.psc_posz_p, &mut pos_target, est.altitude_m, dt);
        self.pos_desired = pos_target;
        vel_target += self.vel_desired;
        self.vel_target = vel_target;
        // Velocity: P (and I, D, FF if set) on the filtered error.
        let vg = Self::vel_gains(p);
        let mut accel_target =
            self.pid_vel
                .update_basic(&vg, vel_target, est.climb_mps, dt, lower, upper);
        accel_target += self.accel_desired;
        self.accel_target = accel_target;
        // Acceleration: PID into thrust; its IMAX at least the hover thrust.
        if p.mot_thst_hover > self.accel_imax {
            self.accel_imax = p.mot_thst_hover;
        }
        let ag = self.accel_gains(p);
        let mut thrust =
            self.pid_accel
                .update_full(&ag, accel_target, est.accel_mps2, dt, lower || upper);
        thrust += self.pid_accel.ff(&ag);
        thrust += p.mot_thst_hover;
        self.limit = if upper {
            1.0
        } else if lower {
            -1.0
        } else {
            0.0
        };
        thrust
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit-mass vertical point driven by the controller's thrust through
    /// a hover feed-forward that is exactly right: thrust 0.4 hovers.
    fn fly(c: &mut PosControlU, p: &AutopilotParams, target: f64, seconds: f64) -> Vec<(f64, f64)> {
        let dt = 0.0025;
        let hover = p.mot_thst_hover;
        let (mut alt, mut climb, mut accel) = (10.0, 0.0, 0.0);
        let mut out = Vec::new();
        for _ in 0..(seconds / dt) as usize {
            c.begin_step();
            c.input_pos(target, dt);
            let est = VerticalEstimate {
                altitude_m: alt,
                climb_mps: climb,
                accel_mps2: accel,
            };
            let thrust = c.update(p, &est, false, false, dt);
            accel = (thrust / hover - 1.0) * G;
            climb += accel * dt;
            alt += climb * dt;
            out.push((alt, c.pos_desired()));
        }
        out
    }

    #[test]
    fn a_2_m_guided_step_follows_the_shaped_path() {
        let p = AutopilotParams::arducopter(0.4);
        let mut c = PosControlU::new(&p);
        c.set_limits(&p, ShapingLimits::guided(&p));
        let est = VerticalEstimate {
            altitude_m: 10.0,
            climb_mps: 0.0,
            accel_mps2: 0.0,
        };
        c.init(&p, &est, 0.4);
        assert_eq!(c.accel_integrator(), 0.0);
        let run = fly(&mut c, &p, 12.0, 15.0);
        let (end, _) = *run.last().unwrap();
        assert!((end - 12.0).abs() < 0.01, "{end}");
        let iae: f64 = run
            .iter()
            .take(4000)
            .map(|(a, _)| (12.0 - a).abs() * 0.0025)
            .sum();
        // The shaped path (1 m/s², 5 m/s³, braking at half of it) and the
        // cascade's lag.
        assert!((3.0..4.0).contains(&iae), "{iae}");
        let over = run.iter().map(|(a, _)| a - 12.0).fold(f64::MIN, f64::max);
        assert!(over < 0.1, "{over}");
    }

    #[test]
    fn speed_limits_bound_the_path_and_init_is_bumpless() {
        let p = AutopilotParams::arducopter(0.4);
        let mut c = PosControlU::new(&p);
        c.set_limits(&p, ShapingLimits::guided(&p));
        let est = VerticalEstimate {
            altitude_m: 10.0,
            climb_mps: 0.0,
            accel_mps2: 0.0,
        };
        c.init(&p, &est, 0.55);
        // The integrator takes the thrust being flown: the first output is it.
        c.begin_step();
        c.input_pos(10.0, 0.0025);
        let first = c.update(&p, &est, false, false, 0.0025);
        assert!((first - 0.55).abs() < 1e-3, "{first}");
        // A long descent never goes faster than WPNAV_SPEED_DN.
        let mut c = PosControlU::new(&p);
        c.set_limits(&p, ShapingLimits::guided(&p));
        c.init(&p, &est, 0.4);
        let run = fly(&mut c, &p, 0.0, 6.0);
        let mut fastest = 0.0f64;
        for w in run.windows(2) {
            fastest = fastest.max((w[0].1 - w[1].1) / 0.0025);
        }
        assert!(fastest <= 1.5 + 1e-6 && fastest > 1.4, "{fastest}");
        // ALT_HOLD's limits: PILOT_SPEED_DN 0 means PILOT_SPEED_UP.
        let l = ShapingLimits::pilot(&p);
        assert_eq!((l.vel_down, l.vel_up, l.accel), (-2.5, 2.5, 2.5));
    }
}
