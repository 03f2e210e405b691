//! The companion service (`socpilot run`).
//!
//! - [`state`]: the estimator's state saved atomically to a checksummed
//!   file, loaded back with typed errors, and the decision whether a saved
//!   state may be resumed after a restart.
//! - [`saver`]: the thread that writes it, so the service never waits on
//!   the disk.
//! - [`service`]: the service itself, its event loop and its runtime,
//!   around the controller core ([`crate::controller`]).
//! - [`replay`]: the service's handlers driven by hand, without sockets.

pub mod replay;
pub mod saver;
pub mod service;
pub mod state;
