//! The controller core: everything socpilot decides, without I/O.
//!
//! [`Controller`] owns the pipeline (estimator, kb, the eq. 15 altitude
//! loop, the output mode), the autopilot tracker and the engagement policy
//! (which altitude to hold, who may command socpilot, when the autopilot's
//! own sag compensation forbids ours). It is fed samples and MAVLink
//! messages and ticked, with the time as an argument, and answers with
//! [`Action`]s: the messages to send and what an observer should learn.
//!
//! The daemon (`socpilot run`) drives it from its sockets, sampler thread
//! and timers; the lockstep simulator drives it from its world and fake
//! autopilot. Both only drive it, so what the simulator measures is what
//! flies.
//!
//! - [`authority`]: who may command socpilot, and the rate-limited record
//!   of who tried without being allowed.
//! - `commands`: the COMMAND_LONG / COMMAND_INT socpilot serves.
//! - `setup`: what socpilot asks of an autopilot that connects, and what
//!   it makes of the parameters it reads back.
//! - `handover`: handing the vehicle back to a mode that flies itself on a
//!   release in set-point mode, and taking it back once a fault has cleared.
//! - `offboard`: PX4's set-point stream before OFFBOARD (which PX4 needs
//!   to accept the switch) and socpilot's own request for it.
//! - `over_range`: inputs at full scale, counted and said (rate-limited).
//! - `temperature`: the pack's temperature, measured or fixed, and the
//!   thermistor's faults (said as over-range inputs are).

pub mod authority;
mod commands;
mod handover;
mod offboard;
mod over_range;
mod setup;
pub use setup::guided_timeout_param;
mod spikes;
mod temperature;

use mavlink::MavHeader;
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, MavSeverity};

use crate::battery::estimator::{ChargeState, Estimate, Estimator, Faults, SocStatus};
use crate::config::SensorSource;
use crate::config::Settings;
use crate::control::{Command, FeedforwardVia, ThrustMode};
use crate::link::ids::{ComponentId, Identity, SystemId};
use crate::link::messages::{self, AttitudeHold, CommandContext, CopterMode, params};
use crate::link::telemetry::{self, BatteryReport, ComponentKind, DataHealth, StatusTextIds};
use crate::link::tracker::{AutopilotTracker, Flavour, TrackerConfig, TrackerEvent};
use crate::pipeline::{AltitudeInput, Engagement, Pipeline, ReleaseReason, TickInputs, TickOutput};
use crate::sample::Sample;
use crate::units::{Amps, Seconds, Volts};

use authority::{CommandPolicy, Refusals};

/// What an observer of the controller (and of the daemon around it)
/// learns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Observation {
    /// A control tick: the estimate, the gain and whether the override is
    /// engaged, at time `t`, with what the gates saw of the data: the
    /// newest usable sample's time and whether the data were fresh and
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
    /// A BATTERY_STATUS handed over to be sent at `sent_at`, made from the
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
    /// An endpoint's rejected-input counters changed (the daemon checks
    /// once a second): unsigned, wrongly signed, replayed frames and the
    /// rest.
    LinkRejected {
        endpoint: usize,
        rejected: crate::link::endpoint::Rejected,
    },
    /// A message addressed to socpilot from a system not allowed to
    /// command it was ignored (no COMMAND_ACK); `total` so far.
    CommandRefused { system: u32, total: u64 },
}

/// One thing the controller wants done, in order.
// Messages are the common case and go through a reused buffer: boxing
// them would cost an allocation each to save space nobody keeps.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Send `msg` as socpilot's component `from`.
    Send { from: Identity, msg: MavMessage },
    /// Tell the observer, if there is one.
    Observe(Observation),
}

/// Period of the autopilot's SYS_STATUS when it is the sensor
/// (`sensor.source = "mavlink"`).
const MAVLINK_SAMPLE_PERIOD_MS: u64 = 50;

/// How long after the last BATTERY_STATUS of the configured battery
/// SYS_STATUS stands in for it (`sensor.source = "mavlink"`), s.
const BATTERY_STATUS_PREFERRED_S: f64 = 3.0;

/// How many intervals between power-module readings the staleness limit
/// is learnt over.
const READING_INTERVALS: usize = 8;

/// The longest the power module's data may be old before they count as
/// stale, however slowly they come, s.
const MAX_MAVLINK_STALE_S: f64 = 2.0;

/// How old the autopilot's altitude may be for the eq. 15 loop.
const ALTITUDE_MAX_AGE: Seconds = Seconds(0.5);
/// How old the ArduPilot script's hover report may be to start from: it
/// reports once a second.
const HOVER_BRIDGE_MAX_AGE: Seconds = Seconds(3.0);
/// The longest typical interval of the altitude telemetry set-point mode
/// flies on, s. Measured in the simulator's step test: at 0.15 s (6.7 Hz)
/// the cascade flies as at 50 Hz (spread 1.025, overshoot 0.03 m); at 0.2 s
/// it overshoots 0.5 m and holds a hover only within 0.9 m. socpilot asks
/// for 50 Hz.
pub const MAX_ALTITUDE_PERIOD_S: f64 = 0.15;
/// How often the hover value is repeated to the script while engaged
/// (its timeout is 3 s).
const HOVER_BRIDGE_REPEAT: Seconds = Seconds(1.0);

/// What the pilot is told when the altitude telemetry comes every
/// `period_s` seconds, too seldom for set-point mode.
fn altitude_slow_text(period_s: f64) -> String {
    format!(
        "altitude at {:.0} Hz: set-point needs {:.0} Hz",
        1.0 / period_s,
        (1.0 / MAX_ALTITUDE_PERIOD_S).ceil()
    )
}

/// Whether something heard `at` is at most `max_age` old at `now`.
fn fresh_within(at: Seconds, now: Seconds, max_age: Seconds) -> bool {
    now.0 >= at.0 && now.0 - at.0 <= max_age.0
}

/// How old the autopilot's reported throttle may be to engage from.
const THROTTLE_MAX_AGE: Seconds = Seconds(1.0);

/// Without a sample for this long after the start, "no sample yet" in
/// BATTERY_STATUS becomes a fault.
const START_GRACE_S: f64 = 5.0;

/// Time constant of the hover-thrust estimate a handover holds, s: long
/// enough to average out gusts and altitude steps.
const HOVER_TAU_S: f64 = 3.0;

