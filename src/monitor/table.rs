//! What the monitor knows: every battery it has heard, keyed by who sent
//! it, decoded from BATTERY_STATUS by the MAVLink spec's rules, with the
//! kb of its vehicle and the age of its latest message.
//!
//! Pure: no clock and no I/O. Time is passed in as seconds since the
//! monitor started, so the stale logic is tested with plain numbers.
//!
//! # Which kb belongs to which battery
//! socpilot sends BATTERY_STATUS from component 180 (MAV_COMP_ID_BATTERY)
//! and kb as NAMED_VALUE_FLOAT `SOCP_KB` from component 191 (the onboard
//! computer), both with its vehicle's system id, and one socpilot runs per
//! vehicle. So a `SOCP_KB` is the kb of every battery of the same *system*
//! id, whichever component sent either message; a system that sends no
//! `SOCP_KB` (an autopilot, a smart battery, the fake autopilot) has no kb.
//!
//! # Updates
//! [`Table::handle`] and [`Table::tick`] return the [`Update`]s a message
//! or the passing of time caused, each a snapshot of one battery's row:
//! - [`Event::Status`]: a BATTERY_STATUS arrived (it also clears `stale`);
//! - [`Event::Kb`]: a `SOCP_KB` changed the kb of a battery of its system
//!   (an unchanged kb causes none, so a steady kb does not double the log);
//! - [`Event::Stale`]: no BATTERY_STATUS for `stale_after_s`; the battery
//!   stays in the table, flagged, with its last figures.

use std::collections::{BTreeMap, HashMap};
use std::fmt;

use mavlink::MavHeader;
use mavlink::dialects::common::{
    BATTERY_STATUS_DATA, MavBatteryChargeState, MavBatteryFault, MavBatteryFunction,
    MavBatteryMode, MavBatteryType, MavMessage, NAMED_VALUE_FLOAT_DATA,
};

use crate::link::ids::{ComponentId, Identity, SystemId};
use crate::link::telemetry::NamedValue;

/// BATTERY_STATUS `id`: one battery of a component (0 for the first).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BatteryId(pub u8);

impl BatteryId {
    /// The bare id.
    pub const fn get(self) -> u8 {
        self.0
    }
}

impl fmt::Display for BatteryId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "battery {}", self.0)
    }
}

/// One battery as the network names it: sender system, sender component,
/// and the message's battery id. Ordered system first, so the table lists
/// a vehicle's batteries together.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BatteryKey {
    pub system: SystemId,
    pub component: ComponentId,
    pub battery: BatteryId,
}

impl fmt::Display for BatteryKey {
    /// `SYSTEM/COMPONENT/BATTERY`, e.g. `1/180/0`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}/{}/{}",
            self.system.get(),
            self.component.get(),
            self.battery.get()
        )
    }
}

/// BATTERY_STATUS `voltages[]`: no cell in this slot, or nothing known.
pub const NO_CELL_MV: u16 = u16::MAX;
/// The fullest a `voltages[]` slot gets when a pack voltage is split over
/// several slots.
pub const SPLIT_SLOT_MV: u16 = u16::MAX - 1;

/// One BATTERY_STATUS decoded: every "unknown" sentinel of the spec turned
/// into `None`, units into volts, amps, watt-hours, °C and seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct Reading {
    /// `battery_remaining`: -1 (or anything outside 0–100) is unknown.
    pub soc_pct: Option<u8>,
    /// The pack voltage: `voltages[0]` alone, the slots of a split pack
    /// voltage added up, or the sum of the cells.
    pub voltage_v: Option<f64>,
    /// Per-cell voltages, when the sender gives them (cells 1–10 from
    /// `voltages`, 11–14 from `voltages_ext`).
    pub cell_voltages_v: Option<Vec<f64>>,
    /// `current_battery` (cA): -1 is unknown. Positive is discharging.
    pub current_a: Option<f64>,
    /// `current_consumed` (mAh): -1 is unknown.
    pub consumed_mah: Option<i32>,
    /// `energy_consumed` (hJ): -1 is unknown.
    pub energy_consumed_hj: Option<i32>,
    /// `temperature` (cdegC): INT16_MAX is unknown.
    pub temperature_c: Option<f64>,
    /// `time_remaining` (s): 0 is unknown.
    pub time_remaining_s: Option<i32>,
    pub charge_state: MavBatteryChargeState,
    /// `fault_bitmask`, bits the dialect does not name included.
    pub faults: MavBatteryFault,
    pub function: MavBatteryFunction,
    pub kind: MavBatteryType,
    pub mode: MavBatteryMode,
}

