//! The scenario's side of a run, shared by the lockstep and the real-time
//! runs: what is done to the vehicle and when (arming, take-off, the
//! set-point steps, the pilot's throttle), when the run ends, and the
//! figures of merit and time series, all judged on the world's truth:
//! among them what the vehicle did after each release and engagement of
//! socpilot's override and after each scheduled fault.

use crate::link::messages::CopterMode;
use crate::sim::autopilot::AutopilotCore;
use crate::sim::faults::FaultWindow;
use crate::sim::metrics::{
    AltitudeMetrics, BenchThrustError, ErrorStats, ExcursionWindow, HoverTrend, SETTLE_S,
    StepSummary, TransitionExcursions, TransitionKind, max_excursion_m,
};
use crate::sim::scenario::{RunOptions, RunReport, RunResult, ScenarioKind, SimMode};
use crate::sim::trace::TraceRow;
use crate::sim::world::WorldState;
use crate::units::Seconds;

/// Scenario timeline constants.
pub const REST_BEFORE_S: f64 = 5.0;
pub const TAKEOFF_ALT_M: f64 = 5.0;
const SETTLE_BAND_M: f64 = 0.1;
const END_SOC_PCT: f64 = 10.0;

/// A flight's timeline: take off to `low_m`, hold it `settle_s`, then
/// alternate between it and `low_m + step_m` every `every_s`; each step
/// judged over `window_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlightPlan {
    pub low_m: f64,
    pub step_m: f64,
    pub settle_s: f64,
    pub every_s: f64,
    pub window_s: f64,
}

/// The paper's hover flight: 5 m, a 1 m step every 3 minutes.
pub const HOVER_PLAN: FlightPlan = FlightPlan {
    low_m: TAKEOFF_ALT_M,
    step_m: 1.0,
    settle_s: 0.0,
    every_s: 180.0,
    window_s: 30.0,
};

/// The step test of the ArduCopter SITL comparison: 10 ↔ 12 m every 15 s,
/// IAE over the 10 s after each step; the first step 30 s after the
/// take-off settled, so that the take-off's tail is not a step's.
pub const STEP_PLAN: FlightPlan = FlightPlan {
    low_m: 10.0,
    step_m: 2.0,
    settle_s: 30.0,
    every_s: 15.0,
    window_s: 10.0,
};

impl FlightPlan {
    /// The plan of `scenario` (the hover's for the thrust-stand runs, which
    /// do not use it).
    pub fn of(scenario: ScenarioKind) -> Self {
        if scenario == ScenarioKind::Steps {
            STEP_PLAN
        } else {
            HOVER_PLAN
        }
    }
}

/// What socpilot reported at the last control tick, as the script sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reported {
    /// SOC estimate, % (NaN while unknown).
    pub soc_pct: f64,
    pub kb: f64,
}

impl Default for Reported {
    fn default() -> Self {
        Self {
            soc_pct: f64::NAN,
            kb: 1.0,
        }
    }
}

/// What the vehicle did around one scheduled fault.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FaultOutcome {
    #[serde(flatten)]
    pub fault: FaultWindow,
    /// Largest |altitude − target| from the fault's start until
    /// [`SETTLE_S`] after its end (or a set-point change), m; None if the
    /// vehicle was not flying then.
    pub excursion_m: Option<f64>,
}

/// One run's timeline and scorekeeping.
#[derive(Debug, Clone)]
pub struct Script {
    scenario: ScenarioKind,
    mode: SimMode,
    max_duration_s: Option<f64>,
    trace_interval_s: f64,
    pulse_s: f64,
    cells: f64,
    start_soc_pct: f64,
    battery: String,
    seed: u64,
    plan: FlightPlan,
    setpoint_m: f64,
    takeoff_done_at: Option<f64>,
    /// The autopilot's hover state at the first and the latest step:
    /// (MOT_THST_HOVER, demand, ESC output).
    hover_first: Option<(f64, f64, f64)>,
    hover_last: Option<(f64, f64, f64)>,
    bench_ref_g: f64,
    pilot_throttle: f64,
    thrust: Option<BenchThrustError>,
    altitude: AltitudeMetrics,
    soc: ErrorStats,
    /// The override as of the last control tick.
    engaged: bool,
    /// The autopilot's arming as of the last instant scored.
    armed: bool,
    transitions: TransitionExcursions,
    releases: u64,
    faults: Vec<(FaultWindow, ExcursionWindow)>,
    ground_contact: bool,
    trace: Vec<TraceRow>,
    next_trace: f64,
    t: f64,
    final_soc_pct: f64,
    done: bool,
}

