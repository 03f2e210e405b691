//! The physics step: who decides the throttle (pilot stick, RC override,
//! guided set-point or its own altitude loop), the altitude loop itself —
//! the classic fake's PID plus the MOT_THST_HOVER feed-forward, or
//! ArduCopter's AC_PosControl cascade ([`super::poscontrol`]) — the hover
//! learner, and the ESC output after the motor stage ([`super::motors`]).

use super::commands::GuidedSetpoint;
use super::modes::LANDED_ALTITUDE_M;
use super::motors::{POSCONTROL_THROTTLE_CUTOFF_HZ, air_density_ratio, classic_resting_v};
use super::poscontrol::{ShapingLimits, VerticalEstimate};
use super::{AutopilotCore, AutopilotSensors, ThrottleSource};
use crate::link::messages::CopterMode;
use crate::units::Seconds;

pub use super::motors::HOVER_RANGE;

/// ArduCopter's hover learner waits for a level, steady hover: the shaped
/// path still (is_zero on its climb rate, FLT_EPSILON in m/s here) and the
/// measured climb below 0.6 m/s (Copter::update_throttle_hover).
const LEARN_PATH_STILL_MPS: f64 = 1.2e-7;
const LEARN_CLIMB_MAX_MPS: f64 = 0.6;

/// What the own loop is asked to follow this step.
#[derive(Debug, Clone, Copy, PartialEq)]
enum LoopInput {
    /// Fly to the altitude target (the scenario's, or where it was engaged).
    Altitude,
    /// Climb at this rate, m/s (an ALT_HOLD stick, a guided climb rate).
    ClimbRate(f64),
}

impl AutopilotCore {
    /// Advances the autopilot by `dt` seconds to `now` with the world's
    /// `sensors`; returns the ESC output, 0–1. Non-finite sensor values
    /// keep the previous ones; a non-finite or negative `dt` counts as no
    /// time.
    pub fn step(&mut self, now: Seconds, dt: f64, sensors: &AutopilotSensors) -> f64 {
        let now = self.clock(now);
        let dt = if dt.is_finite() && dt > 0.0 { dt } else { 0.0 };
        self.read_sensors(sensors);
        self.battery.count(&self.sensors, dt);
        self.power_module
            .step(dt, self.sensors.battery_v, self.sensors.battery_a);
        self.pos.begin_step();

        // PX4's offboard loss, take-off end, landing, battery failsafe.
        self.px4_step(now);
        // BATT_MONITOR = 29: the script, the monitor, the battery failsafe.
        self.scripting_battery_step(now);
        // Expire set-points and overrides (PX4 has no GUID_TIMEOUT).
        if let Some((_, at)) = self.guided
            && self.px4.is_none()
            && now - at > self.params.guid_timeout_s
        {
            tracing::debug!("guided set-point timed out: holding altitude");
            self.guided = None;
            if self.source == ThrottleSource::Guided {
                self.engage_own_loop();
            }
        }
        if self.rc_override.is_some() && self.rc_override_active(now).is_none() {
            tracing::debug!("RC override timed out");
            self.rc_override = None;
        }

        let (demand, source) = if !self.armed {
            self.integral = 0.0;
            self.target_m = self.sensors.altitude_m;
            (0.0, ThrottleSource::Disarmed)
        } else {
            match self.mode {
                CopterMode::Stabilize => match self.rc_override_active(now) {
                    Some(t) => (t, ThrottleSource::RcOverride),
                    None => (self.pilot_throttle, ThrottleSource::Pilot),
                },
                CopterMode::AltHold => {
                    let descent = self.px4_descent().or(self.failsafe_descent(now));
                    let input = match (descent, self.rc_override_active(now)) {
                        (Some(descent), _) => LoopInput::ClimbRate(descent),
                        (None, Some(stick)) => LoopInput::ClimbRate(self.stick_climb_rate(stick)),
                        (None, None) => LoopInput::Altitude,
                    };
                    (self.own_loop(input, dt), ThrottleSource::OwnLoop)
                }
                CopterMode::Guided | CopterMode::GuidedNoGps => match self.guided {
                    Some((GuidedSetpoint::Thrust(t), _)) => (t, ThrottleSource::Guided),
                    Some((GuidedSetpoint::ClimbRate(c), _)) => (
                        self.own_loop(LoopInput::ClimbRate(c), dt),
                        ThrottleSource::Guided,
                    ),
                    None => (
                        self.own_loop(LoopInput::Altitude, dt),
                        ThrottleSource::OwnLoop,
                    ),
                },
            }
        };
        self.source = source;
        // The position controller filters its throttle at 2 Hz; the pilot's
        // stick and a guided thrust go through unfiltered (PILOT_THR_FILT 0).
        let cutoff = if self.params.is_arducopter()
            && self.pos.is_running()
            && source != ThrottleSource::Disarmed
        {
            POSCONTROL_THROTTLE_CUTOFF_HZ
        } else {
            0.0
        };
        self.motors.set_throttle_out(demand, cutoff);

        let (resting_v, density) = if self.params.is_arducopter() {
            let amsl = self.config.home_amsl_m + self.sensors.altitude_m;
            (self.battery.resting_v(), Some(air_density_ratio(amsl)))
        } else {
            (classic_resting_v(&self.params, &self.sensors), None)
        };
        let px4 = self.battery.px4_scale(&self.params, &self.sensors);
        let out = self
            .motors
            .output(&self.params, self.armed, resting_v, density, px4, dt);
        self.demand = self.motors.throttle();
        self.learn_hover(dt);
        self.gain = px4 * self.motors.battery_gain();
        self.throttle = out;
        self.throttle
    }

