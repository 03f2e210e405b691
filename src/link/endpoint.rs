//! MAVLink endpoints that keep themselves open.
//!
//! A companion computer's links are not reliable: the serial cable to the
//! autopilot is unplugged, a USB adapter re-enumerates, a ground station
//! restarts, a TCP peer vanishes. The daemon must keep sampling and
//! commanding through all of it. Here each endpoint, given as a connection
//! string ([`EndpointSpec`]: `udpin:`, `udpout:`, `tcpin:`, `tcpout:`,
//! `serial:PATH:BAUD`, as in rust-mavlink and mavlink-server), runs in its
//! own task that opens it, and after any failure logs it with the endpoint
//! named, waits with bounded exponential back-off and opens it again, until
//! the link is shut down. [`Link::spawn`] starts them and returns a
//! [`LinkHandle`]:
//!
//! - [`LinkHandle::send`] encodes a frame once and queues it for every
//!   endpoint that can send. It never blocks: each endpoint has a bounded
//!   queue that drops its oldest frame when full, so a slow or dead link
//!   cannot stall the control loop (the drops are counted).
//! - [`LinkHandle::recv`] yields the frames of all endpoints, merged, with
//!   the endpoint each came from.
//! - [`LinkHandle::status`] reports per endpoint: state, connections,
//!   failures and the last error, frames in and out, drops and rejected
//!   input, and [`LinkHandle::wait_status`] lets tests (and the daemon's
//!   readiness) wait on a change rather than sleep.
//!
//! # Why not rust-mavlink's `AsyncConnection`
//! The transports are the same tokio sockets and tokio-serial ports
//! rust-mavlink opens, and frames are cut and CRC-checked by rust-mavlink's
//! own [`AsyncMavlinkReader`]; frames are encoded by it too, and signed and
//! verified with its SHA-256-48 by [`crate::link::signing`], whose
//! timestamps come from a [`SigningClock`] that survives restarts and
//! clock steps (rust-mavlink's `SigningData` follows the wall clock only
//! and cannot be seeded). The connection object on top
//! is not used because it hides what a daemon has to report and act on
//! (rust-mavlink 0.21, verified in its source):
//! - it silently skips MAVLink 1 frames, unsigned frames and bad
//!   signatures, so none of them can be counted;
//! - `recv()` on UDP and on serial retries every I/O error internally, so a
//!   pty or USB adapter that is gone (EIO) makes it spin instead of
//!   failing, and a `udpin` connection cannot tell whether it has a peer
//!   (`send` just returns `Ok(0)`);
//! - a `udpin` reply address is taken from any datagram, even garbage or an
//!   unsigned frame on a signed link; here only an accepted frame sets it.
//!
//! # What counts as what
//! - MAVLink 2 only: MAVLink 1 frames are rejected and counted (signing
//!   needs MAVLink 2, and both ArduPilot and PX4 speak it).
//! - Garbage, CRC failures and unknown message ids are skipped by the frame
//!   decoder and show up as [`Rejected::skipped_bytes`].
//! - With [`Signing::enforce`], unsigned frames are rejected
//!   ([`Rejected::unsigned`]); with signing configured, a signed frame whose
//!   signature is wrong is always rejected ([`Rejected::bad_signature`]), one
//!   correctly signed but replayed (its timestamp not after the last of its
//!   stream, or a new stream's over a minute behind local time) too
//!   ([`Rejected::replayed`]), and outgoing frames are signed. With no
//!   signing configured, signed frames are accepted unverified (there is no
//!   key to check them with), as rust-mavlink does.
//! - `udpin` sends nothing until a peer's frame arrives: until then the
//!   endpoint is [`LinkState::AwaitingPeer`] and frames offered to it are
//!   counted in [`EndpointStatus::skipped_offline`], not pretended sent.
//!   Replies go to the sender of the latest accepted frame.
//! - UDP has no connection to lose: a UDP endpoint is "connected" as soon
//!   as it can send, and a silent peer is visible only as an old
//!   [`EndpointStatus::last_frame_in`]; the daemon's heartbeat timeouts
//!   decide what silence means.

use std::collections::{HashMap, VecDeque};
use std::fmt;
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::str::FromStr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::task::{Context, Poll};
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{
    AsyncMavlinkReader, MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message,
    write_v2_msg,
};
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::{Notify, mpsc, watch};
use tokio::task::JoinHandle;
use tokio::time::Instant;

// ---------------------------------------------------------------------------
// Connection strings
// ---------------------------------------------------------------------------

/// A network address as written in a connection string: a host name or IP
/// literal (IPv6 without its brackets) and a port. Names are resolved when
/// the endpoint is opened, so a ground station's name that resolves later
/// still works.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct HostPort {
    pub host: String,
    pub port: u16,
}

impl fmt::Display for HostPort {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.host.contains(':') {
            write!(f, "[{}]:{}", self.host, self.port)
        } else {
            write!(f, "{}:{}", self.host, self.port)
        }
    }
}

/// Where and how to talk MAVLink, parsed from a connection string. The same
/// strings as rust-mavlink, MAVProxy and mavlink-server use, so a config can
/// be copied between them; [`Display`](fmt::Display) gives the string back.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum EndpointSpec {
    /// `udpin:HOST:PORT`: listen on a UDP port; replies go to the sender of
    /// the latest accepted frame, nothing is sent before the first.
    /// Port 0 binds a free port ([`LinkHandle::local_addr`] tells which).
    UdpIn(HostPort),
    /// `udpout:HOST:PORT`: send to a UDP address (a ground station) from a
    /// free local port, and receive its replies.
    UdpOut(HostPort),
    /// `tcpin:HOST:PORT`: a TCP server; one client at a time, a newer client
    /// replaces the current one (a restarted ground station reconnects
    /// before its old connection has timed out). Port 0 as for `udpin`.
    TcpIn(HostPort),
    /// `tcpout:HOST:PORT`: a TCP client (e.g. to SITL on 5760).
    TcpOut(HostPort),
    /// `serial:PATH:BAUD`: a serial port, 8N1 without flow control.
    Serial { path: String, baud: u32 },
}

/// Why a connection string was refused: the string itself and what is wrong
/// with it, so a config error names the offending value.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("MAVLink endpoint {spec:?}: {problem}")]
pub struct SpecError {
    pub spec: String,
    pub problem: SpecProblem,
}

/// What is wrong with a connection string.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SpecProblem {
    #[error("no scheme; expected udpin:, udpout:, tcpin:, tcpout: or serial:")]
    MissingScheme,
    #[error("unknown scheme {0:?}; expected udpin, udpout, tcpin, tcpout or serial")]
    UnknownScheme(String),
    #[error("{0:?} is not HOST:PORT")]
    NotHostPort(String),
    #[error("the host is empty")]
    EmptyHost,
    #[error("IPv6 address {0:?} needs brackets, as in [::1]:14550")]
    UnbracketedIpv6(String),
    #[error("port {0:?} is not a number from 0 to 65535")]
    BadPort(String),
    #[error("port 0 means \"any free port\", which only a listener (udpin, tcpin) can use")]
    ZeroPortToConnect,
    #[error("a serial endpoint is serial:PATH:BAUD (e.g. serial:/dev/ttyAMA0:921600)")]
    MissingBaud,
    #[error("the serial device path is empty")]
    EmptyPath,
    #[error("baud rate {0:?} is not a whole number above 0")]
    BadBaud(String),
}

