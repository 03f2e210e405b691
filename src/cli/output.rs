//! Standard output for every subcommand: what a closed pipe means.

use std::io::Write;

/// Standard output could not be written (other than a closed pipe).
#[derive(Debug, thiserror::Error)]
#[error("cannot write to standard output: {0}")]
pub struct StdoutError(#[source] pub std::io::Error);

/// Writes `text` to standard output. A closed pipe (`socpilot … | head`)
/// ends the command quietly instead of panicking as `print!` would.
pub(crate) fn emit(text: &str) -> Result<(), StdoutError> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(StdoutError(e)),
        _ => Ok(()),
    }
}
