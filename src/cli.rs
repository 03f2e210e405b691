//! The command line: argument parsing and the subcommands' top-level
//! behaviour. `main.rs` only sets up logging and calls [`run`].

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

use clap::{Parser, Subcommand};

use crate::battery::model::Mismatch;
use crate::battery::profile::Profile;
use crate::bench::accuracy::{self, AccuracyConfig};
use crate::config::{self, Config, ConfigError, Settings};
use crate::hw::ad7997::{Ad7997, ChannelSet, Configuration, CycleTimer, PinMode};
use crate::hw::clock::{Clock, MonotonicClock};
use crate::hw::frontend::FrontEnd;
use crate::hw::linux::LinuxI2c;
use crate::hw::sampler::{ReadFailure, read_conversions};
use crate::sample::RawCounts;
use crate::sim::ad7997::{SimAd7997, SimPack, sensor_chain};
use crate::sim::autopilot::{AutopilotConfig, AutopilotCore};
use crate::sim::endpoint::{Endpoint, EndpointConfig, Listen};
use crate::sim::plot::{TopPanel, plot};
use crate::sim::report::render_table;
use crate::sim::scenario::{RunOptions, ScenarioKind, SimMode};
use crate::sim::sensors::SensorModel;
use crate::sim::trace::write_csv;
use crate::sim::world::World;
use crate::units::Seconds;

/// sysexits' EX_CONFIG: the configuration is wrong.
pub const EXIT_CONFIG: u8 = 78;

/// sysexits' EX_UNAVAILABLE: the bus or the device is not there.
pub const EXIT_UNAVAILABLE: u8 = 69;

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
        action: crate::calibrate::cli::CalibrateCommand,
    },
    /// Plot a sim or monitor CSV log (SOC, voltage, current, kb, thrust or
    /// altitude over time) to .svg or .png.
    Plot(crate::calibrate::cli::PlotArgs),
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
}

/// `socpilot sim` options.
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// What to simulate.
    #[arg(long, value_enum, default_value_t = ScenarioKind::Hover)]
    pub scenario: ScenarioKind,
    /// Pack profile: a built-in name or a profile file. Default: the
    /// paper's maxamps-11000-4s.
    #[arg(long, value_name = "PROFILE|FILE")]
    pub battery: Option<String>,
    /// Packs in parallel (default: 2 for the hover flight, as the paper's,
    /// else the profile's).
    #[arg(long, value_name = "N")]
    pub parallel: Option<u32>,
    /// Run one mode only; without it every mode that applies is run and
    /// compared.
    #[arg(long, value_enum)]
    pub mode: Option<SimMode>,
    /// Seed of every random process (noise, gusts).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// RMS of the vertical gusts, m/s (0 turns them off). Default 1 for
    /// the hover flight, 0 elsewhere.
    #[arg(long, value_name = "X")]
    pub gust_ms: Option<f64>,
    /// Cut the scenario short after M simulated minutes.
    #[arg(long, value_name = "M")]
    pub duration_min: Option<f64>,
    /// The square scenario's load-on time and rest time, each, s (the
    /// paper's minute; shorter for a small pack, so it gets enough rests).
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub pulse_s: f64,
    /// The pack exactly as its profile, and sensors without gain or offset
    /// errors.
    #[arg(long)]
    pub ideal: bool,
    /// socpilot's configuration for the run (default: built-in defaults).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// One JSON object per run on stdout instead of the table.
    #[arg(long, conflicts_with = "compare")]
    pub json: bool,
    /// A JSON array of the runs (one per mode) on stdout.
    #[arg(long)]
    pub compare: bool,
    /// Write the time series as CSV (with several modes, one file each:
    /// NAME-MODE.csv).
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// Draw the run like the paper's figures (.svg or .png; one per mode).
    #[arg(long, value_name = "FILE")]
    pub plot: Option<PathBuf>,
    /// Run only the fake autopilot (an ArduCopter-style hexarotor flying
    /// the simulated world: the pack of --battery/--parallel, gusts of
    /// --gust-ms) over MAVLink in real time, until Ctrl-C.
    #[arg(long)]
    pub autopilot_only: bool,
    /// Where the fake autopilot talks MAVLink: udpin:HOST:PORT,
    /// tcpin:HOST:PORT, udpout:…, tcpout:… or serial:DEVICE:BAUD. Port 0
    /// picks a free port (printed at start). Default udpin:127.0.0.1:14550.
    #[arg(long, value_name = "CONN")]
    pub listen: Option<String>,
    /// Sign the fake autopilot's MAVLink with the key in FILE (32 raw
    /// bytes or 64 hex digits, mode 0600) and drop unsigned frames, as a
    /// signing ArduPilot does.
    #[arg(long, value_name = "FILE", requires = "autopilot_only")]
    pub signing_key: Option<PathBuf>,
    /// The fake autopilot's link id in signed frames.
    #[arg(long, value_name = "N", requires = "signing_key", default_value_t = 0)]
    pub signing_link_id: u8,
    /// Fly the companion service itself (the unchanged `socpilot run`,
    /// sensor.source = "sim" on the world's pack) against the fake
    /// autopilot over UDP on loopback, in real time times --speedup,
    /// instead of the lockstep loop.
    #[arg(long, conflicts_with = "autopilot_only")]
    pub realtime: bool,
    /// Simulated seconds per wall-clock second for --realtime (1–200).
    #[arg(long, value_name = "N", requires = "realtime", default_value_t = crate::sim::realtime::DEFAULT_SPEEDUP)]
    pub speedup: f64,
}