/// The controller for one pack, one output and one autopilot.
pub struct Controller {
    settings: Settings,
    pipeline: Pipeline,
    tracker: AutopilotTracker,
    companion: Identity,
    battery: Identity,
    autopilot: Identity,
    ctx: CommandContext,
    started: Seconds,
    last_charge_state: ChargeState,
    last_faults: Faults,
    /// When the autopilot's BATTERY_STATUS of the configured battery last
    /// came (`sensor.source = "mavlink"`).
    battery_status_seen: Option<Seconds>,
    /// When the last reading came from the autopilot's telemetry.
    last_reading: Option<Seconds>,
    /// The intervals between the latest such readings, s.
    reading_intervals: std::collections::VecDeque<f64>,
    /// When the data count as stale, s: `safety.stale_after_ms`, or more
    /// for the autopilot's power module at the rate it actually comes.
    stale_limit_s: f64,
    /// Voltage spikes, raised only when they persist.
    spikes: spikes::SpikeWatch,
    /// Samples given so far.
    samples: u64,
    last_engagement: Engagement,
    hover_param_original: Option<f32>,
    /// The hover value socpilot's ArduPilot script last reported flying,
    /// and when (feed-forward through the bridge starts from it).
    hover_bridge: Option<(f32, Seconds)>,
    /// The hover value last sent through the bridge, and when: repeated
    /// every second while engaged, as the script gives the vehicle its own
    /// value back after its timeout without one.
    hover_sent: Option<(f32, Seconds)>,
    /// Whether the too-slow altitude telemetry has been said.
    said_altitude_slow: bool,
    double_compensation: Option<String>,
    setpoint_m: Option<f64>,
    /// When `setpoint_m` was given (None: the altitude held at engagement).
    setpoint_at: Option<Seconds>,
    /// The altitude a ground station (or the simulator's script) asked
    /// for; forgotten on disarm, so no target from an earlier flight is
    /// flown.
    altitude_target_m: Option<(f64, Seconds)>,
    /// The caller's own gate (the simulator's pilot lets socpilot engage
    /// only once its scripted take-off is over).
    engagement_allowed: bool,
    last_good_sample: Option<Seconds>,
    last_sample_valid: bool,
    text_ids: StatusTextIds,
    policy: CommandPolicy,
    refusals: Refusals,
    /// The autopilot's mode from its last HEARTBEAT, and the one it was in
    /// before it entered the guided mode (the pilot's own choice).
    last_mode: Option<u32>,
    mode_before_guided: Option<u32>,
    /// The autopilot's guided timeout (GUID_TIMEOUT / COM_OF_LOSS_T), s.
    guided_timeout_s: Option<f64>,
    handover: handover::Handover,
    /// PX4's pre-OFFBOARD stream and socpilot's own OFFBOARD request.
    offboard: offboard::Offboard,
    /// The last thrust set-point sent, and when.
    last_thrust: Option<(f64, Seconds)>,
    /// The thrust that hovers, as flown: the engaged commands low-passed,
    /// from the autopilot's own thrust at engagement.
    hover_thrust: Option<f64>,
    /// The release limit was announced in this armed period.
    said_release_limit: bool,
    /// The too-long guided timeout was announced.
    guided_timeout_said: bool,
    /// When the guided timeout was last asked for, while unknown.
    guided_timeout_asked: Option<Seconds>,
    /// ArduPilot's GUID_OPTIONS as last read.
    guid_options: Option<u32>,
    /// PX4's remaining-flight-time failsafe on socpilot's battery.
    flight_time_trap: setup::FlightTimeTrap,
    /// When the watched parameters were last read again.
    params_refreshed: Option<Seconds>,
    over_range: over_range::OverRange,
    temperature: temperature::Temperature,
}

impl Controller {
    /// The controller before its first input, at `now`. The staleness
    /// limit of `settings` is widened to five periods of the autopilot's
    /// SYS_STATUS when that is the sensor (datagrams arrive with jitter);
    /// [`settings`](Self::settings) returns them so.
    pub fn new(mut settings: Settings, now: Seconds) -> Self {
        apply_stale_limit(&mut settings);
        let c = &settings.config;
        let system = SystemId(c.mavlink.system_id);
        let autopilot = Identity::new(system, ComponentId(c.mavlink.autopilot_component));
        let mut tracker_cfg = TrackerConfig::new(system);
        tracker_cfg.autopilot = autopilot;
        tracker_cfg.heartbeat_timeout = Seconds(c.mavlink.heartbeat_timeout_ms as f64 / 1000.0);
        Self {
            pipeline: Pipeline::new(&settings),
            tracker: AutopilotTracker::new(tracker_cfg),
            companion: Identity::new(system, ComponentId::ONBOARD_COMPUTER),
            battery: Identity::new(system, ComponentId::BATTERY),
            autopilot,
            ctx: CommandContext {
                target: autopilot,
                hover_param: params::MOT_THST_HOVER,
                hover_via: c.thrust.feedforward.via,
                time_boot_ms: 0,
                attitude: AttitudeHold::ZeroRates,
            },
            started: now,
            last_charge_state: ChargeState::Unknown,
            last_faults: Faults::empty(),
            battery_status_seen: None,
            last_reading: None,
            reading_intervals: std::collections::VecDeque::new(),
            stale_limit_s: settings.config.safety.stale_after_ms as f64 / 1000.0,
            spikes: spikes::SpikeWatch::default(),
            samples: 0,
            last_engagement: Engagement::Released(ReleaseReason::Starting),
            hover_param_original: None,
            hover_bridge: None,
            hover_sent: None,
            said_altitude_slow: false,
            double_compensation: None,
            setpoint_m: None,
            setpoint_at: None,
            altitude_target_m: None,
            engagement_allowed: true,
            last_good_sample: None,
            last_sample_valid: false,
            text_ids: StatusTextIds::default(),
            policy: CommandPolicy::new(system, &c.mavlink.command_systems),
            refusals: Refusals::default(),
            last_mode: None,
            mode_before_guided: None,
            guided_timeout_s: None,
            handover: handover::Handover::Idle,
            offboard: offboard::Offboard::default(),
            last_thrust: None,
            hover_thrust: None,
            said_release_limit: false,
            guided_timeout_said: false,
            guided_timeout_asked: None,
            guid_options: None,
            flight_time_trap: setup::FlightTimeTrap::default(),
            params_refreshed: None,
            over_range: over_range::OverRange::new(&c.adc, settings.profile.cells()),
            temperature: temperature::Temperature::new(c),
            settings,
        }
    }

    /// The settings in force (with the staleness limit as applied).
    pub fn settings(&self) -> &Settings {
        &self.settings
    }

    /// The estimator, for persistence.
    pub fn estimator(&self) -> &Estimator {
        self.pipeline.estimator()
    }

    /// The estimator, to restore a saved state into.
    pub fn estimator_mut(&mut self) -> &mut Estimator {
        self.pipeline.estimator_mut()
    }

    pub fn engagement(&self) -> Engagement {
        self.pipeline.engagement()
    }

