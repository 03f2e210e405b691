//! `socpilot run`: the companion service. It samples the pack, drives the
//! pipeline, tracks the autopilot, sends telemetry and the thrust command,
//! and keeps the estimator's state across restarts.
//!
//! One task owns all the state and reacts to events (samples from the
//! sampler thread, MAVLink messages from the link tasks, timers, shutdown),
//! so nothing is shared behind locks and every decision is made in one
//! place, in order. Whatever the event, it first takes the samples the
//! sampler has queued, so it always acts on the data as of now; the
//! sampler wakes it for samples only in batches, or at once when the data
//! go bad (see [`SamplerEvents`]).

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, MavSeverity};
use tokio::sync::mpsc;

use crate::battery::estimator::{ChargeState, Estimate, Faults};
use crate::config::SensorSource;
use crate::config::Settings;
use crate::control::ThrustMode;
use crate::daemon::state;
use crate::hw::clock::{Clock, ManualClock, MonotonicClock};
use crate::hw::sampler::{Sampler, SamplerEvent, SamplerEvents};
use crate::link::endpoint::{EndpointSpec, Link, LinkHandle, LinkOptions};
use crate::link::ids::{ComponentId, Identity, SystemId};
use crate::link::messages::{
    self, AttitudeHold, CommandContext, CopterMode, MessageInterval, ParamId, params,
};
use crate::link::telemetry::{self, BatteryReport, ComponentKind, DataHealth, StatusTextIds};
use crate::link::tracker::{AutopilotTracker, Flavour, TrackerConfig, TrackerEvent};
use crate::pipeline::{AltitudeInput, Engagement, Pipeline, TickInputs};
use crate::sample::Sample;
use crate::sim::ad7997::SimAd7997;
use crate::units::Seconds;

/// What the service runs on besides its configuration. The default is the
/// real thing: wall-speed monotonic clock, the configured sensor, the
/// state file. The real-time SITL and the benchmarks run the same service
/// on a faster clock, on the simulated chip their world drives, and watch
/// what it decides.
#[derive(Default)]
pub struct Runtime {
    /// The service's clock (default: wall speed from the start). Every
    /// period and timeout the service keeps is measured on it.
    pub clock: Option<MonotonicClock>,
    /// With `sensor.source = "sim"`: read this chip (whose pack a
    /// simulated world drives) instead of a pack of the service's own.
    pub sim_chip: Option<SimAd7997<Arc<ManualClock>>>,
    /// Told what the service decides and sends.
    pub observer: Option<mpsc::UnboundedSender<Observation>>,
    /// Keep no state file, whatever the configuration and environment say
    /// (a simulated pack must not overwrite a real one's state). A
    /// signing timestamp file is kept only if configured explicitly.
    pub ephemeral: bool,
    /// The wall clock signature timestamps follow (default: the system's),
    /// so tests can step it back as NTP would.
    pub wall_clock: Option<crate::link::sign_clock::WallClock>,
}

/// What an observer of the service learns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Observation {
    /// A control tick: the estimate, the gain and whether the override is
    /// engaged, at service time `t`, with what the gates saw of the data:
    /// the newest usable sample's time and whether the data were fresh and
    /// valid (so a fault campaign can time the stop from the moment the
    /// data went bad).
    Tick {
        t: Seconds,
        estimate: Estimate,
        kb: f64,
        engaged: bool,
        last_good_sample: Option<Seconds>,
        data_fresh: bool,
    },
    /// A BATTERY_STATUS handed to the link at `sent_at`, made from the
    /// newest usable sample, taken at `sample_t`.
    BatteryStatus {
        sent_at: Seconds,
        sample_t: Option<Seconds>,
    },
    /// A COMMAND_LONG addressed to socpilot from `from`: `Some(result)` as
    /// acknowledged, `None` when ignored because that system may not
    /// command socpilot.
    Command {
        from: MavHeader,
        command: MavCmd,
        result: Option<MavResult>,
    },
    /// An endpoint's rejected-input counters changed (checked once a
    /// second): unsigned, wrongly signed, replayed frames and the rest.
    LinkRejected {
        endpoint: usize,
        rejected: crate::link::endpoint::Rejected,
    },
    /// A message addressed to socpilot from a system not allowed to
    /// command it was ignored (no COMMAND_ACK); `total` so far.
    CommandRefused { system: u32, total: u64 },
}

/// Why the daemon could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error("{0}")]
    Sensor(String),
    #[error("{0}")]
    Link(String),
    #[error("{0}")]
    Signing(String),
    /// The state directory (state file, signing timestamps) cannot be
    /// written.
    #[error("{0}")]
    State(String),
    /// The service's own thread could not start or ended without a result.
    #[error("the service thread: {0}")]
    Thread(String),
}

impl DaemonError {
    /// sysexits-style exit code: 69 (unavailable) for devices and links,
    /// 73 (cannot create) for a state directory it cannot write.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::State(_) => 73,
            _ => 69,
        }
    }
}

/// Fails at start-up, naming the directory, when the state file could not
/// be saved there later: better a clear refusal now than a warning at
/// every save and a SOC lost at the next restart.
fn check_state_dir(state_file: &std::path::Path) -> Result<(), DaemonError> {
    let dir = match state_file.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => std::path::Path::new("."),
    };
    // access(2), not a probe file: a kill at start-up must leave nothing.
    let writable = std::ffi::CString::new(dir.as_os_str().as_encoded_bytes())
        .map_err(|_| std::io::Error::from(std::io::ErrorKind::InvalidInput))
        .and_then(|c| {
            // SAFETY: access(2) reads the NUL-terminated path only.
            if unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } == 0 {
                Ok(())
            } else {
                Err(std::io::Error::last_os_error())
            }
        });
    writable.map_err(|e| {
        DaemonError::State(format!(
            "{}: the state directory is not writable ({e}); the state file {} could not be saved",
            dir.display(),
            state_file.display()
        ))
    })
}

/// Where samples reach the service from.
enum SampleFeed {
    /// The sampler thread (real or simulated chip); dropping the handle
    /// stops the thread.
    Thread {
        events: SamplerEvents,
        _sampler: Box<dyn std::any::Any + Send>,
    },
    /// The autopilot's SYS_STATUS (sensor.source = "mavlink").
    Autopilot,
}