impl Reading {
    /// Decodes a BATTERY_STATUS by the spec's rules for unknown values.
    pub fn decode(b: &BATTERY_STATUS_DATA) -> Self {
        let (voltage_v, cell_voltages_v) = decode_voltages(&b.voltages, &b.voltages_ext);
        Self {
            soc_pct: u8::try_from(b.battery_remaining).ok().filter(|&p| p <= 100),
            voltage_v,
            cell_voltages_v,
            current_a: (b.current_battery != -1).then(|| f64::from(b.current_battery) / 100.0),
            consumed_mah: (b.current_consumed != -1).then_some(b.current_consumed),
            energy_consumed_hj: (b.energy_consumed != -1).then_some(b.energy_consumed),
            temperature_c: (b.temperature != i16::MAX).then(|| f64::from(b.temperature) / 100.0),
            time_remaining_s: (b.time_remaining != 0).then_some(b.time_remaining),
            charge_state: b.charge_state,
            faults: b.fault_bitmask,
            function: b.battery_function,
            kind: b.mavtype,
            mode: b.mode,
        }
    }

    /// `energy_consumed` in watt-hours (1 Wh = 36 hJ).
    pub fn energy_wh(&self) -> Option<f64> {
        self.energy_consumed_hj.map(|hj| f64::from(hj) / 36.0)
    }
}

/// The pack voltage and, when given, the cell voltages of `voltages` and
/// `voltages_ext`.
///
/// The spec: cells 1–10 in `voltages`, UINT16_MAX beyond the pack's
/// cells; without cell voltages, the pack voltage in `voltages[0]` and
/// UINT16_MAX in the rest, and above 65 534 mV, 65 534 in `voltages[0]` and
/// the remainder in the next slot(s). Cells 11–14 in `voltages_ext`, 0 for
/// "no cell", 1 for a measured 0. So: the slots up to the first UINT16_MAX
/// are what is known; one slot is a pack voltage; several starting with
/// 65 534 are a split pack voltage (no LiPo cell reads 65 V); otherwise
/// they are cells, and `voltages_ext` extends them only when all ten slots
/// are cells.
pub fn decode_voltages(voltages: &[u16; 10], ext: &[u16; 4]) -> (Option<f64>, Option<Vec<f64>>) {
    let known: Vec<u16> = voltages
        .iter()
        .copied()
        .take_while(|&mv| mv != NO_CELL_MV)
        .collect();
    let volts = |mv: u16| f64::from(mv) / 1000.0;
    match known.as_slice() {
        [] => (None, None),
        [pack] => (Some(volts(*pack)), None),
        [SPLIT_SLOT_MV, ..] => {
            let mv: u32 = known.iter().map(|&s| u32::from(s)).sum();
            (Some(f64::from(mv) / 1000.0), None)
        }
        cells => {
            let mut cells: Vec<f64> = cells.iter().map(|&mv| volts(mv)).collect();
            if cells.len() == voltages.len() {
                cells.extend(
                    ext.iter()
                        .take_while(|&&mv| mv != 0)
                        .map(|&mv| if mv == 1 { 0.0 } else { volts(mv) }),
                );
            }
            // Added in mV, so the pack voltage is as exact as its cells.
            let mv: f64 = cells.iter().map(|v| (v * 1000.0).round()).sum();
            (Some(mv / 1000.0), Some(cells))
        }
    }
}

