//! `socpilot monitor ENDPOINT`: the ground-station side of socpilot's
//! telemetry. It listens on any MAVLink endpoint and shows every battery
//! it hears (SOC, pack voltage, current, consumed charge, time remaining,
//! charge state, faults, kb and message age), from socpilot, an autopilot
//! or any other MAVLink 2 source, many vehicles at once.
//!
//! - [`table`]: the pure state: BATTERY_STATUS decoded by the spec's
//!   rules, batteries keyed by (system, component, battery id), kb
//!   associated by system id, stale after a limit (flagged, not dropped),
//!   and the [`table::Update`]s each message or the passing of time causes.
//! - [`render`]: the outputs as pure functions: the live table, one line
//!   per update, JSON, CSV.
//! - [`command`]: the thin async glue: the link, the clock, signals, the
//!   terminal and the CSV file.

pub mod command;
pub mod render;
pub mod table;

pub use command::{MonitorArgs, run};
