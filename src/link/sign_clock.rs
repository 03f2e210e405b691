//! A link's signing time, kept ahead of every timestamp it has used, even
//! across restarts on a board whose wall clock jumps.
//!
//! The companion computer often has no real-time clock: it boots at 1970,
//! or at the last time systemd-timesyncd saved, and NTP or GPS steps the
//! clock later, forwards or backwards. MAVLink signing needs timestamps
//! that never repeat for one key and link, or the autopilot drops the
//! frames as replays (it remembers each stream's last timestamp until it
//! reboots). The MAVLink signing guide's rules are followed: local time is
//! the larger of the wall clock and the newest timestamp used or accepted
//! ([`Stamper`]), and it is stored persistently, the start taking the
//! larger of the clock and the stored value.
//!
//! What is stored is a *reservation*, not the last timestamp: before a
//! timestamp is used, a value at least as large is on disk (written ahead
//! by [`RESERVE`], refreshed by a background thread when less than
//! [`LOW_WATER`] is left, so the control loop never waits on the disk in
//! normal running). A restart, even after SIGKILL or a power cut, starts
//! beyond the reservation, hence beyond everything used before, whatever
//! the clock says. The cost: after a restart the timestamps may run up to
//! [`RESERVE`] ahead of the wall clock, which peers accept.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;

use super::signing::{Stamper, TIMESTAMP_UNITS_PER_S, timestamp_at};

/// The wall clock in Unix seconds. Injectable so tests can step it back.
pub type WallClock = Arc<dyn Fn() -> f64 + Send + Sync>;

/// The system's wall clock.
pub fn system_wall_clock() -> WallClock {
    Arc::new(|| {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64())
    })
}

/// How far ahead of the timestamp in use the stored reservation is put.
pub const RESERVE: u64 = 30 * TIMESTAMP_UNITS_PER_S;
/// When less than this is left, the reservation is renewed.
pub const LOW_WATER: u64 = 15 * TIMESTAMP_UNITS_PER_S;
/// Longest a frame waits for a reservation being written (only after the
/// clock stepped forward past it); then it is signed anyway, logged.
const RESERVE_WAIT: Duration = Duration::from_secs(1);
/// After a failed write, the next attempt waits this much signing time.
const RETRY_AFTER: u64 = 5 * TIMESTAMP_UNITS_PER_S;

/// Why the timestamp file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{}: cannot {action} the signing timestamp file: {source}", path.display())]
    Io {
        path: PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: the signing timestamp file is corrupt ({reason}); remove it only if the \
             wall clock is right", path.display())]
    Corrupt { path: PathBuf, reason: String },
}

/// The stored reservation, if the file exists: one decimal number and a
/// newline.
pub fn load_reservation(path: &Path) -> Result<Option<u64>, StoreError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => {
            return Err(StoreError::Io {
                path: path.to_path_buf(),
                action: "read",
                source,
            });
        }
    };
    let corrupt = |reason: String| StoreError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    let value = text
        .strip_suffix('\n')
        .ok_or_else(|| corrupt("no trailing newline: a torn write".into()))?;
    value
        .parse::<u64>()
        .map(Some)
        .map_err(|e| corrupt(format!("{value:?}: {e}")))
}

/// Writes the reservation atomically (temporary file, fsync, rename,
/// directory fsync), mode 0600.
pub fn save_reservation(path: &Path, value: u64) -> Result<(), StoreError> {
    let io = |action| {
        move |source| StoreError::Io {
            path: path.to_path_buf(),
            action,
            source,
        }
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(TEMP_PREFIX)
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(io("create a temporary file for"))?;
    tmp.write_all(format!("{value}\n").as_bytes())
        .map_err(io("write"))?;
    tmp.as_file().sync_all().map_err(io("fsync"))?;
    tmp.persist(path).map_err(|e| io("rename over")(e.error))?;
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io("fsync the directory of"))?;
    Ok(())
}

/// Removes temporaries a write cut short (a kill) left beside `path`.
fn remove_stale_temporaries(path: &Path) {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if name.starts_with(TEMP_PREFIX) && name.ends_with(".tmp") {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

const TEMP_PREFIX: &str = ".signing-timestamp.";

struct State {
    stamper: Stamper,
    /// Timestamps up to this are covered by the file (`u64::MAX` without one).
    reserved: u64,
    pending: bool,
    /// No new write is asked for before this timestamp (after a failure).
    retry_at: u64,
    failed: bool,
}

struct Inner {
    state: Mutex<State>,
    written: Condvar,
}

fn lock(m: &Mutex<State>) -> MutexGuard<'_, State> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A link's signing time (see the module docs); shared by its signer and
/// the verifiers of all its endpoints.
pub struct SigningClock {
    inner: Arc<Inner>,
    wall: WallClock,
    path: Option<PathBuf>,
    requests: Option<mpsc::Sender<u64>>,
    started_from: u64,
}

impl std::fmt::Debug for SigningClock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SigningClock")
            .field("path", &self.path)
            .field("last", &self.last())
            .finish_non_exhaustive()
    }
}