    /// PX4 in set-point mode: whether the set-point stream PX4 needs
    /// before it accepts OFFBOARD flows (see `offboard`).
    pub fn prestreaming(&self) -> bool {
        self.offboard.streaming()
    }

    /// Releases for a data, link or sensor fault in this armed period
    /// (counted towards `safety.max_releases`).
    pub fn releases(&self) -> u32 {
        self.pipeline.reengagement().releases()
    }

    /// Samples whose voltage or current input sat at full scale so far.
    pub fn over_range_samples(&self) -> u64 {
        self.over_range.total()
    }

    /// Samples whose thermistor reading was faulty (open, shorted, out of
    /// range) so far.
    pub fn temperature_faults(&self) -> u64 {
        self.temperature.faults()
    }

    /// The newest usable sample's time.
    pub fn last_good_sample(&self) -> Option<Seconds> {
        self.last_good_sample
    }

    /// Whether `system` may command socpilot.
    pub fn may_command(&self, system: u32) -> bool {
        self.policy.allows(system)
    }

    /// Sets the altitude to hold in set-point mode from `at` on, as
    /// MAV_CMD_DO_CHANGE_ALTITUDE does (unchecked: the caller is trusted);
    /// forgotten on disarm.
    pub fn set_altitude_target(&mut self, altitude_m: f64, at: Seconds) {
        self.altitude_target_m = Some((altitude_m, at));
    }

    /// The caller's own gate on engaging, on top of every safety rule
    /// (default: allowed). While false the output is released as if the
    /// autopilot were in the wrong mode.
    pub fn allow_engagement(&mut self, allowed: bool) {
        self.engagement_allowed = allowed;
    }

    fn send(&self, from: Identity, msg: MavMessage, out: &mut Vec<Action>) {
        out.push(Action::Send { from, msg });
    }

    /// A STATUSTEXT from socpilot (split in chunks as needed), also logged.
    pub fn statustext(&mut self, severity: MavSeverity, text: &str, out: &mut Vec<Action>) {
        tracing::info!(%text, "STATUSTEXT");
        for m in telemetry::status_text(&mut self.text_ids, severity, &format!("socpilot: {text}"))
        {
            self.send(self.companion, m, out);
        }
    }

    fn time_boot_ms(&self, now: Seconds) -> u32 {
        let ms = (now.0 - self.started.0) * 1000.0;
        if ms.is_finite() && ms > 0.0 {
            ms.min(f64::from(u32::MAX)) as u32
        } else {
            0
        }
    }

    /// A pack sample (from the sampler, or from the autopilot's telemetry
    /// through [`sample_from`](Self::sample_from)).
    pub fn on_sample(&mut self, sample: &Sample) {
        self.samples += 1;
        self.over_range.on_sample(sample);
        let sample = &self.temperature.on_sample(sample);
        self.last_sample_valid = sample.is_usable();
        if self.last_sample_valid {
            self.last_good_sample = Some(sample.t);
        }
        self.pipeline.on_sample(sample);
        if self.last_sample_valid {
            let spike = self.pipeline.estimate().faults.contains(Faults::SPIKES);
            self.spikes.on_sample(sample.t.0, spike);
        }
    }

    /// The power module's readings come at the rate the autopilot and
    /// its link allow (a telemetry radio: 2 Hz), not the 20 Hz asked for:
    /// the staleness limit becomes three of the longest of the last
    /// [`READING_INTERVALS`] intervals, between the configured limit and
    /// [`MAX_MAVLINK_STALE_S`].
    fn learn_reading_rate(&mut self, interval_s: f64) {
        if !(interval_s.is_finite() && interval_s > 0.0) {
            return;
        }
        self.reading_intervals.push_back(interval_s);
        while self.reading_intervals.len() > READING_INTERVALS {
            self.reading_intervals.pop_front();
        }
        let longest = self.reading_intervals.iter().copied().fold(0.0, f64::max);
        let configured = stale_limit_s(&self.settings);
        let limit = (3.0 * longest).clamp(configured, MAX_MAVLINK_STALE_S.max(configured));
        if limit != self.stale_limit_s {
            self.stale_limit_s = limit;
            self.pipeline.set_stale_after(limit);
        }
    }

    /// Samples given so far, usable or not.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Voltage spikes seen in all (each counted; raised only when they
    /// persist).
    pub fn spike_samples(&self) -> u64 {
        self.spikes.total()
    }

    /// The estimate as the ground station is told it: a spike counts as a
    /// fault only while spikes persist (see [`spikes`]).
    fn reported_estimate(&self) -> Estimate {
        let mut e = *self.pipeline.estimate();
        if !self.spikes.persistent() {
            e.faults.remove(Faults::SPIKES);
        }
        e
    }

