//! `socpilot monitor` as a user runs it: the real binary on loopback UDP
//! sockets (port 0, readiness read from its start-up line), against the
//! real daemon, the fake autopilot, 100 simulated senders and hand-built
//! BATTERY_STATUS frames; JSON, text lines and CSV checked field by field;
//! stale batteries flagged; bad endpoints refused.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::MavHeader;
use mavlink::dialects::common::{
    BATTERY_STATUS_DATA, MavAutopilot, MavBatteryChargeState, MavBatteryFault, MavBatteryFunction,
    MavBatteryMode, MavBatteryType, MavMessage, MavType,
};
use serde_json::Value;
use socpilot::link::telemetry::kb_value;

const BIN: &str = env!("CARGO_BIN_EXE_socpilot");

/// A running `socpilot monitor`, its stdout lines on a channel.
struct Monitor {
    child: Child,
    lines: mpsc::Receiver<String>,
    stderr: Arc<Mutex<String>>,
    readers: Vec<std::thread::JoinHandle<()>>,
    /// The start-up line ("listening on udpin:127.0.0.1:PORT; …").
    ready: String,
}

impl Monitor {
    /// Starts `socpilot monitor ENDPOINT ARGS…` and waits for its start-up
    /// line on stderr.
    fn start(endpoint: &str, args: &[&str]) -> Self {
        let mut child = Command::new(BIN)
            .arg("monitor")
            .arg(endpoint)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, lines) = mpsc::channel();
        let stdout = child.stdout.take().unwrap();
        let out_reader = std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let stderr = Arc::new(Mutex::new(String::new()));
        let (ready_tx, ready_rx) = mpsc::channel();
        let err = child.stderr.take().unwrap();
        let log = stderr.clone();
        let err_reader = std::thread::spawn(move || {
            for line in BufReader::new(err).lines() {
                let Ok(line) = line else { break };
                if line.contains("socpilot monitor: listening on")
                    || line.contains("socpilot monitor: connecting to")
                {
                    let _ = ready_tx.send(line.clone());
                }
                let mut l = log.lock().unwrap();
                l.push_str(&line);
                l.push('\n');
            }
        });
        let ready = ready_rx
            .recv_timeout(Duration::from_secs(20))
            .unwrap_or_else(|_| panic!("monitor did not start: {}", stderr.lock().unwrap()));
        Self {
            child,
            lines,
            stderr,
            readers: vec![out_reader, err_reader],
            ready,
        }
    }

    /// The `udpin` address it listens on.
    fn addr(&self) -> SocketAddr {
        self.ready
            .split("udpin:")
            .nth(1)
            .and_then(|rest| rest.split(';').next())
            .and_then(|a| a.parse().ok())
            .unwrap_or_else(|| panic!("no address in {:?}", self.ready))
    }

    /// The next stdout line, if one comes before `deadline`.
    fn line_before(&self, deadline: Instant) -> Option<String> {
        let left = deadline.saturating_duration_since(Instant::now());
        self.lines.recv_timeout(left).ok()
    }

    /// JSON objects until one satisfies `pred`, within `within`.
    fn json_until(&self, within: Duration, mut pred: impl FnMut(&Value) -> bool) -> Option<Value> {
        let deadline = Instant::now() + within;
        while let Some(line) = self.line_before(deadline) {
            let v: Value =
                serde_json::from_str(&line).unwrap_or_else(|e| panic!("not JSON ({e}): {line:?}"));
            if pred(&v) {
                return Some(v);
            }
        }
        None
    }

    fn signal(&self, sig: libc::c_int) {
        let pid = libc::pid_t::try_from(self.child.id()).unwrap();
        // SAFETY: signalling a child we spawned and have not yet reaped.
        assert_eq!(unsafe { libc::kill(pid, sig) }, 0);
    }

    /// Waits for the process to end (it must, within 10 s) and returns its
    /// status and the stdout lines not yet read.
    fn wait(mut self) -> (ExitStatus, Vec<String>, String) {
        let deadline = Instant::now() + Duration::from_secs(10);
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(Instant::now() < deadline, "monitor did not stop");
            std::thread::sleep(Duration::from_millis(10));
        };
        // Both pipes close with the process: the readers end.
        for r in self.readers.drain(..) {
            r.join().unwrap();
        }
        let rest: Vec<String> = self.lines.try_iter().collect();
        let stderr = self.stderr.lock().unwrap().clone();
        (status, rest, stderr)
    }
}