impl Script {
    /// The timeline of `opts`: the bench holds `bench_ref_g`, the pilot's
    /// stick sits at `pilot_throttle` on the thrust stand.
    pub fn new(opts: &RunOptions, bench_ref_g: f64, pilot_throttle: f64) -> Self {
        let profile = &opts.settings.profile;
        let plan = FlightPlan::of(opts.scenario);
        Self {
            scenario: opts.scenario,
            mode: opts.mode,
            max_duration_s: opts.max_duration_s,
            trace_interval_s: opts.trace_interval_s,
            pulse_s: opts.pulse_s,
            cells: f64::from(profile.cells()),
            start_soc_pct: opts.world.start_soc_pct,
            battery: format!("{} x{}", profile.name(), profile.spec.packs_parallel),
            seed: opts.seed,
            plan,
            setpoint_m: plan.low_m,
            takeoff_done_at: None,
            hover_first: None,
            hover_last: None,
            bench_ref_g,
            pilot_throttle,
            thrust: (opts.scenario == ScenarioKind::Bench)
                .then(|| BenchThrustError::paper(bench_ref_g)),
            altitude: AltitudeMetrics::new(plan.window_s, SETTLE_BAND_M),
            soc: ErrorStats::default(),
            engaged: false,
            armed: false,
            transitions: TransitionExcursions::default(),
            releases: 0,
            faults: opts
                .faults
                .windows
                .iter()
                .map(|w| (*w, ExcursionWindow::new(w.start_s, w.end_s() + SETTLE_S)))
                .collect(),
            ground_contact: false,
            trace: Vec::new(),
            next_trace: 0.0,
            t: 0.0,
            final_soc_pct: opts.world.start_soc_pct,
            done: false,
        }
    }

    /// The altitude the scenario asks for now, m.
    pub fn setpoint_m(&self) -> f64 {
        self.setpoint_m
    }

    /// Whether the vehicle has reached its hover after take-off (socpilot
    /// may take over from then on).
    pub fn takeoff_done(&self) -> bool {
        self.takeoff_done_at.is_some()
    }

    pub fn done(&self) -> bool {
        self.done
    }

    /// Before the first step: a thrust stand flies in STABILIZE.
    pub fn start(&mut self, core: &mut AutopilotCore) {
        if !self.scenario.flies() {
            core.set_mode(Seconds(0.0), CopterMode::Stabilize);
        }
    }