/// Longest a usable sample waits in the sampler's queue, on the service's
/// clock. Every wake-up of the service drains the queue first, and the
/// control timer wakes it at `thrust.rate_hz` (2 Hz at the least), so this
/// only backs that up; invalid samples and stale data skip the queue. At
/// 512 Hz half the 1024-event queue (when the sampler hands over anyway)
/// is a second.
const SAMPLE_BATCH_S: f64 = 0.5;

impl SampleFeed {
    /// Waits until the sampler hands samples over (never, for the
    /// autopilot's SYS_STATUS, which arrives as messages). Borrows only the
    /// queue, so the service's future stays `Send`.
    fn handed_off(&self) -> impl Future<Output = ()> + Send + '_ {
        let events = match self {
            Self::Thread { events, .. } => Some(events),
            Self::Autopilot => None,
        };
        async move {
            match events {
                Some(events) => events.handed_off().await,
                None => std::future::pending().await,
            }
        }
    }

    /// Gives the service every sample queued so far, in order. False when
    /// the sampler thread has ended.
    fn drain(&mut self, svc: &mut Service) -> bool {
        let Self::Thread { events, .. } = self else {
            return true;
        };
        loop {
            match events.try_recv() {
                Ok(SamplerEvent::Sample { sample, .. }) => svc.on_sample(&sample),
                Ok(SamplerEvent::Stale { .. }) => {
                    svc.statustext(MavSeverity::MAV_SEVERITY_ERROR, "battery sensor data stale")
                }
                Ok(SamplerEvent::Recovered { outage_s, .. }) => svc.statustext(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    &format!("battery sensor back after {outage_s:.1} s"),
                ),
                Err(tokio::sync::mpsc::error::TryRecvError::Empty) => return true,
                Err(tokio::sync::mpsc::error::TryRecvError::Disconnected) => return false,
            }
        }
    }
}

/// What woke the service's event loop.
enum Wake {
    Shutdown,
    Samples,
    Message(Option<Box<crate::link::endpoint::Received>>),
    Control,
    Battery,
    Heartbeat,
    Save,
    Watchdog,
}

/// The sampler on `bus`, on its own thread.
fn spawn_sampler<I2C>(
    bus: I2C,
    settings: &Settings,
    clock: MonotonicClock,
) -> Result<SampleFeed, DaemonError>
where
    I2C: embedded_hal::i2c::I2c + Send + 'static,
{
    let c = &settings.config;
    let sampler = Sampler::new(bus, &c.adc, &c.sampling, settings.profile.cells(), clock)
        .map_err(|e| DaemonError::Sensor(format!("invalid ADC settings: {e}")))?;
    let (handle, rx) = crate::hw::sampler::spawn(sampler, 1024, SAMPLE_BATCH_S)
        .map_err(|e| DaemonError::Sensor(format!("cannot start the sampler: {e}")))?;
    Ok(SampleFeed::Thread {
        events: rx,
        _sampler: Box::new(handle),
    })
}

fn open_samples(
    settings: &Settings,
    clock: MonotonicClock,
    sim_chip: Option<SimAd7997<Arc<ManualClock>>>,
) -> Result<SampleFeed, DaemonError> {
    let c = &settings.config;
    match (c.sensor.source, sim_chip) {
        (SensorSource::Sim, Some(chip)) => spawn_sampler(chip, settings, clock),
        (SensorSource::Ad7997, _) => {
            let bus = crate::hw::linux::LinuxI2c::open(&c.adc.bus)
                .map_err(|e| DaemonError::Sensor(e.to_string()))?;
            spawn_sampler(bus, settings, clock)
        }
        (SensorSource::Sim, None) => {
            use crate::bench::accuracy::LoadProfile;
            use crate::sim::ad7997::{SimAd7997, SimPack, sensor_chain};
            // A hover-like load on the simulated pack, so a bench-top run
            // of the service has something to estimate.
            let phases = [0.3, 1.7, 4.1];
            let load = Box::new(move |t: f64| {
                if t < 10.0 {
                    0.0
                } else {
                    LoadProfile::Hover.current_a(t - 10.0, &phases)
                }
            });
            let pack = SimPack::new(
                &settings.profile,
                crate::battery::model::Mismatch::DEFAULT_TRUTH,
                1.0,
                clock.now(),
                load,
            );
            let chain = sensor_chain(&c.adc, &crate::sim::sensors::SensorModel::benchmark());
            let (chip, _control) = SimAd7997::new(&c.adc, chain, pack, clock, 1);
            spawn_sampler(chip, settings, clock)
        }
        (SensorSource::Mavlink, _) => Ok(SampleFeed::Autopilot),
    }
}

/// The service's state between events.
struct Service {
    settings: Settings,
    clock: MonotonicClock,
    pipeline: Pipeline,
    tracker: AutopilotTracker,
    link: LinkHandle,
    companion: Identity,
    battery: Identity,
    autopilot: Identity,
    ctx: CommandContext,
    started: Seconds,
    last_charge_state: ChargeState,
    last_faults: Faults,
    last_engagement: Engagement,
    hover_param_original: Option<f32>,
    double_compensation: Option<String>,
    setpoint_m: Option<f64>,
    /// The altitude a ground station asked for (MAV_CMD_DO_CHANGE_ALTITUDE);
    /// forgotten on disarm, so no target from an earlier flight is flown.
    altitude_target_m: Option<f64>,
    observer: Option<mpsc::UnboundedSender<Observation>>,
    last_good_sample: Option<Seconds>,
    samples_since_watchdog: u64,
    ready_sent: bool,
    resumed: bool,
    state_file: Option<std::path::PathBuf>,
    /// Writes `state_file` off the event loop.
    saver: Option<crate::daemon::saver::Saver>,
    text_ids: StatusTextIds,
    last_sample_valid: bool,
    policy: crate::daemon::authority::CommandPolicy,
    refusals: crate::daemon::authority::Refusals,
    /// Each endpoint's rejected counters when last looked at.
    last_rejected: Vec<crate::link::endpoint::Rejected>,
    /// When rejected signed traffic was last logged.
    last_rejection_log: Option<Seconds>,
    /// Refusals counted since the last log line (logged at shutdown too).
    unlogged_rejections: bool,
}

