//! Pack calibration from logs (the paper's bench and OCV tests): what the
//! paper did by hand in MATLAB. A constant-throttle discharge gives the
//! thrust curve and kb(SOC) ([`discharge`]), a square-wave discharge the
//! OCV→SOC table ([`ocv`]; a cycler's C/20 discharge and charge the
//! pseudo-OCV, [`pseudo_ocv`]), a discharge to the end of the pack its
//! capacity and state of health ([`capacity`]); without a stand, the
//! throttle of steady hovers in ordinary flight logs gives kb ([`flight`]).
//! Logs are socpilot's CSV or a cycler's raw export ([`cycler`]). Results
//! are written into a copy of a base profile ([`write`](mod@write)) that
//! every other command loads. [`plot`] draws the fits and plots logs
//! (`socpilot plot`).
//!
//! Pure logic over parsed samples; the commands' glue is in
//! `crate::cli`.

pub mod capacity;
pub mod cell;
pub mod cycler;
pub mod discharge;
pub mod fit;
pub mod flight;
pub mod log;
pub mod model;
pub mod ocv;
pub mod plot;
pub mod pseudo_ocv;
pub mod temperature;
pub mod write;

use crate::battery::profile::ProfileError;
use log::LogError;

/// Why a calibration or a plot failed (the CLI maps each to its sysexits
/// code).
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error(transparent)]
    Log(#[from] LogError),
    /// `calibrate flight`: a flight log that cannot be used, or no hover.
    #[error(transparent)]
    Flight(#[from] flight::FlightError),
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
    /// `--profile` (of `calibrate flight`) names no built-in and no
    /// readable, valid file.
    #[error("--profile {name}: {message}")]
    Profile { name: String, message: String },
    #[error("{path}: cannot write: {message}")]
    Write { path: String, message: String },
    #[error("{0}")]
    Usage(String),
}
