//! Real BATTERY_STATUS payloads for the ArduPilot bridge's tests
//! (tests/ardupilot/run.sh), from two sources:
//!
//! - socpilot's own builder (`link::telemetry::battery_status`) and the
//!   mavlink crate's MAVLink 2 serialisation, trailing-zero truncation
//!   included, for states a bench run does not reach (cells, 14S, a split
//!   pack voltage, stale data, faults);
//! - frames the running service (`daemon::service::run_in`, simulated
//!   sensor, clock at 20x) sent to a UDP socket on loopback, captured
//!   byte for byte and decoded by the mavlink crate.
//!
//! Prints a Lua chunk returning one table per case: the wire header
//! values, the payload as hex exactly as it went on the wire, and every
//! field (as socpilot set it, or as the mavlink crate decoded the captured
//! frame), so the Lua side can check its decoder field by field and its
//! BattMonitorScript_State against them.
//!
//! Usage: cargo run --example battery_status_payloads > cases.lua

use std::fmt::Write as _;
use std::net::UdpSocket;
use std::time::{Duration, Instant};

use mavlink::dialects::common::{BATTERY_STATUS_DATA, MavMessage};
use socpilot::battery::estimator::{
    ChargeState, Estimate, Estimator, EstimatorConfig, Faults, SocStatus,
};
use socpilot::battery::model::{Mismatch, PackModel, PackState};
use socpilot::battery::profile::Profile;
use socpilot::config::Config;
use socpilot::config::SensorSource;
use socpilot::daemon::service::{Runtime, run_in};
use socpilot::hw::clock::MonotonicClock;
use socpilot::link::ids::{ComponentId, Identity, SystemId};
use socpilot::link::messages;
use socpilot::link::telemetry::{BatteryReport, DataHealth, battery_status};
use socpilot::sample::Sample;
use socpilot::units::{Amps, Percent, Seconds, Volts};

/// The vehicle's system id in every case.
const SYSTEM_ID: u8 = 1;

/// A part-used pack in flight with round numbers (the Lua test's
/// expectations are worked out from these).
fn flight() -> Estimate {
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

/// The real estimator on the simulated pack: 5 s rested at 80 % (SOC from
/// the OCV table), then 60 s at 20 A, sampled at 50 Hz.
fn estimator_run(profile: &Profile) -> Estimate {
    let model = PackModel::new(profile, Mismatch::NONE);
    let mut pack = PackState::rested(0.8);
    let mut est = Estimator::new(profile, &EstimatorConfig::default());
    let dt = 0.02;
    let mut last = *est.estimate();
    for k in 0..(65.0 / dt) as usize {
        let t = k as f64 * dt;
        let amps = if t < 5.0 { 0.0 } else { 20.0 };
        pack.step(&model, amps, dt);
        let volts = pack.terminal_voltage(&model, amps);
        last = *est.update(&Sample::new(Seconds(t), Volts(volts), Amps(amps)));
    }
    last
}

struct Case<'a> {
    name: &'a str,
    estimate: Estimate,
    profile: Profile,
    cells: Option<Vec<f64>>,
    data: DataHealth,
}

