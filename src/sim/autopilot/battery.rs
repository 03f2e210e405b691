//! Its power-module battery: charge and energy counted from 100 % at boot,
//! the filtered voltage and current, the resting-voltage estimate
//! ArduPilot's voltage compensation reads, and the PX4-style
//! MC_BAT_SCALE_EN scale built on them.

use super::motors::BATTERY_FILTER_HZ;
use super::{AutopilotParams, AutopilotSensors};

/// PX4's battery scale limits.
pub const PX4_SCALE_RANGE: (f64, f64) = (1.0, 1.3);
/// How often AP_BattMonitor reads the power module (its 10 Hz task), s.
const MONITOR_PERIOD_S: f64 = 0.1;
/// AP_BATT_MONITOR_RES_EST_TC_1 and _TC_2.
const RES_EST_TC_1: f64 = 0.5;
const RES_EST_TC_2: f64 = 0.1;

/// AP_BattMonitor_Backend's pack-resistance estimate, from how the voltage
/// moves when the current does (update_resistance_estimate): what makes
/// its resting voltage, terminal voltage plus current × resistance.
#[derive(Debug, Clone)]
pub(super) struct Resistance {
    ohm: f64,
    current_max: f64,
    voltage_filt: f64,
    current_filt: f64,
    voltage_ref: f64,
    current_ref: f64,
    resting_v: f64,
    since_read_s: f64,
    started: bool,
}

impl Resistance {
    pub(super) const NONE: Self = Self {
        ohm: 0.0,
        current_max: 0.0,
        voltage_filt: 0.0,
        current_filt: 0.0,
        voltage_ref: 0.0,
        current_ref: 0.0,
        resting_v: 0.0,
        since_read_s: 0.0,
        started: false,
    };

    /// One 10 Hz read of `v` and `a`, `interval` s after the last.
    pub(super) fn update(&mut self, v: f64, a: f64, interval: f64) {
        if !self.started {
            self.started = true;
            self.voltage_filt = v;
            self.current_filt = a;
        }
        if a > 0.0 {
            self.current_max = self.current_max.max(a);
            let delta = a - self.current_filt;
            if delta != 0.0 {
                if v > self.voltage_ref {
                    self.voltage_ref = v;
                    self.current_ref = a;
                }
                let filt_alpha = (interval / (interval + RES_EST_TC_1)).clamp(0.0, 0.5);
                let res_alpha = (RES_EST_TC_2 * (delta / self.current_max).abs()).min(1.0);
                let estimate = -(v - self.voltage_filt) / delta;
                if estimate > 0.0 {
                    self.ohm = self.ohm * (1.0 - res_alpha) + estimate * res_alpha;
                }
                if self.voltage_ref > v && a > self.current_ref {
                    let max = (self.voltage_ref - v) / (a - self.current_ref);
                    self.ohm = self.ohm.min(max);
                }
                self.voltage_filt = self.voltage_filt * (1.0 - filt_alpha) + v * filt_alpha;
                self.current_filt = self.current_filt * (1.0 - filt_alpha) + a * filt_alpha;
            }
        }
        // AP_BattMonitor::voltage_resting_estimate: never below the reading.
        self.resting_v = v.max(v + a * self.ohm);
    }

    /// The resting voltage of the last update, V (0 before the first).
    pub(super) fn resting_v(&self) -> f64 {
        self.resting_v
    }
}

/// The battery as the autopilot knows it, from its power module alone.
#[derive(Debug, Clone)]
pub(super) struct Battery {
    consumed_mah: f64,
    energy_hj: f64,
    filtered_v: Option<f64>,
    filtered_a: f64,
    resistance: Resistance,
}

impl Battery {
    /// At boot: 100 % by definition, nothing filtered yet.
    pub(super) const FULL: Self = Self {
        consumed_mah: 0.0,
        energy_hj: 0.0,
        filtered_v: None,
        filtered_a: 0.0,
        resistance: Resistance::NONE,
    };

    /// Charge drawn since boot, mAh.
    pub(super) fn consumed_mah(&self) -> f64 {
        self.consumed_mah
    }

    /// Energy drawn since boot, hJ (BATTERY_STATUS's unit).
    pub(super) fn energy_hj(&self) -> f64 {
        self.energy_hj
    }