impl EndpointSpec {
    /// Parses a connection string (see the variants for the forms).
    pub fn parse(spec: &str) -> Result<Self, SpecError> {
        let err = |problem| SpecError {
            spec: spec.to_string(),
            problem,
        };
        let (scheme, rest) = spec
            .split_once(':')
            .ok_or_else(|| err(SpecProblem::MissingScheme))?;
        let host_port = |listener: bool| -> Result<HostPort, SpecError> {
            let hp = parse_host_port(rest).map_err(err)?;
            if hp.port == 0 && !listener {
                return Err(err(SpecProblem::ZeroPortToConnect));
            }
            Ok(hp)
        };
        match scheme {
            "udpin" => Ok(Self::UdpIn(host_port(true)?)),
            "udpout" => Ok(Self::UdpOut(host_port(false)?)),
            "tcpin" => Ok(Self::TcpIn(host_port(true)?)),
            "tcpout" => Ok(Self::TcpOut(host_port(false)?)),
            "serial" => {
                let (path, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| err(SpecProblem::MissingBaud))?;
                if path.is_empty() {
                    return Err(err(SpecProblem::EmptyPath));
                }
                let baud = match baud.parse::<u32>() {
                    Ok(b) if b > 0 => b,
                    _ => return Err(err(SpecProblem::BadBaud(baud.to_string()))),
                };
                Ok(Self::Serial {
                    path: path.to_string(),
                    baud,
                })
            }
            other => Err(err(SpecProblem::UnknownScheme(other.to_string()))),
        }
    }

    /// The scheme: `udpin`, `udpout`, `tcpin`, `tcpout` or `serial`.
    pub fn scheme(&self) -> &'static str {
        match self {
            Self::UdpIn(_) => "udpin",
            Self::UdpOut(_) => "udpout",
            Self::TcpIn(_) => "tcpin",
            Self::TcpOut(_) => "tcpout",
            Self::Serial { .. } => "serial",
        }
    }

    /// Whether this endpoint waits for its peer (`udpin`, `tcpin`) rather
    /// than reaching out.
    pub fn is_listener(&self) -> bool {
        matches!(self, Self::UdpIn(_) | Self::TcpIn(_))
    }

    /// Binds a `udpin` address now (so a bad address fails early and port 0
    /// becomes a known port). `None` for any other kind. Shared with the
    /// fake autopilot's endpoint.
    pub fn bind_udp(&self) -> Option<io::Result<std::net::UdpSocket>> {
        match self {
            Self::UdpIn(hp) => Some(std::net::UdpSocket::bind(hp.to_string())),
            _ => None,
        }
    }

    /// Binds a `tcpin` address now; `None` for any other kind.
    pub fn bind_tcp(&self) -> Option<io::Result<std::net::TcpListener>> {
        match self {
            Self::TcpIn(hp) => Some(std::net::TcpListener::bind(hp.to_string())),
            _ => None,
        }
    }
}

fn parse_host_port(s: &str) -> Result<HostPort, SpecProblem> {
    let (host, port) = if let Some(rest) = s.strip_prefix('[') {
        let (host, after) = rest
            .split_once(']')
            .ok_or_else(|| SpecProblem::NotHostPort(s.to_string()))?;
        let port = after
            .strip_prefix(':')
            .ok_or_else(|| SpecProblem::NotHostPort(s.to_string()))?;
        (host, port)
    } else {
        let (host, port) = s
            .rsplit_once(':')
            .ok_or_else(|| SpecProblem::NotHostPort(s.to_string()))?;
        if host.contains(':') {
            return Err(SpecProblem::UnbracketedIpv6(host.to_string()));
        }
        (host, port)
    };
    if host.is_empty() {
        return Err(SpecProblem::EmptyHost);
    }
    let port = port
        .parse::<u16>()
        .map_err(|_| SpecProblem::BadPort(port.to_string()))?;
    Ok(HostPort {
        host: host.to_string(),
        port,
    })
}

impl FromStr for EndpointSpec {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s)
    }
}

impl fmt::Display for EndpointSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UdpIn(hp) | Self::UdpOut(hp) | Self::TcpIn(hp) | Self::TcpOut(hp) => {
                write!(f, "{}:{hp}", self.scheme())
            }
            Self::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

impl serde::Serialize for EndpointSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for EndpointSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        Self::parse(&s).map_err(serde::de::Error::custom)
    }
}

// ---------------------------------------------------------------------------
// Options and status
// ---------------------------------------------------------------------------

use crate::link::sign_clock::{SigningClock, system_wall_clock};
/// MAVLink 2 message signing for every endpoint of a link: the setup
/// loaded from the key file (one type for the config, the loader and the
/// link).
pub use crate::link::signing::SigningSetup as Signing;
use crate::link::signing::{Refusal, Verifier, sign_frame};

/// How a [`Link`] behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkOptions {
    /// Signing for all endpoints; `None`: send unsigned, accept anything.
    pub signing: Option<Signing>,
    /// Where signature timestamps come from and are kept (the daemon's has
    /// a file, see [`crate::link::sign_clock`]); `None`: the system wall
    /// clock, nothing kept.
    pub signing_clock: Option<Arc<SigningClock>>,
    /// On `udpin` endpoints, only frames from these system ids may make
    /// their sender the reply address; `None`: any accepted frame does.
    /// The daemon gives its own system and its command systems, so a
    /// stranger's datagram cannot redirect its thrust commands.
    pub udp_peer_systems: Option<Vec<u8>>,
    /// First wait after a failure (at least 1 ms). Default 250 ms.
    pub reconnect_min: Duration,
    /// Longest wait: the back-off doubles up to it (raised to
    /// `reconnect_min` if below). Default 5 s.
    pub reconnect_max: Duration,
    /// Frames queued per endpoint before the oldest is dropped (at least 1).
    /// Default 256.
    pub send_queue: usize,
}

impl Default for LinkOptions {
    fn default() -> Self {
        Self {
            signing: None,
            signing_clock: None,
            udp_peer_systems: None,
            reconnect_min: Duration::from_millis(250),
            reconnect_max: Duration::from_secs(5),
            send_queue: 256,
        }
    }
}

/// One endpoint of a link: its index in the list given to [`Link::spawn`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct EndpointId(pub usize);

impl fmt::Display for EndpointId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "endpoint #{}", self.0)
    }
}

/// Where an endpoint is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkState {
    /// Opening: binding, connecting, opening the serial port.
    Connecting,
    /// A listener (`udpin`, `tcpin`) waiting for its peer: it receives (UDP)
    /// but cannot send yet.
    AwaitingPeer,
    /// Open and able to send.
    Connected,
    /// Failed; reopening after this wait.
    Backoff(Duration),
    /// Shut down.
    Stopped,
}

/// Incoming data an endpoint skipped. Never fatal: a noisy radio must not
/// take the link down.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rejected {
    /// Bytes received that were not part of a decoded frame: line noise,
    /// frames failing their CRC, unknown message ids. (A frame still
    /// arriving is included until it is complete.)
    pub skipped_bytes: u64,
    /// MAVLink 1 frames (this link speaks MAVLink 2 only).
    pub mavlink1: u64,
    /// Unsigned frames while signing is enforced.
    pub unsigned: u64,
    /// Signed frames with a wrong signature (another key, tampering).
    pub bad_signature: u64,
    /// Correctly signed frames refused for their timestamp: not newer than
    /// the last of their stream, or a new stream's over a minute old.
    pub replayed: u64,
    /// Frames with a valid CRC whose payload would not decode.
    pub undecodable: u64,
}

