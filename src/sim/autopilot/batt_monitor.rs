//! ArduPilot's battery monitor on the scripting backend (BATT_MONITOR =
//! 29) that socpilot's script feeds, and ArduCopter's battery failsafe, as
//! the fake ArduCopter runs them. Read from ArduPilot's sources (commit
//! 649adbc9, and the unhealthy check of AP_BattMonitor_Backend::
//! update_failsafes added in 2024, PR #27358, in 4.6 and later):
//!
//! - AP_BattMonitor_Scripting: `handle_scripting` stores the state (and
//!   integrates the current when the script gives no consumed mAh); `read`
//!   at 10 Hz copies it, keeping the last current, mAh, Wh where the script
//!   gave NaN, and goes unhealthy 5 s after the last hand-over.
//!   `has_current` is false while the script's current is NaN, which turns
//!   off the mAh failsafes; `capacity_remaining_pct` is the script's SOC,
//!   else the backend's mAh-based one.
//! - AP_BattMonitor_Backend::update_failsafes / check_failsafe_types:
//!   critical voltage (BATT_CRT_VOLT) after BATT_LOW_TIMER, critical mAh
//!   (BATT_CRT_MAH) at once, low voltage (BATT_LOW_VOLT) after the timer,
//!   low mAh (BATT_LOW_MAH), then "unhealthy for more than 5 s"; the
//!   voltage raw or sag-compensated by BATT_FS_VOLTSRC, 0 V never counts.
//! - AP_BattMonitor::check_failsafes, only while armed: a failsafe worse
//!   than the last one says "Battery 1 is low|critical|missing, last: …V
//!   used … mAh" and calls the vehicle's handler with BATT_FS_LOW_ACT,
//!   BATT_FS_CRT_ACT, or no action for unhealthy, when the action's
//!   priority is at least the highest taken so far. The failsafe state
//!   stays until a reboot.
//! - Copter::handle_battery_failsafe: "Battery Failsafe", or on the ground
//!   "Battery Failsafe - Disarming" and a disarm; then do_failsafe_action.
//! - AP_BattMonitor_Backend::arming_checks: "Battery 1 unhealthy", "below
//!   minimum arming voltage" (BATT_ARM_VOLT), "… capacity" (BATT_ARM_MAH),
//!   the four failsafe conditions and inverted thresholds.
//! - AP_BattMonitor::get_mavlink_charge_state for its BATTERY_STATUS.

use super::battery::Resistance;
use super::params::AutopilotParams;
use super::script_battery::ScriptState;

/// AP_BATT_MONITOR_SCRIPTING_TIMEOUT_US: a script silent this long is
/// unhealthy, s.
pub const SCRIPTING_TIMEOUT_S: f64 = 5.0;
/// update_failsafes' unhealthy ("missing") failsafe: unhealthy this long,
/// s.
pub const MISSING_AFTER_S: f64 = 5.0;
/// AP_BattMonitor::read's rate: every 0.1 s.
pub const READ_PERIOD_S: f64 = 0.1;
/// FailsafeAction values ArduCopter's priority list orders, most severe
/// first (Copter::_failsafe_priorities); actions not in it rank below.
const PRIORITIES: [u8; 6] = [
    ACTION_TERMINATE,
    ACTION_LAND,
    ACTION_RTL,
    ACTION_SMARTRTL_LAND,
    ACTION_SMARTRTL,
    ACTION_NONE,
];

/// ArduCopter's FailsafeAction numbers (BATT_FS_LOW_ACT, BATT_FS_CRT_ACT).
pub const ACTION_NONE: u8 = 0;
pub const ACTION_LAND: u8 = 1;
pub const ACTION_RTL: u8 = 2;
pub const ACTION_SMARTRTL: u8 = 3;
pub const ACTION_SMARTRTL_LAND: u8 = 4;
pub const ACTION_TERMINATE: u8 = 5;
pub const ACTION_AUTO_DO_LAND_START: u8 = 6;
pub const ACTION_BRAKE_LAND: u8 = 7;

/// AP_BattMonitor::Failsafe, in its order of severity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub enum Failsafe {
    #[default]
    None,
    /// Unhealthy for more than [`MISSING_AFTER_S`]: a warning, no action.
    Unhealthy,
    Low,
    Critical,
}

impl Failsafe {
    /// check_failsafes' word for it in "Battery 1 is …".
    fn word(self) -> &'static str {
        match self {
            Failsafe::None => "ok",
            Failsafe::Unhealthy => "missing, last:",
            Failsafe::Low => "low",
            Failsafe::Critical => "critical",
        }
    }
}

/// The monitor's instance state (BattMonitor_State) and the scripting
/// backend's, for battery 1.
#[derive(Debug, Clone)]
pub(super) struct BattMonitor {
    /// What the script handed over last, and when.
    internal: Option<(ScriptState, f64)>,
    /// `_state.last_time_micros`: the hand-over `read` copied last.
    copied: Option<f64>,
    pub(super) voltage: f64,
    pub(super) cells_mv: Vec<u16>,
    pub(super) current_a: f64,
    pub(super) consumed_mah: f64,
    pub(super) consumed_wh: f64,
    pub(super) healthy: bool,
    resistance: Resistance,
    last_healthy: Option<f64>,
    low_voltage_since: Option<f64>,
    critical_voltage_since: Option<f64>,
    pub(super) failsafe: Failsafe,
    /// `_highest_failsafe_priority` (index into [`PRIORITIES`]).
    highest_priority: usize,
    last_read: Option<f64>,
}

