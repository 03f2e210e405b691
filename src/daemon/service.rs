//! `socpilot run`: the companion service. It samples the pack, drives the
//! pipeline, tracks the autopilot, sends telemetry and the thrust command,
//! and keeps the estimator's state across restarts.
//!
//! One task owns all the state and reacts to events (samples from the
//! sampler thread, MAVLink messages from the link tasks, timers, shutdown),
//! so nothing is shared behind locks and every decision is made in one
//! place, in order.

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use mavlink::MavHeader;
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, MavSeverity};
use tokio::sync::mpsc;

use crate::battery::estimator::{ChargeState, Estimate, Faults};
use crate::config::Settings;
use crate::control::ThrustMode;
use crate::daemon::config::SensorSource;
use crate::daemon::state;
use crate::hw::clock::{Clock, ManualClock, MonotonicClock};
use crate::hw::sampler::{Sampler, SamplerEvent};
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
    /// (a simulated pack must not overwrite a real one's state).
    pub ephemeral: bool,
}

/// What an observer of the service learns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Observation {
    /// A control tick: the estimate, the gain and whether the override is
    /// engaged, at service time `t`.
    Tick {
        t: Seconds,
        estimate: Estimate,
        kb: f64,
        engaged: bool,
    },
    /// A BATTERY_STATUS handed to the link at `sent_at`, made from the
    /// newest usable sample, taken at `sample_t`.
    BatteryStatus {
        sent_at: Seconds,
        sample_t: Option<Seconds>,
    },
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
}

impl DaemonError {
    /// sysexits-style exit code: 69 (unavailable) for devices and links.
    pub fn exit_code(&self) -> u8 {
        69
    }
}

/// Where samples reach the service from.
enum SampleFeed {
    /// The sampler thread (real or simulated chip); dropping the handle
    /// stops the thread.
    Thread {
        events: mpsc::Receiver<SamplerEvent>,
        _sampler: Box<dyn std::any::Any + Send>,
    },
    /// The autopilot's SYS_STATUS (sensor.source = "mavlink").
    Autopilot,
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
    let (handle, rx) = crate::hw::sampler::spawn(sampler, 1024)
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
    text_ids: StatusTextIds,
    last_sample_valid: bool,
}

impl Service {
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
            rested_voltage: rested,
        };
        match state::decide_resume(&saved, &ctx, &p.resume_policy()) {
            state::ResumeDecision::Resume { age } => {
                match self.pipeline.estimator_mut().resume(&saved.estimator) {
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
        let Some(path) = &self.state_file else {
            return;
        };
        let s = state::PersistedState::new(
            &self.settings.profile,
            self.pipeline.estimator(),
            wall_unix_s(),
            state::read_boot_id(),
        );
        if let Err(e) = state::save_atomic(path, &s) {
            tracing::warn!(error = %e, "cannot save the estimator state");
        }
    }

    fn on_message(&mut self, header: &MavHeader, msg: &MavMessage) {
        let now = self.now();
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
        if let MavMessage::COMMAND_LONG(c) = msg {
            self.on_command(header, c);
        }
    }

    fn commands_allowed_from(&self, header: &MavHeader) -> bool {
        let Ok(system) = u8::try_from(header.system_id) else {
            return false;
        };
        system == self.companion.system.get()
            || self
                .settings
                .config
                .mavlink
                .command_systems
                .contains(&system)
    }

    fn on_command(&mut self, header: &MavHeader, c: &mavlink::dialects::common::COMMAND_LONG_DATA) {
        let ours = c.target_system == self.companion.system.get()
            && (c.target_component == ComponentId::ONBOARD_COMPUTER.get()
                || c.target_component == ComponentId::BATTERY.get());
        if !ours {
            return;
        }
        if !self.commands_allowed_from(header) {
            tracing::warn!(
                system = header.system_id,
                component = header.component_id,
                command = ?c.command,
                "command from a system not allowed to command socpilot: ignored"
            );
            return;
        }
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

    fn heartbeats(&self) {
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

/// Altitude targets a ground station may set, metres relative to home.
const ALTITUDE_TARGET_RANGE_M: std::ops::RangeInclusive<f64> = -500.0..=5000.0;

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
    // One staleness limit for the pipeline's gate and the telemetry.
    settings.config.safety.stale_after_ms = (stale_limit_s(&settings) * 1000.0).round() as u64;
    let c = &settings.config;
    let clock = runtime.clock.unwrap_or_default();
    let specs = c
        .mavlink
        .endpoints
        .iter()
        .map(|s| EndpointSpec::parse(s).map_err(|e| DaemonError::Link(e.to_string())))
        .collect::<Result<Vec<_>, _>>()?;
    if c.mavlink.signing.key_file.is_some()
        && let Err(e) = crate::link::signing::check_signing_clock(wall_unix_s())
    {
        // Peers would drop every signed frame as a replay until the clock
        // is set (NTP, GPS time); say so loudly, keep running.
        tracing::error!(error = %e, "signing with a wall clock that was never set");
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
    let mut feed = open_samples(&settings, clock, runtime.sim_chip)?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let (link, link_task) = Link::spawn(
        specs,
        LinkOptions {
            signing,
            ..LinkOptions::default()
        },
        async move {
            let _ = stop_rx.await;
        },
    );
    let system = SystemId(c.mavlink.system_id);
    let autopilot = Identity::new(system, ComponentId(c.mavlink.autopilot_component));
    let mut tracker_cfg = TrackerConfig::new(system);
    tracker_cfg.autopilot = autopilot;
    tracker_cfg.heartbeat_timeout = Seconds(c.mavlink.heartbeat_timeout_ms as f64 / 1000.0);
    let mut svc = Service {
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
        observer: runtime.observer,
        last_good_sample: None,
        samples_since_watchdog: 0,
        ready_sent: false,
        resumed: false,
        state_file: if runtime.ephemeral {
            None
        } else {
            c.persistence.resolved_state_file()
        },
        text_ids: StatusTextIds::default(),
        last_sample_valid: false,
        clock,
        settings: settings.clone(),
    };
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
        let sample_event = async {
            match &mut feed {
                SampleFeed::Thread { events, .. } => events.recv().await,
                SampleFeed::Autopilot => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = &mut shutdown => break,
            ev = sample_event => match ev {
                Some(SamplerEvent::Sample { sample, .. }) => svc.on_sample(&sample),
                Some(SamplerEvent::Stale { .. }) => svc.statustext(
                    MavSeverity::MAV_SEVERITY_ERROR,
                    "battery sensor data stale",
                ),
                Some(SamplerEvent::Recovered { outage_s, .. }) => svc.statustext(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    &format!("battery sensor back after {outage_s:.1} s"),
                ),
                None => {
                    tracing::error!("the sampler thread stopped");
                    break;
                }
            },
            rx = svc.link.recv() => {
                if let Some(r) = rx {
                    svc.on_message(&r.header, &r.msg);
                }
            }
            _ = control.tick() => svc.control_tick(),
            _ = battery.tick() => svc.send_battery_status(),
            _ = heartbeat.tick() => svc.heartbeats(),
            _ = save.tick() => svc.save_state(),
            _ = watchdog.tick() => svc.watchdog(),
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
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    // Give the link a moment to flush the last messages.
    tokio::time::sleep(Duration::from_millis(50)).await;
    let _ = stop_tx.send(());
    let _ = tokio::time::timeout(Duration::from_secs(2), link_task).await;
    drop(feed);
    Ok(())
}