/// An endpoint's health, for logs, the daemon's readiness and tests.
#[derive(Debug, Clone, PartialEq)]
pub struct EndpointStatus {
    pub id: EndpointId,
    pub spec: EndpointSpec,
    pub state: LinkState,
    /// The bound address of a listener (the real port when 0 was asked).
    pub local_addr: Option<SocketAddr>,
    /// Who frames go to: the TCP peer, the `udpin` reply address, the
    /// `udpout` destination. `None` for serial.
    pub peer: Option<SocketAddr>,
    /// Successful opens, the first included.
    pub connects: u64,
    /// Opens after the first (`connects - 1`, or 0).
    pub reconnects: u64,
    /// Failed opens plus links lost.
    pub failures: u64,
    /// The latest failure or transient error, with the endpoint's own
    /// wording (e.g. "connection refused", "Input/output error").
    pub last_error: Option<String>,
    /// Frames accepted and passed to [`LinkHandle::recv`].
    pub frames_in: u64,
    /// Frames written to the transport.
    pub frames_out: u64,
    /// Frames given up: dropped as the oldest of a full queue, or still
    /// queued when the link was lost.
    pub dropped: u64,
    /// Frames not queued because the endpoint could not send at the time
    /// (connecting, backing off, `udpin` without a peer yet).
    pub skipped_offline: u64,
    pub rejected: Rejected,
    /// When the latest frame was accepted.
    pub last_frame_in: Option<Instant>,
}

impl EndpointStatus {
    /// Whether frames sent now would be written.
    pub fn connected(&self) -> bool {
        self.state == LinkState::Connected
    }

    fn new(id: EndpointId, spec: EndpointSpec) -> Self {
        Self {
            id,
            state: if spec.is_listener() {
                LinkState::AwaitingPeer
            } else {
                LinkState::Connecting
            },
            spec,
            local_addr: None,
            peer: None,
            connects: 0,
            reconnects: 0,
            failures: 0,
            last_error: None,
            frames_in: 0,
            frames_out: 0,
            dropped: 0,
            skipped_offline: 0,
            rejected: Rejected::default(),
            last_frame_in: None,
        }
    }
}

/// A frame received on one of the link's endpoints.
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    pub endpoint: EndpointId,
    pub header: MavHeader,
    pub msg: MavMessage,
    /// Whether the frame carried a signature verified with the link's key
    /// (always `false` without signing configured).
    pub signed: bool,
}

// ---------------------------------------------------------------------------
// The link
// ---------------------------------------------------------------------------

/// Frames from all endpoints wait here for [`LinkHandle::recv`]; a reader
/// that finds it full waits (back-pressure on that endpoint only).
const RECV_QUEUE: usize = 1024;
/// A stream write that takes longer than this means a stalled peer: the
/// link is treated as lost and reopened.
const WRITE_STALL: Duration = Duration::from_secs(5);
/// Longest wait for a TCP connection to be established.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
/// At shutdown, how long queued frames (an override release, a last
/// STATUSTEXT) may take to go out.
const FLUSH_GRACE: Duration = Duration::from_millis(500);

/// Starts MAVLink endpoints; see the module docs.
pub struct Link;

impl Link {
    /// Starts one task per endpoint and returns the handle to use them and
    /// the supervising task, which completes once `shutdown` has completed
    /// and every endpoint has flushed its queue (for at most 0.5 s) and
    /// closed. `udpin` and `tcpin` addresses are bound before this returns,
    /// so [`LinkHandle::local_addr`] is known at once and a busy port shows
    /// up in the status straight away (it is retried like any failure).
    /// Must be called within a tokio runtime with I/O and time enabled.
    /// Out-of-range options are clamped (see [`LinkOptions`]).
    pub fn spawn(
        specs: Vec<EndpointSpec>,
        options: LinkOptions,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> (LinkHandle, JoinHandle<()>) {
        let reconnect_min = options.reconnect_min.max(Duration::from_millis(1));
        let reconnect_max = options.reconnect_max.max(reconnect_min);
        let capacity = options.send_queue.max(1);
        let signing = options.signing.clone();

        let (in_tx, in_rx) = mpsc::channel(RECV_QUEUE);
        let (stop_tx, stop_rx) = watch::channel(false);
        let mut endpoints = Vec::with_capacity(specs.len());
        let mut starts = Vec::with_capacity(specs.len());
        for (i, spec) in specs.into_iter().enumerate() {
            let id = EndpointId(i);
            let mut status = EndpointStatus::new(id, spec.clone());
            let bound = Bound::bind_now(&spec, &mut status);
            let (status_tx, _) = watch::channel(status);
            endpoints.push(EndpointShared {
                spec,
                status: status_tx,
                queue: OutQueue::new(capacity),
            });
            starts.push((id, bound));
        }
        let shared = Arc::new(Shared {
            endpoints,
            signer: signing.as_ref().map(|s| Signer {
                setup: s.clone(),
                clock: options
                    .signing_clock
                    .clone()
                    .unwrap_or_else(|| Arc::new(SigningClock::in_memory(system_wall_clock()))),
            }),
            sequences: Mutex::new(HashMap::new()),
            udp_peer_systems: options.udp_peer_systems.clone(),
        });
        let mut tasks = Vec::with_capacity(starts.len());
        for (id, bound) in starts {
            let ctx = EndpointCtx {
                id,
                shared: shared.clone(),
                verifier: signing.as_ref().map(|s| Mutex::new(Verifier::new(s))),
                reconnect_min,
                reconnect_max,
            };
            tasks.push(tokio::spawn(endpoint_task(
                ctx,
                bound,
                in_tx.clone(),
                stop_rx.clone(),
            )));
        }
        drop(in_tx);
        let supervisor = tokio::spawn(async move {
            shutdown.await;
            let _ = stop_tx.send(true);
            for t in tasks {
                if let Err(e) = t.await {
                    tracing::error!("a MAVLink endpoint task ended abnormally: {e}");
                }
            }
        });
        let handle = LinkHandle {
            sender: LinkSender { shared },
            rx: in_rx,
        };
        (handle, supervisor)
    }
}

/// The daemon's side of a running link: send, receive, status. Its
/// [`LinkSender`] half can be cloned into other tasks.
pub struct LinkHandle {
    sender: LinkSender,
    rx: mpsc::Receiver<Received>,
}

impl LinkHandle {
    /// The next frame from any endpoint; `None` once the link has shut
    /// down (or has no endpoints).
    pub async fn recv(&mut self) -> Option<Received> {
        self.rx.recv().await
    }

    /// A cloneable handle for sending and status, for other tasks.
    pub fn sender(&self) -> LinkSender {
        self.sender.clone()
    }

    /// See [`LinkSender::send`].
    pub fn send(&self, header: &MavHeader, msg: &MavMessage) -> usize {
        self.sender.send(header, msg)
    }

    /// See [`LinkSender::status`].
    pub fn status(&self) -> Vec<EndpointStatus> {
        self.sender.status()
    }

    /// See [`LinkSender::local_addr`].
    pub fn local_addr(&self, endpoint: EndpointId) -> Option<SocketAddr> {
        self.sender.local_addr(endpoint)
    }

    /// See [`LinkSender::wait_status`].
    pub async fn wait_status(
        &self,
        endpoint: EndpointId,
        f: impl FnMut(&EndpointStatus) -> bool,
    ) -> Option<EndpointStatus> {
        self.sender.wait_status(endpoint, f).await
    }
}

/// Sending half of a link; cheap to clone.
#[derive(Clone)]
pub struct LinkSender {
    shared: Arc<Shared>,
}

impl LinkSender {
    /// Encodes `msg` as one MAVLink 2 frame from `header`'s system and
    /// component (signed when signing is configured) and queues it for every
    /// endpoint that can send now. Never blocks and never fails: a full
    /// queue drops its oldest frame, an endpoint that cannot send skips it,
    /// both counted in its status. Returns how many endpoints took it.
    /// The sequence number is assigned here, per sending system and
    /// component, so a ground station's loss statistics stay right when
    /// several components share the link (`header.sequence` is ignored).
    pub fn send(&self, header: &MavHeader, msg: &MavMessage) -> usize {
        let frame = match self.shared.encode(header, msg) {
            Ok(f) => f,
            Err(e) => {
                tracing::error!("cannot encode MAVLink message {}: {e}", msg.message_name());
                return 0;
            }
        };
        let mut taken = 0;
        for ep in &self.shared.endpoints {
            match ep.queue.offer(&frame) {
                Offer::Queued => taken += 1,
                Offer::Overflowed => {
                    taken += 1;
                    ep.status.send_modify(|s| s.dropped += 1);
                }
                Offer::Offline => ep.status.send_modify(|s| s.skipped_offline += 1),
            }
        }
        taken
    }