/// Where `socpilot sim --autopilot-only` listens without `--listen`.
pub const DEFAULT_AUTOPILOT_LISTEN: &str = "udpin:127.0.0.1:14550";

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
    /// Latency from a sample to its BATTERY_STATUS on the wire: the
    /// service on the simulated chip, a ground station on loopback UDP.
    Latency {
        /// Seconds to measure (after 2 s of warm-up).
        #[arg(long, default_value_t = 30.0)]
        duration_s: f64,
        /// Sampler rate.
        #[arg(long, default_value_t = 512.0)]
        rate_hz: f64,
        /// BATTERY_STATUS rate.
        #[arg(long, default_value_t = 10.0)]
        battery_hz: f64,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// The soak: the service flying the real-time SITL for hours of
    /// simulated time with I2C faults injected at random; per fault class
    /// the stop and recovery times, SOC continuity, memory and descriptors.
    Soak {
        /// Simulated minutes to fly.
        #[arg(long, default_value_t = 120.0)]
        sim_min: f64,
        /// Simulated seconds per wall second.
        #[arg(long, default_value_t = crate::sim::realtime::DEFAULT_SPEEDUP)]
        speedup: f64,
        /// Seed of the world and of the fault plan.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Mean simulated seconds between faults.
        #[arg(long, default_value_t = 60.0)]
        mean_gap_s: f64,
        /// Print JSON (every fault's record) instead of the table.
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
            BenchWhich::Latency {
                duration_s,
                rate_hz,
                battery_hz,
                json,
            } => bench_latency(duration_s, rate_hz, battery_hz, json),
            BenchWhich::Soak {
                sim_min,
                speedup,
                seed,
                mean_gap_s,
                json,
            } => bench_soak(sim_min, speedup, seed, mean_gap_s, json),
        },
        Command::Probe {
            config,
            sim,
            count,
            interval_ms,
        } => probe(config.as_deref(), sim, count, interval_ms),
        Command::Sim(args) => sim(&args),
        Command::Run { config } => run_daemon(config.as_deref()),
        Command::Calibrate { action } => crate::calibrate::cli::run(&action),
        Command::Plot(args) => crate::calibrate::cli::run_plot(&args),
        Command::Monitor(args) => crate::monitor::run(&args),
    }
}

