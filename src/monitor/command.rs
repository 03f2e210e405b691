//! The `monitor` command: the link, the clock, signals, the terminal and
//! the CSV file around the pure [`Table`] and [`render`] functions.
//!
//! - Output: with `--json`, one JSON object per update; otherwise, on a
//!   terminal, the live table redrawn in place twice a second, and one
//!   text line per update when stdout is a pipe or a file. `--csv FILE`
//!   logs every update as well, whatever stdout gets.
//! - The CSV log is written to a hidden `.FILE.XXXX.partial` beside FILE,
//!   flushed after every batch of updates, and renamed to FILE when the
//!   monitor stops (SIGINT, SIGTERM, `--count`, `--duration-s`, a closed
//!   stdout): FILE is never half-written, and after a crash the partial
//!   file still holds the log up to the last batch.
//! - On standard error, one line when it starts (`listening on
//!   udpin:0.0.0.0:14550`, with the real port when 0 was asked: scripts
//!   and tests read it) and one when it stops. The link's own logs are at
//!   `warn` unless `RUST_LOG` says otherwise (a `udpin` hearing many
//!   senders would otherwise log every change of reply address).
//! - It sends nothing, except on a `udpout` endpoint, where a peer
//!   listening with `udpin` (socpilot, mavlink-router) replies only to
//!   whoever sent it a frame: there it sends a HEARTBEAT once a second as
//!   [`MONITOR_IDENTITY`], typed MAV_TYPE_GENERIC with
//!   MAV_AUTOPILOT_INVALID, so no autopilot takes it for its ground station
//!   (ArduPilot's and PX4's GCS failsafes watch system 255 and MAV_TYPE_GCS
//!   heartbeats, and would trip when the monitor quits).

use std::fs::File;
use std::io::{self, BufWriter, IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use mavlink::dialects::common::MavType;
use tokio::signal::unix::{SignalKind, signal};
use tokio::time::Instant;

use super::render;
use super::table::{Table, TableError, Update};
use crate::link::endpoint::{EndpointSpec, Link, LinkOptions, SpecError};
use crate::link::ids::{ComponentId, Identity, SystemId};
use crate::link::messages::component_heartbeat;

/// Who the monitor's HEARTBEAT says it is, on `udpout` only: system 254,
/// next to but not the ground station's usual 255, component 190.
pub const MONITOR_IDENTITY: Identity = Identity::new(SystemId(254), ComponentId::MISSION_PLANNER);

/// How often the live table is redrawn.
const REDRAW: Duration = Duration::from_millis(500);
/// How often the `udpout` HEARTBEAT goes out.
const HEARTBEAT: Duration = Duration::from_secs(1);
/// The longest `--stale-after-s` or `--duration-s` taken (11.6 days).
const MAX_SECONDS: f64 = 1e6;

/// `socpilot monitor` options.
#[derive(Debug, Clone, clap::Args)]
pub struct MonitorArgs {
    /// Where to hear MAVLink: udpin:HOST:PORT (e.g. udpin:0.0.0.0:14550),
    /// udpout:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT or
    /// serial:DEVICE:BAUD.
    #[arg(value_name = "ENDPOINT", value_parser = parse_endpoint)]
    pub endpoint: EndpointSpec,
    /// Log every update to FILE as CSV (time_s, event, system, component,
    /// battery, soc_pct, voltage_v, current_a, … kb, age_s, stale).
    #[arg(long, value_name = "FILE")]
    pub csv: Option<PathBuf>,
    /// One JSON object per update on stdout, instead of the table or text
    /// lines.
    #[arg(long)]
    pub json: bool,
    /// Seconds without a BATTERY_STATUS after which a battery is flagged
    /// stale (it stays listed).
    #[arg(long, value_name = "S", default_value_t = 5.0, value_parser = parse_seconds, allow_negative_numbers = true)]
    pub stale_after_s: f64,
    /// Stop after N updates (for scripts).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub count: Option<u64>,
    /// Stop after S seconds (for scripts).
    #[arg(long, value_name = "S", value_parser = parse_seconds, allow_negative_numbers = true)]
    pub duration_s: Option<f64>,
}

fn parse_endpoint(s: &str) -> Result<EndpointSpec, SpecError> {
    EndpointSpec::parse(s)
}

fn parse_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 && x <= MAX_SECONDS => Ok(x),
        _ => Err(format!(
            "{s:?} is not a number of seconds above 0 and at most {MAX_SECONDS}"
        )),
    }
}

