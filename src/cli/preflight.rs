//! `socpilot preflight ENDPOINT`: gathers the autopilot's facts
//! ([`crate::preflight::session`]), judges them ([`crate::preflight::rules`])
//! and prints the findings as text or JSON; `--params-file` writes the
//! fixes in the autopilot's own format. Exit 0 when no finding is an error,
//! [`super::exit::NOT_READY`] otherwise.

use std::io::{self, Write};
use std::path::PathBuf;
use std::time::Duration;

use crate::config::{Config, ConfigError, Settings};
use crate::link::endpoint::{EndpointSpec, SpecError};
use crate::link::tracker::Flavour;
use crate::preflight::rules::{Facts, Finding, Severity};
use crate::preflight::{SessionError, Timeouts, check, gather, params_file, ready};

/// `socpilot preflight` options.
#[derive(Debug, Clone, clap::Args)]
pub struct PreflightArgs {
    /// Where the autopilot is: udpin:HOST:PORT, udpout:HOST:PORT,
    /// tcpin:HOST:PORT, tcpout:HOST:PORT or serial:DEVICE:BAUD.
    #[arg(value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub endpoint: EndpointSpec,
    /// The configuration the daemon will run with (default: the built-in
    /// defaults).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// One JSON object on stdout instead of text.
    #[arg(long)]
    pub json: bool,
    /// Write the recommended values of the parameters with findings to OUT,
    /// as Mission Planner (ArduPilot) or QGroundControl (PX4) load them.
    #[arg(long, value_name = "OUT")]
    pub params_file: Option<PathBuf>,
    /// How long to wait for the autopilot's HEARTBEAT, s.
    #[arg(long, value_name = "S", default_value_t = 10.0, value_parser = parse_seconds)]
    pub wait_s: f64,
    /// How long the parameter download may take, s.
    #[arg(long, value_name = "S", default_value_t = 60.0, value_parser = parse_seconds)]
    pub params_timeout_s: f64,
}

fn parse_endpoint(s: &str) -> Result<EndpointSpec, SpecError> {
    EndpointSpec::parse(s)
}

fn parse_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 && x <= 3600.0 => Ok(x),
        _ => Err(format!(
            "{s:?} is not a number of seconds above 0 and at most 3600"
        )),
    }
}

/// Why `socpilot preflight` did not say "ready".
#[derive(Debug, thiserror::Error)]
pub enum PreflightCmdError {
    #[error("preflight: {0}")]
    Config(#[source] ConfigError),
    #[error("preflight: {0}")]
    Session(#[from] SessionError),
    #[error("preflight: cannot start: {0}")]
    Start(#[source] io::Error),
    #[error("preflight: cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("preflight: cannot write to standard output: {0}")]
    Stdout(#[source] io::Error),
    #[error("preflight: not ready to fly: {errors} finding(s) must be fixed")]
    NotReady { errors: usize },
}

/// Runs `socpilot preflight`.
pub(super) fn run(args: &PreflightArgs) -> Result<(), PreflightCmdError> {
    let settings = match &args.config {
        Some(path) => Config::load(path).map_err(PreflightCmdError::Config)?,
        None => Config::defaults(),
    };
    let timeouts = Timeouts {
        heartbeat: Duration::from_secs_f64(args.wait_s),
        params: Duration::from_secs_f64(args.params_timeout_s),
        ..Timeouts::default()
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(PreflightCmdError::Start)?;
    let subscriber = crate::monitor::command::stderr_subscriber();
    let facts = tracing::subscriber::with_default(subscriber, || {
        runtime.block_on(gather(&settings, &args.endpoint, timeouts))
    })?;
    let findings = check(&settings, &facts);
    let text = if args.json {
        json(&settings, &facts, &findings, &args.endpoint).to_string() + "\n"
    } else {
        text(&settings, &facts, &findings, &args.endpoint)
    };
    io::stdout()
        .lock()
        .write_all(text.as_bytes())
        .map_err(PreflightCmdError::Stdout)?;
    if let Some(path) = &args.params_file
        && let Some(file) = params_file::render(&findings, &facts)
    {
        std::fs::write(path, file).map_err(|source| PreflightCmdError::Write {
            path: path.clone(),
            source,
        })?;
    }
    if ready(&findings) {
        Ok(())
    } else {
        Err(PreflightCmdError::NotReady {
            errors: count(&findings, Severity::Error),
        })
    }
}

/// A setting as the configuration file spells it.
fn config_word(v: impl serde::Serialize) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        _ => "?".to_string(),
    }
}

fn count(findings: &[Finding], severity: Severity) -> usize {
    findings.iter().filter(|f| f.severity == severity).count()
}

fn flavour_name(f: Flavour) -> String {
    match f {
        Flavour::ArduPilot => "ArduPilot".into(),
        Flavour::Px4 => "PX4".into(),
        Flavour::Other(a) => format!("{a:?}"),
    }
}

/// The report as text: a heading, one line per item (findings first) and
/// the verdict.
fn text(
    settings: &Settings,
    facts: &Facts,
    findings: &[Finding],
    endpoint: &EndpointSpec,
) -> String {
    let c = &settings.config;
    let mut out = format!(
        "socpilot preflight: {} (system {}, component {}) on {endpoint}; thrust.mode {}, \
         sensor.source {}\n",
        flavour_name(facts.flavour),
        facts.autopilot.system.get(),
        facts.autopilot.component.get(),
        config_word(c.thrust.mode),
        config_word(c.sensor.source),
    );
    let mut sorted: Vec<&Finding> = findings.iter().collect();
    sorted.sort_by_key(|f| std::cmp::Reverse(f.severity));
    for f in sorted {
        let tag = match f.severity {
            Severity::Error => "ERROR  ",
            Severity::Warning => "warning",
            Severity::Ok => "ok     ",
        };
        out.push_str(&format!(
            "{tag} {} = {}, wanted {}",
            f.parameter, f.value, f.wanted
        ));
        if f.severity != Severity::Ok {
            out.push_str(&format!(": {}", f.why));
        }
        out.push('\n');
    }
    let errors = count(findings, Severity::Error);
    let warnings = count(findings, Severity::Warning);
    out.push_str(&if errors == 0 {
        format!("ready to fly: no errors, {warnings} warning(s)\n")
    } else {
        format!("not ready: {errors} error(s), {warnings} warning(s)\n")
    });
    out
}

/// The report as one JSON object.
fn json(
    settings: &Settings,
    facts: &Facts,
    findings: &[Finding],
    endpoint: &EndpointSpec,
) -> serde_json::Value {
    let (bad, ok): (Vec<&Finding>, Vec<&Finding>) =
        findings.iter().partition(|f| f.severity != Severity::Ok);
    serde_json::json!({
        "ready": ready(findings),
        "endpoint": endpoint.to_string(),
        "autopilot": {
            "flavour": flavour_name(facts.flavour),
            "system": facts.autopilot.system.get(),
            "component": facts.autopilot.component.get(),
        },
        "thrust_mode": settings.config.thrust.mode,
        "sensor_source": settings.config.sensor.source,
        "parameters_read": facts.params.len(),
        "parameter_count": facts.param_count,
        "errors": count(findings, Severity::Error),
        "warnings": count(findings, Severity::Warning),
        "findings": bad,
        "passed": ok,
    })
}
