//! A message flood on the autopilot's link (issue 7, link faults): 10 000
//! frames a second of other systems' traffic — every system id 2–255 with
//! every component id, armed autopilot heartbeats, ATTITUDE and position
//! with boot times all over the place, parameter values, commands to the
//! daemon — plus the vehicle's own other components, for several seconds,
//! into the daemon's endpoint from the autopilot's address. The override
//! must keep its rate with no release (no staleness gate trips, no
//! heartbeat lost in the crowd), and the process's memory must stay
//! bounded. In `tests/alone/`, where nothing else runs beside it,
//! so VmRSS is this daemon's alone.

use std::time::{Duration, Instant};

use mavlink::dialects::common::{
    ATTITUDE_DATA, COMMAND_LONG_DATA, GLOBAL_POSITION_INT_DATA, MavCmd, MavMessage, MavParamType,
    PARAM_VALUE_DATA,
};
use socpilot::control::ThrustMode;

use crate::support::fault_rig::{self, Wire, copter_heartbeat, from};
use crate::support::{self, Autopilot, copter, overriding, releasing, says};

const RATE_PER_S: u64 = 10_000;
const FLOOD_S: u64 = 6;
const TIMEOUT_MS: u64 = 1500;

/// The `i`th frame of the flood and who sends it.
fn flood_frame(i: u64) -> (mavlink::MavHeader, MavMessage) {
    let seq = (i % 256) as u8;
    // System ids 2..=255 by component ids 1..=255: all 64 770 pairs.
    let sys = 2 + (i % 254) as u8;
    let comp = 1 + ((i / 254) % 255) as u8;
    let boot_ms = (i.wrapping_mul(2_654_435_761) % 4_000_000_000) as u32;
    match i % 10 {
        0..=2 => (from(sys, comp, seq), copter_heartbeat(true)),
        3..=4 => (
            from(sys, comp, seq),
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: boot_ms,
                ..Default::default()
            }),
        ),
        5 => (
            from(sys, comp, seq),
            MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                time_boot_ms: boot_ms,
                relative_alt: 1_000_000,
                ..Default::default()
            }),
        ),
        6 => (
            from(sys, comp, seq),
            MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                target_system: 1,
                target_component: 191,
                command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                param1: 147.0,
                ..Default::default()
            }),
        ),
        7 => (
            from(sys, comp, seq),
            MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: 16.8,
                param_count: 1,
                param_index: 0,
                param_id: "MOT_BAT_VOLT_MAX".into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }),
        ),
        // The vehicle's own other components (a camera, a gimbal), with
        // their own boot times, which must not look like its autopilot
        // rebooting.
        8 => (
            from(1, 100 + (i % 50) as u8, seq),
            MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: boot_ms,
                ..Default::default()
            }),
        ),
        _ => (from(1, 154, seq), copter_heartbeat(false)),
    }
}

/// This process's resident set size, kB (VmRSS in /proc/self/status).
fn vm_rss_kb() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS in /proc/self/status")
}

/// Kernel drops on the UDP socket bound to `port` (/proc/net/udp).
fn udp_drops(port: u16) -> Option<u64> {
    let table = std::fs::read_to_string("/proc/net/udp").ok()?;
    let hex = format!(":{port:04X}");
    table.lines().skip(1).find_map(|l| {
        let f: Vec<&str> = l.split_whitespace().collect();
        (f.get(1)?.ends_with(&hex)).then(|| f.last()?.parse().ok())?
    })
}

