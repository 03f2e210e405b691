//! The command line: argument parsing and the subcommands' top-level
//! behaviour. `main.rs` only sets up logging and calls [`run`].

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use crate::battery::profile::Profile;
use crate::bench::accuracy::{self, AccuracyConfig};
use crate::config::{self, Config, ConfigError};

/// sysexits' EX_CONFIG: the configuration is wrong.
pub const EXIT_CONFIG: u8 = 78;

/// Battery-aware companion service: LiPo state of charge and kb(SOC) thrust
/// compensation over MAVLink.
#[derive(Debug, Parser)]
#[command(name = "socpilot", version, about, long_about = None)]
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
    /// List the built-in pack profiles, or show the one in a file.
    Profiles {
        /// A pack profile TOML file to show instead of the built-ins.
        #[arg(long)]
        file: Option<PathBuf>,
    },
    /// Run a benchmark on simulated data and print its figures.
    Bench {
        #[command(subcommand)]
        which: BenchWhich,
    },
}

#[derive(Debug, Subcommand)]
pub enum ConfigAction {
    /// Validate a configuration file: exit 0 with a summary, or 78 with the
    /// offending key.
    Check { file: PathBuf },
    /// Print the effective configuration (defaults filled in) as TOML.
    Show {
        /// The configuration file; the built-in defaults without one.
        file: Option<PathBuf>,
    },
}

#[derive(Debug, Subcommand)]
pub enum BenchWhich {
    /// SOC accuracy of socpilot against coulomb counting and a PX4-style
    /// blend, on simulated 4S discharges.
    Accuracy {
        /// Seed of the sensor noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Sample rate of the simulated front-end.
        #[arg(long, default_value_t = 50.0)]
        rate_hz: f64,
        /// True SOC of the pack at the start (the benchmark's figure is
        /// from a full pack).
        #[arg(long, default_value_t = 100.0)]
        start_soc: f64,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> ExitCode {
    match cli.command {
        Command::Config { action } => match action {
            ConfigAction::Check { file } => config_check(&file),
            ConfigAction::Show { file } => config_show(file.as_deref()),
        },
        Command::Profiles { file } => profiles(file.as_deref()),
        Command::Bench { which } => match which {
            BenchWhich::Accuracy {
                seed,
                rate_hz,
                start_soc,
                json,
            } => bench_accuracy(seed, rate_hz, start_soc, json),
        },
    }
}

/// Writes `text` to standard output. A closed pipe (`socpilot … | head`)
/// ends the command quietly instead of panicking as `print!` would.
fn emit(text: &str) -> ExitCode {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("socpilot: cannot write to standard output: {e}");
            ExitCode::FAILURE
        }
    }
}

fn config_error(e: &ConfigError) -> ExitCode {
    eprintln!("socpilot: invalid configuration: {e}");
    ExitCode::from(EXIT_CONFIG)
}

fn config_check(file: &Path) -> ExitCode {
    match Config::load(file) {
        Ok(settings) => {
            let p = &settings.profile;
            emit(&format!(
                "{}: ok: pack {} ({}S{}P, {} mAh each, Qc {} C), estimator rest {} A for {} s, stale after {} ms",
                file.display(),
                p.name(),
                p.cells(),
                p.spec.packs_parallel,
                p.spec.capacity_mah,
                p.charge_capacity_c(),
                settings.config.estimator.rest_current_a,
                settings.config.estimator.rest_time_s,
                settings.config.safety.stale_after_ms,
            ))
        }
        Err(e) => config_error(&e),
    }
}

fn config_show(file: Option<&Path>) -> ExitCode {
    let settings = match file {
        Some(f) => match Config::load(f) {
            Ok(s) => s,
            Err(e) => return config_error(&e),
        },
        None => Config::defaults(),
    };
    match toml::to_string_pretty(&settings.config) {
        Ok(text) => emit(&text),
        Err(e) => {
            eprintln!("socpilot: cannot print the configuration: {e}");
            ExitCode::FAILURE
        }
    }
}

/// One line per profile: capacity, cells, packs and kb at 100/50/10 %.
pub fn profile_line(p: &Profile) -> String {
    format!(
        "{:<20} {:>8} mAh  {:>2}S {:>2}P  kb(100%) {:.4}  kb(50%) {:.4}  kb(10%) {:.4}  {}",
        p.name(),
        p.spec.capacity_mah,
        p.cells(),
        p.spec.packs_parallel,
        p.kb_at(100.0),
        p.kb_at(50.0),
        p.kb_at(10.0),
        p.spec.description.as_deref().unwrap_or(""),
    )
}

fn profiles(file: Option<&Path>) -> ExitCode {
    let list = match file {
        Some(f) => match config::load_profile_file(f) {
            Ok(p) => vec![p],
            Err(e) => {
                eprintln!("socpilot: invalid pack profile: {e}");
                return ExitCode::from(EXIT_CONFIG);
            }
        },
        None => Profile::builtins(),
    };
    let text: String = list.iter().map(|p| profile_line(p) + "\n").collect();
    emit(&text)
}

fn bench_accuracy(seed: u64, rate_hz: f64, start_soc: f64, json: bool) -> ExitCode {
    if !(rate_hz.is_finite() && (1.0..=1000.0).contains(&rate_hz)) {
        eprintln!("socpilot: --rate-hz must be between 1 and 1000, got {rate_hz}");
        return ExitCode::from(2);
    }
    if !(start_soc.is_finite() && (20.0..=100.0).contains(&start_soc)) {
        eprintln!("socpilot: --start-soc must be between 20 and 100, got {start_soc}");
        return ExitCode::from(2);
    }
    let cfg = AccuracyConfig {
        seed,
        sample_rate_hz: rate_hz,
        start_soc_pct: start_soc,
        ..AccuracyConfig::default()
    };
    let results = accuracy::run_all(&cfg);
    if json {
        return match serde_json::to_string_pretty(&results) {
            Ok(s) => emit(&(s + "\n")),
            Err(e) => {
                eprintln!("socpilot: {e}");
                ExitCode::FAILURE
            }
        };
    }
    emit(&format!(
        "{}sensor: +5 % current gain, +0.2 A offset, 10-bit ADC; pack: R x1.2, C x0.8, OCV +5 mV/cell; {rate_hz} Hz, seed {seed}\n",
        accuracy::render_table(&results, &cfg)
    ))
}
