//! Who may command the daemon, over real UDP on loopback: its own system
//! and the systems in `mavlink.command_systems` get answers; every other
//! system's commands (COMMAND_LONG, COMMAND_INT, DO_CHANGE_ALTITUDE,
//! PARAM_SET) are ignored without a reply, counted and logged at a bounded
//! rate, and change nothing about the override. A second autopilot with
//! another system id, heartbeating armed, never makes the daemon command it.

use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

use mavlink::MavHeader;
use mavlink::dialects::common::{
    COMMAND_INT_DATA, COMMAND_LONG_DATA, MavCmd, MavFrame, MavMessage, MavResult, PARAM_SET_DATA,
};
use socpilot::config::Settings;
use socpilot::control::ThrustMode;
use socpilot::daemon::service::{Observation, Runtime};
use socpilot::link::ids::ComponentId;
use socpilot::sim::autopilot::ThrottleSource;
use tokio::sync::watch;

use crate::support::{self, Autopilot, Daemon, copter, udpin};

const GCS: u8 = 255;
const STRANGER: u8 = 42;

/// A ground station on a bound socket that the daemon sends to
/// (`udpout`) and that sends back from the same socket, as any system.
struct Station {
    socket: UdpSocket,
    daemon: Option<SocketAddr>,
}

impl Station {
    fn new() -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        Self {
            socket,
            daemon: None,
        }
    }

    fn endpoint(&self) -> String {
        format!("udpout:{}", self.socket.local_addr().unwrap())
    }

    /// Reads frames until `pred` accepts one or `within` passes; learns
    /// the daemon's address from the first.
    fn wait_for(
        &mut self,
        within: Duration,
        mut pred: impl FnMut(&MavHeader, &MavMessage) -> bool,
    ) -> Option<(MavHeader, MavMessage)> {
        let deadline = Instant::now() + within;
        let mut buf = [0u8; 2048];
        while Instant::now() < deadline {
            let Ok((n, from)) = self.socket.recv_from(&mut buf) else {
                continue;
            };
            self.daemon.get_or_insert(from);
            let mut r = mavlink::MavlinkReader::new(&buf[..n]);
            while let Ok((h, m)) = r.read_any_message::<MavMessage>() {
                if pred(&h, &m) {
                    return Some((h, m));
                }
            }
        }
        None
    }

    fn send(&mut self, system: u8, msg: &MavMessage) {
        if self.daemon.is_none() {
            self.wait_for(Duration::from_secs(5), |_, _| true)
                .expect("the daemon sends");
        }
        let header = MavHeader {
            system_id: system.into(),
            component_id: 190,
            sequence: 0,
        };
        let mut b = Vec::new();
        mavlink::write_v2_msg(&mut b, header, msg).unwrap();
        self.socket.send_to(&b, self.daemon.unwrap()).unwrap();
    }

    /// The COMMAND_ACK for `command` addressed to `system`, if one comes.
    fn ack(&mut self, system: u8, command: MavCmd, within: Duration) -> Option<MavResult> {
        match self.wait_for(within, |_, m| {
            matches!(m, MavMessage::COMMAND_ACK(a) if a.command == command && a.target_system == system)
        }) {
            Some((_, MavMessage::COMMAND_ACK(a))) => Some(a.result),
            _ => None,
        }
    }
}

fn request_battery_info() -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: 1,
        target_component: ComponentId::BATTERY.get(),
        command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
        param1: 372.0,
        ..Default::default()
    })
}

fn request_battery_info_int() -> MavMessage {
    MavMessage::COMMAND_INT(COMMAND_INT_DATA {
        target_system: 1,
        target_component: ComponentId::BATTERY.get(),
        command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
        param1: 372.0,
        ..Default::default()
    })
}

fn change_altitude(m: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: 1,
        target_component: ComponentId::ONBOARD_COMPUTER.get(),
        command: MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE,
        param1: m,
        param2: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT as u8 as f32,
        ..Default::default()
    })
}

/// [`support::settings`], taking commands from [`GCS`] too.
fn settings(mode: ThrustMode, endpoints: Vec<String>) -> Settings {
    let mut s = support::settings(mode, endpoints);
    s.config.mavlink.command_systems = vec![GCS];
    s
}

