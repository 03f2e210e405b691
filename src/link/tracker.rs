//! What socpilot knows about the vehicle's autopilot, from its messages.
//!
//! The pipeline may command thrust only while the autopilot's heartbeat is
//! fresh, the vehicle armed and in the right mode (the safety rules);
//! set-point mode also needs its altitude, feed-forward mode its hover
//! parameter, and a reboot must be noticed (streams and parameters have to
//! be asked for again). [`AutopilotTracker`] folds received messages into
//! those facts. Sans-IO: the receive time is passed in, so the staleness
//! rules are tested with numbers, not sleeps.

use std::collections::HashMap;

use mavlink::MavHeader;
use mavlink::dialects::common::{
    COMMAND_ACK_DATA, MavAutopilot, MavLandedState, MavMessage, MavModeFlag, MavParamType, MavType,
};

use super::ids::{ComponentId, Identity, SystemId};
use super::messages::{ParamEncoding, ParamId, param_value_decoded};
use crate::units::Seconds;
use crate::validate::{FieldError, check_positive};

/// What the pipeline needs to know about the autopilot before it may
/// command thrust.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Preconditions {
    /// Its heartbeat arrived within the timeout.
    pub autopilot_alive: bool,
    pub armed: bool,
    /// It is in the mode the configured output needs (e.g. GUIDED_NOGPS
    /// or OFFBOARD for set-point mode).
    pub mode_ok: bool,
    /// The autopilot compensates sag itself (MOT_BAT_VOLT_MAX,
    /// MC_BAT_SCALE_EN): compensating again would apply kb twice.
    pub compensation_conflict: bool,
    /// Set-point mode with the autopilot's guided timeout unknown or above
    /// `safety.max_guid_timeout_s`: a lost link would leave it flying the
    /// last set-point for too long.
    pub guided_timeout_too_long: bool,
    /// Set-point mode on ArduPilot with GUID_OPTIONS unknown or without bit
    /// 3: the set-point's thrust would be flown as a climb rate.
    pub guided_thrust_is_climb_rate: bool,
    /// The output would write parameters the autopilot saves to storage
    /// (feed-forward by PARAM_SET where no bridge exists, not asked for).
    pub storage_wear: bool,
    /// Set-point mode with the altitude telemetry arriving too seldom for
    /// the altitude loop (see [`AutopilotTracker::altitude_period`]).
    pub altitude_too_slow: bool,
}

impl Preconditions {
    /// All true: for the simulator's bench tests and unit tests.
    pub const ALL: Self = Self {
        autopilot_alive: true,
        armed: true,
        mode_ok: true,
        compensation_conflict: false,
        guided_timeout_too_long: false,
        guided_thrust_is_climb_rate: false,
        storage_wear: false,
        altitude_too_slow: false,
    };
}

/// How many altitude intervals [`AutopilotTracker::altitude_period`] takes
/// the median of.
pub const ALTITUDE_GAPS: usize = 9;

/// Which autopilot is on the other end, from its HEARTBEAT; decides
/// parameter names (MOT_THST_HOVER or MPC_THR_HOVER) and mode numbers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Flavour {
    ArduPilot,
    Px4,
    /// Another flight stack, by its MAV_AUTOPILOT value.
    Other(MavAutopilot),
}

/// How the tracker recognises and times out the autopilot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerConfig {
    /// The autopilot: the vehicle's system id and the flight controller's
    /// component (normally [`ComponentId::AUTOPILOT`]). Messages from any
    /// other system or component are ignored.
    pub autopilot: Identity,
    /// How long after its last HEARTBEAT the autopilot counts as lost.
    /// Default 3 s: heartbeats come at 1 Hz, so two may be lost on a lossy
    /// radio before the output is released.
    pub heartbeat_timeout: Seconds,
    /// How far a boot timestamp may go backwards before it counts as a
    /// reboot, covering reordered UDP datagrams and messages stamped at
    /// slightly different moments. Default 1 s.
    pub reboot_tolerance: Seconds,
}

impl TrackerConfig {
    /// The defaults for the autopilot of vehicle `system`.
    pub fn new(system: SystemId) -> Self {
        Self {
            autopilot: Identity::new(system, ComponentId::AUTOPILOT),
            heartbeat_timeout: Seconds(3.0),
            reboot_tolerance: Seconds(1.0),
        }
    }

    /// Checks the durations.
    pub fn validate(&self) -> Result<(), FieldError> {
        check_positive("heartbeat_timeout", self.heartbeat_timeout.0)?;
        check_positive("reboot_tolerance", self.reboot_tolerance.0)
    }
}

/// Where an altitude came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AltitudeSource {
    /// GLOBAL_POSITION_INT.relative_alt (mm above home).
    GlobalPositionInt,
    /// ALTITUDE.altitude_relative (m above home).
    Altitude,
}