    /// The pack sample `msg` carries, when the autopilot's power module is
    /// the sensor (`sensor.source = "mavlink"`): its BATTERY_STATUS for
    /// `sensor.mavlink_battery_id`, or its SYS_STATUS (the first battery)
    /// while no such BATTERY_STATUS has come for a few seconds, so one
    /// reading is never taken twice from two messages.
    pub fn sample_from(
        &mut self,
        now: Seconds,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Option<Sample> {
        if self.settings.config.sensor.source != SensorSource::Mavlink
            || Identity::of_sender(header) != Some(self.autopilot)
        {
            return None;
        }
        let mut temperature = None;
        let (volts, amps) = match msg {
            MavMessage::BATTERY_STATUS(b)
                if b.id == self.settings.config.sensor.mavlink_battery_id =>
            {
                self.battery_status_seen = Some(now);
                temperature = messages::battery_status_temperature(b);
                messages::battery_status_reading(b)
            }
            MavMessage::SYS_STATUS(s)
                if self.settings.config.sensor.mavlink_battery_id == 0
                    && self
                        .battery_status_seen
                        .is_none_or(|t| now.0 - t.0 > BATTERY_STATUS_PREFERRED_S) =>
            {
                messages::sys_status_reading(s)
            }
            _ => return None,
        };
        // A stream faster than the module reads repeats its readings; they
        // are taken as they come (dropping repeats was tried: it made a
        // restarted daemon's SOC drift from its twin's by 0.7 pp over six
        // restarts, where taking them all keeps it within 0.15 pp).
        if let Some(t) = self.last_reading {
            self.learn_reading_rate(now.0 - t.0);
        }
        self.last_reading = Some(now);
        let mut sample = Sample::new(
            now,
            Volts(volts.unwrap_or(f64::NAN)),
            Amps(amps.unwrap_or(f64::NAN)),
        )
        .with_temperature(temperature);
        if volts.is_none() || amps.is_none() {
            sample.validity = Err(crate::sample::InvalidReason::NotFinite);
        }
        Some(sample)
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

    /// A MAVLink message received at `now`: tracks the autopilot, serves
    /// commands from those allowed to give them, ignores (and counts) the
    /// rest. A sample it carries is taken by [`sample_from`](Self::sample_from).
    pub fn on_message(
        &mut self,
        now: Seconds,
        header: &MavHeader,
        msg: &MavMessage,
        out: &mut Vec<Action>,
    ) {
        use mavlink::Message;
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
            out.push(Action::Observe(Observation::CommandRefused {
                system: header.system_id,
                total: self.refusals.total(),
            }));
            // A command socpilot would have served, refused (a broadcast
            // to component 0 is not served from anyone).
            if let MavMessage::COMMAND_LONG(c) = msg
                && c.target_component != 0
            {
                out.push(Action::Observe(Observation::Command {
                    from: *header,
                    command: c.command,
                    result: None,
                }));
            }
            return;
        }
        for ev in self.tracker.update(now, header, msg) {
            match ev {
                TrackerEvent::Connected(flavour) => self.on_autopilot_connected(flavour, out),
                TrackerEvent::Rebooted => {
                    tracing::warn!("autopilot rebooted");
                    let flavour = self.tracker.flavour().unwrap_or(Flavour::ArduPilot);
                    self.on_autopilot_connected(flavour, out);
                }
                TrackerEvent::Param { id, value } => self.on_param(&id, value, out),
                TrackerEvent::ModeChanged { custom_mode } => self.on_mode_changed(custom_mode, out),
                TrackerEvent::ArmedChanged { armed: true } => {
                    self.say_flight_time_trap(out);
                    self.say_cold_pack(out);
                }
                TrackerEvent::CommandAck(ack) => self.on_command_ack(now, &ack, out),
                _ => {}
            }
        }
        match msg {
            MavMessage::NAMED_VALUE_FLOAT(v)
                if u8::try_from(header.system_id).ok() == Some(self.autopilot.system.get())
                    && header.component_id == self.autopilot.component.get()
                    && v.value.is_finite()
                    && messages::named_float_name(v).as_deref()
                        == Some(messages::HOVER_BRIDGE_REPORT) =>
            {
                // socpilot's ArduPilot script runs, flying this hover value.
                self.hover_bridge = Some((v.value, now));
            }
            MavMessage::COMMAND_LONG(c) => self.on_command(now, header, c, out),
            MavMessage::COMMAND_INT(c) => {
                self.on_command(now, header, &commands::command_int_as_long(c), out)
            }
            _ => {}
        }
    }

    /// The autopilot mode the configured output needs, on this flavour.
    fn required_mode(&self) -> Option<u32> {
        match self.settings.config.thrust.mode {
            ThrustMode::Setpoint => match self.tracker.flavour() {
                Some(Flavour::Px4) => Some(messages::PX4_OFFBOARD_CUSTOM_MODE),
                _ => Some(CopterMode::GuidedNoGps.custom_mode()),
            },
            _ => None,
        }
    }

    /// One control tick at `now`: checks every precondition, engages or
    /// releases the output, and sends the thrust command and the
    /// STATUSTEXTs of what changed.
    pub fn control_tick(&mut self, now: Seconds, out: &mut Vec<Action>) -> TickOutput {
        let mode = self.settings.config.thrust.mode;
        let mut pre = self.tracker.preconditions(now, self.required_mode());
        pre.compensation_conflict = self.double_compensation.is_some();
        pre.guided_timeout_too_long = self.guided_timeout_too_long();
        pre.storage_wear = self.feedforward_wears_storage();
        pre.altitude_too_slow = self.altitude_too_slow(out);
        pre.guided_thrust_is_climb_rate = self.guided_thrust_is_climb_rate();
        self.ask_guided_timeout(now, out);
        self.refresh_params(now, out);
        pre.mode_ok &= self.engagement_allowed && !self.handover.holds_off_engagement();
        let altitude = self.tracker.altitude(now, ALTITUDE_MAX_AGE);
        if pre.autopilot_alive && !pre.armed {
            self.altitude_target_m = None;
            self.said_release_limit = false;
        }
        if mode == ThrustMode::Setpoint {
            if let Some((target, at)) = self.altitude_target_m {
                // A ground station's target: the loop starts from the
                // vehicle at engagement, so the command does not jump even
                // when the vehicle is not there yet.
                self.setpoint_m = Some(target);
                self.setpoint_at = Some(at);
            } else if !matches!(self.pipeline.engagement(), Engagement::Engaged) {
                // No target given: hold the altitude of the moment.
                self.setpoint_m = altitude.map(|a| a.altitude_m);
                self.setpoint_at = None;
            }
        }
        let inputs = TickInputs {
            now,
            preconditions: pre,
            altitude: match (altitude, self.setpoint_m) {
                (Some(a), Some(sp)) => Some(AltitudeInput {
                    setpoint_m: sp,
                    setpoint_at: self.setpoint_at,
                    // Carried forward to now at its climb rate: the loop
                    // then does not depend on how old the last message is.
                    altitude_m: a.altitude_m
                        + a.climb_mps
                            .map_or(0.0, |c| c * (now.0 - a.at.0).clamp(0.0, 0.1)),
                    climb_mps: a.climb_mps,
                }),
                _ => None,
            },
            current_output: match mode {
                ThrustMode::Setpoint => self.tracker.throttle(now, THROTTLE_MAX_AGE),
                ThrustMode::Feedforward => match self.settings.config.thrust.feedforward.via {
                    FeedforwardVia::Bridge => self
                        .hover_bridge
                        .filter(|(_, at)| fresh_within(*at, now, HOVER_BRIDGE_MAX_AGE))
                        .map(|(v, _)| f64::from(v)),
                    FeedforwardVia::ParamSet => self
                        .tracker
                        .param(&self.ctx.hover_param)
                        .map(|p| f64::from(p.value)),
                },
                _ => None,
            },
        };
        let tick = self.pipeline.tick(&inputs);
        if tick.changed {
            match tick.engagement {
                Engagement::Engaged => self.statustext(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    &format!("override on ({} mode)", mode.words()),
                    out,
                ),
                Engagement::Released(reason) => {
                    if matches!(self.last_engagement, Engagement::Engaged) {
                        self.statustext(
                            MavSeverity::MAV_SEVERITY_WARNING,
                            &format!("override off: {reason}"),
                            out,
                        );
                        self.release_output(now, reason, out);
                    }
                }
            }
            self.last_engagement = tick.engagement;
        }
        let mut command = tick.command;
        if !matches!(tick.engagement, Engagement::Engaged) {
            self.hover_sent = None;
        } else if command.is_none()
            && self.ctx.hover_via == FeedforwardVia::Bridge
            && let Some((value, at)) = self.hover_sent
            && now.0 - at.0 >= HOVER_BRIDGE_REPEAT.0
        {
            command = Some(Command::HoverThrustParam { value });
        }
        if let Some(Command::HoverThrustParam { value }) = command {
            self.hover_sent = Some((value, now));
        }
        if let Some(cmd) = command {
            self.ctx.time_boot_ms = self.time_boot_ms(now);
            if let Command::AttitudeThrust { thrust } = cmd {
                let u = f64::from(thrust);
                let dt = self
                    .last_thrust
                    .map_or(0.0, |(_, at)| (now.0 - at.0).max(0.0));
                self.hover_thrust = Some(match (tick.changed, self.hover_thrust) {
                    (false, Some(h)) => h + (u - h) * dt / (HOVER_TAU_S + dt),
                    _ => u,
                });
                self.last_thrust = Some((u, now));
            }
            match messages::command_message(&cmd, &self.ctx) {
                Ok(msg) => self.send(self.companion, msg, out),
                Err(e) => tracing::warn!(error = %e, "cannot build the thrust command"),
            }
        }
        if mode == ThrustMode::Setpoint {
            self.drive_offboard(now, &inputs, out);
            self.drive_handover(now, out);
        }
        let releases = self.pipeline.reengagement().releases();
        if releases >= self.settings.config.safety.max_releases && !self.said_release_limit {
            self.said_release_limit = true;
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!(
                    "thrust override released {releases} times in this flight \
                     (safety.max_releases): staying released until disarmed"
                ),
                out,
            );
        }
        out.push(Action::Observe(Observation::Tick {
            t: now,
            estimate: tick.estimate,
            kb: tick.kb,
            engaged: matches!(tick.engagement, Engagement::Engaged),
            last_good_sample: self.last_good_sample,
            data_fresh: self.data_health(now) == DataHealth::Fresh,
        }));
        self.announce_battery(&tick.estimate, out);
        tick
    }

