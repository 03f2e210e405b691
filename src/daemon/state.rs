//! The estimator's state on disk, and whether to resume from it.
//!
//! The daemon saves a [`PersistedState`] every few seconds and at shutdown
//! with [`save_atomic`], and on start reads it back with [`load`] (or
//! [`load_matching`]) and asks [`decide_resume`] whether it still describes
//! the pack on the connector. Resuming keeps what a restart would otherwise
//! throw away: the counted charge, the learnt current-sensor offset and gain,
//! the resistance scale and the pack's OCV offset, and an SOC that under
//! load or on the flat middle of the OCV curve a fresh voltage lookup gets
//! several percent wrong.
//!
//! # File format
//! UTF-8 text: a pretty-printed JSON object, a newline, then one checksum
//! line, and a final newline:
//!
//! ```text
//! {
//!   "kind": "socpilot-estimator-state",
//!   "format": 1,
//!   "profile_name": "zippy-5000-4s",
//!   ...
//! }
//! socpilot-state-crc32 89abcdef
//! ```
//!
//! The checksum is CRC-32 (IEEE 802.3, the zlib polynomial, written out
//! below in a dozen lines rather than adding a crate for it) over every byte
//! before the checksum line. CRC-32 catches every single flipped bit and
//! every burst up to 32 bits; a truncated file loses its checksum line. A
//! file whose last line is not a checksum line is torn, or someone else's:
//! JSON without the `kind` marker is reported as foreign, anything else as
//! corrupt. `format` is [`FORMAT_VERSION`]; a file of another version is
//! refused by name rather than misread.
//!
//! # Atomicity
//! [`save_atomic`] writes a temporary file in the same directory, fsyncs
//! it, renames it over the state file and fsyncs the directory: after a
//! crash or `kill -9` at any moment the state file is either the old one or
//! the new one, whole. A temporary file left behind by a crash is never read
//! (and the next save removes it).
//!
//! # Floating point
//! serde_json without its `float_roundtrip` feature may parse a number a
//! unit in the last place away from the one it wrote. Nothing here depends
//! on exact equality (validation allows it), but an exact round trip needs
//! that feature.

use std::fs::File;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::battery::estimator::{Estimator, EstimatorSnapshot, RestoreError};
use crate::battery::profile::Profile;
use crate::battery::table::MonotoneCubic;
pub use crate::config::ResumePolicy;
use crate::units::Volts;

/// The version of the file layout this build reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// The `kind` field that marks a state file as socpilot's.
pub const KIND: &str = "socpilot-estimator-state";

/// The start of the checksum line (followed by 8 lowercase hex digits).
const CHECKSUM_PREFIX: &[u8] = b"socpilot-state-crc32 ";

/// A state file is a few kilobytes; anything much larger is not one, and is
/// not read into memory.
const MAX_FILE_BYTES: u64 = 1 << 20;

/// Wall-clock times before this (2024-01-01T00:00:00Z) mean the clock was
/// never set: a board without a real-time clock boots at 1970 until NTP or
/// GPS sets it.
pub const PLAUSIBLE_WALL_CLOCK_UNIX_S: f64 = 1_704_067_200.0;

/// How far the wall clock may read behind the saved time before the age
/// counts as unknown (NTP slews and rounding).
const CLOCK_SLACK_S: f64 = 2.0;

/// What the daemon saves: the estimator's snapshot and what is needed to
/// judge, at the next start, whether it still applies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersistedState {
    /// [`FORMAT_VERSION`] of the build that wrote it.
    pub format: u32,
    /// The pack profile the estimator ran with.
    pub profile_name: String,
    /// The profile's total capacity (all parallel packs), mAh.
    pub capacity_mah: f64,
    /// CRC-32 of the profile's parameters ([`profile_fingerprint`]): an
    /// edited profile under the same name is a different pack model.
    pub profile_fingerprint: String,
    /// Wall-clock time of the save, seconds since the Unix epoch. Only to
    /// judge the state's age across restarts; the estimator itself runs on
    /// the monotonic clock.
    pub saved_wall_unix_s: f64,
    /// The kernel's boot id at the save (`/proc/sys/kernel/random/boot_id`):
    /// within one boot the wall clock measures the age; across boots, on a
    /// board that restores its clock from a file, it may not.
    pub boot_id: Option<String>,
    /// CLOCK_BOOTTIME at the save, seconds: within one boot it measures the
    /// age whatever the wall clock does (an NTP step, a board without a
    /// real-time clock setting its time late). Absent in older files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saved_boottime_s: Option<f64>,
    pub estimator: EstimatorSnapshot,
}

impl PersistedState {
    /// The state to save for `estimator` running on `profile`.
    pub fn new(
        profile: &Profile,
        estimator: &Estimator,
        now_wall_unix_s: f64,
        boot_id: Option<String>,
    ) -> Self {
        Self {
            format: FORMAT_VERSION,
            profile_name: profile.name().to_string(),
            capacity_mah: profile_capacity_mah(profile),
            profile_fingerprint: profile_fingerprint(profile),
            saved_wall_unix_s: now_wall_unix_s,
            boot_id,
            saved_boottime_s: None,
            estimator: estimator.snapshot(),
        }
    }

    /// The same, stamped with the boot clock ([`read_boottime_s`]).
    pub fn with_boottime(mut self, boottime_s: Option<f64>) -> Self {
        self.saved_boottime_s = boottime_s.filter(|t| t.is_finite() && *t >= 0.0);
        self
    }

