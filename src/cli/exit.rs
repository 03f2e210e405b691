//! The one place that maps errors to exit codes, sysexits-style as the
//! README's "Exit codes" paragraph says: 0 success, 2 bad arguments, 65 a
//! log that cannot be used, 66 a log that cannot be read, 69 a device,
//! endpoint or signing key that cannot be used, 73 a state directory or an
//! output that cannot be written, 78 a bad configuration or profile; 3 a
//! preflight that found what must be fixed before flight; 1 for anything
//! else (standard output, the runtime, a run that failed).

use super::CliError;
use super::bench::BenchError;
use super::calibrate::CalibrateCmdError;
use super::config::ConfigCmdError;
use super::preflight::PreflightCmdError;
use super::probe::ProbeError;
use super::profiles::ProfilesError;
use super::replay::ReplayCmdError;
use super::run::RunError;
use super::sim::SimError;
use crate::calibrate::CalibrateError;
use crate::calibrate::flight::FlightError;
use crate::calibrate::log::LogError;
use crate::daemon::service::DaemonError;
use crate::monitor::command::MonitorError;
use crate::sim::realtime::RealtimeError;

/// Anything else: standard output, the runtime, a run that failed.
pub const FAILURE: u8 = 1;
/// A bad command-line value (as clap's own usage errors).
pub const USAGE: u8 = 2;
/// `socpilot preflight` ran and found errors: not ready to fly.
pub const NOT_READY: u8 = 3;
/// sysexits' EX_DATAERR: the log (or what it implies) is unusable.
pub const DATAERR: u8 = 65;
/// sysexits' EX_NOINPUT: the log cannot be opened or read.
pub const NOINPUT: u8 = 66;
/// sysexits' EX_UNAVAILABLE: the bus, the device, the endpoint or the
/// signing key is not there or not usable.
pub const UNAVAILABLE: u8 = 69;
/// sysexits' EX_CANTCREAT: an output file or the state directory cannot be
/// written.
pub const CANTCREAT: u8 = 73;
/// sysexits' EX_CONFIG: the configuration or a profile is wrong.
pub const CONFIG: u8 = 78;

/// The process exit code for `e`.
pub fn code(e: &CliError) -> u8 {
    match e {
        CliError::Config(e) => match e {
            ConfigCmdError::Invalid(_) => CONFIG,
            ConfigCmdError::Show(_) | ConfigCmdError::Stdout(_) => FAILURE,
        },
        CliError::Profiles(e) => match e {
            ProfilesError::Invalid(_) | ProfilesError::NotValid(_) => CONFIG,
            ProfilesError::Usage(_) => USAGE,
            ProfilesError::Write(_) => CANTCREAT,
            ProfilesError::Stdout(_) => FAILURE,
        },
        CliError::Bench(e) => bench(e),
        CliError::Probe(e) => probe(e),
        CliError::Sim(e) => sim(e),
        CliError::Calibrate(e) => match e {
            CalibrateCmdError::Failed { source, .. } => calibrate(source),
            CalibrateCmdError::Stdout(_) => FAILURE,
        },
        CliError::Monitor(e) => monitor(&e.0),
        CliError::Replay(e) => replay(e),
        CliError::Preflight(e) => preflight(e),
        CliError::Run(e) => match e {
            RunError::Config(_) => CONFIG,
            RunError::Runtime(_) => FAILURE,
            RunError::Daemon(e) => daemon(e),
        },
    }
}

fn bench(e: &BenchError) -> u8 {
    use crate::bench::latency::LatencyError;
    use crate::bench::transitions::TransitionsError;
    match e {
        BenchError::Usage(_)
        | BenchError::Latency(LatencyError::Invalid(_))
        | BenchError::SoakSetup(_)
        | BenchError::Soak(RealtimeError::Speedup(_) | RealtimeError::Invalid(_)) => USAGE,
        BenchError::Transitions(TransitionsError::Invalid(_)) => USAGE,
        BenchError::Data(e) => calibrate(e),
        BenchError::Latency(_)
        | BenchError::Soak(_)
        | BenchError::Transitions(_)
        | BenchError::Json(_)
        | BenchError::Stdout(_) => FAILURE,
    }
}

fn probe(e: &ProbeError) -> u8 {
    match e {
        ProbeError::Config(_) | ProbeError::Channels => CONFIG,
        ProbeError::Open(_) | ProbeError::NoAnswer { .. } | ProbeError::NoReading { .. } => {
            UNAVAILABLE
        }
        ProbeError::Closed(_) => FAILURE,
    }
}

