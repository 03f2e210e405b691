//! The checks, pure: the configured [`Settings`] and what was read from
//! the autopilot ([`Facts`]) in, one [`Finding`] per item checked out.
//!
//! Where the daemon checks the same thing at run time (the sag
//! compensations, the hover learner, the guided timeout, the altitude
//! rate, feed-forward on PX4), the rule here is the daemon's, from the
//! same constants and settings, so preflight and the daemon never
//! disagree on what flies.

use std::collections::BTreeMap;

use mavlink::dialects::common::MavParamType;
use serde::Serialize;

use crate::config::{SensorSource, Settings};
use crate::control::{FeedforwardVia, ThrustMode};
use crate::controller::{MAX_ALTITUDE_PERIOD_S, guided_timeout_param};
use crate::link::ids::{ComponentId, Identity};
use crate::link::messages::{GUID_OPTIONS_THRUST_AS_THRUST, ParamId, params};
use crate::link::tracker::Flavour;

/// One parameter as the autopilot reported it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamValue {
    pub value: f64,
    /// Its MAVLink type (PX4's parameter file names it).
    pub param_type: MavParamType,
}

/// What the link showed, beyond the parameters.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkFacts {
    /// The altitude telemetry's typical interval, s, as the daemon
    /// measures it ([`AutopilotTracker::altitude_period`]); `None` when
    /// not measured or too few arrived.
    ///
    /// [`AutopilotTracker::altitude_period`]: crate::link::tracker::AutopilotTracker::altitude_period
    pub altitude_period_s: Option<f64>,
    /// Whether the altitude rate was measured at all (set-point mode only).
    pub altitude_measured: bool,
    /// The autopilot's frames that carried a signature.
    pub signed_frames: u64,
    /// Those whose signature was verified with socpilot's key.
    pub verified_frames: u64,
    /// The autopilot's frames without a signature.
    pub unsigned_frames: u64,
    /// Frames refused for a signature that did not verify (anyone's).
    pub bad_signature_frames: u64,
}

/// Everything read from the autopilot.
#[derive(Debug, Clone, PartialEq)]
pub struct Facts {
    pub flavour: Flavour,
    /// Who sent the autopilot's HEARTBEAT.
    pub autopilot: Identity,
    pub params: BTreeMap<ParamId, ParamValue>,
    /// How many parameters the autopilot says it has.
    pub param_count: Option<u16>,
    pub link: LinkFacts,
}

/// How much a finding matters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Severity {
    /// As wanted.
    Ok,
    /// Flies, but not as socpilot's guide says.
    Warning,
    /// Must be fixed before flight: socpilot would refuse, or the vehicle
    /// would misbehave.
    Error,
}

/// What was seen of an item.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Observed {
    Number(f64),
    Text(String),
    /// Not reported by the autopilot (serialised as `null`).
    Missing,
}

impl std::fmt::Display for Observed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Number(v) => f.write_str(&number(*v)),
            Self::Text(t) => f.write_str(t),
            Self::Missing => f.write_str("missing"),
        }
    }
}

/// One item checked: a parameter (or a link or configuration item), its
/// value, the value wanted and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Finding {
    /// The parameter's name, or `link: …` / a configuration key.
    pub parameter: String,
    pub value: Observed,
    /// The value wanted, in words ("29", "≤ 0.5", "bit 3 set").
    pub wanted: String,
    /// The value to set, where one value fixes it (what `--params-file`
    /// writes).
    pub recommended: Option<f64>,
    pub why: String,
    pub severity: Severity,
}

/// A number as a person writes it: whole numbers without a fraction, the
/// rest to at most four decimals.
pub fn number(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.4}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// What a parameter must be.
#[derive(Debug, Clone, Copy)]
enum Want {
    Eq(f64),
    /// 0 or below: off (MOT_BAT_VOLT_MAX, whose value above 0 the daemon
    /// takes for the autopilot's own compensation).
    Off,
    AtMost(f64),
    /// Within `tol` of the value.
    Near(f64, f64),
    /// These bits set.
    Bits(u32),
    /// Not this value; `recommended` fixes it.
    Not(f64, Option<f64>),
}

impl Want {
    fn ok(self, v: f64) -> bool {
        match self {
            Self::Eq(w) => v == w,
            Self::Off => v <= 0.0,
            Self::AtMost(w) => v <= w,
            Self::Near(w, tol) => (v - w).abs() <= tol,
            Self::Bits(b) => v >= 0.0 && (v as u32) & b == b,
            Self::Not(w, _) => v != w,
        }
    }

    fn words(self) -> String {
        match self {
            Self::Eq(w) => number(w),
            Self::Off => "0 (off)".to_string(),
            Self::AtMost(w) => format!("≤ {}", number(w)),
            Self::Near(w, tol) => format!("{} (± {})", number(w), number(tol)),
            Self::Bits(b) => format!("bit {} set (+{b})", b.trailing_zeros()),
            Self::Not(w, _) => format!("not {}", number(w)),
        }
    }

    fn recommended(self, v: Option<f64>) -> Option<f64> {
        match self {
            Self::Eq(w) | Self::AtMost(w) | Self::Near(w, _) => Some(w),
            Self::Off => Some(0.0),
            Self::Bits(b) => Some(f64::from(v.map_or(0, |v| v.max(0.0) as u32) | b)),
            Self::Not(_, r) => r,
        }
    }
}

/// PX4's COM_OBL_RC_ACT values that keep the vehicle safe without a pilot:
/// Hold (AUTO.LOITER, recommended), Land, Return.
const PX4_OFFBOARD_LOSS_SAFE: &[f64] = &[5.0, 4.0, 3.0];
/// COM_RC_IN_MODE 4: stick input disabled (no RC, no joystick).
const PX4_RC_IN_DISABLED: f64 = 4.0;
/// ArduPilot's BATT_MONITOR for the scripting backend.
const BATT_MONITOR_SCRIPTING: f64 = 29.0;
/// How far a capacity or mAh threshold may be from the profile's, as a
/// fraction of the capacity.
const MAH_TOLERANCE: f64 = 0.01;
/// How far PX4's BAT_*_THR may be from `[battery.thresholds]`.
const THR_TOLERANCE: f64 = 0.005;

