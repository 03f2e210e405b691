//! The hover feed-forward half of socpilot's ArduPilot script
//! (config/ardupilot/socpilot_battery.lua), as the fake autopilot runs it:
//! NAMED_VALUE_FLOAT `SOCP_HOVER` from the companion sets MOT_THST_HOVER
//! in RAM (the script's `param:set`, never saved), bounded to 0.8–1.5 times
//! the vehicle's own value and ArduPilot's range, only while armed with
//! MOT_HOVER_LEARN = 0; the own value comes back on a 0, after the
//! script's SOCP_TIMEOUT without a message, and on disarm. Once a second it
//! reports the value flying as `SOCP_HOVA`.
//!
//! The Lua is tested against a mock of ArduPilot's scripting API
//! (tests/ardupilot/); this model lets the simulator fly socpilot's
//! feed-forward mode the way a vehicle with the script would.

use mavlink::dialects::common::MavMessage;

use super::AutopilotParams;
use super::motors::HOVER_RANGE;
use crate::link::messages::{self, HOVER_BRIDGE_NAME, HOVER_BRIDGE_REPORT};
use crate::link::telemetry::named_float;

/// The script's SOCP_TIMEOUT default, s, for the tests (the value flown
/// is `AutopilotParams::socp`'s).
#[cfg(test)]
pub const TIMEOUT_S: f64 = 5.0;
/// The script's bounds on socpilot's value, times the vehicle's own.
const SCALE: (f64, f64) = (0.8, 1.5);
/// How often the script reports the value flying, s.
const REPORT_S: f64 = 1.0;

/// The script's state.
#[derive(Debug, Clone, Default)]
pub(super) struct HoverBridge {
    /// The vehicle's own MOT_THST_HOVER while socpilot's is applied.
    own: Option<f64>,
    applied: Option<f64>,
    last_rx: Option<f64>,
    last_report: Option<f64>,
}

impl HoverBridge {
    /// socpilot's hover feed-forward, if `msg` is one.
    pub(super) fn value_of(msg: &MavMessage) -> Option<f64> {
        match msg {
            MavMessage::NAMED_VALUE_FLOAT(v)
                if messages::named_float_name(v).as_deref() == Some(HOVER_BRIDGE_NAME) =>
            {
                Some(f64::from(v.value))
            }
            _ => None,
        }
    }

    /// Applies socpilot's value `v` (0 or less, or NaN: the own value back).
    pub(super) fn on_value(&mut self, p: &mut AutopilotParams, armed: bool, v: f64, now: f64) {
        self.last_rx = Some(now);
        if v.is_nan() || v <= 0.0 || p.mot_hover_learn != 0 || !armed {
            self.restore(p);
            return;
        }
        let current = p.mot_thst_hover;
        let own = match (self.own, self.applied) {
            // Written by someone else meanwhile: that is the own value now.
            (Some(_), Some(a)) if (current - a).abs() > 1e-6 => current,
            (Some(own), _) => own,
            (None, _) => current,
        };
        self.own = Some(own);
        let lo = HOVER_RANGE.0.max(own * SCALE.0);
        let hi = HOVER_RANGE.1.min(own * SCALE.1);
        let value = v.clamp(lo, hi);
        p.mot_thst_hover = value;
        self.applied = Some(value);
    }

    /// The timeout and disarm checks, and the report when due.
    pub(super) fn tick(
        &mut self,
        p: &mut AutopilotParams,
        armed: bool,
        now: f64,
        time_boot_ms: u32,
    ) -> Option<MavMessage> {
        if self.own.is_some() {
            let timeout_s = p.socp.timeout_ms / 1000.0;
            let silent = self.last_rx.is_none_or(|t| now - t > timeout_s);
            if silent || !armed {
                self.restore(p);
            }
        }
        if self.last_report.is_none_or(|t| now - t >= REPORT_S) {
            self.last_report = Some(now);
            return Some(named_float(
                time_boot_ms,
                HOVER_BRIDGE_REPORT,
                p.mot_thst_hover as f32,
            ));
        }
        None
    }

