//! The fake autopilot as a real MAVLink peer: the endpoint runs on
//! 127.0.0.1:0 (UDP or TCP) and a rust-mavlink client talks to it. Every
//! wait is on a message or a status change (with a generous deadline so a
//! failure cannot hang), never a sleep.

use std::future::Future;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::time::Duration;

use mavlink::dialects::common::{
    MavCmd, MavMessage, MavParamType, MavResult, MavType, PARAM_VALUE_DATA,
};
use mavlink::{AsyncConnectable, AsyncMavConnection, MavlinkReader, TcpConfig, UdpConfig, UdpMode};
use socpilot::link::ids::{ComponentId, Identity, SystemId};
use socpilot::link::messages::{
    self as msgs, ArmAction, AttitudeHold, CopterMode, MessageInterval, params,
};
use socpilot::sim::autopilot::{
    AutopilotConfig, AutopilotCore, AutopilotParams, AutopilotStatus, ThrottleSource,
};
use socpilot::sim::endpoint::{Controller, Endpoint, EndpointConfig, Finished, Listen, PointMass};
use tokio::sync::{oneshot, watch};
use tokio::task::JoinHandle;

const AP: Identity = Identity::new(SystemId(1), ComponentId::AUTOPILOT);
const COMPANION: Identity = Identity::new(SystemId(1), ComponentId::ONBOARD_COMPUTER);
const GCS: Identity = Identity::new(SystemId::GCS, ComponentId::MISSION_PLANNER);
/// A deadline for anything that should happen: long enough for a loaded CI
/// machine, short enough that a broken test fails rather than hangs.
const DEADLINE: Duration = Duration::from_secs(20);

async fn within<T>(what: &str, f: impl Future<Output = T>) -> T {
    tokio::time::timeout(DEADLINE, f)
        .await
        .unwrap_or_else(|_| panic!("timed out waiting for {what}"))
}

type Conn = mavlink::AsyncConnection<MavMessage>;

/// A running endpoint and the means to stop it.
struct Running {
    addr: SocketAddr,
    status: watch::Receiver<AutopilotStatus>,
    controller: Controller,
    stop: oneshot::Sender<()>,
    task: JoinHandle<Finished<PointMass>>,
}

impl Running {
    fn start(listen: Listen, params: AutopilotParams, config: EndpointConfig) -> Self {
        let addr = listen.local_addr().expect("bound");
        let core = AutopilotCore::new(AutopilotConfig {
            params,
            ..AutopilotConfig::default()
        });
        let endpoint = Endpoint::new(core, PointMass::hexarotor(), config).unwrap();
        let status = endpoint.status();
        let controller = endpoint.controller();
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            endpoint
                .run(listen, async {
                    let _ = stopped.await;
                })
                .await
                .unwrap()
        });
        Self {
            addr,
            status,
            controller,
            stop,
            task,
        }
    }

    fn udp(params: AutopilotParams, config: EndpointConfig) -> Self {
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        Self::start(Listen::Udp(socket), params, config)
    }

    async fn wait_status(
        &mut self,
        what: &str,
        f: impl FnMut(&AutopilotStatus) -> bool,
    ) -> AutopilotStatus {
        *within(what, self.status.wait_for(f)).await.unwrap()
    }

    async fn shutdown(self) -> Finished<PointMass> {
        self.stop.send(()).unwrap();
        within("shutdown", self.task).await.unwrap()
    }
}

/// A client node on a rust-mavlink connection.
struct Peer {
    conn: Conn,
    me: Identity,
}

impl Peer {
    /// Connects over UDP and waits until the autopilot answers: udpin
    /// sends nothing until it has heard from us, so we say hello with a
    /// heartbeat until its first message arrives.
    async fn udp(server: SocketAddr, me: Identity) -> Self {
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        socket.connect(server).unwrap();
        let conn = UdpConfig::from_socket(socket, UdpMode::Udpout)
            .unwrap()
            .connect_async::<MavMessage>()
            .await
            .unwrap();
        let peer = Self { conn, me };
        within("the autopilot's first message", async {
            loop {
                peer.send(msgs::component_heartbeat(MavType::MAV_TYPE_GCS))
                    .await;
                if let Ok(Ok(_)) =
                    tokio::time::timeout(Duration::from_millis(200), peer.conn.recv()).await
                {
                    break;
                }
            }
        })
        .await;
        peer
    }

    async fn tcp(server: SocketAddr, me: Identity) -> Self {
        let stream = std::net::TcpStream::connect(server).unwrap();
        let conn = TcpConfig::from_stream(stream)
            .unwrap()
            .connect_async::<MavMessage>()
            .await
            .unwrap();
        Self { conn, me }
    }