/// The parameter prefix of ArduPilot battery instance `n` (1 = `BATT_`,
/// 2–9 `BATT2_`…, 10–16 `BATTA_`…`BATTG_`), as the script's SOCP_BATT
/// numbers them.
pub fn batt_prefix(n: u8) -> String {
    match n {
        0 | 1 => "BATT_".to_string(),
        2..=9 => format!("BATT{n}_"),
        _ => format!("BATT{}_", char::from(b'A' + (n.min(16) - 10))),
    }
}

struct Rules<'a> {
    s: &'a Settings,
    f: &'a Facts,
    out: Vec<Finding>,
}

impl Rules<'_> {
    fn value(&self, name: &str) -> Option<f64> {
        ParamId::new(name)
            .ok()
            .and_then(|id| self.f.params.get(&id))
            .map(|p| p.value)
    }

    fn push(
        &mut self,
        parameter: impl Into<String>,
        value: Observed,
        wanted: impl Into<String>,
        recommended: Option<f64>,
        why: impl Into<String>,
        severity: Severity,
    ) {
        self.out.push(Finding {
            parameter: parameter.into(),
            value,
            wanted: wanted.into(),
            recommended,
            why: why.into(),
            severity,
        });
    }

    /// Checks parameter `name` against `want`: `bad` if it is not as
    /// wanted; if the autopilot did not report it, `missing` (nothing when
    /// `None`: the parameter is optional on this firmware).
    fn param(
        &mut self,
        name: &str,
        want: Want,
        why: &str,
        bad: Severity,
        missing: Option<Severity>,
    ) {
        let v = self.value(name);
        let (value, severity) = match v {
            Some(v) if want.ok(v) => (Observed::Number(v), Severity::Ok),
            Some(v) => (Observed::Number(v), bad),
            None => match missing {
                Some(sev) => (Observed::Missing, sev),
                None => return,
            },
        };
        // A missing parameter cannot be set: nothing to recommend.
        let recommended = v.and_then(|v| want.recommended(Some(v)));
        self.push(name, value, want.words(), recommended, why, severity);
    }

    fn mode(&self) -> ThrustMode {
        self.s.config.thrust.mode
    }

    /// socpilot is the autopilot's battery (its ADC or the simulated one),
    /// not reading the autopilot's own power module.
    fn socpilot_is_the_battery(&self) -> bool {
        self.s.config.sensor.source != SensorSource::Mavlink
    }

    fn capacity_mah(&self) -> f64 {
        (self.s.profile.capacity_ah() * 1000.0).round()
    }

    fn common(&mut self) {
        let settings = self.s;
        let m = &settings.config.mavlink;
        let sysid_name = match self.f.flavour {
            Flavour::Px4 => "MAV_SYS_ID",
            _ if self.value("MAV_SYSID").is_some() => "MAV_SYSID",
            _ => "SYSID_THISMAV",
        };
        let heard = self.f.autopilot.system.get();
        self.push(
            sysid_name,
            Observed::Number(f64::from(heard)),
            format!("{} (mavlink.system_id)", m.system_id),
            self.value(sysid_name).map(|_| f64::from(m.system_id)),
            "socpilot is a component of the vehicle: it listens to the autopilot of \
             mavlink.system_id only and sends its battery under that id (or change \
             mavlink.system_id)",
            if heard == m.system_id {
                Severity::Ok
            } else {
                Severity::Error
            },
        );
        let comp = self.f.autopilot.component.get();
        self.push(
            "mavlink.autopilot_component",
            Observed::Number(f64::from(comp)),
            m.autopilot_component.to_string(),
            None,
            "the component socpilot takes for the autopilot; the one heard is another",
            if comp == m.autopilot_component {
                Severity::Ok
            } else {
                Severity::Error
            },
        );
        let read = self.f.params.len();
        let (severity, value) = match self.f.param_count {
            _ if read == 0 => (Severity::Error, "none read".to_string()),
            Some(n) if read < usize::from(n) => (Severity::Warning, format!("{read} of {n}")),
            Some(n) => (Severity::Ok, format!("{read} of {n}")),
            None => (Severity::Warning, format!("{read} of an unknown count")),
        };
        self.push(
            "link: parameters",
            Observed::Text(value),
            "all",
            None,
            "what was not read is reported missing below; an autopilot that answers no \
             parameter request may be refusing socpilot's frames (signing)",
            severity,
        );
        self.signing();
    }

    fn signing(&mut self) {
        let settings = self.s;
        let sig = &settings.config.mavlink.signing;
        let l = self.f.link;
        let key = sig.key_file.is_some();
        let (value, wanted, why, severity) = if l.bad_signature_frames > 0 && l.verified_frames == 0
        {
            (
                format!("{} frames signed with another key", l.bad_signature_frames),
                "signed with mavlink.signing.key_file",
                "the autopilot signs with a key socpilot does not have: the daemon \
                 refuses its frames and it refuses socpilot's",
                Severity::Error,
            )
        } else if key && l.unsigned_frames > 0 && sig.enforce {
            (
                "unsigned".to_string(),
                "signed with mavlink.signing.key_file",
                "with signing.enforce the daemon drops every unsigned frame: it would never \
                 hear this autopilot",
                Severity::Error,
            )
        } else if key && l.unsigned_frames > 0 {
            (
                "unsigned".to_string(),
                "signed with mavlink.signing.key_file",
                "socpilot signs but the autopilot does not: anyone on the link can command \
                 it. Give it the same key (the ground station's signing setup), then set \
                 signing.enforce",
                Severity::Warning,
            )
        } else if !key && l.signed_frames > 0 {
            (
                "signed".to_string(),
                "unsigned, or signed with mavlink.signing.key_file",
                "an autopilot that signs refuses socpilot's unsigned frames: its battery and \
                 commands would never arrive. Set mavlink.signing.key_file to its key",
                Severity::Error,
            )
        } else {
            (
                if key { "signed" } else { "unsigned" }.to_string(),
                "as mavlink.signing",
                "the autopilot's frames are as socpilot's signing configuration expects",
                Severity::Ok,
            )
        };
        self.push(
            "link: signing",
            Observed::Text(value),
            wanted,
            None,
            why,
            severity,
        );
    }

    fn altitude_rate(&mut self) {
        if self.mode() != ThrustMode::Setpoint || !self.f.link.altitude_measured {
            return;
        }
        let min_hz = (1.0 / MAX_ALTITUDE_PERIOD_S).ceil();
        let (value, severity) = match self.f.link.altitude_period_s {
            Some(p) if p <= MAX_ALTITUDE_PERIOD_S => (format!("{:.0} Hz", 1.0 / p), Severity::Ok),
            Some(p) => (format!("{:.1} Hz", 1.0 / p), Severity::Error),
            None => ("too few arrived".to_string(), Severity::Error),
        };
        self.push(
            "link: GLOBAL_POSITION_INT rate",
            Observed::Text(value),
            format!("≥ {min_hz:.0} Hz"),
            None,
            "set-point mode flies socpilot's altitude loop on it (asked for at 50 Hz); \
             slower, the daemon does not engage (a faster link, or fewer other streams)",
            severity,
        );
    }

    /// The daemon's own refusals (controller setup): the autopilot's sag
    /// compensation, and in feed-forward mode its hover learner, checked
    /// on any autopilot that has them.
    fn double_compensation(&mut self) {
        if self.mode() == ThrustMode::Off {
            return;
        }
        let ap = self.f.flavour == Flavour::ArduPilot;
        let px4 = self.f.flavour == Flavour::Px4;
        self.param(
            params::MOT_BAT_VOLT_MAX.as_str(),
            Want::Off,
            "ArduPilot's own voltage compensation on top of kb(SOC) compensates twice: \
             socpilot refuses to compensate while it is set",
            Severity::Error,
            ap.then_some(Severity::Warning),
        );
        self.param(
            params::MC_BAT_SCALE_EN.as_str(),
            Want::Eq(0.0),
            "PX4's thrust scaling by voltage on top of kb(SOC) compensates twice: socpilot \
             refuses to compensate while it is on",
            Severity::Error,
            px4.then_some(Severity::Warning),
        );
        if self.mode() == ThrustMode::Feedforward {
            self.param(
                params::MOT_HOVER_LEARN.as_str(),
                Want::Eq(0.0),
                "the learner follows the sagging pack itself, fights socpilot's hover \
                 value and saves what it learnt: socpilot refuses while it is on",
                Severity::Error,
                ap.then_some(Severity::Warning),
            );
        }
    }

    fn guided_timeout(&mut self) {
        if self.mode() != ThrustMode::Setpoint {
            return;
        }
        let Some(id) = matches!(self.f.flavour, Flavour::ArduPilot | Flavour::Px4)
            .then(|| guided_timeout_param(self.f.flavour))
        else {
            return;
        };
        let max = self.s.config.safety.max_guid_timeout_s;
        self.param(
            id.as_str(),
            Want::AtMost(max),
            "how long a lost link or a stopped socpilot leaves the vehicle on the last \
             set-point; socpilot engages only while it is at most \
             safety.max_guid_timeout_s (and known)",
            Severity::Error,
            Some(Severity::Error),
        );
    }

    fn ardupilot(&mut self) {
        let mode = self.mode();
        let settings = self.s;
        let ff = &settings.config.thrust.feedforward;
        let battery = self.socpilot_is_the_battery();
        let hover_bridge = mode == ThrustMode::Feedforward && ff.via == FeedforwardVia::Bridge;
        if battery || hover_bridge {
            self.param(
                "SCR_ENABLE",
                Want::Eq(1.0),
                "Lua scripting runs socpilot_battery.lua, ArduPilot's only way to take \
                 socpilot's BATTERY_STATUS and hover value (reboot after setting it)",
                Severity::Error,
                Some(Severity::Error),
            );
            self.script();
        }
        let instance = self
            .value("SOCP_BATT")
            .map_or(1, |n| n.clamp(1.0, 16.0) as u8);
        if battery {
            self.ardupilot_battery(&batt_prefix(instance));
        } else {
            let own = self.s.config.sensor.mavlink_battery_id.saturating_add(1);
            self.param(
                &format!("{}MONITOR", batt_prefix(own)),
                Want::Not(BATT_MONITOR_SCRIPTING, None),
                "with sensor.source = \"mavlink\" socpilot reads this monitor: the scripting \
                 backend would hand socpilot its own estimate back instead of a measurement",
                Severity::Error,
                None,
            );
        }
        self.double_compensation();
        match mode {
            ThrustMode::Setpoint => {
                self.param(
                    params::GUID_OPTIONS.as_str(),
                    Want::Bits(GUID_OPTIONS_THRUST_AS_THRUST),
                    "without bit 3 ArduPilot reads SET_ATTITUDE_TARGET's thrust as a climb \
                     rate (0.5 = hold), not as the thrust socpilot commands",
                    Severity::Error,
                    Some(Severity::Error),
                );
                self.guided_timeout();
                self.altitude_rate();
            }
            ThrustMode::Feedforward if ff.via == FeedforwardVia::Bridge => {
                if self.value("SOCP_ENABLE").is_some() {
                    self.param(
                        "SOCP_HOVER",
                        Want::Eq(1.0),
                        "the script applies socpilot's hover value only with SOCP_HOVER = 1; \
                         socpilot engages once the script reports it flying",
                        Severity::Error,
                        Some(Severity::Error),
                    );
                }
            }
            ThrustMode::Feedforward => self.push(
                "thrust.feedforward.via",
                Observed::Text("param_set".into()),
                "bridge",
                None,
                "every PARAM_SET is saved to ArduPilot's parameter storage, which wears; the \
                 script sets MOT_THST_HOVER without saving it",
                Severity::Warning,
            ),
            ThrustMode::Rc => {
                let m = &settings.config;
                self.param(
                    params::SYSID_MYGCS.as_str(),
                    Want::Eq(f64::from(m.mavlink.system_id)),
                    "ArduPilot takes RC_CHANNELS_OVERRIDE from SYSID_MYGCS only: socpilot's \
                     system id (mavlink.system_id)",
                    Severity::Error,
                    Some(Severity::Error),
                );
                self.param(
                    params::RCMAP_THROTTLE.as_str(),
                    Want::Eq(f64::from(m.thrust.rc.channel)),
                    "socpilot overrides channel thrust.rc.channel: it must be the throttle",
                    Severity::Error,
                    None,
                );
                self.param(
                    params::RC_OVERRIDE_TIME.as_str(),
                    Want::Not(0.0, Some(3.0)),
                    "0 makes every RC override time out at once",
                    Severity::Error,
                    None,
                );
            }
            ThrustMode::Off => {}
        }
    }

    /// socpilot's script: running (its SOCP_* table exists only then) and
    /// listening to socpilot's battery.
    fn script(&mut self) {
        if self.value("SOCP_ENABLE").is_none() {
            self.push(
                "SOCP_ENABLE",
                Observed::Missing,
                "1 (socpilot_battery.lua running)",
                None,
                "the script's SOCP_* parameters exist only while it runs: copy \
                 socpilot_battery.lua to APM/scripts/ on the SD card and reboot",
                Severity::Error,
            );
            return;
        }
        let settings = self.s;
        let m = &settings.config.mavlink;
        self.param(
            "SOCP_ENABLE",
            Want::Eq(1.0),
            "0 makes the script hand nothing over",
            Severity::Error,
            Some(Severity::Error),
        );
        self.param(
            "SOCP_COMPID",
            Want::Eq(f64::from(ComponentId::BATTERY.get())),
            "the component socpilot sends BATTERY_STATUS from (its battery, 180)",
            Severity::Error,
            Some(Severity::Error),
        );
        let battery_id = f64::from(m.battery_id);
        let any = -1.0;
        self.out.push(self.one_of(
            "SOCP_MAV_ID",
            &[battery_id, any],
            "the BATTERY_STATUS id the script takes: mavlink.battery_id (or -1, any)",
        ));
        let sysid = f64::from(m.system_id);
        self.out.push(self.one_of(
            "SOCP_SYSID",
            &[0.0, sysid],
            "the system the script takes socpilot's battery from: 0 (the vehicle's own) or \
             mavlink.system_id",
        ));
    }

    /// A parameter that may be any of `ok` (the first recommended), an
    /// error otherwise or when missing.
    fn one_of(&self, name: &str, ok: &[f64], why: &str) -> Finding {
        let v = self.value(name);
        let words: Vec<String> = ok.iter().map(|w| number(*w)).collect();
        Finding {
            parameter: name.to_string(),
            value: v.map_or(Observed::Missing, Observed::Number),
            wanted: words.join(" or "),
            recommended: v.and(ok.first().copied()),
            why: why.to_string(),
            severity: match v {
                Some(v) if ok.contains(&v) => Severity::Ok,
                _ => Severity::Error,
            },
        }
    }

    fn ardupilot_battery(&mut self, prefix: &str) {
        let cap = self.capacity_mah();
        let settings = self.s;
        let th = settings.profile.spec.thresholds;
        let spec = &settings.profile.spec;
        self.param(
            &format!("{prefix}MONITOR"),
            Want::Eq(BATT_MONITOR_SCRIPTING),
            "29 is the scripting backend socpilot's script feeds (the instance SOCP_BATT \
             names; reboot after setting it)",
            Severity::Error,
            Some(Severity::Error),
        );
        let why = format!(
            "the script turns socpilot's SOC into consumed mAh against it: the profile's \
             pack is {} mAh × {} in parallel",
            number(spec.capacity_mah),
            spec.packs_parallel
        );
        self.param(
            &format!("{prefix}CAPACITY"),
            Want::Near(cap, (cap * MAH_TOLERANCE).round()),
            &why,
            Severity::Error,
            Some(Severity::Error),
        );
        for (suffix, pct, what) in [
            ("LOW_MAH", th.low_pct, "low_pct"),
            ("CRT_MAH", th.critical_pct, "critical_pct"),
        ] {
            let wanted = (cap * pct / 100.0).round();
            self.param(
                &format!("{prefix}{suffix}"),
                Want::Near(wanted, (cap * MAH_TOLERANCE).round()),
                &format!(
                    "remaining mAh for ArduPilot's failsafe, on socpilot's SOC: \
                     battery.thresholds.{what} ({} %) of {} mAh, so it acts when \
                     socpilot's charge state changes (0 turns it off)",
                    number(pct),
                    number(cap)
                ),
                Severity::Warning,
                Some(Severity::Warning),
            );
        }
        for suffix in ["FS_LOW_ACT", "FS_CRT_ACT"] {
            self.param(
                &format!("{prefix}{suffix}"),
                Want::Not(0.0, None),
                "0 makes the failsafe do nothing but warn: choose Land (1) or RTL (2)",
                Severity::Warning,
                None,
            );
        }
    }

    fn px4(&mut self) {
        let mode = self.mode();
        let battery = self.socpilot_is_the_battery();
        let settings = self.s;
        let spec = &settings.profile.spec;
        if battery {
            self.param(
                "BAT1_SOURCE",
                Want::Eq(1.0),
                "1 (external) makes PX4 take battery 1 from socpilot's BATTERY_STATUS",
                Severity::Error,
                Some(Severity::Error),
            );
        } else {
            self.param(
                "BAT1_SOURCE",
                Want::Eq(0.0),
                "with sensor.source = \"mavlink\" socpilot reads PX4's power module: external \
                 would hand socpilot its own estimate back instead of a measurement",
                Severity::Error,
                None,
            );
        }
        let cells = f64::from(spec.cells_series);
        let cap = self.capacity_mah();
        self.param(
            "BAT1_N_CELLS",
            Want::Eq(cells),
            "the profile's cells in series: PX4 and the ground station show per-cell figures \
             from it",
            Severity::Warning,
            None,
        );
        self.param(
            "BAT1_CAPACITY",
            Want::Near(cap, (cap * MAH_TOLERANCE).round()),
            "the profile's capacity (mAh × packs in parallel)",
            Severity::Warning,
            None,
        );
        if battery {
            let th = self.s.profile.spec.thresholds;
            for (name, pct, key, (lo, hi)) in [
                ("BAT_LOW_THR", th.low_pct, "low_pct", (0.12, 0.5)),
                (
                    "BAT_CRIT_THR",
                    th.critical_pct,
                    "critical_pct",
                    (0.05, 0.25),
                ),
                (
                    "BAT_EMERGEN_THR",
                    th.emergency_pct,
                    "emergency_pct",
                    (0.03, 0.1),
                ),
            ] {
                let fraction = pct / 100.0;
                let settable = fraction.clamp(lo, hi);
                let note = if settable == fraction {
                    String::new()
                } else {
                    format!(" ({} is outside PX4's {lo}–{hi})", number(fraction))
                };
                self.param(
                    name,
                    Want::Near(settable, THR_TOLERANCE),
                    &format!(
                        "PX4's warnings and COM_LOW_BAT_ACT come from socpilot's remaining \
                         charge against it: battery.thresholds.{key} as a fraction{note}"
                    ),
                    Severity::Warning,
                    Some(Severity::Warning),
                );
            }
            self.param(
                "COM_FLTT_LOW_ACT",
                Want::Eq(0.0),
                "PX4 ignores the time remaining in socpilot's BATTERY_STATUS (its receiver \
                 leaves it 0): its remaining-flight-time failsafe then acts right after \
                 take-off",
                Severity::Error,
                None,
            );
        }
        self.double_compensation();
        match mode {
            ThrustMode::Setpoint => {
                self.guided_timeout();
                self.offboard_loss();
                self.altitude_rate();
            }
            ThrustMode::Feedforward
                if self.s.config.thrust.feedforward.via == FeedforwardVia::Bridge =>
            {
                self.push(
                    "thrust.feedforward.via",
                    Observed::Text("bridge".into()),
                    "param_set (or thrust.mode = \"setpoint\")",
                    None,
                    "PX4 has no script that could set the hover thrust without saving it: \
                     the daemon refuses feed-forward on PX4 unless via = \"param_set\" \
                     accepts a saved write each time",
                    Severity::Error,
                );
            }
            ThrustMode::Feedforward => {
                self.param(
                    "MPC_USE_HTE",
                    Want::Eq(0.0),
                    "PX4's hover-thrust estimator and socpilot's MPC_THR_HOVER writes would \
                     chase each other",
                    Severity::Warning,
                    None,
                );
            }
            ThrustMode::Rc => self.push(
                "thrust.mode",
                Observed::Text("rc".into()),
                "setpoint",
                None,
                "rc mode follows ArduPilot's RC override rules; with PX4 use set-point mode",
                Severity::Warning,
            ),
            ThrustMode::Off => {}
        }
        self.forwarding();
    }

    /// COM_OBL_RC_ACT: where PX4 goes when socpilot's set-points stop.
    fn offboard_loss(&mut self) {
        let name = "COM_OBL_RC_ACT";
        let Some(v) = self.value(name) else {
            self.push(
                name,
                Observed::Missing,
                "5 (Hold) or 4 (Land)",
                None,
                "where PX4 goes when socpilot's set-points stop in OFFBOARD",
                Severity::Warning,
            );
            return;
        };
        let needs_pilot = matches!(v as i64, 0..=2) && v.fract() == 0.0;
        let no_rc = self.value("COM_RC_IN_MODE") == Some(PX4_RC_IN_DISABLED);
        let (severity, why) = if PX4_OFFBOARD_LOSS_SAFE.contains(&v) {
            (
                Severity::Ok,
                "where PX4 goes when socpilot's set-points stop in OFFBOARD".to_string(),
            )
        } else if needs_pilot && no_rc {
            (
                Severity::Error,
                format!(
                    "{name} {} (position, altitude or stabilized mode) needs a pilot's sticks, \
                     and COM_RC_IN_MODE = 4 disables them: when socpilot's set-points stop \
                     nobody flies",
                    number(v)
                ),
            )
        } else if needs_pilot {
            (
                Severity::Warning,
                format!(
                    "{name} {} (position, altitude or stabilized mode) needs RC or a joystick \
                     when socpilot's set-points stop; without one in hand, Hold (5) or Land \
                     (4) keep the vehicle safe",
                    number(v)
                ),
            )
        } else {
            (
                Severity::Error,
                format!(
                    "{name} {}: terminating or disarming when socpilot's set-points stop drops \
                     the vehicle",
                    number(v)
                ),
            )
        };
        self.push(
            name,
            Observed::Number(v),
            "5 (Hold), 4 (Land) or 3 (Return)",
            Some(5.0),
            why,
            severity,
        );
    }

    /// MAV_n_FORWARD on every configured MAVLink instance.
    fn forwarding(&mut self) {
        for n in 0..=3 {
            if self.value(&format!("MAV_{n}_CONFIG")) == Some(0.0) {
                continue;
            }
            self.param(
                &format!("MAV_{n}_FORWARD"),
                Want::Eq(1.0),
                "PX4 forwards between instances only where both forward: the ground station \
                 then sees socpilot's own battery, SOCP_KB and STATUSTEXT",
                Severity::Warning,
                None,
            );
        }
    }
}