    /// The filtered current, A.
    pub(super) fn filtered_a(&self) -> f64 {
        self.filtered_a
    }

    /// Remaining charge of a `capacity_mah` pack, %.
    pub(super) fn soc_pct(&self, capacity_mah: f64) -> f64 {
        (100.0 - self.consumed_mah / capacity_mah * 100.0).clamp(0.0, 100.0)
    }

    /// Counts `dt` seconds of the power module's readings in `s`.
    pub(super) fn count(&mut self, s: &AutopilotSensors, dt: f64) {
        let (v, a) = (s.battery_v, s.battery_a);
        self.consumed_mah += a * dt / 3.6;
        self.energy_hj += v * a * dt / 100.0;
        let alpha = 1.0 - (-dt * 2.0 * std::f64::consts::PI * BATTERY_FILTER_HZ).exp();
        match self.filtered_v {
            None => {
                self.filtered_v = Some(v);
                self.filtered_a = a;
            }
            Some(fv) => {
                self.filtered_v = Some(fv + alpha * (v - fv));
                self.filtered_a += alpha * (a - self.filtered_a);
            }
        }
        let r = &mut self.resistance;
        r.since_read_s += dt;
        if !r.started || r.since_read_s >= MONITOR_PERIOD_S - 1e-9 {
            let interval = r.since_read_s;
            r.since_read_s = 0.0;
            r.update(v, a, interval);
        }
    }

    /// ArduPilot's resting-voltage estimate (terminal voltage plus current
    /// × the estimated resistance), V.
    pub(super) fn resting_v(&self) -> f64 {
        self.resistance.resting_v
    }

    /// The estimated pack resistance, Ω.
    pub(super) fn resistance_ohm(&self) -> f64 {
        self.resistance.ohm
    }

