//! The tests that measure this test process itself — its resident memory
//! and its open descriptors — while the daemon runs in it, so that nothing
//! else may run beside them: they are in a test binary of their own
//! (not `tests/it/`), and take [`alone`] so that they run one at a time
//! even when the harness runs tests in parallel.

// The rig shared with `tests/it/`, of which these tests use a part.
#[allow(dead_code)]
#[path = "../it/support/mod.rs"]
mod support;

mod faults_flood;
mod faults_i2c;

/// Held for the whole of a test: no other test of this binary runs
/// meanwhile (one that failed does not keep the others from running).
fn alone() -> std::sync::MutexGuard<'static, ()> {
    static ALONE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    ALONE
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}