/// Every check the configured mode needs on this autopilot, in the order
/// shown; those not [`Severity::Ok`] are the findings.
pub fn check(settings: &Settings, facts: &Facts) -> Vec<Finding> {
    let mut r = Rules {
        s: settings,
        f: facts,
        out: Vec::new(),
    };
    match facts.flavour {
        Flavour::ArduPilot | Flavour::Px4 => r.common(),
        Flavour::Other(a) => {
            r.push(
                "autopilot",
                Observed::Text(format!("{a:?}")),
                "ArduPilot or PX4",
                None,
                "socpilot knows the parameters and modes of ArduPilot and PX4 only",
                Severity::Error,
            );
            return r.out;
        }
    }
    match facts.flavour {
        Flavour::ArduPilot => r.ardupilot(),
        Flavour::Px4 => r.px4(),
        Flavour::Other(_) => {}
    }
    r.out
}

/// Whether the vehicle is ready: no finding is an error.
pub fn ready(findings: &[Finding]) -> bool {
    findings.iter().all(|f| f.severity != Severity::Error)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use crate::link::ids::SystemId;
    use mavlink::dialects::common::MavParamType;

    fn facts(flavour: Flavour, params: &[(&str, f64)]) -> Facts {
        let params: BTreeMap<ParamId, ParamValue> = params
            .iter()
            .map(|(n, v)| {
                (
                    ParamId::new(n).unwrap(),
                    ParamValue {
                        value: *v,
                        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
                    },
                )
            })
            .collect();
        Facts {
            flavour,
            autopilot: Identity::new(SystemId(1), ComponentId::AUTOPILOT),
            param_count: Some(params.len() as u16),
            params,
            link: LinkFacts {
                altitude_period_s: Some(0.02),
                altitude_measured: true,
                unsigned_frames: 10,
                ..LinkFacts::default()
            },
        }
    }

    fn settings(mode: ThrustMode) -> Settings {
        let mut s = Config::defaults();
        s.config.thrust.mode = mode;
        s
    }

    fn finding<'a>(all: &'a [Finding], name: &str) -> &'a Finding {
        all.iter()
            .find(|f| f.parameter == name)
            .unwrap_or_else(|| panic!("{name} not checked: {all:#?}"))
    }

    /// The default pack: zippy 5000 mAh, one pack, thresholds 30/15/10 %.
    const GOOD_ARDUPILOT: &[(&str, f64)] = &[
        ("SCR_ENABLE", 1.0),
        ("SOCP_ENABLE", 1.0),
        ("SOCP_BATT", 1.0),
        ("SOCP_COMPID", 180.0),
        ("SOCP_MAV_ID", 0.0),
        ("SOCP_SYSID", 0.0),
        ("SOCP_HOVER", 1.0),
        ("BATT_MONITOR", 29.0),
        ("BATT_CAPACITY", 5000.0),
        ("BATT_LOW_MAH", 1500.0),
        ("BATT_CRT_MAH", 750.0),
        ("BATT_FS_LOW_ACT", 2.0),
        ("BATT_FS_CRT_ACT", 1.0),
        ("MOT_BAT_VOLT_MAX", 0.0),
        ("MOT_HOVER_LEARN", 0.0),
        ("GUID_OPTIONS", 8.0),
        ("GUID_TIMEOUT", 0.5),
        ("SYSID_MYGCS", 1.0),
        ("RCMAP_THROTTLE", 3.0),
        ("RC_OVERRIDE_TIME", 3.0),
    ];

    #[test]
    fn a_good_ardupilot_passes_in_every_mode() {
        for mode in [
            ThrustMode::Off,
            ThrustMode::Setpoint,
            ThrustMode::Feedforward,
            ThrustMode::Rc,
        ] {
            let s = settings(mode);
            assert_eq!(s.profile.capacity_ah(), 5.0, "the test's pack");
            let all = check(&s, &facts(Flavour::ArduPilot, GOOD_ARDUPILOT));
            let bad: Vec<_> = all.iter().filter(|f| f.severity != Severity::Ok).collect();
            assert!(bad.is_empty(), "{mode:?}: {bad:#?}");
            assert!(ready(&all));
        }
    }

    #[test]
    fn set_point_mode_on_ardupilot_needs_thrust_as_thrust_and_a_short_timeout() {
        let mut p = GOOD_ARDUPILOT.to_vec();
        p.retain(|(n, _)| !["GUID_OPTIONS", "GUID_TIMEOUT"].contains(n));
        p.push(("GUID_OPTIONS", 1.0));
        p.push(("GUID_TIMEOUT", 3.0));
        let mut f = facts(Flavour::ArduPilot, &p);
        f.link.altitude_period_s = Some(0.25);
        let all = check(&settings(ThrustMode::Setpoint), &f);
        let g = finding(&all, "GUID_OPTIONS");
        assert_eq!((g.severity, g.recommended), (Severity::Error, Some(9.0)));
        let t = finding(&all, "GUID_TIMEOUT");
        assert_eq!((t.severity, t.recommended), (Severity::Error, Some(0.5)));
        assert_eq!(t.wanted, "≤ 0.5");
        let rate = finding(&all, "link: GLOBAL_POSITION_INT rate");
        assert_eq!(rate.severity, Severity::Error);
        assert_eq!(rate.value, Observed::Text("4.0 Hz".into()));
        assert!(!ready(&all));
        // Not measured (another mode): not checked.
        f.link.altitude_measured = false;
        let all = check(&settings(ThrustMode::Setpoint), &f);
        assert!(
            all.iter()
                .all(|f| !f.parameter.contains("GLOBAL_POSITION_INT"))
        );
    }

    #[test]
    fn the_bridge_needs_the_script_running_with_socpilots_ids() {
        let mut p: Vec<_> = GOOD_ARDUPILOT
            .iter()
            .copied()
            .filter(|(n, _)| !n.starts_with("SOCP_"))
            .collect();
        let all = check(&settings(ThrustMode::Off), &facts(Flavour::ArduPilot, &p));
        let e = finding(&all, "SOCP_ENABLE");
        assert_eq!(
            (e.severity, &e.value),
            (Severity::Error, &Observed::Missing)
        );
        assert_eq!(e.recommended, None, "a missing parameter cannot be set");
        p.extend([
            ("SOCP_ENABLE", 1.0),
            ("SOCP_COMPID", 191.0),
            ("SOCP_MAV_ID", 3.0),
            ("SOCP_SYSID", 7.0),
            ("SOCP_BATT", 2.0),
            ("BATT2_MONITOR", 4.0),
        ]);
        let all = check(&settings(ThrustMode::Off), &facts(Flavour::ArduPilot, &p));
        for (name, rec) in [
            ("SOCP_COMPID", 180.0),
            ("SOCP_MAV_ID", 0.0),
            ("SOCP_SYSID", 0.0),
            ("BATT2_MONITOR", 29.0),
        ] {
            let f = finding(&all, name);
            assert_eq!(
                (f.severity, f.recommended),
                (Severity::Error, Some(rec)),
                "{f:?}"
            );
        }
        // SOCP_BATT 2 feeds BATT2_: its capacity is the one checked.
        assert_eq!(finding(&all, "BATT2_CAPACITY").value, Observed::Missing);
        // Reading the autopilot's own module: no script, not the scripting monitor.
        let mut s = settings(ThrustMode::Off);
        s.config.sensor.source = SensorSource::Mavlink;
        let all = check(&s, &facts(Flavour::ArduPilot, GOOD_ARDUPILOT));
        assert_eq!(finding(&all, "BATT_MONITOR").severity, Severity::Error);
        assert!(all.iter().all(|f| f.parameter != "SCR_ENABLE"));
    }

    #[test]
    fn ardupilot_capacity_and_failsafes_against_the_profile() {
        let mut p = GOOD_ARDUPILOT.to_vec();
        p.retain(|(n, _)| !n.starts_with("BATT_"));
        p.extend([
            ("BATT_MONITOR", 29.0),
            ("BATT_CAPACITY", 22000.0),
            ("BATT_LOW_MAH", 0.0),
            ("BATT_CRT_MAH", 2000.0),
            ("BATT_FS_LOW_ACT", 0.0),
            ("BATT_FS_CRT_ACT", 0.0),
        ]);
        let s = Config::from_toml(
            "[battery]\npacks_parallel = 2\n[battery.thresholds]\nlow_pct = 20.0\n\
             critical_pct = 10.0\nemergency_pct = 5.0\n",
            std::path::Path::new("t.toml"),
        )
        .unwrap();
        let all = check(&s, &facts(Flavour::ArduPilot, &p));
        let c = finding(&all, "BATT_CAPACITY");
        assert_eq!(
            (c.severity, c.recommended),
            (Severity::Error, Some(10000.0))
        );
        assert!(c.why.contains("5000 mAh × 2"), "{}", c.why);
        let low = finding(&all, "BATT_LOW_MAH");
        assert_eq!(
            (low.severity, low.recommended),
            (Severity::Warning, Some(2000.0))
        );
        let crt = finding(&all, "BATT_CRT_MAH");
        assert_eq!(
            (crt.severity, crt.recommended),
            (Severity::Warning, Some(1000.0))
        );
        for name in ["BATT_FS_LOW_ACT", "BATT_FS_CRT_ACT"] {
            assert_eq!(finding(&all, name).severity, Severity::Warning);
        }
    }

    #[test]
    fn the_daemons_refusals_are_preflight_errors() {
        let mut p = GOOD_ARDUPILOT.to_vec();
        p.retain(|(n, _)| !["MOT_BAT_VOLT_MAX", "MOT_HOVER_LEARN"].contains(n));
        p.extend([("MOT_BAT_VOLT_MAX", 16.8), ("MOT_HOVER_LEARN", 2.0)]);
        let f = facts(Flavour::ArduPilot, &p);
        let all = check(&settings(ThrustMode::Feedforward), &f);
        for name in ["MOT_BAT_VOLT_MAX", "MOT_HOVER_LEARN"] {
            let x = finding(&all, name);
            assert_eq!((x.severity, x.recommended), (Severity::Error, Some(0.0)));
        }
        // The learner matters in feed-forward mode only, as in the daemon.
        let all = check(&settings(ThrustMode::Setpoint), &f);
        assert!(all.iter().all(|x| x.parameter != "MOT_HOVER_LEARN"));
        assert_eq!(finding(&all, "MOT_BAT_VOLT_MAX").severity, Severity::Error);
        // Telemetry only: nothing to compensate twice.
        let all = check(&settings(ThrustMode::Off), &f);
        assert!(all.iter().all(|x| x.parameter != "MOT_BAT_VOLT_MAX"));
    }

    #[test]
    fn rc_mode_needs_socpilot_as_the_ground_station() {
        let mut p = GOOD_ARDUPILOT.to_vec();
        p.retain(|(n, _)| *n != "SYSID_MYGCS");
        p.push(("SYSID_MYGCS", 255.0));
        let all = check(&settings(ThrustMode::Rc), &facts(Flavour::ArduPilot, &p));
        let g = finding(&all, "SYSID_MYGCS");
        assert_eq!((g.severity, g.recommended), (Severity::Error, Some(1.0)));
    }

    const GOOD_PX4: &[(&str, f64)] = &[
        ("BAT1_SOURCE", 1.0),
        ("BAT1_N_CELLS", 4.0),
        ("BAT1_CAPACITY", 5000.0),
        ("BAT_LOW_THR", 0.3),
        ("BAT_CRIT_THR", 0.15),
        ("BAT_EMERGEN_THR", 0.1),
        ("COM_FLTT_LOW_ACT", 0.0),
        ("MC_BAT_SCALE_EN", 0.0),
        ("COM_OF_LOSS_T", 0.5),
        ("COM_OBL_RC_ACT", 5.0),
        ("COM_RC_IN_MODE", 4.0),
        ("MAV_0_FORWARD", 1.0),
        ("MAV_1_FORWARD", 1.0),
    ];

    #[test]
    fn a_good_px4_passes_in_set_point_mode() {
        let all = check(
            &settings(ThrustMode::Setpoint),
            &facts(Flavour::Px4, GOOD_PX4),
        );
        let bad: Vec<_> = all.iter().filter(|f| f.severity != Severity::Ok).collect();
        assert!(bad.is_empty(), "{bad:#?}");
        assert_eq!(finding(&all, "MAV_SYS_ID").severity, Severity::Ok);
    }

    #[test]
    fn px4_findings() {
        let p = [
            ("BAT1_SOURCE", 0.0),
            ("BAT1_N_CELLS", 6.0),
            ("BAT1_CAPACITY", 22000.0),
            ("BAT_LOW_THR", 0.15),
            ("BAT_CRIT_THR", 0.15),
            ("BAT_EMERGEN_THR", 0.05),
            ("COM_FLTT_LOW_ACT", 3.0),
            ("MC_BAT_SCALE_EN", 1.0),
            ("COM_OF_LOSS_T", 1.0),
            ("COM_OBL_RC_ACT", 0.0),
            ("COM_RC_IN_MODE", 4.0),
            ("MAV_0_FORWARD", 1.0),
            ("MAV_1_FORWARD", 0.0),
        ];
        let all = check(&settings(ThrustMode::Setpoint), &facts(Flavour::Px4, &p));
        for (name, sev, rec) in [
            ("BAT1_SOURCE", Severity::Error, 1.0),
            ("BAT1_N_CELLS", Severity::Warning, 4.0),
            ("BAT1_CAPACITY", Severity::Warning, 5000.0),
            ("BAT_LOW_THR", Severity::Warning, 0.3),
            ("BAT_EMERGEN_THR", Severity::Warning, 0.1),
            ("COM_FLTT_LOW_ACT", Severity::Error, 0.0),
            ("MC_BAT_SCALE_EN", Severity::Error, 0.0),
            ("COM_OF_LOSS_T", Severity::Error, 0.5),
            ("COM_OBL_RC_ACT", Severity::Error, 5.0),
            ("MAV_1_FORWARD", Severity::Warning, 1.0),
        ] {
            let f = finding(&all, name);
            assert_eq!((f.severity, f.recommended), (sev, Some(rec)), "{f:?}");
        }
        assert_eq!(finding(&all, "BAT_CRIT_THR").severity, Severity::Ok);
        // With RC at hand, position mode on a lost stream is a warning.
        let mut with_rc = p.to_vec();
        with_rc.retain(|(n, _)| *n != "COM_RC_IN_MODE");
        with_rc.push(("COM_RC_IN_MODE", 0.0));
        let all = check(
            &settings(ThrustMode::Setpoint),
            &facts(Flavour::Px4, &with_rc),
        );
        let f = finding(&all, "COM_OBL_RC_ACT");
        assert_eq!(f.severity, Severity::Warning);
        assert!(f.why.contains("needs RC"), "{}", f.why);
        // Terminate: an error whatever the RC.
        with_rc.push(("COM_OBL_RC_ACT", 6.0));
        with_rc.retain(|(n, v)| *n != "COM_OBL_RC_ACT" || *v == 6.0);
        let all = check(
            &settings(ThrustMode::Setpoint),
            &facts(Flavour::Px4, &with_rc),
        );
        assert_eq!(finding(&all, "COM_OBL_RC_ACT").severity, Severity::Error);
    }

    #[test]
    fn feed_forward_on_px4_is_refused_as_the_daemon_refuses_it() {
        let all = check(
            &settings(ThrustMode::Feedforward),
            &facts(Flavour::Px4, GOOD_PX4),
        );
        let f = finding(&all, "thrust.feedforward.via");
        assert_eq!(f.severity, Severity::Error);
        let mut s = settings(ThrustMode::Feedforward);
        s.config.thrust.feedforward.via = FeedforwardVia::ParamSet;
        assert!(ready(&check(&s, &facts(Flavour::Px4, GOOD_PX4))));
    }

    #[test]
    fn px4_thresholds_outside_its_ranges_are_clamped() {
        let s = Config::from_toml(
            "[battery.thresholds]\nlow_pct = 60.0\ncritical_pct = 30.0\nemergency_pct = 1.0\n",
            std::path::Path::new("t.toml"),
        )
        .unwrap();
        let all = check(&s, &facts(Flavour::Px4, GOOD_PX4));
        let low = finding(&all, "BAT_LOW_THR");
        assert_eq!(low.recommended, Some(0.5));
        assert!(low.why.contains("outside PX4's"), "{}", low.why);
        assert_eq!(finding(&all, "BAT_EMERGEN_THR").recommended, Some(0.03));
    }

    #[test]
    fn signing_against_the_configuration() {
        let signing = |key: bool, enforce: bool, link: LinkFacts| {
            let mut s = settings(ThrustMode::Off);
            s.config.mavlink.signing.key_file = key.then(|| "/k".into());
            s.config.mavlink.signing.enforce = enforce;
            let mut f = facts(Flavour::Px4, GOOD_PX4);
            f.link = link;
            finding(&check(&s, &f), "link: signing").severity
        };
        let unsigned = LinkFacts {
            unsigned_frames: 5,
            ..LinkFacts::default()
        };
        let signed = LinkFacts {
            signed_frames: 5,
            verified_frames: 5,
            ..LinkFacts::default()
        };
        let signed_unverified = LinkFacts {
            signed_frames: 5,
            ..LinkFacts::default()
        };
        let other_key = LinkFacts {
            bad_signature_frames: 5,
            ..LinkFacts::default()
        };
        assert_eq!(signing(false, false, unsigned), Severity::Ok);
        assert_eq!(signing(true, false, signed), Severity::Ok);
        assert_eq!(signing(true, true, signed), Severity::Ok);
        assert_eq!(signing(true, false, unsigned), Severity::Warning);
        assert_eq!(signing(true, true, unsigned), Severity::Error);
        assert_eq!(signing(false, false, signed_unverified), Severity::Error);
        assert_eq!(signing(true, false, other_key), Severity::Error);
    }

    #[test]
    fn ids_and_an_unknown_autopilot() {
        let mut f = facts(Flavour::Px4, GOOD_PX4);
        f.autopilot = Identity::new(SystemId(7), ComponentId(2));
        let all = check(&settings(ThrustMode::Off), &f);
        assert_eq!(finding(&all, "MAV_SYS_ID").severity, Severity::Error);
        assert_eq!(
            finding(&all, "mavlink.autopilot_component").severity,
            Severity::Error
        );
        f.params.clear();
        let all = check(&settings(ThrustMode::Off), &f);
        assert_eq!(finding(&all, "link: parameters").severity, Severity::Error);
        f.flavour = Flavour::Other(mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_GENERIC);
        let all = check(&settings(ThrustMode::Off), &f);
        assert_eq!(all.len(), 1);
        assert!(!ready(&all));
    }

    #[test]
    fn batt_prefixes_and_numbers() {
        assert_eq!(batt_prefix(1), "BATT_");
        assert_eq!(batt_prefix(2), "BATT2_");
        assert_eq!(batt_prefix(9), "BATT9_");
        assert_eq!(batt_prefix(10), "BATTA_");
        assert_eq!(batt_prefix(16), "BATTG_");
        assert_eq!(number(29.0), "29");
        assert_eq!(number(0.15), "0.15");
        assert_eq!(number(-1.0), "-1");
        assert_eq!(number(0.123456), "0.1235");
    }
}