/// The spec's name of a charge state, lower case without the prefix
/// (`ok`, `low`, `critical`, …), as the outputs print it.
pub fn charge_state_name(s: MavBatteryChargeState) -> &'static str {
    use MavBatteryChargeState as S;
    match s {
        S::MAV_BATTERY_CHARGE_STATE_UNDEFINED => "undefined",
        S::MAV_BATTERY_CHARGE_STATE_OK => "ok",
        S::MAV_BATTERY_CHARGE_STATE_LOW => "low",
        S::MAV_BATTERY_CHARGE_STATE_CRITICAL => "critical",
        S::MAV_BATTERY_CHARGE_STATE_EMERGENCY => "emergency",
        S::MAV_BATTERY_CHARGE_STATE_FAILED => "failed",
        S::MAV_BATTERY_CHARGE_STATE_UNHEALTHY => "unhealthy",
        S::MAV_BATTERY_CHARGE_STATE_CHARGING => "charging",
    }
}

/// MAV_BATTERY_FAULT bits and their names, lowest bit first.
const FAULT_NAMES: [(MavBatteryFault, &str); 9] = [
    (
        MavBatteryFault::MAV_BATTERY_FAULT_DEEP_DISCHARGE,
        "deep_discharge",
    ),
    (MavBatteryFault::MAV_BATTERY_FAULT_SPIKES, "spikes"),
    (MavBatteryFault::MAV_BATTERY_FAULT_CELL_FAIL, "cell_fail"),
    (
        MavBatteryFault::MAV_BATTERY_FAULT_OVER_CURRENT,
        "over_current",
    ),
    (
        MavBatteryFault::MAV_BATTERY_FAULT_OVER_TEMPERATURE,
        "over_temperature",
    ),
    (
        MavBatteryFault::MAV_BATTERY_FAULT_UNDER_TEMPERATURE,
        "under_temperature",
    ),
    (
        MavBatteryFault::MAV_BATTERY_FAULT_INCOMPATIBLE_VOLTAGE,
        "incompatible_voltage",
    ),
    (
        MavBatteryFault::MAV_BATTERY_FAULT_INCOMPATIBLE_FIRMWARE,
        "incompatible_firmware",
    ),
    (
        MavBatteryFault::BATTERY_FAULT_INCOMPATIBLE_CELLS_CONFIGURATION,
        "incompatible_cells_configuration",
    ),
];

/// The names of the set fault bits, lowest first; a bit the spec does not
/// define is named `bitN`, so nothing a sender sets goes unseen.
pub fn fault_names(faults: MavBatteryFault) -> Vec<String> {
    let mut names = Vec::new();
    for bit in 0..32 {
        let mask = 1u32 << bit;
        if faults.bits() & mask == 0 {
            continue;
        }
        match FAULT_NAMES.iter().find(|(f, _)| f.bits() == mask) {
            Some((_, name)) => names.push((*name).to_string()),
            None => names.push(format!("bit{bit}")),
        }
    }
    names
}

/// `battery_function` without its prefix, lower case.
pub fn function_name(f: MavBatteryFunction) -> &'static str {
    use MavBatteryFunction as F;
    match f {
        F::MAV_BATTERY_FUNCTION_UNKNOWN => "unknown",
        F::MAV_BATTERY_FUNCTION_ALL => "all",
        F::MAV_BATTERY_FUNCTION_PROPULSION => "propulsion",
        F::MAV_BATTERY_FUNCTION_AVIONICS => "avionics",
        F::MAV_BATTERY_FUNCTION_PAYLOAD => "payload",
    }
}

/// `type` (the chemistry) without its prefix, lower case.
pub fn type_name(t: MavBatteryType) -> &'static str {
    use MavBatteryType as T;
    match t {
        T::MAV_BATTERY_TYPE_UNKNOWN => "unknown",
        T::MAV_BATTERY_TYPE_LIPO => "lipo",
        T::MAV_BATTERY_TYPE_LIFE => "life",
        T::MAV_BATTERY_TYPE_LION => "lion",
        T::MAV_BATTERY_TYPE_NIMH => "nimh",
    }
}

/// `mode` without its prefix, lower case.
pub fn mode_name(m: MavBatteryMode) -> &'static str {
    use MavBatteryMode as M;
    match m {
        M::MAV_BATTERY_MODE_UNKNOWN => "unknown",
        M::MAV_BATTERY_MODE_AUTO_DISCHARGING => "auto_discharging",
        M::MAV_BATTERY_MODE_HOT_SWAP => "hot_swap",
    }
}