    /// The frame [`send`](Self::send) would queue for `msg`, taking the
    /// next sequence number and signed when signing is configured: the
    /// daemon's own bytes, for tests and fuzz seeds.
    pub fn encode(
        &self,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<Vec<u8>, mavlink::error::MessageWriteError> {
        self.shared.encode(header, msg).map(|f| f.to_vec())
    }

    /// A snapshot of every endpoint's status, in the order given.
    pub fn status(&self) -> Vec<EndpointStatus> {
        self.shared
            .endpoints
            .iter()
            .map(|e| e.status.borrow().clone())
            .collect()
    }

    /// The bound address of a `udpin` or `tcpin` endpoint (its real port
    /// when the string said 0).
    pub fn local_addr(&self, endpoint: EndpointId) -> Option<SocketAddr> {
        self.shared
            .endpoints
            .get(endpoint.0)
            .and_then(|e| e.status.borrow().local_addr)
    }

    /// A receiver of one endpoint's status, notified on every change.
    pub fn watch_status(&self, endpoint: EndpointId) -> Option<watch::Receiver<EndpointStatus>> {
        self.shared
            .endpoints
            .get(endpoint.0)
            .map(|e| e.status.subscribe())
    }

    /// Waits until `f` holds for the endpoint's status and returns it; `None`
    /// for an unknown endpoint. Wrap it in a timeout.
    pub async fn wait_status(
        &self,
        endpoint: EndpointId,
        f: impl FnMut(&EndpointStatus) -> bool,
    ) -> Option<EndpointStatus> {
        let mut rx = self.watch_status(endpoint)?;
        rx.wait_for(f).await.ok().map(|s| s.clone())
    }
}

/// The link's signing: the key and link id, and the one clock all its
/// frames' timestamps come from and its verifiers judge by.
struct Signer {
    setup: Signing,
    clock: Arc<SigningClock>,
}

struct Shared {
    endpoints: Vec<EndpointShared>,
    /// Signs outgoing frames; one for the link, so the signature timestamps
    /// of all frames increase together.
    signer: Option<Signer>,
    /// The next sequence number per (system, component).
    sequences: Mutex<HashMap<(u32, u8), u8>>,
    /// See [`LinkOptions::udp_peer_systems`].
    udp_peer_systems: Option<Vec<u8>>,
}

impl Shared {
    fn encode(
        &self,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<Frame, mavlink::error::MessageWriteError> {
        let sequence = {
            let mut seqs = lock(&self.sequences);
            let next = seqs
                .entry((header.system_id, header.component_id))
                .or_insert(0);
            let s = *next;
            *next = next.wrapping_add(1);
            s
        };
        let header = MavHeader {
            sequence,
            ..*header
        };
        match &self.signer {
            Some(signer) => {
                let mut raw = MAVLinkV2MessageRaw::new();
                raw.serialize_message_for_signing(header, msg);
                let ts = signer.clock.next();
                sign_frame(&mut raw, &signer.setup.key, signer.setup.link_id, ts);
                Ok(Arc::from(raw.raw_bytes()))
            }
            None => {
                let mut buf = Vec::with_capacity(64);
                write_v2_msg(&mut buf, header, msg)?;
                Ok(buf.into())
            }
        }
    }
}

struct EndpointShared {
    spec: EndpointSpec,
    status: watch::Sender<EndpointStatus>,
    queue: OutQueue,
}

/// A locked mutex even if a panicking thread poisoned it: the data here
/// (counters, queues) stay consistent at every step.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

// ---------------------------------------------------------------------------
// The outgoing queue
// ---------------------------------------------------------------------------

/// An encoded frame, shared by the endpoints it goes to.
type Frame = Arc<[u8]>;

enum Offer {
    Queued,
    /// Queued, after dropping the oldest.
    Overflowed,
    /// Not queued: the endpoint cannot send now.
    Offline,
}

/// A bounded queue that drops its oldest frame when full (tokio's mpsc can
/// only refuse the newest, and a stale set-point is worth less than a fresh
/// one). Closed while the endpoint cannot send.
struct OutQueue {
    inner: Mutex<QueueInner>,
    notify: Notify,
    capacity: usize,
}

struct QueueInner {
    frames: VecDeque<Frame>,
    open: bool,
}

impl OutQueue {
    fn new(capacity: usize) -> Self {
        Self {
            inner: Mutex::new(QueueInner {
                frames: VecDeque::with_capacity(capacity.min(1024)),
                open: false,
            }),
            notify: Notify::new(),
            capacity,
        }
    }

    fn offer(&self, frame: &Frame) -> Offer {
        let overflowed = {
            let mut q = lock(&self.inner);
            if !q.open {
                return Offer::Offline;
            }
            let overflowed = q.frames.len() >= self.capacity;
            if overflowed {
                q.frames.pop_front();
            }
            q.frames.push_back(frame.clone());
            overflowed
        };
        self.notify.notify_one();
        if overflowed {
            Offer::Overflowed
        } else {
            Offer::Queued
        }
    }

    fn open(&self) {
        lock(&self.inner).open = true;
    }

    /// Closes the queue and returns how many frames it discarded.
    fn close(&self) -> usize {
        let mut q = lock(&self.inner);
        q.open = false;
        let n = q.frames.len();
        q.frames.clear();
        n
    }

    fn try_pop(&self) -> Option<Frame> {
        lock(&self.inner).frames.pop_front()
    }

    async fn pop(&self) -> Frame {
        loop {
            if let Some(f) = self.try_pop() {
                return f;
            }
            self.notify.notified().await;
        }
    }
}

// ---------------------------------------------------------------------------
// One endpoint's task
// ---------------------------------------------------------------------------

struct EndpointCtx {
    id: EndpointId,
    shared: Arc<Shared>,
    /// Verifies incoming signatures; one per endpoint, so the same frame
    /// arriving over two redundant links is not taken for a replay.
    verifier: Option<Mutex<Verifier>>,
    reconnect_min: Duration,
    reconnect_max: Duration,
}

impl EndpointCtx {
    fn ep(&self) -> &EndpointShared {
        &self.shared.endpoints[self.id.0]
    }

    fn spec(&self) -> &EndpointSpec {
        &self.ep().spec
    }

    fn status(&self, f: impl FnOnce(&mut EndpointStatus)) {
        self.ep().status.send_modify(f);
    }