/// What the daemon's observer told.
#[derive(Debug, Clone, Default)]
struct Seen {
    engaged: bool,
    ever_engaged: bool,
    releases: u32,
    refused: u64,
    refused_from: Vec<u32>,
}

/// The daemon in-process with an observer; stops when dropped.
fn daemon(rt: &tokio::runtime::Runtime, s: Settings) -> (watch::Receiver<Seen>, Daemon) {
    let (observer, seen) = support::observe(rt, |s: &mut Seen, o| match o {
        Observation::Tick { engaged, .. } => {
            if s.engaged && !engaged {
                s.releases += 1;
            }
            s.engaged = engaged;
            s.ever_engaged |= engaged;
        }
        Observation::CommandRefused { system, total } => {
            s.refused = total;
            if !s.refused_from.contains(&system) {
                s.refused_from.push(system);
            }
        }
        _ => {}
    });
    let daemon = support::start_daemon_in(
        rt,
        s,
        Runtime {
            observer: Some(observer),
            ephemeral: true,
            ..Default::default()
        },
    );
    (seen, daemon)
}

#[test]
fn commands_are_answered_only_for_allowed_systems_and_strangers_change_nothing() {
    let rt = support::runtime();
    let ap = Autopilot::start(&rt, udpin(), copter(1));
    let mut gcs = Station::new();
    let (mut seen, _daemon) = daemon(
        &rt,
        settings(ThrustMode::Rc, vec![ap.endpoint(), gcs.endpoint()]),
    );
    // The allowed ground station is answered, COMMAND_LONG and COMMAND_INT.
    gcs.send(GCS, &request_battery_info());
    assert_eq!(
        gcs.ack(GCS, MavCmd::MAV_CMD_REQUEST_MESSAGE, Duration::from_secs(3)),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    gcs.send(GCS, &request_battery_info_int());
    assert_eq!(
        gcs.ack(GCS, MavCmd::MAV_CMD_REQUEST_MESSAGE, Duration::from_secs(3)),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
    // A stranger is not, in either form: no ACK at all, not even DENIED.
    gcs.send(STRANGER, &request_battery_info());
    gcs.send(STRANGER, &request_battery_info_int());
    assert_eq!(
        gcs.ack(
            STRANGER,
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            Duration::from_secs(1)
        ),
        None
    );

    // Flying on the override: a stranger's flood of commands to socpilot
    // (altitude targets, parameter writes, requests) changes nothing.
    ap.arm_stabilize();
    rt.block_on(async {
        tokio::time::timeout(Duration::from_secs(10), seen.wait_for(|s| s.engaged))
            .await
            .expect("the override")
            .map(|_| ())
    })
    .unwrap();
    // In batches, each counted before the next goes: UDP may drop what
    // a socket buffer cannot hold, and every message should arrive.
    let flood = 600;
    let mut expected = 2;
    let mut s = Seen::default();
    for batch in 0..flood / 50 {
        for i in 0..50 {
            let msg = match (batch * 50 + i) % 3 {
                0 => change_altitude(50.0),
                1 => MavMessage::PARAM_SET(PARAM_SET_DATA {
                    target_system: 1,
                    target_component: ComponentId::ONBOARD_COMPUTER.get(),
                    param_value: 0.0,
                    ..Default::default()
                }),
                _ => request_battery_info(),
            };
            gcs.send(STRANGER, &msg);
        }
        expected += 50;
        s = rt
            .block_on(async {
                tokio::time::timeout(
                    Duration::from_secs(5),
                    seen.wait_for(|s| s.refused >= expected),
                )
                .await
                .map(|r| r.map(|s| s.clone()))
            })
            .unwrap_or_else(|_| panic!("refusals counted: {:?}", *seen.borrow()))
            .unwrap();
    }
    assert_eq!(s.refused, expected, "every stranger message, nothing else");
    assert_eq!(s.refused_from, vec![u32::from(STRANGER)]);
    assert!(
        gcs.wait_for(Duration::from_millis(500), |_, m| {
            matches!(m, MavMessage::COMMAND_ACK(a) if a.target_system == STRANGER)
        })
        .is_none(),
        "an ACK to the stranger"
    );
    let now = seen.borrow().clone();
    assert!(now.engaged && now.releases == 0, "{now:?}");
    assert_eq!(ap.status.borrow().source, ThrottleSource::RcOverride);
    // The allowed station still is answered.
    gcs.send(GCS, &request_battery_info());
    assert_eq!(
        gcs.ack(GCS, MavCmd::MAV_CMD_REQUEST_MESSAGE, Duration::from_secs(3)),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
}

#[test]
fn an_altitude_target_is_taken_only_from_an_allowed_system() {
    let rt = support::runtime();
    let mut gcs = Station::new();
    let (_seen, _daemon) = daemon(&rt, settings(ThrustMode::Setpoint, vec![gcs.endpoint()]));
    gcs.send(STRANGER, &change_altitude(30.0));
    assert_eq!(
        gcs.ack(
            STRANGER,
            MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE,
            Duration::from_secs(1)
        ),
        None
    );
    gcs.send(GCS, &change_altitude(30.0));
    assert_eq!(
        gcs.ack(
            GCS,
            MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE,
            Duration::from_secs(3)
        ),
        Some(MavResult::MAV_RESULT_ACCEPTED)
    );
}

#[test]
fn another_vehicles_armed_autopilot_is_never_commanded() {
    let rt = support::runtime();
    // System 2's autopilot, armed in STABILIZE, accepting overrides from 1.
    let other = Autopilot::start(&rt, udpin(), copter(2));
    other.arm_stabilize();
    let mut gcs = Station::new();
    let (seen, _daemon) = daemon(
        &rt,
        settings(ThrustMode::Rc, vec![other.endpoint(), gcs.endpoint()]),
    );
    // Its heartbeats reach the daemon (the station sees the daemon's
    // frames, so the link runs); for a few heartbeat periods nothing of
    // socpilot's is addressed to system 2, and no override starts.
    let addressed_to_2 = gcs.wait_for(Duration::from_secs(4), |_, m| {
        use mavlink::Message;
        m.target_system_id() == Some(2) || matches!(m, MavMessage::RC_CHANNELS_OVERRIDE(_))
    });
    assert!(addressed_to_2.is_none(), "{addressed_to_2:?}");
    assert!(!seen.borrow().ever_engaged);
    assert!(other.status.borrow().armed);
    assert_ne!(other.status.borrow().source, ThrottleSource::RcOverride);
}

#[test]
fn the_real_daemon_logs_strangers_at_a_bounded_rate() {
    let dir = tempfile::tempdir().unwrap();
    let mut gcs = Station::new();
    let config = dir.path().join("socpilot.toml");
    std::fs::write(
        &config,
        format!(
            "[sensor]\nsource = \"sim\"\n[mavlink]\nendpoints = [\"{}\"]\ncommand_systems = [{GCS}]\n",
            gcs.endpoint()
        ),
    )
    .unwrap();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_socpilot"))
        .args(["run", "--config", config.to_str().unwrap()])
        .env("RUST_LOG", "socpilot=info")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    for _ in 0..200 {
        gcs.send(STRANGER, &request_battery_info());
    }
    gcs.send(GCS, &request_battery_info());
    let allowed = gcs.ack(GCS, MavCmd::MAV_CMD_REQUEST_MESSAGE, Duration::from_secs(3));
    let stranger = gcs.wait_for(
        Duration::from_millis(300),
        |_, m| matches!(m, MavMessage::COMMAND_ACK(a) if a.target_system == STRANGER),
    );
    // SAFETY: kill(2) on the child's own pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let out = child.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{log}");
    assert_eq!(allowed, Some(MavResult::MAV_RESULT_ACCEPTED), "{log}");
    assert!(stranger.is_none());
    let lines: Vec<_> = log
        .lines()
        .filter(|l| l.contains("not allowed to command socpilot"))
        .collect();
    // 200 in well under 10 s: one line, naming the system and the message.
    assert_eq!(lines.len(), 1, "{log}");
    assert!(
        lines[0].contains("system=42") && lines[0].contains("COMMAND_LONG"),
        "{}",
        lines[0]
    );
}