/// Why an update was emitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Event {
    /// A BATTERY_STATUS arrived.
    Status,
    /// The battery's system sent a different `SOCP_KB`.
    Kb,
    /// No BATTERY_STATUS for the stale limit.
    Stale,
}

impl Event {
    /// `status`, `kb` or `stale`, as the outputs print it.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Status => "status",
            Self::Kb => "kb",
            Self::Stale => "stale",
        }
    }
}

/// One battery's row at one instant: what the outputs print.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub key: BatteryKey,
    /// Seconds since the monitor started.
    pub time_s: f64,
    /// The latest BATTERY_STATUS.
    pub reading: Reading,
    /// The system's latest `SOCP_KB` (`None`: none heard, or NaN sent).
    pub kb: Option<f64>,
    /// How old that kb is.
    pub kb_age_s: Option<f64>,
    /// Seconds since the latest BATTERY_STATUS.
    pub age_s: f64,
    /// No BATTERY_STATUS for the stale limit.
    pub stale: bool,
    /// BATTERY_STATUS messages heard from this battery.
    pub messages: u64,
}

/// A row that changed, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Update {
    pub event: Event,
    pub row: Row,
}

/// Why a table could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    #[error("the stale limit must be a number of seconds above 0, got {0}")]
    BadStaleLimit(f64),
}

#[derive(Debug, Clone)]
struct Battery {
    reading: Reading,
    last_seen_s: f64,
    messages: u64,
    stale: bool,
}

#[derive(Debug, Clone, Copy)]
struct Kb {
    value: Option<f64>,
    at_s: f64,
}

/// Every battery heard; see the module docs.
#[derive(Debug, Clone)]
pub struct Table {
    stale_after_s: f64,
    batteries: BTreeMap<BatteryKey, Battery>,
    kb: HashMap<SystemId, Kb>,
}

impl Table {
    /// An empty table whose batteries go stale after `stale_after_s`
    /// seconds without a BATTERY_STATUS.
    pub fn new(stale_after_s: f64) -> Result<Self, TableError> {
        if !(stale_after_s.is_finite() && stale_after_s > 0.0) {
            return Err(TableError::BadStaleLimit(stale_after_s));
        }
        Ok(Self {
            stale_after_s,
            batteries: BTreeMap::new(),
            kb: HashMap::new(),
        })
    }

    /// The stale limit, seconds.
    pub fn stale_after_s(&self) -> f64 {
        self.stale_after_s
    }

    /// How many batteries the table holds (stale ones included).
    pub fn len(&self) -> usize {
        self.batteries.len()
    }

    /// Whether no battery has been heard yet.
    pub fn is_empty(&self) -> bool {
        self.batteries.is_empty()
    }

    /// Takes one received message at `now_s`: first the stale transitions
    /// due by then (so updates come out in time order), then what the
    /// message changed. Messages other than BATTERY_STATUS and `SOCP_KB`,
    /// and senders with a MAVLink 2 system id above 255, change nothing.
    pub fn handle(&mut self, now_s: f64, header: &MavHeader, msg: &MavMessage) -> Vec<Update> {
        let mut out = self.tick(now_s);
        let Some(from) = Identity::of_sender(header) else {
            return out;
        };
        match msg {
            MavMessage::BATTERY_STATUS(b) => {
                let key = BatteryKey {
                    system: from.system,
                    component: from.component,
                    battery: BatteryId(b.id),
                };
                let reading = Reading::decode(b);
                let entry = self.batteries.entry(key).or_insert_with(|| Battery {
                    reading: reading.clone(),
                    last_seen_s: now_s,
                    messages: 0,
                    stale: false,
                });
                entry.reading = reading;
                entry.last_seen_s = now_s;
                entry.messages += 1;
                entry.stale = false;
                out.extend(self.row(&key, now_s).map(|row| Update {
                    event: Event::Status,
                    row,
                }));
            }
            MavMessage::NAMED_VALUE_FLOAT(v) if is_kb(v) => {
                let value = Some(f32_as_decimal(v.value)).filter(|k| k.is_finite());
                let previous = self.kb.insert(from.system, Kb { value, at_s: now_s });
                if previous.is_some_and(|p| p.value == value) {
                    return out;
                }
                let keys: Vec<BatteryKey> = self
                    .batteries
                    .keys()
                    .filter(|k| k.system == from.system)
                    .copied()
                    .collect();
                for key in keys {
                    out.extend(self.row(&key, now_s).map(|row| Update {
                        event: Event::Kb,
                        row,
                    }));
                }
            }
            _ => {}
        }
        out
    }

