//! The tests that need this process, and the CPU, to themselves, one at a
//! time (each takes [`alone`]), in a test binary of their own rather than
//! in `tests/it/`: `faults_i2c` and `faults_flood` measure this process's
//! resident memory and open descriptors while the daemon runs in it, and
//! `sitl` and `faults_i2c` fly in real time (10x and 6x), where a thread
//! held off the CPU for a few milliseconds by a test beside them releases
//! the override and spoils the figures.

// The rig shared with `tests/it/`, of which these tests use a part.
#[allow(dead_code)]
#[path = "../it/support/mod.rs"]
mod support;

mod faults_flood;
mod faults_i2c;
mod sitl;

/// Held for the whole of a test: no other test of this binary runs
/// meanwhile (one that failed does not keep the others from running).
fn alone() -> std::sync::MutexGuard<'static, ()> {
    static ALONE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    ALONE
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}
