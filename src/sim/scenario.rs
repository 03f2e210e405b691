//! Lockstep scenarios: the world, the fake autopilot and socpilot's
//! controller core (the daemon's own: sampler on the simulated AD7997,
//! estimator, kb, output modes, engagement policy, autopilot set-up) step
//! together in one loop, with no sockets and no wall clock, so a run is
//! deterministic for a given seed. Everything crosses between socpilot and
//! the autopilot as the MAVLink messages the core builds and reads.
//!
//! A run may be given a schedule of faults ([`crate::sim::faults`]): the
//! chip's go onto the simulated AD7997 on its clock, a link loss drops
//! every message between the two in its window, and the saturating sensor
//! swaps the pack for a 6S one before the run starts. The runner watches
//! the controller's ticks and STATUSTEXTs for the override's transitions,
//! which the script judges.

use std::time::Instant;

use mavlink::MavHeader;
use mavlink::dialects::common::MavMessage;
use serde::Serialize;

use crate::battery::estimator::SocStatus;
use crate::config::front_end::{Current, ExpectedLoad};
use crate::config::{SensorSource, Settings};
use crate::control::ThrustMode;
use crate::controller::{Action, Controller, Observation};
use crate::hw::clock::Clock;
use crate::hw::sampler::{Sampler, SamplerEvent};
use crate::link::ids::{ComponentId, Identity, SystemId};
use crate::sim::actuator::ActuatorModel;
use crate::sim::autopilot::{AutopilotConfig, AutopilotCore, AutopilotParams};
use crate::sim::faults::FaultSchedule;
use crate::sim::metrics::{StepResponse, Transition};
use crate::sim::script::{FaultOutcome, Reported, Script};
use crate::sim::trace::TraceRow;
use crate::sim::world::{World, WorldConfig};
use crate::units::Seconds;

/// The runs `socpilot sim --scenario` offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum ScenarioKind {
    /// The paper's bench test: a constant thrust set-point on one actuator
    /// from 100 % to 10 % SOC.
    Bench,
    /// The paper's flight: take off to 5 m, hold with a 1 m step every
    /// 3 minutes until 10 % SOC.
    Hover,
    /// The step test of the ArduCopter SITL comparison: take off to 10 m,
    /// then fly 10 ↔ 12 m steps every 15 s (GUIDED position targets, or
    /// socpilot's set-points in GUIDED_NOGPS) until 10 % SOC; each step is
    /// judged over the 10 s after it.
    Steps,
    /// Constant 55 % throttle until the loaded voltage falls below 3.0 V
    /// per cell (the characterisation run; its CSV feeds calibration).
    Discharge,
    /// 1 min at 50 % throttle, 1 min off (`--pulse-s`), until the loaded
    /// voltage falls below 3.25 V per cell (the OCV mapping run).
    Square,
}

/// Who compensates the battery, if anyone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SimMode {
    /// No compensation: in the flights ArduCopter's own altitude control
    /// (AC_PosControl, hover learning on); on the bench the pilot's
    /// constant throttle.
    Off,
    /// ArduCopter's own altitude control with its voltage compensation:
    /// MOT_BAT_VOLT_MAX at the pack's full voltage, MOT_BAT_VOLT_MIN at
    /// its empty one (flights only).
    ApVolt,
    /// The autopilot's PX4-style voltage scaling of thrust
    /// (× V_charged / (V_cell + R·I), clamped to [1, 1.3]) on the classic
    /// PID altitude loop.
    Px4,
    /// socpilot runs eq. 15 and sends SET_ATTITUDE_TARGET thrust in
    /// GUIDED_NOGPS.
    Setpoint,
    /// socpilot writes the autopilot's hover thrust MOT_THST_HOVER = base·kb.
    Feedforward,
    /// socpilot overrides the throttle channel: PWM map of base·kb.
    Rc,
}

impl SimMode {
    /// The modes that make sense in `scenario`, baselines first.
    pub fn for_scenario(scenario: ScenarioKind) -> &'static [SimMode] {
        match scenario {
            ScenarioKind::Bench => &[SimMode::Off, SimMode::Px4, SimMode::Rc],
            ScenarioKind::Hover | ScenarioKind::Steps => &[
                SimMode::Off,
                SimMode::ApVolt,
                SimMode::Px4,
                SimMode::Feedforward,
                SimMode::Setpoint,
            ],
            ScenarioKind::Discharge | ScenarioKind::Square => &[SimMode::Off],
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            SimMode::Off => "off",
            SimMode::ApVolt => "ap-volt",
            SimMode::Px4 => "px4",
            SimMode::Setpoint => "setpoint",
            SimMode::Feedforward => "feedforward",
            SimMode::Rc => "rc",
        }
    }
}

impl ScenarioKind {
    /// Whether the vehicle flies (the hover flight and the step test), as
    /// opposed to sitting on a thrust stand.
    pub fn flies(self) -> bool {
        matches!(self, ScenarioKind::Hover | ScenarioKind::Steps)
    }