impl Drop for Monitor {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A MAVLink 2 frame from SYSTEM/COMPONENT.
fn frame(system: u8, component: u8, msg: &MavMessage) -> Vec<u8> {
    let mut buf = Vec::new();
    let header = MavHeader {
        system_id: system.into(),
        component_id: component,
        sequence: 0,
    };
    mavlink::write_v2_msg(&mut buf, header, msg).unwrap();
    buf
}

fn sender() -> UdpSocket {
    UdpSocket::bind("127.0.0.1:0").unwrap()
}

/// A plain BATTERY_STATUS: pack voltage in voltages[0], everything known.
fn status(id: u8, remaining: i8, pack_mv: u16, current_ca: i16) -> MavMessage {
    let mut voltages = [u16::MAX; 10];
    voltages[0] = pack_mv;
    MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
        current_consumed: 100,
        energy_consumed: 360,
        temperature: i16::MAX,
        voltages,
        current_battery: current_ca,
        id,
        battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
        mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
        battery_remaining: remaining,
        time_remaining: 900,
        charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_OK,
        voltages_ext: [0; 4],
        mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
        fault_bitmask: MavBatteryFault::empty(),
    })
}

fn is_battery(v: &Value, system: u64, component: u64, battery: u64) -> bool {
    v["system"] == system && v["component"] == component && v["battery"] == battery
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// A CSV file's records as maps from column to text.
fn read_csv(path: &Path) -> Vec<BTreeMap<String, String>> {
    let mut r = csv::Reader::from_path(path).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(String::from).collect();
    r.records()
        .map(|rec| {
            let rec = rec.unwrap();
            header
                .iter()
                .cloned()
                .zip(rec.iter().map(String::from))
                .collect()
        })
        .collect()
}

#[test]
fn shows_the_daemon_battery_with_its_kb_and_flags_it_stale_when_it_stops() {
    let mon = Monitor::start("udpin:127.0.0.1:0", &["--json", "--stale-after-s", "1"]);
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("socpilot.toml");
    std::fs::write(
        &cfg,
        format!(
            "[sensor]\nsource = \"sim\"\n[estimator]\nrest_time_s = 0.5\n[mavlink]\nendpoints = [\"udpout:{}\"]\nbattery_status_hz = 5.0\n",
            mon.addr()
        ),
    )
    .unwrap();
    let mut daemon = Command::new(BIN)
        .args(["run", "--config", cfg.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Once SOC is known (after the rest time) and kb has arrived: a full
    // 4S zippy pack on the simulated chip, kb near 1.
    let v = mon
        .json_until(Duration::from_secs(20), |v| {
            is_battery(v, 1, 180, 0) && !v["soc_pct"].is_null() && !v["kb"].is_null()
        })
        .expect("no battery with SOC and kb from the daemon");
    assert!((95..=100).contains(&v["soc_pct"].as_u64().unwrap()), "{v}");
    assert!((16.0..=17.0).contains(&f(&v["voltage_v"])), "{v}");
    assert!((0.0..=40.0).contains(&f(&v["current_a"])), "{v}");
    assert!(f(&v["consumed_mah"]) >= 0.0, "{v}");
    assert_eq!(v["charge_state"], "ok", "{v}");
    assert_eq!(v["faults"], serde_json::json!([]), "{v}");
    assert_eq!(
        (v["type"].as_str(), v["function"].as_str()),
        (Some("lipo"), Some("all"))
    );
    assert_eq!(
        v["temperature_c"],
        Value::Null,
        "socpilot has no thermistor"
    );
    assert!((1.0..=1.6).contains(&f(&v["kb"])), "{v}");
    assert_eq!(v["stale"], false);
    // The daemon stops: the battery is flagged stale, not dropped.
    let pid = libc::pid_t::try_from(daemon.id()).unwrap();
    // SAFETY: signalling a child we spawned and have not yet reaped.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    assert!(daemon.wait().unwrap().success());
    let stale = mon
        .json_until(Duration::from_secs(10), |v| v["event"] == "stale")
        .expect("no stale event after the daemon stopped");
    assert!(is_battery(&stale, 1, 180, 0), "{stale}");
    assert_eq!(stale["stale"], true);
    assert!(f(&stale["age_s"]) >= 1.0, "{stale}");
    assert!(!stale["soc_pct"].is_null(), "last figures kept: {stale}");
    mon.signal(libc::SIGINT);
    let (status, _, stderr) = mon.wait();
    assert!(status.success(), "{status:?} {stderr}");
    assert!(stderr.contains("stopped after"), "{stderr}");
}

#[test]
fn shows_the_fake_autopilot_battery() {
    let mon = Monitor::start("udpin:127.0.0.1:0", &["--json"]);
    let mut ap = Command::new(BIN)
        .args([
            "sim",
            "--autopilot-only",
            "--listen",
            &format!("udpout:{}", mon.addr()),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let v = mon.json_until(Duration::from_secs(20), |v| is_battery(v, 1, 1, 0));
    let pid = libc::pid_t::try_from(ap.id()).unwrap();
    // SAFETY: signalling a child we spawned and have not yet reaped.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGINT) }, 0);
    assert!(ap.wait().unwrap().success());
    let v = v.expect("no BATTERY_STATUS from the fake autopilot (1/1/0)");
    assert_eq!(v["event"], "status");
    // Two 4S packs in parallel, at rest on the ground.
    assert!((14.0..=17.5).contains(&f(&v["voltage_v"])), "{v}");
    assert!((0..=100).contains(&v["soc_pct"].as_u64().unwrap()), "{v}");
    assert_eq!(v["charge_state"], "ok");
    assert_eq!(v["kb"], Value::Null, "an autopilot sends no SOCP_KB");
    mon.signal(libc::SIGTERM);
    assert!(mon.wait().0.success());
}

#[test]
fn a_hundred_senders_are_all_shown_and_logged() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("fleet.csv");
    let mon = Monitor::start(
        "udpin:127.0.0.1:0",
        &["--json", "--csv", csv.to_str().unwrap()],
    );
    let to = mon.addr();
    let senders: Vec<UdpSocket> = (0..100).map(|_| sender()).collect();
    // System n: n % SOC, 10 V + 50 mV·n, n/10 A.
    let msg = |n: u8| status(0, n as i8, 10_000 + 50 * u16::from(n), 10 * i16::from(n));
    let mut seen: BTreeMap<u64, Value> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    // Rounds of one frame per sender until every system has been shown
    // (a datagram lost on a busy host is sent again next round).
    while seen.len() < 100 && Instant::now() < deadline {
        for (i, s) in senders.iter().enumerate() {
            let n = i as u8 + 1;
            if !seen.contains_key(&u64::from(n)) {
                s.send_to(&frame(n, 180, &msg(n)), to).unwrap();
            }
        }
        let round = Instant::now() + Duration::from_millis(500);
        while let Some(line) = mon.line_before(round.min(deadline)) {
            let v: Value = serde_json::from_str(&line).unwrap();
            seen.insert(v["system"].as_u64().unwrap(), v);
            if seen.len() == 100 {
                break;
            }
        }
    }
    assert_eq!(seen.len(), 100, "systems shown: {:?}", seen.keys());
    for (n, v) in &seen {
        assert!(is_battery(v, *n, 180, 0), "{v}");
        assert_eq!(v["soc_pct"], *n, "{v}");
        assert!(
            (f(&v["voltage_v"]) - (10.0 + 0.05 * *n as f64)).abs() < 1e-9,
            "{v}"
        );
        assert!((f(&v["current_a"]) - 0.1 * *n as f64).abs() < 1e-9, "{v}");
    }
    mon.signal(libc::SIGTERM);
    let (status, _, stderr) = mon.wait();
    assert!(status.success(), "{status:?} {stderr}");
    // Every sender is in the log, and only the log is left in the folder.
    let rows = read_csv(&csv);
    let systems: std::collections::BTreeSet<u64> =
        rows.iter().map(|r| r["system"].parse().unwrap()).collect();
    assert_eq!(systems.len(), 100);
    for r in &rows {
        let n: u64 = r["system"].parse().unwrap();
        assert_eq!(r["soc_pct"], n.to_string());
        assert_eq!(r["voltage_v"], format!("{:.3}", 10.0 + 0.05 * n as f64));
    }
    let files: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(files.len(), 1, "partial file left behind");
}

#[test]
fn a_silent_battery_is_flagged_stale_then_fresh_again() {
    let mon = Monitor::start("udpin:127.0.0.1:0", &["--json", "--stale-after-s", "0.3"]);
    let s = sender();
    s.send_to(&frame(9, 180, &status(0, 77, 15_000, 100)), mon.addr())
        .unwrap();
    let first = mon
        .json_until(Duration::from_secs(5), |v| v["event"] == "status")
        .expect("no status");
    assert_eq!(first["stale"], false);
    let stale = mon
        .json_until(Duration::from_secs(5), |_| true)
        .expect("no stale event");
    assert_eq!(stale["event"], "stale");
    assert_eq!(stale["stale"], true);
    assert_eq!(stale["soc_pct"], 77);
    let waited = f(&stale["time_s"]) - f(&first["time_s"]);
    assert!((0.3..1.5).contains(&waited), "stale after {waited} s");
    assert!(f(&stale["age_s"]) >= 0.3);
    s.send_to(&frame(9, 180, &status(0, 76, 15_000, 100)), mon.addr())
        .unwrap();
    let back = mon
        .json_until(Duration::from_secs(5), |_| true)
        .expect("no status after the stale one");
    assert_eq!(
        (
            &back["event"],
            &back["stale"],
            &back["soc_pct"],
            &back["messages"]
        ),
        (&"status".into(), &false.into(), &76.into(), &2.into())
    );
    mon.signal(libc::SIGINT);
    assert!(mon.wait().0.success());
}

#[test]
fn text_lines_when_stdout_is_not_a_terminal() {
    let mon = Monitor::start(
        "udpin:127.0.0.1:0",
        &["--stale-after-s", "0.2", "--count", "2"],
    );
    sender()
        .send_to(&frame(7, 180, &status(1, 55, 16_100, 1250)), mon.addr())
        .unwrap();
    // --count 2: the status line and the stale line, then it stops.
    let (status, mut lines, stderr) = mon.wait();
    assert!(status.success(), "{status:?} {stderr}");
    assert_eq!(lines.len(), 2, "{lines:?}");
    let stale = lines.pop().unwrap();
    let fresh = lines.pop().unwrap();
    for part in [
        "7/180/1", "status", "55 %", "16.100 V", "12.50 A", "100 mAh", "900 s", "ok",
    ] {
        assert!(fresh.contains(part), "{part:?} not in {fresh:?}");
    }
    assert!(!fresh.contains("STALE"), "{fresh}");
    assert!(stale.contains("7/180/1") && stale.contains("stale") && stale.ends_with("STALE"));
}

/// Every field of BATTERY_STATUS set, with cells, faults and kb.
fn full_status() -> MavMessage {
    let mut voltages = [u16::MAX; 10];
    voltages[..4].copy_from_slice(&[4100, 4110, 4120, 4130]);
    MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
        current_consumed: 567,
        energy_consumed: 890,
        temperature: 2550,
        voltages,
        current_battery: 1234,
        id: 2,
        battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_PROPULSION,
        mavtype: MavBatteryType::MAV_BATTERY_TYPE_LION,
        battery_remaining: 42,
        time_remaining: 1200,
        charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNHEALTHY,
        voltages_ext: [0; 4],
        mode: MavBatteryMode::MAV_BATTERY_MODE_AUTO_DISCHARGING,
        fault_bitmask: MavBatteryFault::MAV_BATTERY_FAULT_SPIKES
            | MavBatteryFault::MAV_BATTERY_FAULT_OVER_CURRENT,
    })
}

/// Every field "unknown" by the spec.
fn unknown_status() -> MavMessage {
    MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
        current_consumed: -1,
        energy_consumed: -1,
        temperature: i16::MAX,
        voltages: [u16::MAX; 10],
        current_battery: -1,
        id: 2,
        battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_UNKNOWN,
        mavtype: MavBatteryType::MAV_BATTERY_TYPE_UNKNOWN,
        battery_remaining: -1,
        time_remaining: 0,
        charge_state: MavBatteryChargeState::MAV_BATTERY_CHARGE_STATE_UNDEFINED,
        voltages_ext: [0; 4],
        mode: MavBatteryMode::MAV_BATTERY_MODE_UNKNOWN,
        fault_bitmask: MavBatteryFault::empty(),
    })
}