    /// What the scenario does to the autopilot at `t`, given the world's
    /// `state`. Returns the new altitude set-point when it changes.
    pub fn events(&mut self, t: f64, state: &WorldState, core: &mut AutopilotCore) -> Option<f64> {
        let now = Seconds(t);
        self.t = t;
        let before = self.setpoint_m;
        let plan = self.plan;
        match self.scenario {
            ScenarioKind::Hover | ScenarioKind::Steps => {
                if t >= REST_BEFORE_S && !core.armed() && self.takeoff_done_at.is_none() {
                    let _ = core.arm(now);
                    core.set_mode(now, CopterMode::AltHold);
                    core.set_altitude_target(plan.low_m);
                }
                if self.takeoff_done_at.is_none()
                    && core.armed()
                    && (state.vertical.altitude_m - plan.low_m).abs() < 0.2
                    && state.vertical.climb_mps.abs() < 0.2
                {
                    self.takeoff_done_at = Some(t);
                    if self.mode == SimMode::Setpoint {
                        core.set_mode(now, CopterMode::GuidedNoGps);
                        core.set_altitude_target(self.setpoint_m);
                    } else if self.scenario == ScenarioKind::Steps {
                        // The step test's altitudes are GUIDED position
                        // targets, as a ground station sends them.
                        core.set_mode(now, CopterMode::Guided);
                        core.set_altitude_target(self.setpoint_m);
                    }
                    return Some(self.setpoint_m);
                }
                if let Some(t0) = self.takeoff_done_at {
                    // Steps counted from the end of the settling hold (the
                    // first one then); without one, every `every_s` from t0.
                    let since = t - t0 - plan.settle_s;
                    let k = if plan.settle_s <= 0.0 {
                        ((t - t0) / plan.every_s).floor()
                    } else if since < 0.0 {
                        0.0
                    } else {
                        (since / plan.every_s).floor() + 1.0
                    };
                    let sp = if (k as i64) % 2 == 1 {
                        plan.low_m + plan.step_m
                    } else {
                        plan.low_m
                    };
                    if sp != self.setpoint_m {
                        self.setpoint_m = sp;
                        core.set_altitude_target(sp);
                        let st = core.status();
                        let hover = (st.hover_thrust, st.demand, st.throttle);
                        self.hover_first.get_or_insert(hover);
                        self.hover_last = Some(hover);
                    }
                }
            }
            ScenarioKind::Bench | ScenarioKind::Discharge => {
                if t >= REST_BEFORE_S && !core.armed() {
                    let _ = core.arm(now);
                    core.set_pilot_throttle(self.pilot_throttle);
                }
            }
            ScenarioKind::Square => {
                if t >= REST_BEFORE_S {
                    if !core.armed() {
                        let _ = core.arm(now);
                    }
                    let on = (((t - REST_BEFORE_S) / self.pulse_s).floor() as i64) % 2 == 0;
                    core.set_pilot_throttle(if on { self.pilot_throttle } else { 0.0 });
                }
            }
        }
        (self.setpoint_m != before).then_some(self.setpoint_m)
    }

    /// Whether the vehicle is in the air as the scenario means it: armed
    /// (as of the last instant scored), and the hover's take-off over.
    fn in_flight(&self) -> bool {
        self.scenario.flies() && self.takeoff_done() && self.armed
    }

    /// socpilot's override at a control tick at `t`: `engaged` or not,
    /// and `reason`, socpilot's own words for a change, if it gave them.
    /// A change in flight is a transition, judged by what the vehicle does
    /// next.
    pub fn on_override(&mut self, t: f64, engaged: bool, reason: Option<String>) {
        let was = std::mem::replace(&mut self.engaged, engaged);
        if was == engaged || !self.in_flight() {
            return;
        }
        let kind = if engaged {
            TransitionKind::Engagement
        } else {
            self.releases += 1;
            TransitionKind::Release
        };
        self.transitions.transition(t, kind, reason);
    }

    /// Scores the instant `t`: the world's `state`, the throttle the
    /// autopilot commands and what socpilot last reported.
    pub fn observe(
        &mut self,
        t: f64,
        state: &WorldState,
        core: &AutopilotCore,
        throttle: f64,
        reported: Reported,
    ) {
        self.t = t;
        self.final_soc_pct = state.soc_pct;
        if let Some(m) = &mut self.thrust
            && t >= REST_BEFORE_S + 5.0
        {
            m.observe(t, state.thrust_total_g);
        }
        self.armed = core.armed();
        if self.in_flight() {
            let alt = state.vertical.altitude_m;
            self.transitions.observe(t, self.setpoint_m, alt);
            for (_, w) in &mut self.faults {
                w.observe(t, self.setpoint_m, alt);
            }
            if alt <= 0.0 {
                self.ground_contact = true;
            }
        }
        if let Some(t0) = self.takeoff_done_at
            && t > t0
        {
            self.altitude.observe(
                t,
                self.setpoint_m,
                state.vertical.altitude_m,
                state.vertical.altitude_m + state.baro_drift_m,
            );
        }
        if reported.soc_pct.is_finite() && t >= REST_BEFORE_S {
            self.soc.add(reported.soc_pct - state.soc_pct);
        }
        // The end is decided first so that the row that ends the run (a
        // discharge's first loaded row below the cutoff) is always logged.
        self.check_end(t, state);
        if self.trace_interval_s > 0.0 && (t + 1e-12 >= self.next_trace || self.done) {
            self.next_trace += self.trace_interval_s;
            let setpoint = match self.scenario {
                ScenarioKind::Hover | ScenarioKind::Steps => {
                    if self.takeoff_done_at.is_some() || core.armed() {
                        core.altitude_target()
                    } else {
                        f64::NAN
                    }
                }
                ScenarioKind::Bench => self.bench_ref_g,
                _ => f64::NAN,
            };
            self.trace.push(TraceRow {
                time_s: t,
                soc_true_pct: state.soc_pct,
                soc_est_pct: reported.soc_pct,
                kb: reported.kb,
                voltage_v: state.volts,
                current_a: state.amps,
                thrust_command: throttle,
                thrust_g: state.thrust_total_g,
                altitude_m: state.vertical.altitude_m,
                setpoint,
            });
        }
    }

