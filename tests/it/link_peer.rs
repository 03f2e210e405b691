//! A `udpin` endpoint replies to the sender of the latest accepted frame;
//! with `udp_peer_systems` (the daemon passes its own system and its
//! command systems), a stranger's datagram is still received but cannot
//! redirect what the link sends (the thrust commands) to itself.

use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};
use socpilot::link::endpoint::{EndpointId, EndpointSpec, Link, LinkHandle, LinkOptions};
use socpilot::link::ids::{ComponentId, Identity, SystemId};

/// A link with one `udpin` endpoint on a free loopback port: the link, the
/// address to send to, its stop and its task.
fn udpin(
    options: LinkOptions,
) -> (
    LinkHandle,
    SocketAddr,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<()>,
) {
    let (stop, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let (link, task) = Link::spawn(
        vec![EndpointSpec::parse("udpin:127.0.0.1:0").unwrap()],
        options,
        async move {
            let _ = stop_rx.await;
        },
    );
    let to = SocketAddr::from((
        [127, 0, 0, 1],
        link.local_addr(EndpointId(0)).unwrap().port(),
    ));
    (link, to, stop, task)
}

fn peer() -> UdpSocket {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(300)))
        .unwrap();
    s
}

fn heartbeat_from(system: u8) -> Vec<u8> {
    let mut b = Vec::new();
    let who = Identity::new(SystemId(system), ComponentId::AUTOPILOT);
    mavlink::write_v2_msg(
        &mut b,
        who.header(),
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
    )
    .unwrap();
    b
}

/// Sends a heartbeat of `system` from `who` and waits until the link has
/// received it.
async fn hello(link: &mut LinkHandle, to: SocketAddr, who: &UdpSocket, system: u8) {
    who.send_to(&heartbeat_from(system), to).unwrap();
    let got = tokio::time::timeout(Duration::from_secs(3), link.recv())
        .await
        .expect("the frame is received")
        .unwrap();
    assert_eq!(got.header.system_id, u32::from(system));
}

/// Whether `s` receives a datagram (blocking read on a worker thread).
async fn receives(s: &UdpSocket) -> bool {
    let s = s.try_clone().unwrap();
    tokio::task::spawn_blocking(move || {
        let mut buf = [0u8; 512];
        s.recv(&mut buf).is_ok_and(|n| n > 0)
    })
    .await
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stranger_cannot_take_over_a_udpin_reply_address() {
    let (mut link, to, stop, task) = udpin(LinkOptions {
        udp_peer_systems: Some(vec![1, 255]),
        ..LinkOptions::default()
    });
    let companion = Identity::new(SystemId(1), ComponentId::ONBOARD_COMPUTER).header();
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    let (autopilot, stranger, gcs) = (peer(), peer(), peer());

    // The vehicle's autopilot becomes the peer.
    hello(&mut link, to, &autopilot, 1).await;
    link.send(&companion, &hb);
    assert!(receives(&autopilot).await, "the autopilot gets the reply");
    // A stranger's frame is received (the daemon ignores it), but what the
    // link sends still goes to the autopilot, not to the stranger.
    hello(&mut link, to, &stranger, 42).await;
    link.send(&companion, &hb);
    assert!(receives(&autopilot).await, "redirected by system 42");
    assert!(!receives(&stranger).await, "the stranger got a frame");
    // An allowed ground station may take over (as before).
    hello(&mut link, to, &gcs, 255).await;
    link.send(&companion, &hb);
    assert!(receives(&gcs).await);
    drop(stop);
    let _ = task.await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_filter_any_accepted_frame_leads() {
    let (mut link, to, stop, task) = udpin(LinkOptions::default());
    let companion = Identity::new(SystemId(1), ComponentId::ONBOARD_COMPUTER).header();
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
    let (a, b) = (peer(), peer());
    hello(&mut link, to, &a, 1).await;
    hello(&mut link, to, &b, 42).await;
    link.send(&companion, &hb);
    assert!(receives(&b).await);
    drop(stop);
    let _ = task.await;
}
