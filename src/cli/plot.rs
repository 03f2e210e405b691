//! `socpilot plot`: a sim or monitor CSV log drawn to .svg or .png.

use std::fmt::Write as _;
use std::path::PathBuf;

use super::calibrate::{CalibrateCmdError, finish, log_name};
use crate::calibrate::CalibrateError;
use crate::calibrate::log::LogError;
use crate::calibrate::plot::{self, check_extension};
use crate::calibrate::write::commit;

/// `socpilot plot` options.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// A sim (`sim --csv`) or monitor (`monitor --csv`) log.
    #[arg(value_name = "LOG.csv")]
    pub log: PathBuf,
    /// The figure (.svg or .png).
    #[arg(short = 'o', long = "output", value_name = "FILE.svg")]
    pub output: PathBuf,
    /// More numeric columns to draw, each in its own panel.
    #[arg(long = "column", value_name = "NAME")]
    pub columns: Vec<String>,
    /// Title (default: the log's file name).
    #[arg(long)]
    pub title: Option<String>,
}

/// Runs `socpilot plot`.
pub(super) fn run(args: &PlotArgs) -> Result<(), CalibrateCmdError> {
    finish("plot", plot_log(args))
}

fn plot_log(a: &PlotArgs) -> Result<String, CalibrateError> {
    check_extension(&a.output)?;
    let cols = plot::read_log(&a.log, &a.columns)?;
    let title = a.title.clone().unwrap_or_else(|| log_name(&a.log));
    let p = plot::log_figure(&cols, &a.columns, &title);
    if p.figure.panels.is_empty() {
        return Err(LogError::Unusable {
            path: a.log.display().to_string(),
            what: format!(
                "no known column with varying values to plot ({} rows; skipped: {})",
                p.rows,
                if p.skipped.is_empty() {
                    "none found".to_string()
                } else {
                    p.skipped.join(", ")
                }
            ),
        }
        .into());
    }
    let pending = plot::render(&p.figure, &a.output)?;
    let mut out = format!(
        "plot: {} ({} rows{}; drew {})\n",
        a.output.display(),
        p.rows,
        if p.groups > 1 {
            format!(", {} batteries", p.groups)
        } else {
            String::new()
        },
        p.drawn.join(", ")
    );
    if !p.skipped.is_empty() {
        let _ = writeln!(out, "skipped: {}", p.skipped.join(", "));
    }
    commit(vec![pending])?;
    Ok(out)
}
