//! Pure telemetry builders: socpilot's estimate in, the battery protocol's
//! messages out (BATTERY_STATUS, BATTERY_INFO, NAMED_VALUE_FLOAT,
//! STATUSTEXT, HEARTBEAT).
//!
//! Every field is written explicitly with the value the MAVLink spec gives
//! for "unknown" where socpilot does not know it: the generated `Default`s
//! are not those values (a bitflags field defaults to its first flag, and
//! 0 V is a voltage).
//!
//! # BATTERY_STATUS charge state and faults
//! In order of precedence:
//! 1. The data behind the estimate are invalid or stale ([`DataHealth`]):
//!    `MAV_BATTERY_CHARGE_STATE_FAILED`. No MAV_BATTERY_FAULT bit means "the
//!    monitor lost its sensor" (INCOMPATIBLE_* are about firmware, voltage
//!    and cell configuration, CELL_FAIL about a cell), so none is invented:
//!    FAILED alone says the figures are not being updated, the reason goes
//!    out as STATUSTEXT, and battery faults the estimator saw on its last
//!    usable sample are still listed.
//! 2. A battery fault on a fresh sample: `UNHEALTHY`, with the bits
//!    DEEP_DISCHARGE, SPIKES and OVER_CURRENT mapped one to one.
//! 3. Otherwise the estimator's charge state (Unknown → UNDEFINED, OK, LOW,
//!    CRITICAL, EMERGENCY) and an empty fault bitmask: the spec sets the
//!    bitmask only with FAILED or UNHEALTHY.

use mavlink::dialects::common::{
    BATTERY_INFO_DATA, BATTERY_STATUS_DATA, MavBatteryChargeState, MavBatteryFault,
    MavBatteryFunction, MavBatteryMode, MavBatteryType, MavMessage, MavSeverity, MavType,
    NAMED_VALUE_FLOAT_DATA, STATUSTEXT_DATA,
};
use mavlink::types::CharArray;
use std::collections::HashMap;

use super::ids::{ComponentId, Identity, SystemId};
use super::messages::component_heartbeat;
use crate::battery::estimator::{ChargeState, Estimate, Faults, SocStatus};
use crate::battery::profile::Profile;
use crate::units::Celsius;

/// BATTERY_STATUS `voltages[]`: no cell in this slot (or no voltage known).
pub const NO_CELL_MV: u16 = u16::MAX;
/// The most one `voltages[]` slot carries when a pack voltage is split.
pub const MAX_SLOT_MV: u16 = u16::MAX - 1;
/// BATTERY_STATUS `current_battery`: not measured.
pub const UNKNOWN_CURRENT_CA: i16 = -1;
/// BATTERY_STATUS `temperature`: unknown (no thermistor, or it failed).
pub const UNKNOWN_TEMPERATURE_CDEGC: i16 = i16::MAX;
/// BATTERY_INFO `state_of_health`: not provided (the spec's "-1" in a
/// uint8_t field, i.e. UINT8_MAX).
pub const UNKNOWN_STATE_OF_HEALTH: u8 = u8::MAX;
/// A LiPo cell's nominal voltage, for BATTERY_INFO `nominal_voltage` (the
/// profiles carry no nominal voltage of their own).
pub const LIPO_NOMINAL_CELL_V: f64 = 3.7;

/// Whether the sample behind an estimate is current. The estimate alone
/// cannot tell: it keeps the last usable sample's figures, however old. The
/// daemon knows when the sampler last delivered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DataHealth {
    /// The latest sample is valid and recent.
    Fresh,
    /// No usable sample since start: nothing measured yet. Sent as
    /// UNDEFINED with every measurement unknown; the daemon should turn
    /// this into [`DataHealth::Stale`] once its start-up grace has passed.
    NoSample,
    /// The latest sample was invalid (the sampler's verdict; the estimate's
    /// `INVALID_SAMPLE` fault counts too).
    Invalid,
    /// No sample for longer than the daemon's staleness limit.
    Stale,
}

/// What BATTERY_STATUS reports.
#[derive(Debug, Clone, Copy)]
pub struct BatteryReport<'a> {
    /// BATTERY_STATUS `id` (0 for the first battery).
    pub id: u8,
    pub estimate: &'a Estimate,
    pub profile: &'a Profile,
    /// Per-cell voltages (V), when a balance lead is measured; used only if
    /// there is one per series cell of the profile, else the pack voltage
    /// is sent.
    pub cell_volts: Option<&'a [f64]>,
    pub data: DataHealth,
    /// The pack's measured temperature (a thermistor, the autopilot's
    /// battery), None when unknown: never an assumed value.
    pub temperature: Option<Celsius>,
}

impl BatteryReport<'_> {
    /// The health with the estimate's own INVALID_SAMPLE flag folded in.
    fn health(&self) -> DataHealth {
        match self.data {
            DataHealth::Fresh if self.estimate.faults.contains(Faults::INVALID_SAMPLE) => {
                DataHealth::Invalid
            }
            h => h,
        }
    }
}

/// The MAV_BATTERY_FAULT bits for the estimator's battery faults.
pub fn fault_bits(faults: Faults) -> MavBatteryFault {
    let mut bits = MavBatteryFault::empty();
    for (ours, theirs) in [
        (
            Faults::DEEP_DISCHARGE,
            MavBatteryFault::MAV_BATTERY_FAULT_DEEP_DISCHARGE,
        ),
        (Faults::SPIKES, MavBatteryFault::MAV_BATTERY_FAULT_SPIKES),
        (
            Faults::OVER_CURRENT,
            MavBatteryFault::MAV_BATTERY_FAULT_OVER_CURRENT,
        ),
    ] {
        if faults.contains(ours) {
            bits |= theirs;
        }
    }
    bits
}

/// Charge state and fault bitmask (see the module docs for the order).
pub fn charge_state_and_faults(
    estimate: &Estimate,
    data: DataHealth,
) -> (MavBatteryChargeState, MavBatteryFault) {
    use MavBatteryChargeState as S;
    let bits = fault_bits(estimate.faults);
    match data {
        DataHealth::Invalid | DataHealth::Stale => (S::MAV_BATTERY_CHARGE_STATE_FAILED, bits),
        DataHealth::NoSample => (
            S::MAV_BATTERY_CHARGE_STATE_UNDEFINED,
            MavBatteryFault::empty(),
        ),
        DataHealth::Fresh if !bits.is_empty() => (S::MAV_BATTERY_CHARGE_STATE_UNHEALTHY, bits),
        DataHealth::Fresh => (
            match estimate.charge_state {
                ChargeState::Unknown => S::MAV_BATTERY_CHARGE_STATE_UNDEFINED,
                ChargeState::Ok => S::MAV_BATTERY_CHARGE_STATE_OK,
                ChargeState::Low => S::MAV_BATTERY_CHARGE_STATE_LOW,
                ChargeState::Critical => S::MAV_BATTERY_CHARGE_STATE_CRITICAL,
                ChargeState::Emergency => S::MAV_BATTERY_CHARGE_STATE_EMERGENCY,
            },
            MavBatteryFault::empty(),
        ),
    }
}