#[test]
fn a_flood_of_other_systems_traffic_does_not_disturb_the_override() {
    let _alone = crate::alone();
    let rt = support::runtime();
    let listen = support::udpin();
    let wire = Wire::new(listen.local_addr().unwrap());
    let ap = Autopilot::start(&rt, listen, copter(1));
    let daemon = support::start_daemon(
        &rt,
        fault_rig::settings(ThrustMode::Rc, vec![wire.endpoint()], TIMEOUT_MS),
    );
    ap.arm_stabilize();
    assert!(
        wire.wait_for(Duration::from_secs(10), |s| !s.from_autopilot
            && overriding(&s.msg))
            .is_some(),
        "no override before the flood"
    );
    // The undisturbed rate.
    let mut base = 0u32;
    wire.watch(Duration::from_secs(2), |s| {
        base += u32::from(!s.from_autopilot && overriding(&s.msg))
    });
    let base_rate = f64::from(base) / 2.0;
    let rss_before = vm_rss_kb();
    let daemon_port = wire.daemon().unwrap().port();
    let drops_before = udp_drops(daemon_port).unwrap_or(0);

    let inject = wire.injector();
    let flood = std::thread::spawn(move || {
        let start = Instant::now();
        let mut sent = 0u64;
        let total = RATE_PER_S * FLOOD_S;
        while sent < total {
            // Paced in 1 ms batches of 10.
            let due = (start.elapsed().as_secs_f64() * RATE_PER_S as f64) as u64;
            while sent < due.min(total) {
                let (h, m) = flood_frame(sent);
                inject.send(h, &m);
                sent += 1;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
        (sent, start.elapsed())
    });
    let flood_start = Instant::now();
    let mut per_second = vec![0u32; FLOOD_S as usize];
    let mut releases = 0;
    let mut stopped_texts = 0;
    let mut heartbeats = 0;
    let mut rss_mid = 0;
    wire.watch(Duration::from_secs(FLOOD_S), |s| {
        let k = (s.at - flood_start).as_secs() as usize;
        if s.from_autopilot {
            heartbeats += u32::from(matches!(s.msg, MavMessage::HEARTBEAT(_)));
            return;
        }
        if overriding(&s.msg) && k < per_second.len() {
            per_second[k] += 1;
        }
        releases += u32::from(releasing(&s.msg));
        stopped_texts += u32::from(says(&s.msg, "override stopped"));
        if k == 1 && rss_mid == 0 {
            // After a second of flood: buffers and tables at their size.
            rss_mid = vm_rss_kb();
        }
    });
    let (sent, took) = flood.join().unwrap();
    let rss_after = vm_rss_kb();
    let drops = udp_drops(daemon_port).unwrap_or(0) - drops_before;
    let min_rate = *per_second.iter().min().unwrap();
    eprintln!(
        "flood: {sent} frames in {took:?} ({:.0}/s), kernel drops at the daemon's socket {drops}; \
         override {base_rate:.1}/s before, per second during {per_second:?}; releases {releases}; \
         autopilot heartbeats {heartbeats}; VmRSS {rss_before} kB before, {rss_mid} kB after 1 s, \
         {rss_after} kB after {FLOOD_S} s",
        sent as f64 / took.as_secs_f64()
    );
    assert!(
        sent as f64 / took.as_secs_f64() > 0.9 * RATE_PER_S as f64,
        "the flood ran slow: the test's own limit"
    );
    assert_eq!(releases, 0, "the override was released during the flood");
    assert_eq!(stopped_texts, 0, "the override stopped during the flood");
    assert!(
        f64::from(min_rate) >= 0.8 * base_rate,
        "override rate fell to {min_rate}/s from {base_rate}/s"
    );
    // Bounded memory: nothing grows with the frames or the ids seen once
    // the first second has sized the buffers.
    let growth = rss_after.saturating_sub(rss_mid);
    assert!(
        growth < 2048,
        "VmRSS grew {growth} kB over {} s of flood",
        FLOOD_S - 1
    );
    // And the override still works afterwards: released on disarm.
    ap.controller.with_core(|c, now| {
        let _ = c.disarm(now, true);
    });
    assert!(
        wire.wait_for(Duration::from_secs(3), |s| !s.from_autopilot
            && releasing(&s.msg))
            .is_some(),
        "no release on disarm after the flood"
    );
    eprintln!(
        "FIGURES flood: injected {sent} frames, crashes 0, releases {releases}, min rate \
         {min_rate}/s of {base_rate:.1}/s, RSS growth {growth} kB after the first second"
    );
    daemon.stop(&rt);
    ap.stop(&rt);
}