impl Service {
    /// The service's state before its first event, talking through `link`.
    /// `settings` as [`apply_stale_limit`] left them.
    fn new(
        settings: Settings,
        clock: MonotonicClock,
        link: LinkHandle,
        observer: Option<mpsc::UnboundedSender<Observation>>,
        state_file: Option<(std::path::PathBuf, crate::daemon::saver::Saver)>,
    ) -> Self {
        let c = &settings.config;
        let (state_file, saver) = state_file.unzip();
        let system = SystemId(c.mavlink.system_id);
        let autopilot = Identity::new(system, ComponentId(c.mavlink.autopilot_component));
        let mut tracker_cfg = TrackerConfig::new(system);
        tracker_cfg.autopilot = autopilot;
        tracker_cfg.heartbeat_timeout = Seconds(c.mavlink.heartbeat_timeout_ms as f64 / 1000.0);
        Service {
            pipeline: Pipeline::new(&settings),
            tracker: AutopilotTracker::new(tracker_cfg),
            link,
            companion: Identity::new(system, ComponentId::ONBOARD_COMPUTER),
            battery: Identity::new(system, ComponentId::BATTERY),
            autopilot,
            ctx: CommandContext {
                target: autopilot,
                hover_param: params::MOT_THST_HOVER,
                time_boot_ms: 0,
                attitude: AttitudeHold::ZeroRates,
            },
            started: clock.now(),
            last_charge_state: ChargeState::Unknown,
            last_faults: Faults::empty(),
            last_engagement: Engagement::Released(crate::pipeline::ReleaseReason::Starting),
            hover_param_original: None,
            double_compensation: None,
            setpoint_m: None,
            altitude_target_m: None,
            observer,
            last_good_sample: None,
            samples_since_watchdog: 0,
            ready_sent: false,
            resumed: false,
            state_file,
            saver,
            text_ids: StatusTextIds::default(),
            last_sample_valid: false,
            policy: crate::daemon::authority::CommandPolicy::new(
                system,
                &c.mavlink.command_systems,
            ),
            refusals: crate::daemon::authority::Refusals::default(),
            last_rejected: Vec::new(),
            last_rejection_log: None,
            unlogged_rejections: false,
            clock,
            settings,
        }
    }

    fn now(&self) -> Seconds {
        self.clock.now()
    }

    fn time_boot_ms(&self) -> u32 {
        let ms = (self.now().0 - self.started.0) * 1000.0;
        if ms.is_finite() && ms > 0.0 {
            ms.min(f64::from(u32::MAX)) as u32
        } else {
            0
        }
    }

    fn observe(&self, o: Observation) {
        if let Some(tx) = &self.observer {
            let _ = tx.send(o);
        }
    }

    fn send_from(&self, who: Identity, msg: &MavMessage) {
        let mut header = who.header();
        header.sequence = 0;
        self.link.send(&header, msg);
    }

    fn statustext(&mut self, severity: MavSeverity, text: &str) {
        tracing::info!(%text, "STATUSTEXT");
        for m in telemetry::status_text(&mut self.text_ids, severity, &format!("socpilot: {text}"))
        {
            self.send_from(self.companion, &m);
        }
    }

    fn on_sample(&mut self, sample: &Sample) {
        self.last_sample_valid = sample.is_usable();
        if sample.is_usable() {
            self.last_good_sample = Some(sample.t);
            self.samples_since_watchdog += 1;
            if !self.resumed {
                self.try_resume(sample);
            }
        }
        self.pipeline.on_sample(sample);
    }

    /// The first good sample decides whether the saved state may be
    /// resumed: a recent state whose SOC agrees with a rested voltage.
    fn try_resume(&mut self, sample: &Sample) {
        self.resumed = true;
        let p = &self.settings.config.persistence;
        let Some(path) = &self.state_file else { return };
        let saved = match state::load(path) {
            Ok(Some(s)) => s,
            Ok(None) => return,
            Err(e) => {
                tracing::warn!(error = %e, "ignoring the saved state");
                return;
            }
        };
        // A pack at rest when the service starts reads its OCV directly.
        let rested = (sample.amps.0.abs() < self.settings.config.estimator.rest_current_a)
            .then_some(sample.volts);
        let boot_id = state::read_boot_id();
        let ctx = state::ResumeContext {
            profile: &self.settings.profile,
            now_wall_unix_s: wall_unix_s(),
            boot_id: boot_id.as_deref(),
            now_boottime_s: state::read_boottime_s(),
            rested_voltage: rested,
        };
        match state::decide_resume(&saved, &ctx, &p.resume_policy()) {
            state::ResumeDecision::Resume { age } => {
                let estimator = self.pipeline.estimator_mut();
                let resumed = match age {
                    // Same boot: the charge drawn since the save is
                    // counted across the gap.
                    state::StateAge::Known(gap) => {
                        estimator.resume_across(&saved.estimator, sample, gap)
                    }
                    _ => estimator.resume(&saved.estimator),
                };
                match resumed {
                    Ok(()) => tracing::info!(%age, "resumed the saved estimator state"),
                    Err(e) => tracing::warn!(error = %e, "saved state not usable"),
                }
            }
            state::ResumeDecision::Reinitialise(reason) => {
                tracing::info!(%reason, "not resuming the saved state; starting from OCV");
            }
        }
    }

    fn save_state(&self) {
        let Some(saver) = &self.saver else {
            return;
        };
        if !self.resumed {
            // No usable sample yet, so the saved state has not been
            // considered for resuming: writing this fresh estimator now
            // would destroy it (the save timer's first tick is at start,
            // and with the autopilot as the sensor the first sample can be
            // a second away; a second kill inside that second lost SOC).
            return;
        }
        let s = state::PersistedState::new(
            &self.settings.profile,
            self.pipeline.estimator(),
            wall_unix_s(),
            state::read_boot_id(),
        )
        .with_boottime(state::read_boottime_s());
        saver.save(s);
    }

    /// Waits until the last state handed to the writer is on disk.
    fn flush_state(&self) {
        if let Some(saver) = &self.saver {
            saver.flush();
        }
    }

    /// Whether `msg` is addressed to one of socpilot's components (or to
    /// every component of its system).
    fn addressed_to_us(&self, msg: &MavMessage) -> bool {
        use mavlink::Message;
        msg.target_system_id() == Some(self.companion.system.get())
            && msg.target_component_id().is_some_and(|c| {
                c == 0
                    || c == ComponentId::ONBOARD_COMPUTER.get()
                    || c == ComponentId::BATTERY.get()
            })
    }

