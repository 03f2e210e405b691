//! `link::endpoint` on real loopback sockets and a pseudo-terminal: UDP and
//! TCP pairs, a TCP client that reconnects by itself when its server comes
//! back, garbage and MAVLink 1 on the wire, fan-out to two endpoints, a
//! serial port whose device disappears, signing, and a send queue that
//! never blocks. Ports are always 0 (learnt from the link); every wait is on
//! a received frame or a status change, under a deadline, never a sleep.

use std::future::Future;
use std::io::{Read, Write};
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use mavlink::dialects::common::{HEARTBEAT_DATA, MavAutopilot, MavMessage, MavType};
use mavlink::{MavlinkReader, SigningConfig, SigningData};
use socpilot::link::endpoint::{
    EndpointId, EndpointSpec, EndpointStatus, Link, LinkHandle, LinkOptions, LinkState, Received,
    Signing,
};
use socpilot::link::ids::{ComponentId, Identity, SystemId};
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

use crate::support;

const COMPANION: Identity = Identity::new(SystemId(1), ComponentId::ONBOARD_COMPUTER);
const AP: Identity = Identity::new(SystemId(1), ComponentId::AUTOPILOT);
const GCS: Identity = Identity::new(SystemId::GCS, ComponentId::MISSION_PLANNER);
const DEADLINE: Duration = Duration::from_secs(10);
const E0: EndpointId = EndpointId(0);
const E1: EndpointId = EndpointId(1);

async fn within<T>(what: &str, f: impl Future<Output = T>) -> T {
    tokio::time::timeout(DEADLINE, f)
        .await
        .unwrap_or_else(|_| panic!("timed out waiting for {what}"))
}

/// A running link and the means to stop it.
struct Running {
    handle: LinkHandle,
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<()>,
}

impl Running {
    fn start(specs: &[&str], options: LinkOptions) -> Self {
        let specs = specs.iter().map(|s| s.parse().unwrap()).collect();
        let (stop, stopped) = oneshot::channel::<()>();
        let (handle, task) = Link::spawn(specs, options, async {
            let _ = stopped.await;
        });
        Self {
            handle,
            stop: Some(stop),
            task,
        }
    }

    fn port(&self, id: EndpointId) -> u16 {
        self.handle.local_addr(id).expect("a bound listener").port()
    }

    async fn wait(
        &self,
        id: EndpointId,
        what: &str,
        f: impl FnMut(&EndpointStatus) -> bool,
    ) -> EndpointStatus {
        within(what, self.handle.wait_status(id, f)).await.unwrap()
    }

    /// The next frame from `from` (others are skipped: heartbeats of the
    /// other side, say).
    async fn recv_from(&mut self, from: Identity) -> Received {
        within(&format!("a frame from {from}"), async {
            loop {
                let r = self.handle.recv().await.expect("link still running");
                if from.sent(&r.header) {
                    return r;
                }
            }
        })
        .await
    }

    async fn shutdown(mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        within("the link to stop", &mut self.task).await.unwrap();
        // Nothing more arrives once stopped.
        assert!(within("recv to end", self.handle.recv()).await.is_none());
    }
}

fn quick() -> LinkOptions {
    LinkOptions {
        reconnect_min: Duration::from_millis(50),
        reconnect_max: Duration::from_millis(400),
        ..LinkOptions::default()
    }
}

fn heartbeat(mavtype: MavType, custom_mode: u32) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        ..HEARTBEAT_DATA::default()
    })
}

fn custom_mode(m: &MavMessage) -> Option<u32> {
    match m {
        MavMessage::HEARTBEAT(h) => Some(h.custom_mode),
        _ => None,
    }
}

fn v2(from: Identity, msg: &MavMessage) -> Vec<u8> {
    let mut b = Vec::new();
    mavlink::write_v2_msg(&mut b, from.header(), msg).unwrap();
    b
}