/// `x` rounded and clamped to `[min, max]`; `None` for NaN or infinity.
fn round_clamp(x: f64, min: f64, max: f64) -> Option<f64> {
    x.is_finite().then(|| x.round().clamp(min, max))
}

fn millivolts(volts: f64) -> Option<u16> {
    round_clamp(volts * 1000.0, 0.0, f64::from(MAX_SLOT_MV)).map(|mv| mv as u16)
}

/// `voltages` and `voltages_ext` of BATTERY_STATUS.
///
/// Per cell when one voltage per series cell is given: cells 1–10 in
/// `voltages` (UINT16_MAX beyond the pack's cells), 11–14 in
/// `voltages_ext` (0 beyond them, a measured 0 sent as 1, per the spec).
/// Otherwise the pack voltage in `voltages[0]`, split over the next slots
/// in steps of 65 534 mV when it exceeds that, and UINT16_MAX in the rest.
/// Nothing known (`pack_volts` not finite): all UINT16_MAX.
pub fn voltage_fields(
    pack_volts: f64,
    cell_volts: Option<&[f64]>,
    cells: u32,
) -> ([u16; 10], [u16; 4]) {
    let mut voltages = [NO_CELL_MV; 10];
    let mut ext = [0u16; 4];
    let per_cell =
        cell_volts.filter(|c| !c.is_empty() && c.len() <= 14 && c.len() == cells as usize);
    if let Some(cells) = per_cell {
        for (i, v) in cells.iter().enumerate() {
            if i < 10 {
                voltages[i] = millivolts(*v).unwrap_or(NO_CELL_MV);
            } else {
                ext[i - 10] = millivolts(*v).map_or(0, |mv| mv.max(1));
            }
        }
        return (voltages, ext);
    }
    let Some(mut rest) =
        round_clamp(pack_volts * 1000.0, 0.0, 10.0 * f64::from(MAX_SLOT_MV)).map(|mv| mv as u32)
    else {
        return (voltages, ext);
    };
    for (i, slot) in voltages.iter_mut().enumerate() {
        if i > 0 && rest == 0 {
            break;
        }
        let part = rest.min(u32::from(MAX_SLOT_MV));
        *slot = part as u16;
        rest -= part;
    }
    (voltages, ext)
}

/// `current_battery` in cA: the estimator's best current (the measurement
/// corrected for the estimated sensor error), saturating at ±327.67 A
/// instead of wrapping. A real -0.01 A, which would read as "unknown", is
/// sent as -0.02 A.
pub fn current_centiamps(amps: f64) -> i16 {
    match round_clamp(amps * 100.0, f64::from(i16::MIN), f64::from(i16::MAX)) {
        Some(ca) if ca as i16 == UNKNOWN_CURRENT_CA => -2,
        Some(ca) => ca as i16,
        None => UNKNOWN_CURRENT_CA,
    }
}

/// BATTERY_STATUS `temperature` in cdegC: INT16_MAX when unknown (or not a
/// number), saturating at ±327.66 °C so a measurement never reads as
/// unknown.
pub fn temperature_cdegc(t: Option<Celsius>) -> i16 {
    t.and_then(|t| round_clamp(t.0 * 100.0, f64::from(i16::MIN), f64::from(i16::MAX - 1)))
        .map_or(UNKNOWN_TEMPERATURE_CDEGC, |c| c as i16)
}

/// BATTERY_STATUS for the estimate. See the module docs for charge state
/// and faults. While the data are not fresh the measured fields (voltages,
/// current, time remaining) are sent as unknown rather than repeating old
/// figures; the SOC, consumed charge and energy stay: they are still the
/// best figures there are, and FAILED says they are not being updated.
/// The temperature is sent as given: a thermistor's reading stands while
/// the voltage or current is invalid, and the caller drops an old one.
pub fn battery_status(r: &BatteryReport<'_>) -> MavMessage {
    let e = r.estimate;
    let data = r.health();
    let measured = data == DataHealth::Fresh;
    let (charge_state, fault_bitmask) = charge_state_and_faults(e, data);
    let (voltages, voltages_ext) = if measured {
        voltage_fields(e.volts.0, r.cell_volts, r.profile.cells())
    } else {
        voltage_fields(f64::NAN, None, r.profile.cells())
    };
    let current_battery = if measured {
        current_centiamps(e.amps.0 - e.current_bias.0)
    } else {
        UNKNOWN_CURRENT_CA
    };
    // Consumption is counted from the first sample; before the estimator
    // has started (no sample yet, a saved state not yet resumed) it is
    // unknown (-1), not 0, so a ground station never sees a count drop to
    // zero and jump back across a restart. A slightly negative count (the
    // sensor offset before the filter has learnt it) is sent as 0.
    let started = e.status != SocStatus::Unknown;
    let count = |x: f64| {
        round_clamp(x, 0.0, f64::from(i32::MAX))
            .filter(|_| started)
            .map_or(-1, |v| v as i32)
    };
    let battery_remaining = if e.status == SocStatus::Unknown {
        -1
    } else {
        round_clamp(e.soc.0, 0.0, 100.0).map_or(-1, |v| v as i8)
    };
    // 0 means unknown, so a pack with under half a second left says 1 s.
    let time_remaining = match e.time_remaining_s {
        Some(t) if measured => round_clamp(t, 1.0, f64::from(i32::MAX)).map_or(0, |v| v as i32),
        _ => 0,
    };
    MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
        current_consumed: count(e.consumed_mah),
        energy_consumed: count(e.energy_wh * 36.0),
        temperature: temperature_cdegc(r.temperature),
        voltages,
        current_battery,
        id: r.id,
        battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
        mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
        battery_remaining,
        time_remaining,
        charge_state,
        voltages_ext,
        mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
        fault_bitmask,
    })
}