    fn on_message(&mut self, header: &MavHeader, msg: &MavMessage) {
        use mavlink::Message;
        let now = self.now();
        if self.addressed_to_us(msg) && !self.policy.allows(header.system_id) {
            if let Some(r) = self.refusals.note(
                now,
                header.system_id,
                header.component_id,
                msg.message_name(),
            ) {
                tracing::warn!(
                    system = r.system,
                    component = r.component,
                    message = r.message,
                    refused = r.since_last,
                    total = r.total,
                    "ignored a message from a system not allowed to command socpilot \
                     (not in mavlink.command_systems); no reply sent"
                );
            }
            self.observe(Observation::CommandRefused {
                system: header.system_id,
                total: self.refusals.total(),
            });
            if let MavMessage::COMMAND_LONG(c) = msg {
                self.observe(Observation::Command {
                    from: *header,
                    command: c.command,
                    result: None,
                });
            }
            return;
        }
        for ev in self.tracker.update(now, header, msg) {
            match ev {
                TrackerEvent::Connected(flavour) => self.on_autopilot_connected(flavour),
                TrackerEvent::Rebooted => {
                    tracing::warn!("autopilot rebooted");
                    self.on_autopilot_connected(
                        self.tracker.flavour().unwrap_or(Flavour::ArduPilot),
                    );
                }
                TrackerEvent::Param { id, value } => self.on_param(&id, value),
                _ => {}
            }
        }
        if let MavMessage::SYS_STATUS(s) = msg
            && self.settings.config.sensor.source == SensorSource::Mavlink
            && Identity::of_sender(header) == Some(self.autopilot)
        {
            let volts = f64::from(s.voltage_battery) / 1000.0;
            let amps = f64::from(s.current_battery) / 100.0;
            let mut sample = Sample::new(now, crate::units::Volts(volts), crate::units::Amps(amps));
            if s.voltage_battery == u16::MAX || s.current_battery < 0 {
                sample.validity = Err(crate::sample::InvalidReason::NotFinite);
            }
            self.on_sample(&sample);
        }
        match msg {
            MavMessage::COMMAND_LONG(c) => self.on_command(header, c),
            MavMessage::COMMAND_INT(c) => self.on_command(header, &command_int_as_long(c)),
            _ => {}
        }
    }