    pub fn name(self) -> &'static str {
        match self {
            ScenarioKind::Bench => "bench",
            ScenarioKind::Hover => "hover",
            ScenarioKind::Steps => "steps",
            ScenarioKind::Discharge => "discharge",
            ScenarioKind::Square => "square",
        }
    }
}

/// Why a scenario could not run.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("mode {mode} does not apply to the {scenario} scenario (use one of: {allowed})")]
    ModeNotApplicable {
        mode: &'static str,
        scenario: &'static str,
        allowed: String,
    },
    #[error("invalid simulation setting {0}")]
    Invalid(#[from] crate::validate::FieldError),
    #[error("faults are scheduled into the hover scenario only, not {0}")]
    FaultsNeedHover(&'static str),
    #[error("cannot make the saturating sensor's 6S pack: {0}")]
    SaturatingPack(#[source] crate::battery::profile::ProfileError),
}

/// One run's settings.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub scenario: ScenarioKind,
    pub mode: SimMode,
    /// socpilot's configuration and the pack profile (packs in parallel
    /// already applied).
    pub settings: Settings,
    pub world: WorldConfig,
    pub seed: u64,
    /// Cut the scenario short after this much simulated time.
    pub max_duration_s: Option<f64>,
    /// Physics rate of the world and the autopilot.
    pub physics_hz: f64,
    /// Interval of the logged time series (0: none).
    pub trace_interval_s: f64,
    /// The square scenario's load-on and rest time, each (the paper's
    /// minute; a small pack needs shorter pulses for enough rests).
    pub pulse_s: f64,
    /// What goes wrong during the flight (hover only; none by default).
    pub faults: FaultSchedule,
    /// The fake autopilot's GUID_TIMEOUT, s. `None`: in set-point mode
    /// socpilot's installation value (`safety.max_guid_timeout_s`, which
    /// socpilot asks for), else ArduCopter's default 3 s.
    pub guid_timeout_s: Option<f64>,
    /// How the fake autopilot's power module reads and sends the pack,
    /// which socpilot takes as its sensor with `sensor.source =
    /// "mavlink"` (instead of the simulated AD7997).
    pub power_module: crate::sim::autopilot::PowerModuleModel,
}

impl RunOptions {
    /// The scenario's defaults on `settings`: the flights on ArduPilot
    /// SITL-style motors, gusts only in the hover flight (the step test is
    /// in calm air, as SITL is by default), one actuator with the paper's
    /// thrust law clamped to a thrust stand for bench runs. The front-end
    /// is the configuration's, as it would fly: whether it can measure this
    /// vehicle is [`expected_load`](Self::expected_load)'s question, asked
    /// once by the caller.
    pub fn new(scenario: ScenarioKind, mode: SimMode, settings: Settings, seed: u64) -> Self {
        let mut world = WorldConfig::default();
        if scenario.flies() {
            world.motors = crate::sim::world::MotorLaw::Sitl;
            if scenario == ScenarioKind::Steps {
                world.gust_rms_mps = 0.0;
            }
        } else {
            world.gust_rms_mps = 0.0;
            world.bench = true;
            world.airframe.motors = 1;
        }
        Self {
            scenario,
            mode,
            settings,
            world,
            seed,
            max_duration_s: None,
            physics_hz: 512.0,
            trace_interval_s: 0.1,
            pulse_s: 60.0,
            faults: FaultSchedule::default(),
            guid_timeout_s: None,
            power_module: Default::default(),
        }
    }

    /// These options with the saturating sensor built in, when the
    /// schedule asks for it: the profile scaled to 6S
    /// ([`crate::sim::faults::six_cell`]) on the configured (4S) divider
    /// and reference, starting at the SOC where the hover's sag pulls the
    /// pack through the voltage channel's full scale 90 s in
    /// ([`crate::sim::faults::SATURATING_CROSSING_S`]). This skips on
    /// purpose the configuration check that would refuse such a divider:
    /// the case is the fault.
    pub fn resolved(&self) -> Result<std::borrow::Cow<'_, Self>, ScenarioError> {
        if !self.faults.saturating {
            return Ok(std::borrow::Cow::Borrowed(self));
        }
        let mut o = self.clone();
        o.settings.profile = crate::sim::faults::six_cell(&self.settings.profile)
            .map_err(ScenarioError::SaturatingPack)?;
        o.world.start_soc_pct = crate::sim::faults::saturating_start_soc_pct(
            &o.settings.profile,
            &o.world,
            &o.settings.config.adc,
            crate::sim::faults::SATURATING_CROSSING_S,
        );
        Ok(std::borrow::Cow::Owned(o))
    }
}