/// A NUL-padded char array holding as much of `text` as fits, ASCII only
/// (other characters become `?`), always leaving a terminating NUL.
fn ascii_field<const N: usize>(text: &str) -> CharArray<N> {
    let mut bytes = [0u8; N];
    for (slot, c) in bytes.iter_mut().take(N.saturating_sub(1)).zip(text.chars()) {
        *slot = if c.is_ascii() && !c.is_ascii_control() {
            c as u8
        } else {
            b'?'
        };
    }
    CharArray::new(bytes)
}

/// BATTERY_INFO (message 372, still marked work-in-progress in the spec)
/// from the profile: design capacity (Ah, all parallel packs), cells in
/// series, per-cell discharge minimum and charged maximum, the pack's
/// nominal voltage (3.7 V per LiPo cell) and maximum discharge current, and
/// the profile name as the device name. `soh_pct` (state of health, when
/// something estimates it) also gives the full-charge capacity; without it
/// both are sent as "not provided". Everything else socpilot does not know
/// is sent as "not provided" (0, NaN or UINT16_MAX per field).
pub fn battery_info(id: u8, profile: &Profile, soh_pct: Option<f64>) -> MavMessage {
    let design_ah = profile.capacity_ah();
    let soh = soh_pct.and_then(|s| round_clamp(s, 0.0, 100.0).map(|r| (s.clamp(0.0, 100.0), r)));
    let cells = profile.cells();
    MavMessage::BATTERY_INFO(BATTERY_INFO_DATA {
        discharge_minimum_voltage: profile.spec.cell_v_min as f32,
        charging_minimum_voltage: 0.0,
        resting_minimum_voltage: 0.0,
        charging_maximum_voltage: profile.spec.cell_v_max as f32,
        charging_maximum_current: 0.0,
        nominal_voltage: (LIPO_NOMINAL_CELL_V * f64::from(cells)) as f32,
        discharge_maximum_current: profile.spec.max_current_a as f32,
        discharge_maximum_burst_current: 0.0,
        design_capacity: design_ah as f32,
        full_charge_capacity: soh.map_or(f32::NAN, |(s, _)| (design_ah * s / 100.0) as f32),
        cycle_count: u16::MAX,
        weight: 0,
        id,
        battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
        mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
        state_of_health: soh.map_or(UNKNOWN_STATE_OF_HEALTH, |(_, r)| r as u8),
        cells_in_series: u8::try_from(cells).unwrap_or(0),
        manufacture_date: CharArray::new([0; 9]),
        serial_number: CharArray::new([0; 32]),
        name: ascii_field(profile.name()),
    })
}

/// The NAMED_VALUE_FLOAT series socpilot publishes, so a ground station
/// can plot them (names at most 10 characters, the field's size, with a
/// `SOCP_` prefix that keeps them apart from the autopilot's own).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NamedValue {
    /// `SOCP_KB`: the battery gain kb(SOC) applied to the thrust.
    Kb,
    /// `SOCP_SOC`: SOC in percent, unrounded (BATTERY_STATUS carries whole
    /// percent only).
    Soc,
    /// `SOCP_SSTD`: one standard deviation of the SOC, percent.
    SocStd,
}

impl NamedValue {
    /// Every series, for tables and tests.
    pub const ALL: [Self; 3] = [Self::Kb, Self::Soc, Self::SocStd];

    /// The name on the wire.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Kb => "SOCP_KB",
            Self::Soc => "SOCP_SOC",
            Self::SocStd => "SOCP_SSTD",
        }
    }
}

/// NAMED_VALUE_FLOAT of one series. A NaN is sent as such: a plot shows a
/// gap, which is what an unknown value is.
pub fn named_value(time_boot_ms: u32, which: NamedValue, value: f64) -> MavMessage {
    named_float(time_boot_ms, which.name(), value as f32)
}

/// A NAMED_VALUE_FLOAT; `name` is cut to the field's 10 bytes.
pub fn named_float(time_boot_ms: u32, name: &str, value: f32) -> MavMessage {
    MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
        time_boot_ms,
        value,
        name: ascii_field_full(name),
    })
}

/// NAMED_VALUE_FLOAT `SOCP_KB` with kb.
pub fn kb_value(time_boot_ms: u32, kb: f64) -> MavMessage {
    named_value(time_boot_ms, NamedValue::Kb, kb)
}

/// A char array that may be filled completely (no terminating NUL when the
/// text fills it, as NAMED_VALUE_FLOAT's name allows).
fn ascii_field_full<const N: usize>(text: &str) -> CharArray<N> {
    let mut bytes = [0u8; N];
    for (slot, b) in bytes.iter_mut().zip(text.bytes()) {
        *slot = b;
    }
    CharArray::new(bytes)
}

/// STATUSTEXT's text field size.
pub const STATUSTEXT_CHUNK_BYTES: usize = 50;
/// The most chunks one text can have (chunk_seq is a u8).
pub const STATUSTEXT_MAX_CHUNKS: usize = 256;

/// Hands out STATUSTEXT `id`s for multi-chunk texts: unique (wrapping),
/// never 0, which means "a single chunk". The daemon keeps one per
/// component.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StatusTextIds {
    last: u16,
}

impl StatusTextIds {
    /// The next id.
    pub fn next_id(&mut self) -> u16 {
        self.last = self.last.wrapping_add(1).max(1);
        self.last
    }
}