    async fn send(&self, msg: MavMessage) {
        self.conn.send(&self.me.header(), &msg).await.unwrap();
    }

    /// Receives until `f` picks a message from the autopilot.
    async fn until<T>(&self, what: &str, mut f: impl FnMut(&MavMessage) -> Option<T>) -> T {
        within(what, async {
            loop {
                let (h, m) = self.conn.recv().await.expect("receive");
                assert!(AP.sent(&h), "only the autopilot talks here: {h:?}");
                if let Some(t) = f(&m) {
                    return t;
                }
            }
        })
        .await
    }

    async fn ack(&self, command: MavCmd) -> MavResult {
        self.until("COMMAND_ACK", |m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == command => {
                assert_eq!(
                    (a.target_system, a.target_component),
                    (self.me.system.get(), self.me.component.get()),
                    "acks go to the sender"
                );
                Some(a.result)
            }
            _ => None,
        })
        .await
    }

    async fn param_value(&self) -> PARAM_VALUE_DATA {
        self.until("PARAM_VALUE", |m| match m {
            MavMessage::PARAM_VALUE(v) => Some(v.clone()),
            _ => None,
        })
        .await
    }

    async fn heartbeat(&self, pred: impl Fn(u32, bool) -> bool) {
        self.until("a matching HEARTBEAT", |m| match m {
            MavMessage::HEARTBEAT(h) => {
                let armed = h
                    .base_mode
                    .contains(mavlink::dialects::common::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                pred(h.custom_mode, armed).then_some(())
            }
            _ => None,
        })
        .await
    }
}

fn name(v: &PARAM_VALUE_DATA) -> String {
    v.param_id.to_str().unwrap().to_string()
}