impl Default for BattMonitor {
    fn default() -> Self {
        Self {
            internal: None,
            copied: None,
            voltage: 0.0,
            cells_mv: Vec::new(),
            current_a: 0.0,
            consumed_mah: 0.0,
            consumed_wh: 0.0,
            healthy: false,
            resistance: Resistance::NONE,
            last_healthy: None,
            low_voltage_since: None,
            critical_voltage_since: None,
            failsafe: Failsafe::None,
            highest_priority: usize::MAX,
            last_read: None,
        }
    }
}

/// A failsafe check_failsafes raised: the vehicle's handler is to run with
/// `action` when `handle` is set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Raised {
    pub(super) kind: Failsafe,
    pub(super) action: u8,
    pub(super) handle: bool,
}

impl BattMonitor {
    /// battery:handle_scripting(0, s) at `now`.
    pub(super) fn handle_scripting(&mut self, s: ScriptState, now: f64) {
        if let Some((_, last)) = &self.internal {
            let dt = now - last;
            // update_consumed: only after a copy, and for gaps under 2 s.
            if s.current_a.is_finite()
                && s.consumed_mah.is_nan()
                && self.copied.is_some()
                && dt < 2.0
            {
                let mah = s.current_a * dt * 1000.0 / 3600.0;
                self.consumed_mah += mah;
                self.consumed_wh += 0.001 * mah * self.voltage;
            }
        }
        self.internal = Some((s, now));
    }

    /// AP_BattMonitor_Scripting::has_current.
    pub(super) fn has_current(&self) -> bool {
        self.internal
            .as_ref()
            .is_some_and(|(s, _)| s.current_a.is_finite())
    }

    /// The SOC ArduPilot reports, %: the script's, else from the mAh.
    pub(super) fn remaining_pct(&self, p: &AutopilotParams) -> Option<u8> {
        if let Some(pct) = self.internal.as_ref().and_then(|(s, _)| s.remaining_pct) {
            return Some(pct);
        }
        let cap = p.batt_capacity_mah;
        (cap > 10.0 && self.has_current() && self.healthy && self.consumed_mah.is_finite())
            .then(|| (100.0 * (cap - self.consumed_mah) / cap).clamp(0.0, 255.0) as u8)
    }

    /// Whether `now` is a 10 Hz read.
    pub(super) fn read_due(&self, now: f64) -> bool {
        self.last_read
            .is_none_or(|t| now - t >= READ_PERIOD_S - 1e-9)
    }

    /// One AP_BattMonitor::read at `now`: the backend's read and
    /// resistance estimate, the healthy time; then check_failsafes when
    /// `armed`.
    pub(super) fn read(&mut self, p: &AutopilotParams, now: f64, armed: bool) -> Option<Raised> {
        let interval = self.last_read.map_or(READ_PERIOD_S, |t| now - t);
        self.last_read = Some(now);
        match &self.internal {
            Some((_, at)) if now - at > SCRIPTING_TIMEOUT_S => self.healthy = false,
            None => self.healthy = false,
            Some((s, at)) if self.copied != Some(*at) => {
                self.cells_mv = s.cells_mv.clone();
                self.voltage = s.voltage;
                for (to, from) in [
                    (&mut self.current_a, s.current_a),
                    (&mut self.consumed_mah, s.consumed_mah),
                    (&mut self.consumed_wh, s.consumed_wh),
                ] {
                    if from.is_finite() {
                        *to = from;
                    }
                }
                self.healthy = s.healthy;
                self.copied = Some(*at);
            }
            Some(_) => {}
        }
        if self.has_current() {
            self.resistance
                .update(self.voltage, self.current_a, interval);
        }
        if self.healthy {
            self.last_healthy = Some(now);
        }
        if armed {
            self.check_failsafes(p, now)
        } else {
            None
        }
    }

    /// check_failsafe_types: (low voltage, low mAh, critical voltage,
    /// critical mAh).
    fn failsafe_types(&self, p: &AutopilotParams) -> (bool, bool, bool, bool) {
        let v = if p.batt_fs_voltsrc == 1 {
            self.voltage.max(self.resistance.resting_v())
        } else {
            self.voltage
        };
        let remaining = p.batt_capacity_mah - self.consumed_mah;
        let below = |threshold: f64| v > 0.0 && threshold > 0.0 && v < threshold;
        let short = |threshold: f64| self.has_current() && threshold > 0.0 && remaining < threshold;
        (
            below(p.batt_low_volt),
            short(p.batt_low_mah),
            below(p.batt_crt_volt),
            short(p.batt_crt_mah),
        )
    }

    /// AP_BattMonitor_Backend::update_failsafes at `now`.
    fn update_failsafes(&mut self, p: &AutopilotParams, now: f64) -> Failsafe {
        let (low_v, low_mah, crit_v, crit_mah) = self.failsafe_types(p);
        let timer = p.batt_low_timer_s;
        let timed = |since: &mut Option<f64>, on: bool| {
            if !on {
                *since = None;
                return false;
            }
            match since {
                None => {
                    *since = Some(now);
                    false
                }
                Some(t) => timer > 0.0 && now - *t > timer,
            }
        };
        if timed(&mut self.critical_voltage_since, crit_v) || crit_mah {
            return Failsafe::Critical;
        }
        if timed(&mut self.low_voltage_since, low_v) || low_mah {
            return Failsafe::Low;
        }
        if now - self.last_healthy.unwrap_or(f64::NEG_INFINITY) > MISSING_AFTER_S {
            return Failsafe::Unhealthy;
        }
        Failsafe::None
    }