    /// How the saved profile differs from `profile`, if it does.
    pub fn profile_change(&self, profile: &Profile) -> Option<ProfileChange> {
        let current = profile_capacity_mah(profile);
        if self.profile_name != profile.name() {
            Some(ProfileChange::Name {
                saved: self.profile_name.clone(),
                current: profile.name().to_string(),
            })
        } else if (self.capacity_mah - current).abs() > 1e-6 * current {
            Some(ProfileChange::Capacity {
                saved_mah: self.capacity_mah,
                current_mah: current,
            })
        } else if self.profile_fingerprint != profile_fingerprint(profile) {
            Some(ProfileChange::Parameters {
                name: self.profile_name.clone(),
            })
        } else {
            None
        }
    }

    fn validate(&self) -> Result<(), String> {
        if !self.capacity_mah.is_finite() || self.capacity_mah <= 0.0 {
            return Err(format!("capacity_mah is {}", self.capacity_mah));
        }
        if !self.saved_wall_unix_s.is_finite() {
            return Err(format!("saved_wall_unix_s is {}", self.saved_wall_unix_s));
        }
        self.estimator
            .validate()
            .map_err(|e| format!("estimator: {e}"))
    }
}

/// The profile's total capacity (all parallel packs), mAh.
fn profile_capacity_mah(profile: &Profile) -> f64 {
    profile.capacity_ah() * 1000.0
}

/// A short fingerprint of everything in the profile (CRC-32 of its JSON
/// form, 8 hex digits).
pub fn profile_fingerprint(profile: &Profile) -> String {
    let bytes = serde_json::to_vec(&profile.spec).unwrap_or_default();
    format!("{:08x}", crc32(&bytes))
}

/// How a saved state's profile differs from the configured one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileChange {
    #[error("saved for profile {saved:?}, configured profile is {current:?}")]
    Name { saved: String, current: String },
    #[error("saved for {saved_mah} mAh, the configured profile has {current_mah} mAh")]
    Capacity { saved_mah: f64, current_mah: f64 },
    #[error("profile {name:?} has been edited since the save")]
    Parameters { name: String },
}

/// Why the content of a file is unusable though it could be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CorruptReason {
    #[error("the file is empty")]
    Empty,
    #[error("no checksum line at the end: torn by a crash, or not a socpilot state file")]
    MissingChecksum,
    #[error("the checksum line is malformed")]
    MalformedChecksum,
    #[error("checksum mismatch (file says {stored:08x}, content is {computed:08x})")]
    ChecksumMismatch { stored: u32, computed: u32 },
}

/// Why a state file could not be saved or loaded. Every variant names the
/// file; none of them is a reason to stop the daemon (start from OCV
/// instead, and say why).
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    #[error("{}: cannot {action}: {source}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: corrupt state file: {reason}", path.display())]
    Corrupt {
        path: PathBuf,
        reason: CorruptReason,
    },
    #[error("{}: not a socpilot state file: {reason}", path.display())]
    Foreign { path: PathBuf, reason: String },
    #[error(
        "{}: state file format {found}, this build reads format {supported}",
        path.display()
    )]
    UnsupportedVersion {
        path: PathBuf,
        found: u64,
        supported: u32,
    },
    #[error("{}: {change}", path.display())]
    ProfileMismatch {
        path: PathBuf,
        change: ProfileChange,
    },
    #[error("{}: state file is intact but its content is unusable: {reason}", path.display())]
    Invalid { path: PathBuf, reason: String },
}

fn io_error(path: &Path, action: &'static str) -> impl FnOnce(std::io::Error) -> StateError {
    let path = path.to_path_buf();
    move |source| StateError::Io {
        path,
        action,
        source,
    }
}

/// CRC-32/ISO-HDLC (the zlib and Ethernet CRC), bit by bit: a state file is
/// a few kilobytes, saved every few seconds, so a table buys nothing.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = (crc >> 1) ^ (0xEDB8_8320 & (crc & 1).wrapping_neg());
        }
    }
    !crc
}

/// The body with its checksum line appended.
fn seal(mut body: Vec<u8>) -> Vec<u8> {
    if body.last() != Some(&b'\n') {
        body.push(b'\n');
    }
    let crc = crc32(&body);
    body.extend_from_slice(CHECKSUM_PREFIX);
    body.extend_from_slice(format!("{crc:08x}\n").as_bytes());
    body
}

#[derive(Serialize)]
struct Body<'a> {
    kind: &'static str,
    #[serde(flatten)]
    state: &'a PersistedState,
}

/// The file content for `state`.
fn encode(state: &PersistedState) -> Result<Vec<u8>, String> {
    serde_json::to_vec_pretty(&Body { kind: KIND, state })
        .map(seal)
        .map_err(|e| e.to_string())
}

/// The body of a sealed file, checked against its checksum line.
fn unseal(bytes: &[u8]) -> Result<&[u8], CorruptReason> {
    if bytes.is_empty() {
        return Err(CorruptReason::Empty);
    }
    // The last line, without its newline (a missing final newline is a
    // torn write and fails the exact match below).
    let content = bytes.strip_suffix(b"\n").unwrap_or(bytes);
    let start = content
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |i| i + 1);
    let line = &content[start..];
    let Some(hex) = line.strip_prefix(CHECKSUM_PREFIX) else {
        return Err(CorruptReason::MissingChecksum);
    };
    if bytes.last() != Some(&b'\n')
        || hex.len() != 8
        || !hex.iter().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f'))
    {
        return Err(CorruptReason::MalformedChecksum);
    }
    let stored = std::str::from_utf8(hex)
        .ok()
        .and_then(|h| u32::from_str_radix(h, 16).ok())
        .ok_or(CorruptReason::MalformedChecksum)?;
    let body = &bytes[..start];
    let computed = crc32(body);
    if stored != computed {
        return Err(CorruptReason::ChecksumMismatch { stored, computed });
    }
    Ok(body)
}