    /// The stale transitions due at `now_s`: every battery whose latest
    /// BATTERY_STATUS is `stale_after_s` or more old and not yet flagged.
    pub fn tick(&mut self, now_s: f64) -> Vec<Update> {
        let limit = self.stale_after_s;
        let due: Vec<BatteryKey> = self
            .batteries
            .iter_mut()
            .filter(|(_, b)| !b.stale && now_s - b.last_seen_s >= limit)
            .map(|(k, b)| {
                b.stale = true;
                *k
            })
            .collect();
        due.iter()
            .filter_map(|k| self.row(k, now_s))
            .map(|row| Update {
                event: Event::Stale,
                row,
            })
            .collect()
    }

    /// When the next battery goes stale (seconds since start), if any is
    /// fresh: the caller's timer for [`Table::tick`].
    pub fn next_stale_s(&self) -> Option<f64> {
        self.batteries
            .values()
            .filter(|b| !b.stale)
            .map(|b| b.last_seen_s + self.stale_after_s)
            .min_by(f64::total_cmp)
    }

    /// Every battery's row at `now_s`, in key order (system, component,
    /// battery), for the live table.
    pub fn rows(&self, now_s: f64) -> Vec<Row> {
        self.batteries
            .keys()
            .filter_map(|k| self.row(k, now_s))
            .collect()
    }

    fn row(&self, key: &BatteryKey, now_s: f64) -> Option<Row> {
        let b = self.batteries.get(key)?;
        let kb = self.kb.get(&key.system);
        Some(Row {
            key: *key,
            time_s: now_s,
            reading: b.reading.clone(),
            kb: kb.and_then(|k| k.value),
            kb_age_s: kb.map(|k| (now_s - k.at_s).max(0.0)),
            age_s: (now_s - b.last_seen_s).max(0.0),
            stale: b.stale,
            messages: b.messages,
        })
    }
}

/// Whether a NAMED_VALUE_FLOAT is socpilot's kb (`SOCP_KB`, NUL-padded or
/// filling the field).
fn is_kb(v: &NAMED_VALUE_FLOAT_DATA) -> bool {
    let name = v.name.to_vec();
    let end = name.iter().position(|&b| b == 0).unwrap_or(name.len());
    name[..end] == *NamedValue::Kb.name().as_bytes()
}

