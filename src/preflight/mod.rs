//! `socpilot preflight ENDPOINT`: connects as a ground station would,
//! reads the autopilot's parameters and checks everything the configured
//! mode needs on that autopilot, before the vehicle flies. It reads and
//! never writes parameters; `--params-file` hands the fixes to the ground
//! station in the autopilot's own file format.
//!
//! - [`rules`]: the checks, pure: settings and [`rules::Facts`] in, a
//!   [`rules::Finding`] per item out (parameter, value, wanted, why,
//!   severity), agreeing with what the daemon enforces at run time.
//! - [`params_file`]: Mission Planner's `.param` and QGroundControl's
//!   `.params` of the recommended values.
//! - [`session`]: the I/O that gathers the facts: HEARTBEAT, the
//!   parameter download, the altitude rate, signing.

pub mod params_file;
pub mod rules;
pub mod session;

pub use rules::{Facts, Finding, Observed, Severity, check, ready};
pub use session::{SessionError, Timeouts, gather};