/// Decodes file content read from `path` (named in the errors).
fn decode(path: &Path, bytes: &[u8]) -> Result<PersistedState, StateError> {
    let corrupt = |reason| StateError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    let foreign = |reason: &str| StateError::Foreign {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    };
    let invalid = |reason: String| StateError::Invalid {
        path: path.to_path_buf(),
        reason,
    };
    let body = match unseal(bytes) {
        Ok(body) => body,
        Err(CorruptReason::MissingChecksum) => {
            // Ours, torn just before the checksum line? Or some other JSON?
            return Err(match serde_json::from_slice::<serde_json::Value>(bytes) {
                Ok(v) if v.get("kind").and_then(|k| k.as_str()) == Some(KIND) => {
                    corrupt(CorruptReason::MissingChecksum)
                }
                Ok(_) => foreign("JSON without socpilot's kind marker and checksum line"),
                Err(_) => corrupt(CorruptReason::MissingChecksum),
            });
        }
        Err(reason) => return Err(corrupt(reason)),
    };
    let mut value: serde_json::Value =
        serde_json::from_slice(body).map_err(|e| invalid(format!("not JSON: {e}")))?;
    let Some(object) = value.as_object_mut() else {
        return Err(foreign("not a JSON object"));
    };
    match object.remove("kind") {
        Some(serde_json::Value::String(k)) if k == KIND => {}
        _ => return Err(foreign("no \"kind\": \"socpilot-estimator-state\" marker")),
    }
    match object.get("format").and_then(|f| f.as_u64()) {
        Some(v) if v == u64::from(FORMAT_VERSION) => {}
        Some(found) => {
            return Err(StateError::UnsupportedVersion {
                path: path.to_path_buf(),
                found,
                supported: FORMAT_VERSION,
            });
        }
        None => return Err(invalid("no numeric \"format\" field".into())),
    }
    let state: PersistedState =
        serde_json::from_value(value).map_err(|e| invalid(e.to_string()))?;
    state.validate().map_err(invalid)?;
    Ok(state)
}

/// Reads the state file at `path`. `Ok(None)` when there is none (first
/// start); a typed error naming the file when it is unreadable, corrupt,
/// foreign, of another format version, or intact but invalid. Never
/// panics, whatever the file holds.
pub fn load(path: &Path) -> Result<Option<PersistedState>, StateError> {
    let file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io_error(path, "open")(e)),
    };
    let meta = file.metadata().map_err(io_error(path, "stat"))?;
    if !meta.is_file() {
        return Err(StateError::Foreign {
            path: path.to_path_buf(),
            reason: "not a regular file".into(),
        });
    }
    if meta.len() > MAX_FILE_BYTES {
        return Err(StateError::Foreign {
            path: path.to_path_buf(),
            reason: format!(
                "{} bytes, far larger than a state file ({} bytes at most)",
                meta.len(),
                MAX_FILE_BYTES
            ),
        });
    }
    let mut bytes = Vec::new();
    file.take(MAX_FILE_BYTES)
        .read_to_end(&mut bytes)
        .map_err(io_error(path, "read"))?;
    decode(path, &bytes).map(Some)
}

/// [`load`], and refuse a state saved for another profile
/// ([`StateError::ProfileMismatch`]).
pub fn load_matching(path: &Path, profile: &Profile) -> Result<Option<PersistedState>, StateError> {
    match load(path)? {
        Some(state) => match state.profile_change(profile) {
            Some(change) => Err(StateError::ProfileMismatch {
                path: path.to_path_buf(),
                change,
            }),
            None => Ok(Some(state)),
        },
        None => Ok(None),
    }
}

/// Writes `state` to `path` atomically: a temporary file in the same
/// directory, written and fsynced, renamed over `path`, then the directory
/// fsynced so the rename itself survives a power cut. A state that would
/// not load back (a non-finite or out-of-range value) is refused and the
/// old file kept. The file is created with mode 0600.
pub fn save_atomic(path: &Path, state: &PersistedState) -> Result<(), StateError> {
    state.validate().map_err(|reason| StateError::Invalid {
        path: path.to_path_buf(),
        reason: format!("refusing to save: {reason}"),
    })?;
    let bytes = encode(state).map_err(|reason| StateError::Invalid {
        path: path.to_path_buf(),
        reason,
    })?;
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| StateError::Invalid {
            path: path.to_path_buf(),
            reason: "the path has no UTF-8 file name".into(),
        })?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let prefix = format!(".{name}.");
    remove_stale_temporaries(dir, &prefix);
    let mut tmp = tempfile::Builder::new()
        .prefix(&prefix)
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(io_error(path, "create a temporary file next to"))?;
    tmp.write_all(&bytes)
        .map_err(io_error(path, "write the temporary file for"))?;
    tmp.as_file()
        .sync_all()
        .map_err(io_error(path, "fsync the temporary file for"))?;
    tmp.persist(path)
        .map_err(|e| io_error(path, "rename the temporary file over")(e.error))?;
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_error(dir, "fsync the directory"))?;
    Ok(())
}

/// Removes temporary files an interrupted save left behind (best effort:
/// they are never read, only untidy).
fn remove_stale_temporaries(dir: &Path, prefix: &str) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        if name.starts_with(prefix) && name.ends_with(".tmp") {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// The kernel's id of this boot, if the platform has one.
/// Seconds since boot on CLOCK_BOOTTIME: monotonic across process restarts
/// within one boot, counting suspend, never stepped by NTP or `date`.
pub fn read_boottime_s() -> Option<f64> {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the given pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_BOOTTIME, &mut ts) };
    (rc == 0).then_some(ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9)
}