    fn on_command(&mut self, header: &MavHeader, c: &mavlink::dialects::common::COMMAND_LONG_DATA) {
        let ours = c.target_system == self.companion.system.get()
            && (c.target_component == ComponentId::ONBOARD_COMPUTER.get()
                || c.target_component == ComponentId::BATTERY.get());
        if !ours {
            return;
        }
        // Only allowed senders get here (on_message).
        let result = match c.command {
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = c.param1 as u32;
                match id {
                    147 => {
                        self.send_battery_status();
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    372 => {
                        self.send_battery_info();
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    _ => MavResult::MAV_RESULT_UNSUPPORTED,
                }
            }
            MavCmd::MAV_CMD_DO_CHANGE_ALTITUDE => self.on_change_altitude(c.param1, c.param2),
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        self.observe(Observation::Command {
            from: *header,
            command: c.command,
            result: Some(result),
        });
        let ack = MavMessage::COMMAND_ACK(mavlink::dialects::common::COMMAND_ACK_DATA {
            command: c.command,
            result,
            target_system: u8::try_from(header.system_id).unwrap_or(0),
            target_component: header.component_id,
            ..Default::default()
        });
        self.send_from(
            Identity::new(self.companion.system, ComponentId(c.target_component)),
            &ack,
        );
    }

    /// A ground station's altitude target for set-point mode: relative to
    /// home (the frame of GLOBAL_POSITION_INT's relative_alt, which the
    /// altitude loop flies on), finite and in a sane range.
    fn on_change_altitude(&mut self, altitude_m: f32, frame: f32) -> MavResult {
        use mavlink::dialects::common::MavFrame;
        if self.settings.config.thrust.mode != ThrustMode::Setpoint {
            return MavResult::MAV_RESULT_UNSUPPORTED;
        }
        // MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6) is its deprecated synonym.
        let relative = [MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT as u8, 6];
        let frame_ok = frame.is_finite() && frame >= 0.0 && relative.contains(&(frame as u8));
        let altitude = f64::from(altitude_m);
        if !frame_ok || !altitude.is_finite() || !ALTITUDE_TARGET_RANGE_M.contains(&altitude) {
            tracing::warn!(altitude_m, frame, "altitude target refused");
            return MavResult::MAV_RESULT_DENIED;
        }
        tracing::info!(altitude_m, "altitude target");
        self.altitude_target_m = Some(altitude);
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// Asks for what the output mode needs, and checks for the
    /// autopilot's own sag compensation.
    fn on_autopilot_connected(&mut self, flavour: Flavour) {
        tracing::info!(?flavour, "autopilot connected");
        self.send_battery_info();
        let target = self.autopilot;
        if self.settings.config.sensor.source == SensorSource::Mavlink {
            // The autopilot's power module is the sensor: SYS_STATUS (id 1)
            // at 20 Hz, well inside the staleness limit.
            self.send_from(
                self.companion,
                &messages::set_message_interval(
                    target,
                    1,
                    MessageInterval::Every(Duration::from_millis(MAVLINK_SAMPLE_PERIOD_MS)),
                ),
            );
        }
        self.ctx.hover_param = match (&self.settings.config.thrust.feedforward.param_name, flavour)
        {
            (Some(name), _) => ParamId::new(name).unwrap_or(params::MOT_THST_HOVER),
            (None, Flavour::Px4) => params::MPC_THR_HOVER,
            _ => params::MOT_THST_HOVER,
        };
        let mut wanted = vec![
            params::MOT_BAT_VOLT_MAX,
            params::MC_BAT_SCALE_EN,
            params::MOT_HOVER_LEARN,
        ];
        if self.settings.config.thrust.mode == ThrustMode::Feedforward {
            wanted.push(self.ctx.hover_param);
        }
        for id in wanted {
            self.send_from(self.companion, &messages::param_request_read(target, &id));
        }
        if self.settings.config.thrust.mode == ThrustMode::Setpoint {
            // GLOBAL_POSITION_INT (33) at 50 Hz for eq. 15.
            let every = Duration::from_millis(20);
            self.send_from(
                self.companion,
                &messages::set_message_interval(target, 33, MessageInterval::Every(every)),
            );
            self.send_from(
                self.companion,
                &messages::set_message_interval(
                    target,
                    74,
                    MessageInterval::Every(Duration::from_millis(100)),
                ),
            );
        }
    }

    fn on_param(&mut self, id: &ParamId, value: f32) {
        let conflict = if *id == params::MOT_BAT_VOLT_MAX && value > 0.0 {
            Some(format!(
                "MOT_BAT_VOLT_MAX = {value}: the autopilot compensates sag itself"
            ))
        } else if *id == params::MC_BAT_SCALE_EN && value != 0.0 {
            Some("MC_BAT_SCALE_EN = 1: the autopilot scales thrust by voltage itself".to_string())
        } else {
            None
        };
        if *id == params::MOT_HOVER_LEARN
            && value != 0.0
            && self.settings.config.thrust.mode == ThrustMode::Feedforward
        {
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                "MOT_HOVER_LEARN is on: it fights the hover-thrust writes",
            );
        }
        if let Some(c) = conflict {
            if self.settings.config.thrust.mode != ThrustMode::Off
                && self.double_compensation.is_none()
            {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    &format!("{c}; thrust compensation refused (double compensation)"),
                );
            }
            self.double_compensation = Some(c);
        } else if (*id == params::MOT_BAT_VOLT_MAX || *id == params::MC_BAT_SCALE_EN)
            && self
                .double_compensation
                .as_deref()
                .is_some_and(|c| c.starts_with(id.as_str()))
        {
            self.double_compensation = None;
        }
        if *id == self.ctx.hover_param && self.hover_param_original.is_none() {
            self.hover_param_original = Some(value);
        }
    }

    fn required_mode(&self) -> Option<u32> {
        match self.settings.config.thrust.mode {
            ThrustMode::Setpoint => match self.tracker.flavour() {
                Some(Flavour::Px4) => Some(messages::PX4_OFFBOARD_CUSTOM_MODE),
                _ => Some(CopterMode::GuidedNoGps.custom_mode()),
            },
            _ => None,
        }
    }

    fn control_tick(&mut self) {
        let now = self.now();
        let mut pre = self.tracker.preconditions(now, self.required_mode());
        pre.compensation_conflict = self.double_compensation.is_some();
        let altitude = self.tracker.altitude(now, Seconds(0.5));
        if !pre.armed {
            self.altitude_target_m = None;
        }
        if self.settings.config.thrust.mode == ThrustMode::Setpoint {
            if let Some(target) = self.altitude_target_m {
                self.setpoint_m = Some(target);
            } else if !matches!(self.pipeline.engagement(), Engagement::Engaged) {
                // No target given: hold the altitude the vehicle had when
                // socpilot engaged.
                self.setpoint_m = altitude.map(|a| a.altitude_m);
            }
        }
        let inputs = TickInputs {
            now,
            preconditions: pre,
            altitude: match (altitude, self.setpoint_m) {
                (Some(a), Some(sp)) => Some(AltitudeInput {
                    setpoint_m: sp,
                    altitude_m: a.altitude_m,
                    climb_mps: a.climb_mps,
                }),
                _ => None,
            },
            current_output: match self.settings.config.thrust.mode {
                ThrustMode::Setpoint => self.tracker.throttle(now, Seconds(1.0)),
                ThrustMode::Feedforward => self
                    .tracker
                    .param(&self.ctx.hover_param)
                    .map(|p| f64::from(p.value)),
                _ => None,
            },
        };
        let out = self.pipeline.tick(&inputs);
        if out.changed {
            match out.engagement {
                Engagement::Engaged => self.statustext(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    &format!(
                        "thrust override started ({:?} mode)",
                        self.settings.config.thrust.mode
                    ),
                ),
                Engagement::Released(reason) => {
                    if matches!(self.last_engagement, Engagement::Engaged) {
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("thrust override stopped: {reason}"),
                        );
                        self.release_output();
                    }
                }
            }
            self.last_engagement = out.engagement;
        }
        if let Some(cmd) = out.command {
            self.ctx.time_boot_ms = self.time_boot_ms();
            match messages::command_message(&cmd, &self.ctx) {
                Ok(msg) => self.send_from(self.companion, &msg),
                Err(e) => tracing::warn!(error = %e, "cannot build the thrust command"),
            }
        }
        self.observe(Observation::Tick {
            t: now,
            estimate: out.estimate,
            kb: out.kb,
            engaged: matches!(out.engagement, Engagement::Engaged),
            last_good_sample: self.last_good_sample,
            data_fresh: self.data_health() == DataHealth::Fresh,
        });
        // Charge-state and fault transitions.
        let e = out.estimate;
        if e.charge_state != self.last_charge_state {
            if e.charge_state != ChargeState::Unknown {
                let severity = match e.charge_state {
                    ChargeState::Critical | ChargeState::Emergency => {
                        MavSeverity::MAV_SEVERITY_CRITICAL
                    }
                    ChargeState::Low => MavSeverity::MAV_SEVERITY_WARNING,
                    _ => MavSeverity::MAV_SEVERITY_INFO,
                };
                self.statustext(
                    severity,
                    &format!("battery {:?} at {:.0} %", e.charge_state, e.soc.0).to_lowercase(),
                );
            }
            self.last_charge_state = e.charge_state;
        }
        let new_faults = e.faults - self.last_faults;
        if !new_faults.is_empty() && !(new_faults - Faults::INVALID_SAMPLE).is_empty() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_ERROR,
                &format!("battery fault {new_faults:?}"),
            );
        }
        self.last_faults = e.faults;
    }

    /// Hands control back cleanly: the RC channel released, the hover
    /// parameter restored. Set-point mode simply stops streaming (the
    /// autopilot falls back after its guided timeout).
    fn release_output(&mut self) {
        match self.settings.config.thrust.mode {
            ThrustMode::Rc => {
                let ch = self.settings.config.thrust.rc.channel;
                match messages::rc_release(self.autopilot, ch) {
                    Ok(m) => self.send_from(self.companion, &m),
                    Err(e) => tracing::warn!(error = %e, "cannot build the RC release"),
                }
            }
            ThrustMode::Feedforward => {
                if let Some(v) = self.hover_param_original
                    && let Ok(m) = messages::param_set(self.autopilot, &self.ctx.hover_param, v)
                {
                    self.send_from(self.companion, &m);
                }
            }
            _ => {}
        }
    }

    /// How current the data behind BATTERY_STATUS are.
    fn data_health(&self) -> DataHealth {
        let limit = self.settings.config.safety.stale_after_ms as f64 / 1000.0;
        match self.last_good_sample {
            // A start-up grace of a few seconds before "no sample" is a fault.
            None if self.now().0 - self.started.0 < 5.0 => DataHealth::NoSample,
            None => DataHealth::Stale,
            Some(t) if self.now().0 - t.0 > limit => DataHealth::Stale,
            Some(_) if !self.last_sample_valid => DataHealth::Invalid,
            Some(_) => DataHealth::Fresh,
        }
    }

    fn send_battery_status(&self) {
        let e = self.pipeline.estimate();
        let report = BatteryReport {
            id: self.settings.config.mavlink.battery_id,
            estimate: e,
            profile: &self.settings.profile,
            cell_volts: None,
            data: self.data_health(),
        };
        let sent_at = self.now();
        self.send_from(self.battery, &telemetry::battery_status(&report));
        self.observe(Observation::BatteryStatus {
            sent_at,
            sample_t: self.last_good_sample,
        });
        self.send_from(
            self.companion,
            &telemetry::kb_value(self.time_boot_ms(), self.pipeline_kb()),
        );
    }

    fn send_battery_info(&self) {
        let info = telemetry::battery_info(
            self.settings.config.mavlink.battery_id,
            &self.settings.profile,
            None,
        );
        self.send_from(self.battery, &info);
    }

    fn pipeline_kb(&self) -> f64 {
        self.pipeline.kb()
    }

    /// Reports changes in the endpoints' rejected-input counters: to the
    /// observer, and in the log when signed traffic was refused (a peer
    /// with the wrong key, an attacker, a replay): the totals at the first
    /// refusal, then at most every 10 s, and at shutdown.
    fn check_rejections(&mut self, final_report: bool) {
        let now = self.now();
        let status = self.link.status();
        self.last_rejected
            .resize(status.len(), crate::link::endpoint::Rejected::default());
        for (i, st) in status.iter().enumerate() {
            let (old, new) = (self.last_rejected[i], st.rejected);
            if old == new {
                continue;
            }
            self.observe(Observation::LinkRejected {
                endpoint: i,
                rejected: new,
            });
            if (new.unsigned, new.bad_signature, new.replayed, new.mavlink1)
                != (old.unsigned, old.bad_signature, old.replayed, old.mavlink1)
            {
                self.unlogged_rejections = true;
            }
            self.last_rejected[i] = new;
        }
        let due = final_report
            || self
                .last_rejection_log
                .is_none_or(|t| now.0 - t.0 >= crate::daemon::authority::LOG_EVERY_S);
        if self.unlogged_rejections && due {
            self.last_rejection_log = Some(now);
            self.unlogged_rejections = false;
            for st in &status {
                let r = st.rejected;
                if r.unsigned + r.bad_signature + r.replayed + r.mavlink1 == 0 {
                    continue;
                }
                let endpoint = st.spec.to_string();
                tracing::warn!(
                    %endpoint,
                    unsigned = r.unsigned,
                    bad_signature = r.bad_signature,
                    replayed = r.replayed,
                    mavlink1 = r.mavlink1,
                    "MAVLink frames refused (totals): unsigned, wrongly signed or replayed"
                );
            }
        }
    }

    fn heartbeats(&mut self) {
        self.check_rejections(false);
        self.send_from(
            self.companion,
            &telemetry::heartbeat(ComponentKind::OnboardComputer),
        );
        self.send_from(self.battery, &telemetry::heartbeat(ComponentKind::Battery));
    }

    fn watchdog(&mut self) {
        let link_open = self.link.status().iter().any(|s| {
            matches!(
                s.state,
                crate::link::endpoint::LinkState::Connected
                    | crate::link::endpoint::LinkState::AwaitingPeer
            )
        });
        if !self.ready_sent && self.last_good_sample.is_some() && link_open {
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
            self.ready_sent = true;
            tracing::info!("ready: first good sample and an open link");
        }
        if self.samples_since_watchdog > 0 {
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
            self.samples_since_watchdog = 0;
        }
    }
}

