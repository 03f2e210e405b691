//! MAVLink 2 message signing: the secret key from a file, and the
//! configuration rust-mavlink's connections take.
//!
//! A signed link proves every frame came from a holder of the 32-byte key;
//! with `enforce`, unsigned frames are dropped, so nothing on the radio can
//! command the vehicle or spoof the battery. Two traps:
//! - The key file is the secret: it must be readable by its owner only
//!   (mode 0600 or 0400), else [`load_key`] refuses it.
//! - A receiver with no signing set up accepts signed frames unverified, so
//!   the autopilot must have the same key for signing to mean anything.
//!
//! Timestamps (10 µs units since 2015-01-01) must never go backwards for
//! one key, or a peer that remembers the stream drops the frames, and a
//! captured frame could be replayed. A board without a real-time clock
//! boots at 1970 and may step its clock back and forth (NTP, GPS), so the
//! wall clock alone is not enough: [`Stamper`] takes the larger of the wall
//! clock and the last timestamp used or accepted (the MAVLink signing
//! guide's timestamp rules), and [`crate::link::sign_clock`] keeps a
//! reservation ahead of it on disk so a restart starts beyond every
//! timestamp used before. [`Verifier`] checks incoming frames: the
//! signature, then per stream (link id, system, component) a timestamp
//! newer than the last one accepted (a replay otherwise), and for a new
//! stream one at most a minute older than local time.
//! [`check_signing_clock`] tells the daemon when the wall clock was never
//! set and nothing was stored either, so its frames may be dropped.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use mavlink::{MAVLinkV2MessageRaw, SigningConfig, SigningData};

/// The length of a MAVLink 2 signing key.
pub const KEY_LEN: usize = 32;

/// The signing epoch (2015-01-01T00:00:00Z) in Unix seconds.
pub const SIGNING_EPOCH_UNIX_S: f64 = 1_420_070_400.0;

/// Wall-clock times before this (2024-01-01T00:00:00Z) mean the clock was
/// never set.
pub const PLAUSIBLE_WALL_CLOCK_UNIX_S: f64 = 1_704_067_200.0;

/// Why a key could not be loaded, or signing not set up.
#[derive(Debug, thiserror::Error)]
pub enum SigningError {
    #[error("{}: cannot read the signing key: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: the signing key is not a regular file", path.display())]
    NotAFile { path: PathBuf },
    #[error(
        "{}: the signing key has mode {mode:04o} and is accessible to group or others; \
         make it private with `chmod 600 {}`",
        path.display(),
        path.display()
    )]
    Permissive { path: PathBuf, mode: u32 },
    #[error(
        "{}: the signing key file has {len} bytes; expected 32 raw bytes or 64 hex digits \
         (optionally followed by a newline)",
        path.display()
    )]
    WrongSize { path: PathBuf, len: u64 },
    #[error("{}: the signing key file has 64 characters but they are not hex digits", path.display())]
    NotHex { path: PathBuf },
    #[error("{}: the signing key is all zeros, a placeholder rather than a secret", path.display())]
    ZeroKey { path: PathBuf },
    #[error(
        "the wall clock reads {now_unix_s:.0} s since 1970, before it can have been set; \
         signed frames would carry timestamps the peer rejects (set the clock by NTP or GPS first)"
    )]
    ClockNotSet { now_unix_s: f64 },
}

/// Reads a signing key: a file of exactly 32 raw bytes, or of 64 hex
/// digits with an optional trailing newline (`\n` or `\r\n`). Refuses a
/// file any group or other user can access (the error says the mode and
/// the `chmod 600` that fixes it), a file of any other size, and an
/// all-zero key. The mode and size are read from the opened file, so they
/// describe the bytes read.
pub fn load_key(path: &Path) -> Result<[u8; KEY_LEN], SigningError> {
    use std::os::unix::fs::PermissionsExt;
    let io = |source| SigningError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if !meta.is_file() {
        return Err(SigningError::NotAFile {
            path: path.to_path_buf(),
        });
    }
    let mode = meta.permissions().mode() & 0o7777;
    if mode & 0o077 != 0 {
        return Err(SigningError::Permissive {
            path: path.to_path_buf(),
            mode,
        });
    }
    let wrong_size = |len| SigningError::WrongSize {
        path: path.to_path_buf(),
        len,
    };
    if !matches!(meta.len(), 32 | 64 | 65 | 66) {
        return Err(wrong_size(meta.len()));
    }
    let mut bytes = Vec::with_capacity(66);
    file.take(67).read_to_end(&mut bytes).map_err(io)?;
    let key = parse_key(&bytes).ok_or_else(|| {
        if matches!(bytes.len(), 32 | 64 | 65 | 66) {
            SigningError::NotHex {
                path: path.to_path_buf(),
            }
        } else {
            wrong_size(bytes.len() as u64)
        }
    })?;
    if key == [0; KEY_LEN] {
        return Err(SigningError::ZeroKey {
            path: path.to_path_buf(),
        });
    }
    Ok(key)
}