/// Why the monitor stopped with an error; `cli::exit` gives each its exit
/// code.
#[derive(Debug, thiserror::Error)]
pub enum MonitorError {
    #[error("cannot open {endpoint}: {reason}")]
    Open { endpoint: String, reason: String },
    #[error("cannot write the CSV log {path}: {source}")]
    Csv {
        path: String,
        #[source]
        source: io::Error,
    },
    #[error("cannot write to standard output: {0}")]
    Stdout(#[source] io::Error),
    #[error("cannot start: {0}")]
    Start(#[source] io::Error),
    #[error(transparent)]
    Table(#[from] TableError),
}

/// The CSV log: a temporary file beside the target, renamed into place by
/// [`CsvLog::finish`]; dropped unfinished, it is deleted.
pub struct CsvLog {
    path: PathBuf,
    file: tempfile::NamedTempFile,
    writer: csv::Writer<File>,
}

impl CsvLog {
    /// Creates the temporary file and writes the header.
    pub fn create(path: &Path) -> Result<Self, MonitorError> {
        let err = |source| MonitorError::Csv {
            path: path.display().to_string(),
            source,
        };
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| {
                err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    "not a file name",
                ))
            })?;
        let prefix = format!(".{name}.");
        let mut builder = tempfile::Builder::new();
        builder.prefix(&prefix).suffix(".partial");
        // A log, not a secret: the usual mode (minus the umask) rather
        // than the temporary file's 0600.
        #[cfg(unix)]
        builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
        let file = builder.tempfile_in(dir).map_err(err)?;
        let writer = csv::Writer::from_writer(file.as_file().try_clone().map_err(err)?);
        let mut log = Self {
            path: path.to_path_buf(),
            file,
            writer,
        };
        let header = render::CSV_HEADER;
        log.writer
            .write_record(header)
            .map_err(|e| log.error(e.into()))?;
        log.flush()?;
        Ok(log)
    }

    fn error(&self, source: io::Error) -> MonitorError {
        MonitorError::Csv {
            path: self.path.display().to_string(),
            source,
        }
    }

    /// Appends one update.
    pub fn write(&mut self, u: &Update) -> Result<(), MonitorError> {
        self.writer
            .write_record(render::csv_record(u))
            .map_err(|e| self.error(e.into()))
    }

    /// Pushes what is buffered to the temporary file.
    pub fn flush(&mut self) -> Result<(), MonitorError> {
        self.writer.flush().map_err(|e| self.error(e))
    }

    /// Flushes, syncs and renames the log into place.
    pub fn finish(mut self) -> Result<PathBuf, MonitorError> {
        self.flush()?;
        self.file.as_file().sync_all().map_err(|e| self.error(e))?;
        let Self { path, file, writer } = self;
        drop(writer);
        file.persist(&path).map_err(|e| MonitorError::Csv {
            path: path.display().to_string(),
            source: e.error,
        })?;
        Ok(path)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Live,
    Lines,
    Json,
}

struct Outputs {
    mode: Mode,
    stdout: BufWriter<io::Stdout>,
    csv: Option<CsvLog>,
    /// stdout was closed by its reader (`| head`): time to stop.
    closed: bool,
}

impl Outputs {
    fn out(&mut self, text: &str) -> Result<(), MonitorError> {
        if self.closed {
            return Ok(());
        }
        match self.stdout.write_all(text.as_bytes()) {
            Err(e) if e.kind() == io::ErrorKind::BrokenPipe => {
                self.closed = true;
                Ok(())
            }
            r => r.map_err(MonitorError::Stdout),
        }
    }

