//! MAVLink 2 signing end to end: the daemon and the fake autopilot sharing
//! a key over loopback UDP. A signed vehicle is flown; an autopilot that
//! sends unsigned or wrongly signed frames is not heard (no heartbeat, no
//! override); captured signed frames replayed later are refused, in the
//! same run and after a restart; the daemon's signature timestamps never go
//! back, across a kill and restarts with the wall clock stepped back.
//! Rejections are counted through the link status the daemon reports.

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use socpilot::config::Settings;
use socpilot::control::ThrustMode;
use socpilot::daemon::service::{Observation, Runtime};
use socpilot::link::endpoint::{Rejected, Signing};
use socpilot::sim::autopilot::ThrottleSource;
use tokio::sync::watch;

use crate::support::{self, Autopilot};

const KEY: [u8; 32] = [
    0x3c, 0x91, 0x07, 0xe2, 0x5a, 0x44, 0xb8, 0x19, 0xd0, 0x6f, 0x2b, 0x83, 0x7e, 0x11, 0xc5, 0x9a,
    0x48, 0x02, 0xf7, 0x6d, 0xa1, 0x3e, 0x95, 0x28, 0xbc, 0x57, 0x0e, 0xd4, 0x63, 0x8f, 0x1a, 0xe9,
];

fn key_file(dir: &Path) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let path = dir.join("signing.key");
    std::fs::write(&path, KEY).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).unwrap();
    path
}

/// The daemon in RC mode, signing with [`KEY`] on link 1, enforcing, its
/// state (and signing timestamp) in `dir`.
fn settings(endpoints: Vec<String>, dir: &Path) -> Settings {
    let mut s = support::settings(ThrustMode::Rc, endpoints);
    s.config.mavlink.heartbeat_timeout_ms = 1000;
    s.config.mavlink.signing.key_file = Some(key_file(dir));
    s.config.mavlink.signing.link_id = 1;
    s.config.mavlink.signing.enforce = true;
    s.config.persistence.state_file = Some(dir.join("state.json"));
    s
}

fn signing(key: [u8; 32]) -> Signing {
    Signing {
        key,
        link_id: 2,
        enforce: true,
    }
}

/// The fake autopilot on a bound udpin socket, accepting RC overrides
/// from system 1, optionally signing.
fn autopilot(rt: &tokio::runtime::Runtime, signing: Option<Signing>) -> Autopilot {
    let mut endpoint = support::hexarotor(support::copter(1));
    if let Some(s) = signing {
        endpoint = endpoint.with_signing(s);
    }
    Autopilot::spawn(rt, support::udpin(), endpoint)
}

/// What the daemon's observer has told so far.
#[derive(Debug, Clone, Default)]
struct Seen {
    engaged: bool,
    ever_engaged: bool,
    rejected: Vec<Rejected>,
}

/// The daemon in-process and what its observer has told.
struct Daemon {
    seen: watch::Receiver<Seen>,
    daemon: support::Daemon,
}

/// The daemon with `s`, its wall clock `wall_offset_s` off the real one.
fn daemon(rt: &tokio::runtime::Runtime, s: Settings, wall_offset_s: Option<f64>) -> Daemon {
    let (observer, seen) = support::observe(rt, |s: &mut Seen, o| match o {
        Observation::Tick { engaged, .. } => {
            s.engaged = engaged;
            s.ever_engaged |= engaged;
        }
        Observation::LinkRejected { endpoint, rejected } => {
            if s.rejected.len() <= endpoint {
                s.rejected.resize(endpoint + 1, Rejected::default());
            }
            s.rejected[endpoint] = rejected;
        }
        _ => {}
    });
    let wall_clock = wall_offset_s.map(|off| {
        Arc::new(move || {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_secs_f64()
                + off
        }) as socpilot::link::sign_clock::WallClock
    });
    let daemon = support::start_daemon_in(
        rt,
        s,
        Runtime {
            observer: Some(observer),
            wall_clock,
            ..Default::default()
        },
    );
    Daemon { seen, daemon }
}