    /// AP_BattMonitor::check_failsafes for battery 1, armed.
    fn check_failsafes(&mut self, p: &AutopilotParams, now: f64) -> Option<Raised> {
        let kind = self.update_failsafes(p, now);
        if kind <= self.failsafe {
            return None;
        }
        let action = match kind {
            Failsafe::Low => p.batt_fs_low_act,
            Failsafe::Critical => p.batt_fs_crt_act,
            _ => ACTION_NONE,
        };
        self.failsafe = kind;
        let priority = PRIORITIES
            .iter()
            .position(|&a| a == action)
            .unwrap_or(PRIORITIES.len());
        let handle = self.highest_priority == usize::MAX || priority <= self.highest_priority;
        if handle {
            self.highest_priority = priority;
        }
        Some(Raised {
            kind,
            action,
            handle,
        })
    }

    /// check_failsafes' STATUSTEXT for `kind`.
    pub(super) fn failsafe_text(&self, kind: Failsafe) -> String {
        format!(
            "Battery 1 is {} {:.2}V used {:.0} mAh",
            kind.word(),
            self.voltage,
            self.consumed_mah
        )
    }

    /// AP_BattMonitor_Backend::arming_checks: the first failure, as
    /// AP_BattMonitor::arming_checks words it.
    pub(super) fn arming_failure(&self, p: &AutopilotParams) -> Option<String> {
        let (low_v, low_mah, crit_v, crit_mah) = self.failsafe_types(p);
        let checks = [
            (!self.healthy, "unhealthy"),
            (
                p.batt_arm_volt > 0.0 && self.voltage < p.batt_arm_volt,
                "below minimum arming voltage",
            ),
            (
                p.batt_arm_mah > 0.0 && p.batt_capacity_mah - self.consumed_mah < p.batt_arm_mah,
                "below minimum arming capacity",
            ),
            (low_v, "low voltage failsafe"),
            (low_mah, "low capacity failsafe"),
            (crit_v, "critical voltage failsafe"),
            (crit_mah, "critical capacity failsafe"),
            (
                p.batt_crt_mah > 0.0 && p.batt_low_mah > 0.0 && p.batt_low_mah <= p.batt_crt_mah,
                "capacity failsafe critical >= low",
            ),
            (
                p.batt_crt_volt > 0.0
                    && p.batt_low_volt > 0.0
                    && p.batt_low_volt <= p.batt_crt_volt,
                "voltage failsafe critical >= low",
            ),
        ];
        checks
            .iter()
            .find(|(failed, _)| *failed)
            .map(|(_, why)| format!("Battery 1 {why}"))
    }
}

/// The mode ArduCopter's failsafe puts it in, flown by the fake vertically.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum FailsafeMode {
    /// LAND (mode 9), descending from `descend_at` (set_mode_land_with_pause:
    /// a 4 s pause first).
    Land { descend_at: f64 },
    /// RTL (mode 6): the fake has no horizontal axis, so it descends where
    /// it is.
    Rtl,
}

/// LAND_WITH_DELAY_MS: the pause before a failsafe LAND descends, s.
pub const LAND_PAUSE_S: f64 = 4.0;
/// LAND_SPEED's default, m/s, below LAND_ALT_LOW.
pub const LAND_SPEED_MPS: f64 = 0.5;
/// LAND_ALT_LOW's default, m: above it LAND descends at WPNAV_SPEED_DN.
pub const LAND_ALT_LOW_M: f64 = 10.0;
/// ArduCopter's mode numbers for them.
pub const MODE_RTL: u32 = 6;
pub const MODE_LAND: u32 = 9;

impl FailsafeMode {
    pub(super) fn custom_mode(self) -> u32 {
        match self {
            FailsafeMode::Land { .. } => MODE_LAND,
            FailsafeMode::Rtl => MODE_RTL,
        }
    }
}

/// Copter::do_failsafe_action for `action` on the fake (no horizontal
/// position: SmartRTL, AUTO's DO_LAND_START and Brake are unavailable and
/// fall back as ArduCopter's set_mode_*_or_* do). The mode to fly (None:
/// stay) and the texts said on the way; `terminate` disarms.
pub(super) fn failsafe_action(
    action: u8,
    now: f64,
) -> (Option<FailsafeMode>, Vec<&'static str>, bool) {
    let land = Some(FailsafeMode::Land {
        descend_at: now + LAND_PAUSE_S,
    });
    match action {
        ACTION_LAND => (land, vec![], false),
        ACTION_RTL => (Some(FailsafeMode::Rtl), vec![], false),
        ACTION_SMARTRTL => (
            Some(FailsafeMode::Rtl),
            vec!["SmartRTL Unavailable, Trying RTL Mode"],
            false,
        ),
        ACTION_SMARTRTL_LAND => (land, vec!["SmartRTL Unavailable, Using Land Mode"], false),
        ACTION_TERMINATE => (None, vec![], true),
        ACTION_AUTO_DO_LAND_START => (Some(FailsafeMode::Rtl), vec!["Trying RTL Mode"], false),
        ACTION_BRAKE_LAND => (land, vec!["Trying Land Mode"], false),
        _ => (None, vec![], false),
    }
}

/// The scripting battery's whole state in the core: the script's model,
/// the monitor, the failsafe's mode, the STATUSTEXTs not sent yet.
#[derive(Debug, Clone, Default)]
pub(super) struct ScriptingBattery {
    pub(super) script: super::script_battery::ScriptBattery,
    pub(super) monitor: BattMonitor,
    pub(super) mode: Option<FailsafeMode>,
    texts: Vec<(MavSeverity, String)>,
    ids: StatusTextIds,
}

