//! Pure control: the battery gain kb(SOC), the eq. 15 altitude loop and the
//! thrust command for each output mode, after Podhradský, Coopmans and
//! Jensen (2014).
//!
//! Like `battery`, nothing here does I/O, reads a clock or spawns tasks: time
//! arrives as `dt_s` seconds (and, for rate-limited parameter writes, a
//! monotonic `now_ms`), so every behaviour is deterministic and testable with
//! tables of numbers.
//!
//! The data path the pipeline drives each tick:
//!
//! ```text
//! kb_raw(SOC) ─▶ KbCompensator ─▶ kb ─┬─▶ AltitudeLoop (setpoint mode)    ─▶ u ─┐
//!                                     └──────────────── (feedforward, rc) ─────────┴▶ ThrustOutput ─▶ Command
//! ```
//!
//! Every stage is defensive on its own, because a thrust command must stay
//! within its configured bounds even if an upstream stage misbehaves:
//! non-finite inputs hold the last output, non-finite or non-positive `dt_s`
//! means "no time passed", and no input makes any of them panic.

pub mod altitude;
pub mod cascade;
pub mod compensator;
mod limit;
pub mod output;
pub mod shaping;

pub use altitude::{AltitudeConfig, AltitudeController, AltitudeLaw, AltitudeLoop};
pub use cascade::{CascadeConfig, CascadeController};
pub use compensator::{CompensationConfig, KbApplication, KbCompensator};
pub use output::{
    Command, FeedforwardConfig, FeedforwardVia, OutputRequest, PwmMap, RcConfig, ThrustConfig,
    ThrustMode, ThrustOutput,
};
