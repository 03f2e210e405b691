//! Pack calibration from logs (the paper's bench and OCV tests): what the
//! paper did by hand in MATLAB. A constant-throttle discharge gives the
//! thrust curve and kb(SOC) ([`discharge`]), a square-wave discharge the
//! OCV→SOC table ([`ocv`]), a discharge to the end of the pack its capacity
//! and state of health ([`capacity`]). Results are written into a copy of a
//! base profile ([`write`](mod@write)) that every other command loads. [`plot`] draws
//! the fits and plots logs (`socpilot plot`).
//!
//! Pure logic over parsed samples; the commands' glue is in
//! `crate::cli`.

pub mod capacity;
pub mod discharge;
pub mod fit;
pub mod log;
pub mod ocv;
pub mod plot;
pub mod write;

use crate::battery::profile::ProfileError;
use log::LogError;

/// sysexits EX_DATAERR: the log (or what it implies) is unusable.
pub const EXIT_DATAERR: u8 = 65;
/// sysexits EX_NOINPUT: the log cannot be opened or read.
pub const EXIT_NOINPUT: u8 = 66;
/// sysexits EX_CANTCREAT: an output file cannot be written.
pub const EXIT_CANTCREAT: u8 = 73;
/// sysexits EX_CONFIG: the base profile is wrong.
pub const EXIT_CONFIG: u8 = 78;
/// A bad command-line value (as clap's own usage errors).
pub const EXIT_USAGE: u8 = 2;

/// Why a calibration or a plot failed. [`CalibrateError::exit_code`] maps
/// each to its sysexits code.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error(transparent)]
    Log(#[from] LogError),
    /// The thrust curve is not monotone (or not positive), so kb(SOC)
    /// cannot be had from it.
    #[error("{path}: the thrust curve cannot be inverted: {detail}")]
    NotInvertible { path: String, detail: String },
    /// The fitted numbers make a profile that does not validate (for
    /// example kb outside 0.5–3).
    #[error("{path}: the calibrated profile would be invalid: {error}")]
    InvalidResult { path: String, error: ProfileError },
    /// `--base` names no built-in and no readable, valid file.
    #[error("--base {base}: {message}")]
    Base { base: String, message: String },
    #[error("{path}: cannot write: {message}")]
    Write { path: String, message: String },
    #[error("{0}")]
    Usage(String),
}

impl CalibrateError {
    /// The process exit code for this error.
    pub fn exit_code(&self) -> u8 {
        match self {
            CalibrateError::Log(e) => e.exit_code(),
            CalibrateError::NotInvertible { .. } | CalibrateError::InvalidResult { .. } => {
                EXIT_DATAERR
            }
            CalibrateError::Base { .. } => EXIT_CONFIG,
            CalibrateError::Write { .. } => EXIT_CANTCREAT,
            CalibrateError::Usage(_) => EXIT_USAGE,
        }
    }
}
