//! `socpilot monitor`: the ground-station monitor of [`crate::monitor`],
//! whose errors the command line reports and maps to exit codes.

use crate::monitor::MonitorArgs;
use crate::monitor::command::MonitorError;

/// Why `socpilot monitor` stopped with an error.
#[derive(Debug, thiserror::Error)]
#[error("monitor: {0}")]
pub struct MonitorCmdError(#[source] pub MonitorError);

/// Runs `socpilot monitor ENDPOINT`.
pub(super) fn run(args: &MonitorArgs) -> Result<(), MonitorCmdError> {
    crate::monitor::run(args).map_err(MonitorCmdError)
}
