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
//! own [`AsyncMavlinkReader`](mavlink::AsyncMavlinkReader); frames are encoded by it too, and signed and
//! verified with its SHA-256-48 by [`crate::link::signing`], whose
//! timestamps come from a [`SigningClock`](crate::link::sign_clock::SigningClock) that survives restarts and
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
//!
//! # Where things are
//! - `spec`: connection strings ([`EndpointSpec`]).
//! - `options`: [`LinkOptions`] and [`Signing`].
//! - `status`: [`EndpointStatus`], [`LinkState`], [`Rejected`] and the
//!   [`Received`] frames.
//! - `supervisor`: [`Link`], its handles and each endpoint's task;
//!   `backoff` its waits between attempts.
//! - `transport`: opening UDP, TCP and serial endpoints.
//! - `session`: one open transport, read and written; `queue` the bounded
//!   outgoing queue it drains.
//! - `frames`: [`FrameReader`], cutting and judging frames.

mod backoff;
mod frames;
mod options;
mod queue;
mod session;
mod spec;
mod status;
mod supervisor;
mod transport;

use std::sync::{Mutex, MutexGuard};

pub use frames::{Accepted, FrameReader, Rejection};
pub(crate) use options::Reception;
pub use options::{LinkOptions, Signing};
pub use spec::{EndpointSpec, HostPort, SpecError, SpecProblem};
pub use status::{EndpointId, EndpointStatus, LinkState, Received, Rejected};
pub use supervisor::{Link, LinkHandle, LinkSender};
pub(crate) use transport::BoundSocket;

/// A locked mutex even if a panicking thread poisoned it: the data here
/// (counters, queues) stay consistent at every step.
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Frames for the unit tests of several modules.
#[cfg(test)]
mod test_frames {
    use mavlink::MAVLinkMessageRaw;
    use mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};

    pub(super) fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
    }

    pub(super) fn decode(bytes: &[u8]) -> MAVLinkMessageRaw {
        let mut r = mavlink::MavlinkReader::new(bytes);
        r.read_any_raw_message::<MavMessage>().unwrap()
    }
}