/// A COMMAND_INT as the COMMAND_LONG with the same parameters (x and y
/// as plain numbers): the commands socpilot serves read only params 1–2.
fn command_int_as_long(
    c: &mavlink::dialects::common::COMMAND_INT_DATA,
) -> mavlink::dialects::common::COMMAND_LONG_DATA {
    mavlink::dialects::common::COMMAND_LONG_DATA {
        param1: c.param1,
        param2: c.param2,
        param3: c.param3,
        param4: c.param4,
        param5: c.x as f32,
        param6: c.y as f32,
        param7: c.z,
        command: c.command,
        target_system: c.target_system,
        target_component: c.target_component,
        confirmation: 0,
    }
}

/// Altitude targets a ground station may set, metres relative to home.
const ALTITUDE_TARGET_RANGE_M: std::ops::RangeInclusive<f64> = -500.0..=5000.0;

/// Longest wait between attempts to reopen a lost endpoint. A returning
/// autopilot must get the override back within 2 s (issue 7): a reopen at
/// most 0.5 s after the device or peer is back, plus its next 1 Hz
/// heartbeat, fits; the link's default 5 s does not. A failed open of a
/// missing serial device or a refused TCP connect costs next to nothing.
const LINK_RECONNECT_MAX: Duration = Duration::from_millis(500);

/// Period of the autopilot's SYS_STATUS when it is the sensor.
const MAVLINK_SAMPLE_PERIOD_MS: u64 = 50;

/// When the data count as stale: the configured limit, but at least five
/// periods of the autopilot's SYS_STATUS when that is the sensor (datagrams
/// arrive with jitter).
fn stale_limit_s(settings: &Settings) -> f64 {
    let configured = settings.config.safety.stale_after_ms as f64 / 1000.0;
    match settings.config.sensor.source {
        SensorSource::Mavlink => configured.max(5.0 * MAVLINK_SAMPLE_PERIOD_MS as f64 / 1000.0),
        _ => configured,
    }
}

/// One staleness limit for the pipeline's gate and the telemetry.
fn apply_stale_limit(settings: &mut Settings) {
    settings.config.safety.stale_after_ms = (stale_limit_s(settings) * 1000.0).round() as u64;
}