/// A 100.000 V pack: 65 534 mV in voltages[0], the rest in voltages[1].
fn split_pack_status() -> MavMessage {
    let MavMessage::BATTERY_STATUS(mut b) = status(3, 88, u16::MAX - 1, 5000) else {
        unreachable!()
    };
    b.voltages[1] = 34_466;
    MavMessage::BATTERY_STATUS(b)
}

#[test]
fn json_and_csv_carry_every_field() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("log.csv");
    let mon = Monitor::start(
        "udpin:127.0.0.1:0",
        &["--json", "--csv", csv.to_str().unwrap(), "--count", "4"],
    );
    let s = sender();
    for (component, msg) in [
        (180, full_status()),
        (191, kb_value(1000, 1.25)),
        (180, unknown_status()),
        (180, split_pack_status()),
    ] {
        s.send_to(&frame(42, component, &msg), mon.addr()).unwrap();
    }
    let (status, lines, stderr) = mon.wait();
    assert!(status.success(), "{status:?} {stderr}");
    let json: Vec<Value> = lines
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(json.len(), 4, "{lines:?}");
    let expect = |v: &Value, want: &[(&str, Value)]| {
        for (k, w) in want {
            assert_eq!(&v[*k], w, "field {k} of {v}");
        }
    };
    use serde_json::json;
    expect(
        &json[0],
        &[
            ("event", json!("status")),
            ("system", json!(42)),
            ("component", json!(180)),
            ("battery", json!(2)),
            ("soc_pct", json!(42)),
            ("voltage_v", json!(16.46)),
            ("cell_voltages_v", json!([4.1, 4.11, 4.12, 4.13])),
            ("current_a", json!(12.34)),
            ("consumed_mah", json!(567)),
            ("temperature_c", json!(25.5)),
            ("time_remaining_s", json!(1200)),
            ("charge_state", json!("unhealthy")),
            ("faults", json!(["spikes", "over_current"])),
            ("fault_bitmask", json!(10)),
            ("function", json!("propulsion")),
            ("type", json!("lion")),
            ("mode", json!("auto_discharging")),
            ("kb", Value::Null),
            ("kb_age_s", Value::Null),
            ("age_s", json!(0.0)),
            ("stale", json!(false)),
            ("messages", json!(1)),
        ],
    );
    assert!((f(&json[0]["energy_wh"]) - 890.0 / 36.0).abs() < 1e-12);
    expect(
        &json[1],
        &[
            ("event", json!("kb")),
            ("battery", json!(2)),
            ("kb", json!(1.25)),
            ("kb_age_s", json!(0.0)),
            ("soc_pct", json!(42)),
        ],
    );
    expect(
        &json[2],
        &[
            ("event", json!("status")),
            ("soc_pct", Value::Null),
            ("voltage_v", Value::Null),
            ("cell_voltages_v", Value::Null),
            ("current_a", Value::Null),
            ("consumed_mah", Value::Null),
            ("energy_wh", Value::Null),
            ("temperature_c", Value::Null),
            ("time_remaining_s", Value::Null),
            ("charge_state", json!("undefined")),
            ("faults", json!([])),
            ("function", json!("unknown")),
            ("type", json!("unknown")),
            ("kb", json!(1.25)),
            ("messages", json!(2)),
        ],
    );
    expect(
        &json[3],
        &[
            ("battery", json!(3)),
            ("voltage_v", json!(100.0)),
            ("cell_voltages_v", Value::Null),
            ("current_a", json!(50.0)),
            ("soc_pct", json!(88)),
            ("kb", json!(1.25)),
        ],
    );
    // The CSV has the same four updates, field by field.
    let rows = read_csv(&csv);
    assert_eq!(rows.len(), 4);
    let want: [&[(&str, &str)]; 4] = [
        &[
            ("event", "status"),
            ("system", "42"),
            ("component", "180"),
            ("battery", "2"),
            ("soc_pct", "42"),
            ("voltage_v", "16.460"),
            ("current_a", "12.34"),
            ("consumed_mah", "567"),
            ("energy_wh", "24.722"),
            ("temperature_c", "25.50"),
            ("time_remaining_s", "1200"),
            ("charge_state", "unhealthy"),
            ("faults", "spikes|over_current"),
            ("kb", "NaN"),
            ("age_s", "0.000"),
            ("stale", "false"),
        ],
        &[("event", "kb"), ("kb", "1.25"), ("soc_pct", "42")],
        &[
            ("event", "status"),
            ("soc_pct", "NaN"),
            ("voltage_v", "NaN"),
            ("current_a", "NaN"),
            ("consumed_mah", "NaN"),
            ("energy_wh", "NaN"),
            ("temperature_c", "NaN"),
            ("time_remaining_s", "NaN"),
            ("charge_state", "undefined"),
            ("faults", ""),
            ("kb", "1.25"),
        ],
        &[
            ("battery", "3"),
            ("voltage_v", "100.000"),
            ("current_a", "50.00"),
        ],
    ];
    for (row, want) in rows.iter().zip(want) {
        for (k, w) in want {
            assert_eq!(row[*k], *w, "column {k} of {row:?}");
        }
    }
    // time_s is a number that never decreases.
    let times: Vec<f64> = rows.iter().map(|r| r["time_s"].parse().unwrap()).collect();
    assert!(times.windows(2).all(|w| w[0] <= w[1]), "{times:?}");
    // The plot columns parse as numbers, NaN included.
    for r in &rows {
        for col in ["time_s", "soc_pct", "voltage_v", "current_a", "kb"] {
            assert!(r[col].parse::<f64>().is_ok(), "{col} = {:?}", r[col]);
        }
    }
}

