//! The monitor's outputs, as pure functions of rows and updates: the live
//! table for a terminal, one text line per update otherwise, one JSON
//! object per update (`--json`) and one CSV record per update (`--csv`).
//!
//! Unknown values: `-` in text, `null` in JSON, `NaN` in CSV (the number
//! columns stay numbers for every reader, as in the simulator's traces,
//! and a plot shows a gap).

use serde_json::{Value, json};

use super::table::{
    Row, Update, charge_state_name, fault_names, function_name, mode_name, type_name,
};

/// ANSI: cursor home, then clear the screen, so the table redraws in place.
pub const CLEAR_SCREEN: &str = "\x1b[H\x1b[2J";

/// The CSV columns, in order. `time_s` is seconds since the monitor
/// started; `soc_pct`, `voltage_v`, `current_a` and `kb` are what a plot
/// wants; `faults` is the fault names joined by `|`; `age_s` is the age of
/// the battery's latest BATTERY_STATUS; `stale` is `true` or `false`.
pub const CSV_HEADER: [&str; 17] = [
    "time_s",
    "event",
    "system",
    "component",
    "battery",
    "soc_pct",
    "voltage_v",
    "current_a",
    "consumed_mah",
    "energy_wh",
    "temperature_c",
    "time_remaining_s",
    "charge_state",
    "faults",
    "kb",
    "age_s",
    "stale",
];

fn or_nan<T>(x: Option<T>, f: impl FnOnce(T) -> String) -> String {
    x.map_or_else(|| "NaN".to_string(), f)
}

/// One CSV record for `u`, in [`CSV_HEADER`]'s order.
pub fn csv_record(u: &Update) -> Vec<String> {
    let r = &u.row;
    let m = &r.reading;
    vec![
        format!("{:.3}", r.time_s),
        u.event.name().to_string(),
        r.key.system.get().to_string(),
        r.key.component.get().to_string(),
        r.key.battery.get().to_string(),
        or_nan(m.soc_pct, |p| p.to_string()),
        or_nan(m.voltage_v, |v| format!("{v:.3}")),
        or_nan(m.current_a, |a| format!("{a:.2}")),
        or_nan(m.consumed_mah, |c| c.to_string()),
        or_nan(m.energy_wh(), |e| format!("{e:.3}")),
        or_nan(m.temperature_c, |t| format!("{t:.2}")),
        or_nan(m.time_remaining_s, |t| t.to_string()),
        charge_state_name(m.charge_state).to_string(),
        fault_names(m.faults).join("|"),
        or_nan(r.kb, |k| k.to_string()),
        format!("{:.3}", r.age_s),
        r.stale.to_string(),
    ]
}

/// One JSON object for `u`: every decoded field, `null` where unknown.
pub fn json(u: &Update) -> Value {
    let r = &u.row;
    let m = &r.reading;
    json!({
        "time_s": r.time_s,
        "event": u.event.name(),
        "system": r.key.system.get(),
        "component": r.key.component.get(),
        "battery": r.key.battery.get(),
        "soc_pct": m.soc_pct,
        "voltage_v": m.voltage_v,
        "cell_voltages_v": m.cell_voltages_v,
        "current_a": m.current_a,
        "consumed_mah": m.consumed_mah,
        "energy_wh": m.energy_wh(),
        "temperature_c": m.temperature_c,
        "time_remaining_s": m.time_remaining_s,
        "charge_state": charge_state_name(m.charge_state),
        "faults": fault_names(m.faults),
        "fault_bitmask": m.faults.bits(),
        "function": function_name(m.function),
        "type": type_name(m.kind),
        "mode": mode_name(m.mode),
        "kb": r.kb,
        "kb_age_s": r.kb_age_s,
        "age_s": r.age_s,
        "stale": r.stale,
        "messages": r.messages,
    })
}

fn dash<T>(x: Option<T>, f: impl FnOnce(T) -> String) -> String {
    x.map_or_else(|| "-".to_string(), f)
}

