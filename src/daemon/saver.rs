//! The estimator's state written on a thread of its own.
//!
//! [`save_atomic`] fsyncs twice (the file, then its directory). On a
//! companion computer's SD card one fsync can take a tenth of a second or
//! more, and the service must stop a thrust override within 100 ms of its
//! data going bad, so the service never waits for the disk: it hands the
//! state to a [`Saver`] and goes on. Only the newest state matters, so one
//! not yet written is replaced by a newer one rather than queued behind it.
//! The signing timestamps have their own writer for the same reason
//! (`link::sign_clock`).

use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

use super::state::{PersistedState, StateError, save_atomic};

/// What writes one state to `path`; [`save_atomic`] but in tests.
pub type Writer = Box<dyn FnMut(&Path, &PersistedState) -> Result<(), StateError> + Send>;

/// Counters, for logs and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SaverStats {
    /// States written.
    pub written: u64,
    /// Writes that failed.
    pub failed: u64,
    /// States replaced by a newer one before they were written.
    pub superseded: u64,
}

#[derive(Default)]
struct Slot {
    pending: Option<PersistedState>,
    writing: bool,
    closed: bool,
    stats: SaverStats,
}

struct Shared {
    slot: Mutex<Slot>,
    changed: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Slot> {
        // A panic while holding the lock leaves a usable slot.
        self.slot.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The state file's writer thread. Dropping it writes what is pending and
/// ends the thread.
pub struct Saver {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl Saver {
    /// A writer of `path` with [`save_atomic`].
    pub fn spawn(path: PathBuf) -> std::io::Result<Self> {
        Self::with_writer(path, Box::new(save_atomic))
    }

    /// A writer of `path` with `write`.
    pub fn with_writer(path: PathBuf, mut write: Writer) -> std::io::Result<Self> {
        let shared = Arc::new(Shared {
            slot: Mutex::new(Slot::default()),
            changed: Condvar::new(),
        });
        let worker = shared.clone();
        let thread = std::thread::Builder::new()
            .name("socpilot-saver".into())
            .spawn(move || {
                let mut slot = worker.lock();
                loop {
                    if let Some(state) = slot.pending.take() {
                        slot.writing = true;
                        drop(slot);
                        let result = write(&path, &state);
                        if let Err(e) = &result {
                            tracing::warn!(error = %e, "cannot save the estimator state");
                        }
                        slot = worker.lock();
                        slot.writing = false;
                        match result {
                            Ok(()) => slot.stats.written += 1,
                            Err(_) => slot.stats.failed += 1,
                        }
                        worker.changed.notify_all();
                    } else if slot.closed {
                        return;
                    } else {
                        slot = worker.changed.wait(slot).unwrap_or_else(|e| e.into_inner());
                    }
                }
            })?;
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    /// Hands `state` to the writer and returns at once; a state handed
    /// over earlier and not yet being written is dropped for it.
    pub fn save(&self, state: PersistedState) {
        let mut slot = self.shared.lock();
        if slot.pending.replace(state).is_some() {
            slot.stats.superseded += 1;
        }
        self.shared.changed.notify_all();
    }

    /// Waits until every state handed over has been written (or failed):
    /// for shutdown, after the last [`Saver::save`].
    pub fn flush(&self) {
        let mut slot = self.shared.lock();
        while slot.pending.is_some() || slot.writing {
            if self.thread.as_ref().is_none_or(|t| t.is_finished()) {
                return;
            }
            slot = self
                .shared
                .changed
                .wait(slot)
                .unwrap_or_else(|e| e.into_inner());
        }
    }

    /// Counters since start.
    pub fn stats(&self) -> SaverStats {
        self.shared.lock().stats
    }
}

impl Drop for Saver {
    fn drop(&mut self) {
        self.shared.lock().closed = true;
        self.shared.changed.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::battery::estimator::Estimator;
    use crate::battery::profile::Profile;
    use crate::daemon::state;
    use std::sync::mpsc;

    fn state_at(wall_s: f64) -> PersistedState {
        let profile = Profile::builtin("zippy-5000-4s").unwrap();
        let est = Estimator::new(&profile, &Default::default());
        PersistedState::new(&profile, &est, wall_s, None)
    }

    #[test]
    fn writes_the_state_to_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        let saver = Saver::spawn(path.clone()).unwrap();
        saver.save(state_at(1000.0));
        saver.flush();
        let back = state::load(&path).unwrap().expect("a state");
        assert_eq!(back.saved_wall_unix_s, 1000.0);
        assert_eq!(saver.stats().written, 1);
    }

    #[test]
    fn a_slow_disk_never_holds_up_the_caller_and_the_newest_state_wins() {
        // The writer blocks until the test lets it go: a stalled fsync.
        let (started_tx, started) = mpsc::channel::<f64>();
        let (go, go_rx) = mpsc::channel::<()>();
        let written = Arc::new(Mutex::new(Vec::new()));
        let seen = written.clone();
        let saver = Saver::with_writer(
            PathBuf::from("unused"),
            Box::new(move |_, s| {
                started_tx.send(s.saved_wall_unix_s).unwrap();
                go_rx.recv().unwrap();
                seen.lock().unwrap().push(s.saved_wall_unix_s);
                Ok(())
            }),
        )
        .unwrap();
        saver.save(state_at(1.0));
        assert_eq!(started.recv().unwrap(), 1.0, "the first write is under way");
        // While it is stuck, the service goes on saving: nothing blocks,
        // and only the newest of these is kept.
        for t in 2..=5 {
            saver.save(state_at(f64::from(t)));
        }
        assert_eq!(saver.stats().superseded, 3);
        go.send(()).unwrap();
        assert_eq!(started.recv().unwrap(), 5.0);
        go.send(()).unwrap();
        saver.flush();
        assert_eq!(*written.lock().unwrap(), vec![1.0, 5.0]);
        assert_eq!(saver.stats().written, 2);
    }

    #[test]
    fn a_failed_write_is_counted_and_the_next_one_still_happens() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("no-such-dir").join("state.json");
        let saver = Saver::spawn(missing).unwrap();
        saver.save(state_at(1.0));
        saver.flush();
        saver.save(state_at(2.0));
        saver.flush();
        assert_eq!(
            saver.stats(),
            SaverStats {
                written: 0,
                failed: 2,
                superseded: 0
            }
        );
    }

    #[test]
    fn dropping_it_writes_what_is_pending() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        let saver = Saver::spawn(path.clone()).unwrap();
        saver.save(state_at(7.0));
        drop(saver);
        let back = state::load(&path).unwrap().expect("a state");
        assert_eq!(back.saved_wall_unix_s, 7.0);
    }
}
