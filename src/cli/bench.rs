//! `socpilot bench accuracy|latency|soak|transitions`: the benchmarks on
//! simulated data, printed as a table or JSON.

use clap::Subcommand;
use serde::Serialize;

use super::output::{StdoutError, emit};
use crate::bench::accuracy::{self, AccuracyConfig};
use crate::bench::latency::{self, LatencyConfig, LatencyError};
use crate::bench::transitions::{self, TransitionsConfig, TransitionsError};
use crate::sim::realtime::RealtimeError;
use crate::sim::soak::{self, SoakOptions};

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
        /// Measured data instead of the simulation: the directory holding
        /// the LG 18650HG2 set (`lg-hg2/` inside it, or the set itself).
        #[arg(long, value_name = "DIR")]
        data: Option<std::path::PathBuf>,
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
    /// Releases and engagements of the override under faults: each fault
    /// class (saturating sensor, sensor dropouts, link losses, a hung bus)
    /// in each hover mode, a few simulated minutes each in lockstep; per
    /// run the releases, the largest altitude excursion after a transition
    /// and around the fault, and ground contact.
    Transitions {
        /// Seed of the world (gusts, noise).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The fake autopilot's GUID_TIMEOUT, s (default: 0.5 s in
        /// set-point mode, as socpilot asks it to be set; ArduCopter's 3 s
        /// otherwise).
        #[arg(long, value_name = "S")]
        guid_timeout_s: Option<f64>,
        /// Print JSON (every run's report, transitions included) instead
        /// of the table.
        #[arg(long)]
        json: bool,
    },
}

/// Why a benchmark did not print its figures.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A bad `--rate-hz` or `--start-soc` (exit 2).
    #[error("{0}")]
    Usage(String),
    #[error("bench latency: {0}")]
    Latency(#[source] LatencyError),
    /// The soak's options do not make a soak (exit 2).
    #[error("bench soak: {0}")]
    SoakSetup(#[source] RealtimeError),
    #[error("bench soak: {0}")]
    Soak(#[source] RealtimeError),
    #[error("bench transitions: {0}")]
    Transitions(#[source] TransitionsError),
    /// The measured data of `--data` cannot be used.
    #[error("bench accuracy --data: {0}")]
    Data(#[source] crate::calibrate::CalibrateError),
    #[error("{0}")]
    Json(#[source] serde_json::Error),
    #[error(transparent)]
    Stdout(#[from] StdoutError),
}

/// Runs `socpilot bench …`.
pub(super) fn run(which: &BenchWhich) -> Result<(), BenchError> {
    match *which {
        BenchWhich::Accuracy {
            seed,
            rate_hz,
            start_soc,
            json,
            ref data,
        } => match data {
            Some(dir) => bench_accuracy_data(dir, json),
            None => bench_accuracy(seed, rate_hz, start_soc, json),
        },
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
        BenchWhich::Transitions {
            seed,
            guid_timeout_s,
            json,
        } => bench_transitions(seed, guid_timeout_s, json),
    }
}

/// Prints `report` as pretty JSON, or `table` when JSON was not asked.
fn print<T: Serialize>(
    report: &T,
    json: bool,
    table: impl FnOnce(&T) -> String,
) -> Result<(), BenchError> {
    let text = if json {
        serde_json::to_string_pretty(report).map_err(BenchError::Json)? + "\n"
    } else {
        table(report)
    };
    Ok(emit(&text)?)
}

fn bench_latency(
    duration_s: f64,
    rate_hz: f64,
    battery_hz: f64,
    json: bool,
) -> Result<(), BenchError> {
    let cfg = LatencyConfig {
        duration_s,
        sample_rate_hz: rate_hz,
        battery_status_hz: battery_hz,
    };
    let r = latency::run(&cfg).map_err(BenchError::Latency)?;
    print(&r, json, latency::render)
}

fn bench_soak(
    sim_min: f64,
    speedup: f64,
    seed: u64,
    mean_gap_s: f64,
    json: bool,
) -> Result<(), BenchError> {
    let opts =
        SoakOptions::hover(sim_min, speedup, seed, mean_gap_s).map_err(BenchError::SoakSetup)?;
    let (r, _) = soak::run(&opts).map_err(BenchError::Soak)?;
    print(&r, json, soak::format_report)
}

fn bench_transitions(seed: u64, guid_timeout_s: Option<f64>, json: bool) -> Result<(), BenchError> {
    if let Some(t) = guid_timeout_s
        && !(t.is_finite() && (0.1..=5.0).contains(&t))
    {
        return Err(BenchError::Usage(format!(
            "--guid-timeout-s must be between 0.1 and 5 (ArduCopter's range), got {t}"
        )));
    }
    let cfg = TransitionsConfig {
        seed,
        guid_timeout_s,
        ..TransitionsConfig::default()
    };
    let rows = transitions::run_matrix(&cfg).map_err(BenchError::Transitions)?;
    print(&rows, json, |rows| transitions::render(rows, &cfg))
}

fn bench_accuracy(seed: u64, rate_hz: f64, start_soc: f64, json: bool) -> Result<(), BenchError> {
    if !(rate_hz.is_finite() && (1.0..=1000.0).contains(&rate_hz)) {
        return Err(BenchError::Usage(format!(
            "--rate-hz must be between 1 and 1000, got {rate_hz}"
        )));
    }
    if !(start_soc.is_finite() && (20.0..=100.0).contains(&start_soc)) {
        return Err(BenchError::Usage(format!(
            "--start-soc must be between 20 and 100, got {start_soc}"
        )));
    }
    let cfg = AccuracyConfig {
        seed,
        sample_rate_hz: rate_hz,
        start_soc_pct: start_soc,
        ..AccuracyConfig::default()
    };
    let results = accuracy::run_all(&cfg);
    print(&results, json, |results| {
        format!(
            "{}sensor: +5 % current gain, +0.2 A offset, 10-bit ADC; pack: R x1.2, C x0.8, OCV +5 mV/cell; {rate_hz} Hz, seed {seed}\n",
            accuracy::render_table(results, &cfg)
        )
    })
}

/// `bench accuracy --data DIR`: the real cell's drive cycle.
fn bench_accuracy_data(dir: &std::path::Path, json: bool) -> Result<(), BenchError> {
    use crate::calibrate::cell;
    let cfg = crate::battery::estimator::EstimatorConfig::default();
    // The whole data directory: every temperature it has.
    if dir.join("lg-hg2").is_dir() && dir.join("lg-hg2-cold").is_dir() {
        let b = cell::run_temperature_benchmark(dir, &cfg).map_err(BenchError::Data)?;
        return if json {
            let all: Vec<_> = b
                .base
                .cases
                .iter()
                .chain(b.rows.iter().flat_map(|r| &r.cases))
                .collect();
            print(&all, true, |_| String::new())
        } else {
            let text = cell::render_benchmark(&b.base) + &cell::render_temperature_benchmark(&b);
            Ok(emit(&text)?)
        };
    }
    let inner = dir.join("lg-hg2");
    let dir = if inner.is_dir() { inner.as_path() } else { dir };
    let b = cell::run_benchmark(dir, &cfg).map_err(BenchError::Data)?;
    if json {
        print(&b.cases, true, |_| String::new())
    } else {
        Ok(emit(&cell::render_benchmark(&b))?)
    }
}