    /// STATUSTEXTs for charge-state and fault transitions, and the
    /// over-range reports due.
    fn announce_battery(&mut self, e: &Estimate, out: &mut Vec<Action>) {
        if e.charge_state != self.last_charge_state {
            if e.charge_state != ChargeState::Unknown {
                let severity = match e.charge_state {
                    ChargeState::Critical | ChargeState::Emergency => {
                        MavSeverity::MAV_SEVERITY_CRITICAL
                    }
                    ChargeState::Low => MavSeverity::MAV_SEVERITY_WARNING,
                    _ => MavSeverity::MAV_SEVERITY_INFO,
                };
                self.statustext(severity, &charge_text(e.charge_state, e.soc.0), out);
            }
            self.last_charge_state = e.charge_state;
        }
        // Spikes are raised by the spike watch, when they persist; an
        // invalid sample by the data-health path.
        let faults = e.faults - Faults::SPIKES - Faults::INVALID_SAMPLE;
        let new_faults = faults - self.last_faults;
        if !new_faults.is_empty() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_ERROR,
                &format!("battery: {}", new_faults.words().join("; ")),
                out,
            );
        }
        self.last_faults = faults;
        if let Some(text) = self.spikes.take_report(e.t.0) {
            self.statustext(MavSeverity::MAV_SEVERITY_WARNING, text, out);
        }
        for text in self.over_range.take_reports() {
            self.statustext(MavSeverity::MAV_SEVERITY_ERROR, &text, out);
        }
        for text in self.temperature.take_reports() {
            self.statustext(MavSeverity::MAV_SEVERITY_WARNING, &text, out);
        }
    }

    /// Hands control back cleanly: the RC channel released, the hover
    /// parameter restored, in set-point mode the vehicle switched to a mode
    /// that flies itself (see [`handover`]).
    fn release_output(&mut self, now: Seconds, reason: ReleaseReason, out: &mut Vec<Action>) {
        match self.settings.config.thrust.mode {
            ThrustMode::Rc => {
                let ch = self.settings.config.thrust.rc.channel;
                match messages::rc_release(self.autopilot, ch) {
                    Ok(m) => self.send(self.companion, m, out),
                    Err(e) => tracing::warn!(error = %e, "cannot build the RC release"),
                }
            }
            ThrustMode::Feedforward => match self.settings.config.thrust.feedforward.via {
                // The script puts the vehicle's own value back (and does
                // so by itself if this never arrives).
                FeedforwardVia::Bridge => {
                    let at = self.time_boot_ms(now);
                    if let Ok(m) = messages::hover_bridge(at, 0.0) {
                        self.send(self.companion, m, out);
                    }
                }
                FeedforwardVia::ParamSet => {
                    if let Some(v) = self.hover_param_original
                        && let Ok(m) = messages::param_set(self.autopilot, &self.ctx.hover_param, v)
                    {
                        self.send(self.companion, m, out);
                    }
                }
            },
            ThrustMode::Setpoint => self.hand_back(now, reason, out),
            ThrustMode::Off => {}
        }
    }

    /// In set-point mode: whether the altitude telemetry comes more seldom
    /// than the altitude loop can hold the vehicle on (said once each time
    /// it starts).
    fn altitude_too_slow(&mut self, out: &mut Vec<Action>) -> bool {
        let slow = self.settings.config.thrust.mode == ThrustMode::Setpoint
            && self
                .tracker
                .altitude_period()
                .is_some_and(|p| p > MAX_ALTITUDE_PERIOD_S);
        if slow && !self.said_altitude_slow {
            let period = self.tracker.altitude_period().unwrap_or(f64::INFINITY);
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &altitude_slow_text(period),
                out,
            );
        }
        self.said_altitude_slow = slow;
        slow
    }

    /// Feed-forward through the bridge on PX4, which has none: the only way
    /// there is PARAM_SET, which PX4 saves every time, and the
    /// configuration did not ask for it.
    fn feedforward_wears_storage(&self) -> bool {
        let t = &self.settings.config.thrust;
        t.mode == ThrustMode::Feedforward
            && t.feedforward.via == FeedforwardVia::Bridge
            && self.tracker.flavour() == Some(Flavour::Px4)
    }

    /// A SET_ATTITUDE_TARGET of `target` thrust within `thrust.min..max`,
    /// moved from the last set-point at `thrust.slew_per_s` when that one
    /// is at most `slew_from_max_age_s` old (the handover's hover and the
    /// pre-OFFBOARD stream, outside the pipeline's engaged output).
    fn send_slewed_thrust(
        &mut self,
        now: Seconds,
        target: f64,
        slew_from_max_age_s: f64,
        out: &mut Vec<Action>,
    ) {
        let t = &self.settings.config.thrust;
        let target = target.clamp(t.min, t.max);
        let thrust = match self.last_thrust {
            Some((last, at)) if now.0 - at.0 <= slew_from_max_age_s => {
                let step = t.slew_per_s * (now.0 - at.0).max(0.0);
                last + (target - last).clamp(-step, step)
            }
            _ => target,
        };
        self.last_thrust = Some((thrust, now));
        self.ctx.time_boot_ms = self.time_boot_ms(now);
        let cmd = Command::AttitudeThrust {
            thrust: thrust as f32,
        };
        match messages::command_message(&cmd, &self.ctx) {
            Ok(msg) => self.send(self.companion, msg, out),
            Err(e) => tracing::warn!(error = %e, "cannot build the thrust set-point"),
        }
    }

    /// In set-point mode: whether the autopilot's guided timeout is
    /// unknown or too long (see `setup`).
    fn guided_timeout_too_long(&self) -> bool {
        self.settings.config.thrust.mode == ThrustMode::Setpoint
            && self
                .guided_timeout_s
                .is_none_or(|t| t.is_nan() || t > self.settings.config.safety.max_guid_timeout_s)
    }

    /// At shutdown: releases the override if it is engaged, saying why.
    pub fn shutdown(&mut self, now: Seconds, out: &mut Vec<Action>) {
        if matches!(self.pipeline.engagement(), Engagement::Engaged) {
            self.statustext(
                MavSeverity::MAV_SEVERITY_NOTICE,
                "override off: shutting down",
                out,
            );
            self.release_output(now, ReleaseReason::ShuttingDown, out);
        }
    }

    /// How current the data behind BATTERY_STATUS are at `now`.
    pub fn data_health(&self, now: Seconds) -> DataHealth {
        let limit = self.stale_limit_s;
        match self.last_good_sample {
            // A start-up grace of a few seconds before "no sample" is a fault.
            None if now.0 - self.started.0 < START_GRACE_S => DataHealth::NoSample,
            None => DataHealth::Stale,
            Some(t) if now.0 - t.0 > limit => DataHealth::Stale,
            Some(_) if !self.last_sample_valid => DataHealth::Invalid,
            Some(_) => DataHealth::Fresh,
        }
    }

    /// BATTERY_STATUS from the battery component, and kb as a named value.
    ///
    /// Nothing goes out while the SOC is not known (no usable sample yet,
    /// or the first seconds of rest at boot): MAVLink's "unknown"
    /// (`battery_remaining = -1`) is what PX4 decodes as −1 %, an
    /// emergency that powers a disarmed vehicle off 60 s later and cannot
    /// be taken back. Without the message the autopilot has no battery
    /// (PX4: none published, unhealthy after 5 s; ArduPilot's script: the
    /// instance stays unhealthy), which refuses arming and trips nothing.
    /// SOCP_KB still goes out.
    pub fn battery_status(&self, now: Seconds, out: &mut Vec<Action>) {
        let estimate = self.reported_estimate();
        if !soc_known(&estimate) {
            self.send(
                self.companion,
                telemetry::kb_value(self.time_boot_ms(now), self.pipeline.kb()),
                out,
            );
            return;
        }
        let report = BatteryReport {
            id: self.settings.config.mavlink.battery_id,
            estimate: &estimate,
            profile: &self.settings.profile,
            cell_volts: None,
            data: self.data_health(now),
            temperature: self.temperature.measured(now, self.stale_limit_s),
        };
        self.send(self.battery, telemetry::battery_status(&report), out);
        out.push(Action::Observe(Observation::BatteryStatus {
            sent_at: now,
            sample_t: self.last_good_sample,
        }));
        self.send(
            self.companion,
            telemetry::kb_value(self.time_boot_ms(now), self.pipeline.kb()),
            out,
        );
    }

    /// BATTERY_INFO: the pack's static description.
    pub fn battery_info(&self, out: &mut Vec<Action>) {
        let info = telemetry::battery_info(
            self.settings.config.mavlink.battery_id,
            &self.settings.profile,
            None,
        );
        self.send(self.battery, info, out);
    }

    /// The companion's and the battery's HEARTBEATs.
    pub fn heartbeats(&self, out: &mut Vec<Action>) {
        self.send(
            self.companion,
            telemetry::heartbeat(ComponentKind::OnboardComputer),
            out,
        );
        self.send(
            self.battery,
            telemetry::heartbeat(ComponentKind::Battery),
            out,
        );
    }
}

