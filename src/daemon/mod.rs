//! The companion service (`socpilot run`).
//!
//! - [`authority`]: who may command it, and the rate-limited record of
//!   who tried without being allowed.
//! - [`state`]: the estimator's state saved atomically to a checksummed
//!   file, loaded back with typed errors, and the decision whether a saved
//!   state may be resumed after a restart.
//! - [`saver`]: the thread that writes it, so the service never waits on
//!   the disk.
//! - [`service`]: the service itself, its event loop and its runtime.

pub mod authority;
pub mod saver;
pub mod service;
pub mod state;

/// The daemon's configuration sections under their old path; they live in
/// [`crate::config`].
// TODO(lead): remove after tests are updated
pub mod config {
    pub use crate::config::{
        MavlinkConfig, PersistenceConfig, SensorConfig, SensorSource, SigningConfig,
    };
}