    /// Whether socpilot's value is applied now.
    #[cfg(test)]
    pub(super) fn active(&self) -> bool {
        self.own.is_some()
    }

    fn restore(&mut self, p: &mut AutopilotParams) {
        if let Some(own) = self.own.take() {
            p.mot_thst_hover = own;
        }
        self.applied = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> AutopilotParams {
        let mut p = AutopilotParams::arducopter(0.4);
        p.mot_hover_learn = 0;
        p
    }

    #[test]
    fn applies_bounded_and_gives_the_own_value_back_on_every_way_out() {
        let mut p = params();
        let mut b = HoverBridge::default();
        b.on_value(&mut p, true, 0.44, 0.0);
        assert_eq!(p.mot_thst_hover, 0.44);
        // Bounded to 1.5 x the own value.
        b.on_value(&mut p, true, 0.9, 0.5);
        assert!((p.mot_thst_hover - 0.6).abs() < 1e-12);
        // socpilot's 0.
        b.on_value(&mut p, true, 0.0, 1.0);
        assert_eq!(p.mot_thst_hover, 0.4);
        assert!(!b.active());
        // Silence past the timeout.
        b.on_value(&mut p, true, 0.45, 2.0);
        assert!(b.tick(&mut p, true, 2.0 + TIMEOUT_S, 0).is_some());
        assert_eq!(p.mot_thst_hover, 0.45);
        b.tick(&mut p, true, 2.1 + TIMEOUT_S, 0);
        assert_eq!(p.mot_thst_hover, 0.4);
        // A disarm.
        b.on_value(&mut p, true, 0.45, 10.0);
        b.tick(&mut p, false, 10.1, 0);
        assert_eq!(p.mot_thst_hover, 0.4);
        // Disarmed or learning: not applied at all.
        b.on_value(&mut p, false, 0.45, 11.0);
        assert_eq!(p.mot_thst_hover, 0.4);
        p.mot_hover_learn = 2;
        b.on_value(&mut p, true, 0.45, 12.0);
        assert_eq!(p.mot_thst_hover, 0.4);
    }

    #[test]
    fn another_writer_sets_the_own_value_and_reports_come_once_a_second() {
        let mut p = params();
        let mut b = HoverBridge::default();
        b.on_value(&mut p, true, 0.44, 0.0);
        p.mot_thst_hover = 0.42; // a ground station's PARAM_SET
        b.on_value(&mut p, true, 0.46, 0.5);
        b.on_value(&mut p, true, 0.0, 1.0);
        assert_eq!(p.mot_thst_hover, 0.42);
        let reports = (0..50)
            .filter(|i| b.tick(&mut p, true, f64::from(*i) * 0.1, 0).is_some())
            .count();
        assert_eq!(reports, 5);
    }
}

#[cfg(test)]
mod core_tests {
    use mavlink::MavHeader;

    use super::super::{AutopilotConfig, AutopilotCore};
    use crate::link::messages::hover_bridge;
    use crate::units::Seconds;

    /// socpilot's value reaches the autopilot's RAM only: a reboot comes
    /// back with the vehicle's own, and nothing was saved.
    #[test]
    fn a_reboot_comes_back_with_the_own_value_and_nothing_is_saved() {
        let mut cfg = AutopilotConfig::default();
        cfg.params.mot_thst_hover = 0.4;
        cfg.params.mot_hover_learn = 0;
        let mut core = AutopilotCore::new(cfg);
        core.arm(Seconds(0.0)).expect("arms");
        let companion = MavHeader {
            system_id: 1,
            component_id: 191,
            sequence: 0,
        };
        let msg = hover_bridge(0, 0.44).unwrap();
        core.handle(Seconds(1.0), &companion, &msg);
        assert_eq!(core.hover_param(), f64::from(0.44f32));
        core.reboot(Seconds(2.0));
        assert_eq!(core.hover_param(), 0.4);
        assert_eq!(core.param_saves(), 0);
    }
}