/// The key in a key file's bytes: 32 raw, or 64 hex digits and an
/// optional newline.
fn parse_key(bytes: &[u8]) -> Option<[u8; KEY_LEN]> {
    if bytes.len() == KEY_LEN {
        return bytes.try_into().ok();
    }
    let hex = bytes
        .strip_suffix(b"\r\n")
        .or_else(|| bytes.strip_suffix(b"\n"))
        .unwrap_or(bytes);
    if hex.len() != 2 * KEY_LEN {
        return None;
    }
    let digit = |c: u8| (c as char).to_digit(16);
    let mut key = [0u8; KEY_LEN];
    for (k, pair) in key.iter_mut().zip(hex.chunks_exact(2)) {
        *k = u8::try_from(digit(pair[0])? * 16 + digit(pair[1])?).ok()?;
    }
    Some(key)
}

/// Whether the wall clock can sign: before 2024 it was never set, and the
/// peer would drop every frame as a replay.
pub fn check_signing_clock(now_unix_s: f64) -> Result<(), SigningError> {
    if now_unix_s.is_finite() && now_unix_s >= PLAUSIBLE_WALL_CLOCK_UNIX_S {
        Ok(())
    } else {
        Err(SigningError::ClockNotSet { now_unix_s })
    }
}

/// Signing for one link, from the config: the key, the link id this
/// daemon signs with (distinct per link, so each has its own timestamp
/// stream), and whether unsigned incoming frames are dropped.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningSetup {
    pub key: [u8; KEY_LEN],
    pub link_id: u8,
    /// Drop unsigned (and MAVLink 1) incoming frames. Without it, signed
    /// frames must still verify, but unsigned ones are accepted too: a
    /// transition setting while the peers are being given the key.
    pub enforce: bool,
}

impl std::fmt::Debug for SigningSetup {
    /// Never prints the key.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SigningSetup")
            .field("key", &"<redacted>")
            .field("link_id", &self.link_id)
            .field("enforce", &self.enforce)
            .finish()
    }
}

impl SigningSetup {
    /// The setup with the key from `path` ([`load_key`]).
    pub fn from_key_file(path: &Path, link_id: u8, enforce: bool) -> Result<Self, SigningError> {
        Ok(Self {
            key: load_key(path)?,
            link_id,
            enforce,
        })
    }

    /// rust-mavlink's configuration, for a connection's `setup_signing`:
    /// outgoing frames always signed, unsigned incoming frames allowed only
    /// when not enforcing.
    pub fn config(&self) -> SigningConfig {
        SigningConfig::new(self.key, self.link_id, true, !self.enforce)
    }

    /// The signing state for the frame-level functions
    /// (`write_v2_msg_signed`, `MavlinkReader::read_message_signed`).
    pub fn data(&self) -> SigningData {
        SigningData::from_config(self.config())
    }
}

/// Signature timestamp units per second (10 µs).
pub const TIMESTAMP_UNITS_PER_S: u64 = 100_000;

/// The largest timestamp the 48-bit field holds (year 2104).
pub const MAX_TIMESTAMP: u64 = (1 << 48) - 1;

/// How much older than local time a new stream's first timestamp may be
/// (one minute, as in the MAVLink guide, pymavlink and rust-mavlink).
pub const NEW_STREAM_WINDOW: u64 = 60 * TIMESTAMP_UNITS_PER_S;

/// The signature timestamp for a wall-clock reading in Unix seconds: 0
/// before 2015 (an unset clock) or for a non-finite reading.
pub fn timestamp_at(now_unix_s: f64) -> u64 {
    let since = now_unix_s - SIGNING_EPOCH_UNIX_S;
    if since.is_finite() && since > 0.0 {
        ((since * TIMESTAMP_UNITS_PER_S as f64) as u64).min(MAX_TIMESTAMP)
    } else {
        0
    }
}