    fn queue(&self) -> &OutQueue {
        &self.ep().queue
    }
}

/// A listener's socket, kept across sessions so its port stays the same.
enum Bound {
    UdpIn {
        socket: Option<std::net::UdpSocket>,
        local: Option<SocketAddr>,
    },
    TcpIn {
        std: Option<std::net::TcpListener>,
        listener: Option<TcpListener>,
        local: Option<SocketAddr>,
    },
    None,
}

impl Bound {
    /// Binds a listener's address synchronously (no runtime needed), noting
    /// the address or the error in the status.
    fn bind_now(spec: &EndpointSpec, status: &mut EndpointStatus) -> Self {
        let note = |status: &mut EndpointStatus, r: io::Result<SocketAddr>| match r {
            Ok(a) => {
                status.local_addr = Some(a);
                Some(a)
            }
            Err(e) => {
                status.last_error = Some(format!("cannot bind: {e}"));
                None
            }
        };
        if let Some(r) = spec.bind_udp() {
            let r = r.and_then(|s| s.set_nonblocking(true).map(|()| s));
            let local = note(
                status,
                r.as_ref().map_err(clone_io).and_then(|s| s.local_addr()),
            );
            return Self::UdpIn {
                socket: r.ok(),
                local,
            };
        }
        if let Some(r) = spec.bind_tcp() {
            let r = r.and_then(|s| s.set_nonblocking(true).map(|()| s));
            let local = note(
                status,
                r.as_ref().map_err(clone_io).and_then(|s| s.local_addr()),
            );
            return Self::TcpIn {
                std: r.ok(),
                listener: None,
                local,
            };
        }
        Self::None
    }
}

fn clone_io(e: &io::Error) -> io::Error {
    io::Error::new(e.kind(), e.to_string())
}

/// A freshly opened transport.
enum Opened {
    Udp {
        socket: Arc<UdpSocket>,
        /// The destination, known for `udpout`, learnt for `udpin`.
        peer: Option<SocketAddr>,
        /// Connected (`udpout`): `send` rather than `send_to`.
        connected: bool,
    },
    Stream {
        read: Box<dyn AsyncRead + Unpin + Send>,
        write: Box<dyn AsyncWrite + Unpin + Send>,
        peer: Option<SocketAddr>,
    },
}

/// Why a session ended.
enum Ended {
    Stopped,
    Lost(String),
    /// A newer TCP client arrived (tcpin): serve it instead.
    Replaced(TcpStream, SocketAddr),
}

async fn stopped(stop: &mut watch::Receiver<bool>) {
    // A dropped sender also means stop.
    let _ = stop.wait_for(|s| *s).await;
}

struct Backoff {
    min: Duration,
    max: Duration,
    next: Duration,
}

impl Backoff {
    fn new(min: Duration, max: Duration) -> Self {
        Self {
            min,
            max,
            next: min,
        }
    }
    fn reset(&mut self) {
        self.next = self.min;
    }
    fn take(&mut self) -> Duration {
        let d = self.next;
        self.next = (self.next * 2).min(self.max);
        d
    }
}

async fn endpoint_task(
    ctx: EndpointCtx,
    mut bound: Bound,
    inbound: mpsc::Sender<Received>,
    mut stop: watch::Receiver<bool>,
) {
    let spec = ctx.spec().clone();
    let id = ctx.id;
    let mut backoff = Backoff::new(ctx.reconnect_min, ctx.reconnect_max);
    let mut pending: Option<(TcpStream, SocketAddr)> = None;
    // The error of the current failure streak, logged once at warn level.
    let mut streak: Option<String> = None;
    let mut failed_in_streak: u64 = 0;
    loop {
        if *stop.borrow() {
            break;
        }
        ctx.status(|s| {
            s.state = if spec.is_listener() {
                LinkState::AwaitingPeer
            } else {
                LinkState::Connecting
            };
            s.peer = None;
        });
        let opened = tokio::select! {
            r = open(&ctx, &mut bound, &mut pending) => r,
            () = stopped(&mut stop) => break,
        };
        let why = match opened {
            Ok(opened) => {
                let started = Instant::now();
                let peer = match &opened {
                    Opened::Udp { peer, .. } | Opened::Stream { peer, .. } => *peer,
                };
                let can_send = !matches!(spec, EndpointSpec::UdpIn(_));
                if can_send {
                    ctx.queue().open();
                }
                ctx.status(|s| {
                    s.connects += 1;
                    s.reconnects = s.connects - 1;
                    s.peer = peer;
                    s.state = if can_send {
                        LinkState::Connected
                    } else {
                        LinkState::AwaitingPeer
                    };
                });
                if streak.take().is_some() {
                    tracing::info!(endpoint = %spec, "MAVLink {id} open again after {failed_in_streak} failures");
                } else {
                    tracing::info!(endpoint = %spec, peer = ?peer, "MAVLink {id} open");
                }
                failed_in_streak = 0;
                let listener = match &bound {
                    Bound::TcpIn { listener, .. } => listener.as_ref(),
                    _ => None,
                };
                let ended = session(&ctx, opened, listener, &inbound, &stop).await;
                let discarded = ctx.queue().close();
                if discarded > 0 {
                    ctx.status(|s| s.dropped += discarded as u64);
                }
                match ended {
                    Ended::Stopped => break,
                    Ended::Replaced(stream, addr) => {
                        tracing::info!(endpoint = %spec, %addr, "MAVLink {id}: a new TCP client replaces the current one");
                        pending = Some((stream, addr));
                        continue;
                    }
                    Ended::Lost(why) => {
                        if started.elapsed() >= ctx.reconnect_max {
                            backoff.reset();
                        }
                        format!("link lost: {why}")
                    }
                }
            }
            Err(e) => format!("cannot open: {e}"),
        };
        let delay = backoff.take();
        failed_in_streak += 1;
        if streak.as_deref() != Some(why.as_str()) {
            tracing::warn!(endpoint = %spec, "MAVLink {id}: {why}; retrying in {delay:?}");
        } else {
            tracing::debug!(endpoint = %spec, "MAVLink {id}: {why}; retrying in {delay:?}");
        }
        ctx.status(|s| {
            s.failures += 1;
            s.last_error = Some(why.clone());
            s.state = LinkState::Backoff(delay);
            s.peer = None;
        });
        streak = Some(why);
        tokio::select! {
            () = tokio::time::sleep(delay) => {}
            () = stopped(&mut stop) => break,
        }
    }
    ctx.queue().close();
    ctx.status(|s| {
        s.state = LinkState::Stopped;
        s.peer = None;
    });
    tracing::debug!(endpoint = %spec, "MAVLink {id} stopped");
}

/// Opens the endpoint's transport (for a listener: binds if needed, and for
/// TCP waits for a client).
async fn open(
    ctx: &EndpointCtx,
    bound: &mut Bound,
    pending: &mut Option<(TcpStream, SocketAddr)>,
) -> io::Result<Opened> {
    match (ctx.spec(), bound) {
        (EndpointSpec::UdpIn(hp), Bound::UdpIn { socket, local }) => {
            let std = match socket.take() {
                Some(s) => s,
                None => {
                    // Rebind the port learnt before, so peers keep reaching it.
                    let s = match local {
                        Some(a) => std::net::UdpSocket::bind(*a)?,
                        None => std::net::UdpSocket::bind(hp.to_string())?,
                    };
                    s.set_nonblocking(true)?;
                    s
                }
            };
            let addr = std.local_addr()?;
            *local = Some(addr);
            ctx.status(|s| s.local_addr = Some(addr));
            Ok(Opened::Udp {
                socket: Arc::new(UdpSocket::from_std(std)?),
                peer: None,
                connected: false,
            })
        }
        (EndpointSpec::UdpOut(hp), _) => {
            let dest = tokio::net::lookup_host(hp.to_string())
                .await?
                .next()
                .ok_or_else(|| {
                    io::Error::new(io::ErrorKind::NotFound, "no address for the host")
                })?;
            let any: SocketAddr = if dest.is_ipv4() {
                "0.0.0.0:0".parse().map_err(io::Error::other)?
            } else {
                "[::]:0".parse().map_err(io::Error::other)?
            };
            let socket = UdpSocket::bind(any).await?;
            socket.connect(dest).await?;
            Ok(Opened::Udp {
                socket: Arc::new(socket),
                peer: Some(dest),
                connected: true,
            })
        }
        (
            EndpointSpec::TcpIn(hp),
            Bound::TcpIn {
                std,
                listener,
                local,
            },
        ) => {
            if listener.is_none() {
                let l = match std.take() {
                    Some(l) => l,
                    None => {
                        let l = match local {
                            Some(a) => std::net::TcpListener::bind(*a)?,
                            None => std::net::TcpListener::bind(hp.to_string())?,
                        };
                        l.set_nonblocking(true)?;
                        l
                    }
                };
                let addr = l.local_addr()?;
                *local = Some(addr);
                ctx.status(|s| s.local_addr = Some(addr));
                *listener = Some(TcpListener::from_std(l)?);
            }
            let (stream, addr) = match pending.take() {
                Some(p) => p,
                None => match listener {
                    Some(l) => l.accept().await?,
                    None => return Err(io::Error::other("TCP listener missing")),
                },
            };
            Ok(stream_opened(stream, addr))
        }
        (EndpointSpec::TcpOut(hp), _) => {
            let stream = tokio::time::timeout(CONNECT_TIMEOUT, TcpStream::connect(hp.to_string()))
                .await
                .map_err(|_| io::Error::new(io::ErrorKind::TimedOut, "TCP connect timed out"))??;
            let addr = stream.peer_addr()?;
            Ok(stream_opened(stream, addr))
        }
        (EndpointSpec::Serial { path, baud }, _) => {
            use tokio_serial::SerialPortBuilderExt;
            let port = tokio_serial::new(path.as_str(), *baud)
                .data_bits(tokio_serial::DataBits::Eight)
                .parity(tokio_serial::Parity::None)
                .stop_bits(tokio_serial::StopBits::One)
                .flow_control(tokio_serial::FlowControl::None)
                .open_native_async()
                .map_err(io::Error::from)?;
            let (read, write) = tokio::io::split(port);
            Ok(Opened::Stream {
                read: Box::new(read),
                write: Box::new(write),
                peer: None,
            })
        }
        (spec, _) => Err(io::Error::other(format!(
            "{spec}: listener socket state lost"
        ))),
    }
}

fn stream_opened(stream: TcpStream, addr: SocketAddr) -> Opened {
    // Small frames, latency matters more than throughput.
    let _ = stream.set_nodelay(true);
    let (read, write) = stream.into_split();
    Opened::Stream {
        read: Box::new(read),
        write: Box::new(write),
        peer: Some(addr),
    }
}

/// An `AsyncRead` that counts the bytes it delivers.
struct Counted<R> {
    inner: R,
    bytes: u64,
}

impl<R: AsyncRead + Unpin> AsyncRead for Counted<R> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        let r = Pin::new(&mut self.inner).poll_read(cx, buf);
        if r.is_ready() {
            self.bytes += (buf.filled().len() - before) as u64;
        }
        r
    }
}

/// One datagram per read, recording its sender. An empty datagram is
/// skipped rather than returned as a 0-byte read, which would read as EOF.
struct UdpRecv {
    socket: Arc<UdpSocket>,
    src: Arc<Mutex<Option<SocketAddr>>>,
}

impl AsyncRead for UdpRecv {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        loop {
            match self.socket.poll_recv_from(cx, buf) {
                Poll::Ready(Ok(src)) => {
                    *lock(&self.src) = Some(src);
                    if buf.filled().len() > before || buf.remaining() == 0 {
                        return Poll::Ready(Ok(()));
                    }
                }
                Poll::Ready(Err(e)) => return Poll::Ready(Err(e)),
                Poll::Pending => return Poll::Pending,
            }
        }
    }
}

