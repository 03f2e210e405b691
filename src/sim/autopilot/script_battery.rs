//! The battery half of socpilot's ArduPilot script
//! (config/ardupilot/socpilot_battery.lua), as the fake ArduCopter runs it
//! with BATT_MONITOR = 29: socpilot's BATTERY_STATUS decoded as the
//! script's `to_state` does and handed to the scripting backend
//! ([`super::batt_monitor`]), with the script's hold and timeout.
//!
//! - The pack voltage from `voltages[]` (one pack voltage, a split one
//!   above 65.534 V, or cells with an unreadable one counted at the mean
//!   of the others; cells 11–14 from `voltages_ext`), current (−1:
//!   unknown), SOC as `capacity_remaining_pct` (−1: not provided), consumed
//!   mAh from SOC with SOCP_MAH_SRC = 0 (BATT_CAPACITY × (100 − SOC) / 100)
//!   or socpilot's count, Wh.
//! - Healthy while the voltage is measured and the charge state is not
//!   FAILED; a FAILED message without a voltage keeps the last one,
//!   unhealthy; one without a voltage that is not FAILED (socpilot's
//!   UNDEFINED: nothing measured since it started, as after a restart) is
//!   not handed over, so the last state is held. Before the first voltage
//!   nothing is handed over.
//! - Silence shorter than SOCP_TIMEOUT: the last state is handed over again
//!   once a second ([`HOLD_S`]), so ArduPilot's own 5 s scripting timeout
//!   never marks a socpilot restart unhealthy. Past SOCP_TIMEOUT: the last
//!   figures, unhealthy, current unknown, once a second, with a warning;
//!   "BATTERY_STATUS back" when messages return.
//!
//! The Lua is tested against a mock of ArduPilot's scripting API
//! (tests/ardupilot/); this model keeps the same constants.

use mavlink::dialects::common::{BATTERY_STATUS_DATA, MavBatteryChargeState};

use super::params::ScriptParams;

/// How often the script hands the last state over again while socpilot is
/// silent, s (the Lua's HOLD_MS).
pub const HOLD_S: f64 = 1.0;
/// How often it hands the timed-out state over, s.
const TIMED_OUT_EVERY_S: f64 = 1.0;

/// MAVLink's "no cell" and "pack voltage split over slots" markers, mV.
const NO_CELL_MV: u16 = u16::MAX;
const SPLIT_SLOT_MV: u16 = u16::MAX - 1;

/// What the script hands to `battery:handle_scripting` (the
/// BattMonitorScript_State fields it sets; NaN where it sets NaN).
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptState {
    pub healthy: bool,
    /// Pack voltage, V.
    pub voltage: f64,
    /// Cell voltages, mV (empty when only the pack voltage is sent).
    pub cells_mv: Vec<u16>,
    /// A, NaN when unknown.
    pub current_a: f64,
    /// None: not provided (the C++ default, 255).
    pub remaining_pct: Option<u8>,
    /// mAh, NaN when unknown.
    pub consumed_mah: f64,
    /// Wh, NaN when unknown.
    pub consumed_wh: f64,
}

/// The pack voltage (V; None if unknown) and the cells (mV), as the
/// script's `voltages_of`.
fn voltages_of(b: &BATTERY_STATUS_DATA) -> (Option<f64>, Vec<u16>) {
    let v = &b.voltages;
    if v[0] == NO_CELL_MV {
        return (None, Vec::new());
    }
    if v[0] == SPLIT_SLOT_MV {
        let mv: u32 = v
            .iter()
            .take_while(|&&x| x != NO_CELL_MV)
            .map(|&x| u32::from(x))
            .sum();
        return (Some(f64::from(mv) / 1000.0), Vec::new());
    }
    let mut cells: Vec<u16> = v.to_vec();
    let mut last = v
        .iter()
        .rposition(|&x| x != NO_CELL_MV)
        .map_or(0, |i| i + 1);
    if last == 10 {
        for &x in &b.voltages_ext {
            cells.push(if x == 0 { NO_CELL_MV } else { x });
        }
        if let Some(i) = b.voltages_ext.iter().rposition(|&x| x != 0) {
            last = 11 + i;
        }
    }
    if last == 1 {
        return (Some(f64::from(v[0]) / 1000.0), Vec::new());
    }
    cells.truncate(last);
    let known: Vec<f64> = cells
        .iter()
        .filter(|&&c| c != NO_CELL_MV)
        .map(|&c| f64::from(c))
        .collect();
    let sum: f64 = known.iter().sum();
    let unknown = (last - known.len()) as f64;
    (
        Some((sum + unknown * sum / known.len() as f64) / 1000.0),
        cells,
    )
}

