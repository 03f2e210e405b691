//! How a link behaves: its options and the signing it uses.

use std::sync::Arc;
use std::time::Duration;

use crate::link::sign_clock::SigningClock;
/// MAVLink 2 message signing for every endpoint of a link: the setup
/// loaded from the key file (one type for the config, the loader and the
/// link).
pub use crate::link::signing::SigningSetup as Signing;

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