/// The autopilot's latest altitude above home.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AltitudeReading {
    pub altitude_m: f64,
    /// Climb rate (up positive) from the same message, where it has one.
    pub climb_mps: Option<f64>,
    /// When it was received.
    pub at: Seconds,
    pub source: AltitudeSource,
}

/// The latest PARAM_VALUE of one parameter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamReading {
    pub value: f32,
    pub param_type: MavParamType,
    pub at: Seconds,
}

/// The autopilot's own battery reading (SYS_STATUS or its BATTERY_STATUS),
/// for `sensor.source = "mavlink"`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowerReading {
    pub volts: Option<f64>,
    pub amps: Option<f64>,
    pub remaining_pct: Option<f64>,
    pub at: Seconds,
}

/// Something that changed, for the caller to act on (log, STATUSTEXT,
/// re-request streams and parameters).
#[derive(Debug, Clone, PartialEq)]
pub enum TrackerEvent {
    /// The first heartbeat, or the first after the autopilot was lost.
    Connected(Flavour),
    /// Its boot time went backwards: it restarted. Streams and parameters
    /// known before are forgotten.
    Rebooted,
    ArmedChanged {
        armed: bool,
    },
    ModeChanged {
        custom_mode: u32,
    },
    /// A PARAM_VALUE (an answer to a read, or the echo of a PARAM_SET).
    Param {
        id: ParamId,
        value: f32,
    },
    /// A COMMAND_ACK from the autopilot (for whoever sent the command).
    CommandAck(COMMAND_ACK_DATA),
}

/// Boot timestamps above this many µs are UNIX time, not time since boot
/// (ALTITUDE.time_usec may be either): about 31 years of uptime.
const BOOT_USEC_LIMIT: u64 = 1_000_000_000_000_000;

/// At most this many parameters are remembered. An ArduCopter or PX4 has
/// ~1000–1500, so a whole parameter download (a ground station's, relayed
/// to every link) fits; a sender that invents names (anyone can claim the
/// autopilot's ids on an unsigned link) cannot grow the table without
/// bound. Values of parameters already known are still updated, and every
/// PARAM_VALUE is still reported as an event.
pub const MAX_PARAMS: usize = 2048;

/// Tracks one autopilot.
#[derive(Debug, Clone)]
pub struct AutopilotTracker {
    config: TrackerConfig,
    last_heartbeat: Option<Seconds>,
    flavour: Option<Flavour>,
    mav_type: Option<MavType>,
    armed: bool,
    custom_mode_enabled: bool,
    custom_mode: Option<u32>,
    /// Highest boot time seen since the last (re)boot, ms.
    boot_ms: Option<u64>,
    reboots: u32,
    altitude: Option<AltitudeReading>,
    throttle: Option<(f64, Seconds)>,
    /// EXTENDED_SYS_STATE's landed state (its land detector's verdict).
    landed: Option<(MavLandedState, Seconds)>,
    /// The intervals between the last altitude readings, s, oldest first.
    altitude_gaps: std::collections::VecDeque<f64>,
    yaw: Option<(f32, Seconds)>,
    power: Option<PowerReading>,
    params: HashMap<ParamId, ParamReading>,
    param_count: Option<u16>,
}