#[tokio::test]
async fn udpin_and_udpout_exchange_heartbeats_both_ways() {
    let mut a = Running::start(&["udpin:127.0.0.1:0"], quick());
    let port = a.port(E0);
    // udpin has nobody to send to yet, and says so.
    let s = a.handle.status().remove(0);
    assert_eq!((s.state, s.peer), (LinkState::AwaitingPeer, None));
    assert_eq!(
        a.handle
            .send(&AP.header(), &heartbeat(MavType::MAV_TYPE_QUADROTOR, 1)),
        0
    );
    assert_eq!(a.handle.status()[0].skipped_offline, 1);

    let mut b = Running::start(&[&format!("udpout:127.0.0.1:{port}")], quick());
    b.wait(E0, "udpout to be open", EndpointStatus::connected)
        .await;
    assert_eq!(
        b.handle.send(
            &COMPANION.header(),
            &heartbeat(MavType::MAV_TYPE_ONBOARD_CONTROLLER, 7)
        ),
        1
    );
    let got = a.recv_from(COMPANION).await;
    assert_eq!(got.endpoint, E0);
    assert_eq!((got.header.system_id, got.header.component_id), (1, 191));
    assert_eq!(custom_mode(&got.msg), Some(7));
    assert!(!got.signed);

    // Now udpin knows its peer and replies.
    let s = a
        .wait(E0, "udpin to learn its peer", EndpointStatus::connected)
        .await;
    assert!(s.peer.is_some());
    assert_eq!(
        a.handle
            .send(&AP.header(), &heartbeat(MavType::MAV_TYPE_QUADROTOR, 3)),
        1
    );
    let got = b.recv_from(AP).await;
    assert_eq!(custom_mode(&got.msg), Some(3));

    let (sa, sb) = (a.handle.status().remove(0), b.handle.status().remove(0));
    assert_eq!((sa.frames_in, sa.frames_out), (1, 1));
    assert_eq!((sb.frames_in, sb.frames_out), (1, 1));
    assert!(sa.last_frame_in.is_some());
    assert_eq!(sa.rejected, Default::default());
    a.shutdown().await;
    b.shutdown().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_client_reconnects_when_its_server_returns_on_the_same_port() {
    let mut server = Running::start(&["tcpin:127.0.0.1:0"], quick());
    let port = server.port(E0);
    let mut client = Running::start(&[&format!("tcpout:127.0.0.1:{port}")], quick());
    client
        .wait(E0, "the client to connect", EndpointStatus::connected)
        .await;
    client.handle.send(
        &COMPANION.header(),
        &heartbeat(MavType::MAV_TYPE_ONBOARD_CONTROLLER, 1),
    );
    assert_eq!(custom_mode(&server.recv_from(COMPANION).await.msg), Some(1));

    // The server goes away: the client notices, and keeps retrying (refused)
    // with a growing back-off.
    server.shutdown().await;
    let s = client
        .wait(E0, "the client to fail a few times", |s| s.failures >= 3)
        .await;
    assert!(!s.connected());
    assert!(s.last_error.is_some(), "{s:?}");
    assert_eq!(s.connects, 1);

    // It comes back on the same port; the client reconnects by itself.
    let back = Instant::now();
    let mut server = Running::start(&[&format!("tcpin:127.0.0.1:{port}")], quick());
    let s = client
        .wait(E0, "the client to reconnect", |s| {
            s.connected() && s.reconnects == 1
        })
        .await;
    let reconnected = back.elapsed();
    client.handle.send(
        &COMPANION.header(),
        &heartbeat(MavType::MAV_TYPE_ONBOARD_CONTROLLER, 2),
    );
    assert_eq!(custom_mode(&server.recv_from(COMPANION).await.msg), Some(2));
    let resumed = back.elapsed();
    server
        .wait(
            E0,
            "the server to see its client",
            EndpointStatus::connected,
        )
        .await;
    server
        .handle
        .send(&AP.header(), &heartbeat(MavType::MAV_TYPE_QUADROTOR, 9));
    assert_eq!(custom_mode(&client.recv_from(AP).await.msg), Some(9));
    eprintln!(
        "tcpout reconnect: {reconnected:?} after the server returned, traffic resumed after {resumed:?} \
         ({} failures during the outage)",
        s.failures
    );
    assert!(
        resumed < Duration::from_secs(2),
        "traffic resumed only after {resumed:?}"
    );
    client.shutdown().await;
    server.shutdown().await;
}

#[tokio::test]
async fn garbage_crc_failures_and_mavlink_1_are_skipped_and_counted() {
    let mut a = Running::start(&["udpin:127.0.0.1:0", "tcpin:127.0.0.1:0"], quick());
    let (udp_port, tcp_port) = (a.port(E0), a.port(E1));
    let garbage: Vec<u8> = (0..37u8).map(|i| i.wrapping_mul(7) % 0xF0).collect();
    let hb = heartbeat(MavType::MAV_TYPE_GCS, 5);
    let mut v1 = Vec::new();
    mavlink::write_v1_msg(&mut v1, GCS.header(), &hb).unwrap();
    let mut bad_crc = v2(GCS, &hb);
    let n = bad_crc.len();
    bad_crc[n - 1] ^= 0x55;
    let good = v2(GCS, &hb);

    // UDP: one datagram each.
    let peer = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = SocketAddr::from(([127, 0, 0, 1], udp_port));
    peer.send_to(&garbage, to).unwrap();
    peer.send_to(&v1, to).unwrap();
    let s = a
        .wait(E0, "the MAVLink 1 frame to be counted", |s| {
            s.rejected.mavlink1 == 1
        })
        .await;
    // Neither garbage nor a MAVLink 1 frame makes the sender our peer.
    assert_eq!((s.state, s.peer), (LinkState::AwaitingPeer, None));
    peer.send_to(&bad_crc, to).unwrap();
    peer.send_to(&good, to).unwrap();
    let got = a.recv_from(GCS).await;
    assert_eq!((got.endpoint, custom_mode(&got.msg)), (E0, Some(5)));
    let s = a.handle.status().remove(0);
    assert_eq!(s.frames_in, 1);
    assert_eq!(s.rejected.mavlink1, 1);
    assert_eq!(
        s.rejected.skipped_bytes,
        (garbage.len() + bad_crc.len()) as u64
    );
    assert_eq!(s.peer, Some(peer.local_addr().unwrap()));
    assert_eq!(s.failures, 0, "{s:?}");

    // TCP: everything in one stream, a good frame after it all.
    let mut stream = std::net::TcpStream::connect(("127.0.0.1", tcp_port)).unwrap();
    let mut all = garbage.clone();
    all.extend_from_slice(&v1);
    all.extend_from_slice(&bad_crc);
    all.extend_from_slice(&good);
    stream.write_all(&all).unwrap();
    let got = a.recv_from(GCS).await;
    assert_eq!((got.endpoint, custom_mode(&got.msg)), (E1, Some(5)));
    let s = a.handle.status().remove(1);
    assert_eq!((s.frames_in, s.rejected.mavlink1), (1, 1));
    assert_eq!(
        s.rejected.skipped_bytes,
        (garbage.len() + bad_crc.len()) as u64
    );
    assert!(s.connected());
    a.shutdown().await;
}

#[tokio::test]
async fn one_send_reaches_every_endpoint() {
    let mut udp_gcs = Running::start(&["udpin:127.0.0.1:0"], quick());
    let mut tcp_gcs = Running::start(&["tcpin:127.0.0.1:0"], quick());
    let companion = Running::start(
        &[
            &format!("udpout:127.0.0.1:{}", udp_gcs.port(E0)),
            &format!("tcpout:127.0.0.1:{}", tcp_gcs.port(E0)),
        ],
        quick(),
    );
    for id in [E0, E1] {
        companion
            .wait(id, "both endpoints open", EndpointStatus::connected)
            .await;
    }
    let hb = heartbeat(MavType::MAV_TYPE_ONBOARD_CONTROLLER, 42);
    assert_eq!(companion.handle.send(&COMPANION.header(), &hb), 2);
    let (a, b) = (
        udp_gcs.recv_from(COMPANION).await,
        tcp_gcs.recv_from(COMPANION).await,
    );
    assert_eq!(a.msg, hb);
    assert_eq!(b.msg, hb);
    // The same encoded frame: same sequence number on both.
    assert_eq!(a.header, b.header);
    for s in companion.handle.status() {
        assert_eq!(s.frames_out, 1, "{s:?}");
    }
    companion.shutdown().await;
    udp_gcs.shutdown().await;
    tcp_gcs.shutdown().await;
}

/// A pseudo-terminal whose slave only the endpoint holds: closing the
/// master makes the device disappear.
fn pty() -> (std::fs::File, String) {
    let (master, slave, path) = support::pty();
    drop(slave);
    (master, path)
}

#[tokio::test]
async fn serial_endpoint_over_a_pty_and_the_device_disappearing() {
    let (mut master, path) = pty();
    let mut link = Running::start(&[&format!("serial:{path}:115200")], quick());
    link.wait(E0, "the serial port to open", EndpointStatus::connected)
        .await;

    // Autopilot → companion.
    master
        .write_all(&v2(AP, &heartbeat(MavType::MAV_TYPE_QUADROTOR, 4)))
        .unwrap();
    let got = link.recv_from(AP).await;
    assert_eq!(custom_mode(&got.msg), Some(4));

    // Companion → autopilot, read on the master (blocking, off the runtime).
    let reader = master.try_clone().unwrap();
    let read = tokio::task::spawn_blocking(move || {
        let mut r = MavlinkReader::new(reader);
        r.read_any_message::<MavMessage>()
            .map(|(h, m)| (h.component_id, m))
    });
    link.handle.send(
        &COMPANION.header(),
        &heartbeat(MavType::MAV_TYPE_ONBOARD_CONTROLLER, 8),
    );
    let (component, msg) = within("the frame on the pty master", read)
        .await
        .unwrap()
        .unwrap();
    assert_eq!((component, custom_mode(&msg)), (191, Some(8)));

    // The device goes away: the endpoint reports it and keeps retrying
    // (the pty's path no longer exists), and the rest of the process runs on.
    drop(master);
    let s = link
        .wait(E0, "the loss to be reported", |s| {
            s.failures >= 1 && !s.connected()
        })
        .await;
    assert!(
        s.last_error.as_deref().is_some_and(|e| e.contains("lost")),
        "{s:?}"
    );
    let s = link
        .wait(E0, "failed reopen attempts", |s| s.failures >= 3)
        .await;
    assert!(
        matches!(s.state, LinkState::Backoff(_) | LinkState::Connecting),
        "{s:?}"
    );
    assert!(
        s.last_error
            .as_deref()
            .is_some_and(|e| e.contains("cannot open")),
        "{s:?}"
    );
    assert_eq!(s.connects, 1);
    link.shutdown().await;
    // Reading the master after the fact proves nothing more; the path is gone.
    assert!(
        std::fs::File::open(&path)
            .and_then(|mut f| f.read(&mut [0; 1]))
            .is_err()
    );
}

#[tokio::test]
async fn signing_enforced_drops_unsigned_and_forged_frames_and_signs_its_own() {
    let key = [0x5A; 32];
    let signing = Signing {
        key,
        link_id: 1,
        enforce: true,
    };
    let mut a = Running::start(
        &["udpin:127.0.0.1:0"],
        LinkOptions {
            signing: Some(signing),
            ..quick()
        },
    );
    let to = SocketAddr::from(([127, 0, 0, 1], a.port(E0)));
    let peer = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let signed_by = |k: [u8; 32], from: Identity, mode| {
        let sd = SigningData::from_config(SigningConfig::new(k, 2, true, false));
        let mut b = Vec::new();
        mavlink::write_v2_msg_signed(
            &mut b,
            from.header(),
            &heartbeat(MavType::MAV_TYPE_GCS, mode),
            Some(&sd),
        )
        .unwrap();
        b
    };
    let gcs2 = Identity::new(SystemId(254), ComponentId::MISSION_PLANNER);
    // Unsigned, then signed with the wrong key, then properly signed.
    peer.send_to(&v2(GCS, &heartbeat(MavType::MAV_TYPE_GCS, 1)), to)
        .unwrap();
    peer.send_to(&signed_by([0x11; 32], GCS, 2), to).unwrap();
    peer.send_to(&signed_by(key, gcs2, 3), to).unwrap();
    let got = within("the signed frame", a.handle.recv()).await.unwrap();
    assert_eq!(
        custom_mode(&got.msg),
        Some(3),
        "the first frame through must be the signed one"
    );
    assert!(got.signed);
    let s = a.handle.status().remove(0);
    assert_eq!(
        (s.rejected.unsigned, s.rejected.bad_signature, s.frames_in),
        (1, 1, 1)
    );

    // Replies are signed with the link's key.
    a.wait(
        E0,
        "the signed peer to be learnt",
        EndpointStatus::connected,
    )
    .await;
    a.handle.send(
        &COMPANION.header(),
        &heartbeat(MavType::MAV_TYPE_ONBOARD_CONTROLLER, 6),
    );
    let mut buf = [0u8; 512];
    // Not a blocking read: the endpoint's writer runs on this thread.
    peer.set_nonblocking(true).unwrap();
    let peer = tokio::net::UdpSocket::from_std(peer).unwrap();
    let (n, _) = within("the reply", peer.recv_from(&mut buf)).await.unwrap();
    let verifier = SigningData::from_config(SigningConfig::new(key, 0, false, false));
    let raw = MavlinkReader::new(&buf[..n])
        .read_any_raw_message_signed::<MavMessage>(Some(&verifier))
        .expect("a frame signed with the link's key");
    assert_eq!((raw.system_id(), raw.component_id()), (1, 191));
    assert_eq!(buf[2] & 0x01, 0x01, "incompatibility flag: signed");
    a.shutdown().await;
}

#[tokio::test]
async fn a_stalled_endpoint_never_blocks_send_and_drops_the_oldest() {
    let mut gcs = Running::start(&["tcpin:127.0.0.1:0"], quick());
    let companion = Running::start(
        &[&format!("tcpout:127.0.0.1:{}", gcs.port(E0))],
        LinkOptions {
            send_queue: 16,
            ..quick()
        },
    );
    companion
        .wait(E0, "the client to connect", EndpointStatus::connected)
        .await;
    // On this single-threaded runtime the endpoint's writer cannot run while
    // the loop sends: exactly what a stuck writer looks like to the caller.
    let started = Instant::now();
    for i in 0..1000 {
        assert_eq!(
            companion.handle.send(
                &COMPANION.header(),
                &heartbeat(MavType::MAV_TYPE_ONBOARD_CONTROLLER, i)
            ),
            1
        );
    }
    let took = started.elapsed();
    assert!(took < Duration::from_secs(1), "1000 sends took {took:?}");
    assert_eq!(companion.handle.status()[0].dropped, 1000 - 16);
    // The newest 16 go out, in order.
    for i in 1000 - 16..1000 {
        assert_eq!(custom_mode(&gcs.recv_from(COMPANION).await.msg), Some(i));
    }
    companion
        .wait(E0, "the frames to be written", |s| s.frames_out == 16)
        .await;
    companion.shutdown().await;
    gcs.shutdown().await;
}

#[tokio::test]
async fn bad_addresses_are_reported_and_retried_without_stopping_the_link() {
    // Nothing listens on the first; the second has no such device.
    let blocker = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let busy = blocker.local_addr().unwrap().port();
    drop(blocker);
    let mut link = Running::start(
        &[
            &format!("tcpout:127.0.0.1:{busy}"),
            "serial:/nonexistent/socpilot-tty:57600",
            "udpin:127.0.0.1:0",
        ],
        quick(),
    );
    for id in [E0, E1] {
        let s = link
            .wait(id, "repeated failures", |s| s.failures >= 2)
            .await;
        assert!(
            s.last_error
                .as_deref()
                .is_some_and(|e| e.contains("cannot open")),
            "{s:?}"
        );
    }
    // The healthy endpoint works meanwhile.
    let peer = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    peer.send_to(
        &v2(GCS, &heartbeat(MavType::MAV_TYPE_GCS, 1)),
        ("127.0.0.1", link.port(EndpointId(2))),
    )
    .unwrap();
    assert_eq!(link.recv_from(GCS).await.endpoint, EndpointId(2));
    let spec: EndpointSpec = "serial:/nonexistent/socpilot-tty:57600".parse().unwrap();
    assert_eq!(link.handle.status()[1].spec, spec);
    link.shutdown().await;
}