/// The Unix time a signature timestamp stands for.
pub fn unix_s_of(timestamp: u64) -> f64 {
    SIGNING_EPOCH_UNIX_S + timestamp as f64 / TIMESTAMP_UNITS_PER_S as f64
}

/// Local signing time: never behind the wall clock, nor behind any
/// timestamp used or accepted before (`floor`, e.g. a stored reservation).
/// Pure: the wall clock's timestamp is passed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stamper {
    last: u64,
}

impl Stamper {
    /// Starts at `floor`: the next timestamp is beyond it.
    pub fn new(floor: u64) -> Self {
        Self {
            last: floor.min(MAX_TIMESTAMP),
        }
    }

    /// The timestamp for the next outgoing frame: the wall clock's, or one
    /// more than the last, whichever is later. Strictly increasing.
    pub fn next(&mut self, wall: u64) -> u64 {
        self.last = wall.max(self.last + 1).min(MAX_TIMESTAMP);
        self.last
    }

    /// Local time for judging incoming timestamps.
    pub fn now(&self, wall: u64) -> u64 {
        wall.max(self.last)
    }

    /// A verified incoming timestamp moves local time forward (never back).
    pub fn observe(&mut self, timestamp: u64) {
        self.last = self.last.max(timestamp.min(MAX_TIMESTAMP));
    }

    /// The latest timestamp used or accepted.
    pub fn last(&self) -> u64 {
        self.last
    }
}

/// Signs a frame serialised for signing (`serialize_message_for_signing`):
/// link id, timestamp, then the SHA-256-48 signature.
pub fn sign_frame(frame: &mut MAVLinkV2MessageRaw, key: &[u8; KEY_LEN], link_id: u8, ts: u64) {
    let bytes = ts.min(MAX_TIMESTAMP).to_le_bytes();
    frame
        .signature_timestamp_bytes_mut()
        .copy_from_slice(&bytes[..6]);
    *frame.signature_link_id_mut() = link_id;
    let mut sig = [0u8; 6];
    frame.calculate_signature(key, &mut sig);
    frame.signature_value_mut().copy_from_slice(&sig);
}

/// Messages accepted unsigned even when signing is enforced: RADIO_STATUS
/// (109), which SiK telemetry radios inject unsigned and which commands
/// nothing (ArduPilot's and MAVProxy's unsigned-accept callbacks make the
/// same exception).
pub const ALWAYS_UNSIGNED: [u32; 1] = [109];

/// Why an incoming frame was refused by a [`Verifier`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Refusal {
    #[error("unsigned frame on a link that enforces signing")]
    Unsigned,
    #[error("wrong signature (another key, or a tampered frame)")]
    BadSignature,
    /// Correctly signed, but not newer than the last frame of its stream:
    /// a replay (or a duplicate).
    #[error("replayed: timestamp {timestamp} not after {last} on its stream")]
    Replayed { timestamp: u64, last: u64 },
    /// Correctly signed, first of its stream, but more than a minute older
    /// than local time: a replay of an old capture.
    #[error("stale: a new stream's timestamp {timestamp} is over a minute before {local}")]
    Stale { timestamp: u64, local: u64 },
}

impl Refusal {
    /// A properly signed frame refused for its timestamp.
    pub fn is_replay(&self) -> bool {
        matches!(self, Self::Replayed { .. } | Self::Stale { .. })
    }
}

/// The receiving half of signing on one endpoint: the newest timestamp
/// accepted per stream (link id, system id, component id). Only verified
/// frames create streams, so the table is bounded by the key holders.
#[derive(Clone)]
pub struct Verifier {
    key: [u8; KEY_LEN],
    enforce: bool,
    streams: HashMap<(u8, u32, u8), u64>,
}

impl std::fmt::Debug for Verifier {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Verifier")
            .field("enforce", &self.enforce)
            .field("streams", &self.streams.len())
            .finish_non_exhaustive()
    }
}

impl Verifier {
    pub fn new(setup: &SigningSetup) -> Self {
        Self {
            key: setup.key,
            enforce: setup.enforce,
            streams: HashMap::new(),
        }
    }