    /// The fraction of the run done (0..1, by discharge towards the end
    /// SOC, or by time when cut short).
    pub fn fraction_done(&self) -> f64 {
        let by_soc = ((self.start_soc_pct - self.final_soc_pct)
            / (self.start_soc_pct - END_SOC_PCT).max(1.0))
        .clamp(0.0, 1.0);
        match self.max_duration_s {
            Some(d) => by_soc.max(self.t / d).min(1.0),
            None => by_soc,
        }
    }

    fn check_end(&mut self, t: f64, state: &WorldState) {
        let loaded = state.amps > 1.0;
        let end = match self.scenario {
            ScenarioKind::Bench | ScenarioKind::Hover | ScenarioKind::Steps => {
                state.soc_pct <= END_SOC_PCT
            }
            ScenarioKind::Discharge => loaded && state.volts / self.cells < 3.0,
            ScenarioKind::Square => loaded && state.volts / self.cells < 3.25,
        };
        let cut = self.max_duration_s.is_some_and(|d| t >= d);
        // A run that can never end (a pack that never drains) stops at
        // 6 simulated hours.
        if end || cut || t > 6.0 * 3600.0 {
            self.done = true;
        }
    }

    /// The run's figures and time series (`wall_s` left for the caller).
    pub fn finish(mut self) -> RunResult {
        self.altitude.finish();
        let hover = self.scenario.flies();
        let transitions = self.transitions.finish();
        let faults: Vec<FaultOutcome> = self
            .faults
            .iter()
            .map(|(fault, w)| FaultOutcome {
                fault: *fault,
                excursion_m: w.max_abs_m(),
            })
            .collect();
        let report = RunReport {
            scenario: self.scenario.name(),
            battery: self.battery,
            mode: self.mode.name(),
            seed: self.seed,
            thrust_error_pct: self.thrust.as_ref().and_then(|m| m.ema_rms_pct()),
            thrust_rms_pct: self.thrust.as_ref().and_then(|m| m.plain_rms_pct()),
            alt_max_abs_err_m: hover.then(|| self.altitude.hold().max_abs()).flatten(),
            alt_rms_err_m: hover.then(|| self.altitude.hold().rms()).flatten(),
            alt_consistency: hover.then(|| self.altitude.consistency()).flatten(),
            step_summary: hover
                .then(|| StepSummary::of(self.altitude.steps()))
                .flatten(),
            hover_trend: match (self.hover_first, self.hover_last) {
                (Some(f), Some(l)) if hover => Some(HoverTrend {
                    mot_thst_hover_first: f.0,
                    mot_thst_hover_last: l.0,
                    demand_first: f.1,
                    demand_last: l.1,
                    output_first: f.2,
                    output_last: l.2,
                }),
                _ => None,
            },
            soc_max_abs_err_pp: self.soc.max_abs(),
            soc_rms_err_pp: self.soc.rms(),
            final_soc_pct: self.final_soc_pct,
            over_range_samples: None,
            spike_samples: None,
            spike_reports: None,
            samples: None,
            param_saves: None,
            sim_s: self.t,
            wall_s: 0.0,
            steps: self.altitude.steps().to_vec(),
            releases: self.releases,
            max_transition_excursion_m: max_excursion_m(&transitions),
            ground_contact: self.ground_contact,
            max_fault_excursion_m: faults
                .iter()
                .filter_map(|f| f.excursion_m)
                .fold(None, |m, e| Some(m.map_or(e, |m: f64| m.max(e)))),
            transitions,
            faults,
            realtime: None,
        };
        RunResult {
            report,
            trace: self.trace,
        }
    }
}