impl Daemon {
    /// Waits (at most `within`) for the observer to satisfy `f`.
    fn wait(
        &mut self,
        rt: &tokio::runtime::Runtime,
        what: &str,
        within: Duration,
        f: impl FnMut(&Seen) -> bool,
    ) -> Seen {
        let mut rx = self.seen.clone();
        let got = rt.block_on(async {
            tokio::time::timeout(within, rx.wait_for(f))
                .await
                .map(|r| r.map(|s| s.clone()))
        });
        match got {
            Ok(Ok(s)) => s,
            _ => panic!("timed out waiting for {what}: {:?}", *self.seen.borrow()),
        }
    }

    fn rejected(&self, endpoint: usize) -> Rejected {
        self.seen
            .borrow()
            .rejected
            .get(endpoint)
            .copied()
            .unwrap_or_default()
    }

    fn shutdown(self, rt: &tokio::runtime::Runtime) {
        self.daemon.stop(rt);
    }
}

/// A UDP relay between the daemon (udpout to it) and the autopilot, which
/// records what the autopilot sends and can cut it off.
struct Proxy {
    socket: UdpSocket,
    daemon: Arc<Mutex<Option<SocketAddr>>>,
    captured: Arc<Mutex<Vec<Vec<u8>>>>,
    cut: Arc<AtomicBool>,
}

impl Proxy {
    fn start(autopilot: SocketAddr) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let daemon = Arc::new(Mutex::new(None));
        let captured = Arc::new(Mutex::new(Vec::new()));
        let cut = Arc::new(AtomicBool::new(false));
        let (s, d, c, k) = (
            socket.try_clone().unwrap(),
            daemon.clone(),
            captured.clone(),
            cut.clone(),
        );
        std::thread::spawn(move || {
            let mut buf = [0u8; 2048];
            loop {
                let Ok((n, from)) = s.recv_from(&mut buf) else {
                    if Arc::strong_count(&d) == 1 {
                        return;
                    }
                    continue;
                };
                if from == autopilot {
                    if k.load(Ordering::SeqCst) {
                        continue;
                    }
                    c.lock().unwrap().push(buf[..n].to_vec());
                    if let Some(to) = *d.lock().unwrap() {
                        let _ = s.send_to(&buf[..n], to);
                    }
                } else {
                    *d.lock().unwrap() = Some(from);
                    if !k.load(Ordering::SeqCst) {
                        let _ = s.send_to(&buf[..n], autopilot);
                    }
                }
            }
        });
        Self {
            socket,
            daemon,
            captured,
            cut,
        }
    }

    fn endpoint(&self) -> String {
        format!("udpout:{}", self.socket.local_addr().unwrap())
    }

    /// Sends every captured datagram to the daemon again.
    fn replay(&self) -> usize {
        let to = self.daemon.lock().unwrap().expect("the daemon has sent");
        let frames = self.captured.lock().unwrap().clone();
        for f in &frames {
            self.socket.send_to(f, to).unwrap();
        }
        frames.len()
    }
}