    fn read_sensors(&mut self, s: &AutopilotSensors) {
        let keep = |new: f64, old: f64| if new.is_finite() { new } else { old };
        self.sensors = AutopilotSensors {
            altitude_m: keep(s.altitude_m, self.sensors.altitude_m),
            climb_rate_mps: keep(s.climb_rate_mps, self.sensors.climb_rate_mps),
            accel_up_mps2: keep(s.accel_up_mps2, self.sensors.accel_up_mps2),
            battery_v: keep(s.battery_v, self.sensors.battery_v),
            battery_a: keep(s.battery_a, self.sensors.battery_a),
        };
    }

    pub(super) fn estimate(&self) -> VerticalEstimate {
        VerticalEstimate {
            altitude_m: self.sensors.altitude_m,
            climb_mps: self.sensors.climb_rate_mps,
            accel_mps2: self.sensors.accel_up_mps2,
        }
    }

    /// Hands the throttle to the own loop without a bump: hold the current
    /// altitude. The classic loop back-computes its integrator so the
    /// output starts at the current demand; ArduCopter's controller is
    /// initialised as `init_U_controller` does (kept as it is if it was
    /// already running, as a mode change from GUIDED to ALT_HOLD does).
    /// From stopped motors both start from zero thrust.
    pub(super) fn engage_own_loop(&mut self) {
        self.target_m = self.sensors.altitude_m;
        let running = self.armed && self.source != ThrottleSource::Disarmed;
        if self.params.is_arducopter() {
            if !(running && self.pos.is_active()) {
                let thrust = if running {
                    self.motors.throttle_in()
                } else {
                    0.0
                };
                let est = self.estimate();
                self.pos.init(&self.params, &est, thrust);
            }
            return;
        }
        let imax = self.params.alt_imax;
        self.integral = if running {
            let d = -self.params.alt_d * self.sensors.climb_rate_mps;
            (self.demand - self.params.mot_thst_hover - d).clamp(-imax, imax)
        } else {
            0.0
        };
    }

    /// The climb rate an ALT_HOLD throttle stick asks for: ±10 % dead band
    /// around mid-stick, PILOT_SPEED_UP at the ends.
    fn stick_climb_rate(&self, stick: f64) -> f64 {
        let speed = self.params.pilot_speed_up_cms / 100.0;
        if stick > 0.6 {
            speed * (stick - 0.6) / 0.4
        } else if stick < 0.4 {
            speed * (stick - 0.4) / 0.4
        } else {
            0.0
        }
    }

    /// The own loop's thrust demand this step.
    fn own_loop(&mut self, input: LoopInput, dt: f64) -> f64 {
        if self.params.is_arducopter() {
            return self.arducopter_loop(input, dt);
        }
        if let LoopInput::ClimbRate(c) = input {
            self.target_m += c * dt;
        }
        self.classic_loop(dt)
    }

