//! MAVLink: typed ids, pure message builders, tracking the autopilot, and
//! the endpoints that carry it all.
//!
//! Everything but [`endpoint`] is sans-IO: builders turn socpilot's values
//! into `MavMessage`s, and [`tracker::AutopilotTracker`] turns the
//! autopilot's messages (with the receive time passed in) into the facts the
//! pipeline's safety gates need, so they are unit-testable on encoded
//! frames. [`endpoint`] is the one I/O part: the daemon's links, opened from
//! connection strings and kept open.
//!
//! - [`ids`]: `SystemId`, `ComponentId` and the `Identity` pair.
//! - [`messages`]: `Command` → SET_ATTITUDE_TARGET / PARAM_SET /
//!   RC_CHANNELS_OVERRIDE, COMMAND_LONG builders, the parameter protocol,
//!   `ParamId` and ArduCopter's mode numbers.
//! - [`telemetry`]: BATTERY_STATUS, BATTERY_INFO, NAMED_VALUE_FLOAT,
//!   STATUSTEXT and the components' HEARTBEATs.
//! - [`signing`]: the MAVLink 2 signing key file, signing and verifying
//!   frames, timestamps that never go back.
//! - [`sign_clock`]: a link's signing time, kept ahead of every timestamp
//!   used, on disk, across restarts and clock steps.
//! - [`tracker`]: the autopilot's heartbeat, armed state, mode, reboots,
//!   altitude and parameters.
//! - [`endpoint`]: `udpin` / `udpout` / `tcpin` / `tcpout` / `serial`
//!   endpoints that reopen themselves with back-off, a non-blocking fan-out
//!   send, a merged receive, per-endpoint status, MAVLink 2 signing.

pub mod endpoint;
pub mod ids;
pub mod messages;
pub mod sign_clock;
pub mod signing;
pub mod telemetry;
pub mod tracker;

pub use ids::{ComponentId, Identity, SystemId};
pub use messages::{CopterMode, ParamId};
pub use tracker::{AutopilotTracker, TrackerConfig};

/// The MAVLink dialect socpilot speaks (common is enough: every message it
/// sends or reads is defined there, and ArduPilot and PX4 both accept it).
pub use mavlink::dialects::common as dialect;

/// Why a message could not be built. Builders refuse rather than send a
/// value the autopilot would misread (a NaN thrust, a 0 µs pulse that means
/// "release", a parameter name it would truncate).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BuildError {
    #[error("{0:?} is not a MAVLink parameter id (1 to 16 characters of A-Z, a-z, 0-9 and _)")]
    InvalidParamId(String),
    #[error("RC channel {0} does not exist (RC_CHANNELS_OVERRIDE carries channels 1 to 18)")]
    InvalidRcChannel(u8),
    #[error("a pulse of {0} µs is outside the 800 to 2200 µs any ESC or autopilot accepts")]
    InvalidPwm(u16),
    #[error("{what} {value} is not a finite number")]
    NotFinite { what: &'static str, value: f64 },
}