#[test]
fn a_signed_vehicle_is_flown_and_replayed_frames_are_refused() {
    let rt = support::runtime();
    let dir = tempfile::tempdir().unwrap();
    let ap = autopilot(&rt, Some(signing(KEY)));
    let proxy = Proxy::start(ap.addr());
    let mut d = daemon(&rt, settings(vec![proxy.endpoint()], dir.path()), None);
    ap.arm_stabilize();
    d.wait(&rt, "the override", Duration::from_secs(10), |s| s.engaged);
    // The autopilot flies on socpilot's signed RC override.
    let mut status = ap.status.clone();
    rt.block_on(async {
        tokio::time::timeout(
            Duration::from_secs(5),
            status.wait_for(|s| s.source == ThrottleSource::RcOverride),
        )
        .await
        .expect("the autopilot takes the signed override")
        .map(|_| ())
    })
    .unwrap();
    assert_eq!(d.rejected(0).bad_signature, 0);

    // The autopilot goes silent: the override stops.
    proxy.cut.store(true, Ordering::SeqCst);
    d.wait(&rt, "the release", Duration::from_secs(5), |s| !s.engaged);
    // Everything it sent while armed, replayed: refused, no override.
    let before = d.rejected(0).replayed;
    let sent = proxy.replay();
    let armed_heartbeats = proxy
        .captured
        .lock()
        .unwrap()
        .iter()
        .filter(|f| {
            use mavlink::dialects::common::{MavMessage, MavModeFlag};
            let mut r = mavlink::MavlinkReader::new(&f[..]);
            matches!(r.read_any_message::<MavMessage>(), Ok((_, MavMessage::HEARTBEAT(h)))
                if h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED))
        })
        .count();
    assert!(
        armed_heartbeats >= 1,
        "{sent} frames captured, no armed heartbeat"
    );
    let seen = d.wait(&rt, "the replays counted", Duration::from_secs(5), |s| {
        s.rejected
            .first()
            .is_some_and(|r| r.replayed >= before + sent as u64)
    });
    assert!(!seen.engaged);
    assert_eq!(
        seen.rejected[0].bad_signature, 0,
        "replays are genuine frames"
    );
    std::thread::sleep(Duration::from_millis(500));
    assert!(!d.seen.borrow().engaged, "engaged on a replayed heartbeat");
    d.shutdown(&rt);

    // Two minutes later (the wall clock says), a restarted daemon has no
    // memory of the streams: the capture is refused as over a minute old.
    *proxy.daemon.lock().unwrap() = None;
    let mut d = daemon(
        &rt,
        settings(vec![proxy.endpoint()], dir.path()),
        Some(120.0),
    );
    // The restarted daemon must send first for the relay to know it.
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while proxy.daemon.lock().unwrap().is_none() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(300));
    let sent = proxy.replay();
    let seen = d.wait(&rt, "stale replays counted", Duration::from_secs(5), |s| {
        s.rejected
            .first()
            .is_some_and(|r| r.replayed >= sent as u64)
    });
    assert_eq!(
        seen.rejected[0].unsigned + seen.rejected[0].bad_signature,
        0
    );
    std::thread::sleep(Duration::from_millis(500));
    assert!(!d.seen.borrow().ever_engaged, "engaged on an old capture");
    d.shutdown(&rt);
}

/// An autopilot the daemon cannot verify: no heartbeat is heard, so no
/// override, however long it heartbeats armed.
fn unheard_autopilot(ap_signing: Option<Signing>, count: fn(&Rejected) -> u64) {
    let rt = support::runtime();
    let dir = tempfile::tempdir().unwrap();
    let ap = autopilot(&rt, ap_signing);
    ap.arm_stabilize();
    let gcs = support::Gcs::new();
    let mut d = daemon(
        &rt,
        settings(vec![ap.endpoint(), gcs.endpoint()], dir.path()),
        None,
    );
    // Armed heartbeats arrive at 1 Hz among 10 Hz telemetry: wait for a
    // few seconds' worth to be refused.
    let seen = d.wait(&rt, "refused frames", Duration::from_secs(10), |s| {
        s.rejected.first().is_some_and(|r| count(r) >= 20)
    });
    assert!(!seen.ever_engaged);
    assert!(
        gcs.wait_for(Duration::from_secs(2), |_, m| matches!(
            m,
            mavlink::dialects::common::MavMessage::RC_CHANNELS_OVERRIDE(_)
        ))
        .is_none(),
        "an override for an autopilot that was never verified"
    );
    assert!(!d.seen.borrow().ever_engaged);
    assert_ne!(ap.status.borrow().source, ThrottleSource::RcOverride);
    d.shutdown(&rt);
}

#[test]
fn an_unsigned_autopilot_is_not_heard() {
    unheard_autopilot(None, |r| r.unsigned);
}

#[test]
fn a_wrongly_signed_autopilot_is_not_heard() {
    let mut other = KEY;
    other[0] ^= 0x80;
    unheard_autopilot(Some(signing(other)), |r| r.bad_signature);
}