/// The link's signing time: from the timestamp file (configured, or beside
/// the state file), else from the wall clock alone, said loudly. Reports
/// an unset wall clock: harmless with a stored reservation, fatal to the
/// link (peers drop the frames) without one.
fn open_signing_clock(
    cfg: &crate::config::SigningConfig,
    state_file: Option<&std::path::Path>,
    ephemeral: bool,
    wall: crate::link::sign_clock::WallClock,
) -> Result<Arc<crate::link::sign_clock::SigningClock>, DaemonError> {
    use crate::link::sign_clock::SigningClock;
    let file = if ephemeral {
        cfg.timestamp_file.clone()
    } else {
        cfg.resolved_timestamp_file(state_file)
    };
    let clock = match &file {
        Some(path) => SigningClock::persistent(path, wall.clone())
            .map_err(|e| DaemonError::State(e.to_string()))?,
        None => {
            tracing::warn!(
                "no state directory: signature timestamps are not kept across restarts,                  so a restart with the wall clock behind reuses timestamps peers reject"
            );
            SigningClock::in_memory(wall.clone())
        }
    };
    if let Err(e) = crate::link::signing::check_signing_clock(wall()) {
        if clock.started_from() > 0 {
            tracing::info!(
                stored_unix_s = crate::link::signing::unix_s_of(clock.started_from()),
                "the wall clock was never set; signing continues from the stored timestamp"
            );
        } else {
            // Peers would drop every signed frame as a replay until the
            // clock is set (NTP, GPS time); say so loudly, keep running.
            tracing::error!(error = %e, "signing with a wall clock that was never set");
        }
    }
    if let Some(p) = clock.path() {
        tracing::info!(file = %p.display(), "signature timestamps kept");
    }
    Ok(Arc::new(clock))
}

/// Wall-clock seconds since 1970, only to judge a saved state's age.
fn wall_unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn interval(period: Duration) -> tokio::time::Interval {
    let mut i = tokio::time::interval(period);
    i.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    i
}

/// The async runtime [`run`] is meant for: one thread for the service, its
/// timers and every link, so each event costs one wake-up rather than a
/// worker's and then the service's (the sampler has its own thread, and
/// nothing on this one blocks for long).
pub fn new_runtime() -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
}

/// The service on a thread and a [`new_runtime`] of its own, as `socpilot
/// run` runs it, for the benchmark and the real-time simulator that run a
/// ground station or the world beside it: the service's timing is then
/// the daemon's, not that of a task sharing a pool with its peers.
pub struct ServiceThread {
    result: tokio::sync::oneshot::Receiver<Result<(), DaemonError>>,
}

impl ServiceThread {
    /// Starts [`run_in`] with `runtime` on a new thread; it runs until
    /// `shutdown` completes.
    pub fn spawn(
        settings: Settings,
        runtime: Runtime,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> Result<Self, DaemonError> {
        let (tx, result) = tokio::sync::oneshot::channel();
        let rt = new_runtime().map_err(|e| DaemonError::Thread(e.to_string()))?;
        std::thread::Builder::new()
            .name("socpilot-service".into())
            .spawn(move || {
                let r = rt.block_on(run_in(settings, runtime, shutdown));
                // Its sockets and tasks are gone before anyone hears it ended.
                drop(rt);
                let _ = tx.send(r);
            })
            .map_err(|e| DaemonError::Thread(e.to_string()))?;
        Ok(Self { result })
    }

    /// Waits until the service has ended and returns what it returned.
    /// Cancel-safe: a wait given up can be taken up again.
    pub async fn ended(&mut self) -> Result<(), DaemonError> {
        match (&mut self.result).await {
            Ok(r) => r,
            Err(_) => Err(DaemonError::Thread("ended without a result".into())),
        }
    }
}

/// Runs the service until `shutdown` completes; then releases the output,
/// saves the state and returns.
pub async fn run(
    settings: Settings,
    shutdown: impl Future<Output = ()>,
) -> Result<(), DaemonError> {
    run_in(settings, Runtime::default(), shutdown).await
}

/// As [`run`], on `runtime`'s clock, chip and observer.
pub async fn run_in(
    mut settings: Settings,
    runtime: Runtime,
    shutdown: impl Future<Output = ()>,
) -> Result<(), DaemonError> {
    apply_stale_limit(&mut settings);
    let c = &settings.config;
    let clock = runtime.clock.unwrap_or_default();
    let specs = c
        .mavlink
        .endpoints
        .iter()
        .map(|s| EndpointSpec::parse(s).map_err(|e| DaemonError::Link(e.to_string())))
        .collect::<Result<Vec<_>, _>>()?;
    let state_file = if runtime.ephemeral {
        None
    } else {
        c.persistence.resolved_state_file()
    };
    if let Some(f) = &state_file {
        check_state_dir(f)?;
    }
    let signing = match &c.mavlink.signing.key_file {
        Some(path) => Some(crate::link::endpoint::Signing {
            key: crate::link::signing::load_key(path)
                .map_err(|e| DaemonError::Signing(e.to_string()))?,
            link_id: c.mavlink.signing.link_id,
            enforce: c.mavlink.signing.enforce,
        }),
        None => None,
    };
    let signing_clock = match &signing {
        Some(_) => Some(open_signing_clock(
            &c.mavlink.signing,
            state_file.as_deref(),
            runtime.ephemeral,
            runtime
                .wall_clock
                .clone()
                .unwrap_or_else(crate::link::sign_clock::system_wall_clock),
        )?),
        None => None,
    };
    let mut feed = open_samples(&settings, clock, runtime.sim_chip)?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let (link, link_task) = Link::spawn(
        specs,
        LinkOptions {
            signing,
            reconnect_max: LINK_RECONNECT_MAX,
            signing_clock,
            udp_peer_systems: Some(
                std::iter::once(c.mavlink.system_id)
                    .chain(c.mavlink.command_systems.iter().copied())
                    .collect(),
            ),
            ..LinkOptions::default()
        },
        async move {
            let _ = stop_rx.await;
        },
    );
    let state_file = match state_file {
        Some(path) => {
            let saver = crate::daemon::saver::Saver::spawn(path.clone()).map_err(|e| {
                DaemonError::State(format!("cannot start the state writer thread: {e}"))
            })?;
            Some((path, saver))
        }
        None => None,
    };
    let mut svc = Service::new(settings.clone(), clock, link, runtime.observer, state_file);
    // Periods on the service's clock; systemd's watchdog is wall time.
    let mut control = interval(clock.wall(1.0 / c.thrust.rate_hz.max(1.0)));
    let mut battery = interval(clock.wall(1.0 / c.mavlink.battery_status_hz));
    let mut heartbeat = interval(clock.wall(1.0));
    let mut save = interval(clock.wall(c.persistence.save_interval_s));
    let watchdog_period = sd_notify::watchdog_enabled()
        .map(|d| d / 2)
        .unwrap_or(Duration::from_secs(1));
    let mut watchdog = interval(watchdog_period);
    tokio::pin!(shutdown);
    loop {
        let wake = tokio::select! {
            _ = &mut shutdown => Wake::Shutdown,
            _ = feed.handed_off() => Wake::Samples,
            rx = svc.link.recv() => Wake::Message(rx.map(Box::new)),
            _ = control.tick() => Wake::Control,
            _ = battery.tick() => Wake::Battery,
            _ = heartbeat.tick() => Wake::Heartbeat,
            _ = save.tick() => Wake::Save,
            _ = watchdog.tick() => Wake::Watchdog,
        };
        // Whatever woke it, the service first takes the samples queued
        // since, so it acts on the data as of now.
        if !feed.drain(&mut svc) {
            tracing::error!("the sampler thread stopped");
            break;
        }
        match wake {
            Wake::Shutdown => break,
            Wake::Samples => {}
            Wake::Message(Some(r)) => svc.on_message(&r.header, &r.msg),
            Wake::Message(None) => {}
            Wake::Control => svc.control_tick(),
            Wake::Battery => svc.send_battery_status(),
            Wake::Heartbeat => svc.heartbeats(),
            Wake::Save => svc.save_state(),
            Wake::Watchdog => svc.watchdog(),
        }
    }
    // Shutdown: hand control back, keep the state.
    if matches!(svc.pipeline.engagement(), Engagement::Engaged) {
        svc.statustext(
            MavSeverity::MAV_SEVERITY_NOTICE,
            "thrust override stopped: shutting down",
        );
        svc.release_output();
    }
    svc.save_state();
    svc.check_rejections(true);
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    // The last state on disk before the process may exit.
    svc.flush_state();
    // Give the link a moment to flush the last messages.
    tokio::time::sleep(Duration::from_millis(50)).await;
    let _ = stop_tx.send(());
    let _ = tokio::time::timeout(Duration::from_secs(2), link_task).await;
    drop(feed);
    Ok(())
}

/// The daemon's handling of incoming MAVLink bytes, without sockets: the
/// bytes go through an endpoint's own [`FrameReader`] (framing, MAVLink 1
/// rejection, signing checks, counts), and every accepted frame through the
/// service's own handlers (tracker, parameters, commands, SYS_STATUS as the
/// sensor), each followed by a control tick, as the daemon's event loop
/// interleaves them. The service is the real one, built as [`run_in`]
/// builds it, on a link with no endpoints, so its replies are encoded and
/// go nowhere; it keeps no state file. For the fuzz targets and property
/// tests: a panic here is a panic the daemon would have on the same bytes.
///
/// [`FrameReader`]: crate::link::endpoint::FrameReader
pub struct Harness {
    runtime: tokio::runtime::Runtime,
    svc: Service,
    verifier: Option<(
        std::sync::Mutex<crate::link::signing::Verifier>,
        Arc<crate::link::sign_clock::SigningClock>,
    )>,
    observations: mpsc::UnboundedReceiver<Observation>,
}

/// What one [`Harness::feed`] did, counted as an endpoint counts
/// ([`EndpointStatus`](crate::link::endpoint::EndpointStatus)).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Fed {
    /// Bytes the frame reader consumed (all of them).
    pub bytes_read: u64,
    /// Frames accepted and handed to the service.
    pub frames_in: u64,
    pub rejected: crate::link::endpoint::Rejected,
    /// The COMMAND_LONGs addressed to socpilot and what came of each.
    pub commands: Vec<Observation>,
    /// Control ticks in which the thrust override was engaged.
    pub engaged_ticks: u64,
}