/// When the data count as stale: the configured limit, but at least five
/// periods of the autopilot's SYS_STATUS when that is the sensor (datagrams
/// arrive with jitter).
/// Whether `e` carries a state of charge worth sending: an estimate has
/// started and its SOC is a number.
fn soc_known(e: &Estimate) -> bool {
    e.status != SocStatus::Unknown && e.soc.0.is_finite()
}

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

/// A charge-state change in words: what the pilot should know and do.
fn charge_text(state: ChargeState, soc_pct: f64) -> String {
    match state {
        ChargeState::Unknown => "battery charge unknown".to_string(),
        ChargeState::Ok => format!("battery OK: {soc_pct:.0} %"),
        ChargeState::Low => format!("battery low: {soc_pct:.0} % left"),
        ChargeState::Critical => format!("battery critical: {soc_pct:.0} % left, land soon"),
        ChargeState::Emergency => format!("battery empty: {soc_pct:.0} % left, land now"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::telemetry::STATUSTEXT_CHUNK_BYTES;

    /// The BATTERY_STATUS among `out`, if one.
    fn battery_status_in(out: &[Action]) -> Option<mavlink::dialects::common::BATTERY_STATUS_DATA> {
        out.iter().find_map(|a| match a {
            Action::Send {
                msg: MavMessage::BATTERY_STATUS(b),
                ..
            } => Some(b.clone()),
            _ => None,
        })
    }

    /// No BATTERY_STATUS while the SOC is unknown (PX4 would read the
    /// "unknown" −1 as an emergency): not before the first sample, not in
    /// the rest at boot; then one with a real SOC. Started under load (a
    /// restart in the air without a state file), it is sent at once.
    #[test]
    fn battery_status_waits_for_a_known_soc() {
        let cfg = crate::config::Config::defaults();
        let rest = cfg.config.estimator.rest_time_s;
        let mut c = Controller::new(cfg.clone(), Seconds(0.0));
        let mut out = Vec::new();
        c.battery_status(Seconds(0.5), &mut out);
        assert_eq!(battery_status_in(&out), None, "before any sample");
        assert!(
            out.iter().any(|a| matches!(
                a,
                Action::Send {
                    msg: MavMessage::NAMED_VALUE_FLOAT(_),
                    ..
                }
            )),
            "SOCP_KB still goes out"
        );
        let mut t = 0.0;
        let mut first = None;
        while first.is_none() && t < rest + 2.0 {
            t += 0.01;
            c.on_sample(&Sample::new(Seconds(t), Volts(16.4), Amps(0.2)));
            let mut out = Vec::new();
            c.battery_status(Seconds(t), &mut out);
            first = battery_status_in(&out).map(|b| (t, b));
        }
        let (at, b) = first.expect("sent once the SOC is known");
        assert!(at >= rest, "sent at {at} s, before the {rest} s rest");
        assert!((0..=100).contains(&b.battery_remaining), "{b:?}");
        // In the air: the first loaded sample gives a first estimate.
        let mut c = Controller::new(cfg, Seconds(0.0));
        c.on_sample(&Sample::new(Seconds(0.01), Volts(15.2), Amps(25.0)));
        let mut out = Vec::new();
        c.battery_status(Seconds(0.01), &mut out);
        let b = battery_status_in(&out).expect("under load: at once");
        assert!((1..=100).contains(&b.battery_remaining), "{b:?}");
    }

    /// A cold pack is said at arming, with how much less it delivers at
    /// 1C; a warm one, or one whose temperature nobody knows, is not.
    #[test]
    fn a_cold_pack_is_said_at_arming() {
        use crate::battery::temperature::{TemperaturePoint, TemperatureSpec};
        use mavlink::dialects::common::{
            HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavState, MavType,
        };
        let arming_texts = |temperature_c: Option<f64>| {
            let mut settings = crate::config::Config::defaults();
            let mut spec = settings.profile.spec.clone();
            spec.temperature = Some(TemperatureSpec {
                source: None,
                generic: false,
                reference_c: 25.0,
                points: vec![TemperaturePoint {
                    t_c: -10.0,
                    capacity: 0.9,
                    resistance: 3.0,
                    long_resistance: None,
                    tau: 3.0,
                    ocv_shift: None,
                }],
            });
            settings.profile = crate::battery::profile::Profile::from_spec(spec).unwrap();
            settings.config.battery.temperature_c = temperature_c;
            let mut c = Controller::new(settings, Seconds(0.0));
            for k in 1..=50 {
                c.on_sample(&Sample::new(
                    Seconds(f64::from(k) * 0.1),
                    Volts(16.6),
                    Amps(0.2),
                ));
            }
            let heartbeat = |armed: bool| {
                let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
                if armed {
                    base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                }
                MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: 0,
                    mavtype: MavType::MAV_TYPE_HEXAROTOR,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    base_mode,
                    system_status: MavState::MAV_STATE_STANDBY,
                    mavlink_version: 3,
                })
            };
            let ap = c.autopilot.header();
            let mut out = Vec::new();
            c.on_message(Seconds(5.0), &ap, &heartbeat(false), &mut Vec::new());
            c.on_message(Seconds(6.0), &ap, &heartbeat(true), &mut out);
            let chunks: Vec<Vec<u8>> = out
                .iter()
                .filter_map(|a| match a {
                    Action::Send {
                        msg: MavMessage::STATUSTEXT(t),
                        ..
                    } => Some(t.text.to_vec()),
                    _ => None,
                })
                .collect();
            let joined = telemetry::join_status_text(chunks.iter().map(|c| c.as_slice()));
            joined
                .split("socpilot: ")
                .filter(|t| t.contains("less usable capacity"))
                .map(str::to_string)
                .collect::<Vec<_>>()
        };
        let cold = arming_texts(Some(-8.0));
        assert_eq!(cold.len(), 1, "{cold:?}");
        assert!(cold[0].contains("pack at -8 °C: "), "{}", cold[0]);
        assert!(arming_texts(Some(25.0)).is_empty());
        assert!(arming_texts(None).is_empty());
    }

    /// Every release reason, the match making a new one fail to compile
    /// until it is listed here.
    fn all_reasons() -> Vec<ReleaseReason> {
        use ReleaseReason::*;
        let all = [
            ModeOff,
            Starting,
            ShuttingDown,
            AutopilotLost,
            Disarmed,
            WrongMode,
            NoSensorData,
            SensorInvalid,
            SensorStale,
            NoAltitude,
            NoStartingValue,
            DoubleCompensation,
            GuidedTimeoutTooLong,
            ThrustReadAsClimbRate,
            StorageWear,
            AltitudeTooSlow,
            Settling,
            ReleaseLimit,
        ];
        for r in all {
            match r {
                ModeOff
                | Starting
                | ShuttingDown
                | AutopilotLost
                | Disarmed
                | WrongMode
                | NoSensorData
                | SensorInvalid
                | SensorStale
                | NoAltitude
                | NoStartingValue
                | DoubleCompensation
                | GuidedTimeoutTooLong
                | ThrustReadAsClimbRate
                | StorageWear
                | AltitudeTooSlow
                | Settling
                | ReleaseLimit => {}
            }
        }
        all.to_vec()
    }

    /// A command from a system not allowed to give one is refused and
    /// observed as such, only if it would have been served from one that
    /// is: a broadcast to component 0 is served from no one.
    #[test]
    fn refused_commands_are_observed_as_served_ones_would_be() {
        let mut c = Controller::new(crate::config::Config::defaults(), Seconds(0.0));
        let commands = |c: &mut Controller, component: u8| {
            let mut out = Vec::new();
            let msg = MavMessage::COMMAND_LONG(mavlink::dialects::common::COMMAND_LONG_DATA {
                command: MavCmd::MAV_CMD_REQUEST_MESSAGE,
                param1: 147.0,
                target_system: 1,
                target_component: component,
                ..Default::default()
            });
            let header = MavHeader {
                system_id: 42,
                component_id: 1,
                sequence: 0,
            };
            c.on_message(Seconds(1.0), &header, &msg, &mut out);
            out.iter()
                .filter(|a| matches!(a, Action::Observe(Observation::Command { .. })))
                .count()
        };
        assert_eq!(commands(&mut c, 0), 0);
        assert_eq!(commands(&mut c, 191), 1);
        assert_eq!(commands(&mut c, 180), 1);
    }

    fn power_module_controller(battery_id: u8) -> Controller {
        let mut s = crate::config::Config::defaults();
        s.config.sensor.source = SensorSource::Mavlink;
        s.config.sensor.mavlink_battery_id = battery_id;
        Controller::new(s, Seconds(0.0))
    }

    fn battery_status(id: u8, mv: u16, ca: i16) -> MavMessage {
        let mut voltages = [u16::MAX; 10];
        voltages[0] = mv;
        MavMessage::BATTERY_STATUS(mavlink::dialects::common::BATTERY_STATUS_DATA {
            id,
            voltages,
            current_battery: ca,
            ..Default::default()
        })
    }

    fn sys_status(mv: u16, ca: i16) -> MavMessage {
        MavMessage::SYS_STATUS(mavlink::dialects::common::SYS_STATUS_DATA {
            voltage_battery: mv,
            current_battery: ca,
            ..Default::default()
        })
    }

    /// BATTERY_STATUS of the configured battery is the sensor; SYS_STATUS
    /// stands in only while none has come for a few seconds; another
    /// battery, another sender and socpilot's own messages are not read.
    #[test]
    fn the_power_module_reading_comes_from_one_message() {
        let mut c = power_module_controller(1);
        let ap = c.autopilot.header();
        let t = |s: f64| Seconds(s);
        assert!(
            c.sample_from(t(0.0), &ap, &sys_status(16_000, 500))
                .is_none()
        );
        let mut c = power_module_controller(0);
        let got = c
            .sample_from(t(0.0), &ap, &sys_status(16_000, 500))
            .unwrap();
        assert_eq!((got.volts.0, got.amps.0), (16.0, 5.0));
        let got = c
            .sample_from(t(0.1), &ap, &battery_status(0, 15_900, 600))
            .unwrap();
        assert_eq!((got.volts.0, got.amps.0), (15.9, 6.0));
        // SYS_STATUS now repeats what BATTERY_STATUS said: not taken.
        assert!(
            c.sample_from(t(0.2), &ap, &sys_status(15_800, 700))
                .is_none()
        );
        assert!(
            c.sample_from(t(0.3), &ap, &battery_status(1, 12_000, 100))
                .is_none()
        );
        let other = mavlink::MavHeader { system_id: 7, ..ap };
        assert!(
            c.sample_from(t(0.3), &other, &battery_status(0, 12_000, 100))
                .is_none()
        );
        let mine = c.battery.header();
        assert!(
            c.sample_from(t(0.3), &mine, &battery_status(0, 12_000, 100))
                .is_none()
        );
        // No BATTERY_STATUS for over 3 s: SYS_STATUS again.
        assert!(
            c.sample_from(t(3.2), &ap, &sys_status(15_800, 700))
                .is_some()
        );
        // Unknown current: an invalid sample, not a number.
        let bad = c
            .sample_from(t(3.5), &ap, &battery_status(0, 15_800, -1))
            .unwrap();
        assert!(!bad.is_usable());
    }

    /// The autopilot's BATTERY_STATUS `temperature` (cdegC) comes with its
    /// reading; INT16_MAX is unknown, and SYS_STATUS has none.
    #[test]
    fn the_power_module_temperature_comes_with_its_reading() {
        let mut c = power_module_controller(0);
        let ap = c.autopilot.header();
        let with_temperature = |cdegc: i16| {
            let MavMessage::BATTERY_STATUS(mut b) = battery_status(0, 15_900, 600) else {
                unreachable!()
            };
            b.temperature = cdegc;
            MavMessage::BATTERY_STATUS(b)
        };
        let got = c
            .sample_from(Seconds(0.0), &ap, &with_temperature(2750))
            .unwrap();
        assert_eq!(got.temperature, Some(crate::units::Celsius(27.5)));
        assert!(got.is_usable());
        let got = c
            .sample_from(Seconds(0.1), &ap, &with_temperature(-1050))
            .unwrap();
        assert_eq!(got.temperature, Some(crate::units::Celsius(-10.5)));
        let got = c
            .sample_from(Seconds(0.2), &ap, &with_temperature(i16::MAX))
            .unwrap();
        assert_eq!(got.temperature, None);
        let got = c
            .sample_from(Seconds(3.5), &ap, &sys_status(15_800, 700))
            .unwrap();
        assert_eq!(got.temperature, None);
    }

    /// 20 Hz data keep the configured staleness limit; 2 Hz data widen
    /// it instead of reading as stale, up to 2 s.
    #[test]
    fn the_reading_rate_is_learnt() {
        let mut c = power_module_controller(0);
        let ap = c.autopilot.header();
        for k in 0..40 {
            let now = Seconds(f64::from(k) * 0.05);
            let s = c
                .sample_from(now, &ap, &battery_status(0, 16_000, 500))
                .unwrap();
            c.on_sample(&s);
        }
        assert_eq!(c.data_health(Seconds(1.95 + 0.2)), DataHealth::Fresh);
        assert_eq!(c.data_health(Seconds(1.95 + 0.3)), DataHealth::Stale);
        // 2 Hz: fresh 0.9 s after a reading, stale after 2 s.
        let mut c = power_module_controller(0);
        for k in 0..10 {
            let now = Seconds(f64::from(k) * 0.5);
            let s = c
                .sample_from(now, &ap, &battery_status(0, 16_000 - k as u16, 500))
                .unwrap();
            c.on_sample(&s);
        }
        assert_eq!(c.data_health(Seconds(4.5 + 0.9)), DataHealth::Fresh);
        assert_eq!(c.data_health(Seconds(4.5 + 2.1)), DataHealth::Stale);
    }

    /// The texts a pilot sees in every flight fit one STATUSTEXT, so no
    /// ground station shows them in pieces.
    #[test]
    fn routine_texts_fit_one_chunk() {
        let mut texts = Vec::new();
        for r in all_reasons() {
            texts.push(format!("socpilot: override off: {r}"));
        }
        for m in [
            ThrustMode::Off,
            ThrustMode::Setpoint,
            ThrustMode::Feedforward,
            ThrustMode::Rc,
        ] {
            texts.push(format!("socpilot: override on ({} mode)", m.words()));
        }
        for t in [offboard::READY_TEXT, offboard::ASKING_TEXT] {
            texts.push(format!("socpilot: {t}"));
        }
        for period in [MAX_ALTITUDE_PERIOD_S + 1e-3, 0.25, 10.0] {
            texts.push(format!("socpilot: {}", altitude_slow_text(period)));
        }
        for s in [
            ChargeState::Unknown,
            ChargeState::Ok,
            ChargeState::Low,
            ChargeState::Critical,
            ChargeState::Emergency,
        ] {
            texts.push(format!("socpilot: {}", charge_text(s, 100.0)));
        }
        for f in Faults::all().iter() {
            let words = f.words();
            assert_eq!(words.len(), 1);
            assert!(!words[0].contains("unknown"), "{f:?}");
            texts.push(format!("socpilot: battery: {}", words[0]));
        }
        for t in &texts {
            assert!(
                t.len() <= STATUSTEXT_CHUNK_BYTES,
                "{t:?} is {} bytes",
                t.len()
            );
            assert!(!t.contains("::") && !t.contains('{'), "{t:?}");
        }
    }
}