use mavlink::dialects::common::{BATTERY_STATUS_DATA, MavMessage, MavSeverity};

use super::{AutopilotCore, AutopilotError};
use crate::link::ids::Identity;
use crate::link::telemetry::{StatusTextIds, status_text};
use crate::units::Seconds;

impl AutopilotCore {
    /// Whether its battery 1 is the scripting backend socpilot's script
    /// feeds (ArduCopter with BATT_MONITOR = 29).
    pub fn scripting_battery(&self) -> bool {
        self.px4.is_none() && self.params.batt_monitor == 29
    }

    /// Battery 1 as ArduPilot's monitor holds it (BATT_MONITOR = 29):
    /// voltage, healthy, failsafe.
    pub fn monitor_battery(&self) -> Option<(f64, bool, Failsafe)> {
        let m = &self.ap_battery.monitor;
        self.scripting_battery()
            .then_some((m.voltage, m.healthy, m.failsafe))
    }

    /// The mode ArduCopter's battery failsafe put it in (LAND 9, RTL 6),
    /// while it flies it.
    pub fn failsafe_mode(&self) -> Option<u32> {
        self.ap_battery.mode.map(FailsafeMode::custom_mode)
    }

    /// socpilot's BATTERY_STATUS from `sender`, taken as the script does
    /// (SOCP_SYSID, SOCP_COMPID, SOCP_MAV_ID) while the script runs with
    /// SOCP_ENABLE and BATT_MONITOR = 29.
    pub(super) fn script_battery_status(
        &mut self,
        now: f64,
        sender: Identity,
        b: &BATTERY_STATUS_DATA,
    ) {
        let p = &self.params.socp;
        let sysid = if p.sysid == 0 {
            self.config.identity.system.get()
        } else {
            p.sysid
        };
        if !self.script_runs()
            || p.enable == 0
            || sender.system.get() != sysid
            || sender.component.get() != p.compid
            || (p.mav_id >= 0 && i16::from(b.id) != p.mav_id)
        {
            return;
        }
        let mut texts = Vec::new();
        let from = (sender.system.get(), sender.component.get());
        let state = self.ap_battery.script.on_message(
            &self.params.socp,
            self.params.batt_capacity_mah,
            b,
            from,
            now,
            &mut texts,
        );
        self.script_texts(texts);
        if let Some(s) = state
            && self.scripting_battery()
        {
            self.ap_battery.monitor.handle_scripting(s, now);
        }
    }

    fn script_texts(&mut self, texts: Vec<String>) {
        for t in texts {
            let severity = if t.contains("unhealthy") {
                MavSeverity::MAV_SEVERITY_WARNING
            } else {
                MavSeverity::MAV_SEVERITY_INFO
            };
            self.ap_battery.texts.push((severity, t));
        }
    }

    /// Each physics step: at 10 Hz the script's update and the monitor's
    /// read and failsafes; the failsafe mode's landing.
    pub(super) fn scripting_battery_step(&mut self, now: f64) {
        if !self.scripting_battery() {
            return;
        }
        if self.ap_battery.monitor.read_due(now) {
            if self.script_runs() && self.params.socp.enable != 0 {
                let mut texts = Vec::new();
                let s = self
                    .ap_battery
                    .script
                    .tick(&self.params.socp, now, &mut texts);
                self.script_texts(texts);
                if let Some(s) = s {
                    self.ap_battery.monitor.handle_scripting(s, now);
                }
            }
            let raised = self.ap_battery.monitor.read(&self.params, now, self.armed);
            if let Some(r) = raised {
                self.battery_failsafe(now, r);
            }
        }
        if self.ap_battery.mode.is_some() && self.armed && !self.flying() {
            tracing::debug!("fake ArduCopter: landed in the failsafe mode, disarming");
            self.armed = false;
        }
    }

    /// check_failsafes' text, then Copter::handle_battery_failsafe.
    fn battery_failsafe(&mut self, now: f64, r: Raised) {
        let text = self.ap_battery.monitor.failsafe_text(r.kind);
        self.ap_battery
            .texts
            .push((MavSeverity::MAV_SEVERITY_WARNING, text));
        if !r.handle {
            return;
        }
        let warn = |s: &mut Self, t: &str| {
            s.ap_battery
                .texts
                .push((MavSeverity::MAV_SEVERITY_WARNING, t.to_string()));
        };
        if self.should_disarm_on_failsafe() {
            self.armed = false;
            warn(self, "Battery Failsafe - Disarming");
            return;
        }
        warn(self, "Battery Failsafe");
        let (mode, said, terminate) = failsafe_action(r.action, now);
        for t in said {
            warn(self, t);
        }
        if terminate {
            self.armed = false;
        }
        if let Some(m) = mode {
            tracing::debug!(?m, "fake ArduCopter: battery failsafe");
            self.set_mode(Seconds(now), super::CopterMode::AltHold);
            self.ap_battery.mode = Some(m);
        }
    }

    /// Copter::should_disarm_on_failsafe: landed, or STABILIZE at zero
    /// throttle.
    fn should_disarm_on_failsafe(&self) -> bool {
        !self.flying() || (self.mode == super::CopterMode::Stabilize && self.demand <= 0.0)
    }