fn main() {
    let zippy = Profile::builtin("zippy-5000-4s").expect("built-in profile");
    let mut zippy14 = zippy.clone();
    zippy14.spec.cells_series = 14;
    let mut zippy16 = zippy.clone();
    zippy16.spec.cells_series = 16;

    let mut cells14 = vec![3.8; 14];
    cells14[12] = 0.0; // a measured 0 V: sent as 1 mV in voltages_ext
    let cases = vec![
        // Pack voltage only (no balance lead), the daemon's usual message.
        Case {
            name: "flight",
            estimate: flight(),
            profile: zippy.clone(),
            cells: None,
            data: DataHealth::Fresh,
        },
        // A balance lead: one voltage per cell.
        Case {
            name: "cells",
            estimate: flight(),
            profile: zippy.clone(),
            cells: Some(vec![4.150, 4.149, 4.151, 3.800]),
            data: DataHealth::Fresh,
        },
        // An unreadable cell between readable ones.
        Case {
            name: "cell_unreadable",
            estimate: flight(),
            profile: zippy.clone(),
            cells: Some(vec![4.0, f64::NAN, 4.2, 4.1]),
            data: DataHealth::Fresh,
        },
        // 14S: cells 11-14 in voltages_ext.
        Case {
            name: "cells14",
            estimate: Estimate {
                volts: Volts(53.2),
                ..flight()
            },
            profile: zippy14,
            cells: Some(cells14),
            data: DataHealth::Fresh,
        },
        // Above 65.534 V: the pack voltage split over voltages[0] and [1].
        Case {
            name: "split",
            estimate: Estimate {
                volts: Volts(70.0),
                ..flight()
            },
            profile: zippy16,
            cells: None,
            data: DataHealth::Fresh,
        },
        // Nothing measured yet: every field unknown.
        Case {
            name: "no_sample",
            estimate: Estimate {
                status: SocStatus::Unknown,
                soc: Percent(0.0),
                consumed_mah: 0.0,
                energy_wh: 0.0,
                volts: Volts(f64::NAN),
                amps: Amps(f64::NAN),
                current_bias: Amps(0.0),
                time_remaining_s: None,
                charge_state: ChargeState::Unknown,
                ..flight()
            },
            profile: zippy.clone(),
            cells: None,
            data: DataHealth::NoSample,
        },
        // The sampler went stale after a deep-discharge fault: FAILED, the
        // measurements unknown, SOC and consumption kept.
        Case {
            name: "stale",
            estimate: Estimate {
                faults: Faults::DEEP_DISCHARGE,
                ..flight()
            },
            profile: zippy.clone(),
            cells: None,
            data: DataHealth::Stale,
        },
        // Battery faults on a fresh sample: UNHEALTHY with the fault bits.
        Case {
            name: "faults",
            estimate: Estimate {
                faults: Faults::OVER_CURRENT | Faults::SPIKES,
                charge_state: ChargeState::Critical,
                soc: Percent(14.6),
                ..flight()
            },
            profile: zippy.clone(),
            cells: None,
            data: DataHealth::Fresh,
        },
        // A builder edge case the estimator does not produce (its charge
        // state is known whenever its SOC is): SOC 0 %, charge state and
        // time remaining unknown, so MAVLink 2 truncation eats into the
        // base fields (battery_remaining = 0 is not on the wire).
        Case {
            name: "truncated_base",
            estimate: Estimate {
                soc: Percent(0.3),
                time_remaining_s: None,
                charge_state: ChargeState::Unknown,
                ..flight()
            },
            profile: zippy.clone(),
            cells: None,
            data: DataHealth::Fresh,
        },
        Case {
            name: "estimator",
            estimate: estimator_run(&zippy),
            profile: zippy.clone(),
            cells: None,
            data: DataHealth::Fresh,
        },
    ];

    let mut out = String::from(
        "-- Generated by `cargo run --example battery_status_payloads`: socpilot's\n\
         -- BATTERY_STATUS for each case, as MAVLink 2 put it on the wire.\n\
         return {\n",
    );
    for (seq, case) in cases.iter().enumerate() {
        let msg = battery_status(&BatteryReport {
            id: 0,
            estimate: &case.estimate,
            profile: &case.profile,
            cell_volts: case.cells.as_deref(),
            data: case.data,
            temperature: None,
        });
        let mut header = Identity::new(SystemId(SYSTEM_ID), ComponentId::BATTERY).header();
        header.sequence = seq as u8;
        let mut frame = Vec::new();
        mavlink::write_v2_msg(&mut frame, header, &msg).expect("serialise");
        write_case(&mut out, case.name, &frame, &msg);
    }
    // The hover feed-forward socpilot sends the script (feed-forward mode),
    // from its onboard-computer component.
    for (name, value) in [("hover", 0.45f32), ("hover_release", 0.0)] {
        let msg = messages::hover_bridge(123_456, value).expect("a valid hover value");
        let header = Identity::new(SystemId(SYSTEM_ID), ComponentId::ONBOARD_COMPUTER).header();
        let mut frame = Vec::new();
        mavlink::write_v2_msg(&mut frame, header, &msg).expect("serialise");
        write_case(&mut out, name, &frame, &msg);
    }
    for (name, frame) in daemon_frames() {
        // The oracle for these: the mavlink crate's decoding of the bytes.
        let mut reader = mavlink::MavlinkReader::new(&frame[..]);
        let (_, msg) = reader
            .read_any_message::<MavMessage>()
            .expect("a captured frame decodes");
        write_case(&mut out, name, &frame, &msg);
    }
    out.push_str("}\n");
    print!("{out}");
}