    /// Checks `frame` against local time `local` ([`Stamper::now`]).
    /// `Ok(Some(ts))`: signed and verified, with its timestamp (for
    /// [`Stamper::observe`]); `Ok(None)`: unsigned, accepted because
    /// signing is not enforced. The signature is checked before the
    /// timestamp, so a forgery always counts as [`Refusal::BadSignature`]
    /// and a replay is a genuine frame seen again.
    pub fn verify(
        &mut self,
        frame: &MAVLinkV2MessageRaw,
        local: u64,
    ) -> Result<Option<u64>, Refusal> {
        if frame.incompatibility_flags() & 0x01 == 0 {
            return if self.enforce && !ALWAYS_UNSIGNED.contains(&frame.message_id()) {
                Err(Refusal::Unsigned)
            } else {
                Ok(None)
            };
        }
        let mut sig = [0u8; 6];
        frame.calculate_signature(&self.key, &mut sig);
        if sig != frame.signature_value() {
            return Err(Refusal::BadSignature);
        }
        let timestamp = frame.signature_timestamp();
        let stream = (
            frame.signature_link_id(),
            frame.system_id(),
            frame.component_id(),
        );
        match self.streams.get(&stream) {
            Some(&last) if timestamp <= last => return Err(Refusal::Replayed { timestamp, last }),
            Some(_) => {}
            None if timestamp + NEW_STREAM_WINDOW < local => {
                return Err(Refusal::Stale { timestamp, local });
            }
            None => {}
        }
        self.streams.insert(stream, timestamp);
        Ok(Some(timestamp))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::ids::{ComponentId, Identity, SystemId};
    use crate::link::telemetry::{ComponentKind, heartbeat};
    use mavlink::dialects::common::MavMessage;
    use mavlink::{MavlinkReader, MavlinkVersion};
    use std::os::unix::fs::PermissionsExt;

    const KEY_HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

    fn key() -> [u8; 32] {
        std::array::from_fn(|i| i as u8)
    }

    fn key_file(dir: &Path, name: &str, content: &[u8], mode: u32) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, content).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).unwrap();
        path
    }

    #[test]
    fn raw_and_hex_keys_load() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        assert_eq!(load_key(&key_file(d, "raw", &key(), 0o600)).unwrap(), key());
        assert_eq!(load_key(&key_file(d, "ro", &key(), 0o400)).unwrap(), key());
        for content in [
            KEY_HEX.to_string(),
            format!("{KEY_HEX}\n"),
            format!("{KEY_HEX}\r\n"),
            format!("{}\n", KEY_HEX.to_uppercase()),
        ] {
            let path = key_file(d, "hex", content.as_bytes(), 0o600);
            assert_eq!(load_key(&path).unwrap(), key(), "{content:?}");
        }
    }

    #[test]
    fn a_key_others_can_read_is_refused_with_the_fix() {
        let dir = tempfile::tempdir().unwrap();
        for mode in [0o644, 0o640, 0o604, 0o660, 0o606, 0o601] {
            let path = key_file(dir.path(), "key", &key(), mode);
            match load_key(&path) {
                Err(e @ SigningError::Permissive { mode: m, .. }) => {
                    assert_eq!(m, mode);
                    let msg = e.to_string();
                    assert!(msg.contains(&format!("{mode:04o}")), "{msg}");
                    assert!(msg.contains("chmod 600") && msg.contains("/key"), "{msg}");
                }
                other => panic!("{mode:o}: {other:?}"),
            }
        }
    }

    #[test]
    fn wrong_sizes_bad_hex_zero_keys_and_missing_files_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        for content in [
            &b""[..],
            &[7u8; 31],
            &[7u8; 33],
            &KEY_HEX.as_bytes()[..62],
            b"0001\n",
            &[b'a'; 128],
        ] {
            let path = key_file(d, "key", content, 0o600);
            match load_key(&path) {
                Err(e @ SigningError::WrongSize { .. }) => {
                    assert!(e.to_string().contains("/key"), "{e}")
                }
                other => panic!("{} bytes: {other:?}", content.len()),
            }
        }
        let not_hex = format!("{}zz\n", &KEY_HEX[..62]);
        let path = key_file(d, "key", not_hex.as_bytes(), 0o600);
        assert!(matches!(load_key(&path), Err(SigningError::NotHex { .. })));
        // 64 hex digits and a space is 65 bytes but not a key either.
        let path = key_file(d, "key", format!("{KEY_HEX} ").as_bytes(), 0o600);
        assert!(matches!(load_key(&path), Err(SigningError::NotHex { .. })));
        let path = key_file(d, "key", &[0u8; 32], 0o600);
        assert!(matches!(load_key(&path), Err(SigningError::ZeroKey { .. })));
        let missing = d.join("no-such-key");
        match load_key(&missing) {
            Err(e @ SigningError::Io { .. }) => assert!(e.to_string().contains("no-such-key")),
            other => panic!("{other:?}"),
        }
        let sub = d.join("dir");
        std::fs::create_dir(&sub).unwrap();
        std::fs::set_permissions(&sub, std::fs::Permissions::from_mode(0o700)).unwrap();
        assert!(matches!(load_key(&sub), Err(SigningError::NotAFile { .. })));
    }

    #[test]
    fn debug_never_shows_the_key() {
        let s = SigningSetup {
            key: [0xAB; 32],
            link_id: 3,
            enforce: true,
        };
        let text = format!("{s:?}");
        assert!(
            !text.contains("171") && !text.to_lowercase().contains("ab,"),
            "{text}"
        );
        assert!(text.contains("redacted") && text.contains("link_id: 3"));
    }

    const ME: Identity = Identity::new(SystemId(1), ComponentId::BATTERY);

    fn signed_frame(setup: &SigningSetup) -> Vec<u8> {
        let mut bytes = Vec::new();
        let msg = heartbeat(ComponentKind::Battery);
        mavlink::write_v2_msg_signed(&mut bytes, ME.header(), &msg, Some(&setup.data())).unwrap();
        bytes
    }

    fn unsigned_frame() -> Vec<u8> {
        let mut bytes = Vec::new();
        let msg = heartbeat(ComponentKind::Battery);
        mavlink::write_v2_msg(&mut bytes, ME.header(), &msg).unwrap();
        bytes
    }

    fn accepts(receiver: &SigningData, frame: &[u8]) -> bool {
        MavlinkReader::new(frame)
            .read_message_signed::<MavMessage>(MavlinkVersion::V2, Some(receiver))
            .is_ok()
    }

    #[test]
    fn frames_verify_with_the_key_and_only_with_it() {
        let ours = SigningSetup {
            key: key(),
            link_id: 1,
            enforce: true,
        };
        let theirs = SigningSetup {
            key: [0x5A; 32],
            ..ours.clone()
        };
        let frame = signed_frame(&ours);
        assert_eq!(
            frame.len(),
            unsigned_frame().len() + 13,
            "a signature block"
        );
        assert!(accepts(&ours.data(), &frame));
        assert!(!accepts(&theirs.data(), &frame), "another key");
        // Unsigned frames: dropped when enforcing, accepted otherwise.
        assert!(!accepts(&ours.data(), &unsigned_frame()));
        let lenient = SigningSetup {
            enforce: false,
            ..ours.clone()
        };
        assert!(accepts(&lenient.data(), &unsigned_frame()));
        // ... but a signed frame must still verify.
        let lenient_other = SigningSetup {
            key: [0x5A; 32],
            enforce: false,
            ..ours.clone()
        };
        assert!(!accepts(&lenient_other.data(), &frame));
        // A replayed frame is refused by a receiver that saw it.
        let receiver = ours.data();
        assert!(accepts(&receiver, &frame));
        assert!(!accepts(&receiver, &frame), "replay");
        // A tampered frame fails.
        let mut tampered = frame.clone();
        tampered[12] ^= 1;
        assert!(!accepts(&ours.data(), &tampered));
    }

    /// A heartbeat from `from` signed by us at `ts`.
    fn stamped(key: &[u8; 32], from: Identity, link_id: u8, ts: u64) -> MAVLinkV2MessageRaw {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(from.header(), &heartbeat(ComponentKind::Battery));
        sign_frame(&mut raw, key, link_id, ts);
        raw
    }

    #[test]
    fn our_signatures_and_rust_mavlinks_agree() {
        let setup = SigningSetup {
            key: key(),
            link_id: 4,
            enforce: true,
        };
        let wall = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_secs_f64();
        let ts = timestamp_at(wall);
        let raw = stamped(&setup.key, ME, 4, ts);
        assert!(
            accepts(&setup.data(), raw.raw_bytes()),
            "rust-mavlink verifies ours"
        );
        assert_eq!(
            (raw.signature_link_id(), raw.signature_timestamp()),
            (4, ts)
        );
        let theirs = signed_frame(&setup);
        let mut r = MavlinkReader::new(&theirs[..]);
        let Ok(mavlink::MAVLinkMessageRaw::V2(raw)) = r.read_any_raw_message::<MavMessage>() else {
            panic!("not a v2 frame")
        };
        let mut v = Verifier::new(&setup);
        assert!(
            matches!(v.verify(&raw, 0), Ok(Some(_))),
            "we verify rust-mavlink's"
        );
    }

    #[test]
    fn the_verifier_refuses_forgeries_replays_and_old_new_streams() {
        let setup = SigningSetup {
            key: key(),
            link_id: 1,
            enforce: true,
        };
        let now = timestamp_at(1_765_000_000.0);
        let mut v = Verifier::new(&setup);
        let first = stamped(&setup.key, ME, 1, now);
        assert_eq!(v.verify(&first, now), Ok(Some(now)));
        // The same frame again, and an older one of the same stream.
        assert_eq!(
            v.verify(&first, now),
            Err(Refusal::Replayed {
                timestamp: now,
                last: now
            })
        );
        let older = stamped(&setup.key, ME, 1, now - 1);
        assert!(v.verify(&older, now).unwrap_err().is_replay());
        // A forgery with a fresh timestamp is a bad signature, not a replay.
        let forged = stamped(&[0x5A; 32], ME, 1, now + 5);
        assert_eq!(v.verify(&forged, now), Err(Refusal::BadSignature));
        // A new stream (another link id) may start up to a minute back...
        let recent = stamped(&setup.key, ME, 2, now - NEW_STREAM_WINDOW + 1);
        assert!(v.verify(&recent, now).is_ok());
        // ... but not a capture from longer ago.
        let old = stamped(&setup.key, ME, 3, now - NEW_STREAM_WINDOW - 1);
        assert!(matches!(v.verify(&old, now), Err(Refusal::Stale { .. })));
        // Unsigned: refused when enforcing, accepted otherwise.
        let mut plain = MAVLinkV2MessageRaw::new();
        plain.serialize_message(ME.header(), &heartbeat(ComponentKind::Battery));
        assert_eq!(v.verify(&plain, now), Err(Refusal::Unsigned));
        // ... except a radio's RADIO_STATUS.
        let mut radio = MAVLinkV2MessageRaw::new();
        radio.serialize_message(
            Identity::new(SystemId(51), ComponentId(68)).header(),
            &MavMessage::RADIO_STATUS(Default::default()),
        );
        assert_eq!(v.verify(&radio, now), Ok(None));
        let mut lenient = Verifier::new(&SigningSetup {
            enforce: false,
            ..setup.clone()
        });
        assert_eq!(lenient.verify(&plain, now), Ok(None));
        assert_eq!(lenient.verify(&forged, now), Err(Refusal::BadSignature));
    }

    #[test]
    fn the_stamper_never_goes_back() {
        let mut s = Stamper::new(1000);
        assert_eq!(s.next(0), 1001, "an unset clock: beyond the floor");
        assert_eq!(s.next(5000), 5000);
        assert_eq!(s.next(4000), 5001, "the clock stepped back");
        s.observe(9000);
        assert_eq!(s.now(0), 9000);
        assert_eq!(s.next(0), 9001);
        s.observe(10);
        assert_eq!(s.last(), 9001);
        assert_eq!(timestamp_at(SIGNING_EPOCH_UNIX_S - 5.0), 0);
        assert_eq!(timestamp_at(f64::NAN), 0);
        assert_eq!(timestamp_at(SIGNING_EPOCH_UNIX_S + 1.5), 150_000);
        assert!((unix_s_of(150_000) - SIGNING_EPOCH_UNIX_S - 1.5).abs() < 1e-6);
    }

    #[test]
    fn signing_needs_a_set_clock() {
        assert!(check_signing_clock(1_750_000_000.0).is_ok());
        for bad in [0.0, 86_400.0, SIGNING_EPOCH_UNIX_S + 10.0, f64::NAN] {
            let err = check_signing_clock(bad).unwrap_err();
            assert!(err.to_string().contains("NTP"), "{err}");
        }
    }
}