/// Two handles are equal when they are the same clock.
impl PartialEq for SigningClock {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.inner, &other.inner)
    }
}

impl SigningClock {
    /// Nothing stored: the wall clock and what this process used (enough
    /// for tests and for a board with a real-time clock).
    pub fn in_memory(wall: WallClock) -> Self {
        Self {
            inner: Arc::new(Inner {
                state: Mutex::new(State {
                    stamper: Stamper::new(0),
                    reserved: u64::MAX,
                    pending: false,
                    retry_at: 0,
                    failed: false,
                }),
                written: Condvar::new(),
            }),
            wall,
            path: None,
            requests: None,
            started_from: 0,
        }
    }

    /// Starts beyond the reservation stored at `path` (if any) and writes
    /// the first new one before returning, so a state directory that is not
    /// writable fails here, at start-up, naming the file.
    pub fn persistent(path: &Path, wall: WallClock) -> Result<Self, StoreError> {
        let stored = load_reservation(path)?.unwrap_or(0);
        remove_stale_temporaries(path);
        let stamper = Stamper::new(stored);
        let first = stamper.now(timestamp_at(wall())).saturating_add(RESERVE);
        save_reservation(path, first)?;
        let inner = Arc::new(Inner {
            state: Mutex::new(State {
                stamper,
                reserved: first,
                pending: false,
                retry_at: 0,
                failed: false,
            }),
            written: Condvar::new(),
        });
        let (tx, rx) = mpsc::channel::<u64>();
        let writer = inner.clone();
        let file = path.to_path_buf();
        std::thread::Builder::new()
            .name("socpilot-signing-ts".into())
            .spawn(move || {
                for value in rx {
                    let result = save_reservation(&file, value);
                    let mut st = lock(&writer.state);
                    st.pending = false;
                    match result {
                        Ok(()) => {
                            st.reserved = st.reserved.max(value);
                            st.failed = false;
                        }
                        Err(e) => {
                            tracing::error!(error = %e, "cannot renew the signing timestamp \
                                reservation; a restart with the clock behind may reuse timestamps");
                            st.failed = true;
                            st.retry_at = st.stamper.last().saturating_add(RETRY_AFTER);
                        }
                    }
                    writer.written.notify_all();
                }
            })
            .map_err(|source| StoreError::Io {
                path: path.to_path_buf(),
                action: "start the writer thread for",
                source,
            })?;
        Ok(Self {
            inner,
            wall,
            path: Some(path.to_path_buf()),
            requests: Some(tx),
            started_from: stored,
        })
    }

    /// The file the reservation is kept in, if any.
    pub fn path(&self) -> Option<&Path> {
        self.path.as_deref()
    }

    /// The reservation found at start (0: none): every timestamp from
    /// this clock is beyond it.
    pub fn started_from(&self) -> u64 {
        self.started_from
    }

    fn wall_timestamp(&self) -> u64 {
        timestamp_at((self.wall)())
    }

    /// Asks for a new reservation when less than [`LOW_WATER`] is left.
    fn renew_if_low(&self, st: &mut State, t: u64) {
        let Some(tx) = &self.requests else { return };
        if t.saturating_add(LOW_WATER) > st.reserved && !st.pending && t >= st.retry_at {
            st.pending = true;
            let _ = tx.send(t.saturating_add(RESERVE));
        }
    }