/// One case: header values, payload and fields of the MAVLink 2 `frame`.
fn write_case(out: &mut String, name: &str, frame: &[u8], msg: &MavMessage) {
    let fields = match msg {
        MavMessage::BATTERY_STATUS(d) => fields(d),
        MavMessage::NAMED_VALUE_FLOAT(v) => format!(
            "{{ name = {:?}, value = {:?} }}",
            messages::named_float_name(v).expect("an ASCII name"),
            f64::from(v.value)
        ),
        _ => panic!("{name}: not a BATTERY_STATUS or NAMED_VALUE_FLOAT"),
    };
    // MAVLink 2 frame: STX, len, incompat, compat, seq, sysid, compid,
    // msgid (3 bytes), payload, checksum (2 bytes).
    assert_eq!(frame[0], 0xFD, "{name}: MAVLink 2 frame");
    let len = usize::from(frame[1]);
    let payload = &frame[10..10 + len];
    let checksum = u16::from_le_bytes([frame[10 + len], frame[11 + len]]);
    let msgid = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
    writeln!(
        out,
        "  {{ name = {name:?}, sysid = {}, compid = {}, seq = {}, msgid = {msgid}, \
         incompat = {}, compat = {}, len = {len}, checksum = {checksum},\n    payload = \"{}\",\n    fields = {} }},",
        frame[5],
        frame[6],
        frame[4],
        frame[2],
        frame[3],
        hex(payload),
        fields,
    )
    .expect("write to a String");
}