fn sim(args: &SimArgs) -> ExitCode {
    if !args.autopilot_only {
        return sim_scenario(args);
    }
    let conn = args.listen.as_deref().unwrap_or(DEFAULT_AUTOPILOT_LISTEN);
    let listen = match Listen::bind(conn) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("socpilot: {e}");
            return ExitCode::from(EXIT_UNAVAILABLE);
        }
    };
    // The same world the lockstep scenarios fly (hover defaults: the
    // paper's hexarotor on two MaxAmps packs unless told otherwise).
    let settings = match sim_settings(args) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("socpilot: sim: {e}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    let opts = RunOptions::new(ScenarioKind::Hover, SimMode::Off, settings, args.seed);
    let mut world_cfg = opts.world.clone();
    if let Some(g) = args.gust_ms {
        world_cfg.gust_rms_mps = g;
    }
    world_cfg.ideal = args.ideal;
    let (world, _chip) = World::new(
        &opts.settings.profile,
        &opts.settings.config.adc,
        &world_cfg,
        args.seed,
    );
    let mut ap_cfg = AutopilotConfig::default();
    ap_cfg.params.bat_n_cells = u8::try_from(opts.settings.profile.cells()).unwrap_or(u8::MAX);
    ap_cfg.params.batt_capacity_mah = opts.settings.profile.capacity_ah() * 1000.0;
    let core = AutopilotCore::new(ap_cfg);
    let who = core.identity();
    let mut endpoint = match Endpoint::new(core, world, EndpointConfig::default()) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("socpilot: {e}");
            return ExitCode::FAILURE;
        }
    };
    if let Some(path) = &args.signing_key {
        match crate::link::signing::SigningSetup::from_key_file(path, args.signing_link_id, true) {
            Ok(s) => endpoint = endpoint.with_signing(s),
            Err(e) => {
                eprintln!("socpilot: {e}");
                return ExitCode::from(EXIT_UNAVAILABLE);
            }
        }
    }
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("socpilot: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    {
        // One line for whoever started it (a script reads the port from
        // it); a closed stdout is no reason to stop.
        let mut out = std::io::stdout().lock();
        let _ = writeln!(
            out,
            "fake autopilot {who} (ArduCopter-style hexarotor) on {}; Ctrl-C stops it",
            listen.describe()
        );
        let _ = out.flush();
    }
    match runtime.block_on(endpoint.run(listen, stop_signal())) {
        Ok(done) => {
            eprintln!(
                "socpilot: fake autopilot stopped after {:.1} s",
                done.sim_time.0
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("socpilot: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Completes on Ctrl-C (SIGINT) or SIGTERM. If the handlers cannot be
/// installed it says so and completes at once rather than run unstoppable.
async fn stop_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match (
            signal(SignalKind::interrupt()),
            signal(SignalKind::terminate()),
        ) {
            (Ok(mut int), Ok(mut term)) => {
                tokio::select! {
                    _ = int.recv() => {}
                    _ = term.recv() => {}
                }
            }
            (Err(e), _) | (_, Err(e)) => {
                eprintln!("socpilot: cannot install signal handlers: {e}");
            }
        }
    }
    #[cfg(not(unix))]
    if let Err(e) = tokio::signal::ctrl_c().await {
        eprintln!("socpilot: cannot install a Ctrl-C handler: {e}");
    }
}

/// Writes `text` to standard output. A closed pipe (`socpilot … | head`)
/// ends the command quietly instead of panicking as `print!` would.
pub(crate) fn emit(text: &str) -> ExitCode {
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

fn bench_latency(duration_s: f64, rate_hz: f64, battery_hz: f64, json: bool) -> ExitCode {
    use crate::bench::latency::{LatencyConfig, LatencyError, render, run};
    let cfg = LatencyConfig {
        duration_s,
        sample_rate_hz: rate_hz,
        battery_status_hz: battery_hz,
    };
    match run(&cfg) {
        Ok(r) if json => match serde_json::to_string_pretty(&r) {
            Ok(s) => emit(&(s + "\n")),
            Err(e) => {
                eprintln!("socpilot: {e}");
                ExitCode::FAILURE
            }
        },
        Ok(r) => emit(&render(&r)),
        Err(e @ LatencyError::Invalid(_)) => {
            eprintln!("socpilot: bench latency: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("socpilot: bench latency: {e}");
            ExitCode::FAILURE
        }
    }
}

fn bench_soak(sim_min: f64, speedup: f64, seed: u64, mean_gap_s: f64, json: bool) -> ExitCode {
    use crate::sim::realtime::RealtimeError;
    use crate::sim::soak::{SoakOptions, format_report, run};
    let opts = match SoakOptions::hover(sim_min, speedup, seed, mean_gap_s) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("socpilot: bench soak: {e}");
            return ExitCode::from(2);
        }
    };
    match run(&opts) {
        Ok((r, _)) if json => match serde_json::to_string_pretty(&r) {
            Ok(s) => emit(&(s + "\n")),
            Err(e) => {
                eprintln!("socpilot: {e}");
                ExitCode::FAILURE
            }
        },
        Ok((r, _)) => emit(&format_report(&r)),
        Err(e @ (RealtimeError::Speedup(_) | RealtimeError::Invalid(_))) => {
            eprintln!("socpilot: bench soak: {e}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("socpilot: bench soak: {e}");
            ExitCode::FAILURE
        }
    }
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

fn probe(file: Option<&Path>, sim: bool, count: Option<u64>, interval_ms: u64) -> ExitCode {
    let settings = match file {
        Some(f) => match Config::load(f) {
            Ok(s) => s,
            Err(e) => return config_error(&e),
        },
        None => Config::defaults(),
    };
    let clock = Arc::new(MonotonicClock::new());
    let adc = &settings.config.adc;
    let plan = ProbePlan {
        settings: &settings,
        count,
        interval_s: interval_ms as f64 / 1000.0,
    };
    if sim {
        // A pack that differs from its profile, at 90 % and hovering at
        // 12.5 A, read through the accuracy benchmark's sensor errors.
        let pack = SimPack::new(
            &settings.profile,
            Mismatch::DEFAULT_TRUTH,
            0.9,
            clock.now(),
            Box::new(|_| 12.5),
        );
        let chain = sensor_chain(adc, &SensorModel::benchmark());
        let (chip, _control) = SimAd7997::new(adc, chain, pack, clock.clone(), 1);
        plan.run(chip, "simulated", clock.as_ref())
    } else {
        match LinuxI2c::open(&adc.bus) {
            Ok(bus) => plan.run(bus, "I2C", clock.as_ref()),
            Err(e) => {
                eprintln!("socpilot: {e}");
                ExitCode::from(EXIT_UNAVAILABLE)
            }
        }
    }
}

struct ProbePlan<'a> {
    settings: &'a Settings,
    count: Option<u64>,
    interval_s: f64,
}

impl ProbePlan<'_> {
    fn run<I2C>(&self, i2c: I2C, kind: &str, clock: &dyn Clock) -> ExitCode
    where
        I2C: embedded_hal::i2c::I2c,
        I2C::Error: std::fmt::Debug,
    {
        let cfg = &self.settings.config.adc;
        let (Ok(vch), Ok(ich)) = (cfg.voltage_input(), cfg.current_input()) else {
            // Unreachable after validation; refuse rather than panic.
            eprintln!("socpilot: adc.voltage_channel / adc.current_channel must be 1 to 8");
            return ExitCode::from(EXIT_CONFIG);
        };
        let where_ = match kind {
            "simulated" => format!("{:#04x} on a simulated bus", cfg.address),
            _ => format!("{:#04x} on {}", cfg.address, cfg.bus.display()),
        };
        let fe = FrontEnd::new(cfg, self.settings.profile.cells());
        let sequence = Configuration {
            channels: ChannelSet::empty().with(vch).with(ich),
            i2c_filter: cfg.i2c_filter,
            pin: PinMode::Unused,
            pin_active_high: false,
        };
        let mut out = std::io::stdout().lock();
        let header = format!(
            "AD7997 at {where_}: {vch} pack voltage (divider {}), {ich} current ({} mV/A, zero {} x supply), REFIN {} V, {} conversions per reading",
            cfg.voltage.divider_ratio,
            cfg.current.sensitivity_mv_per_a,
            cfg.current.zero_fraction,
            cfg.reference_v,
            cfg.oversample,
        );
        if writeln!(out, "{header}").is_err() {
            return ExitCode::FAILURE;
        }
        let mut adc = Ad7997::new(i2c, cfg.address);
        let init = |adc: &mut Ad7997<I2C>| {
            adc.set_cycle_timer(CycleTimer::Disabled)?;
            adc.configure(&sequence)
        };
        if let Err(e) = init(&mut adc) {
            let failure = ReadFailure::from_error(&e);
            eprintln!("socpilot: AD7997 at {where_} does not answer: {e}");
            if failure.is_missing_device() {
                eprintln!(
                    "socpilot: check power, wiring and the address: 0x20 with AS floating, 0x21/0x22 (AD7997-0) or 0x23/0x24 (AD7997-1) with AS to GND/VDD; CONVST must be tied low"
                );
            }
            return ExitCode::from(EXIT_UNAVAILABLE);
        }
        if writeln!(
            out,
            "configuration register {:#06x} written and read back",
            sequence.to_bits()
        )
        .is_err()
        {
            return ExitCode::FAILURE;
        }
        let start = clock.now();
        let (mut good, mut configured) = (0u64, true);
        let mut n = 0u64;
        while self.count.is_none_or(|c| n < c) {
            clock.sleep_until(Seconds(start.0 + n as f64 * self.interval_s));
            let t = clock.now();
            let mut read = || -> Result<Vec<RawCounts>, String> {
                if !configured {
                    init(&mut adc).map_err(|e| e.to_string())?;
                    configured = true;
                }
                let mut codes = Vec::with_capacity(cfg.oversample as usize);
                read_conversions(&mut adc, vch, ich, cfg.oversample as usize, &mut codes)
                    .map_err(|e| e.to_string())?;
                Ok(codes)
            };
            let line = match read() {
                Ok(codes) => {
                    good += 1;
                    let s = fe.sample(Seconds(t.0 - start.0), &codes);
                    let mean = |f: fn(&RawCounts) -> u16| {
                        codes.iter().map(|c| f64::from(f(c))).sum::<f64>()
                            / codes.len().max(1) as f64
                    };
                    let (cv, ci) = (mean(|c| c.voltage), mean(|c| c.current));
                    let status = match s.validity {
                        Ok(()) => "ok".to_string(),
                        Err(reason) => format!("INVALID: {reason}"),
                    };
                    format!(
                        "t={:8.3} s  {vch} code {cv:6.1} pin {:.4} V -> {:7.3} V pack  {ich} code {ci:6.1} pin {:.4} V -> {:8.3} A  {status}",
                        s.t.0,
                        fe.pin_volts(cv),
                        s.volts.0,
                        fe.pin_volts(ci),
                        s.amps.0,
                    )
                }
                Err(e) => {
                    configured = false;
                    adc.invalidate();
                    format!("t={:8.3} s  read failed: {e}", t.0 - start.0)
                }
            };
            if writeln!(out, "{line}").and_then(|()| out.flush()).is_err() {
                return ExitCode::FAILURE;
            }
            n += 1;
        }
        if good > 0 || n == 0 {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(EXIT_UNAVAILABLE)
        }
    }
}

/// Resolves `--battery` and `--parallel` onto the configuration.
fn sim_settings(args: &SimArgs) -> Result<Settings, String> {
    let mut settings = match &args.config {
        Some(f) => Config::load(f).map_err(|e| format!("invalid configuration: {e}"))?,
        None => Config::defaults(),
    };
    let name = args.battery.as_deref().unwrap_or("maxamps-11000-4s");
    let profile = if Profile::builtin(name).is_ok() {
        Profile::builtin(name).map_err(|e| e.to_string())?
    } else if Path::new(name).exists() {
        config::load_profile_file(Path::new(name))
            .map_err(|e| format!("invalid pack profile: {e}"))?
    } else {
        let known: Vec<&str> = crate::battery::profile::BUILTIN
            .iter()
            .map(|(n, _)| *n)
            .collect();
        return Err(format!(
            "--battery {name}: neither a built-in profile ({}) nor a file",
            known.join(", ")
        ));
    };
    let parallel = args
        .parallel
        .unwrap_or(if args.scenario == ScenarioKind::Hover {
            2
        } else {
            profile.spec.packs_parallel
        });
    let mut spec = profile.spec.clone();
    spec.packs_parallel = parallel;
    settings.profile =
        Profile::from_spec(spec).map_err(|e| format!("--parallel {parallel}: {e}"))?;
    Ok(settings)
}

/// `NAME.ext` for one run, `NAME-MODE.ext` when several share the flag.
fn per_mode_path(path: &Path, mode: SimMode, several: bool) -> PathBuf {
    if !several {
        return path.to_path_buf();
    }
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("run");
    let name = match path.extension().and_then(|e| e.to_str()) {
        Some(ext) => format!("{stem}-{}.{ext}", mode.name()),
        None => format!("{stem}-{}", mode.name()),
    };
    path.with_file_name(name)
}

fn sim_scenario(args: &SimArgs) -> ExitCode {
    let settings = match sim_settings(args) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("socpilot: sim: {e}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    if let Some(g) = args.gust_ms
        && !(g.is_finite() && (0.0..=10.0).contains(&g))
    {
        eprintln!("socpilot: sim: --gust-ms must be between 0 and 10, got {g}");
        return ExitCode::from(2);
    }
    if let Some(d) = args.duration_min
        && !(d.is_finite() && d > 0.0)
    {
        eprintln!("socpilot: sim: --duration-min must be positive, got {d}");
        return ExitCode::from(2);
    }
    if !(args.pulse_s.is_finite() && (1.0..=3600.0).contains(&args.pulse_s)) {
        eprintln!(
            "socpilot: sim: --pulse-s must be between 1 and 3600, got {}",
            args.pulse_s
        );
        return ExitCode::from(2);
    }
    let modes: Vec<SimMode> = match args.mode {
        Some(m) => vec![m],
        None => SimMode::for_scenario(args.scenario).to_vec(),
    };
    let several = modes.len() > 1;
    let mut reports = Vec::new();
    for mode in modes {
        let mut opts = RunOptions::new(args.scenario, mode, settings.clone(), args.seed);
        if let Some(g) = args.gust_ms {
            opts.world.gust_rms_mps = g;
        }
        opts.world.ideal = args.ideal;
        opts.max_duration_s = args.duration_min.map(|m| m * 60.0);
        opts.pulse_s = args.pulse_s;
        if args.csv.is_none() && args.plot.is_none() {
            opts.trace_interval_s = 0.0;
        }
        // A progress bar when a person is watching.
        let bar = std::io::IsTerminal::is_terminal(&std::io::stdout()).then(|| {
            let bar = indicatif::ProgressBar::new(1000);
            bar.set_message(format!("{} {}", args.scenario.name(), mode.name()));
            bar.set_style(
                indicatif::ProgressStyle::with_template("{msg:>18} [{bar:40}] {percent:>3}%")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            bar
        });
        let mut on_progress = |f: f64| {
            if let Some(b) = &bar {
                b.set_position((f * 1000.0) as u64);
            }
        };
        let result = if args.realtime {
            if let Some(b) = &bar {
                b.set_message(format!(
                    "{} {} (real time)",
                    args.scenario.name(),
                    mode.name()
                ));
                b.enable_steady_tick(std::time::Duration::from_millis(200));
            }
            match crate::sim::realtime::run(&opts, args.speedup) {
                Ok(r) => {
                    for p in r.honesty.problems() {
                        eprintln!("socpilot: sim: warning: {} mode: {p}", mode.name());
                    }
                    Ok(r.run)
                }
                Err(
                    e @ (crate::sim::realtime::RealtimeError::Scenario(_)
                    | crate::sim::realtime::RealtimeError::Speedup(_)),
                ) => Err(e.to_string()),
                Err(e) => {
                    if let Some(b) = &bar {
                        b.finish_and_clear();
                    }
                    eprintln!("socpilot: sim: {e}");
                    return ExitCode::from(69);
                }
            }
        } else {
            crate::sim::scenario::run_with_progress(&opts, &mut on_progress)
                .map_err(|e| e.to_string())
        };
        if let Some(b) = &bar {
            b.finish_and_clear();
        }
        let result = match result {
            Ok(r) => r,
            Err(e) => {
                eprintln!("socpilot: sim: {e}");
                return ExitCode::from(2);
            }
        };
        if let Some(path) = &args.csv {
            let path = per_mode_path(path, mode, several);
            if let Err(e) = write_csv(&path, &result.trace) {
                eprintln!("socpilot: sim: {e}");
                return ExitCode::FAILURE;
            }
        }
        if let Some(path) = &args.plot {
            let path = per_mode_path(path, mode, several);
            let top = if args.scenario == ScenarioKind::Hover {
                TopPanel::Altitude
            } else {
                TopPanel::Thrust
            };
            let title = format!(
                "{} on {}, mode {}",
                args.scenario.name(),
                result.report.battery,
                mode.name()
            );
            if let Err(e) = plot(&path, &result.trace, top, &title) {
                eprintln!("socpilot: sim: {e}");
                return ExitCode::FAILURE;
            }
        }
        if args.json {
            match serde_json::to_string(&result.report) {
                Ok(line) => {
                    let code = emit(&(line + "\n"));
                    if code != ExitCode::SUCCESS {
                        return code;
                    }
                }
                Err(e) => {
                    eprintln!("socpilot: sim: {e}");
                    return ExitCode::FAILURE;
                }
            }
        }
        reports.push(result.report);
    }
    if args.json {
        return ExitCode::SUCCESS;
    }
    if args.compare {
        return match serde_json::to_string_pretty(&reports) {
            Ok(s) => emit(&(s + "\n")),
            Err(e) => {
                eprintln!("socpilot: sim: {e}");
                ExitCode::FAILURE
            }
        };
    }
    emit(&render_table(&reports))
}

fn run_daemon(file: Option<&Path>) -> ExitCode {
    let settings = match file {
        Some(f) => match Config::load(f) {
            Ok(s) => s,
            Err(e) => return config_error(&e),
        },
        None => Config::defaults(),
    };
    let runtime = match crate::daemon::service::new_runtime() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("socpilot: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    // A bench-top run reads the simulator's pack.
    let samples = (settings.config.sensor.source == crate::daemon::config::SensorSource::Sim)
        .then(crate::sim::bench_top::sampling);
    let service = crate::daemon::service::Runtime {
        samples,
        ..Default::default()
    };
    match runtime.block_on(crate::daemon::service::run_in(
        settings,
        service,
        stop_signal(),
    )) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("socpilot: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