/// The signature timestamps of the daemon's frames reaching `gcs`.
fn timestamps(gcs: &support::Gcs, n: usize) -> Vec<u64> {
    let mut out = Vec::new();
    let mut buf = [0u8; 2048];
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while out.len() < n && std::time::Instant::now() < deadline {
        let Ok(len) = gcs.socket.recv(&mut buf) else {
            continue;
        };
        let mut r = mavlink::MavlinkReader::new(&buf[..len]);
        while let Ok(raw) = r.read_any_raw_message::<mavlink::dialects::common::MavMessage>() {
            if let mavlink::MAVLinkMessageRaw::V2(v2) = raw {
                assert_ne!(v2.incompatibility_flags() & 1, 0, "an unsigned frame");
                out.push(v2.signature_timestamp());
            }
        }
    }
    assert!(out.len() >= n, "only {} signed frames", out.len());
    out
}

#[test]
fn signature_timestamps_never_go_back_across_kills_and_clock_steps() {
    let rt = support::runtime();
    let dir = tempfile::tempdir().unwrap();
    let mut last = 0;
    // Real time; then an hour back (NTP step); then 1970 (no RTC, no NTP).
    for (run, offset) in [0.0, -3600.0, -1.8e9].into_iter().enumerate() {
        let gcs = support::Gcs::new();
        let d = daemon(
            &rt,
            settings(vec![gcs.endpoint()], dir.path()),
            Some(offset),
        );
        let ts = timestamps(&gcs, 6);
        assert!(ts.windows(2).all(|w| w[1] > w[0]), "run {run}: {ts:?}");
        assert!(ts[0] > last, "run {run} starts at {} <= {last}", ts[0]);
        last = *ts.last().unwrap();
        // Killed: no shutdown step at all.
        d.daemon.kill(&rt);
    }
    let stored =
        socpilot::link::sign_clock::load_reservation(&dir.path().join("signing-timestamp"))
            .unwrap()
            .expect("the reservation is kept beside the state file");
    assert!(stored >= last);
}

#[test]
fn the_fake_autopilot_command_signs_with_the_key_file() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let key = key_file(dir.path());
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_socpilot"))
        .args(["sim", "--autopilot-only", "--listen", "udpin:127.0.0.1:0"])
        .arg("--signing-key")
        .arg(&key)
        .args(["--signing-link-id", "5"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr: SocketAddr = line
        .split_whitespace()
        .find_map(|w| w.strip_prefix("udpin:"))
        .and_then(|a| a.trim_end_matches(';').parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    // A signed heartbeat from the companion makes it reply to us.
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let setup = Signing {
        key: KEY,
        link_id: 1,
        enforce: true,
    };
    let mut hello = Vec::new();
    let me = socpilot::link::ids::Identity::new(
        socpilot::link::ids::SystemId(1),
        socpilot::link::ids::ComponentId::ONBOARD_COMPUTER,
    );
    mavlink::write_v2_msg_signed(
        &mut hello,
        me.header(),
        &socpilot::link::telemetry::heartbeat(
            socpilot::link::telemetry::ComponentKind::OnboardComputer,
        ),
        Some(&setup.data()),
    )
    .unwrap();
    sock.send_to(&hello, addr).unwrap();
    let mut verifier = socpilot::link::signing::Verifier::new(&setup);
    let mut wrong = socpilot::link::signing::Verifier::new(&Signing {
        key: [1; 32],
        ..setup.clone()
    });
    let (mut verified, mut buf) = (0, [0u8; 2048]);
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while verified < 5 && std::time::Instant::now() < deadline {
        let Ok(n) = sock.recv(&mut buf) else { continue };
        let mut r = mavlink::MavlinkReader::new(&buf[..n]);
        while let Ok(mavlink::MAVLinkMessageRaw::V2(raw)) =
            r.read_any_raw_message::<mavlink::dialects::common::MavMessage>()
        {
            assert_eq!(raw.signature_link_id(), 5);
            assert!(
                verifier.verify(&raw, 0).unwrap().is_some(),
                "does not verify"
            );
            assert!(wrong.verify(&raw, 0).is_err());
            verified += 1;
        }
    }
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let status = child.wait().unwrap();
    assert!(
        verified >= 5,
        "{verified} signed frames from the fake autopilot"
    );
    assert!(status.success(), "{status:?}");
}