#[tokio::test]
async fn udp_peer_arms_changes_mode_and_uses_the_parameter_protocol() {
    let mut ap = Running::udp(AutopilotParams::default(), EndpointConfig::default());
    let gcs = Peer::udp(ap.addr, GCS).await;

    gcs.heartbeat(|mode, armed| mode == 0 && !armed).await;
    gcs.send(msgs::arm_disarm(AP, ArmAction::Arm)).await;
    assert_eq!(
        gcs.ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    gcs.send(msgs::do_set_mode(AP, CopterMode::GuidedNoGps.custom_mode()))
        .await;
    assert_eq!(
        gcs.ack(MavCmd::MAV_CMD_DO_SET_MODE).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    gcs.heartbeat(|mode, armed| mode == 20 && armed).await;
    gcs.send(msgs::do_set_mode(AP, 9)).await;
    assert_eq!(
        gcs.ack(MavCmd::MAV_CMD_DO_SET_MODE).await,
        MavResult::MAV_RESULT_FAILED
    );

    // PARAM_SET: echoed with the new value.
    gcs.send(msgs::param_set(AP, &params::GUID_OPTIONS, 8.0).unwrap())
        .await;
    let v = gcs.param_value().await;
    assert_eq!((name(&v).as_str(), v.param_value), ("GUID_OPTIONS", 8.0));
    assert_eq!(v.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
    // Out of range: echoed with the old value.
    gcs.send(msgs::param_set(AP, &params::MOT_THST_HOVER, 0.95).unwrap())
        .await;
    let v = gcs.param_value().await;
    assert_eq!((name(&v).as_str(), v.param_value), ("MOT_THST_HOVER", 0.5));
    // Unknown: no echo. The next PARAM_VALUE is the answer to the read
    // sent after it.
    let unknown = socpilot::link::ParamId::new("NO_SUCH_PARAM").unwrap();
    gcs.send(msgs::param_set(AP, &unknown, 1.0).unwrap()).await;
    gcs.send(msgs::param_request_read(AP, &params::MOT_BAT_VOLT_MAX))
        .await;
    let v = gcs.param_value().await;
    assert_eq!(
        (name(&v).as_str(), v.param_value),
        ("MOT_BAT_VOLT_MAX", 0.0)
    );
    // The list.
    gcs.send(msgs::param_request_list(AP)).await;
    let first = gcs.param_value().await;
    let count = first.param_count;
    let mut seen = vec![first.param_index];
    while seen.len() < usize::from(count) {
        seen.push(gcs.param_value().await.param_index);
    }
    seen.sort();
    assert_eq!(seen, (0..count).collect::<Vec<_>>());

    let status = ap
        .wait_status("armed in GUIDED_NOGPS", |s| {
            s.armed && s.mode == CopterMode::GuidedNoGps
        })
        .await;
    assert_eq!(status.source, ThrottleSource::OwnLoop);
    let done = ap.shutdown().await;
    assert!(done.core.armed());
    assert_eq!(done.core.params().guid_options, 8);
}

#[tokio::test]
async fn udp_guided_thrust_reaches_the_motors_and_times_out() {
    let params = AutopilotParams {
        guid_options: 8,
        guid_timeout_s: 0.3,
        ..AutopilotParams::default()
    };
    let mut ap = Running::udp(params, EndpointConfig::default());
    let companion = Peer::udp(ap.addr, COMPANION).await;
    // The scenario arms it and switches mode through its controller.
    assert!(ap.controller.with_core(|core, now| {
        core.set_mode(now, CopterMode::GuidedNoGps);
        core.arm(now).unwrap();
    }));
    ap.wait_status("armed", |s| s.armed).await;

    // Stream a thrust set-point at 20 Hz from the companion (on its own
    // socket: udpin answers whoever spoke last).
    let thrust = msgs::attitude_thrust(AP, 0, 0.62, AttitudeHold::ZeroRates).unwrap();
    let companion = std::sync::Arc::new(companion);
    let streamer = {
        let companion = companion.clone();
        tokio::spawn(async move {
            let mut every = tokio::time::interval(Duration::from_millis(50));
            loop {
                every.tick().await;
                companion.send(thrust.clone()).await;
            }
        })
    };
    let s = ap
        .wait_status("guided thrust", |s| s.source == ThrottleSource::Guided)
        .await;
    assert!((s.throttle - 0.62).abs() < 1e-6, "{}", s.throttle);
    companion
        .until("VFR_HUD at 62 % throttle", |m| match m {
            MavMessage::VFR_HUD(v) if v.throttle == 62 => Some(()),
            _ => None,
        })
        .await;
    // Silence: after GUID_TIMEOUT it holds altitude itself.
    streamer.abort();
    let s = ap
        .wait_status("fallback to the own loop", |s| {
            s.source == ThrottleSource::OwnLoop
        })
        .await;
    assert!(s.armed);
    ap.shutdown().await;
}

#[tokio::test]
async fn udp_message_intervals_and_other_systems() {
    // Ten times real time: a couple of simulated seconds take a fraction.
    let config = EndpointConfig {
        speedup: 10.0,
        ..EndpointConfig::default()
    };
    let ap = Running::udp(AutopilotParams::default(), config);
    let companion = Peer::udp(ap.addr, COMPANION).await;

    // A command for another vehicle is ignored: no ACK, the next reply is
    // the answer to the read sent after it.
    let other = Identity::new(SystemId(2), ComponentId::AUTOPILOT);
    companion
        .send(msgs::arm_disarm(other, ArmAction::Arm))
        .await;
    companion
        .send(msgs::param_request_read(AP, &params::GUID_TIMEOUT))
        .await;
    let v = companion
        .until("the read's answer", |m| match m {
            MavMessage::COMMAND_ACK(a) => panic!("acked a command for system 2: {a:?}"),
            MavMessage::PARAM_VALUE(v) => Some(v.clone()),
            _ => None,
        })
        .await;
    assert_eq!(name(&v), "GUID_TIMEOUT");

    companion
        .send(msgs::set_message_interval(
            AP,
            141,
            MessageInterval::Every(Duration::from_millis(20)),
        ))
        .await;
    assert_eq!(
        companion.ack(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    companion
        .send(msgs::set_message_interval(
            AP,
            33,
            MessageInterval::Disabled,
        ))
        .await;
    assert_eq!(
        companion.ack(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let mut stamps = Vec::new();
    let mut positions = 0;
    while stamps.len() < 100 {
        companion
            .until("ALTITUDE", |m| match m {
                MavMessage::ALTITUDE(a) => {
                    stamps.push(a.time_usec);
                    Some(())
                }
                MavMessage::GLOBAL_POSITION_INT(_) => {
                    positions += 1;
                    None
                }
                _ => None,
            })
            .await;
    }
    assert_eq!(positions, 0, "GLOBAL_POSITION_INT was disabled");
    // Scheduled on simulated time: exactly 20 ms apart (a lost datagram
    // would leave a multiple).
    let gaps: Vec<u64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    assert!(gaps.iter().all(|g| g % 20_000 == 0 && *g > 0), "{gaps:?}");
    assert!(
        gaps.iter().filter(|&&g| g == 20_000).count() >= 90,
        "{gaps:?}"
    );
    ap.shutdown().await;
}

#[tokio::test]
async fn tcp_peer_and_the_next_client_after_it_leaves() {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let ap = Running::start(
        Listen::Tcp(listener),
        AutopilotParams::default(),
        EndpointConfig::default(),
    );
    {
        let gcs = Peer::tcp(ap.addr, GCS).await;
        gcs.heartbeat(|_, armed| !armed).await;
        gcs.send(msgs::arm_disarm(AP, ArmAction::Arm)).await;
        assert_eq!(
            gcs.ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM).await,
            MavResult::MAV_RESULT_ACCEPTED
        );
        gcs.heartbeat(|_, armed| armed).await;
    }
    // The first client is gone; a second one is served.
    let second = Peer::tcp(ap.addr, COMPANION).await;
    second.heartbeat(|_, armed| armed).await;
    second
        .send(msgs::param_request_read(AP, &params::MC_BAT_SCALE_EN))
        .await;
    assert_eq!(name(&second.param_value().await), "MC_BAT_SCALE_EN");
    ap.shutdown().await;
}

/// Parses every MAVLink frame in a datagram.
fn frames(datagram: &[u8]) -> Vec<MavMessage> {
    let mut reader = MavlinkReader::new(datagram);
    let mut out = Vec::new();
    while let Ok((_, m)) = reader.read_any_message::<MavMessage>() {
        out.push(m);
    }
    out
}

#[tokio::test]
async fn garbage_and_mavlink_1_on_the_wire() {
    let ap = Running::udp(AutopilotParams::default(), EndpointConfig::default());
    let raw = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    raw.connect(ap.addr).await.unwrap();
    let request = msgs::param_request_read(AP, &params::RCMAP_THROTTLE);
    let mut good = Vec::new();
    mavlink::write_v2_msg(&mut good, GCS.header(), &request).unwrap();
    let mut bad_crc = good.clone();
    let last = bad_crc.len() - 1;
    bad_crc[last] ^= 0xFF;
    let mut v1 = Vec::new();
    mavlink::write_v1_msg(&mut v1, GCS.header(), &request).unwrap();
    let mut buf = vec![0u8; 2048];
    within("answers after garbage", async {
        loop {
            for junk in [
                &[0xFDu8, 0xFF, 0x00][..],
                &[0x42; 300][..],
                &good[..good.len() / 2],
                &bad_crc[..],
            ] {
                raw.send(junk).await.unwrap();
            }
            raw.send(&good).await.unwrap();
            let Ok(Ok(n)) =
                tokio::time::timeout(Duration::from_millis(200), raw.recv(&mut buf)).await
            else {
                continue;
            };
            if frames(&buf[..n])
                .iter()
                .any(|m| matches!(m, MavMessage::PARAM_VALUE(_)))
            {
                break;
            }
        }
    })
    .await;
    // MAVLink 1 frames are understood too (replies stay MAVLink 2).
    within("an answer to MAVLink 1", async {
        raw.send(&v1).await.unwrap();
        loop {
            let n = raw.recv(&mut buf).await.unwrap();
            if frames(&buf[..n])
                .iter()
                .any(|m| matches!(m, MavMessage::PARAM_VALUE(v) if name(v) == "RCMAP_THROTTLE"))
            {
                break;
            }
        }
    })
    .await;
    ap.shutdown().await;
}

#[test]
fn cli_autopilot_only_serves_until_interrupted() {
    let mut child = Command::new(env!("CARGO_BIN_EXE_socpilot"))
        .args(["sim", "--autopilot-only", "--listen", "udpin:127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr: SocketAddr = line
        .split("udpin:")
        .nth(1)
        .and_then(|rest| rest.split(';').next())
        .and_then(|a| a.parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let gcs = Peer::udp(addr, GCS).await;
        gcs.send(msgs::arm_disarm(AP, ArmAction::Arm)).await;
        assert_eq!(
            gcs.ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM).await,
            MavResult::MAV_RESULT_ACCEPTED
        );
    });
    let pid = libc::pid_t::try_from(child.id()).unwrap();
    // SAFETY: signalling a child we spawned and have not yet reaped.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGINT) }, 0);
    let status = child.wait().unwrap();
    assert!(status.success(), "{status:?}");
}

#[test]
fn cli_autopilot_only_rejects_a_bad_connection_string() {
    let out = Command::new(env!("CARGO_BIN_EXE_socpilot"))
        .args(["sim", "--autopilot-only", "--listen", "carrier-pigeon:1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(69));
}