/// The state for message `b` (the script's `to_state`); None while no
/// voltage has been known yet, and for a message without one that is not
/// FAILED.
pub fn to_state(
    b: &BATTERY_STATUS_DATA,
    last_voltage: Option<f64>,
    capacity_mah: f64,
    mah_from_soc: bool,
) -> Option<ScriptState> {
    let (volts, cells_mv) = voltages_of(b);
    let failed = b.charge_state == MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_FAILED;
    if volts.is_none() && !failed {
        return None;
    }
    let healthy = volts.is_some() && !failed;
    let voltage = volts.or(last_voltage)?;
    let remaining_pct = u8::try_from(b.battery_remaining).ok().filter(|&p| p <= 100);
    let consumed_mah = match remaining_pct {
        Some(pct) if mah_from_soc && capacity_mah > 0.0 => {
            capacity_mah * (100.0 - f64::from(pct)) / 100.0
        }
        _ if b.current_consumed >= 0 => f64::from(b.current_consumed),
        _ => f64::NAN,
    };
    Some(ScriptState {
        healthy,
        voltage,
        cells_mv,
        current_a: if b.current_battery == -1 {
            f64::NAN
        } else {
            f64::from(b.current_battery) / 100.0
        },
        remaining_pct,
        consumed_mah,
        consumed_wh: if b.energy_consumed >= 0 {
            f64::from(b.energy_consumed) / 36.0
        } else {
            f64::NAN
        },
    })
}

/// The script's battery state between updates.
#[derive(Debug, Clone, Default)]
pub(super) struct ScriptBattery {
    /// When the last accepted message arrived.
    last_rx: Option<f64>,
    /// What was last handed over, and when.
    last_state: Option<ScriptState>,
    last_publish: Option<f64>,
    timed_out_reported: bool,
    announced: bool,
}

impl ScriptBattery {
    /// socpilot's message `b` from `sysid`/`compid` at `now`: the state to
    /// hand over (None before the first voltage, or for one without a
    /// voltage that is not FAILED: [`tick`](Self::tick) holds), and the
    /// texts it sends.
    pub(super) fn on_message(
        &mut self,
        p: &ScriptParams,
        capacity_mah: f64,
        b: &BATTERY_STATUS_DATA,
        from: (u8, u8),
        now: f64,
        texts: &mut Vec<String>,
    ) -> Option<ScriptState> {
        self.last_rx = Some(now);
        let last_voltage = self.last_state.as_ref().map(|s| s.voltage);
        let s = to_state(b, last_voltage, capacity_mah, p.mah_src == 0)?;
        if !self.announced {
            texts.push(format!(
                "socpilot: battery {} from {}/{}",
                p.batt, from.0, from.1
            ));
            self.announced = true;
        }
        if self.timed_out_reported {
            texts.push("socpilot: BATTERY_STATUS back".to_string());
            self.timed_out_reported = false;
        }
        Some(self.publish(s, now))
    }

    /// An update without a new message at `now`: the hold within
    /// SOCP_TIMEOUT, the timed-out state after it.
    pub(super) fn tick(
        &mut self,
        p: &ScriptParams,
        now: f64,
        texts: &mut Vec<String>,
    ) -> Option<ScriptState> {
        let (Some(rx), Some(last)) = (self.last_rx, self.last_state.clone()) else {
            return None;
        };
        let timeout_s = p.timeout_ms / 1000.0;
        let since = self.last_publish.map_or(f64::INFINITY, |t| now - t);
        if now - rx > timeout_s {
            if !self.timed_out_reported {
                texts.push(format!(
                    "socpilot: battery {} unhealthy, silent {timeout_s:.1} s",
                    p.batt
                ));
                self.timed_out_reported = true;
                return Some(self.publish(Self::timed_out(last), now));
            }
            if since >= TIMED_OUT_EVERY_S - 1e-9 {
                return Some(self.publish(Self::timed_out(last), now));
            }
        } else if since >= HOLD_S - 1e-9 {
            return Some(self.publish(last, now));
        }
        None
    }

    /// The timed-out state: the last figures, unhealthy, current unknown.
    fn timed_out(last: ScriptState) -> ScriptState {
        ScriptState {
            healthy: false,
            current_a: f64::NAN,
            ..last
        }
    }