/// An `f32` from the wire as the decimal it was written as (1.2f32 is
/// 1.2, not 1.2000000476837158), through its shortest round-trip text.
pub fn f32_as_decimal(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(f64::from(x))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::telemetry::kb_value;

    fn header(system: u32, component: u8) -> MavHeader {
        MavHeader {
            system_id: system,
            component_id: component,
            sequence: 0,
        }
    }

    fn status(id: u8, remaining: i8, pack_mv: u16) -> MavMessage {
        let mut voltages = [NO_CELL_MV; 10];
        voltages[0] = pack_mv;
        MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
            current_consumed: 1500,
            energy_consumed: 720,
            temperature: i16::MAX,
            voltages,
            current_battery: 1234,
            id,
            battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
            mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
            battery_remaining: remaining,
            time_remaining: 600,
            charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
            voltages_ext: [0; 4],
            mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
            fault_bitmask: MavBatteryFault::empty(),
        })
    }

    #[test]
    fn pack_voltage_split_and_cells_decode_per_spec() {
        let mut v = [NO_CELL_MV; 10];
        assert_eq!(decode_voltages(&v, &[0; 4]), (None, None));
        v[0] = 16_800;
        assert_eq!(decode_voltages(&v, &[0; 4]), (Some(16.8), None));
        // 100.000 V: 65 534 + 34 466 mV.
        v[0] = SPLIT_SLOT_MV;
        v[1] = 34_466;
        assert_eq!(decode_voltages(&v, &[0; 4]), (Some(100.0), None));
        // Four cells; voltages_ext ignored unless all ten slots are cells.
        let mut v = [NO_CELL_MV; 10];
        v[..4].copy_from_slice(&[4100, 4110, 4120, 4130]);
        let (pack, cells) = decode_voltages(&v, &[4000, 0, 0, 0]);
        assert_eq!(pack, Some(16.46));
        assert_eq!(cells, Some(vec![4.1, 4.11, 4.12, 4.13]));
        // Twelve cells: 10 + 2 from voltages_ext, a measured 0 sent as 1.
        let v = [3700; 10];
        let (pack, cells) = decode_voltages(&v, &[3800, 1, 0, 0]);
        let cells = cells.unwrap();
        assert_eq!(cells.len(), 12);
        assert_eq!((cells[10], cells[11]), (3.8, 0.0));
        assert_eq!(pack, Some(40.8));
    }

    #[test]
    fn unknown_sentinels_become_none() {
        let known = Reading::decode(&match status(0, 57, 15_000) {
            MavMessage::BATTERY_STATUS(b) => b,
            _ => unreachable!(),
        });
        assert_eq!(known.soc_pct, Some(57));
        assert_eq!(known.voltage_v, Some(15.0));
        assert_eq!(known.current_a, Some(12.34));
        assert_eq!(known.consumed_mah, Some(1500));
        assert_eq!(known.energy_wh(), Some(20.0));
        assert_eq!(known.time_remaining_s, Some(600));
        assert_eq!(known.temperature_c, None);
        let unknown = Reading::decode(&BATTERY_STATUS_DATA {
            current_consumed: -1,
            energy_consumed: -1,
            temperature: 2550,
            voltages: [NO_CELL_MV; 10],
            current_battery: -1,
            battery_remaining: -1,
            time_remaining: 0,
            ..BATTERY_STATUS_DATA::default()
        });
        assert_eq!(unknown.soc_pct, None);
        assert_eq!(unknown.voltage_v, None);
        assert_eq!(unknown.cell_voltages_v, None);
        assert_eq!(unknown.current_a, None);
        assert_eq!(unknown.consumed_mah, None);
        assert_eq!(unknown.energy_wh(), None);
        assert_eq!(unknown.time_remaining_s, None);
        assert_eq!(unknown.temperature_c, Some(25.5));
        // A negative current other than -1 is a real (charging) current.
        let charging = Reading::decode(&BATTERY_STATUS_DATA {
            current_battery: -2,
            battery_remaining: 101,
            ..BATTERY_STATUS_DATA::default()
        });
        assert_eq!(charging.current_a, Some(-0.02));
        assert_eq!(charging.soc_pct, None, "above 100 % is not a SOC");
    }

    #[test]
    fn fault_bits_are_named_and_unknown_bits_kept() {
        let f = MavBatteryFault::MAV_BATTERY_FAULT_SPIKES
            | MavBatteryFault::MAV_BATTERY_FAULT_OVER_CURRENT
            | MavBatteryFault::from_bits_retain(1 << 12);
        assert_eq!(fault_names(f), ["spikes", "over_current", "bit12"]);
        assert!(fault_names(MavBatteryFault::empty()).is_empty());
    }

    #[test]
    fn batteries_are_keyed_by_system_component_and_id() {
        let mut t = Table::new(5.0).unwrap();
        t.handle(0.0, &header(1, 180), &status(0, 90, 16_000));
        t.handle(0.1, &header(1, 180), &status(1, 80, 15_000));
        t.handle(0.2, &header(1, 1), &status(0, 70, 14_000));
        t.handle(0.3, &header(2, 180), &status(0, 60, 13_000));
        let u = t.handle(0.4, &header(1, 180), &status(0, 89, 15_900));
        assert_eq!(u.len(), 1);
        assert_eq!(u[0].event, Event::Status);
        assert_eq!(u[0].row.messages, 2);
        let keys: Vec<String> = t.rows(0.5).iter().map(|r| r.key.to_string()).collect();
        assert_eq!(keys, ["1/1/0", "1/180/0", "1/180/1", "2/180/0"]);
        let socs: Vec<_> = t.rows(0.5).iter().map(|r| r.reading.soc_pct).collect();
        assert_eq!(socs, [Some(70), Some(89), Some(80), Some(60)]);
        // A MAVLink 2 system id above 255 names no node.
        assert!(
            t.handle(0.6, &header(300, 180), &status(0, 1, 1))
                .is_empty()
        );
        assert_eq!(t.len(), 4);
    }

    #[test]
    fn kb_goes_to_every_battery_of_the_same_system() {
        let mut t = Table::new(5.0).unwrap();
        t.handle(0.0, &header(7, 180), &status(0, 50, 15_000));
        t.handle(0.0, &header(7, 1), &status(0, 51, 15_000));
        t.handle(0.0, &header(8, 180), &status(0, 52, 15_000));
        let u = t.handle(1.0, &header(7, 191), &kb_value(1000, 1.25));
        let keys: Vec<String> = u.iter().map(|u| u.row.key.to_string()).collect();
        assert_eq!(keys, ["7/1/0", "7/180/0"]);
        assert!(
            u.iter()
                .all(|u| u.event == Event::Kb && u.row.kb == Some(1.25))
        );
        // The same kb again changes nothing, so emits nothing.
        assert!(
            t.handle(1.5, &header(7, 191), &kb_value(1500, 1.25))
                .is_empty()
        );
        let rows = t.rows(2.0);
        assert_eq!(rows[0].kb_age_s, Some(0.5));
        assert_eq!(rows[2].kb, None, "system 8 sent no kb");
        // A status carries the kb heard before it; NaN means unknown.
        let u = t.handle(2.0, &header(7, 180), &status(0, 49, 15_000));
        assert_eq!(u[0].row.kb, Some(1.25));
        let u = t.handle(2.5, &header(7, 191), &kb_value(2500, f64::NAN));
        assert_eq!(u.len(), 2);
        assert!(u.iter().all(|u| u.row.kb.is_none()));
        // Other named values are not kb.
        let soc = crate::link::telemetry::named_value(
            3000,
            crate::link::telemetry::NamedValue::Soc,
            49.5,
        );
        assert!(t.handle(3.0, &header(7, 191), &soc).is_empty());
    }

    #[test]
    fn stale_after_the_limit_flagged_once_and_cleared_by_a_status() {
        let mut t = Table::new(0.5).unwrap();
        t.handle(1.0, &header(3, 180), &status(0, 40, 15_000));
        t.handle(1.2, &header(4, 180), &status(0, 41, 15_000));
        assert_eq!(t.next_stale_s(), Some(1.5));
        assert!(t.tick(1.49).is_empty());
        let u = t.tick(1.5);
        assert_eq!(u.len(), 1);
        assert_eq!(u[0].event, Event::Stale);
        assert_eq!(u[0].row.key.system, SystemId(3));
        assert!(u[0].row.stale);
        assert_eq!(u[0].row.age_s, 0.5);
        assert_eq!(u[0].row.reading.soc_pct, Some(40), "last figures kept");
        assert_eq!(t.next_stale_s(), Some(1.7));
        assert!(t.tick(1.6).is_empty(), "flagged once");
        // A message from another battery first reports the stale one due.
        let u = t.handle(2.0, &header(5, 180), &status(0, 42, 15_000));
        let events: Vec<_> = u.iter().map(|u| (u.event, u.row.key.system)).collect();
        assert_eq!(
            events,
            [(Event::Stale, SystemId(4)), (Event::Status, SystemId(5))]
        );
        assert_eq!(t.len(), 3, "stale batteries stay");
        let u = t.handle(3.0, &header(3, 180), &status(0, 39, 15_000));
        assert!(!u.last().unwrap().row.stale);
        assert_eq!(u.last().unwrap().row.age_s, 0.0);
    }

    #[test]
    fn stale_limit_must_be_positive() {
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(Table::new(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn f32_values_read_as_their_decimal() {
        assert_eq!(f32_as_decimal(1.2), 1.2);
        assert_eq!(f32_as_decimal(1.0123), 1.0123);
        assert!(f32_as_decimal(f32::NAN).is_nan());
    }
}
