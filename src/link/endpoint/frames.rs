//! Cutting frames out of a byte stream and judging each: the receiving
//! half of every endpoint, without its transport.

use std::io;
use std::pin::Pin;
use std::sync::Mutex;
use std::task::{Context, Poll};

use mavlink::dialects::common::MavMessage;
use mavlink::error::MessageReadError;
use mavlink::{AsyncMavlinkReader, MAVLinkMessageRaw, MavHeader, MavlinkVersion, Message};
use tokio::io::{AsyncRead, ReadBuf};

use crate::link::sign_clock::SigningClock;
use crate::link::signing::{Refusal, Verifier};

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
    /// Whether MAVLink 1 frames are accepted.
    mavlink1: bool,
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
            mavlink1: false,
        }
    }

    /// Reads up to the next CRC-valid frame and returns it if accepted, or
    /// why not. I/O errors are the transport's (the end of a stream is
    /// [`io::ErrorKind::UnexpectedEof`]); reading may go on after one.
    pub async fn next(&mut self) -> io::Result<Result<Accepted, Rejection>> {
        match self.reader.read_any_raw_message::<MavMessage>().await {
            Ok(raw) => {
                self.frame_bytes += raw_len(&raw);
                Ok(match (&raw, self.verifier) {
                    (MAVLinkMessageRaw::V1(v1), _) if self.mavlink1 => decoded(
                        MavlinkVersion::V1,
                        v1.message_id().into(),
                        v1.payload(),
                        header(v1.system_id().into(), v1.component_id(), v1.sequence()),
                        false,
                        false,
                    ),
                    (_, Some((v, clock))) => {
                        let mut v = v.lock().unwrap_or_else(|e| e.into_inner());
                        classify(&raw, Some((&mut *v, clock)))
                    }
                    (_, None) => classify(&raw, None),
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
    /// ([`Rejected::skipped_bytes`](super::Rejected::skipped_bytes)).
    pub fn skipped_bytes(&self) -> u64 {
        self.bytes_read().saturating_sub(self.frame_bytes)
    }

    /// Bytes read from the transport so far.
    pub fn bytes_read(&self) -> u64 {
        self.reader.get_ref().bytes
    }

    /// Passes MAVLink 1 frames on (unsigned, never verified) when `accept`.
    pub(super) fn accepting_mavlink1(mut self, accept: bool) -> Self {
        self.mavlink1 = accept;
        self
    }
}
/// A CRC-valid frame that passed the version and signing checks.
#[derive(Debug, Clone, PartialEq)]
pub struct Accepted {
    pub header: MavHeader,
    pub msg: MavMessage,
    /// Whether its signature was verified (see [`Received::signed`](super::Received::signed)).
    pub signed: bool,
    /// Whether it carried a signature at all, verified or not (see
    /// [`Received::carried_signature`](super::Received::carried_signature)).
    pub carried_signature: bool,
}

/// Why a CRC-valid frame was not passed on; counted in [`Rejected`](super::Rejected).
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
    decoded(
        MavlinkVersion::V2,
        v2.message_id(),
        v2.payload(),
        header(v2.system_id(), v2.component_id(), v2.sequence()),
        is_signed && verifying,
        is_signed,
    )
}

fn header(system_id: u32, component_id: u8, sequence: u8) -> MavHeader {
    MavHeader {
        system_id,
        component_id,
        sequence,
    }
}

/// The accepted frame, if its payload decodes.
fn decoded(
    version: MavlinkVersion,
    message_id: u32,
    payload: &[u8],
    header: MavHeader,
    signed: bool,
    carried_signature: bool,
) -> Result<Accepted, Rejection> {
    match MavMessage::parse(version, message_id, payload) {
        Ok(msg) => Ok(Accepted {
            header,
            msg,
            signed,
            carried_signature,
        }),
        Err(_) => Err(Rejection::Undecodable),
    }
}

#[cfg(test)]
mod tests {
    use super::super::Signing;
    use super::super::supervisor::{Shared, Signer};
    use super::super::test_frames::{decode, heartbeat};
    use super::*;
    use crate::link::sign_clock::system_wall_clock;
    use std::sync::Arc;

    #[test]
    fn classification_honours_version_and_signing() {
        let key = Signing {
            key: [7; 32],
            link_id: 1,
            enforce: true,
        };
        let clock = || Arc::new(SigningClock::in_memory(system_wall_clock()));
        let signed = Shared::without_endpoints(Some(Signer {
            setup: key.clone(),
            clock: clock(),
        }));
        let plain = Shared::without_endpoints(None);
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
            Ok(Accepted {
                signed: false,
                carried_signature: true,
                ..
            })
        ));
        assert!(matches!(
            classify(&u, None),
            Ok(Accepted {
                carried_signature: false,
                ..
            })
        ));
        let mut v1 = Vec::new();
        mavlink::write_v1_msg(&mut v1, h, &heartbeat()).unwrap();
        assert!(matches!(
            classify(&decode(&v1), None),
            Err(Rejection::MavLink1)
        ));
    }
}