    /// ArduCopter: the mode's shaping limits (ALT_HOLD the pilot's, GUIDED
    /// the waypoint navigator's), the path moved towards the input, then
    /// `update_U_controller`.
    fn arducopter_loop(&mut self, input: LoopInput, dt: f64) -> f64 {
        let limits = if self.mode == CopterMode::AltHold {
            ShapingLimits::pilot(&self.params)
        } else {
            ShapingLimits::guided(&self.params)
        };
        let est = self.estimate();
        if !self.pos.is_active() {
            let thrust = self.motors.throttle_in();
            self.pos.init(&self.params, &est, thrust);
        }
        self.pos.set_limits(&self.params, limits);
        match input {
            LoopInput::Altitude => self.pos.input_pos(self.target_m, dt),
            LoopInput::ClimbRate(c) => {
                self.pos.input_vel(c, dt);
                self.target_m = self.pos.pos_desired();
            }
        }
        let lim = self.motors.limits();
        self.pos
            .update(&self.params, &est, lim.lower, lim.upper, dt)
    }

    /// The classical altitude loop: PID on the altitude error, derivative on
    /// the measured climb rate, plus the constant feed-forward
    /// MOT_THST_HOVER; conditional integration against wind-up.
    fn classic_loop(&mut self, dt: f64) -> f64 {
        let p = &self.params;
        let e = self.target_m - self.sensors.altitude_m;
        let prop = p.alt_p * e;
        let deriv = -p.alt_d * self.sensors.climb_rate_mps;
        let ff = p.mot_thst_hover;
        let candidate = (self.integral + p.alt_i * e * dt).clamp(-p.alt_imax, p.alt_imax);
        let u = ff + prop + candidate + deriv;
        let winding =
            (u > 1.0 && candidate > self.integral) || (u < 0.0 && candidate < self.integral);
        if !winding {
            self.integral = candidate;
        }
        (ff + prop + self.integral + deriv).clamp(0.0, 1.0)
    }