pub fn read_boot_id() -> Option<String> {
    let id = std::fs::read_to_string("/proc/sys/kernel/random/boot_id").ok()?;
    let id = id.trim();
    (!id.is_empty()).then(|| id.to_string())
}

/// What is known at start-up, for [`decide_resume`].
#[derive(Debug, Clone, Copy)]
pub struct ResumeContext<'a> {
    /// The configured profile.
    pub profile: &'a Profile,
    /// The wall clock now, seconds since the Unix epoch.
    pub now_wall_unix_s: f64,
    /// This boot's id ([`read_boot_id`]).
    pub boot_id: Option<&'a str>,
    /// The boot clock now ([`read_boottime_s`]).
    pub now_boottime_s: Option<f64>,
    /// The pack voltage after the current has stayed below the rest
    /// threshold for the estimator's rest time; `None` when the pack is
    /// under load (or not yet rested).
    pub rested_voltage: Option<Volts>,
}

/// How old the saved state is, as far as the clocks tell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StateAge {
    /// Saved in this boot: the wall clock's difference is the age.
    Known(f64),
    /// Saved in another boot: the wall clock may have been restored from a
    /// saved time (fake-hwclock) rather than kept, so the age is at least
    /// this.
    AtLeast(f64),
    /// The clock cannot tell: it reads before the save (set back, or a
    /// board without a real-time clock booting at 1970), or it was never
    /// set after a reboot.
    Unknown(&'static str),
}

impl std::fmt::Display for StateAge {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Known(s) => write!(f, "{s:.0} s old"),
            Self::AtLeast(s) => write!(f, "at least {s:.0} s old"),
            Self::Unknown(why) => write!(f, "of unknown age ({why})"),
        }
    }
}

/// Why the estimator starts afresh from OCV instead of the saved state.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReinitReason {
    #[error("the saved state no longer fits: {0}")]
    ProfileChanged(ProfileChange),
    #[error("the saved estimator had not started (no usable sample before the save)")]
    NotInitialised,
    #[error("the saved estimator state is invalid: {0}")]
    InvalidSnapshot(RestoreError),
    #[error("the saved state is {age} (limit {max_age_s:.0} s)")]
    TooOld { age: StateAge, max_age_s: f64 },
    #[error("the saved state is {age} and no rested voltage is available to confirm it")]
    Unconfirmed { age: StateAge },
    #[error(
        "the rested voltage {volts:.3} V reads {voltage_soc_pct:.1} % SOC, the saved state \
         {saved_soc_pct:.1} % (tolerance {tolerance_pct} pp): another pack, or one used meanwhile"
    )]
    RestedVoltageDisagrees {
        volts: f64,
        voltage_soc_pct: f64,
        saved_soc_pct: f64,
        tolerance_pct: f64,
    },
}

/// The outcome of [`decide_resume`].
#[derive(Debug, Clone, PartialEq)]
pub enum ResumeDecision {
    /// Resume the saved state ([`Estimator::resume`]), of this age.
    Resume { age: StateAge },
    /// Start from OCV, and log why.
    Reinitialise(ReinitReason),
}

/// Whether the saved state may be resumed.
///
/// - A changed profile, a snapshot that never started or does not
///   validate: reinitialise.
/// - Age ([`StateAge`]): within the same boot from the boot clock when
///   both ends have it (immune to wall-clock steps), else from the wall
///   clock, trusted; across a reboot it is only a lower bound (or unknown when the
///   clock reads before 2024, never set); a clock that reads before the save
///   makes it unknown. An age (or lower bound) beyond `max_age_s`:
///   reinitialise.
/// - A rested voltage, when given, must read (through the profile's OCV
///   curve, corrected by the saved pack's learnt OCV offset) within
///   `soc_tolerance_pct` of the saved SOC, whatever the age.
/// - Without a known age, only a rested voltage that agrees can vouch for
///   the state: otherwise reinitialise. (A pack swapped while the board was
///   off rests on the bench; a daemon restarted in flight is in the same
///   boot, with a known age.)
pub fn decide_resume(
    saved: &PersistedState,
    ctx: &ResumeContext<'_>,
    policy: &ResumePolicy,
) -> ResumeDecision {
    use ReinitReason as R;
    if let Some(change) = saved.profile_change(ctx.profile) {
        return ResumeDecision::Reinitialise(R::ProfileChanged(change));
    }
    if let Err(e) = saved.estimator.validate() {
        return ResumeDecision::Reinitialise(R::InvalidSnapshot(e));
    }
    if !saved.estimator.initialised {
        return ResumeDecision::Reinitialise(R::NotInitialised);
    }
    let age = state_age(saved, ctx);
    match age {
        StateAge::Known(a) | StateAge::AtLeast(a) if !at_most(a, policy.max_age_s) => {
            return ResumeDecision::Reinitialise(R::TooOld {
                age,
                max_age_s: policy.max_age_s,
            });
        }
        _ => {}
    }
    let rested = ctx.rested_voltage.map(|v| v.0).filter(|v| v.is_finite());
    if let Some(volts) = rested {
        let saved_soc_pct = saved.estimator.soc_fraction().unwrap_or(0.0) * 100.0;
        let offset = saved.estimator.ocv_offset_v().unwrap_or(0.0);
        let voltage_soc_pct = MonotoneCubic::new(&ctx.profile.ocv).invert(volts - offset);
        if !at_most(
            (voltage_soc_pct - saved_soc_pct).abs(),
            policy.soc_tolerance_pct,
        ) {
            return ResumeDecision::Reinitialise(R::RestedVoltageDisagrees {
                volts,
                voltage_soc_pct,
                saved_soc_pct,
                tolerance_pct: policy.soc_tolerance_pct,
            });
        }
    }
    match age {
        StateAge::Known(_) => ResumeDecision::Resume { age },
        _ if rested.is_some() => ResumeDecision::Resume { age },
        _ => ResumeDecision::Reinitialise(R::Unconfirmed { age }),
    }
}