    /// The climb rate the failsafe's LAND or RTL flies, m/s (None: not in
    /// one, or LAND's pause).
    pub(super) fn failsafe_descent(&self, now: f64) -> Option<f64> {
        let fast = self.sensors.altitude_m > LAND_ALT_LOW_M;
        let speed = if fast {
            self.params.wpnav_speed_dn_cms / 100.0
        } else {
            LAND_SPEED_MPS
        };
        match self.ap_battery.mode? {
            FailsafeMode::Land { descend_at } if now < descend_at => Some(0.0),
            _ => Some(-speed),
        }
    }

    /// ArduPilot's battery arming checks (BATT_MONITOR = 29 only).
    pub(super) fn scripting_battery_may_arm(&mut self) -> Result<(), AutopilotError> {
        if !self.scripting_battery() {
            return Ok(());
        }
        match self.ap_battery.monitor.arming_failure(&self.params) {
            None => Ok(()),
            Some(why) => {
                let text = format!("PreArm: {why}");
                self.ap_battery
                    .texts
                    .push((MavSeverity::MAV_SEVERITY_CRITICAL, text.clone()));
                Err(AutopilotError::ArmingCheck(text))
            }
        }
    }

    /// The STATUSTEXTs said since the last call.
    pub(super) fn scripting_battery_texts(&mut self) -> Vec<MavMessage> {
        let texts = std::mem::take(&mut self.ap_battery.texts);
        let ids = &mut self.ap_battery.ids;
        texts
            .into_iter()
            .flat_map(|(severity, t)| {
                // ArduPilot's send_text sends one STATUSTEXT, cut to its 50
                // characters.
                let cut: String = t.chars().take(50).collect();
                status_text(ids, severity, &cut)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::ids::{ComponentId, SystemId};
    use crate::link::messages::{self as msgs, ArmAction, CopterMode};
    use crate::sim::autopilot::script_battery::tests::status;
    use crate::sim::autopilot::test_rig::*;
    use mavlink::dialects::common::{MavBatteryChargeState, MavResult, MavSysStatusSensor};

    const SOCPILOT: Identity = Identity::new(SystemId(1), ComponentId(180));

    fn params(f: impl FnOnce(&mut AutopilotParams)) -> AutopilotParams {
        let mut p = AutopilotParams {
            batt_monitor: 29,
            batt_capacity_mah: 5000.0,
            ..AutopilotParams::default()
        };
        f(&mut p);
        p
    }

    /// Runs `secs` with socpilot's `msg` at 2 Hz; returns what was sent.
    fn feed(rig: &mut Rig, secs: f64, msg: &BATTERY_STATUS_DATA) -> Vec<MavMessage> {
        let mut out = Vec::new();
        for _ in 0..(secs / 0.5).round() as usize {
            rig.send(SOCPILOT, MavMessage::BATTERY_STATUS(msg.clone()));
            out.extend(rig.run(0.5));
        }
        out
    }

    fn texts(sent: &[MavMessage]) -> Vec<String> {
        sent.iter()
            .filter_map(|m| match m {
                MavMessage::STATUSTEXT(t) => Some(
                    String::from_utf8_lossy(&t.text.to_vec())
                        .trim_end_matches('\0')
                        .to_string(),
                ),
                _ => None,
            })
            .collect()
    }

    fn last_battery(sent: &[MavMessage]) -> BATTERY_STATUS_DATA {
        sent.iter()
            .rev()
            .find_map(|m| match m {
                MavMessage::BATTERY_STATUS(b) => Some(b.clone()),
                _ => None,
            })
            .expect("a BATTERY_STATUS")
    }

    fn arm(rig: &mut Rig) -> MavResult {
        only_ack(&rig.send(GCS, msgs::arm_disarm(AP, ArmAction::Arm))).result
    }

    /// Armed in ALT_HOLD at 5 m on socpilot's `msg`.
    fn hovering(p: AutopilotParams, msg: &BATTERY_STATUS_DATA) -> Rig {
        let mut rig = Rig::with(p);
        feed(&mut rig, 1.0, msg);
        rig.arm_in(CopterMode::AltHold);
        rig.core.set_altitude_target(5.0);
        feed(&mut rig, 20.0, msg);
        assert!((rig.plant.altitude_m - 5.0).abs() < 0.2);
        rig
    }

    fn healthy_pack() -> BATTERY_STATUS_DATA {
        status(&[15_400], 80, 2000)
    }

    /// Before socpilot's first voltage: unhealthy, 0 V, SOC not provided,
    /// no failsafe, arming refused; once it is in: healthy, its SOC and
    /// voltage reported, arming allowed.
    #[test]
    fn boot_without_socpilot_is_unhealthy_and_refuses_arming() {
        let mut rig = Rig::with(params(|_| {}));
        let sent = rig.run(2.0);
        let b = last_battery(&sent);
        assert_eq!(
            b.charge_state,
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNHEALTHY
        );
        assert_eq!(
            (b.voltages[0], b.battery_remaining, b.current_battery),
            (0, -1, -1)
        );
        let sys = sent
            .iter()
            .rev()
            .find_map(|m| match m {
                MavMessage::SYS_STATUS(s) => Some(s.clone()),
                _ => None,
            })
            .unwrap();
        assert!(
            !sys.onboard_control_sensors_health
                .contains(MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_BATTERY)
        );
        assert_eq!(arm(&mut rig), MavResult::MAV_RESULT_FAILED);
        assert!(texts(&rig.run(0.1)).contains(&"PreArm: Battery 1 unhealthy".to_string()));
        // socpilot's message: healthy at the next 10 Hz read.
        let sent = feed(&mut rig, 1.5, &healthy_pack());
        assert!(texts(&sent).contains(&"socpilot: battery 1 from 1/180".to_string()));
        let b = last_battery(&sent);
        assert_eq!(
            b.charge_state,
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK
        );
        assert_eq!((b.voltages[0], b.battery_remaining), (15_400, 80));
        assert_eq!((b.current_battery, b.current_consumed), (2000, 1000));
        assert_eq!(arm(&mut rig), MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(rig.core.monitor_battery().unwrap().2, Failsafe::None);
    }

    /// Only socpilot's messages count (SOCP_COMPID, SOCP_MAV_ID), only
    /// with BATT_MONITOR = 29 and the script running.
    #[test]
    fn only_socpilots_battery_status_with_the_script_and_monitor_29() {
        let other = Identity::new(SystemId(1), ComponentId(181));
        let mut rig = Rig::with(params(|_| {}));
        rig.send(other, MavMessage::BATTERY_STATUS(healthy_pack()));
        let mut id1 = healthy_pack();
        id1.id = 1;
        rig.send(SOCPILOT, MavMessage::BATTERY_STATUS(id1));
        rig.run(0.5);
        assert!(!rig.core.monitor_battery().unwrap().1, "not socpilot's");
        for p in [params(|p| p.scr_enable = 0), params(|p| p.socp.enable = 0)] {
            let mut rig = Rig::with(p);
            feed(&mut rig, 1.0, &healthy_pack());
            assert!(!rig.core.monitor_battery().unwrap().1, "no script");
        }
        // BATT_MONITOR 4: its own power module as ever.
        let mut rig = Rig::new();
        feed(&mut rig, 1.0, &status(&[12_000], 10, 100));
        assert!(rig.core.monitor_battery().is_none());
        assert_eq!(last_battery(&rig.run(1.0)).battery_remaining, 100);
    }

    /// BATT_LOW_VOLT after BATT_LOW_TIMER: "Battery 1 is low …", "Battery
    /// Failsafe", BATT_FS_LOW_ACT 1: LAND after its pause, disarmed on the
    /// ground.
    #[test]
    fn low_voltage_after_the_timer_lands() {
        let mut rig = hovering(
            params(|p| {
                p.batt_low_volt = 15.0;
                p.batt_fs_low_act = ACTION_LAND;
            }),
            &healthy_pack(),
        );
        let low = status(&[14_800], 50, 2000);
        let sent = feed(&mut rig, 10.0, &low);
        assert!(texts(&sent).is_empty(), "{:?}", texts(&sent));
        let sent = feed(&mut rig, 1.0, &low);
        assert_eq!(
            texts(&sent),
            vec!["Battery 1 is low 14.80V used 2500 mAh", "Battery Failsafe"]
        );
        assert_eq!(rig.core.heartbeat().custom_mode, MODE_LAND);
        assert_eq!(
            last_battery(&feed(&mut rig, 1.0, &low)).charge_state,
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_LOW
        );
        // The pause, then the descent and the disarm.
        let alt = rig.plant.altitude_m;
        feed(&mut rig, 2.5, &low);
        assert!((rig.plant.altitude_m - alt).abs() < 0.2, "paused");
        feed(&mut rig, 15.0, &low);
        assert!(!rig.core.armed() && rig.plant.altitude_m < 0.1);
        // A failsafe voltage refuses arming.
        assert_eq!(arm(&mut rig), MavResult::MAV_RESULT_FAILED);
        assert!(texts(&rig.run(0.1)).contains(&"PreArm: Battery 1 low voltage failsafe".into()));
    }

    /// A voltage that recovers within BATT_LOW_TIMER resets it; the
    /// sag-compensated voltage (BATT_FS_VOLTSRC 1) stays above a raw dip.
    #[test]
    fn the_timer_resets_and_fs_voltsrc_uses_the_resting_voltage() {
        let mut rig = hovering(params(|p| p.batt_low_volt = 15.0), &healthy_pack());
        for _ in 0..3 {
            feed(&mut rig, 8.0, &status(&[14_800], 50, 2000));
            feed(&mut rig, 1.0, &healthy_pack());
        }
        assert_eq!(rig.core.monitor_battery().unwrap().2, Failsafe::None);
        // A load step that sags the pack: raw below, resting above.
        let mut rig = hovering(
            params(|p| {
                p.batt_low_volt = 15.0;
                p.batt_fs_voltsrc = 1;
            }),
            &status(&[15_400], 80, 500),
        );
        feed(&mut rig, 15.0, &status(&[14_900], 80, 4000));
        assert_eq!(rig.core.monitor_battery().unwrap().2, Failsafe::None);
    }

    /// mAh from socpilot's SOC: BATT_LOW_MAH and BATT_CRT_MAH at once; the
    /// critical action takes over only if it ranks at least as high in
    /// ArduCopter's priorities (LAND above RTL); no current (−1): no mAh
    /// failsafe at all.
    #[test]
    fn soc_derived_mah_failsafes_and_their_priorities() {
        let p = params(|p| {
            p.batt_low_mah = 1500.0;
            p.batt_crt_mah = 750.0;
            p.batt_fs_low_act = ACTION_RTL;
            p.batt_fs_crt_act = ACTION_LAND;
        });
        let mut rig = hovering(p.clone(), &healthy_pack());
        let sent = feed(&mut rig, 0.5, &status(&[15_000], 29, 2000));
        assert_eq!(
            texts(&sent),
            vec!["Battery 1 is low 15.00V used 3550 mAh", "Battery Failsafe"]
        );
        assert_eq!(rig.core.failsafe_mode(), Some(MODE_RTL));
        let sent = feed(&mut rig, 0.5, &status(&[14_900], 14, 2000));
        assert_eq!(
            texts(&sent),
            vec![
                "Battery 1 is critical 14.90V used 4300 mAh",
                "Battery Failsafe"
            ]
        );
        assert_eq!(rig.core.failsafe_mode(), Some(MODE_LAND));
        // The other way round: a critical RTL after a low LAND is only said.
        let mut rig = hovering(
            params(|p| {
                p.batt_low_mah = 1500.0;
                p.batt_crt_mah = 750.0;
                p.batt_fs_low_act = ACTION_LAND;
                p.batt_fs_crt_act = ACTION_RTL;
            }),
            &healthy_pack(),
        );
        feed(&mut rig, 0.5, &status(&[15_000], 29, 2000));
        let sent = feed(&mut rig, 0.5, &status(&[14_900], 14, 2000));
        assert_eq!(
            texts(&sent),
            vec!["Battery 1 is critical 14.90V used 4300 mAh"]
        );
        assert_eq!(rig.core.failsafe_mode(), Some(MODE_LAND));
        // Critical is armed-only and never goes back: SOC up again says
        // nothing.
        assert!(texts(&feed(&mut rig, 1.0, &healthy_pack())).is_empty());
        // Current unknown: has_current is false, the mAh failsafes are off.
        let mut rig = hovering(p, &status(&[15_400], 80, -1));
        assert!(texts(&feed(&mut rig, 2.0, &status(&[15_000], 5, -1))).is_empty());
        assert_eq!(last_battery(&rig.run(1.0)).current_battery, -1);
    }

    /// SOCP_FS actions ArduCopter cannot fly without a position fall back
    /// as its set_mode_*_or_* do; TERMINATE disarms; a failsafe on the
    /// ground disarms with "Battery Failsafe - Disarming".
    #[test]
    fn failsafe_actions_fall_back_and_disarm_on_the_ground() {
        for (action, mode, said) in [
            (
                ACTION_SMARTRTL,
                Some(MODE_RTL),
                "SmartRTL Unavailable, Trying RTL Mode",
            ),
            (
                ACTION_SMARTRTL_LAND,
                Some(MODE_LAND),
                "SmartRTL Unavailable, Using Land Mode",
            ),
            (ACTION_AUTO_DO_LAND_START, Some(MODE_RTL), "Trying RTL Mode"),
            (ACTION_BRAKE_LAND, Some(MODE_LAND), "Trying Land Mode"),
        ] {
            let p = params(|p| {
                p.batt_low_mah = 1500.0;
                p.batt_fs_low_act = action;
            });
            let mut rig = hovering(p, &healthy_pack());
            let sent = feed(&mut rig, 0.5, &status(&[15_000], 20, 2000));
            assert!(
                texts(&sent).contains(&said.to_string()),
                "{action}: {:?}",
                texts(&sent)
            );
            assert_eq!(rig.core.failsafe_mode(), mode);
        }
        let p = params(|p| {
            p.batt_low_mah = 1500.0;
            p.batt_fs_low_act = ACTION_TERMINATE;
        });
        let mut rig = hovering(p.clone(), &healthy_pack());
        feed(&mut rig, 0.5, &status(&[15_000], 20, 2000));
        assert!(!rig.core.armed(), "terminated");
        // Armed on the ground: disarmed, whatever the action.
        let mut rig = Rig::with(p);
        feed(&mut rig, 1.0, &healthy_pack());
        rig.arm_in(CopterMode::AltHold);
        let sent = feed(&mut rig, 0.5, &status(&[15_000], 20, 2000));
        assert!(texts(&sent).contains(&"Battery Failsafe - Disarming".to_string()));
        assert!(!rig.core.armed());
        // A mode change by the pilot ends the failsafe's mode.
        let mut rig = hovering(
            params(|p| {
                p.batt_low_mah = 1500.0;
                p.batt_fs_low_act = ACTION_LAND;
            }),
            &healthy_pack(),
        );
        feed(&mut rig, 0.5, &status(&[15_000], 20, 2000));
        rig.core.set_mode(Seconds(rig.t), CopterMode::AltHold);
        assert_eq!(rig.core.failsafe_mode(), None);
        assert_eq!(rig.core.heartbeat().custom_mode, 2);
    }

    /// A socpilot restart (silent for 3 s) keeps the battery healthy: the
    /// script holds the last state; nothing is said, nothing trips.
    #[test]
    fn a_restart_within_socp_timeout_trips_nothing() {
        let mut rig = hovering(params(|p| p.batt_fs_low_act = ACTION_LAND), &healthy_pack());
        let sent = rig.run(3.0);
        assert!(texts(&sent).is_empty(), "{:?}", texts(&sent));
        assert!(rig.core.monitor_battery().unwrap().1, "healthy throughout");
        assert_eq!(
            last_battery(&sent).current_battery,
            2000,
            "the last current"
        );
        // Back with nothing measured yet (UNDEFINED, no voltage): held.
        let mut starting = status(&[], 80, -1);
        starting.charge_state = MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNDEFINED;
        let sent = feed(&mut rig, 1.5, &starting);
        assert!(rig.core.monitor_battery().unwrap().1, "held healthy");
        assert_eq!(last_battery(&sent).current_battery, 2000);
        let sent = feed(&mut rig, 2.0, &healthy_pack());
        assert!(texts(&sent).is_empty());
        assert_eq!(rig.core.monitor_battery().unwrap().2, Failsafe::None);
    }

    /// socpilot gone: unhealthy after SOCP_TIMEOUT (the script's warning),
    /// then after ArduPilot's 5 s "Battery 1 is missing, last: …" and
    /// "Battery Failsafe" with no action, once; the last figures frozen,
    /// arming refused. Back: healthy, and a low failsafe still acts.
    #[test]
    fn socpilot_gone_is_the_missing_failsafe_without_an_action() {
        let mut rig = hovering(
            params(|p| {
                p.batt_low_mah = 1500.0;
                p.batt_fs_low_act = ACTION_LAND;
            }),
            &healthy_pack(),
        );
        // Its last message came 0.5 s before the end of the hover.
        assert!(texts(&rig.run(4.4)).is_empty());
        let sent = rig.run(0.4);
        assert_eq!(
            texts(&sent),
            vec!["socpilot: battery 1 unhealthy, silent 5.0 s"]
        );
        assert!(!rig.core.monitor_battery().unwrap().1);
        let sent = rig.run(4.7);
        assert!(texts(&sent).is_empty(), "{:?}", texts(&sent));
        let b = last_battery(&sent);
        assert_eq!(
            b.charge_state,
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNHEALTHY
        );
        assert_eq!(
            (b.current_battery, b.current_consumed, b.battery_remaining),
            (-1, -1, 80)
        );
        let sent = rig.run(0.4);
        assert_eq!(
            texts(&sent),
            vec![
                "Battery 1 is missing, last: 15.40V used 1000 mAh",
                "Battery Failsafe"
            ]
        );
        assert_eq!(rig.core.monitor_battery().unwrap().2, Failsafe::Unhealthy);
        assert_eq!(rig.core.failsafe_mode(), None, "no action");
        assert!(rig.core.armed());
        assert!(texts(&rig.run(30.0)).is_empty(), "said once");
        // Back: healthy; a low SOC still lands (LAND outranks no action).
        let sent = feed(&mut rig, 1.0, &healthy_pack());
        assert_eq!(texts(&sent), vec!["socpilot: BATTERY_STATUS back"]);
        let sent = feed(&mut rig, 0.5, &status(&[15_000], 20, 2000));
        assert!(texts(&sent).contains(&"Battery Failsafe".to_string()));
        assert_eq!(rig.core.failsafe_mode(), Some(MODE_LAND));
    }

    /// Without the script's hand-overs (SOCP_ENABLE set to 0 in flight)
    /// the backend's own timeout makes it unhealthy after 5 s.
    #[test]
    fn the_backends_own_timeout() {
        let mut rig = hovering(params(|_| {}), &healthy_pack());
        rig.core
            .set_param(&crate::link::ParamId::known("SOCP_ENABLE"), 0.0)
            .unwrap();
        rig.run(4.4);
        assert!(rig.core.monitor_battery().unwrap().1);
        rig.run(1.0);
        assert!(!rig.core.monitor_battery().unwrap().1);
    }

    /// BATT_ARM_VOLT, BATT_ARM_MAH and inverted thresholds refuse arming.
    #[test]
    fn arming_checks() {
        for (set, why) in [
            (
                (|p: &mut AutopilotParams| p.batt_arm_volt = 15.5) as fn(&mut AutopilotParams),
                "PreArm: Battery 1 below minimum arming voltage",
            ),
            (
                |p: &mut AutopilotParams| p.batt_arm_mah = 4500.0,
                "PreArm: Battery 1 below minimum arming capacity",
            ),
            (
                |p: &mut AutopilotParams| {
                    p.batt_low_mah = 500.0;
                    p.batt_crt_mah = 500.0
                },
                "PreArm: Battery 1 capacity failsafe critical >= low",
            ),
            (
                |p: &mut AutopilotParams| p.batt_crt_volt = 11.0,
                "PreArm: Battery 1 voltage failsafe critical >= low",
            ),
        ] {
            let mut rig = Rig::with(params(set));
            feed(&mut rig, 1.0, &healthy_pack());
            assert_eq!(arm(&mut rig), MavResult::MAV_RESULT_FAILED, "{why}");
            // Cut to STATUSTEXT's 50 characters, as ArduPilot's buffer is.
            let said: String = why.chars().take(50).collect();
            assert!(texts(&rig.run(0.1)).contains(&said), "{why}");
        }
        let mut rig = Rig::with(params(|p| p.batt_arm_mah = 3500.0));
        feed(&mut rig, 1.0, &healthy_pack());
        assert_eq!(
            arm(&mut rig),
            MavResult::MAV_RESULT_ACCEPTED,
            "4000 mAh left"
        );
    }

    /// No consumed mAh from the script (SOCP_MAH_SRC 1, socpilot's count
    /// unknown): ArduPilot integrates the current between hand-overs.
    #[test]
    fn consumed_mah_is_integrated_when_the_script_gives_none() {
        let mut msg = status(&[15_400], -1, 3600);
        msg.current_consumed = -1;
        let mut rig = Rig::with(params(|p| p.socp.mah_src = 1));
        feed(&mut rig, 11.0, &msg);
        let b = last_battery(&rig.run(0.5));
        // 36 A for 10.5 s between the first and last hand-over: 105 mAh.
        assert!(
            (b.current_consumed - 105).abs() <= 1,
            "{}",
            b.current_consumed
        );
        assert_eq!(b.battery_remaining, 97, "from the mAh, truncated");
    }
}