/// STATUSTEXT for `text`, UTF-8 as the spec says. Up to 50 bytes: one
/// message with id 0. Longer: chunks under one id with chunk_seq 0, 1, …,
/// split at word boundaries so that a ground station that shows chunks
/// one by one shows whole words.
///
/// Receivers (QGroundControl, MAVProxy) join a chunk sequence and take a
/// chunk with a NUL in it as the last one, so every chunk but the last is
/// exactly 50 bytes: a chunk that ends at a space is padded with spaces
/// (shown as one space by ground stations that render the text as HTML;
/// [`join_status_text`] collapses them too). A word longer than a chunk
/// is cut at a character boundary. A NUL inside the text is sent as a
/// space. Texts beyond 256 chunks are cut.
pub fn status_text(ids: &mut StatusTextIds, severity: MavSeverity, text: &str) -> Vec<MavMessage> {
    let text = text.replace('\0', " ");
    let chunk = |id: u16, seq: usize, part: &str, pad: u8| {
        let mut field = [pad; STATUSTEXT_CHUNK_BYTES];
        field[..part.len()].copy_from_slice(part.as_bytes());
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: CharArray::new(field),
            id,
            chunk_seq: seq as u8,
        })
    };
    if text.len() <= STATUSTEXT_CHUNK_BYTES {
        return vec![chunk(0, 0, &text, 0)];
    }
    let id = ids.next_id();
    let mut out = Vec::new();
    let mut rest = text.as_str();
    // The last chunk must hold a NUL, so it carries fewer than 50 bytes.
    while rest.len() >= STATUSTEXT_CHUNK_BYTES && out.len() < STATUSTEXT_MAX_CHUNKS - 1 {
        let cut = word_break(rest, STATUSTEXT_CHUNK_BYTES);
        out.push(chunk(id, out.len(), &rest[..cut], b' '));
        rest = &rest[cut..];
    }
    if rest.len() >= STATUSTEXT_CHUNK_BYTES {
        // Out of chunks: the text is cut.
        rest = &rest[..word_break(rest, STATUSTEXT_CHUNK_BYTES - 1)];
    }
    out.push(chunk(id, out.len(), rest, 0));
    out
}

/// Where to end a chunk of at most `max` bytes of `text`: after the last
/// space that fits, else at the last character boundary that fits.
fn word_break(text: &str, max: usize) -> usize {
    let mut end = max.min(text.len());
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    match text[..end].rfind(' ') {
        Some(space) if space > 0 => space + 1,
        _ => end,
    }
}

/// Joins STATUSTEXT chunk sequences as they arrive, one sequence per
/// sender component, as ground stations do: a text is complete at a
/// chunk with a NUL in it (or id 0); a new id from the same sender ends
/// the one before, as far as it came.
#[derive(Debug, Default)]
pub struct StatusTextJoiner {
    pending: HashMap<(u8, u8), PendingText>,
}

/// A chunk sequence so far: its id and chunks.
type PendingText = (u16, Vec<[u8; STATUSTEXT_CHUNK_BYTES]>);

impl StatusTextJoiner {
    /// The texts completed by `d` from (`system`, `component`): none, one,
    /// or two when `d` cut short the sequence before it.
    pub fn push(&mut self, system: u8, component: u8, d: &STATUSTEXT_DATA) -> Vec<String> {
        let mut done = Vec::new();
        let key = (system, component);
        let field: [u8; STATUSTEXT_CHUNK_BYTES] = *d.text;
        if let Some((id, _)) = self.pending.get(&key)
            && (d.id == 0 || *id != d.id)
            && let Some((_, chunks)) = self.pending.remove(&key)
        {
            done.push(join_status_text(chunks.iter().map(|c| &c[..])));
        }
        let last = field.contains(&0);
        if d.id == 0 {
            done.push(join_status_text([&field[..]]));
        } else {
            let entry = self.pending.entry(key).or_insert((d.id, Vec::new()));
            entry.1.push(field);
            if (last || entry.1.len() >= STATUSTEXT_MAX_CHUNKS)
                && let Some((_, chunks)) = self.pending.remove(&key)
            {
                done.push(join_status_text(chunks.iter().map(|c| &c[..])));
            }
        }
        done
    }
}

/// The text of a chunk sequence, joined as a receiver should: each
/// chunk's text up to its first NUL, and the space padding at the end of
/// a chunk that [`status_text`] adds shown as one space.
pub fn join_status_text<'a>(chunks: impl IntoIterator<Item = &'a [u8]>) -> String {
    let mut bytes = Vec::new();
    let mut pending_space = false;
    for chunk in chunks {
        let len = chunk.iter().position(|&b| b == 0).unwrap_or(chunk.len());
        let part = &chunk[..len];
        if pending_space && !part.is_empty() {
            bytes.push(b' ');
        }
        let trimmed = part.len() - part.iter().rev().take_while(|&&b| b == b' ').count();
        pending_space = trimmed < part.len();
        bytes.extend_from_slice(&part[..trimmed]);
    }
    String::from_utf8_lossy(&bytes).into_owned()
}

/// socpilot's two MAVLink components.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ComponentKind {
    /// The companion computer (component 191): link, commands, STATUSTEXT.
    OnboardComputer,
    /// The battery monitor (component 180): BATTERY_STATUS and BATTERY_INFO.
    Battery,
}

impl ComponentKind {
    /// Its component id.
    pub const fn component_id(self) -> ComponentId {
        match self {
            Self::OnboardComputer => ComponentId::ONBOARD_COMPUTER,
            Self::Battery => ComponentId::BATTERY,
        }
    }

    /// Its HEARTBEAT type.
    pub const fn mav_type(self) -> MavType {
        match self {
            Self::OnboardComputer => MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            Self::Battery => MavType::MAV_TYPE_BATTERY,
        }
    }

    /// Its identity on `system` (the vehicle's system id).
    pub const fn identity(self, system: SystemId) -> Identity {
        Identity::new(system, self.component_id())
    }
}

