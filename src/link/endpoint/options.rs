//! How a link behaves: its options and the signing it uses.

use std::sync::Arc;
use std::time::Duration;

use crate::link::sign_clock::SigningClock;
/// MAVLink 2 message signing for every endpoint of a link: the setup
/// loaded from the key file (one type for the config, the loader and the
/// link).
pub use crate::link::signing::SigningSetup as Signing;

/// How a [`Link`](super::Link) behaves.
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

/// How a link treats what it receives, beyond [`LinkOptions`], for the
/// crate's own peers. The daemon's links are strict (the default); the
/// fake autopilot's behave as its rust-mavlink connection did, which is
/// what ArduPilot does too.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Reception {
    /// Pass MAVLink 1 frames on (MAVProxy starts with them), unless
    /// signing is enforced: they cannot be signed, and rust-mavlink's
    /// `allow_unsigned` refuses them too.
    pub(crate) mavlink1: bool,
    /// On `udpin`, make the sender of any CRC-valid frame the reply
    /// address, even of one refused (unsigned, wrongly signed), so a peer
    /// with the wrong key still hears, and refuses, what is sent to it.
    /// Otherwise only an accepted frame from an allowed system does.
    pub(crate) udp_peer_from_any_frame: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
