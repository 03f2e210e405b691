//! What an endpoint reports: its id, state, counters and the frames it
//! passes on.

use std::fmt;
use std::net::SocketAddr;
use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::common::MavMessage;
use tokio::time::Instant;

use super::frames::Rejection;
use super::spec::EndpointSpec;

/// One endpoint of a link: its index in the list given to [`Link::spawn`](super::Link::spawn).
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
    /// Frames accepted and passed to [`LinkHandle::recv`](super::LinkHandle::recv).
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

    pub(super) fn new(id: EndpointId, spec: EndpointSpec) -> Self {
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
    /// Whether the frame carried a signature, verified or not: without a
    /// key a signed frame is accepted unverified, and only this tells that
    /// its sender signs (and so would refuse unsigned replies).
    pub carried_signature: bool,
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