/// The service on its simulated sensor (a full pack resting for 10 s, then
/// a hover load), clock at 20x, sending to a socket of ours: its
/// BATTERY_STATUS frames from the battery component, as received. Picks
/// the first, the first with a SOC, the first under load and the last with a voltage.
fn daemon_frames() -> Vec<(&'static str, Vec<u8>)> {
    const SPEEDUP: f64 = 20.0;
    let gcs = UdpSocket::bind("127.0.0.1:0").expect("bind loopback");
    gcs.set_read_timeout(Some(Duration::from_millis(50)))
        .expect("timeout");
    let mut s = Config::defaults();
    s.config.sensor.source = SensorSource::Sim;
    s.config.mavlink.endpoints = vec![format!("udpout:{}", gcs.local_addr().expect("addr"))];
    s.config.mavlink.system_id = SYSTEM_ID;
    s.config.sampling.rate_hz = 50.0;
    // Staleness limits are service time: at 20x, the defaults would be
    // 10 ms of wall time, less than a busy machine's scheduling delays.
    s.config.sampling.stale_after_ms = 4000;
    s.config.safety.stale_after_ms = 4000;
    let runtime = Runtime {
        clock: Some(MonotonicClock::scaled(Instant::now(), SPEEDUP)),
        // The simulator's bench-top pack, as `socpilot run` hands it.
        samples: Some(socpilot::sim::bench_top::sampling()),
        ephemeral: true,
        ..Runtime::default()
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .expect("tokio runtime");
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let service = rt.spawn(run_in(s, runtime, async move {
        let _ = stopped.await;
    }));

    // Until 20 fresh frames under load (10 s of service time at 2 Hz) have
    // come, however slowly a busy machine runs the service; at most 20 s.
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut frames: Vec<Vec<u8>> = Vec::new();
    let mut decoded: Vec<BATTERY_STATUS_DATA> = Vec::new();
    let mut buf = [0u8; 2048];
    let loaded = |d: &BATTERY_STATUS_DATA| d.current_battery > 500 && d.voltages[0] != u16::MAX;
    while Instant::now() < deadline && decoded.iter().filter(|d| loaded(d)).count() < 20 {
        let Ok(n) = gcs.recv(&mut buf) else { continue };
        let mut rest = &buf[..n];
        // Every MAVLink 2 frame in the datagram, signed or not.
        while rest.len() >= 12 && rest[0] == 0xFD {
            let len = 12 + usize::from(rest[1]) + if rest[2] & 1 != 0 { 13 } else { 0 };
            let frame = &rest[..len.min(rest.len())];
            let msgid = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
            if msgid == 147 && frame[6] == ComponentId::BATTERY.0 {
                let mut reader = mavlink::MavlinkReader::new(frame);
                match reader.read_any_message::<MavMessage>() {
                    Ok((_, MavMessage::BATTERY_STATUS(d))) => decoded.push(d),
                    other => panic!("captured frame does not decode: {other:?}"),
                }
                frames.push(frame.to_vec());
            }
            rest = &rest[frame.len()..];
        }
    }
    let _ = stop.send(());
    rt.block_on(service)
        .expect("service task")
        .expect("service runs");
    assert!(!frames.is_empty(), "no BATTERY_STATUS from the service");

    let first = |what: &str, pred: &dyn Fn(&BATTERY_STATUS_DATA) -> bool| {
        decoded.iter().position(pred).unwrap_or_else(|| {
            panic!(
                "no captured BATTERY_STATUS {what} in {} frames",
                frames.len()
            )
        })
    };
    let picks = [
        ("daemon_first", 0),
        (
            "daemon_soc",
            first("with a SOC", &|d| d.battery_remaining >= 0),
        ),
        (
            "daemon_load",
            first("under load", &|d| d.current_battery > 500),
        ),
        (
            "daemon_last",
            decoded
                .iter()
                .rposition(|d| d.voltages[0] != u16::MAX)
                .expect("a frame with a voltage"),
        ),
    ];
    picks
        .into_iter()
        .map(|(name, i)| (name, frames[i].clone()))
        .collect()
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().fold(String::new(), |mut s, b| {
        write!(s, "{b:02x}").expect("write to a String");
        s
    })
}

fn lua_list<T: std::fmt::Display>(xs: &[T]) -> String {
    let items: Vec<String> = xs.iter().map(ToString::to_string).collect();
    format!("{{ {} }}", items.join(", "))
}

/// Every field of the message as socpilot set it, as a Lua table.
fn fields(d: &BATTERY_STATUS_DATA) -> String {
    format!(
        "{{ current_consumed = {}, energy_consumed = {}, temperature = {}, \
         voltages = {}, current_battery = {}, id = {}, battery_function = {}, \
         type = {}, battery_remaining = {}, time_remaining = {}, charge_state = {}, \
         voltages_ext = {}, mode = {}, fault_bitmask = {} }}",
        d.current_consumed,
        d.energy_consumed,
        d.temperature,
        lua_list(&d.voltages),
        d.current_battery,
        d.id,
        d.battery_function as u8,
        d.mavtype as u8,
        d.battery_remaining,
        d.time_remaining,
        d.charge_state as u8,
        lua_list(&d.voltages_ext),
        d.mode as u8,
        d.fault_bitmask.bits(),
    )
}