/// `x <= limit`, false when either is NaN (a NaN never passes a check).
fn at_most(x: f64, limit: f64) -> bool {
    x <= limit
}

fn state_age(saved: &PersistedState, ctx: &ResumeContext<'_>) -> StateAge {
    let same_boot = matches!((saved.boot_id.as_deref(), ctx.boot_id), (Some(a), Some(b)) if a == b);
    // Within one boot the boot clock is the age, whatever the wall clock
    // did meanwhile.
    if same_boot
        && let (Some(then), Some(now)) = (saved.saved_boottime_s, ctx.now_boottime_s)
        && (now - then).is_finite()
        && now >= then
    {
        return StateAge::Known(now - then);
    }
    let now = ctx.now_wall_unix_s;
    let raw = now - saved.saved_wall_unix_s;
    if !raw.is_finite() {
        return StateAge::Unknown("the wall clock reads no number");
    }
    if raw < -CLOCK_SLACK_S {
        return StateAge::Unknown(
            "the wall clock reads before the save: set back, or a board without a \
             real-time clock",
        );
    }
    let raw = raw.max(0.0);
    if same_boot {
        StateAge::Known(raw)
    } else if now < PLAUSIBLE_WALL_CLOCK_UNIX_S {
        StateAge::Unknown("rebooted since the save and the wall clock is not set")
    } else {
        StateAge::AtLeast(raw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::battery::estimator::EstimatorConfig;
    use crate::sample::Sample;
    use crate::units::{Amps, Seconds};
    use proptest::prelude::*;

    const NOW: f64 = 1_750_000_000.0;
    const BOOT: &str = "6f1c0d3e-8d1a-4c55-9a57-2f6f3f1b9a11";

    fn zippy() -> Profile {
        Profile::builtin("zippy-5000-4s").unwrap()
    }

    /// An estimator that has rested at `volts`, then drawn 10 A for 20 s.
    fn used_estimator(profile: &Profile, volts: f64) -> Estimator {
        let mut est = Estimator::new(profile, &EstimatorConfig::default());
        for k in 0..60 {
            let t = f64::from(k) * 0.1;
            est.update(&Sample::new(Seconds(t), Volts(volts), Amps(0.1)));
        }
        for k in 0..200 {
            let t = 6.0 + f64::from(k) * 0.1;
            est.update(&Sample::new(Seconds(t), Volts(volts - 0.3), Amps(10.0)));
        }
        est
    }

    /// A used estimator's state (built once: the property tests take many).
    fn state() -> PersistedState {
        static STATE: std::sync::OnceLock<PersistedState> = std::sync::OnceLock::new();
        STATE
            .get_or_init(|| {
                let p = zippy();
                PersistedState::new(&p, &used_estimator(&p, 15.8), NOW, Some(BOOT.into()))
            })
            .clone()
    }

    #[test]
    fn within_a_boot_the_boot_clock_measures_the_age_whatever_the_wall_clock_does() {
        let p = zippy();
        let policy = ResumePolicy::default();
        // Saved 100 s after boot; resumed 30 s later on the boot clock,
        // under load (no rested voltage to vouch for it).
        let saved = state().with_boottime(Some(100.0));
        for wall_jump in [0.0, 86_400.0, -86_400.0, -NOW] {
            let ctx = ResumeContext {
                now_boottime_s: Some(130.0),
                ..ctx(&p, NOW + 30.0 + wall_jump, Some(BOOT), None)
            };
            assert_eq!(
                decide_resume(&saved, &ctx, &policy),
                ResumeDecision::Resume {
                    age: StateAge::Known(30.0)
                },
                "wall clock stepped by {wall_jump} s"
            );
        }
        // An old file without the boot clock: the wall clock decides, and a
        // clock set back leaves the age unknown, so the state is not
        // trusted without a rested voltage.
        let old = state();
        let back = ResumeContext {
            now_boottime_s: Some(130.0),
            ..ctx(&p, NOW - 86_400.0, Some(BOOT), None)
        };
        assert!(matches!(
            decide_resume(&old, &back, &policy),
            ResumeDecision::Reinitialise(ReinitReason::Unconfirmed { .. })
        ));
        // Another boot: the boot clock says nothing.
        let other = ResumeContext {
            now_boottime_s: Some(130.0),
            ..ctx(&p, NOW + 30.0, Some("another-boot"), None)
        };
        assert!(matches!(
            decide_resume(&saved, &other, &policy),
            ResumeDecision::Reinitialise(ReinitReason::Unconfirmed { .. })
        ));
        // The stamp survives the file format.
        let back_again = decode(Path::new("state.json"), &encode(&saved).unwrap()).unwrap();
        assert_eq!(back_again.saved_boottime_s, Some(100.0));
        assert!(read_boottime_s().is_some_and(|t| t > 0.0));
    }

    fn file_bytes(state: &PersistedState) -> Vec<u8> {
        encode(state).unwrap()
    }

    /// Two states equal but for a unit in the last place of any number
    /// (serde_json's default float parsing).
    fn assert_close(a: &PersistedState, b: &PersistedState) {
        fn walk(a: &serde_json::Value, b: &serde_json::Value, at: &str) {
            use serde_json::Value as V;
            match (a, b) {
                (V::Number(x), V::Number(y)) => {
                    let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
                    assert!(
                        (x - y).abs() <= 4.0 * f64::EPSILON * x.abs().max(y.abs()),
                        "{at}: {x} vs {y}"
                    );
                }
                (V::Array(x), V::Array(y)) => {
                    assert_eq!(x.len(), y.len(), "{at}");
                    for (i, (x, y)) in x.iter().zip(y).enumerate() {
                        walk(x, y, &format!("{at}[{i}]"));
                    }
                }
                (V::Object(x), V::Object(y)) => {
                    assert_eq!(x.len(), y.len(), "{at}");
                    for (k, xv) in x {
                        walk(xv, &y[k], &format!("{at}.{k}"));
                    }
                }
                _ => assert_eq!(a, b, "{at}"),
            }
        }
        walk(
            &serde_json::to_value(a).unwrap(),
            &serde_json::to_value(b).unwrap(),
            "",
        );
    }

    #[test]
    fn crc32_is_the_zlib_crc() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn save_then_load_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        assert!(load(&path).unwrap().is_none(), "absent file is None");
        let s = state();
        save_atomic(&path, &s).unwrap();
        let back = load(&path).unwrap().unwrap();
        assert_close(&back, &s);
        assert!(load_matching(&path, &zippy()).unwrap().is_some());
        // Overwrite with a newer state; nothing else is left in the directory.
        let mut newer = s.clone();
        newer.saved_wall_unix_s += 5.0;
        save_atomic(&path, &newer).unwrap();
        assert_eq!(load(&path).unwrap().unwrap().saved_wall_unix_s, NOW + 5.0);
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("state.json")]);
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        // The file is readable text ending in the checksum line.
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("{\n  \"kind\": \"socpilot-estimator-state\""));
        let last = text.lines().last().unwrap();
        assert!(
            last.starts_with("socpilot-state-crc32 ") && last.len() == 29,
            "{last}"
        );
    }

    #[test]
    fn restored_from_file_the_estimator_carries_on() {
        let p = zippy();
        let est = used_estimator(&p, 15.8);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        save_atomic(&path, &PersistedState::new(&p, &est, NOW, None)).unwrap();
        let saved = load_matching(&path, &p).unwrap().unwrap();
        let mut fresh = Estimator::new(&p, &EstimatorConfig::default());
        fresh.resume(&saved.estimator).unwrap();
        let (a, b) = (est.estimate(), fresh.estimate());
        assert!((a.soc.0 - b.soc.0).abs() < 1e-12);
        assert_eq!(a.status, b.status);
        assert!((a.consumed_mah - b.consumed_mah).abs() < 1e-9);
    }

    fn corrupt_reason(path: &Path) -> CorruptReason {
        match load(path) {
            Err(StateError::Corrupt { path: p, reason }) => {
                assert_eq!(p, path);
                reason
            }
            other => panic!("expected Corrupt, got {other:?}"),
        }
    }

    #[test]
    fn every_truncation_is_corrupt() {
        let bytes = file_bytes(&state());
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        for len in 0..bytes.len() {
            std::fs::write(&path, &bytes[..len]).unwrap();
            let reason = corrupt_reason(&path);
            if len == 0 {
                assert_eq!(reason, CorruptReason::Empty);
            }
        }
        std::fs::write(&path, &bytes).unwrap();
        assert!(load(&path).unwrap().is_some());
    }

    #[test]
    fn every_flipped_byte_is_corrupt() {
        // Decoded in memory (what `load` does after reading the file; the
        // truncation test goes through real files): thousands of cases.
        let bytes = file_bytes(&state());
        let path = Path::new("state.json");
        for i in 0..bytes.len() {
            for mask in [0x01u8, 0x80, 0xFF] {
                let mut b = bytes.clone();
                b[i] ^= mask;
                match decode(path, &b) {
                    Err(StateError::Corrupt { .. }) => {}
                    other => panic!("byte {i} ^ {mask:#x}: expected Corrupt, got {other:?}"),
                }
            }
        }
    }

    #[test]
    fn empty_garbage_and_foreign_files_are_typed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        std::fs::write(&path, b"").unwrap();
        assert_eq!(corrupt_reason(&path), CorruptReason::Empty);
        std::fs::write(&path, b"[Unit]\nDescription=not a state\n").unwrap();
        assert_eq!(corrupt_reason(&path), CorruptReason::MissingChecksum);
        for foreign in [&b"{\"soc\": 50}\n"[..], b"[1, 2, 3]", b"null"] {
            std::fs::write(&path, foreign).unwrap();
            let err = load(&path).unwrap_err();
            assert!(matches!(err, StateError::Foreign { .. }), "{err}");
            assert!(err.to_string().contains("state.json"), "{err}");
        }
        // Sealed, but not ours.
        std::fs::write(&path, seal(b"{\"soc\": 50}".to_vec())).unwrap();
        assert!(matches!(load(&path), Err(StateError::Foreign { .. })));
        std::fs::write(&path, seal(b"[1]".to_vec())).unwrap();
        assert!(matches!(load(&path), Err(StateError::Foreign { .. })));
        // A directory where the file should be.
        let sub = dir.path().join("dir");
        std::fs::create_dir(&sub).unwrap();
        assert!(matches!(load(&sub), Err(StateError::Foreign { .. })));
        // Far too large.
        std::fs::write(&path, vec![b' '; MAX_FILE_BYTES as usize + 1]).unwrap();
        assert!(matches!(load(&path), Err(StateError::Foreign { .. })));
    }

    /// The JSON body of `state`, edited, sealed with a valid checksum.
    fn sealed_with(state: &PersistedState, edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
        let mut v = serde_json::to_value(Body { kind: KIND, state }).unwrap();
        edit(&mut v);
        seal(serde_json::to_vec_pretty(&v).unwrap())
    }

    #[test]
    fn version_profile_and_content_errors_are_typed() {
        let s = state();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        std::fs::write(&path, sealed_with(&s, |v| v["format"] = 2.into())).unwrap();
        match load(&path) {
            Err(e @ StateError::UnsupportedVersion { found: 2, .. }) => {
                assert!(e.to_string().contains("format 2"), "{e}")
            }
            other => panic!("{other:?}"),
        }
        std::fs::write(
            &path,
            sealed_with(&s, |v| v["estimator"]["state"][0] = 1.5.into()),
        )
        .unwrap();
        assert!(matches!(load(&path), Err(StateError::Invalid { .. })));
        std::fs::write(&path, sealed_with(&s, |v| v["bogus"] = 1.into())).unwrap();
        assert!(matches!(load(&path), Err(StateError::Invalid { .. })));
        std::fs::write(
            &path,
            sealed_with(&s, |v| v["capacity_mah"] = (-1.0).into()),
        )
        .unwrap();
        assert!(matches!(load(&path), Err(StateError::Invalid { .. })));
        std::fs::write(
            &path,
            sealed_with(&s, |v| {
                v.as_object_mut().unwrap().remove("format");
            }),
        )
        .unwrap();
        assert!(matches!(load(&path), Err(StateError::Invalid { .. })));
        // Wrong profile.
        save_atomic(&path, &s).unwrap();
        let maxamps = Profile::builtin("maxamps-11000-4s").unwrap();
        match load_matching(&path, &maxamps) {
            Err(e @ StateError::ProfileMismatch { .. }) => {
                let msg = e.to_string();
                assert!(
                    msg.contains("zippy-5000-4s") && msg.contains("state.json"),
                    "{msg}"
                );
            }
            other => panic!("{other:?}"),
        }
        // Same name, edited parameters.
        let mut edited = zippy();
        edited.spec.cell_v_min += 0.1;
        assert!(matches!(
            load_matching(&path, &edited),
            Err(StateError::ProfileMismatch {
                change: ProfileChange::Parameters { .. },
                ..
            })
        ));
    }

    #[test]
    fn a_crash_before_the_rename_leaves_the_old_state() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        // A crash before the first rename ever: only a torn temporary file.
        let stale = dir.path().join(".state.json.Ab12Cd.tmp");
        let bytes = file_bytes(&state());
        std::fs::write(&stale, &bytes[..bytes.len() / 2]).unwrap();
        assert!(load(&path).unwrap().is_none());
        // With a good state file beside it, the good one is what loads.
        let s = state();
        save_atomic(&path, &s).unwrap();
        assert!(!stale.exists(), "the next save tidies up");
        std::fs::write(&stale, &bytes[..10]).unwrap();
        assert_close(&load(&path).unwrap().unwrap(), &s);
    }

    #[test]
    fn save_refuses_what_would_not_load_and_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        let good = state();
        save_atomic(&path, &good).unwrap();
        let mut bad = good.clone();
        bad.estimator.state[0] = f64::NAN;
        assert!(matches!(
            save_atomic(&path, &bad),
            Err(StateError::Invalid { .. })
        ));
        assert_close(&load(&path).unwrap().unwrap(), &good);
        let missing = dir.path().join("no/such/dir/state.json");
        match save_atomic(&missing, &good) {
            Err(e @ StateError::Io { .. }) => assert!(e.to_string().contains("no/such/dir")),
            other => panic!("{other:?}"),
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        /// Whatever bytes the file holds, load answers with an error (or,
        /// only for a genuine file, the state), never a panic.
        #[test]
        fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
            let dir = tempfile::tempdir().unwrap();
            let path = dir.path().join("state.json");
            std::fs::write(&path, &bytes).unwrap();
            prop_assert!(load(&path).is_err());
        }

        /// A real file with a stretch overwritten: an error or, if the
        /// bytes happened to be the same, the original.
        #[test]
        fn damaged_real_files_are_refused(
            at in 0.0..1.0f64,
            junk in prop::collection::vec(any::<u8>(), 1..64),
        ) {
            let s = state();
            let mut bytes = file_bytes(&s);
            let start = ((bytes.len() - 1) as f64 * at) as usize;
            let end = (start + junk.len()).min(bytes.len());
            let changed = bytes[start..end] != junk[..end - start];
            bytes[start..end].copy_from_slice(&junk[..end - start]);
            match decode(Path::new("state.json"), &bytes) {
                Ok(back) => {
                    prop_assert!(!changed);
                    assert_close(&back, &s);
                }
                Err(_) => prop_assert!(changed),
            }
        }
    }

    fn ctx<'a>(
        profile: &'a Profile,
        now: f64,
        boot: Option<&'a str>,
        v: Option<f64>,
    ) -> ResumeContext<'a> {
        ResumeContext {
            profile,
            now_wall_unix_s: now,
            boot_id: boot,
            now_boottime_s: None,
            rested_voltage: v.map(Volts),
        }
    }

    /// The rested voltage that agrees exactly with the saved state.
    fn agreeing_voltage(s: &PersistedState, profile: &Profile) -> f64 {
        let soc = s.estimator.soc_fraction().unwrap() * 100.0;
        MonotoneCubic::new(&profile.ocv).eval(soc) + s.estimator.ocv_offset_v().unwrap()
    }

    #[test]
    fn default_policy_is_valid() {
        ResumePolicy::default().validate().unwrap();
        let bad = ResumePolicy {
            max_age_s: f64::NAN,
            ..ResumePolicy::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "max_age_s");
    }

    #[test]
    fn resume_decisions() {
        let p = zippy();
        let s = state();
        let policy = ResumePolicy::default();
        let v_ok = agreeing_voltage(&s, &p);
        let decide = |c: ResumeContext<'_>| decide_resume(&s, &c, &policy);
        use ReinitReason as R;
        use ResumeDecision::*;

        // Same boot, recent, under load: resume.
        assert_eq!(
            decide(ctx(&p, NOW + 30.0, Some(BOOT), None)),
            Resume {
                age: StateAge::Known(30.0)
            }
        );
        // Same boot, rested and agreeing: resume.
        assert!(matches!(
            decide(ctx(&p, NOW + 30.0, Some(BOOT), Some(v_ok))),
            Resume { .. }
        ));
        // Same boot but too old.
        assert!(matches!(
            decide(ctx(&p, NOW + 601.0, Some(BOOT), Some(v_ok))),
            Reinitialise(R::TooOld { .. })
        ));
        // A rested voltage 5 pp away: another pack, even seconds later.
        let soc = s.estimator.soc_fraction().unwrap() * 100.0;
        let off = s.estimator.ocv_offset_v().unwrap();
        let v_far = MonotoneCubic::new(&p.ocv).eval(soc - 5.0) + off;
        match decide(ctx(&p, NOW + 5.0, Some(BOOT), Some(v_far))) {
            Reinitialise(r @ R::RestedVoltageDisagrees { .. }) => {
                assert!(r.to_string().contains("another pack"), "{r}")
            }
            other => panic!("{other:?}"),
        }
        // 2 pp away is within the 3 pp tolerance.
        let v_near = MonotoneCubic::new(&p.ocv).eval(soc - 2.0) + off;
        assert!(matches!(
            decide(ctx(&p, NOW + 5.0, Some(BOOT), Some(v_near))),
            Resume { .. }
        ));

        // Another boot with a set clock: the age is a lower bound; resume
        // only with a rested voltage that agrees.
        assert!(matches!(
            decide(ctx(&p, NOW + 60.0, Some("other"), None)),
            Reinitialise(R::Unconfirmed {
                age: StateAge::AtLeast(_)
            })
        ));
        assert_eq!(
            decide(ctx(&p, NOW + 60.0, Some("other"), Some(v_ok))),
            Resume {
                age: StateAge::AtLeast(60.0)
            }
        );
        assert!(matches!(
            decide(ctx(&p, NOW + 1e6, None, Some(v_ok))),
            Reinitialise(R::TooOld {
                age: StateAge::AtLeast(_),
                ..
            })
        ));

        // No real-time clock: rebooted at 1970, the save is "in the future".
        for now in [1000.0, NOW - 3600.0, f64::NAN] {
            assert!(matches!(
                decide(ctx(&p, now, Some("other"), None)),
                Reinitialise(R::Unconfirmed {
                    age: StateAge::Unknown(_)
                })
            ));
            assert!(matches!(
                decide(ctx(&p, now, Some("other"), Some(v_ok))),
                Resume {
                    age: StateAge::Unknown(_)
                }
            ));
        }
        // Both times at 1970 but in different boots: the clock was never set.
        let mut early = s.clone();
        early.saved_wall_unix_s = 500.0;
        early.boot_id = Some("old".into());
        assert!(matches!(
            decide_resume(&early, &ctx(&p, 900.0, Some("new"), None), &policy),
            Reinitialise(R::Unconfirmed {
                age: StateAge::Unknown(_)
            })
        ));
        // ... and at 1970 within one boot the difference still measures.
        assert_eq!(
            decide_resume(&early, &ctx(&p, 520.0, Some("old"), None), &policy),
            Resume {
                age: StateAge::Known(20.0)
            }
        );
        // Clock a second behind (slew): still the same moment.
        assert_eq!(
            decide(ctx(&p, NOW - 1.0, Some(BOOT), None)),
            Resume {
                age: StateAge::Known(0.0)
            }
        );

        // Profile changed.
        let maxamps = Profile::builtin("maxamps-11000-4s").unwrap();
        assert!(matches!(
            decide_resume(&s, &ctx(&maxamps, NOW + 1.0, Some(BOOT), None), &policy),
            Reinitialise(R::ProfileChanged(ProfileChange::Name { .. }))
        ));
        // Never initialised.
        let blank = PersistedState::new(
            &p,
            &Estimator::new(&p, &EstimatorConfig::default()),
            NOW,
            Some(BOOT.into()),
        );
        assert_eq!(
            decide_resume(&blank, &ctx(&p, NOW + 1.0, Some(BOOT), None), &policy),
            Reinitialise(R::NotInitialised)
        );
        // Invalid snapshot (bypassing load).
        let mut broken = s.clone();
        broken.estimator.covariance[0][0] = -1.0;
        assert!(matches!(
            decide_resume(&broken, &ctx(&p, NOW + 1.0, Some(BOOT), None), &policy),
            Reinitialise(R::InvalidSnapshot(_))
        ));
        // A NaN rested voltage is no voltage.
        assert!(matches!(
            decide(ctx(&p, NOW + 5.0, Some(BOOT), Some(f64::NAN))),
            Resume { .. }
        ));
    }
}