#[test]
fn udpout_sends_a_heartbeat_and_hears_the_reply() {
    let peer = sender();
    peer.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mon = Monitor::start(
        &format!("udpout:{}", peer.local_addr().unwrap()),
        &["--json", "--count", "1"],
    );
    assert!(mon.ready.contains("connecting to udpout:"), "{}", mon.ready);
    let mut buf = [0u8; 512];
    let (n, from) = peer
        .recv_from(&mut buf)
        .expect("no heartbeat from the monitor");
    let mut r = mavlink::MavlinkReader::new(&buf[..n]);
    let (h, m) = r.read_any_message::<MavMessage>().unwrap();
    assert_eq!((h.system_id, h.component_id), (254, 190));
    let MavMessage::HEARTBEAT(hb) = m else {
        panic!("{m:?}")
    };
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_GENERIC, "not a GCS heartbeat");
    peer.send_to(&frame(5, 180, &status(0, 64, 15_500, 0)), from)
        .unwrap();
    let (status, lines, stderr) = mon.wait();
    assert!(status.success(), "{status:?} {stderr}");
    let v: Value = serde_json::from_str(&lines[0]).unwrap();
    assert!(is_battery(&v, 5, 180, 0) && v["soc_pct"] == 64, "{v}");
}

#[test]
fn a_quiet_run_ends_after_its_duration_with_a_header_only_log() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("quiet.csv");
    let started = Instant::now();
    let mon = Monitor::start(
        "udpin:127.0.0.1:0",
        &["--duration-s", "0.3", "--csv", csv.to_str().unwrap()],
    );
    let (status, lines, stderr) = mon.wait();
    assert!(status.success(), "{status:?} {stderr}");
    assert!(started.elapsed() >= Duration::from_millis(300));
    assert!(lines.is_empty(), "{lines:?}");
    assert!(stderr.contains("0 updates"), "{stderr}");
    let text = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(
        text,
        "time_s,event,system,component,battery,soc_pct,voltage_v,current_a,consumed_mah,energy_wh,temperature_c,time_remaining_s,charge_state,faults,kb,age_s,stale\n"
    );
}