    fn publish(&mut self, s: ScriptState, now: f64) -> ScriptState {
        self.last_state = Some(s.clone());
        self.last_publish = Some(now);
        s
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use mavlink::dialects::common::{
        MavBatteryFault, MavBatteryFunction, MavBatteryMode, MavBatteryType,
    };

    /// socpilot's BATTERY_STATUS with `mv`, SOC `pct` and `ca` cA.
    pub(crate) fn status(mv: &[u16], pct: i8, ca: i16) -> BATTERY_STATUS_DATA {
        let mut voltages = [u16::MAX; 10];
        voltages[..mv.len()].copy_from_slice(mv);
        BATTERY_STATUS_DATA {
            current_consumed: 1900,
            energy_consumed: 1000,
            temperature: i16::MAX,
            voltages,
            current_battery: ca,
            id: 0,
            battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
            mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
            battery_remaining: pct,
            time_remaining: 0,
            charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
            voltages_ext: [0; 4],
            mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
            fault_bitmask: MavBatteryFault::empty(),
        }
    }

    #[test]
    fn decodes_as_the_scripts_to_state() {
        // Pack voltage, current, SOC and SOC-derived mAh.
        let s = to_state(&status(&[15_250], 62, 2050), None, 5000.0, true).unwrap();
        assert_eq!((s.voltage, s.current_a), (15.25, 20.5));
        assert_eq!(s.remaining_pct, Some(62));
        assert!((s.consumed_mah - 1900.0).abs() < 1e-9 && s.healthy);
        assert!(s.cells_mv.is_empty());
        // SOCP_MAH_SRC = 1: socpilot's count; −1 current and SOC: unknown.
        let s = to_state(&status(&[15_250], -1, -1), None, 5000.0, false).unwrap();
        assert_eq!((s.remaining_pct, s.consumed_mah), (None, 1900.0));
        assert!(s.current_a.is_nan());
        // Cells, one unreadable: counted at the mean of the others.
        let s = to_state(&status(&[3800, u16::MAX, 3800], 50, 0), None, 5000.0, true);
        let s = s.unwrap();
        assert!((s.voltage - 11.4).abs() < 1e-9, "{}", s.voltage);
        assert_eq!(s.cells_mv, vec![3800, u16::MAX, 3800]);
        // A split pack voltage adds up.
        let s = to_state(&status(&[65_534, 10_000], 50, 0), None, 5000.0, true).unwrap();
        assert!((s.voltage - 75.534).abs() < 1e-9);
        // FAILED without a voltage: nothing before the first, the last one
        // after, unhealthy; FAILED with one is unhealthy too.
        let mut stale = status(&[], 50, 0);
        stale.charge_state = MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_FAILED;
        assert!(to_state(&stale, None, 5000.0, true).is_none());
        let s = to_state(&stale, Some(15.0), 5000.0, true).unwrap();
        assert!(!s.healthy && s.voltage == 15.0);
        let mut failed = status(&[15_000], 50, 0);
        failed.charge_state = MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_FAILED;
        assert!(!to_state(&failed, None, 5000.0, true).unwrap().healthy);
        // Not FAILED and no voltage (nothing measured since socpilot
        // started): not handed over at all.
        let mut fresh_start = status(&[], 50, 0);
        fresh_start.charge_state = MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNDEFINED;
        assert!(to_state(&fresh_start, Some(15.0), 5000.0, true).is_none());
    }

    #[test]
    fn holds_within_socp_timeout_then_times_out_and_comes_back() {
        let p = ScriptParams::default();
        let mut b = ScriptBattery::default();
        let mut texts = Vec::new();
        assert!(b.tick(&p, 0.0, &mut texts).is_none(), "nothing yet");
        let first = b.on_message(
            &p,
            5000.0,
            &status(&[15_250], 62, 2050),
            (1, 180),
            0.0,
            &mut texts,
        );
        assert!(first.is_some());
        assert_eq!(texts, vec!["socpilot: battery 1 from 1/180".to_string()]);
        // Silent: the same state again once a second, healthy, until the
        // timeout.
        let mut held = 0;
        for i in 1..50 {
            if let Some(s) = b.tick(&p, f64::from(i) * 0.1, &mut texts) {
                assert!(s.healthy && s.current_a == 20.5);
                held += 1;
            }
        }
        assert_eq!(held, 4, "at 1, 2, 3 and 4 s");
        // Past it: unhealthy, current unknown, SOC kept, a warning once.
        let s = b.tick(&p, 5.1, &mut texts).expect("timed out");
        assert!(!s.healthy && s.current_a.is_nan() && s.remaining_pct == Some(62));
        assert!(b.tick(&p, 5.2, &mut texts).is_none());
        assert!(
            b.tick(&p, 6.1, &mut texts).is_some(),
            "again after a second"
        );
        assert_eq!(
            texts
                .iter()
                .filter(|t| t.contains("unhealthy, silent 5.0 s"))
                .count(),
            1
        );
        let back = b.on_message(
            &p,
            5000.0,
            &status(&[15_200], 61, 2000),
            (1, 180),
            7.0,
            &mut texts,
        );
        assert!(back.unwrap().healthy);
        assert!(texts.last().unwrap().contains("BATTERY_STATUS back"));
    }
}