fn sim(e: &SimError) -> u8 {
    match e {
        SimError::Settings(_) => CONFIG,
        SimError::Usage(_)
        | SimError::Scenario(_)
        | SimError::Realtime(RealtimeError::Scenario(_) | RealtimeError::Speedup(_)) => USAGE,
        SimError::Listen(_) | SimError::Signing(_) | SimError::Realtime(_) => UNAVAILABLE,
        SimError::Endpoint(_)
        | SimError::Runtime(_)
        | SimError::Csv(_)
        | SimError::Plot(_)
        | SimError::Json(_)
        | SimError::Stdout(_) => FAILURE,
    }
}

fn calibrate(e: &CalibrateError) -> u8 {
    match e {
        CalibrateError::Log(LogError::Unreadable { .. }) => NOINPUT,
        CalibrateError::Flight(f) if f.is_unreadable() => NOINPUT,
        CalibrateError::Flight(FlightError::Usage(_)) => USAGE,
        CalibrateError::Flight(_) => DATAERR,
        CalibrateError::Log(_)
        | CalibrateError::NotInvertible { .. }
        | CalibrateError::InvalidResult { .. } => DATAERR,
        CalibrateError::Base { .. } | CalibrateError::Profile { .. } => CONFIG,
        CalibrateError::Write { .. } => CANTCREAT,
        CalibrateError::Usage(_) => USAGE,
    }
}

fn replay(e: &ReplayCmdError) -> u8 {
    match e {
        ReplayCmdError::Log(l) if l.is_unreadable() => NOINPUT,
        ReplayCmdError::Log(crate::replay::ReplayError::Usage(_)) | ReplayCmdError::Usage(_) => {
            USAGE
        }
        ReplayCmdError::Log(_) => DATAERR,
        ReplayCmdError::Config(_) | ReplayCmdError::Profile { .. } => CONFIG,
        ReplayCmdError::Write { .. } => CANTCREAT,
        ReplayCmdError::Json(_) | ReplayCmdError::Stdout(_) => FAILURE,
    }
}

fn monitor(e: &MonitorError) -> u8 {
    match e {
        MonitorError::Open { .. } => UNAVAILABLE,
        MonitorError::Table(_) => USAGE,
        MonitorError::Csv { .. } | MonitorError::Stdout(_) | MonitorError::Start(_) => FAILURE,
    }
}

fn preflight(e: &PreflightCmdError) -> u8 {
    match e {
        PreflightCmdError::NotReady { .. } => NOT_READY,
        PreflightCmdError::Config(_) => CONFIG,
        // The endpoint, no autopilot on it, the signing key.
        PreflightCmdError::Session(_) => UNAVAILABLE,
        PreflightCmdError::Write { .. } => CANTCREAT,
        PreflightCmdError::Start(_) | PreflightCmdError::Stdout(_) => FAILURE,
    }
}