impl RunOptions {
    /// The currents the simulated vehicle draws, for the front-end check:
    /// every motor at full throttle on the full, rested truth pack (the
    /// peak), and at the scenario's own throttle (the hover throttle the
    /// airframe is sized for, or the bench pilot's) on the same pack.
    pub fn expected_load(&self) -> ExpectedLoad {
        let profile = &self.settings.profile;
        let model = ActuatorModel::new(profile.actuator());
        let full_v = crate::battery::model::PackModel::new(profile, self.world.mismatch())
            .elements(1.0)
            .e0;
        let motors = self.world.airframe.motors;
        let amps = |throttle: f64| {
            f64::from(motors) * model.current_a(model.static_thrust_g(throttle, full_v), full_v)
        };
        let what = |at: &str| {
            let n = if motors == 1 {
                "1 motor".to_string()
            } else {
                format!("{motors} motors")
            };
            format!(
                "the simulated vehicle's {} scenario ({n} at {at} on a full pack)",
                self.scenario.name()
            )
        };
        let throttle = match self.scenario {
            ScenarioKind::Hover | ScenarioKind::Steps => self.world.airframe.hover_throttle,
            other => pilot_throttle(other, &model, bench_reference_g(profile.name()), full_v),
        };
        ExpectedLoad {
            peak: Current {
                amps: amps(1.0),
                what: what("full throttle"),
            },
            nominal: Some(Current {
                amps: amps(throttle),
                what: what(&format!("its throttle {throttle:.2}")),
            }),
        }
    }
}

/// The bench pilot's constant throttle in `scenario` (none in the hover,
/// where the autopilot flies): the bench test's reference thrust at
/// `full_v`, or the characterisation runs' fixed throttles.
fn pilot_throttle(
    scenario: ScenarioKind,
    model: &ActuatorModel,
    bench_ref_g: f64,
    full_v: f64,
) -> f64 {
    match scenario {
        ScenarioKind::Bench => throttle_for(model, bench_ref_g, full_v),
        ScenarioKind::Discharge => 0.55,
        ScenarioKind::Square => 0.5,
        ScenarioKind::Hover | ScenarioKind::Steps => 0.0,
    }
}

/// The figures of one run (the `--json` object).
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    pub scenario: &'static str,
    pub battery: String,
    pub mode: &'static str,
    pub seed: u64,
    /// The paper's bench metric e (EMA, %); bench only.
    pub thrust_error_pct: Option<f64>,
    /// Plain RMS thrust error against the reference, %; bench only.
    pub thrust_rms_pct: Option<f64>,
    /// Altitude error outside the 30 s after each step, m; hover only.
    pub alt_max_abs_err_m: Option<f64>,
    pub alt_rms_err_m: Option<f64>,
    /// Largest step IAE over the smallest; flights only.
    pub alt_consistency: Option<f64>,
    /// The steps' IAE, overshoot and their trend over the discharge;
    /// flights only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step_summary: Option<crate::sim::metrics::StepSummary>,
    /// The autopilot's MOT_THST_HOVER, thrust demand and ESC output at the
    /// first and the last step; flights only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hover_trend: Option<crate::sim::metrics::HoverTrend>,
    /// socpilot's SOC estimate against the truth, percentage points.
    pub soc_max_abs_err_pp: Option<f64>,
    pub soc_rms_err_pp: Option<f64>,
    pub final_soc_pct: f64,
    /// Samples whose voltage or current input sat at full scale
    /// ([`Controller::over_range_samples`]); lockstep runs only (the
    /// real-time service keeps its controller to itself).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub over_range_samples: Option<u64>,
    /// Samples the estimator found far from its model for their current
    /// ([`Controller::spike_samples`]), and the STATUSTEXTs that raised
    /// them; lockstep runs only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spike_samples: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spike_reports: Option<u64>,
    /// Samples the controller was given ([`Controller::samples`]);
    /// lockstep runs only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub samples: Option<u64>,
    /// Parameter writes the fake autopilot saved to storage (ArduPilot
    /// saves each PARAM_SET that changes a value); lockstep runs only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub param_saves: Option<u64>,
    pub sim_s: f64,
    pub wall_s: f64,
    /// Per set-point step (hover).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub steps: Vec<StepResponse>,
    /// Times the override was released in flight (armed, after take-off).
    pub releases: u64,
    /// Largest |altitude − target| after any release or engagement in
    /// flight, until the next one or until settled (10 s), m.
    pub max_transition_excursion_m: Option<f64>,
    /// Whether the vehicle touched the ground while it should have been
    /// flying (armed, after take-off).
    pub ground_contact: bool,
    /// Every release and engagement in flight (hover).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub transitions: Vec<Transition>,
    /// Each scheduled fault with the excursion around it.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<FaultOutcome>,
    /// Largest of the faults' excursions, m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_fault_excursion_m: Option<f64>,
    /// For a real-time run (`--realtime`): whether the host kept up.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub realtime: Option<crate::sim::realtime::Honesty>,
}

impl RunReport {
    /// Simulated seconds per wall-clock second.
    pub fn speedup(&self) -> f64 {
        self.sim_s / self.wall_s.max(1e-9)
    }
}

/// A finished run: its figures and, if asked for, its time series.
#[derive(Debug, Clone)]
pub struct RunResult {
    pub report: RunReport,
    pub trace: Vec<TraceRow>,
}