impl AutopilotTracker {
    /// A tracker that has heard nothing yet.
    pub fn new(config: TrackerConfig) -> Self {
        Self {
            config,
            last_heartbeat: None,
            flavour: None,
            mav_type: None,
            armed: false,
            custom_mode_enabled: false,
            custom_mode: None,
            boot_ms: None,
            reboots: 0,
            altitude: None,
            throttle: None,
            landed: None,
            altitude_gaps: std::collections::VecDeque::new(),
            yaw: None,
            power: None,
            params: HashMap::new(),
            param_count: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// Folds in one received message, received at `now`. Messages from any
    /// node but the configured autopilot are ignored (socpilot's own
    /// components, ground stations, other vehicles), so the caller can feed
    /// it everything it receives.
    pub fn update(
        &mut self,
        now: Seconds,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Vec<TrackerEvent> {
        let mut events = Vec::new();
        if !self.config.autopilot.sent(header) {
            return events;
        }
        if let Some(boot_ms) = boot_time_ms(msg) {
            self.note_boot_time(boot_ms, &mut events);
        }
        match msg {
            MavMessage::HEARTBEAT(h) => {
                if h.autopilot == MavAutopilot::MAV_AUTOPILOT_INVALID {
                    // Not a flight controller, whatever its component id.
                    return events;
                }
                let flavour = match h.autopilot {
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Flavour::ArduPilot,
                    MavAutopilot::MAV_AUTOPILOT_PX4 => Flavour::Px4,
                    other => Flavour::Other(other),
                };
                if !self.is_alive(now) {
                    events.push(TrackerEvent::Connected(flavour));
                }
                self.last_heartbeat = Some(now);
                self.flavour = Some(flavour);
                self.mav_type = Some(h.mavtype);
                let armed = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                if armed != self.armed {
                    events.push(TrackerEvent::ArmedChanged { armed });
                }
                self.armed = armed;
                self.custom_mode_enabled = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED);
                if self.custom_mode != Some(h.custom_mode) {
                    events.push(TrackerEvent::ModeChanged {
                        custom_mode: h.custom_mode,
                    });
                }
                self.custom_mode = Some(h.custom_mode);
            }
            MavMessage::GLOBAL_POSITION_INT(p) => {
                self.note_altitude(AltitudeReading {
                    altitude_m: f64::from(p.relative_alt) / 1000.0,
                    climb_mps: Some(f64::from(-i32::from(p.vz)) / 100.0),
                    at: now,
                    source: AltitudeSource::GlobalPositionInt,
                });
            }
            MavMessage::ALTITUDE(a) if a.altitude_relative.is_finite() => {
                self.note_altitude(AltitudeReading {
                    altitude_m: f64::from(a.altitude_relative),
                    climb_mps: None,
                    at: now,
                    source: AltitudeSource::Altitude,
                });
            }
            MavMessage::VFR_HUD(v) => {
                self.throttle = Some((f64::from(v.throttle.min(100)) / 100.0, now));
            }
            MavMessage::EXTENDED_SYS_STATE(e) => self.landed = Some((e.landed_state, now)),
            MavMessage::ATTITUDE(a) if a.yaw.is_finite() => {
                self.yaw = Some((a.yaw, now));
            }
            MavMessage::SYS_STATUS(s) => {
                self.power = Some(PowerReading {
                    volts: (s.voltage_battery != u16::MAX)
                        .then(|| f64::from(s.voltage_battery) / 1000.0),
                    amps: (s.current_battery >= 0).then(|| f64::from(s.current_battery) / 100.0),
                    remaining_pct: (s.battery_remaining >= 0)
                        .then(|| f64::from(s.battery_remaining)),
                    at: now,
                });
            }
            MavMessage::BATTERY_STATUS(b) if b.id == 0 => {
                let cells: Vec<u16> = b
                    .voltages
                    .iter()
                    .chain(b.voltages_ext.iter())
                    .copied()
                    .filter(|&mv| mv != u16::MAX && mv != 0)
                    .collect();
                self.power = Some(PowerReading {
                    volts: (!cells.is_empty())
                        .then(|| cells.iter().map(|&mv| f64::from(mv)).sum::<f64>() / 1000.0),
                    amps: (b.current_battery >= 0).then(|| f64::from(b.current_battery) / 100.0),
                    remaining_pct: (b.battery_remaining >= 0)
                        .then(|| f64::from(b.battery_remaining)),
                    at: now,
                });
            }
            MavMessage::PARAM_VALUE(v) => match ParamId::from_wire(&v.param_id).map(|id| {
                // PX4 copies an integer's bytes into the float (whose bits
                // may then read as NaN).
                let encoding = if self.flavour == Some(Flavour::Px4) {
                    ParamEncoding::Bytewise
                } else {
                    ParamEncoding::CCast
                };
                (
                    id,
                    param_value_decoded(v.param_value, v.param_type, encoding),
                )
            }) {
                Some((id, value)) if value.is_finite() => {
                    let value = value as f32;
                    let reading = ParamReading {
                        value,
                        param_type: v.param_type,
                        at: now,
                    };
                    if self.params.len() < MAX_PARAMS || self.params.contains_key(&id) {
                        self.params.insert(id, reading);
                    } else {
                        tracing::debug!(%id, "parameter table full: not remembered");
                    }
                    self.param_count = Some(v.param_count);
                    events.push(TrackerEvent::Param { id, value });
                }
                _ => {
                    tracing::debug!(?v.param_id, "ignoring a PARAM_VALUE with an unusable id or value")
                }
            },
            MavMessage::COMMAND_ACK(ack) => events.push(TrackerEvent::CommandAck(ack.clone())),
            _ => {}
        }
        events
    }

    fn note_boot_time(&mut self, boot_ms: u64, events: &mut Vec<TrackerEvent>) {
        let tolerance_ms = (self.config.reboot_tolerance.0 * 1000.0).max(0.0) as u64;
        match self.boot_ms {
            Some(seen) if boot_ms.saturating_add(tolerance_ms) < seen => {
                tracing::info!(
                    from_ms = seen,
                    to_ms = boot_ms,
                    "autopilot boot time went backwards: it rebooted"
                );
                self.reboots += 1;
                self.boot_ms = Some(boot_ms);
                self.params.clear();
                self.param_count = None;
                self.altitude = None;
                self.altitude_gaps.clear();
                self.throttle = None;
                self.landed = None;
                self.yaw = None;
                self.power = None;
                events.push(TrackerEvent::Rebooted);
            }
            Some(seen) => self.boot_ms = Some(seen.max(boot_ms)),
            None => self.boot_ms = Some(boot_ms),
        }
    }

    /// Whether the last heartbeat is at most `heartbeat_timeout` old at `now`
    /// (a heartbeat stamped after `now` counts as fresh).
    pub fn is_alive(&self, now: Seconds) -> bool {
        self.last_heartbeat
            .is_some_and(|t| now.0 - t.0 <= self.config.heartbeat_timeout.0)
    }

    /// The autopilot-side safety facts for the pipeline at `now`.
    /// `required_mode` is the custom mode the output needs (e.g.
    /// [`CopterMode::GuidedNoGps`](super::CopterMode) for set-point mode);
    /// `None` accepts any mode. Armed and mode are reported true only while
    /// the autopilot is alive, so each field is safe to read on its own.
    pub fn preconditions(&self, now: Seconds, required_mode: Option<u32>) -> Preconditions {
        let alive = self.is_alive(now);
        let mode_ok =
            required_mode.is_none_or(|m| self.custom_mode_enabled && self.custom_mode == Some(m));
        Preconditions {
            autopilot_alive: alive,
            armed: alive && self.armed,
            mode_ok: alive && mode_ok,
            // Known only from parameters; the caller decides.
            compensation_conflict: false,
            guided_timeout_too_long: false,
            guided_thrust_is_climb_rate: false,
            storage_wear: false,
            altitude_too_slow: false,
        }
    }

    /// The latest altitude if it is at most `max_age` old at `now`.
    pub fn altitude(&self, now: Seconds, max_age: Seconds) -> Option<AltitudeReading> {
        self.altitude.filter(|a| fresh(a.at, now, max_age))
    }

    /// The typical interval of the altitude telemetry, s: the median of
    /// the last [`ALTITUDE_GAPS`] intervals, once there are that many (a
    /// lost message or two does not move it, a slow stream does).
    pub fn altitude_period(&self) -> Option<f64> {
        if self.altitude_gaps.len() < ALTITUDE_GAPS {
            return None;
        }
        let mut gaps: Vec<f64> = self.altitude_gaps.iter().copied().collect();
        gaps.sort_by(f64::total_cmp);
        Some(gaps[gaps.len() / 2])
    }

    fn note_altitude(&mut self, reading: AltitudeReading) {
        if let Some(prev) = self.altitude {
            let gap = reading.at.0 - prev.at.0;
            if gap.is_finite() && gap > 0.0 {
                if self.altitude_gaps.len() == ALTITUDE_GAPS {
                    self.altitude_gaps.pop_front();
                }
                self.altitude_gaps.push_back(gap);
            }
        }
        self.altitude = Some(reading);
    }

    /// The throttle the autopilot reports flying with (VFR_HUD, 0–1), if at
    /// most `max_age` old: the starting point for a bumpless take-over.
    pub fn throttle(&self, now: Seconds, max_age: Seconds) -> Option<f64> {
        self.throttle
            .filter(|(_, at)| fresh(*at, now, max_age))
            .map(|(t, _)| t)
    }

    /// Whether the autopilot's land detector says the vehicle flies
    /// (EXTENDED_SYS_STATE `landed_state` IN_AIR), from a report at most
    /// `max_age` old and only while it is armed and alive; `false` when
    /// unknown, so nothing that must not happen on the ground does.
    pub fn in_air(&self, now: Seconds, max_age: Seconds) -> bool {
        self.is_alive(now)
            && self.armed
            && self.landed.is_some_and(|(state, at)| {
                state == MavLandedState::MAV_LANDED_STATE_IN_AIR && fresh(at, now, max_age)
            })
    }

    /// The vehicle's heading (ATTITUDE.yaw, rad), if at most `max_age` old:
    /// what a thrust-only SET_ATTITUDE_TARGET should hold.
    pub fn yaw(&self, now: Seconds, max_age: Seconds) -> Option<f32> {
        self.yaw
            .filter(|(_, at)| fresh(*at, now, max_age))
            .map(|(y, _)| y)
    }

    /// The autopilot's own battery reading, if at most `max_age` old.
    pub fn power(&self, now: Seconds, max_age: Seconds) -> Option<PowerReading> {
        self.power.filter(|p| fresh(p.at, now, max_age))
    }

    /// The last PARAM_VALUE of `id` since the last reboot.
    pub fn param(&self, id: &ParamId) -> Option<ParamReading> {
        self.params.get(id).copied()
    }

    /// The autopilot's parameter count, from the last PARAM_VALUE.
    pub fn param_count(&self) -> Option<u16> {
        self.param_count
    }

    /// The flight stack, once a heartbeat has been seen.
    pub fn flavour(&self) -> Option<Flavour> {
        self.flavour
    }

    /// The vehicle type from the heartbeat.
    pub fn mav_type(&self) -> Option<MavType> {
        self.mav_type
    }

    /// The armed flag of the last heartbeat (whether or not it is fresh).
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The custom mode of the last heartbeat.
    pub fn custom_mode(&self) -> Option<u32> {
        self.custom_mode
    }

    /// When the last heartbeat arrived.
    pub fn last_heartbeat(&self) -> Option<Seconds> {
        self.last_heartbeat
    }

    /// How many reboots have been seen.
    pub fn reboots(&self) -> u32 {
        self.reboots
    }
}

fn fresh(at: Seconds, now: Seconds, max_age: Seconds) -> bool {
    now.0 - at.0 <= max_age.0
}

/// The sender's time since boot carried by `msg`, in ms, if it has one.
fn boot_time_ms(msg: &MavMessage) -> Option<u64> {
    match msg {
        MavMessage::GLOBAL_POSITION_INT(p) => Some(u64::from(p.time_boot_ms)),
        MavMessage::ATTITUDE(a) => Some(u64::from(a.time_boot_ms)),
        MavMessage::SYSTEM_TIME(s) => Some(u64::from(s.time_boot_ms)),
        MavMessage::ALTITUDE(a) if a.time_usec < BOOT_USEC_LIMIT => Some(a.time_usec / 1000),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::messages::params;
    use mavlink::dialects::common::{
        ALTITUDE_DATA, GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, MavCmd, MavResult, MavState,
        PARAM_VALUE_DATA, SYS_STATUS_DATA, VFR_HUD_DATA,
    };
    use mavlink::{MavlinkReader, MavlinkVersion};

    const VEHICLE: SystemId = SystemId(1);
    const AP: Identity = Identity::new(VEHICLE, ComponentId::AUTOPILOT);

    fn tracker() -> AutopilotTracker {
        AutopilotTracker::new(TrackerConfig::new(VEHICLE))
    }

    /// Encodes and decodes through real MAVLink 2 frames, as a link would.
    fn frame(from: Identity, msg: &MavMessage) -> (MavHeader, MavMessage) {
        let mut bytes = Vec::new();
        mavlink::write_v2_msg(&mut bytes, from.header(), msg).unwrap();
        MavlinkReader::new(bytes.as_slice())
            .read_message(MavlinkVersion::V2)
            .unwrap()
    }

    fn feed(
        t: &mut AutopilotTracker,
        now: f64,
        from: Identity,
        msg: MavMessage,
    ) -> Vec<TrackerEvent> {
        let (h, m) = frame(from, &msg);
        t.update(Seconds(now), &h, &m)
    }

    fn heartbeat(armed: bool, custom_mode: u32) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_HEXAROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn position(time_boot_ms: u32, relative_alt_mm: i32, vz_cms: i16) -> MavMessage {
        MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            time_boot_ms,
            lat: 0,
            lon: 0,
            alt: relative_alt_mm + 100_000,
            relative_alt: relative_alt_mm,
            vx: 0,
            vy: 0,
            vz: vz_cms,
            hdg: u16::MAX,
        })
    }

    fn param_value(name: &str, value: f32) -> MavMessage {
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: value,
            param_count: 12,
            param_index: 0,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }

    #[test]
    fn nothing_heard_means_nothing_allowed() {
        let t = tracker();
        assert_eq!(
            t.preconditions(Seconds(0.0), None),
            Preconditions::default()
        );
        assert_eq!(t.altitude(Seconds(0.0), Seconds(1.0)), None);
    }

    #[test]
    fn heartbeat_gives_alive_armed_mode_until_it_times_out() {
        let mut t = tracker();
        let ev = feed(&mut t, 10.0, AP, heartbeat(true, 20));
        assert_eq!(
            ev,
            vec![
                TrackerEvent::Connected(Flavour::ArduPilot),
                TrackerEvent::ArmedChanged { armed: true },
                TrackerEvent::ModeChanged { custom_mode: 20 },
            ]
        );
        assert_eq!(t.preconditions(Seconds(12.9), Some(20)), Preconditions::ALL);
        let wrong = t.preconditions(Seconds(12.9), Some(2));
        assert!(wrong.autopilot_alive && wrong.armed && !wrong.mode_ok);
        assert_eq!(t.preconditions(Seconds(13.0), None), Preconditions::ALL);
        // Lost: every field false, not just "alive".
        assert_eq!(
            t.preconditions(Seconds(13.01), Some(20)),
            Preconditions::default()
        );
        assert_eq!(
            t.preconditions(Seconds(f64::NAN), None),
            Preconditions::default()
        );
        // Back: Connected again, but no armed/mode change.
        let ev = feed(&mut t, 20.0, AP, heartbeat(true, 20));
        assert_eq!(ev, vec![TrackerEvent::Connected(Flavour::ArduPilot)]);
        // Disarm and mode change are reported.
        let ev = feed(&mut t, 21.0, AP, heartbeat(false, 2));
        assert_eq!(
            ev,
            vec![
                TrackerEvent::ArmedChanged { armed: false },
                TrackerEvent::ModeChanged { custom_mode: 2 },
            ]
        );
        let p = t.preconditions(Seconds(21.0), Some(2));
        assert!(p.autopilot_alive && !p.armed && p.mode_ok);
    }

    /// Airborne only from a fresh IN_AIR while armed; unknown is not.
    #[test]
    fn in_air_needs_a_fresh_land_detector_report_while_armed() {
        use mavlink::dialects::common::{EXTENDED_SYS_STATE_DATA, MavVtolState};
        let state = |landed_state| {
            MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                landed_state,
            })
        };
        let mut t = tracker();
        feed(&mut t, 0.0, AP, heartbeat(true, 0));
        assert!(!t.in_air(Seconds(0.0), Seconds(1.0)), "nothing heard");
        feed(
            &mut t,
            0.1,
            AP,
            state(MavLandedState::MAV_LANDED_STATE_ON_GROUND),
        );
        assert!(!t.in_air(Seconds(0.1), Seconds(1.0)));
        feed(
            &mut t,
            0.2,
            AP,
            state(MavLandedState::MAV_LANDED_STATE_IN_AIR),
        );
        assert!(t.in_air(Seconds(1.2), Seconds(1.0)));
        assert!(!t.in_air(Seconds(1.3), Seconds(1.0)), "too old");
        feed(
            &mut t,
            1.4,
            AP,
            state(MavLandedState::MAV_LANDED_STATE_IN_AIR),
        );
        feed(&mut t, 1.5, AP, heartbeat(false, 0));
        assert!(!t.in_air(Seconds(1.5), Seconds(1.0)), "disarmed");
    }

    #[test]
    fn timeout_is_configurable() {
        let mut t = AutopilotTracker::new(TrackerConfig {
            heartbeat_timeout: Seconds(0.5),
            ..TrackerConfig::new(VEHICLE)
        });
        feed(&mut t, 1.0, AP, heartbeat(true, 0));
        assert!(t.is_alive(Seconds(1.5)));
        assert!(!t.is_alive(Seconds(1.51)));
        let mut bad = TrackerConfig::new(VEHICLE);
        bad.heartbeat_timeout = Seconds(0.0);
        assert_eq!(bad.validate().unwrap_err().key, "heartbeat_timeout");
        TrackerConfig::new(VEHICLE).validate().unwrap();
    }

    #[test]
    fn custom_mode_needs_the_custom_mode_flag() {
        let mut t = tracker();
        let MavMessage::HEARTBEAT(mut h) = heartbeat(true, 20) else {
            unreachable!()
        };
        h.base_mode = MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        feed(&mut t, 0.0, AP, MavMessage::HEARTBEAT(h));
        assert!(!t.preconditions(Seconds(0.0), Some(20)).mode_ok);
        assert!(t.preconditions(Seconds(0.0), None).mode_ok);
    }

    #[test]
    fn other_systems_and_components_are_ignored() {
        let mut t = tracker();
        let other_vehicle = Identity::new(SystemId(2), ComponentId::AUTOPILOT);
        let gcs = Identity::new(SystemId::GCS, ComponentId::MISSION_PLANNER);
        let us = Identity::new(VEHICLE, ComponentId::ONBOARD_COMPUTER);
        for from in [other_vehicle, gcs, us] {
            assert!(feed(&mut t, 0.0, from, heartbeat(true, 20)).is_empty());
            feed(&mut t, 0.0, from, position(1000, 5000, 0));
            feed(&mut t, 0.0, from, param_value("MOT_THST_HOVER", 0.3));
        }
        assert!(!t.is_alive(Seconds(0.0)));
        assert_eq!(t.altitude(Seconds(0.0), Seconds(1.0)), None);
        assert_eq!(t.param(&params::MOT_THST_HOVER), None);
        // A heartbeat from the autopilot's component that is not a flight
        // controller does not count either.
        let mut h = match heartbeat(true, 20) {
            MavMessage::HEARTBEAT(h) => h,
            _ => unreachable!(),
        };
        h.autopilot = MavAutopilot::MAV_AUTOPILOT_INVALID;
        feed(&mut t, 0.0, AP, MavMessage::HEARTBEAT(h));
        assert!(!t.is_alive(Seconds(0.0)));
    }

    #[test]
    fn the_altitude_period_is_the_median_interval_and_shrugs_off_a_lost_message() {
        let mut t = tracker();
        let mut now = 0.0;
        let mut boot_ms = 1000;
        let mut feed_every = |t: &mut AutopilotTracker, n: usize, dt: f64| {
            for _ in 0..n {
                now += dt;
                boot_ms += (dt * 1000.0) as u32;
                feed(t, now, AP, position(boot_ms, 5000, 0));
            }
        };
        feed_every(&mut t, ALTITUDE_GAPS, 0.02);
        assert_eq!(t.altitude_period(), None, "one interval short");
        feed_every(&mut t, 1, 0.02);
        assert!((t.altitude_period().unwrap() - 0.02).abs() < 1e-9);
        // Two messages lost: the median stays.
        feed_every(&mut t, 1, 0.06);
        feed_every(&mut t, 1, 0.02);
        assert!((t.altitude_period().unwrap() - 0.02).abs() < 1e-9);
        // A slow stream moves it.
        feed_every(&mut t, ALTITUDE_GAPS, 0.25);
        assert!((t.altitude_period().unwrap() - 0.25).abs() < 1e-9);
    }

    #[test]
    fn altitude_from_either_message_with_max_age() {
        let mut t = tracker();
        feed(&mut t, 5.0, AP, position(1000, 4250, -120));
        let a = t.altitude(Seconds(5.2), Seconds(0.5)).unwrap();
        assert_eq!(a.altitude_m, 4.25);
        assert_eq!(a.climb_mps, Some(1.2));
        assert_eq!(a.source, AltitudeSource::GlobalPositionInt);
        assert_eq!(t.altitude(Seconds(5.6), Seconds(0.5)), None);

        let altitude = |rel: f32| {
            MavMessage::ALTITUDE(ALTITUDE_DATA {
                time_usec: 1_100_000,
                altitude_monotonic: 100.0 + rel,
                altitude_amsl: 100.0 + rel,
                altitude_local: rel,
                altitude_relative: rel,
                altitude_terrain: -1000.0,
                bottom_clearance: -1.0,
            })
        };
        feed(&mut t, 6.0, AP, altitude(4.5));
        let a = t.altitude(Seconds(6.0), Seconds(0.5)).unwrap();
        assert_eq!((a.altitude_m, a.climb_mps), (4.5, None));
        assert_eq!(a.source, AltitudeSource::Altitude);
        // NaN altitude_relative is "unknown": the previous reading stays.
        feed(&mut t, 6.1, AP, altitude(f32::NAN));
        assert_eq!(
            t.altitude(Seconds(6.1), Seconds(0.5)).unwrap().at,
            Seconds(6.0)
        );
    }

    #[test]
    fn reboot_is_detected_and_forgets_what_was_known() {
        let mut t = tracker();
        feed(&mut t, 0.0, AP, heartbeat(true, 2));
        feed(&mut t, 0.0, AP, position(600_000, 5000, 0));
        feed(&mut t, 0.0, AP, param_value("MOT_THST_HOVER", 0.45));
        // A little reordering is not a reboot.
        assert!(feed(&mut t, 0.1, AP, position(599_500, 5000, 0)).is_empty());
        assert_eq!(t.reboots(), 0);
        assert!(t.param(&params::MOT_THST_HOVER).is_some());
        // Boot time back to 2 s: rebooted.
        let ev = feed(&mut t, 1.0, AP, position(2_000, 0, 0));
        assert_eq!(ev, vec![TrackerEvent::Rebooted]);
        assert_eq!(t.reboots(), 1);
        assert_eq!(t.param(&params::MOT_THST_HOVER), None);
        // Only what the new boot said is known.
        let a = t.altitude(Seconds(1.0), Seconds(1.0)).unwrap();
        assert_eq!((a.altitude_m, a.at), (0.0, Seconds(1.0)));
        // Time moves on from the new boot without further events.
        assert!(feed(&mut t, 2.0, AP, position(3_000, 0, 0)).is_empty());
        assert_eq!(t.reboots(), 1);
        // Epoch-stamped ALTITUDE is not a boot time.
        let epoch = MavMessage::ALTITUDE(ALTITUDE_DATA {
            time_usec: 1_700_000_000_000_000,
            altitude_relative: 1.0,
            ..ALTITUDE_DATA::default()
        });
        feed(&mut t, 2.0, AP, epoch);
        assert!(feed(&mut t, 2.1, AP, position(3_100, 0, 0)).is_empty());
    }

    #[test]
    fn param_values_are_kept_and_reported() {
        let mut t = tracker();
        let ev = feed(&mut t, 3.0, AP, param_value("MOT_BAT_VOLT_MAX", 16.8));
        assert_eq!(
            ev,
            vec![TrackerEvent::Param {
                id: params::MOT_BAT_VOLT_MAX,
                value: 16.8
            }]
        );
        let p = t.param(&params::MOT_BAT_VOLT_MAX).unwrap();
        assert_eq!((p.value, p.at), (16.8, Seconds(3.0)));
        assert_eq!(t.param_count(), Some(12));
        // A later echo replaces it; garbage names and NaN are ignored.
        feed(&mut t, 4.0, AP, param_value("MOT_BAT_VOLT_MAX", 0.0));
        assert_eq!(t.param(&params::MOT_BAT_VOLT_MAX).unwrap().value, 0.0);
        assert!(feed(&mut t, 4.0, AP, param_value("BAD NAME", 1.0)).is_empty());
        assert!(feed(&mut t, 4.0, AP, param_value("MOT_BAT_VOLT_MAX", f32::NAN)).is_empty());
        assert_eq!(t.param(&params::MOT_BAT_VOLT_MAX).unwrap().value, 0.0);
    }

    /// PX4 copies an INT32's bytes into the float; ArduPilot converts it.
    /// The tracker decodes by the flavour its HEARTBEAT gave.
    #[test]
    fn px4_integer_parameters_are_decoded_bytewise() {
        let int = |name: &str, value: i32| {
            MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: f32::from_bits(value as u32),
                param_count: 1,
                param_index: 0,
                param_id: ParamId::new(name).unwrap().to_wire(),
                param_type: MavParamType::MAV_PARAM_TYPE_INT32,
            })
        };
        let mut t = tracker();
        let mut px4 = heartbeat(false, 0);
        if let MavMessage::HEARTBEAT(h) = &mut px4 {
            h.autopilot = MavAutopilot::MAV_AUTOPILOT_PX4;
        }
        feed(&mut t, 1.0, AP, px4);
        let ev = feed(&mut t, 1.1, AP, int("COM_FLTT_LOW_ACT", 3));
        assert_eq!(
            ev,
            vec![TrackerEvent::Param {
                id: params::COM_FLTT_LOW_ACT,
                value: 3.0
            }]
        );
        // −1's bits are a NaN: still a value.
        feed(&mut t, 1.2, AP, int("SOCP_MAV_ID", -1));
        assert_eq!(
            t.param(&ParamId::new("SOCP_MAV_ID").unwrap())
                .unwrap()
                .value,
            -1.0
        );
        // REAL32 as it is.
        feed(&mut t, 1.3, AP, param_value("COM_OF_LOSS_T", 0.5));
        assert_eq!(t.param(&params::COM_OF_LOSS_T).unwrap().value, 0.5);
        // ArduPilot: the C cast.
        let mut ap = tracker();
        feed(&mut ap, 1.0, AP, heartbeat(false, 0));
        let mut cast = int("GUID_OPTIONS", 0);
        if let MavMessage::PARAM_VALUE(v) = &mut cast {
            v.param_value = 8.0;
        }
        feed(&mut ap, 1.1, AP, cast);
        assert_eq!(ap.param(&params::GUID_OPTIONS).unwrap().value, 8.0);
    }

    #[test]
    fn the_parameter_table_is_bounded() {
        let mut t = tracker();
        feed(&mut t, 0.0, AP, param_value("MOT_BAT_VOLT_MAX", 0.0));
        // A flood of invented names from the autopilot's ids.
        for i in 0..3 * MAX_PARAMS {
            let ev = feed(&mut t, 1.0, AP, param_value(&format!("X{i}"), 1.0));
            assert_eq!(ev.len(), 1, "still reported");
        }
        assert_eq!(t.params.len(), MAX_PARAMS);
        // Known ones are still kept up to date.
        feed(&mut t, 2.0, AP, param_value("MOT_BAT_VOLT_MAX", 16.8));
        assert_eq!(t.param(&params::MOT_BAT_VOLT_MAX).unwrap().value, 16.8);
        // A reboot forgets them all, and the table fills again.
        feed(&mut t, 3.0, AP, position(900_000, 0, 0));
        feed(&mut t, 4.0, AP, position(1_000, 0, 0));
        assert_eq!(t.reboots(), 1);
        assert!(t.params.is_empty());
    }

    #[test]
    fn throttle_power_and_acks() {
        let mut t = tracker();
        let hud = MavMessage::VFR_HUD(VFR_HUD_DATA {
            throttle: 48,
            ..VFR_HUD_DATA::default()
        });
        feed(&mut t, 1.0, AP, hud);
        assert_eq!(t.throttle(Seconds(1.0), Seconds(1.0)), Some(0.48));
        assert_eq!(t.throttle(Seconds(2.5), Seconds(1.0)), None);

        let status = MavMessage::SYS_STATUS(SYS_STATUS_DATA {
            voltage_battery: 15_200,
            current_battery: 2_150,
            battery_remaining: -1,
            ..SYS_STATUS_DATA::default()
        });
        feed(&mut t, 1.0, AP, status);
        let p = t.power(Seconds(1.0), Seconds(1.0)).unwrap();
        assert_eq!(
            (p.volts, p.amps, p.remaining_pct),
            (Some(15.2), Some(21.5), None)
        );

        let ack = COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            result: MavResult::MAV_RESULT_ACCEPTED,
            progress: 0,
            result_param2: 0,
            target_system: 1,
            target_component: 191,
        };
        let ev = feed(&mut t, 1.0, AP, MavMessage::COMMAND_ACK(ack.clone()));
        assert_eq!(ev, vec![TrackerEvent::CommandAck(ack)]);
    }
}