    fn emit(&mut self, u: &Update) -> Result<(), MonitorError> {
        match self.mode {
            Mode::Lines => self.out(&(render::line(u) + "\n"))?,
            Mode::Json => self.out(&(render::json(u).to_string() + "\n"))?,
            Mode::Live => {}
        }
        if let Some(csv) = &mut self.csv {
            csv.write(u)?;
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), MonitorError> {
        if let Some(csv) = &mut self.csv {
            csv.flush()?;
        }
        if self.closed {
            return Ok(());
        }
        match self.stdout.flush() {
            Err(e) if e.kind() == io::ErrorKind::BrokenPipe => {
                self.closed = true;
                Ok(())
            }
            r => r.map_err(MonitorError::Stdout),
        }
    }
}

/// Runs `socpilot monitor` until a signal, `--count`, `--duration-s` or a
/// closed stdout (the command line maps the error to an exit code).
pub fn run(args: &MonitorArgs) -> Result<(), MonitorError> {
    let table = Table::new(args.stale_after_s)?;
    let mode = if args.json {
        Mode::Json
    } else if io::stdout().is_terminal() {
        Mode::Live
    } else {
        Mode::Lines
    };
    let csv = args.csv.as_deref().map(CsvLog::create).transpose()?;
    let mut out = Outputs {
        mode,
        stdout: BufWriter::new(io::stdout()),
        csv,
        closed: false,
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(MonitorError::Start)?;
    let subscriber = stderr_subscriber();
    // A current-thread runtime runs every task on this thread, so the
    // scoped subscriber covers the link's tasks too.
    let result = tracing::subscriber::with_default(subscriber, || {
        runtime.block_on(watch(args, table, &mut out))
    });
    match result {
        // Nothing was heard: leave no log behind.
        Err(e @ MonitorError::Open { .. }) => Err(e),
        r => {
            let finished = match out.csv.take() {
                Some(csv) => csv.finish().map(Some),
                None => Ok(None),
            };
            let flushed = out.flush();
            r.and(flushed).and(finished.map(|_| ()))
        }
    }
}

async fn sleep_opt(at: Option<Instant>) {
    match at {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

async fn watch(args: &MonitorArgs, table: Table, out: &mut Outputs) -> Result<(), MonitorError> {
    let mut sigint = signal(SignalKind::interrupt()).map_err(MonitorError::Start)?;
    let mut sigterm = signal(SignalKind::terminate()).map_err(MonitorError::Start)?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let (link, supervisor) = Link::spawn(
        vec![args.endpoint.clone()],
        LinkOptions::default(),
        async move {
            let _ = stop_rx.await;
        },
    );
    let result = watch_link(args, table, out, link, &mut sigint, &mut sigterm).await;
    let _ = stop_tx.send(());
    let _ = supervisor.await;
    result
}

async fn watch_link(
    args: &MonitorArgs,
    mut table: Table,
    out: &mut Outputs,
    mut link: crate::link::endpoint::LinkHandle,
    sigint: &mut tokio::signal::unix::Signal,
    sigterm: &mut tokio::signal::unix::Signal,
) -> Result<(), MonitorError> {
    let spec = &args.endpoint;
    let status = link.status().into_iter().next();
    let local = status.as_ref().and_then(|s| s.local_addr);
    if spec.is_listener() && local.is_none() {
        return Err(MonitorError::Open {
            endpoint: spec.to_string(),
            reason: status
                .and_then(|s| s.last_error)
                .unwrap_or_else(|| "cannot bind".to_string()),
        });
    }
    let shown = match local {
        Some(a) => format!("{}:{a}", spec.scheme()),
        None => spec.to_string(),
    };
    eprintln!(
        "socpilot monitor: {} {shown}; stale after {} s; Ctrl-C stops",
        if spec.is_listener() {
            "listening on"
        } else {
            "connecting to"
        },
        table.stale_after_s(),
    );
    let start = Instant::now();
    let now = || start.elapsed().as_secs_f64();
    let end_at = args.duration_s.map(|d| start + Duration::from_secs_f64(d));
    let live = out.mode == Mode::Live;
    let beacon = matches!(spec, EndpointSpec::UdpOut(_));
    let heartbeat_msg = component_heartbeat(MavType::MAV_TYPE_GENERIC);
    let mut redraw = tokio::time::interval(REDRAW);
    redraw.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut heartbeat = tokio::time::interval(HEARTBEAT);
    heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let title = |t: &Table, rows: &[super::table::Row]| {
        let stale = rows.iter().filter(|r| r.stale).count();
        format!(
            "socpilot monitor on {shown}: {} batteries, {stale} stale (after {} s); Ctrl-C quits",
            rows.len(),
            t.stale_after_s()
        )
    };
    let mut emitted: u64 = 0;
    let mut done = false;
    while !done {
        // A µs past the limit, so the timer never wakes just short of it.
        let stale_at = table
            .next_stale_s()
            .map(|s| start + Duration::from_secs_f64(s + 1e-6));
        let updates: Vec<Update> = tokio::select! {
            biased;
            _ = sigint.recv() => break,
            _ = sigterm.recv() => break,
            () = sleep_opt(end_at) => break,
            () = sleep_opt(stale_at) => table.tick(now()),
            _ = redraw.tick(), if live => {
                let rows = table.rows(now());
                out.out(&render::screen(&title(&table, &rows), &rows))?;
                Vec::new()
            }
            _ = heartbeat.tick(), if beacon => {
                link.send(&MONITOR_IDENTITY.header(), &heartbeat_msg);
                Vec::new()
            }
            r = link.recv() => match r {
                Some(r) => table.handle(now(), &r.header, &r.msg),
                None => break,
            },
        };
        for u in &updates {
            out.emit(u)?;
            emitted += 1;
            if args.count.is_some_and(|n| emitted >= n) {
                done = true;
                break;
            }
        }
        out.flush()?;
        done |= out.closed;
    }
    if live {
        let rows = table.rows(now());
        out.out(&render::screen(&title(&table, &rows), &rows))?;
    }
    eprintln!(
        "socpilot monitor: stopped after {:.1} s: {emitted} updates, {} batteries heard",
        now(),
        table.len()
    );
    Ok(())
}

/// Logging for the client commands that talk to a vehicle once (monitor,
/// preflight): warnings and worse on stderr, `RUST_LOG` to see more, so
/// stdout carries only the command's own output.
pub fn stderr_subscriber() -> impl tracing::Subscriber + Send + Sync + 'static {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(io::stderr)
        .with_ansi(io::stderr().is_terminal())
        .finish()
}