fn faults_text(r: &Row) -> String {
    let names = fault_names(r.reading.faults);
    if names.is_empty() {
        "-".to_string()
    } else {
        names.join(",")
    }
}

/// One line of text for `u` (the output when stdout is not a terminal).
pub fn line(u: &Update) -> String {
    let r = &u.row;
    let m = &r.reading;
    format!(
        "{:9.3} s  {:<11} {:<6} SOC {:>5}  {:>9}  {:>9}  {:>10}  left {:>7}  {:<9}  faults {}  kb {}  age {:.1} s{}",
        r.time_s,
        r.key.to_string(),
        u.event.name(),
        dash(m.soc_pct, |p| format!("{p} %")),
        dash(m.voltage_v, |v| format!("{v:.3} V")),
        dash(m.current_a, |a| format!("{a:.2} A")),
        dash(m.consumed_mah, |c| format!("{c} mAh")),
        dash(m.time_remaining_s, |t| format!("{t} s")),
        charge_state_name(m.charge_state),
        faults_text(r),
        dash(r.kb, |k| format!("{k:.4}")),
        r.age_s,
        if r.stale { "  STALE" } else { "" },
    )
}

/// `SECONDS` as `m:ss` (or `h:mm:ss`), for time remaining.
fn clock(s: i32) -> String {
    let s = s.max(0);
    if s >= 3600 {
        format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
    } else {
        format!("{}:{:02}", s / 60, s % 60)
    }
}