/// The 1 Hz HEARTBEAT of one of socpilot's components: its type,
/// MAV_AUTOPILOT_INVALID (not a flight controller), no mode flags,
/// MAV_STATE_ACTIVE, mavlink_version 3.
pub fn heartbeat(kind: ComponentKind) -> MavMessage {
    component_heartbeat(kind.mav_type())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::units::{Amps, Percent, Seconds, Volts};
    use mavlink::dialects::common::{MavAutopilot, MavModeFlag, MavState};
    use mavlink::{MavHeader, MavlinkReader, MavlinkVersion};

    const BATTERY: Identity = Identity::new(SystemId(1), ComponentId::BATTERY);

    /// Encodes `msg` as a MAVLink 2 frame and parses it back.
    fn round_trip(msg: &MavMessage) -> (MavHeader, MavMessage) {
        let mut bytes = Vec::new();
        mavlink::write_v2_msg(&mut bytes, BATTERY.header(), msg).unwrap();
        let mut reader = MavlinkReader::new(bytes.as_slice());
        reader
            .read_message::<MavMessage>(MavlinkVersion::V2)
            .unwrap()
    }

    fn zippy() -> Profile {
        Profile::builtin("zippy-5000-4s").unwrap()
    }

    /// A part-used pack in flight, with round numbers to check against.
    fn estimate() -> Estimate {
        Estimate {
            t: Seconds(100.0),
            status: SocStatus::Tracking,
            soc: Percent(62.4),
            soc_std: Percent(1.1),
            consumed_mah: 1234.4,
            energy_wh: 18.5,
            ocv: Volts(15.6),
            r_internal_ohm: 0.02,
            current_bias: Amps(0.345),
            volts: Volts(15.25),
            amps: Amps(12.345),
            time_remaining_s: Some(877.6),
            charge_state: ChargeState::Ok,
            faults: Faults::empty(),
        }
    }

    fn status(
        e: &Estimate,
        profile: &Profile,
        cells: Option<&[f64]>,
        data: DataHealth,
    ) -> BATTERY_STATUS_DATA {
        let msg = battery_status(&BatteryReport {
            id: 0,
            estimate: e,
            profile,
            cell_volts: cells,
            data,
            temperature: None,
        });
        let (header, back) = round_trip(&msg);
        assert_eq!(header.component_id, 180);
        assert_eq!(back, msg, "MAVLink 2 round trip");
        match back {
            MavMessage::BATTERY_STATUS(d) => d,
            other => panic!("{other:?}"),
        }
    }

    const NONE: [u16; 9] = [NO_CELL_MV; 9];

    #[test]
    fn battery_status_carries_a_measured_temperature_and_int16_max_when_unknown() {
        let p = zippy();
        let e = estimate();
        let with = |temperature, data| {
            let msg = battery_status(&BatteryReport {
                id: 0,
                estimate: &e,
                profile: &p,
                cell_volts: None,
                data,
                temperature,
            });
            let (_, back) = round_trip(&msg);
            match back {
                MavMessage::BATTERY_STATUS(d) => d.temperature,
                other => panic!("{other:?}"),
            }
        };
        // 31.46 °C is 3146 cdegC, -12.344 °C rounds to -1234.
        assert_eq!(with(Some(Celsius(31.46)), DataHealth::Fresh), 3146);
        assert_eq!(with(Some(Celsius(-12.344)), DataHealth::Fresh), -1234);
        // A thermistor's reading stands while the voltage is invalid.
        assert_eq!(with(Some(Celsius(31.46)), DataHealth::Invalid), 3146);
        assert_eq!(with(None, DataHealth::Fresh), i16::MAX);
        // Never a number that reads as unknown, never a wrapped one.
        assert_eq!(temperature_cdegc(Some(Celsius(400.0))), i16::MAX - 1);
        assert_eq!(temperature_cdegc(Some(Celsius(-400.0))), i16::MIN);
        assert_eq!(temperature_cdegc(Some(Celsius(f64::NAN))), i16::MAX);
    }

    #[test]
    fn battery_status_of_a_part_used_pack_fills_every_field() {
        let p = zippy();
        let d = status(&estimate(), &p, None, DataHealth::Fresh);
        assert_eq!(d.id, 0);
        assert_eq!(
            d.battery_function,
            MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL
        );
        assert_eq!(d.mavtype, MavBatteryType::MAV_BATTERY_TYPE_LIPO);
        assert_eq!(d.temperature, i16::MAX);
        assert_eq!(d.voltages[0], 15250);
        assert_eq!(d.voltages[1..], NONE);
        assert_eq!(d.voltages_ext, [0; 4]);
        // 12.345 A measured, 0.345 A of it sensor error.
        assert_eq!(d.current_battery, 1200);
        assert_eq!(d.current_consumed, 1234);
        assert_eq!(d.energy_consumed, 666); // 18.5 Wh × 36 hJ/Wh
        assert_eq!(d.battery_remaining, 62);
        assert_eq!(d.time_remaining, 878);
        assert_eq!(
            d.charge_state,
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK
        );
        assert_eq!(d.mode, MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN);
        assert_eq!(d.fault_bitmask, MavBatteryFault::empty());
    }

    #[test]
    fn battery_status_of_a_full_resting_pack() {
        let p = zippy();
        let e = Estimate {
            soc: Percent(100.0),
            consumed_mah: 0.0,
            energy_wh: 0.0,
            volts: Volts(16.8),
            amps: Amps(0.0),
            current_bias: Amps(0.0),
            time_remaining_s: None,
            ..estimate()
        };
        let d = status(&e, &p, None, DataHealth::Fresh);
        assert_eq!(d.voltages[0], 16800);
        assert_eq!(d.current_battery, 0);
        assert_eq!((d.current_consumed, d.energy_consumed), (0, 0));
        assert_eq!(d.battery_remaining, 100);
        assert_eq!(d.time_remaining, 0, "at rest: unknown");
        assert_eq!(
            d.charge_state,
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK
        );
    }

    #[test]
    fn charge_states_map_one_to_one() {
        use MavBatteryChargeState as S;
        let p = zippy();
        for (ours, theirs) in [
            (ChargeState::Ok, S::MAV_BATTERY_CHARGE_STATE_OK),
            (ChargeState::Low, S::MAV_BATTERY_CHARGE_STATE_LOW),
            (ChargeState::Critical, S::MAV_BATTERY_CHARGE_STATE_CRITICAL),
            (
                ChargeState::Emergency,
                S::MAV_BATTERY_CHARGE_STATE_EMERGENCY,
            ),
            (ChargeState::Unknown, S::MAV_BATTERY_CHARGE_STATE_UNDEFINED),
        ] {
            let e = Estimate {
                charge_state: ours,
                ..estimate()
            };
            let d = status(&e, &p, None, DataHealth::Fresh);
            assert_eq!(d.charge_state, theirs);
            assert_eq!(d.fault_bitmask, MavBatteryFault::empty());
        }
    }

    #[test]
    fn unknown_soc_sends_minus_one_remaining() {
        let p = zippy();
        let e = Estimate {
            status: SocStatus::Unknown,
            charge_state: ChargeState::Unknown,
            ..estimate()
        };
        let d = status(&e, &p, None, DataHealth::Fresh);
        assert_eq!(d.battery_remaining, -1);
        assert_eq!(
            d.charge_state,
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNDEFINED
        );
        // The measurement itself is good.
        assert_eq!(d.voltages[0], 15250);
        assert_eq!(d.current_battery, 1200);
        // Nothing measured yet at all.
        let d = status(&e, &p, None, DataHealth::NoSample);
        assert_eq!(d.voltages, [NO_CELL_MV; 10]);
        assert_eq!(d.current_battery, -1);
        assert_eq!(d.battery_remaining, -1);
        assert_eq!(d.time_remaining, 0);
        assert_eq!(
            d.charge_state,
            MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNDEFINED
        );
        assert_eq!(d.fault_bitmask, MavBatteryFault::empty());
    }

    #[test]
    fn battery_faults_make_it_unhealthy_with_the_bits() {
        use MavBatteryFault as F;
        let p = zippy();
        for (faults, bits) in [
            (Faults::DEEP_DISCHARGE, F::MAV_BATTERY_FAULT_DEEP_DISCHARGE),
            (Faults::SPIKES, F::MAV_BATTERY_FAULT_SPIKES),
            (Faults::OVER_CURRENT, F::MAV_BATTERY_FAULT_OVER_CURRENT),
            (
                Faults::SPIKES | Faults::OVER_CURRENT | Faults::DEEP_DISCHARGE,
                F::MAV_BATTERY_FAULT_SPIKES
                    | F::MAV_BATTERY_FAULT_OVER_CURRENT
                    | F::MAV_BATTERY_FAULT_DEEP_DISCHARGE,
            ),
        ] {
            let e = Estimate {
                faults,
                charge_state: ChargeState::Emergency,
                ..estimate()
            };
            let d = status(&e, &p, None, DataHealth::Fresh);
            assert_eq!(
                d.charge_state,
                MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNHEALTHY
            );
            assert_eq!(d.fault_bitmask, bits);
            assert_eq!(d.voltages[0], 15250, "the figures are still measured");
        }
    }

    #[test]
    fn invalid_or_stale_data_is_failed_and_unmeasured() {
        use MavBatteryChargeState as S;
        let p = zippy();
        let invalid = Estimate {
            faults: Faults::INVALID_SAMPLE,
            ..estimate()
        };
        let stale_with_spike = Estimate {
            faults: Faults::SPIKES,
            ..estimate()
        };
        for (e, data, bits) in [
            (invalid, DataHealth::Fresh, MavBatteryFault::empty()),
            (estimate(), DataHealth::Invalid, MavBatteryFault::empty()),
            (estimate(), DataHealth::Stale, MavBatteryFault::empty()),
            (
                stale_with_spike,
                DataHealth::Stale,
                MavBatteryFault::MAV_BATTERY_FAULT_SPIKES,
            ),
        ] {
            let d = status(&e, &p, None, data);
            assert_eq!(
                d.charge_state,
                S::MAV_BATTERY_CHARGE_STATE_FAILED,
                "{data:?}"
            );
            assert_eq!(d.fault_bitmask, bits);
            assert_eq!(d.voltages, [NO_CELL_MV; 10]);
            assert_eq!(d.current_battery, -1);
            assert_eq!(d.time_remaining, 0);
            // The last estimate still stands.
            assert_eq!(d.battery_remaining, 62);
            assert_eq!(d.current_consumed, 1234);
        }
    }

    #[test]
    fn high_voltage_packs_split_the_pack_voltage() {
        let mut p = zippy();
        // 16S full: 67.2 V, beyond one 16-bit field.
        p.spec.cells_series = 16;
        let e = Estimate {
            volts: Volts(67.2),
            ..estimate()
        };
        let d = status(&e, &p, None, DataHealth::Fresh);
        assert_eq!(d.voltages[0], 65534);
        assert_eq!(d.voltages[1], 1666); // 67 200 - 65 534
        assert_eq!(d.voltages[2..], [NO_CELL_MV; 8]);
        // 12S full is 50.4 V: one field.
        let (v, _) = voltage_fields(50.4, None, 12);
        assert_eq!((v[0], v[1]), (50400, NO_CELL_MV));
        // Exactly 65.534 V fits; a millivolt more spills over.
        assert_eq!(voltage_fields(65.534, None, 16).0[..2], [65534, NO_CELL_MV]);
        assert_eq!(voltage_fields(65.535, None, 16).0[..2], [65534, 1]);
        // Past two fields (a 36S pack at 151.2 V).
        assert_eq!(
            voltage_fields(151.2, None, 36).0[..4],
            [65534, 65534, 20132, NO_CELL_MV] // 151 200 - 2 × 65 534
        );
        // Nonsense never panics.
        assert_eq!(voltage_fields(f64::NAN, None, 4).0, [NO_CELL_MV; 10]);
        assert_eq!(voltage_fields(-3.0, None, 4).0[..2], [0, NO_CELL_MV]);
        assert_eq!(voltage_fields(1e12, None, 4).0, [65534; 10]);
    }

    #[test]
    fn per_cell_voltages_when_known() {
        let p = zippy();
        let cells = [4.150, 4.149, 4.1514, 3.9];
        let d = status(&estimate(), &p, Some(&cells), DataHealth::Fresh);
        assert_eq!(d.voltages[..4], [4150, 4149, 4151, 3900]);
        assert_eq!(d.voltages[4..], [NO_CELL_MV; 6]);
        assert_eq!(d.voltages_ext, [0; 4]);
        // 14S: cells 11-14 go to voltages_ext; a measured 0 is sent as 1.
        let mut p14 = zippy();
        p14.spec.cells_series = 14;
        let mut cells14 = [3.8; 14];
        cells14[12] = 0.0;
        cells14[3] = f64::NAN;
        let d = status(&estimate(), &p14, Some(&cells14), DataHealth::Fresh);
        assert_eq!(d.voltages[..3], [3800; 3]);
        assert_eq!(d.voltages[3], NO_CELL_MV, "unreadable cell");
        assert_eq!(d.voltages[4..], [3800; 6]);
        assert_eq!(d.voltages_ext, [3800, 3800, 1, 3800]);
        // A cell count that does not match the pack: the pack voltage.
        let d = status(&estimate(), &p, Some(&cells[..3]), DataHealth::Fresh);
        assert_eq!(d.voltages[0], 15250);
        assert_eq!(d.voltages[1..], NONE);
        let d = status(&estimate(), &p, Some(&[]), DataHealth::Fresh);
        assert_eq!(d.voltages[0], 15250);
    }

    #[test]
    fn numeric_edges_saturate_and_avoid_the_unknown_codes() {
        assert_eq!(current_centiamps(400.0), i16::MAX);
        assert_eq!(current_centiamps(-400.0), i16::MIN);
        assert_eq!(current_centiamps(-0.01), -2);
        assert_eq!(current_centiamps(f64::NAN), -1);
        assert_eq!(current_centiamps(0.004), 0);
        let p = zippy();
        let e = Estimate {
            consumed_mah: -0.4,
            energy_wh: f64::NAN,
            time_remaining_s: Some(0.2),
            soc: Percent(100.4),
            ..estimate()
        };
        let d = status(&e, &p, None, DataHealth::Fresh);
        assert_eq!(d.current_consumed, 0);
        assert_eq!(d.energy_consumed, -1);
        assert_eq!(d.time_remaining, 1);
        assert_eq!(d.battery_remaining, 100);
    }

    #[test]
    fn battery_info_from_the_profile() {
        let p = Profile::builtin("maxamps-11000-4s").unwrap();
        let msg = battery_info(0, &p, Some(92.4));
        assert_eq!(round_trip(&msg).1, msg);
        let MavMessage::BATTERY_INFO(d) = msg else {
            panic!()
        };
        assert_eq!(d.id, 0);
        assert_eq!(d.cells_in_series, 4);
        assert!((f64::from(d.design_capacity) - p.capacity_ah()).abs() < 1e-6);
        assert!((f64::from(d.full_charge_capacity) - 0.924 * p.capacity_ah()).abs() < 1e-5);
        assert_eq!(d.state_of_health, 92);
        assert_eq!(d.discharge_minimum_voltage, p.spec.cell_v_min as f32);
        assert_eq!(d.charging_maximum_voltage, p.spec.cell_v_max as f32);
        assert!((d.nominal_voltage - 14.8).abs() < 1e-5);
        assert_eq!(d.discharge_maximum_current, p.spec.max_current_a as f32);
        assert_eq!(d.cycle_count, u16::MAX);
        assert_eq!(d.mavtype, MavBatteryType::MAV_BATTERY_TYPE_LIPO);
        assert_eq!(
            d.battery_function,
            MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL
        );
        let name: &[u8; 50] = &d.name;
        assert_eq!(&name[..p.name().len()], p.name().as_bytes());
        assert_eq!(name[p.name().len()], 0);
        // Without a state of health: not provided.
        let MavMessage::BATTERY_INFO(d) = round_trip(&battery_info(1, &p, None)).1 else {
            panic!()
        };
        assert_eq!(d.id, 1);
        assert_eq!(d.state_of_health, UNKNOWN_STATE_OF_HEALTH);
        assert!(d.full_charge_capacity.is_nan());
        let MavMessage::BATTERY_INFO(d) = battery_info(0, &p, Some(f64::NAN)) else {
            panic!()
        };
        assert_eq!(d.state_of_health, UNKNOWN_STATE_OF_HEALTH);
    }

    #[test]
    fn named_values_fit_and_round_trip() {
        for which in NamedValue::ALL {
            assert!(which.name().len() <= 10, "{}", which.name());
            let msg = named_value(42, which, 1.25);
            let MavMessage::NAMED_VALUE_FLOAT(d) = round_trip(&msg).1 else {
                panic!()
            };
            let name: &[u8; 10] = &d.name;
            let len = name.iter().position(|&b| b == 0).unwrap_or(10);
            assert_eq!(&name[..len], which.name().as_bytes());
            assert_eq!((d.time_boot_ms, d.value), (42, 1.25));
        }
        let MavMessage::NAMED_VALUE_FLOAT(d) = kb_value(7, 1.073) else {
            panic!()
        };
        assert_eq!(&d.name[..8], b"SOCP_KB\0");
        assert!((d.value - 1.073).abs() < 1e-6);
    }

    /// What a receiver reassembles from the chunks, checking the chunk
    /// protocol as QGroundControl reads it: one id, chunk_seq counting
    /// from 0, every chunk but the last full (no NUL), the last with one.
    fn reassemble(msgs: &[MavMessage]) -> (MavSeverity, u16, String) {
        let mut fields = Vec::new();
        let mut ids = Vec::new();
        let mut sev = None;
        for (k, m) in msgs.iter().enumerate() {
            let MavMessage::STATUSTEXT(d) = round_trip(m).1 else {
                panic!()
            };
            assert_eq!(usize::from(d.chunk_seq), k);
            ids.push(d.id);
            sev = Some(d.severity);
            let text: [u8; 50] = *d.text;
            let has_nul = text.contains(&0);
            assert_eq!(
                has_nul,
                k == msgs.len() - 1 && (msgs.len() > 1 || text[49] == 0),
                "chunk {k} of {}: {:?}",
                msgs.len(),
                String::from_utf8_lossy(&text)
            );
            fields.push(text);
        }
        assert!(ids.windows(2).all(|w| w[0] == w[1]));
        let text = join_status_text(fields.iter().map(|f| &f[..]));
        (sev.unwrap(), ids[0], text)
    }

    /// The chunks' texts as a ground station that does not join them shows
    /// them: each up to its NUL, padding trimmed.
    fn shown_one_by_one(msgs: &[MavMessage]) -> Vec<String> {
        msgs.iter()
            .map(|m| {
                let MavMessage::STATUSTEXT(d) = m else {
                    panic!()
                };
                let t: &[u8; 50] = &d.text;
                let end = t.iter().position(|&b| b == 0).unwrap_or(50);
                String::from_utf8_lossy(&t[..end]).trim_end().to_string()
            })
            .collect()
    }

    #[test]
    fn statustext_chunks_long_texts() {
        let mut ids = StatusTextIds::default();
        let sev = MavSeverity::MAV_SEVERITY_WARNING;
        // Short: one message, id 0.
        let m = status_text(&mut ids, sev, "SOC low: 24 %");
        assert_eq!(m.len(), 1);
        assert_eq!(reassemble(&m), (sev, 0, "SOC low: 24 %".into()));
        // Exactly 50 bytes still fits one.
        let fifty = "x".repeat(50);
        let m = status_text(&mut ids, sev, &fifty);
        assert_eq!(m.len(), 1);
        assert_eq!(reassemble(&m).2, fifty);
        // 51 bytes of one word: two chunks under a non-zero id.
        let long = "y".repeat(51);
        let m = status_text(&mut ids, sev, &long);
        assert_eq!(m.len(), 2);
        let (_, id1, text) = reassemble(&m);
        assert_ne!(id1, 0);
        assert_eq!(text, long);
        // 100 bytes of one word: two full chunks and an empty one to end it.
        let hundred = "z".repeat(100);
        let m = status_text(&mut ids, sev, &hundred);
        assert_eq!(m.len(), 3);
        let (_, id2, text) = reassemble(&m);
        assert_ne!(id2, id1);
        assert_eq!(text, hundred);
        // Multi-byte characters across a chunk boundary survive the join.
        let utf8 = format!("{} ÄÖÜ SOC – kb ✓ {}", "a".repeat(48), "b".repeat(30));
        let m = status_text(&mut ids, sev, &utf8);
        assert_eq!(reassemble(&m).2, utf8);
        // A word of multi-byte characters longer than a chunk is cut at a
        // character boundary; the padding then reads as a space.
        let utf8 = format!("{}ÄÖÜ", "a".repeat(49));
        let m = status_text(&mut ids, sev, &utf8);
        assert_eq!(reassemble(&m).2, format!("{} ÄÖÜ", "a".repeat(49)));
        // A NUL would end the text early: sent as a space.
        let m = status_text(&mut ids, sev, "a\0b");
        assert_eq!(reassemble(&m).2, "a b");
        // Empty.
        let m = status_text(&mut ids, sev, "");
        assert_eq!(reassemble(&m).2, "");
        // Huge: cut to 256 chunks, still terminated.
        let huge = "é".repeat(10_000);
        let m = status_text(&mut ids, sev, &huge);
        assert_eq!(m.len(), STATUSTEXT_MAX_CHUNKS);
        let text = reassemble(&m).2;
        assert!(
            huge.starts_with(&text) && text.len() >= 12_700,
            "{}",
            text.len()
        );
    }

    /// Texts seen cut mid-word on a real ground station: every chunk now
    /// holds whole words, and the joined text is the original.
    #[test]
    fn statustext_splits_at_word_boundaries() {
        let mut ids = StatusTextIds::default();
        let sev = MavSeverity::MAV_SEVERITY_NOTICE;
        for text in [
            "thrust override started (feed-forward mode) on the vehicle",
            "thrust override stopped: vehicle disarmed while the override was on",
            "pack voltage at or above 23.5 V: the voltage input is at full scale; raise adc.voltage.divider_ratio",
            // A 50-byte text that ends a word exactly at a chunk's end, and
            // one word longer than a chunk between short ones.
            "a b c d e f g h i j k l m n o p q r s t u v w x y zz and more",
            "short then averyveryveryveryveryveryveryveryveryveryverylongword then short",
        ] {
            let m = status_text(&mut ids, sev, text);
            assert!(m.len() > 1, "{text}");
            assert_eq!(reassemble(&m).2, text);
            let shown = shown_one_by_one(&m);
            for part in &shown {
                for w in part.split(' ') {
                    // Only a word longer than a chunk may be cut.
                    assert!(
                        text.split(' ')
                            .any(|t| t == w || (t.len() > 50 && t.contains(w))),
                        "chunk {part:?} of {text:?} cuts the word {w:?}"
                    );
                }
            }
            let letters = |s: &str| s.replace(' ', "");
            assert_eq!(letters(&shown.concat()), letters(text));
        }
    }

    /// Any text survives the round trip, and every chunk but the last is
    /// full, whatever the text.
    #[test]
    fn statustext_chunking_round_trips_any_text() {
        use proptest::prelude::*;
        let mut runner = proptest::test_runner::TestRunner::default();
        runner
            .run(&"[a-z0-9:;.,()= ]{0,400}", |text| {
                let mut ids = StatusTextIds::default();
                let m = status_text(&mut ids, MavSeverity::MAV_SEVERITY_INFO, &text);
                let joined = reassemble(&m).2;
                // Runs of spaces in the input may be shown as one.
                let norm = |s: &str| {
                    s.split(' ')
                        .filter(|w| !w.is_empty())
                        .collect::<Vec<_>>()
                        .join(" ")
                };
                prop_assert_eq!(norm(&joined), norm(&text));
                Ok(())
            })
            .unwrap();
    }

    /// Two senders' sequences interleaved, a single-chunk text between
    /// them, and a sequence cut short by the next one: each comes out
    /// whole (or as far as it came), once.
    #[test]
    fn statustext_joiner_keeps_senders_apart() {
        let mut ids = StatusTextIds::default();
        let sev = MavSeverity::MAV_SEVERITY_INFO;
        let a = "the first long text from one sender, split in several chunks at words";
        let b = "another long text from a second sender, also split in several chunks";
        let (ma, mb) = (status_text(&mut ids, sev, a), status_text(&mut ids, sev, b));
        let data = |m: &MavMessage| match m {
            MavMessage::STATUSTEXT(d) => d.clone(),
            _ => panic!(),
        };
        let mut j = StatusTextJoiner::default();
        let mut out = Vec::new();
        for (x, y) in ma.iter().zip(&mb) {
            out.extend(j.push(1, 191, &data(x)));
            out.extend(j.push(1, 1, &data(y)));
        }
        for x in ma.iter().skip(mb.len()) {
            out.extend(j.push(1, 191, &data(x)));
        }
        for y in mb.iter().skip(ma.len()) {
            out.extend(j.push(1, 1, &data(y)));
        }
        out.sort();
        let mut want = vec![a.to_string(), b.to_string()];
        want.sort();
        assert_eq!(out, want);
        // A sequence whose last chunk is lost is ended by the next text.
        let cut = status_text(&mut ids, sev, a);
        assert!(j.push(1, 191, &data(&cut[0])).is_empty());
        let next = j.push(1, 191, &data(&status_text(&mut ids, sev, "short")[0]));
        assert_eq!(next.len(), 2);
        assert!(a.starts_with(next[0].trim_end()), "{next:?}");
        assert_eq!(next[1], "short");
    }

    #[test]
    fn statustext_ids_wrap_without_zero() {
        let mut ids = StatusTextIds { last: u16::MAX - 1 };
        assert_eq!(ids.next_id(), u16::MAX);
        assert_eq!(ids.next_id(), 1);
    }

    #[test]
    fn heartbeats_of_both_components() {
        for (kind, mavtype, component) in [
            (
                ComponentKind::OnboardComputer,
                MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                191,
            ),
            (ComponentKind::Battery, MavType::MAV_TYPE_BATTERY, 180),
        ] {
            assert_eq!(kind.component_id().get(), component);
            assert_eq!(kind.identity(SystemId(3)).component.get(), component);
            let MavMessage::HEARTBEAT(h) = round_trip(&heartbeat(kind)).1 else {
                panic!()
            };
            assert_eq!(h.mavtype, mavtype);
            assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
            assert_eq!(h.system_status, MavState::MAV_STATE_ACTIVE);
            assert_eq!(h.base_mode, MavModeFlag::empty());
            assert_eq!(h.custom_mode, 0);
            assert_eq!(h.mavlink_version, 3);
        }
    }
}