/// The bench scenario's thrust reference: the paper's 900 g (Zippy) and
/// 1100 g (MaxAmps); 1000 g for other packs.
pub fn bench_reference_g(profile_name: &str) -> f64 {
    if profile_name.starts_with("zippy") {
        900.0
    } else if profile_name.starts_with("maxamps") {
        1100.0
    } else {
        1000.0
    }
}

/// The throttle at which the actuator gives `thrust_g` at `volts`.
fn throttle_for(model: &ActuatorModel, thrust_g: f64, volts: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if model.static_thrust_g(mid, volts) < thrust_g {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Rate of the altitude stream socpilot asks for in set-point mode.
pub(crate) const ALTITUDE_STREAM_HZ: f64 = 50.0;

/// Runs one scenario to its end.
pub fn run(opts: &RunOptions) -> Result<RunResult, ScenarioError> {
    run_with_progress(opts, &mut |_| {})
}

/// Checks that `opts.mode` applies to `opts.scenario`.
pub(crate) fn check_mode(opts: &RunOptions) -> Result<(), ScenarioError> {
    let allowed = SimMode::for_scenario(opts.scenario);
    if !allowed.contains(&opts.mode) {
        return Err(ScenarioError::ModeNotApplicable {
            mode: opts.mode.name(),
            scenario: opts.scenario.name(),
            allowed: allowed
                .iter()
                .map(|m| m.name())
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    opts.world.validate()?;
    if !opts.faults.is_empty() && opts.scenario != ScenarioKind::Hover {
        return Err(ScenarioError::FaultsNeedHover(opts.scenario.name()));
    }
    Ok(())
}

/// As [`run`], calling `progress` now and then with the fraction done
/// (0..1, by discharge towards the end SOC, or by time when cut short).
pub fn run_with_progress(
    opts: &RunOptions,
    progress: &mut dyn FnMut(f64),
) -> Result<RunResult, ScenarioError> {
    check_mode(opts)?;
    let wall = Instant::now();
    let opts = opts.resolved()?;
    let mut r = Runner::new(&opts)?;
    r.run(progress);
    Ok(r.finish(wall).0)
}

/// One input the lockstep run gave socpilot's controller core, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum ControllerInput {
    Sample(crate::sample::Sample),
    Message {
        now: Seconds,
        header: MavHeader,
        msg: Box<MavMessage>,
    },
    /// An altitude target from the scenario (as a ground station's), and
    /// when it was given.
    AltitudeTarget {
        altitude_m: f64,
        at: Seconds,
    },
    /// A control tick, with the scenario's own gate on engaging.
    Tick {
        now: Seconds,
        allow_engagement: bool,
    },
    /// Time for socpilot's BATTERY_STATUS (`mavlink.battery_status_hz`).
    BatteryStatus(Seconds),
}

/// A run's record of what socpilot's controller was given and what it
/// sent, to drive the daemon's handlers with the same inputs.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The settings the controller was built with.
    pub settings: Settings,
    pub inputs: Vec<ControllerInput>,
    /// Every message the controller sent, with its sender.
    pub sent: Vec<(Identity, MavMessage)>,
    /// Every message a link loss dropped, either way.
    pub lost: Vec<LostMessage>,
}

/// A message a scheduled link loss dropped.
#[derive(Debug, Clone, PartialEq)]
pub struct LostMessage {
    pub now: Seconds,
    /// From socpilot to the autopilot (else the other way).
    pub to_autopilot: bool,
    pub msg: MavMessage,
}

/// As [`run`], recording every input to socpilot's controller and every
/// message it sent.
pub fn run_recorded(opts: &RunOptions) -> Result<(RunResult, Recording), ScenarioError> {
    check_mode(opts)?;
    let wall = Instant::now();
    let opts = opts.resolved()?;
    let mut r = Runner::new(&opts)?;
    r.recording = Some(Recording {
        settings: r.settings.clone(),
        inputs: Vec::new(),
        sent: Vec::new(),
        lost: Vec::new(),
    });
    r.run(&mut |_| {});
    let (result, recording) = r.finish(wall);
    Ok((result, recording.expect("set above")))
}

/// What a run of `opts` needs besides the world, whether lockstep or in
/// real time: socpilot's settings for the mode, the fake autopilot's
/// configuration and the scenario's script.
pub(crate) struct Prepared {
    pub settings: Settings,
    pub autopilot: AutopilotConfig,
    pub script: Script,
}

impl Prepared {
    pub fn new(opts: &RunOptions) -> Self {
        let mut settings = opts.settings.clone();
        let profile = settings.profile.clone();
        let model = ActuatorModel::new(profile.actuator());
        let bench_ref_g = bench_reference_g(profile.name());
        // The full pack's voltage the moment it carries the bench load (the
        // series resistance's sag; the RC pairs have not charged yet): what
        // a PWM sweep on a full pack sees.
        let full_v = {
            let el = crate::battery::model::PackModel::new(&profile, opts.world.mismatch())
                .elements(opts.world.start_soc_pct / 100.0);
            let mut v = el.e0;
            for _ in 0..20 {
                let throttle = throttle_for(&model, bench_ref_g, v);
                let thrust = model.static_thrust_g(throttle, v);
                v = el.e0 - model.current_a(thrust, v) * el.rs;
            }
            v
        };

        // socpilot's output mode for this run.
        let thrust_mode = match opts.mode {
            SimMode::Off | SimMode::ApVolt | SimMode::Px4 => ThrustMode::Off,
            SimMode::Setpoint => ThrustMode::Setpoint,
            SimMode::Feedforward => ThrustMode::Feedforward,
            SimMode::Rc => ThrustMode::Rc,
        };
        let c = &mut settings.config;
        c.thrust.mode = thrust_mode;
        if opts.mode == SimMode::Rc {
            // The bench: base thrust is the reference, and the PWM map is
            // the one measured on a full pack (as Table 1's 1006 g at
            // 1.54 ms implies), which differs from the bench-supply map by
            // (V_full / V_ref)^n.
            c.thrust.rc.base_thrust_g = bench_ref_g;
            let scale = model.static_thrust_g(0.55, full_v)
                / model.static_thrust_g(0.55, profile.actuator().reference_v);
            c.thrust.pwm.a_ms_per_g /= scale;
            c.thrust.pwm.min_ms = crate::sim::actuator::ESC_MIN_MS;
            c.thrust.pwm.max_ms = crate::sim::actuator::ESC_MAX_MS;
        }
        if opts.mode == SimMode::Setpoint {
            c.thrust.rate_hz = ALTITUDE_STREAM_HZ;
        }

        // The vehicle's ids as socpilot is configured to expect them.
        let system = SystemId(settings.config.mavlink.system_id);
        let mut ap_cfg = AutopilotConfig {
            identity: Identity::new(
                system,
                ComponentId(settings.config.mavlink.autopilot_component),
            ),
            companion_system: system,
            power_module: opts.power_module,
            params: flight_params(opts, &settings),
            ..AutopilotConfig::default()
        };
        ap_cfg.params.bat_n_cells = u8::try_from(profile.cells()).unwrap_or(u8::MAX);
        ap_cfg.params.batt_capacity_mah = profile.capacity_ah() * 1000.0;
        if opts.mode == SimMode::Px4 {
            ap_cfg.params.mc_bat_scale_en = true;
        }
        if opts.mode == SimMode::ApVolt {
            let (full, empty) = pack_voltage_range(&profile);
            ap_cfg.params.mot_bat_volt_max = full;
            ap_cfg.params.mot_bat_volt_min = empty;
        }
        if opts.mode == SimMode::Feedforward {
            // socpilot writes MOT_THST_HOVER; the learner would fight it
            // (socpilot warns when it is on).
            ap_cfg.params.mot_hover_learn = 0;
        }
        if opts.mode == SimMode::Setpoint {
            // The installation socpilot's guide describes: thrust as
            // thrust, and a guided timeout short enough that a lost link
            // leaves the vehicle on its last set-point only briefly.
            ap_cfg.params.guid_options = crate::link::messages::GUID_OPTIONS_THRUST_AS_THRUST;
            ap_cfg.params.guid_timeout_s = settings.config.safety.max_guid_timeout_s;
        }
        if let Some(t) = opts.guid_timeout_s {
            ap_cfg.params.guid_timeout_s = t;
        }
        if opts.mode == SimMode::Rc {
            // RC overrides are accepted from the ground station's id only:
            // the installation names the companion as that station.
            ap_cfg.params.sysid_mygcs = system.get();
        }
        Self {
            settings,
            autopilot: ap_cfg,
            script: Script::new(
                opts,
                bench_ref_g,
                pilot_throttle(opts.scenario, &model, bench_ref_g, full_v),
            ),
        }
    }
}

/// The autopilot's parameters for `opts` before the mode's own: in the
/// flights ArduCopter's defaults hovering at socpilot's `kff` (what
/// MOT_THST_HOVER learns on a full pack: the world is sized so), except
/// for the PX4-style baseline, which keeps the classic PID loop tuned like
/// socpilot's eq. 15 on the same motors (their thrust curve linearised, as
/// PX4's THR_MDL_FAC does); on the bench the classic fake.
fn flight_params(opts: &RunOptions, settings: &Settings) -> AutopilotParams {
    let alt = &settings.config.altitude;
    let classic = AutopilotParams {
        alt_p: alt.kp,
        alt_i: alt.ki,
        alt_d: alt.kd,
        alt_imax: alt.integral_limit,
        mot_thst_hover: alt.kff,
        ..AutopilotParams::default()
    };
    if !opts.scenario.flies() {
        return classic;
    }
    let ardu = AutopilotParams::arducopter(alt.kff);
    if opts.mode == SimMode::Px4 {
        return AutopilotParams {
            mot_thst_expo: ardu.mot_thst_expo,
            mot_spin_min: ardu.mot_spin_min,
            mot_spin_max: ardu.mot_spin_max,
            ..classic
        };
    }
    ardu
}

/// The pack's full voltage (its open-circuit voltage at 100 %) and its
/// empty one (cell_v_min a cell, where it is deeply discharged): what an
/// installer sets MOT_BAT_VOLT_MAX and _MIN to, V.
pub fn pack_voltage_range(profile: &crate::battery::profile::Profile) -> (f64, f64) {
    let model =
        crate::battery::model::PackModel::new(profile, crate::battery::model::Mismatch::NONE);
    let empty = profile.spec.cell_v_min * f64::from(profile.cells());
    (model.elements(1.0).e0, empty)
}

/// socpilot's sampler on the simulated chip, in the world's virtual time.
type SimSampler = Sampler<
    crate::sim::ad7997::SimAd7997<std::sync::Arc<crate::hw::clock::ManualClock>>,
    std::sync::Arc<crate::hw::clock::ManualClock>,
>;

struct Runner<'a> {
    opts: &'a RunOptions,
    world: World,
    sampler: SimSampler,
    /// socpilot's controller core, as the daemon drives it.
    controller: Controller,
    /// What the controller asked for and has not been delivered yet.
    actions: Vec<Action>,
    autopilot: AutopilotCore,
    ap_header: MavHeader,
    dt: f64,
    t: f64,
    throttle: f64,
    next_tick: f64,
    /// When socpilot's next BATTERY_STATUS is due (`battery_status_hz`).
    next_battery_status: f64,
    tick_period: f64,
    reported: Reported,
    script: Script,
    /// The settings the controller was built with.
    settings: Settings,
    /// When recording: the controller's inputs and what it sent.
    recording: Option<Recording>,
    /// STATUSTEXTs that raised voltage spikes to the ground station.
    spike_reports: u64,
    /// Samples of a sampler tick that came out after the world's present
    /// (it blocked on the bus), with when it came out.
    held: std::collections::VecDeque<(f64, crate::sample::Sample)>,
}

impl<'a> Runner<'a> {
    fn new(opts: &'a RunOptions) -> Result<Self, ScenarioError> {
        let p = Prepared::new(opts);
        let settings = p.settings;
        let profile = settings.profile.clone();
        let (world, chip) = World::new(&profile, &settings.config.adc, &opts.world, opts.seed);
        let c = &settings.config;
        let sampler = Sampler::new(
            chip,
            &c.adc,
            &c.sampling,
            profile.cells(),
            world.clock().clone(),
        )?;
        opts.faults.inject(world.chip());
        let autopilot = AutopilotCore::new(p.autopilot);
        let ap_header = autopilot.identity().header();
        let tick_period = 1.0 / settings.config.thrust.rate_hz;
        Ok(Self {
            opts,
            world,
            sampler,
            controller: Controller::new(settings.clone(), Seconds(0.0)),
            actions: Vec::new(),
            autopilot,
            ap_header,
            dt: 1.0 / opts.physics_hz,
            t: 0.0,
            throttle: 0.0,
            next_tick: 0.0,
            next_battery_status: 0.0,
            tick_period,
            reported: Reported::default(),
            script: p.script,
            settings,
            recording: None,
            spike_reports: 0,
            held: std::collections::VecDeque::new(),
        })
    }

    /// Whether messages get through between socpilot and the autopilot.
    fn link_up(&self) -> bool {
        !self.opts.faults.link_down(self.t)
    }

    /// Notes a message the link loss dropped.
    fn lose(&mut self, now: Seconds, to_autopilot: bool, msg: &MavMessage) {
        if let Some(r) = &mut self.recording {
            r.lost.push(LostMessage {
                now,
                to_autopilot,
                msg: msg.clone(),
            });
        }
    }

    /// Hands the controller the held samples whose time has come.
    fn deliver_samples(&mut self) {
        while let Some(&(at, sample)) = self.held.front() {
            if at > self.t + 1e-12 {
                break;
            }
            self.held.pop_front();
            self.record(|| ControllerInput::Sample(sample));
            self.controller.on_sample(&sample);
        }
    }

    /// Tells the script what the controller's latest ticks said of the
    /// override, with the reason its STATUSTEXT gave for a change.
    fn watch_override(&mut self) {
        let texts = status_texts(&self.actions);
        self.spike_reports += texts
            .iter()
            .filter(|t| t.contains("voltage and current disagree"))
            .count() as u64;
        let reason = texts.iter().rev().find_map(|t| override_reason(t));
        let ticks: Vec<(Seconds, bool)> = self
            .actions
            .iter()
            .filter_map(|a| match a {
                Action::Observe(Observation::Tick { t, engaged, .. }) => Some((*t, *engaged)),
                _ => None,
            })
            .collect();
        for (t, engaged) in ticks {
            self.script.on_override(t.0, engaged, reason.clone());
        }
    }

    fn record(&mut self, input: impl FnOnce() -> ControllerInput) {
        if let Some(r) = &mut self.recording {
            r.inputs.push(input());
        }
    }

    /// A message from the autopilot to socpilot.
    fn hand_over(&mut self, now: Seconds, msg: &MavMessage) {
        let header = self.ap_header;
        self.record(|| ControllerInput::Message {
            now,
            header,
            msg: Box::new(msg.clone()),
        });
        self.controller
            .on_message(now, &header, msg, &mut self.actions);
        // With `sensor.source = "mavlink"` the power module's readings are
        // the samples, taken as the daemon takes them (from the message
        // recorded above: a replay derives them the same way).
        if let Some(sample) = self.controller.sample_from(now, &header, msg) {
            self.controller.on_sample(&sample);
        }
    }

    /// Delivers what the controller sends to the autopilot, and the
    /// autopilot's replies back to the controller, until neither has
    /// anything more to say.
    fn deliver(&mut self, now: Seconds) {
        let mut pending = std::mem::take(&mut self.actions);
        while !pending.is_empty() {
            let link_up = self.link_up();
            for action in pending.drain(..) {
                if let Action::Send { from, msg } = action {
                    // A lost link drops the message; socpilot still sent it.
                    if link_up {
                        for reply in self.autopilot.handle(now, &from.header(), &msg) {
                            self.hand_over(now, &reply);
                        }
                    } else {
                        self.lose(now, true, &msg);
                    }
                    if let Some(r) = &mut self.recording {
                        r.sent.push((from, msg));
                    }
                }
            }
            std::mem::swap(&mut pending, &mut self.actions);
        }
        self.actions = pending;
    }

    fn run(&mut self, progress: &mut dyn FnMut(f64)) {
        self.script.start(&mut self.autopilot);
        // socpilot is connected when the scenario starts: it hears the
        // autopilot's HEARTBEAT at t = 0, as over a link that was up before
        // the world started, and asks then for what its mode needs.
        let now = Seconds(0.0);
        let heartbeat = MavMessage::HEARTBEAT(self.autopilot.heartbeat());
        self.hand_over(now, &heartbeat);
        self.deliver(now);
        let mut k: u64 = 0;
        while !self.script.done() {
            self.step();
            k += 1;
            if k.is_multiple_of(16_384) {
                progress(self.script.fraction_done());
            }
        }
        progress(1.0);
    }

    fn step(&mut self) {
        let dt = self.dt;
        self.t += dt;
        let now = Seconds(self.t);
        let state = *self.world.step(dt, self.throttle);

        // socpilot's sampler on the simulated chip. A tick that blocked on
        // the bus comes out of `step` with the shared clock ahead of the
        // world; its samples reach the controller when the world gets
        // there, as from a sampler thread stuck in a transfer meanwhile.
        // (A transfer that succeeds ahead of the world integrates the pack
        // that far at the load of the moment: at most one timeout, once
        // per hang.)
        self.deliver_samples();
        while self.settings.config.sensor.source != SensorSource::Mavlink
            && self.held.is_empty()
            && self.sampler.next_due().0 <= self.t + 1e-12
        {
            let events = self.sampler.step();
            let out_at = self.sampler.clock().now().0;
            for ev in events {
                if let SamplerEvent::Sample { sample, .. } = ev {
                    self.held.push_back((out_at, sample));
                }
            }
            self.deliver_samples();
        }

        // The scenario's altitude targets reach socpilot as a ground
        // station's would.
        if let Some(target) = self.script.events(self.t, &state, &mut self.autopilot) {
            self.record(|| ControllerInput::AltitudeTarget {
                altitude_m: target,
                at: now,
            });
            self.controller.set_altitude_target(target, now);
        }

        // The autopilot flies.
        let sensors = state.autopilot_sensors();
        self.throttle = self.autopilot.step(now, dt, &sensors);
        let link_up = self.link_up();
        for msg in self.autopilot.telemetry(now) {
            if link_up {
                self.hand_over(now, &msg);
            } else {
                self.lose(now, false, &msg);
            }
        }
        self.deliver(now);

        // socpilot's control tick.
        if self.t + 1e-12 >= self.next_tick {
            self.next_tick += self.tick_period;
            self.control_tick(now);
        }

        self.script.observe(
            self.t,
            &state,
            &self.autopilot,
            self.throttle,
            self.reported,
        );
    }

    /// The run's result with the controller's and the autopilot's counts,
    /// and the recording if one was kept.
    fn finish(mut self, wall: Instant) -> (RunResult, Option<Recording>) {
        let over_range = self.controller.over_range_samples();
        let spikes = self.controller.spike_samples();
        let samples = self.controller.samples();
        let saves = self.autopilot.param_saves();
        let recording = self.recording.take();
        let mut result = self.script.finish();
        let report = &mut result.report;
        report.wall_s = wall.elapsed().as_secs_f64();
        report.over_range_samples = Some(over_range);
        report.spike_samples = Some(spikes);
        report.spike_reports = Some(self.spike_reports);
        report.samples = Some(samples);
        report.param_saves = Some(saves);
        (result, recording)
    }

    fn control_tick(&mut self, now: Seconds) {
        // The scenario's pilot lets socpilot take over only once the
        // take-off is over.
        let flying = !self.opts.scenario.flies() || self.script.takeoff_done();
        self.record(|| ControllerInput::Tick {
            now,
            allow_engagement: flying,
        });
        self.controller.allow_engagement(flying);
        let out = self.controller.control_tick(now, &mut self.actions);
        if self.t + 1e-12 >= self.next_battery_status {
            self.next_battery_status += 1.0 / self.settings.config.mavlink.battery_status_hz;
            self.record(|| ControllerInput::BatteryStatus(now));
            self.controller.battery_status(now, &mut self.actions);
        }
        self.watch_override();
        self.reported = Reported {
            soc_pct: if out.estimate.status == SocStatus::Unknown {
                f64::NAN
            } else {
                out.estimate.soc.0
            },
            kb: out.kb,
        };
        self.deliver(now);
    }
}

/// socpilot's STATUSTEXTs among `actions`, a split text's chunks joined.
fn status_texts(actions: &[Action]) -> Vec<String> {
    let mut texts: Vec<(u16, Vec<[u8; 50]>)> = Vec::new();
    for a in actions {
        if let Action::Send {
            msg: MavMessage::STATUSTEXT(st),
            ..
        } = a
        {
            match texts.last_mut() {
                Some((id, chunks)) if st.id != 0 && *id == st.id => chunks.push(*st.text),
                _ => texts.push((st.id, vec![*st.text])),
            }
        }
    }
    texts
        .iter()
        .map(|(_, chunks)| crate::link::telemetry::join_status_text(chunks.iter().map(|c| &c[..])))
        .collect()
}

/// The reason in an "override on/off…" STATUSTEXT: what
/// follows "off:", or the words after "on" (the mode).
fn override_reason(text: &str) -> Option<String> {
    const KEY: &str = "override ";
    let rest = &text[text.find(KEY)? + KEY.len()..];
    let why = rest
        .strip_prefix("off")
        .or_else(|| rest.strip_prefix("on"))?
        .trim_start_matches(':')
        .trim()
        .trim_start_matches('(')
        .trim_end_matches(')')
        .trim();
    (!why.is_empty()).then(|| why.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ap_volt_compensates_between_the_packs_full_and_empty_voltages() {
        let profile = crate::battery::profile::Profile::builtin("maxamps-11000-4s").unwrap();
        let (full, empty) = pack_voltage_range(&profile);
        assert!((full - 16.8).abs() < 1e-6, "{full}");
        assert!((empty - 12.0).abs() < 1e-9, "{empty}");
        // The flights fly ArduCopter's own control but for the PX4-style
        // baseline; the bench keeps the classic fake.
        let settings = crate::config::Config::defaults();
        let of = |scenario, mode| {
            flight_params(
                &RunOptions::new(scenario, mode, settings.clone(), 1),
                &settings,
            )
        };
        assert!(of(ScenarioKind::Steps, SimMode::ApVolt).is_arducopter());
        assert!(of(ScenarioKind::Hover, SimMode::Off).is_arducopter());
        let px4 = of(ScenarioKind::Steps, SimMode::Px4);
        assert!(!px4.is_arducopter() && px4.mot_thst_expo == 0.65);
        assert_eq!(
            of(ScenarioKind::Bench, SimMode::Off),
            AutopilotParams {
                alt_p: settings.config.altitude.kp,
                alt_i: settings.config.altitude.ki,
                alt_d: settings.config.altitude.kd,
                alt_imax: settings.config.altitude.integral_limit,
                mot_thst_hover: settings.config.altitude.kff,
                ..AutopilotParams::default()
            }
        );
    }

    #[test]
    fn the_override_reason_comes_from_socpilots_own_words() {
        assert_eq!(
            override_reason("socpilot: override off: sensor data stale").as_deref(),
            Some("sensor data stale")
        );
        assert_eq!(
            override_reason("socpilot: override on (set-point mode)").as_deref(),
            Some("set-point mode")
        );
        assert_eq!(override_reason("socpilot: battery low: 29 % left"), None);
        // A long text arrives in chunks and is read whole.
        let mut ids = crate::link::telemetry::StatusTextIds::default();
        let text = "socpilot: override off: the autopilot is not in the mode the override needs";
        let actions: Vec<Action> = crate::link::telemetry::status_text(
            &mut ids,
            mavlink::dialects::common::MavSeverity::MAV_SEVERITY_WARNING,
            text,
        )
        .into_iter()
        .map(|msg| Action::Send {
            from: Identity::new(SystemId(1), ComponentId::ONBOARD_COMPUTER),
            msg,
        })
        .collect();
        assert!(actions.len() > 1);
        assert_eq!(status_texts(&actions), [text]);
    }
}