#[test]
fn bad_endpoints_and_options_are_refused_clearly() {
    for (endpoint, problem) in [
        ("carrier-pigeon:1", "unknown scheme \"carrier-pigeon\""),
        ("udpin", "no scheme"),
        ("udpin:127.0.0.1:99999", "port \"99999\""),
        ("tcpout:127.0.0.1:0", "port 0"),
        ("serial:/dev/ttyS0", "serial:PATH:BAUD"),
    ] {
        let out = Command::new(BIN)
            .args(["monitor", endpoint])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{endpoint}: {stderr}");
        assert!(
            stderr.contains(endpoint) && stderr.contains(problem),
            "{endpoint}: {stderr}"
        );
    }
    for bad in [
        ["--stale-after-s", "0"],
        ["--duration-s", "-1"],
        ["--count", "0"],
    ] {
        let out = Command::new(BIN)
            .args(["monitor", "udpin:127.0.0.1:0"])
            .args(bad)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{bad:?}");
        assert!(String::from_utf8_lossy(&out.stderr).contains(bad[0]));
    }
    // A port someone else holds: 69, named, and no log left behind.
    let busy = sender();
    let dir = tempfile::tempdir().unwrap();
    let endpoint = format!("udpin:{}", busy.local_addr().unwrap());
    let out = Command::new(BIN)
        .args(["monitor", &endpoint, "--csv"])
        .arg(dir.path().join("x.csv"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(69), "{stderr}");
    assert!(
        stderr.contains(&endpoint) && stderr.contains("cannot bind"),
        "{stderr}"
    );
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    // A log that cannot be created: the path is named.
    let missing = dir.path().join("no-such-dir").join("log.csv");
    let out = Command::new(BIN)
        .args(["monitor", "udpin:127.0.0.1:0", "--csv"])
        .arg(&missing)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains(&missing.display().to_string()), "{stderr}");
}