/// The live table: the screen cleared, a title, a header and one line per
/// battery (stale ones marked), ready to write to a terminal as it is.
pub fn screen(title: &str, rows: &[Row]) -> String {
    let mut s = String::with_capacity(128 * (rows.len() + 3));
    s.push_str(CLEAR_SCREEN);
    s.push_str(title);
    s.push('\n');
    if rows.is_empty() {
        s.push_str("waiting for BATTERY_STATUS...\n");
        return s;
    }
    s.push_str(&format!(
        "{:>4} {:>4} {:>4} {:>5} {:>8} {:>8} {:>8} {:>8} {:<9} {:>7} {:>6}  {}\n",
        "SYS",
        "COMP",
        "BATT",
        "SOC%",
        "VOLT",
        "AMPS",
        "mAh",
        "LEFT",
        "STATE",
        "KB",
        "AGE",
        "FAULTS"
    ));
    for r in rows {
        let m = &r.reading;
        s.push_str(&format!(
            "{:>4} {:>4} {:>4} {:>5} {:>8} {:>8} {:>8} {:>8} {:<9} {:>7} {:>6}  {}{}\n",
            r.key.system.get(),
            r.key.component.get(),
            r.key.battery.get(),
            dash(m.soc_pct, |p| p.to_string()),
            dash(m.voltage_v, |v| format!("{v:.3}")),
            dash(m.current_a, |a| format!("{a:.2}")),
            dash(m.consumed_mah, |c| c.to_string()),
            dash(m.time_remaining_s, clock),
            charge_state_name(m.charge_state),
            dash(r.kb, |k| format!("{k:.4}")),
            format!("{:.1}s", r.age_s),
            faults_text(r),
            if r.stale { "  STALE" } else { "" },
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::ids::{ComponentId, SystemId};
    use crate::monitor::table::{BatteryId, BatteryKey, Event, Reading};
    use mavlink::dialects::common::{
        MavBatteryChargeState, MavBatteryFault, MavBatteryFunction, MavBatteryMode, MavBatteryType,
    };

    fn row(kb: Option<f64>, stale: bool) -> Row {
        Row {
            key: BatteryKey {
                system: SystemId(12),
                component: ComponentId::BATTERY,
                battery: BatteryId(1),
            },
            time_s: 3.25,
            reading: Reading {
                soc_pct: Some(42),
                voltage_v: Some(15.2),
                cell_voltages_v: None,
                current_a: Some(12.34),
                consumed_mah: Some(2500),
                energy_consumed_hj: Some(3600),
                temperature_c: None,
                time_remaining_s: Some(3725),
                charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNHEALTHY,
                faults: MavBatteryFault::MAV_BATTERY_FAULT_SPIKES
                    | MavBatteryFault::MAV_BATTERY_FAULT_DEEP_DISCHARGE,
                function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                kind: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
            },
            kb,
            kb_age_s: kb.map(|_| 0.5),
            age_s: 0.0,
            stale,
            messages: 3,
        }
    }

    #[test]
    fn csv_record_matches_the_header_field_by_field() {
        let u = Update {
            event: Event::Status,
            row: row(Some(1.25), false),
        };
        let rec = csv_record(&u);
        assert_eq!(rec.len(), CSV_HEADER.len());
        let field = |name: &str| {
            let i = CSV_HEADER.iter().position(|h| *h == name).unwrap();
            rec[i].as_str()
        };
        assert_eq!(field("time_s"), "3.250");
        assert_eq!(field("event"), "status");
        assert_eq!(
            (field("system"), field("component"), field("battery")),
            ("12", "180", "1")
        );
        assert_eq!(field("soc_pct"), "42");
        assert_eq!(field("voltage_v"), "15.200");
        assert_eq!(field("current_a"), "12.34");
        assert_eq!(field("consumed_mah"), "2500");
        assert_eq!(field("energy_wh"), "100.000");
        assert_eq!(field("temperature_c"), "NaN");
        assert_eq!(field("time_remaining_s"), "3725");
        assert_eq!(field("charge_state"), "unhealthy");
        assert_eq!(field("faults"), "deep_discharge|spikes");
        assert_eq!(field("kb"), "1.25");
        assert_eq!(field("stale"), "false");
        let rec = csv_record(&Update {
            event: Event::Stale,
            row: row(None, true),
        });
        assert_eq!(rec[1], "stale");
        assert_eq!(rec[14], "NaN");
        assert_eq!(rec[16], "true");
    }

    #[test]
    fn json_has_every_field_with_null_for_unknown() {
        let v = json(&Update {
            event: Event::Kb,
            row: row(Some(1.25), false),
        });
        assert_eq!(v["event"], "kb");
        assert_eq!(v["system"], 12);
        assert_eq!(v["soc_pct"], 42);
        assert_eq!(v["voltage_v"], 15.2);
        assert_eq!(v["cell_voltages_v"], Value::Null);
        assert_eq!(v["temperature_c"], Value::Null);
        assert_eq!(v["energy_wh"], 100.0);
        assert_eq!(v["faults"], json!(["deep_discharge", "spikes"]));
        assert_eq!(v["fault_bitmask"], 3);
        assert_eq!(v["function"], "all");
        assert_eq!(v["type"], "lipo");
        assert_eq!(v["mode"], "unknown");
        assert_eq!(v["kb"], 1.25);
        assert_eq!(v["kb_age_s"], 0.5);
        assert_eq!(v["stale"], false);
        assert_eq!(v["messages"], 3);
        assert_eq!(v.as_object().unwrap().len(), 24);
    }

    #[test]
    fn line_and_screen_show_the_figures_and_the_stale_flag() {
        let l = line(&Update {
            event: Event::Stale,
            row: row(None, true),
        });
        for part in [
            "12/180/1",
            "stale",
            "42 %",
            "15.200 V",
            "12.34 A",
            "2500 mAh",
            "3725 s",
            "unhealthy",
            "deep_discharge,spikes",
            "kb -",
            "STALE",
        ] {
            assert!(l.contains(part), "{part:?} not in {l:?}");
        }
        let s = screen("monitor", &[row(Some(1.0123), false), row(None, true)]);
        assert!(s.starts_with(CLEAR_SCREEN));
        let lines: Vec<&str> = s.lines().collect();
        assert_eq!(lines.len(), 4, "{s}");
        assert!(lines[2].contains("1:02:05") && lines[2].contains("1.0123"));
        assert!(!lines[2].contains("STALE") && lines[3].ends_with("STALE"));
        assert!(screen("monitor", &[]).contains("waiting for BATTERY_STATUS"));
    }
}
