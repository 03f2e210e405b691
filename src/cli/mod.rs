//! The command line: the clap types of the subcommands and the dispatch to
//! them, one module each. They return typed errors; [`exit`] maps those to
//! exit codes. `main.rs` only sets up logging and calls [`run`].

mod bench;
mod calibrate;
mod calibrate_flight;
mod config;
pub mod exit;
mod monitor;
mod output;
mod plot;
mod preflight;
mod probe;
mod profiles;
mod replay;
mod run;
mod sim;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

pub use bench::{BenchError, BenchWhich};
pub use calibrate::{
    CalibrateCmdError, CalibrateCommand, CapacityArgs, DischargeArgs, LogArgs, OcvArgs,
    ProfileOutputs,
};
pub use calibrate_flight::FlightArgs;
pub use config::{ConfigAction, ConfigCmdError, InvalidConfig};
pub use monitor::MonitorCmdError;
pub use output::StdoutError;
pub use plot::PlotArgs;
pub use preflight::{PreflightArgs, PreflightCmdError};
pub use probe::ProbeError;
pub use profiles::{InvalidProfile, NewArgs, ProfilesAction, ProfilesError, profile_line};
pub use replay::{ReplayArgs, ReplayCmdError};
pub use run::{NoRuntime, RunError};
pub use sim::{DEFAULT_AUTOPILOT_LISTEN, SettingsError, SimArgs, SimError};

/// Battery-aware companion service: LiPo state of charge and kb(SOC) thrust
/// compensation over MAVLink.
#[derive(Debug, Parser)]
#[command(name = "socpilot", version = concat!(env!("CARGO_PKG_VERSION"), " (git ", env!("SOCPILOT_GIT_REV"), ")"), about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Inspect configuration files.
    Config {
        #[command(subcommand)]
        action: ConfigAction,
    },
    /// List the built-in pack profiles, or show the one in a file;
    /// `profiles new` writes a profile for any pack.
    #[command(args_conflicts_with_subcommands = true)]
    Profiles {
        /// A pack profile TOML file to show instead of the built-ins.
        #[arg(long)]
        file: Option<PathBuf>,
        #[command(subcommand)]
        action: Option<ProfilesAction>,
    },
    /// Run a benchmark on simulated data and print its figures.
    Bench {
        #[command(subcommand)]
        which: BenchWhich,
    },
    /// Hardware bring-up: read the AD7997 once per second and print the raw
    /// codes, pin voltages, pack volts and amps of its channels.
    Probe {
        /// The configuration file (its `[adc]` section); the built-in
        /// defaults without one.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Read a simulated AD7997 on a simulated discharging pack instead
        /// of the bus.
        #[arg(long)]
        sim: bool,
        /// Stop after this many readings (default: run until interrupted).
        #[arg(long)]
        count: Option<u64>,
        /// Time between readings.
        #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(10..=3_600_000))]
        interval_ms: u64,
    },
    /// The simulator: socpilot's pipeline flying a simulated pack, vehicle
    /// and autopilot over a whole discharge, side by side with the
    /// baselines. `--autopilot-only` serves the fake autopilot alone.
    Sim(SimArgs),
    /// Characterise a pack from bench logs: kb(SOC) and the thrust curve,
    /// the OCV table, the capacity; writes a pack profile.
    Calibrate {
        #[command(subcommand)]
        action: CalibrateCommand,
    },
    /// Replay recorded flights or bench logs (DataFlash, tlog, ULog, CSV) through
    /// socpilot's estimator and the baselines: start and end SOC, consumed
    /// mAh, what the filter learnt, the autopilot's own % or a reference.
    Replay(ReplayArgs),
    /// Plot a sim or monitor CSV log (SOC, voltage, current, kb, thrust or
    /// altitude over time) to .svg or .png.
    Plot(PlotArgs),
    /// The companion service: sample the pack, estimate SOC, send
    /// BATTERY_STATUS and the kb-scaled thrust command over MAVLink until
    /// SIGTERM or SIGINT.
    Run {
        /// The configuration file (default: the built-in defaults).
        #[arg(long, value_name = "FILE")]
        config: Option<PathBuf>,
    },
    /// Ground-station monitor: show every battery heard on a MAVLink
    /// endpoint (SOC, voltage, current, charge state, faults, kb, age), as a
    /// live table, text lines, JSON or CSV.
    Monitor(crate::monitor::MonitorArgs),
    /// Before flight: connect as a ground station, read the autopilot's
    /// parameters and check everything the configured mode needs on it
    /// (never writes one); exit 0 when ready to fly.
    Preflight(PreflightArgs),
}

/// Why a subcommand failed: one variant per subcommand.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Config(#[from] ConfigCmdError),
    #[error(transparent)]
    Profiles(#[from] ProfilesError),
    #[error(transparent)]
    Bench(#[from] BenchError),
    #[error(transparent)]
    Probe(#[from] ProbeError),
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Calibrate(#[from] CalibrateCmdError),
    #[error(transparent)]
    Monitor(#[from] MonitorCmdError),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error(transparent)]
    Replay(#[from] ReplayCmdError),
    #[error(transparent)]
    Preflight(#[from] PreflightCmdError),
}

/// Runs the parsed command line: says on standard error why it failed, if
/// it did, and returns the exit code.
pub fn run(cli: Cli) -> ExitCode {
    match dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            report(&e);
            ExitCode::from(exit::code(&e))
        }
    }
}

fn dispatch(command: Command) -> Result<(), CliError> {
    match command {
        Command::Config { action } => config::run(&action)?,
        Command::Profiles { file, action } => profiles::run(file.as_deref(), action.as_ref())?,
        Command::Bench { which } => bench::run(&which)?,
        Command::Probe {
            config,
            sim,
            count,
            interval_ms,
        } => probe::run(config.as_deref(), sim, count, interval_ms)?,
        Command::Sim(args) => sim::run(&args)?,
        Command::Run { config } => run::run(config.as_deref())?,
        Command::Calibrate { action } => calibrate::run(&action)?,
        Command::Plot(args) => plot::run(&args)?,
        Command::Replay(args) => replay::run(&args)?,
        Command::Monitor(args) => monitor::run(&args)?,
        Command::Preflight(args) => preflight::run(&args)?,
    }
    Ok(())
}

/// One `socpilot: …` line for `e` (and a hint where there is one), unless
/// the command has said all there is already.
fn report(e: &CliError) {
    if let CliError::Probe(p) = e {
        if p.is_quiet() {
            return;
        }
        eprintln!("socpilot: {e}");
        if let Some(hint) = p.hint() {
            eprintln!("socpilot: {hint}");
        }
        return;
    }
    eprintln!("socpilot: {e}");
}