fn daemon(e: &DaemonError) -> u8 {
    match e {
        // The state directory, its writer, the signature timestamp file.
        DaemonError::StateDir { .. }
        | DaemonError::StateWriter(_)
        | DaemonError::SigningClock(_) => CANTCREAT,
        DaemonError::Bus(_)
        | DaemonError::AdcSettings(_)
        | DaemonError::SamplerThread(_)
        | DaemonError::NoSimulatedPack
        | DaemonError::Endpoint(_)
        | DaemonError::SigningKey(_)
        | DaemonError::Thread(_)
        | DaemonError::ThreadLost => UNAVAILABLE,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::monitor::MonitorCmdError;
    use crate::monitor::table::TableError;

    fn calibrate_code(source: CalibrateError) -> u8 {
        code(&CliError::Calibrate(CalibrateCmdError::Failed {
            what: "calibrate ocv",
            source,
        }))
    }

    #[test]
    fn calibration_errors_get_their_sysexits_codes() {
        let unreadable = LogError::Unreadable {
            path: "log.csv".into(),
            error: std::io::Error::from(std::io::ErrorKind::NotFound),
        };
        assert_eq!(calibrate_code(unreadable.into()), NOINPUT);
        let unusable = LogError::Empty {
            path: "log.csv".into(),
        };
        assert_eq!(calibrate_code(unusable.into()), DATAERR);
        let not_invertible = CalibrateError::NotInvertible {
            path: "log.csv".into(),
            detail: "flat".into(),
        };
        assert_eq!(calibrate_code(not_invertible), DATAERR);
        let base = CalibrateError::Base {
            base: "nope".into(),
            message: "no such profile".into(),
        };
        assert_eq!(calibrate_code(base), CONFIG);
        let write = CalibrateError::Write {
            path: "out.toml".into(),
            message: "read-only".into(),
        };
        assert_eq!(calibrate_code(write), CANTCREAT);
        assert_eq!(
            calibrate_code(CalibrateError::Usage("--knots".into())),
            USAGE
        );
        let profile = CalibrateError::Profile {
            name: "nope".into(),
            message: "no such profile".into(),
        };
        assert_eq!(calibrate_code(profile), CONFIG);
    }

    #[test]
    fn flight_calibration_errors_get_their_codes() {
        let flight = |e: FlightError| calibrate_code(e.into());
        let gone = FlightError::Unreadable {
            path: "f.bin".into(),
            error: std::io::Error::from(std::io::ErrorKind::NotFound),
        };
        assert_eq!(flight(gone), NOINPUT);
        let missing = FlightError::Missing {
            path: "f.bin".into(),
            what: vec!["throttle: no RCOU message".into()],
        };
        assert_eq!(flight(missing), DATAERR);
        let none = FlightError::NoHover {
            detail: "f.bin: all on the ground".into(),
        };
        assert_eq!(flight(none), DATAERR);
        assert_eq!(flight(FlightError::Usage("--bin-pct".into())), USAGE);
    }

    #[test]
    fn replay_errors_get_their_codes() {
        use crate::replay::ReplayError;
        let replay = |e| code(&CliError::Replay(e));
        let unreadable = ReplayError::Unreadable {
            path: "f.log".into(),
            error: std::io::Error::from(std::io::ErrorKind::NotFound),
        };
        assert_eq!(replay(unreadable.into()), NOINPUT);
        let unknown = ReplayError::UnknownFormat {
            path: "f.dat".into(),
            what: "binary".into(),
        };
        assert_eq!(replay(unknown.into()), DATAERR);
        let profile = ReplayCmdError::Profile {
            name: "x".into(),
            message: "no".into(),
        };
        assert_eq!(replay(profile), CONFIG);
        assert_eq!(replay(ReplayCmdError::Usage("--rest-s".into())), USAGE);
    }

    #[test]
    fn monitor_errors_get_their_codes() {
        let monitor = |e| code(&CliError::Monitor(MonitorCmdError(e)));
        let open = MonitorError::Open {
            endpoint: "udpin:0.0.0.0:1".into(),
            reason: "in use".into(),
        };
        assert_eq!(monitor(open), UNAVAILABLE);
        assert_eq!(monitor(TableError::BadStaleLimit(-1.0).into()), USAGE);
        let start = MonitorError::Start(std::io::Error::other("no signals"));
        assert_eq!(monitor(start), FAILURE);
    }

    #[test]
    fn a_state_directory_it_cannot_write_is_73_other_daemon_errors_69() {
        let daemon = |e| code(&CliError::Run(RunError::Daemon(e)));
        let read_only = DaemonError::StateDir {
            dir: "/var/lib/socpilot".into(),
            file: "/var/lib/socpilot/state.json".into(),
            source: std::io::Error::from(std::io::ErrorKind::PermissionDenied),
        };
        assert_eq!(daemon(read_only), CANTCREAT);
        let writer = DaemonError::StateWriter(std::io::Error::other("no threads"));
        assert_eq!(daemon(writer), CANTCREAT);
        assert_eq!(daemon(DaemonError::NoSimulatedPack), UNAVAILABLE);
        assert_eq!(daemon(DaemonError::ThreadLost), UNAVAILABLE);
    }

    #[test]
    fn preflight_errors_get_their_codes() {
        use crate::preflight::SessionError;
        let preflight = |e| code(&CliError::Preflight(e));
        assert_eq!(
            preflight(PreflightCmdError::NotReady { errors: 2 }),
            NOT_READY
        );
        let unheard = SessionError::NoAutopilot {
            endpoint: "udpout:127.0.0.1:1".into(),
            seconds: 10.0,
            detail: String::new(),
        };
        assert_eq!(preflight(unheard.into()), UNAVAILABLE);
        let write = PreflightCmdError::Write {
            path: "out.param".into(),
            source: std::io::Error::from(std::io::ErrorKind::PermissionDenied),
        };
        assert_eq!(preflight(write), CANTCREAT);
        let config = crate::config::ConfigError::Read {
            path: "c.toml".into(),
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
        };
        assert_eq!(preflight(PreflightCmdError::Config(config)), CONFIG);
    }

    #[test]
    fn bad_flags_are_usage_errors() {
        let sim = code(&CliError::Sim(SimError::Usage("--gust-ms".into())));
        assert_eq!(sim, USAGE);
        let bench = code(&CliError::Bench(BenchError::Usage("--rate-hz".into())));
        assert_eq!(bench, USAGE);
        let speedup = SimError::Realtime(RealtimeError::Speedup(500.0));
        assert_eq!(code(&CliError::Sim(speedup)), USAGE);
        let io = SimError::Realtime(RealtimeError::Io(std::io::Error::other("no socket")));
        assert_eq!(code(&CliError::Sim(io)), UNAVAILABLE);
    }
}