impl Harness {
    /// A service on `settings` (as `socpilot run` would start with them),
    /// verifying signatures as the configured `signing` says.
    pub fn new(
        mut settings: Settings,
        signing: Option<crate::link::endpoint::Signing>,
    ) -> std::io::Result<Self> {
        let runtime = tokio::runtime::Builder::new_current_thread().build()?;
        let _entered = runtime.enter();
        apply_stale_limit(&mut settings);
        // The link's own kind of signing clock, in memory: the harness
        // keeps no files.
        let clock = Arc::new(crate::link::sign_clock::SigningClock::in_memory(
            crate::link::sign_clock::system_wall_clock(),
        ));
        let verifier = signing.as_ref().map(|s| {
            (
                std::sync::Mutex::new(crate::link::signing::Verifier::new(s)),
                clock.clone(),
            )
        });
        let (link, _supervisor) = Link::spawn(
            Vec::new(),
            LinkOptions {
                signing,
                signing_clock: Some(clock),
                ..LinkOptions::default()
            },
            std::future::pending(),
        );
        let (tx, observations) = mpsc::unbounded_channel();
        let svc = Service::new(settings, MonotonicClock::new(), link, Some(tx), None);
        Ok(Self {
            runtime,
            svc,
            verifier,
            observations,
        })
    }

    /// Runs `bytes` through the frame reader and the service, as if they
    /// had arrived on one endpoint.
    pub fn feed(&mut self, bytes: &[u8]) -> Fed {
        use crate::link::endpoint::FrameReader;
        let mut fed = Fed::default();
        let Self {
            runtime,
            svc,
            verifier,
            observations,
        } = self;
        let mut frames = FrameReader::new(bytes, verifier.as_ref().map(|(v, c)| (v, &**c)));
        // Reading from a slice never waits: every await completes at once.
        runtime.block_on(async {
            // A slice ends with UnexpectedEof, the only error it gives.
            while let Ok(verdict) = frames.next().await {
                match verdict {
                    Ok(a) => {
                        fed.frames_in += 1;
                        svc.on_message(&a.header, &a.msg);
                        svc.control_tick();
                    }
                    Err(why) => fed.rejected.count(why),
                }
            }
        });
        fed.bytes_read = frames.bytes_read();
        fed.rejected.skipped_bytes = frames.skipped_bytes();
        while let Ok(o) = observations.try_recv() {
            match o {
                Observation::Command { .. } => fed.commands.push(o),
                Observation::Tick { engaged: true, .. } => fed.engaged_ticks += 1,
                _ => {}
            }
        }
        fed
    }

    /// Encodes `msg` from `header`'s system and component with the
    /// service's own encoder (signed when signing is configured): real
    /// frames for seeds and tests.
    pub fn encode(
        &self,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<Vec<u8>, mavlink::error::MessageWriteError> {
        self.svc.link.sender().encode(header, msg)
    }

    /// Whether `system` may command socpilot (its own system id or one of
    /// `mavlink.command_systems`).
    pub fn may_command(&self, system: u8) -> bool {
        self.svc.policy.allows(system.into())
    }
}