    /// The timestamp for the next outgoing frame: strictly after every one
    /// before, and (with a file) covered by the stored reservation.
    pub fn next(&self) -> u64 {
        let wall = self.wall_timestamp();
        let mut st = lock(&self.inner.state);
        let t = st.stamper.next(wall);
        let deadline = std::time::Instant::now() + RESERVE_WAIT;
        loop {
            // Asked again after each write: a write in flight may have been
            // for an older, smaller reservation.
            self.renew_if_low(&mut st, t);
            if t <= st.reserved || st.failed {
                break;
            }
            // The clock stepped forward past the reservation: wait for it.
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                tracing::error!(
                    "the signing timestamp reservation is slow to write; signing ahead of it"
                );
                break;
            }
            st = self
                .inner
                .written
                .wait_timeout(st, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        drop(st);
        t
    }

    /// Local time for judging incoming timestamps.
    pub fn local_time(&self) -> u64 {
        let wall = self.wall_timestamp();
        lock(&self.inner.state).stamper.now(wall)
    }

    /// A verified incoming timestamp: local time follows it forward.
    pub fn observe(&self, timestamp: u64) {
        let mut st = lock(&self.inner.state);
        st.stamper.observe(timestamp);
        let last = st.stamper.last();
        self.renew_if_low(&mut st, last);
    }

    /// The newest timestamp used or accepted.
    pub fn last(&self) -> u64 {
        lock(&self.inner.state).stamper.last()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicU64, Ordering};

    /// A wall clock the test sets (whole Unix seconds).
    fn settable(start: f64) -> (WallClock, Arc<AtomicU64>) {
        let now = Arc::new(AtomicU64::new(start.to_bits()));
        let n = now.clone();
        (
            Arc::new(move || f64::from_bits(n.load(Ordering::SeqCst))),
            now,
        )
    }

    const NOW: f64 = 1_765_000_000.0;

    #[test]
    fn timestamps_increase_when_the_clock_stands_still_or_steps_back() {
        let (wall, set) = settable(NOW);
        let c = SigningClock::in_memory(wall);
        let a = c.next();
        let b = c.next();
        assert_eq!(a, timestamp_at(NOW));
        assert_eq!(b, a + 1);
        set.store((NOW - 3600.0).to_bits(), Ordering::SeqCst);
        let back = c.next();
        assert_eq!(back, b + 1, "an hour back: still after the last one");
        assert!(c.local_time() >= back);
        set.store((NOW + 10.0).to_bits(), Ordering::SeqCst);
        assert_eq!(
            c.next(),
            timestamp_at(NOW + 10.0),
            "forward: the clock again"
        );
    }

    #[test]
    fn a_restart_with_the_clock_behind_starts_beyond_every_used_timestamp() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("signing-timestamp");
        let (wall, set) = settable(NOW);
        let used = {
            let c = SigningClock::persistent(&path, wall.clone()).unwrap();
            assert_eq!(c.started_from(), 0);
            // 40 s of frames at 50 Hz: the reservation is renewed on the way.
            let mut last = 0;
            for i in 0..2000 {
                set.store((NOW + f64::from(i) * 0.02).to_bits(), Ordering::SeqCst);
                let t = c.next();
                assert!(t > last);
                last = t;
            }
            // Let the renewal land, as it would well before a kill.
            let deadline = std::time::Instant::now() + Duration::from_secs(5);
            while load_reservation(&path).unwrap().unwrap() < last
                && std::time::Instant::now() < deadline
            {
                std::thread::sleep(Duration::from_millis(5));
            }
            last
            // dropped without any shutdown step, as by SIGKILL
        };
        let stored = load_reservation(&path).unwrap().unwrap();
        assert!(stored >= used, "reservation {stored} covers {used}");
        // Reboot without RTC: the clock is back at 1970, then at yesterday.
        for wrong in [0.0, NOW - 86_400.0] {
            set.store(wrong.to_bits(), Ordering::SeqCst);
            let c = SigningClock::persistent(&path, wall.clone()).unwrap();
            assert!(c.started_from() > used);
            let t = c.next();
            assert!(t > used, "{t} after a restart at {wrong} <= {used}");
        }
    }

    #[test]
    fn a_frame_is_never_signed_beyond_the_reservation_while_it_can_be_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ts");
        let (wall, set) = settable(NOW);
        let c = SigningClock::persistent(&path, wall).unwrap();
        // The clock steps a day forward (NTP): the frame waits for the write.
        set.store((NOW + 86_400.0).to_bits(), Ordering::SeqCst);
        let t = c.next();
        assert!(load_reservation(&path).unwrap().unwrap() >= t);
        // Step after step: each frame waits for its own write, not a timeout.
        for day in 2..6 {
            set.store(
                (NOW + f64::from(day) * 86_400.0).to_bits(),
                Ordering::SeqCst,
            );
            let started = std::time::Instant::now();
            let t = c.next();
            assert!(
                started.elapsed() < RESERVE_WAIT / 2,
                "{:?}",
                started.elapsed()
            );
            assert!(load_reservation(&path).unwrap().unwrap() >= t);
        }
    }

    #[test]
    fn bad_files_and_unwritable_directories_fail_clearly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ts");
        for (content, why) in [(&b"12a\n"[..], "\"12a\""), (b"123", "torn")] {
            std::fs::write(&path, content).unwrap();
            let e = SigningClock::persistent(&path, system_wall_clock()).unwrap_err();
            assert!(matches!(e, StoreError::Corrupt { .. }), "{e}");
            assert!(
                e.to_string().contains(why) && e.to_string().contains("/ts"),
                "{e}"
            );
        }
        let missing = dir.path().join("no-such-dir").join("ts");
        let e = SigningClock::persistent(&missing, system_wall_clock()).unwrap_err();
        assert!(
            matches!(e, StoreError::Io { .. }) && e.to_string().contains("no-such-dir"),
            "{e}"
        );
    }
}