/// How the writer reaches the peer.
enum Tx {
    Udp {
        socket: Arc<UdpSocket>,
        connected: bool,
    },
    Stream(Box<dyn AsyncWrite + Unpin + Send>),
}

/// Runs an open transport until it fails, a newer TCP client arrives, or
/// the link stops (after flushing the queue).
async fn session(
    ctx: &EndpointCtx,
    opened: Opened,
    listener: Option<&TcpListener>,
    inbound: &mpsc::Sender<Received>,
    stop: &watch::Receiver<bool>,
) -> Ended {
    let mut stop_writer = stop.clone();
    let mut stop_grace = stop.clone();
    let stop_read = stop.clone();
    let is_udp_in = matches!(ctx.spec(), EndpointSpec::UdpIn(_));
    // For UDP: the sender of the latest datagram (read side) and the reply
    // address (write side).
    let src = Arc::new(Mutex::new(None));
    let dest = Mutex::new(None::<SocketAddr>);
    let (read, mut tx): (Box<dyn AsyncRead + Unpin + Send>, Tx) = match opened {
        Opened::Udp {
            socket,
            peer,
            connected,
        } => {
            *lock(&dest) = peer;
            (
                Box::new(UdpRecv {
                    socket: socket.clone(),
                    src: src.clone(),
                }),
                Tx::Udp { socket, connected },
            )
        }
        Opened::Stream { read, write, .. } => (read, Tx::Stream(write)),
    };
    let mut frames = FrameReader::new(
        read,
        ctx.verifier
            .as_ref()
            .zip(ctx.shared.signer.as_ref().map(|s| &*s.clock)),
    );
    let stream = matches!(tx, Tx::Stream(_));

    let read_loop = async {
        loop {
            let verdict = match frames.next().await {
                Ok(verdict) => verdict,
                Err(e) => {
                    if !stream && is_transient_udp(&e) {
                        // An ICMP "port unreachable" for an earlier datagram:
                        // the peer is not listening yet. Not a failure.
                        ctx.status(|s| s.last_error = Some(e.to_string()));
                        continue;
                    }
                    if e.kind() == io::ErrorKind::UnexpectedEof {
                        return Ended::Lost("closed by the peer".to_string());
                    }
                    return Ended::Lost(e.to_string());
                }
            };
            let skipped = frames.skipped_bytes();
            let (accepted, rejected) = match verdict {
                Ok(Accepted {
                    header,
                    msg,
                    signed,
                }) => (
                    Some(Received {
                        endpoint: ctx.id,
                        header,
                        msg,
                        signed,
                    }),
                    None,
                ),
                Err(why) => (None, Some(why)),
            };
            // For udpin, the sender of an accepted frame (from an allowed
            // system, if any are set) becomes the peer.
            let may_lead = accepted.as_ref().is_some_and(|r| {
                ctx.shared.udp_peer_systems.as_ref().is_none_or(|allowed| {
                    u8::try_from(r.header.system_id).is_ok_and(|s| allowed.contains(&s))
                })
            });
            let new_peer = if is_udp_in && may_lead {
                let from = *lock(&src);
                let mut d = lock(&dest);
                if from.is_some() && *d != from {
                    *d = from;
                    from
                } else {
                    None
                }
            } else {
                None
            };
            if new_peer.is_some() {
                ctx.queue().open();
                tracing::info!(endpoint = %ctx.spec(), peer = ?new_peer, "MAVLink {}: replying to a new UDP peer", ctx.id);
            }
            ctx.status(|s| {
                s.rejected.skipped_bytes = skipped;
                match rejected {
                    None => {
                        s.frames_in += 1;
                        s.last_frame_in = Some(Instant::now());
                    }
                    Some(why) => s.rejected.count(why),
                }
                if let Some(p) = new_peer {
                    s.peer = Some(p);
                    s.state = LinkState::Connected;
                }
            });
            if let Some(r) = accepted {
                // If nobody receives any more, the frames go nowhere; the
                // endpoint keeps sending.
                let _ = inbound.send(r).await;
            }
        }
    };

    let write_loop = async {
        let mut stop_requested = false;
        loop {
            let frame = if stop_requested {
                match ctx.queue().try_pop() {
                    Some(f) => f,
                    None => return Ended::Stopped,
                }
            } else {
                tokio::select! {
                    biased;
                    () = stopped(&mut stop_writer) => { stop_requested = true; continue; }
                    f = ctx.queue().pop() => f,
                }
            };
            match &mut tx {
                Tx::Udp { socket, connected } => {
                    let r = if *connected {
                        socket.send(&frame).await
                    } else {
                        let to = *lock(&dest);
                        match to {
                            Some(to) => socket.send_to(&frame, to).await,
                            None => continue,
                        }
                    };
                    match r {
                        Ok(_) => ctx.status(|s| s.frames_out += 1),
                        Err(e) => {
                            // UDP send errors (no route, port unreachable)
                            // pass; the datagram is lost, the socket fine.
                            ctx.status(|s| {
                                s.dropped += 1;
                                s.last_error = Some(format!("send: {e}"));
                            });
                        }
                    }
                }
                Tx::Stream(w) => {
                    match tokio::time::timeout(WRITE_STALL, w.write_all(&frame)).await {
                        Ok(Ok(())) => ctx.status(|s| s.frames_out += 1),
                        Ok(Err(e)) => return Ended::Lost(format!("write: {e}")),
                        Err(_) => {
                            return Ended::Lost(format!("write stalled for {WRITE_STALL:?}"));
                        }
                    }
                }
            }
        }
    };
    // After a stop the writer flushes what is queued, but not for ever.
    let write_loop = async {
        tokio::pin!(write_loop);
        tokio::select! {
            e = &mut write_loop => e,
            () = async {
                stopped(&mut stop_grace).await;
                tokio::time::sleep(FLUSH_GRACE).await;
            } => Ended::Stopped,
        }
    };
    let accept = async {
        match listener {
            Some(l) => loop {
                match l.accept().await {
                    Ok((s, a)) => return Ended::Replaced(s, a),
                    Err(e) => {
                        tracing::debug!(endpoint = %ctx.spec(), "accept failed: {e}");
                        ctx.status(|s| s.last_error = Some(format!("accept: {e}")));
                        // Do not spin on a persistent accept error.
                        tokio::time::sleep(ctx.reconnect_min).await;
                    }
                }
            },
            None => std::future::pending().await,
        }
    };
    tokio::select! {
        e = read_loop => {
            // Lost or not, a stop request wins.
            if *stop_read.borrow() { Ended::Stopped } else { e }
        }
        e = write_loop => e,
        e = accept => e,
    }
}