    /// PX4's scale: V_charged / (V_cell + R·I), clamped to [1, 1.3], on the
    /// filtered readings (the raw voltage in `s` before any); 1 when
    /// MC_BAT_SCALE_EN is off.
    pub(super) fn px4_scale(&self, p: &AutopilotParams, s: &AutopilotSensors) -> f64 {
        if !p.mc_bat_scale_en {
            return 1.0;
        }
        let v = self.filtered_v.unwrap_or(s.battery_v);
        let cell = v / f64::from(p.bat_n_cells.max(1)) + p.bat_r_internal * self.filtered_a;
        if cell > 0.0 {
            (p.bat_v_charged / cell).clamp(PX4_SCALE_RANGE.0, PX4_SCALE_RANGE.1)
        } else {
            PX4_SCALE_RANGE.1
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::CopterMode;
    use crate::sim::autopilot::telemetry::{MSG_BATTERY_STATUS, MSG_SYS_STATUS, millivolts};
    use crate::sim::autopilot::test_rig::*;
    use crate::sim::autopilot::{AutopilotConfig, AutopilotCore};
    use crate::units::Seconds;
    use mavlink::dialects::common::{MavBatteryFault, MavMessage, MavSysStatusSensorExtended};

    #[test]
    fn battery_counts_coulombs_from_100_percent_at_boot() {
        let mut rig = Rig::new();
        // A part-charged pack still reads 100 % at boot, like ArduPilot.
        rig.plant.consumed_mah = 11_000.0;
        rig.arm_in(CopterMode::Stabilize);
        rig.core.set_pilot_throttle(0.5);
        rig.run(360.0);
        // 40 A for 0.1 h = 4000 mAh of 22000.
        assert!(
            (rig.core.consumed_mah() - 4000.0).abs() < 1.0,
            "{}",
            rig.core.consumed_mah()
        );
        assert!((rig.core.soc_pct() - (100.0 - 4000.0 / 220.0)).abs() < 0.01);
        let status = rig.core.build(MSG_BATTERY_STATUS, rig.t).unwrap();
        let MavMessage::BATTERY_STATUS(b) = status else {
            unreachable!()
        };
        assert_eq!(b.current_consumed, 4000);
        // The power module's reading: averaged, filtered, on the ADC's
        // steps (8.1 mV, 13.7 mA).
        assert!(
            (i32::from(b.current_battery) - 4000).abs() <= 2,
            "{}",
            b.current_battery
        );
        let want = i32::from(millivolts(rig.plant.ocv() - 0.8));
        assert!(
            (i32::from(b.voltages[0]) - want).abs() <= 10,
            "{:?} {want}",
            b.voltages[0]
        );
        assert!(b.voltages[1..].iter().all(|&v| v == u16::MAX));
        assert_eq!(b.voltages_ext, [0; 4]);
        assert_eq!(b.battery_remaining, 82);
        assert_eq!(b.fault_bitmask, MavBatteryFault::empty());
        assert_eq!(b.temperature, i16::MAX);
        assert!(b.energy_consumed > 0);
        let MavMessage::SYS_STATUS(s) = rig.core.build(MSG_SYS_STATUS, rig.t).unwrap() else {
            unreachable!()
        };
        assert_eq!(
            (s.current_battery, s.battery_remaining),
            (b.current_battery, 82)
        );
        assert_eq!(
            s.onboard_control_sensors_present_extended,
            MavSysStatusSensorExtended::empty()
        );
    }
    fn steady_sensors(v: f64, a: f64) -> AutopilotSensors {
        AutopilotSensors {
            altitude_m: 5.0,
            climb_rate_mps: 0.0,
            accel_up_mps2: 0.0,
            battery_v: v,
            battery_a: a,
        }
    }

    /// Runs the core alone in STABILIZE at a pilot demand of 0.5 on fixed
    /// battery readings; returns throttle / demand.
    fn gain_at(params: AutopilotParams, v: f64, a: f64) -> f64 {
        let mut core = AutopilotCore::new(AutopilotConfig {
            params,
            ..Default::default()
        });
        core.arm(Seconds(0.0)).unwrap();
        core.set_pilot_throttle(0.5);
        let mut u = 0.0;
        for i in 1..=2000 {
            u = core.step(Seconds(i as f64 * DT), DT, &steady_sensors(v, a));
        }
        u / 0.5
    }

    /// AP_BattMonitor's estimate on a pack of 15.6 V behind 20 mΩ: current
    /// steps between 20 and 60 A (a flight's steps) teach it the
    /// resistance, and the resting voltage is the open-circuit one.
    #[test]
    fn the_resistance_estimate_learns_the_sag() {
        let mut b = Battery::FULL;
        let (e, r) = (15.6, 0.02);
        let mut t: f64 = 0.0;
        while t < 120.0 {
            let a = if (t / 5.0).floor() as i64 % 2 == 0 {
                20.0
            } else {
                60.0
            };
            b.count(&steady_sensors(e - r * a, a), DT);
            t += DT;
        }
        assert!(
            (b.resistance_ohm() - r).abs() < 0.002,
            "{}",
            b.resistance_ohm()
        );
        assert!((b.resting_v() - e).abs() < 0.1, "{}", b.resting_v());
        // No current, no estimate: the resting voltage is the reading.
        let mut idle = Battery::FULL;
        idle.count(&steady_sensors(16.0, 0.0), DT);
        assert_eq!(idle.resting_v(), 16.0);
        assert_eq!(idle.resistance_ohm(), 0.0);
    }

    #[test]
    fn sag_compensations() {
        let off = AutopilotParams::default();
        assert_eq!(gain_at(off.clone(), 14.0, 40.0), 1.0);
        // ArduPilot: throttle / (resting voltage / MOT_BAT_VOLT_MAX).
        let ardu = AutopilotParams {
            mot_bat_volt_max: 16.8,
            mot_bat_volt_min: 13.2,
            ..off.clone()
        };
        let resting = 14.0 + 40.0 * 0.005 * 4.0;
        assert!((gain_at(ardu.clone(), 14.0, 40.0) - 16.8 / resting).abs() < 1e-3);
        // Clamped at MOT_BAT_VOLT_MIN.
        assert!((gain_at(ardu, 12.0, 0.0) - 16.8 / 13.2).abs() < 1e-3);
        // PX4-style: V_charged / (V_cell + R·I), in [1, 1.3].
        let px4 = AutopilotParams {
            mc_bat_scale_en: true,
            ..off
        };
        let cell = 14.0 / 4.0 + 0.005 * 40.0;
        assert!((gain_at(px4.clone(), 14.0, 40.0) - 4.05 / cell).abs() < 1e-3);
        assert_eq!(gain_at(px4.clone(), 16.8, 0.0), 1.0);
        assert!((gain_at(px4, 11.0, 40.0) - 1.3).abs() < 1e-9);
    }
}