    /// MOT_HOVER_LEARN: MOT_THST_HOVER follows the thrust demand with a
    /// 10 s time constant. ArduCopter learns only while its position
    /// controller flies a still path in a steady hover (not in STABILIZE,
    /// not on a guided thrust); the classic fake in any steady hover of its
    /// own loop or a guided set-point.
    fn learn_hover(&mut self, dt: f64) {
        if self.params.mot_hover_learn == 0 || dt <= 0.0 || !self.armed {
            return;
        }
        let flying = self.sensors.altitude_m > LANDED_ALTITUDE_M;
        let steady = if self.params.is_arducopter() {
            flying
                && self.pos.is_running()
                && self.pos.vel_desired().abs() < LEARN_PATH_STILL_MPS
                && self.sensors.climb_rate_mps.abs() < LEARN_CLIMB_MAX_MPS
                && self.demand > 0.0
        } else {
            flying
                && matches!(
                    self.source,
                    ThrottleSource::OwnLoop | ThrottleSource::Guided
                )
                && self.sensors.climb_rate_mps.abs() < LEARN_CLIMB_MAX_MPS
        };
        if steady {
            self.params.mot_thst_hover =
                super::motors::learn_hover(self.params.mot_thst_hover, self.demand, dt);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages as msgs;
    use crate::sim::autopilot::test_rig::*;
    use mavlink::dialects::common::MavMessage;

    #[test]
    fn guided_falls_back_to_its_own_loop_after_guid_timeout() {
        let mut rig = Rig::hovering(5.0);
        rig.core
            .set_param(&msgs::params::GUID_OPTIONS, 8.0)
            .unwrap();
        rig.core.set_mode(Seconds(rig.t), CopterMode::GuidedNoGps);
        // A companion flies it at a hover-ish thrust, then goes silent.
        let hover = rig.core.throttle() as f32;
        rig.run_sending(5.0, COMPANION, &thrust_msg(hover));
        let alt = rig.plant.altitude_m;
        let last = rig.core.throttle();
        rig.run(2.9);
        assert_eq!(
            rig.core.throttle_source(),
            ThrottleSource::Guided,
            "within GUID_TIMEOUT"
        );
        assert_eq!(rig.core.throttle(), last);
        rig.run(0.2);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
        // Bumpless, and it holds where it was.
        assert!(
            (rig.core.throttle() - last).abs() < 0.02,
            "{} -> {}",
            last,
            rig.core.throttle()
        );
        rig.run(20.0);
        assert!((rig.plant.altitude_m - rig.core.altitude_target()).abs() < 0.1);
        assert!(
            (rig.core.altitude_target() - alt).abs() < 0.5,
            "{alt} {}",
            rig.core.altitude_target()
        );
        // GUID_TIMEOUT is a parameter.
        rig.core
            .set_param(&msgs::params::GUID_TIMEOUT, 0.5)
            .unwrap();
        rig.run_sending(1.0, COMPANION, &thrust_msg(hover));
        rig.run(0.6);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
    }
    #[test]
    fn own_loop_is_the_classical_baseline() {
        let mut rig = Rig::new();
        rig.arm_in(CopterMode::AltHold);
        rig.core.set_altitude_target(5.0);
        let sent = rig.run(40.0);
        assert!((rig.plant.altitude_m - 5.0).abs() < 0.05);
        // The feed-forward is MOT_THST_HOVER; the integrator makes up the rest.
        let last_alt = sent.iter().rev().find_map(|m| match m {
            MavMessage::GLOBAL_POSITION_INT(p) => Some(p.relative_alt),
            _ => None,
        });
        assert!((last_alt.unwrap() - 5000).abs() < 50);
        // A drained pack sags: the same loop needs its integrator more.
        let i_full = rig.core.integral;
        rig.plant.consumed_mah = 18_000.0;
        rig.run(60.0);
        assert!((rig.plant.altitude_m - 5.0).abs() < 0.05);
        assert!(
            rig.core.integral > i_full + 0.05,
            "{} vs {}",
            rig.core.integral,
            i_full
        );
    }
    /// Flies `rig` for `seconds`; returns (true altitude, climb rate) every
    /// step.
    fn trace(rig: &mut Rig, seconds: f64) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        for _ in 0..(seconds / DT).round() as usize {
            rig.run(DT);
            out.push((rig.plant.altitude_m, rig.plant.velocity_mps));
        }
        out
    }

    #[test]
    fn arducopter_takes_off_holds_and_learns_the_hover() {
        let mut rig = Rig::arducopter();
        rig.arm_in(CopterMode::AltHold);
        rig.core.set_altitude_target(5.0);
        let climb = trace(&mut rig, 30.0);
        // ALT_HOLD's shaping: the path climbs at PILOT_SPEED_UP; the vehicle,
        // held on the ground while the integrator winds up, catches up a
        // little faster.
        let fastest = climb.iter().map(|c| c.1).fold(f64::MIN, f64::max);
        assert!(fastest > 2.0 && fastest < 3.2, "{fastest}");
        rig.run(60.0);
        assert!(
            (rig.plant.altitude_m - 5.0).abs() < 0.02,
            "{}",
            rig.plant.altitude_m
        );
        // MOT_HOVER_LEARN 2: MOT_THST_HOVER is the demand that hovers, and
        // the acceleration integrator has little left to do.
        let st = rig.core.status();
        assert!((st.hover_thrust - st.demand).abs() < 0.005, "{st:?}");
        assert!(
            rig.core.loop_integrator().abs() < 0.01,
            "{}",
            rig.core.loop_integrator()
        );
        // A drained pack sags: the learnt hover follows it up.
        let full = st.hover_thrust;
        rig.plant.consumed_mah = 18_000.0;
        rig.run(90.0);
        assert!((rig.plant.altitude_m - 5.0).abs() < 0.02);
        assert!(
            rig.core.hover_thrust() > full + 0.03,
            "{} vs {full}",
            rig.core.hover_thrust()
        );
        // ESC output is within the spin range.
        let out = rig.core.throttle();
        assert!(out > 0.15 && out < 0.95, "{out}");
    }

    #[test]
    fn arducopter_guided_steps_follow_the_waypoint_navigators_limits() {
        let mut rig = Rig::arducopter();
        rig.core
            .set_param(&msgs::params::MOT_HOVER_LEARN, 0.0)
            .unwrap();
        rig.arm_in(CopterMode::AltHold);
        rig.core.set_altitude_target(10.0);
        rig.run(40.0);
        rig.core.set_mode(Seconds(rig.t), CopterMode::Guided);
        rig.run(10.0);
        let before = rig.plant.altitude_m;
        rig.core.set_altitude_target(12.0);
        let up = trace(&mut rig, 15.0);
        let iae: f64 = up
            .iter()
            .take((10.0 / DT) as usize)
            .map(|(a, _)| (12.0 - a).abs() * DT)
            .sum();
        // About ArduCopter SITL's 3.4 m·s (the shaper brakes at half of
        // WPNAV_ACCEL_Z, and the cascade lags it).
        assert!((3.0..3.8).contains(&iae), "{iae} from {before}");
        let over = up.iter().map(|(a, _)| a - 12.0).fold(f64::MIN, f64::max);
        assert!(over > 0.0 && over < 0.15, "{over}");
        // Down: the path at WPNAV_SPEED_DN, the vehicle lagging it then
        // catching up a little faster.
        rig.core.set_altitude_target(2.0);
        let down = trace(&mut rig, 20.0);
        let fastest = down.iter().map(|c| -c.1).fold(f64::MIN, f64::max);
        assert!(fastest > 1.4 && fastest < 1.7, "{fastest}");
        assert!((rig.plant.altitude_m - 2.0).abs() < 0.05);
    }

    #[test]
    fn arducopter_hands_over_from_a_guided_thrust_without_a_bump() {
        let mut rig = Rig::arducopter();
        rig.core
            .set_param(&msgs::params::GUID_OPTIONS, 8.0)
            .unwrap();
        rig.arm_in(CopterMode::AltHold);
        rig.core.set_altitude_target(5.0);
        rig.run(60.0);
        rig.core.set_mode(Seconds(rig.t), CopterMode::GuidedNoGps);
        let hover = rig.core.status().demand as f32;
        rig.run_sending(5.0, COMPANION, &thrust_msg(hover));
        assert_eq!(rig.core.throttle_source(), ThrottleSource::Guided);
        // A guided thrust goes through unfiltered and learns nothing.
        let learnt = rig.core.hover_thrust();
        assert!((rig.core.status().demand - f64::from(hover)).abs() < 1e-6);
        let last = rig.core.throttle();
        let alt = rig.plant.altitude_m;
        rig.run(3.1);
        assert_eq!(rig.core.throttle_source(), ThrottleSource::OwnLoop);
        assert_eq!(rig.core.hover_thrust(), learnt);
        assert!(
            (rig.core.throttle() - last).abs() < 0.01,
            "{last} -> {}",
            rig.core.throttle()
        );
        rig.run(20.0);
        assert!(
            (rig.plant.altitude_m - alt).abs() < 0.3,
            "{alt} {}",
            rig.plant.altitude_m
        );
    }

    #[test]
    fn arducopter_alt_hold_stick_is_a_climb_rate() {
        let mut rig = Rig::arducopter();
        rig.core
            .set_param(&msgs::params::SYSID_MYGCS, 255.0)
            .unwrap();
        rig.arm_in(CopterMode::AltHold);
        rig.core.set_altitude_target(5.0);
        rig.run(40.0);
        // Stick at 0.8: 2.5 m/s × (0.8 − 0.6) / 0.4 = 1.25 m/s up.
        let stick = msgs::rc_throttle(AP, 3, 1740).unwrap();
        rig.run_sending(6.0, GCS, &stick);
        assert!(
            (rig.plant.velocity_mps - 1.25).abs() < 0.05,
            "{}",
            rig.plant.velocity_mps
        );
        // Released: it stops and holds where it got to.
        let centre = msgs::rc_throttle(AP, 3, 1500).unwrap();
        rig.run_sending(10.0, GCS, &centre);
        let held = rig.plant.altitude_m;
        assert!(held > 10.0, "{held}");
        rig.run_sending(10.0, GCS, &centre);
        assert!((rig.plant.altitude_m - held).abs() < 0.05);
        assert!((rig.core.altitude_target() - held).abs() < 0.2);
    }

    #[test]
    fn hover_learning_when_enabled() {
        let mut rig = Rig::hovering(5.0);
        assert_eq!(rig.core.hover_thrust(), 0.5, "off by default");
        rig.core
            .set_param(&msgs::params::MOT_HOVER_LEARN, 2.0)
            .unwrap();
        let demand = rig.core.status().demand;
        rig.run(60.0);
        assert!(
            (rig.core.hover_thrust() - demand).abs() < 0.005,
            "{} vs {demand}",
            rig.core.hover_thrust()
        );
    }
}