fn is_transient_udp(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionRefused | io::ErrorKind::ConnectionReset
    )
}

fn raw_len(raw: &MAVLinkMessageRaw) -> u64 {
    match raw {
        MAVLinkMessageRaw::V1(m) => m.raw_bytes().len() as u64,
        MAVLinkMessageRaw::V2(m) => m.raw_bytes().len() as u64,
    }
}

/// The receiving half of every endpoint, without its transport: cuts
/// frames out of a byte stream with rust-mavlink's reader and judges each
/// as described under "What counts as what" in the module docs. Public so
/// the fuzz targets and property tests run arbitrary bytes through exactly
/// the code an endpoint runs them through.
pub struct FrameReader<'a, R> {
    reader: AsyncMavlinkReader<Counted<R>>,
    /// The endpoint's verifier and the link's signing clock: they outlive
    /// a session, so a frame replayed after a reconnection is still
    /// recognised.
    verifier: Option<(&'a Mutex<Verifier>, &'a SigningClock)>,
    frame_bytes: u64,
}

impl<'a, R: AsyncRead + Unpin> FrameReader<'a, R> {
    /// Reads from `read`, checking signatures with `verifier` on the
    /// link's signing clock (`None`: no signing configured).
    pub fn new(read: R, verifier: Option<(&'a Mutex<Verifier>, &'a SigningClock)>) -> Self {
        Self {
            reader: AsyncMavlinkReader::new(Counted {
                inner: read,
                bytes: 0,
            }),
            verifier,
            frame_bytes: 0,
        }
    }

    /// Reads up to the next CRC-valid frame and returns it if accepted, or
    /// why not. I/O errors are the transport's (the end of a stream is
    /// [`io::ErrorKind::UnexpectedEof`]); reading may go on after one.
    pub async fn next(&mut self) -> io::Result<Result<Accepted, Rejection>> {
        match self.reader.read_any_raw_message::<MavMessage>().await {
            Ok(raw) => {
                self.frame_bytes += raw_len(&raw);
                Ok(match self.verifier {
                    Some((v, clock)) => {
                        let mut v = v.lock().unwrap_or_else(|e| e.into_inner());
                        classify(&raw, Some((&mut *v, clock)))
                    }
                    None => classify(&raw, None),
                })
            }
            Err(MessageReadError::Io(e)) => Err(e),
            Err(MessageReadError::Parse(e)) => {
                tracing::debug!("undecodable MAVLink frame: {e}");
                Ok(Err(Rejection::Undecodable))
            }
        }
    }

    /// Bytes read so far that were not part of a frame
    /// ([`Rejected::skipped_bytes`]).
    pub fn skipped_bytes(&self) -> u64 {
        self.bytes_read().saturating_sub(self.frame_bytes)
    }

    /// Bytes read from the transport so far.
    pub fn bytes_read(&self) -> u64 {
        self.reader.get_ref().bytes
    }
}

impl Rejected {
    /// Counts one rejected frame.
    pub fn count(&mut self, why: Rejection) {
        match why {
            Rejection::MavLink1 => self.mavlink1 += 1,
            Rejection::Unsigned => self.unsigned += 1,
            Rejection::BadSignature => self.bad_signature += 1,
            Rejection::Replayed => self.replayed += 1,
            Rejection::Undecodable => self.undecodable += 1,
        }
    }

    /// Frames rejected, for whatever reason.
    pub fn frames(&self) -> u64 {
        self.mavlink1 + self.unsigned + self.bad_signature + self.replayed + self.undecodable
    }
}

/// A CRC-valid frame that passed the version and signing checks.
#[derive(Debug, Clone, PartialEq)]
pub struct Accepted {
    pub header: MavHeader,
    pub msg: MavMessage,
    /// Whether its signature was verified (see [`Received::signed`]).
    pub signed: bool,
}

/// Why a CRC-valid frame was not passed on; counted in [`Rejected`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    MavLink1,
    Unsigned,
    BadSignature,
    Replayed,
    Undecodable,
}

/// MAVLink 2 incompatibility flag: the frame carries a signature.
const IFLAG_SIGNED: u8 = 0x01;

/// What to do with a CRC-valid frame.
fn classify(
    raw: &MAVLinkMessageRaw,
    verifier: Option<(&mut Verifier, &SigningClock)>,
) -> Result<Accepted, Rejection> {
    let v2 = match raw {
        MAVLinkMessageRaw::V1(_) => return Err(Rejection::MavLink1),
        MAVLinkMessageRaw::V2(m) => m,
    };
    let is_signed = v2.incompatibility_flags() & IFLAG_SIGNED != 0;
    let verifying = verifier.is_some();
    if let Some((v, clock)) = verifier {
        match v.verify(v2, clock.local_time()) {
            Ok(Some(ts)) => clock.observe(ts),
            Ok(None) => {}
            Err(Refusal::Unsigned) => return Err(Rejection::Unsigned),
            Err(Refusal::BadSignature) => return Err(Rejection::BadSignature),
            Err(r) => {
                tracing::debug!("signed frame refused: {r}");
                return Err(Rejection::Replayed);
            }
        }
    }
    match MavMessage::parse(MavlinkVersion::V2, v2.message_id(), v2.payload()) {
        Ok(msg) => Ok(Accepted {
            header: MavHeader {
                system_id: v2.system_id(),
                component_id: v2.component_id(),
                sequence: v2.sequence(),
            },
            msg,
            signed: is_signed && verifying,
        }),
        Err(_) => Err(Rejection::Undecodable),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::HEARTBEAT_DATA;

    #[test]
    fn specs_parse_and_print_back() {
        for s in [
            "udpin:0.0.0.0:14550",
            "udpout:192.168.1.10:14550",
            "tcpin:127.0.0.1:0",
            "tcpout:localhost:5760",
            "udpout:[::1]:14550",
            "serial:/dev/ttyAMA0:921600",
            "serial:/dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange:57600",
        ] {
            let spec: EndpointSpec = s.parse().unwrap();
            assert_eq!(spec.to_string(), s);
        }
        assert_eq!(
            EndpointSpec::parse("serial:/dev/ttyAMA0:921600").unwrap(),
            EndpointSpec::Serial {
                path: "/dev/ttyAMA0".into(),
                baud: 921_600
            }
        );
        assert!(
            EndpointSpec::parse("tcpin:0.0.0.0:5760")
                .unwrap()
                .is_listener()
        );
        assert!(
            !EndpointSpec::parse("udpout:1.2.3.4:5")
                .unwrap()
                .is_listener()
        );
    }

    #[test]
    fn bad_specs_say_what_is_wrong() {
        let problem = |s: &str| {
            let e = EndpointSpec::parse(s).unwrap_err();
            assert_eq!(e.spec, s);
            assert!(e.to_string().contains(s), "{e}");
            e.problem
        };
        assert_eq!(problem("nothing"), SpecProblem::MissingScheme);
        assert_eq!(
            problem("bogus:1.2.3.4:5"),
            SpecProblem::UnknownScheme("bogus".into())
        );
        assert_eq!(
            problem("udpin:not-an-address"),
            SpecProblem::NotHostPort("not-an-address".into())
        );
        assert_eq!(problem("udpin::14550"), SpecProblem::EmptyHost);
        assert_eq!(
            problem("udpout:1.2.3.4:99999"),
            SpecProblem::BadPort("99999".into())
        );
        assert_eq!(
            problem("udpout:::1:14550"),
            SpecProblem::UnbracketedIpv6("::1".into())
        );
        assert_eq!(problem("tcpout:1.2.3.4:0"), SpecProblem::ZeroPortToConnect);
        assert_eq!(problem("serial:/dev/ttyS0"), SpecProblem::MissingBaud);
        assert_eq!(problem("serial:ttyS0"), SpecProblem::MissingBaud);
        assert_eq!(problem("serial::57600"), SpecProblem::EmptyPath);
        assert_eq!(
            problem("serial:/dev/ttyS0:fast"),
            SpecProblem::BadBaud("fast".into())
        );
        assert_eq!(
            problem("serial:/dev/ttyS0:0"),
            SpecProblem::BadBaud("0".into())
        );
    }

    #[test]
    fn specs_deserialise_from_config_strings() {
        #[derive(serde::Deserialize)]
        struct C {
            endpoints: Vec<EndpointSpec>,
        }
        let c: C = toml::from_str(
            r#"endpoints = ["udpout:127.0.0.1:14550", "serial:/dev/ttyAMA0:921600"]"#,
        )
        .unwrap();
        assert_eq!(c.endpoints.len(), 2);
        let e = toml::from_str::<C>(r#"endpoints = ["udp:127.0.0.1:14550"]"#)
            .err()
            .unwrap();
        assert!(e.to_string().contains("unknown scheme \"udp\""), "{e}");
    }

    #[test]
    fn signing_key_never_printed() {
        let s = Signing {
            key: [0xAB; 32],
            link_id: 3,
            enforce: true,
        };
        let d = format!("{s:?}");
        assert!(
            !d.contains("171") && !d.contains("AB") && d.contains("redacted"),
            "{d}"
        );
    }

    #[test]
    fn full_queue_drops_oldest_and_closed_queue_refuses() {
        let q = OutQueue::new(2);
        let f = |b: u8| -> Frame { Arc::from(vec![b]) };
        assert!(matches!(q.offer(&f(1)), Offer::Offline));
        q.open();
        assert!(matches!(q.offer(&f(1)), Offer::Queued));
        assert!(matches!(q.offer(&f(2)), Offer::Queued));
        assert!(matches!(q.offer(&f(3)), Offer::Overflowed));
        assert_eq!(&*q.try_pop().unwrap(), &[2]);
        assert_eq!(q.close(), 1);
        assert!(q.try_pop().is_none());
        assert!(matches!(q.offer(&f(4)), Offer::Offline));
    }

    #[test]
    fn backoff_doubles_up_to_the_bound_and_resets() {
        let mut b = Backoff::new(Duration::from_millis(100), Duration::from_millis(350));
        let got: Vec<_> = (0..4).map(|_| b.take().as_millis()).collect();
        assert_eq!(got, [100, 200, 350, 350]);
        b.reset();
        assert_eq!(b.take(), Duration::from_millis(100));
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    fn decode(bytes: &[u8]) -> MAVLinkMessageRaw {
        let mut r = mavlink::MavlinkReader::new(bytes);
        r.read_any_raw_message::<MavMessage>().unwrap()
    }

    #[test]
    fn sequences_count_per_component_and_frames_are_mavlink2() {
        let shared = Shared {
            endpoints: Vec::new(),
            signer: None,
            sequences: Mutex::new(HashMap::new()),
            udp_peer_systems: None,
        };
        let h = |c| MavHeader {
            system_id: 7,
            component_id: c,
            sequence: 99,
        };
        let seq = |f: Frame| decode(&f).sequence();
        assert_eq!(seq(shared.encode(&h(191), &heartbeat()).unwrap()), 0);
        assert_eq!(seq(shared.encode(&h(191), &heartbeat()).unwrap()), 1);
        assert_eq!(seq(shared.encode(&h(180), &heartbeat()).unwrap()), 0);
        let raw = decode(&shared.encode(&h(180), &heartbeat()).unwrap());
        assert_eq!(raw.version(), MavlinkVersion::V2);
        assert_eq!((raw.system_id(), raw.component_id()), (7, 180));
    }

    #[test]
    fn classification_honours_version_and_signing() {
        let key = Signing {
            key: [7; 32],
            link_id: 1,
            enforce: true,
        };
        let clock = || Arc::new(SigningClock::in_memory(system_wall_clock()));
        let signed = Shared {
            endpoints: Vec::new(),
            signer: Some(Signer {
                setup: key.clone(),
                clock: clock(),
            }),
            sequences: Mutex::new(HashMap::new()),
            udp_peer_systems: None,
        };
        let plain = Shared {
            endpoints: Vec::new(),
            signer: None,
            sequences: Mutex::new(HashMap::new()),
            udp_peer_systems: None,
        };
        let h = MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let local = SigningClock::in_memory(system_wall_clock());
        let mut enforcing = Verifier::new(&key);
        let mut lenient = Verifier::new(&Signing {
            enforce: false,
            ..key.clone()
        });
        let mut other_key = Verifier::new(&Signing {
            key: [8; 32],
            ..key.clone()
        });
        let s = decode(&signed.encode(&h, &heartbeat()).unwrap());
        let u = decode(&plain.encode(&h, &heartbeat()).unwrap());
        assert!(matches!(
            classify(&s, Some((&mut enforcing, &local))),
            Ok(Accepted { signed: true, .. })
        ));
        assert!(matches!(
            classify(&u, Some((&mut enforcing, &local))),
            Err(Rejection::Unsigned)
        ));
        assert!(matches!(
            classify(&u, Some((&mut lenient, &local))),
            Ok(Accepted { signed: false, .. })
        ));
        assert!(matches!(
            classify(&s, Some((&mut other_key, &local))),
            Err(Rejection::BadSignature)
        ));
        // Replayed: the same signed frame again.
        assert!(matches!(
            classify(&s, Some((&mut enforcing, &local))),
            Err(Rejection::Replayed)
        ));
        assert!(matches!(
            classify(&s, None),
            Ok(Accepted { signed: false, .. })
        ));
        let mut v1 = Vec::new();
        mavlink::write_v1_msg(&mut v1, h, &heartbeat()).unwrap();
        assert!(matches!(
            classify(&decode(&v1), None),
            Err(Rejection::MavLink1)
        ));
    }
}
