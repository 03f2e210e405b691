//! State-of-charge estimation: rest detection and an OCV start, coulomb
//! counting (the paper's eqs. 16–17), and an extended Kalman filter on the
//! two-RC model (eqs. 8–11).
//!
//! The filter's state is augmented with the error sources that make plain
//! coulomb counting or a plain voltage lookup drift, each with a prior taken
//! from what is physically plausible for a hobby pack and a hall sensor:
//!
//! - the current sensor's offset and gain error (measured = (1 + k)·true +
//!   offset). A hall sensor's zero is off by a few hundred milliamps and its
//!   sensitivity by a few percent; a gain error acts only while current
//!   flows, so an additive bias alone cannot describe a load that stops and
//!   starts. Their priors are the sensor's specification, and the filter
//!   holds both within [`SENSOR_BOUND_SIGMA`] standard deviations of it: a
//!   sensor beyond that is not that sensor, it is the filter explaining
//!   something else with it;
//! - a resistance scale of the series resistance (ageing, temperature, a
//!   pack that is not quite its profile), and the two RC pairs' resistances
//!   in proportion to it, as ratios to the profile's proportions: a pack
//!   whose sag is more immediate, or relaxes faster, than the published
//!   cell's;
//! - an OCV offset: the rested voltage of a real pack differs from the
//!   profile's table by a few millivolts per cell, or by tens where the
//!   table is a chemistry's typical curve. Left out, that offset is read as
//!   SOC (20 mV is 2 pp where the curve is flat). SOC is bounded, so an
//!   update that would push it past 100 % is projected onto the correlated
//!   states: a full pack reading high tells its offset.
//!
//! # What the voltage tells apart
//!
//! - SOC and the OCV offset: at one SOC not at all, only OCV(SOC) + offset
//!   is seen. Along the counted charge the table's slope changes, so the
//!   curvature separates them, if the counted charge and the table's shape
//!   are both right.
//! - The current gain and the table's shape: where the table is locally
//!   straight, a gain error k (SOC moving 1/(1 + k) as fast as counted) and
//!   a table stretched along SOC give the same voltages; again only the
//!   curvature separates them. A table that is not this pack's has a shape
//!   error that the gain would otherwise absorb (a generic LiHV curve
//!   learnt as a 40 % gain error on real flights). Such a profile says how
//!   far it may be off (`ocv.uncertainty_v_per_cell`), and the OCV offset
//!   then walks with the charge drawn by that much per 10 % of SOC: the
//!   shape error goes into the offset, and the gain stays near the sensor's
//!   specification unless the curvature really says otherwise.
//! - The current offset, the OCV offset and the RC voltages at rest: an
//!   offset looks like a small drop (the series resistance times it) plus a
//!   slow SOC drift, and so does a relaxation that the profile's time
//!   constants get wrong. Where the circuit is not this pack's
//!   (`model.rc_uncertainty`), each RC voltage may stray from the profile's
//!   relaxation by that fraction of itself per time constant, and what it
//!   holds is that uncertain in the measurement: a pack that relaxes faster
//!   is absorbed by the RC states, not by the sensor's offset or by SOC.
//! - The series resistance and the RC pairs: told apart by the current's
//!   steps (the series drop is immediate, the pairs take seconds to
//!   minutes); from the OCV offset under a steady load only by the load's
//!   variation and by rests. Hence `sag_uncertainty`: under load the
//!   voltage weighs less as evidence of charge.
//!
//! The bounds are the last line, not the mechanism: on real flights with a
//! generated profile the sensor states stay well inside them (README,
//! "Flights without a reference").
//!
//! The filter reads the profile's OCV knots through a monotone cubic rather
//! than chords (see [`MonotoneCubic`]): thousands of samples turn a chord's few
//! millivolts into a confident, wrong gain.
//!
//! Pure: samples carry their own monotonic timestamps; nothing here reads a
//! clock.

mod persist;

pub use persist::{EstimatorSnapshot, RestoreError, STATE_NAMES, SavedEstimate, SavedSample};

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::battery::model::{Elements, Mismatch, PackModel};
use crate::battery::profile::{Profile, Thresholds};
use crate::battery::table::{MonotoneCubic, Table};
use crate::battery::temperature::{Factors, TemperatureModel};
use crate::battery::usable;
use crate::sample::Sample;
use crate::units::{Amps, Percent, Seconds, Volts};
use crate::validate::{FieldError, check_range};

/// Estimator tuning. The defaults suit a 4S pack read through a 10-bit ADC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Below this current the pack counts as resting.
    pub rest_current_a: f64,
    /// How long the pack must rest before its voltage is taken as OCV: the
    /// status stays Unknown this long after a resting boot, and a loaded
    /// boot is Uncertain until the pack has rested this long.
    pub rest_time_s: f64,
    /// Standard deviation of one voltage sample against the model. The
    /// white part (ADC noise and quantisation after oversampling, about
    /// 7 mV on the 10-bit chain) is the smaller one; the default is wider
    /// because what is left of the model error (RC time constants, the OCV
    /// curve between knots) is correlated over minutes, and a filter told
    /// the voltage is better than that reads it as SOC. Innovation-based
    /// adaptation would learn the white part and make this worse.
    pub voltage_noise_v: f64,
    /// How far the modelled series drop (series resistance times current)
    /// may be off, as a fraction of it, added to `voltage_noise_v` in
    /// quadrature: the resistance moves with SOC, temperature and current,
    /// and a filter that trusts the voltage under load as much as at rest
    /// reads a sag it models wrongly as charge (or as a current-sensor
    /// error).
    pub sag_uncertainty: f64,
    /// How far a real pack's rested voltage may be from the profile's OCV
    /// table, per cell (one standard deviation): the prior of the OCV-offset
    /// state.
    pub ocv_uncertainty_v_per_cell: f64,
    /// Random-walk rate of the OCV offset, volts per cell per √s.
    pub ocv_offset_walk_v_per_cell: f64,
    /// How much the table's error may change over 10 % of SOC, per cell
    /// (one standard deviation of a random walk of the OCV offset with the
    /// charge drawn): a table is wrong by a shape, not only by a constant.
    pub ocv_shape_v_per_cell: f64,
    /// Initial standard deviation of the current-sensor offset (the reading
    /// at zero current), amps.
    pub current_offset_std_a: f64,
    /// Random-walk rate of the current-sensor offset, A/√s.
    pub current_offset_walk_a: f64,
    /// Initial standard deviation of the current-sensor gain error (0.05 =
    /// the sensor reads 5 % high or low).
    pub current_gain_std: f64,
    /// Random-walk rate of the current-sensor gain error, 1/√s.
    pub current_gain_walk: f64,
    /// Initial standard deviation of the resistance scale (1 = profile).
    pub resistance_scale_std: f64,
    /// Random-walk rate of the resistance scale, 1/√s.
    pub resistance_scale_walk: f64,
    /// Initial standard deviation of the RC pairs' resistances against the
    /// series resistance, as a ratio to the profile's proportions (0.05 =
    /// the pairs may be 5 % more or less of the sag than the profile says),
    /// for a profile that does not give its own (`model.rc_uncertainty`).
    /// The same fraction is how far each pair's voltage may stray from the
    /// profile's relaxation per time constant, and how uncertain the
    /// voltage it holds is in a measurement.
    pub rc_ratio_std: f64,
    /// Random-walk rate of the RC voltages (model error), V/√s.
    pub rc_voltage_walk_v: f64,
    /// Random-walk rate of SOC itself beyond coulomb counting, %/√s.
    pub soc_walk_pct: f64,
    /// Above this standard deviation the SOC is reported as uncertain.
    pub uncertain_std_pct: f64,
    /// Time constant of the average current behind time_remaining.
    pub average_current_tau_s: f64,
    /// Innovations beyond this many standard deviations are flagged as
    /// spikes, and their weight is cut so that no single sample can move the
    /// state by more than a gate's worth.
    pub innovation_gate_sigma: f64,
    /// SOC margin a charge state must be exceeded by before it improves
    /// again (no flapping at a threshold).
    pub charge_state_hysteresis_pct: f64,
    /// A terminal voltage below the profile's cell minimum for this long is
    /// a deep-discharge fault.
    pub deep_discharge_time_s: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            rest_current_a: 1.0,
            rest_time_s: 3.0,
            voltage_noise_v: 0.05,
            sag_uncertainty: 0.2,
            ocv_uncertainty_v_per_cell: 0.005,
            ocv_offset_walk_v_per_cell: 1e-6,
            ocv_shape_v_per_cell: 0.0,
            current_offset_std_a: 0.3,
            current_offset_walk_a: 2e-4,
            current_gain_std: 0.05,
            current_gain_walk: 1e-5,
            resistance_scale_std: 1.0,
            resistance_scale_walk: 1e-3,
            rc_ratio_std: 0.01,
            rc_voltage_walk_v: 2e-4,
            soc_walk_pct: 1e-3,
            uncertain_std_pct: 5.0,
            average_current_tau_s: 30.0,
            innovation_gate_sigma: 6.0,
            charge_state_hysteresis_pct: 1.0,
            deep_discharge_time_s: 1.0,
        }
    }
}

impl EstimatorConfig {
    pub fn validate(&self) -> Result<(), FieldError> {
        check_range("rest_current_a", self.rest_current_a, 0.0, 50.0)?;
        check_range("rest_time_s", self.rest_time_s, 0.0, 3600.0)?;
        check_range("voltage_noise_v", self.voltage_noise_v, 1e-4, 1.0)?;
        check_range("sag_uncertainty", self.sag_uncertainty, 0.0, 1.0)?;
        check_range(
            "ocv_uncertainty_v_per_cell",
            self.ocv_uncertainty_v_per_cell,
            1e-4,
            0.2,
        )?;
        check_range(
            "ocv_offset_walk_v_per_cell",
            self.ocv_offset_walk_v_per_cell,
            0.0,
            0.01,
        )?;
        check_range("ocv_shape_v_per_cell", self.ocv_shape_v_per_cell, 0.0, 0.1)?;
        check_range("current_offset_std_a", self.current_offset_std_a, 1e-3, 5.0)?;
        check_range(
            "current_offset_walk_a",
            self.current_offset_walk_a,
            0.0,
            1.0,
        )?;
        check_range("current_gain_std", self.current_gain_std, 1e-4, 0.3)?;
        check_range("current_gain_walk", self.current_gain_walk, 0.0, 0.01)?;
        check_range("resistance_scale_std", self.resistance_scale_std, 1e-3, 1.0)?;
        check_range(
            "resistance_scale_walk",
            self.resistance_scale_walk,
            0.0,
            1.0,
        )?;
        check_range("rc_ratio_std", self.rc_ratio_std, 1e-3, 3.0)?;
        check_range("rc_voltage_walk_v", self.rc_voltage_walk_v, 0.0, 1.0)?;
        check_range("soc_walk_pct", self.soc_walk_pct, 0.0, 1.0)?;
        check_range("uncertain_std_pct", self.uncertain_std_pct, 0.1, 100.0)?;
        check_range(
            "average_current_tau_s",
            self.average_current_tau_s,
            0.1,
            3600.0,
        )?;
        check_range(
            "innovation_gate_sigma",
            self.innovation_gate_sigma,
            2.0,
            100.0,
        )?;
        check_range(
            "charge_state_hysteresis_pct",
            self.charge_state_hysteresis_pct,
            0.0,
            10.0,
        )?;
        check_range(
            "deep_discharge_time_s",
            self.deep_discharge_time_s,
            0.0,
            60.0,
        )?;
        Ok(())
    }
}
/// How much the SOC figure can be trusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SocStatus {
    /// No usable sample yet, or waiting for the pack to rest: the figure is
    /// only a guess from the present voltage.
    Unknown,
    /// An estimate exists but its standard deviation is above the
    /// configured limit, or it started under load without a rest.
    Uncertain,
    /// Started from a rested OCV (or converged) and within the limit.
    Tracking,
}

/// Charge state from the profile's thresholds (MAV_BATTERY_CHARGE_STATE).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChargeState {
    Unknown,
    Ok,
    Low,
    Critical,
    Emergency,
}

bitflags::bitflags! {
    /// Battery faults seen by the estimator.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
    pub struct Faults: u32 {
        /// Terminal voltage below the profile's cell minimum.
        const DEEP_DISCHARGE = 1 << 0;
        /// A voltage sample far from what the model predicts.
        const SPIKES = 1 << 1;
        /// Current beyond the pack's rating.
        const OVER_CURRENT = 1 << 2;
        /// The latest sample was marked invalid and skipped.
        const INVALID_SAMPLE = 1 << 3;
    }
}

impl Faults {
    /// Each fault in words, for the pilot's ground station.
    pub fn words(self) -> Vec<&'static str> {
        self.iter()
            .map(|f| match f {
                Self::DEEP_DISCHARGE => "cell voltage below its minimum",
                Self::SPIKES => "voltage and current disagree",
                Self::OVER_CURRENT => "current above the pack's rating",
                Self::INVALID_SAMPLE => "sensor sample invalid",
                _ => "unknown fault",
            })
            .collect()
    }
}

/// Everything the estimator knows after one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub t: Seconds,
    pub status: SocStatus,
    pub soc: Percent,
    /// One standard deviation of `soc`.
    pub soc_std: Percent,
    /// Charge drawn since start, from the current corrected for the
    /// estimated sensor offset and gain error.
    pub consumed_mah: f64,
    pub energy_wh: f64,
    /// Open-circuit voltage at the estimated SOC, including the estimated
    /// offset of this pack from the profile's table.
    pub ocv: Volts,
    /// Steady-state internal resistance (Rs + Rts + Rtl, scaled).
    pub r_internal_ohm: f64,
    /// Estimated current-sensor error at the present reading (measured
    /// minus true): the offset plus the gain error times the current.
    pub current_bias: Amps,
    /// Last usable measurement.
    pub volts: Volts,
    pub amps: Amps,
    /// Time to empty at the recent average current; None at rest.
    pub time_remaining_s: Option<f64>,
    pub charge_state: ChargeState,
    pub faults: Faults,
}

/// The filter's augmented states other than SOC and the RC voltages.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Learnt {
    /// Current-sensor reading at zero current, A.
    pub current_offset_a: f64,
    /// Current-sensor gain error (0.05 = reads 5 % high).
    pub current_gain_error: f64,
    /// Series (instantaneous) resistance against the profile's (1 = as
    /// the profile).
    pub resistance_scale: f64,
    /// The short RC pair's resistance (the sag that builds and relaxes
    /// over seconds) against the profile's: the resistance scale times
    /// [`Self::short_rc_ratio`].
    pub short_rc_scale: f64,
    /// The long RC pair's (over minutes) against the profile's.
    pub long_rc_scale: f64,
    /// How much more (or less) the short pair is scaled than the series
    /// resistance (1 = the profile's proportions).
    pub short_rc_ratio: f64,
    /// The same for the long pair.
    pub long_rc_ratio: f64,
    /// Rested voltage against the profile's OCV table, V (pack).
    pub ocv_offset_v: f64,
}

const SOC: usize = 0;
const V_SHORT: usize = 1;
const V_LONG: usize = 2;
const I_OFFSET: usize = 3;
const I_GAIN: usize = 4;
const R_SCALE: usize = 5;
const OCV_OFFSET: usize = 6;
const SHORT_RATIO: usize = 7;
const LONG_RATIO: usize = 8;
const N: usize = 9;
type VecN = SVector<f64, N>;
type MatN = SMatrix<f64, N, N>;
type RowN = SMatrix<f64, 1, N>;

/// Physical bounds the state is clamped to (a state outside them is not a
/// pack: it is the filter running away). The current sensor's are the
/// widest any configuration may give (a saved state beyond them is
/// garbage); the filter itself holds the sensor states within
/// [`SENSOR_BOUND_SIGMA`] of their configured spread.
const MAX_RC_V: f64 = 5.0;
const MAX_I_OFFSET_A: f64 = 15.0;
const MAX_I_GAIN: f64 = 0.9;
const R_SCALE_RANGE: (f64, f64) = (0.1, 10.0);
/// The RC pairs' resistances against the series resistance, relative to
/// the profile's proportions: a pack may relax faster than the profile's
/// slow pair, or not at all on that time scale (0), or have more of its
/// sag in it.
const RC_RATIO_RANGE: (f64, f64) = (0.0, 10.0);
const MAX_OCV_OFFSET_V_PER_CELL: f64 = 0.2;
/// The current-sensor states are clamped at this many standard deviations
/// of their prior: the prior is the sensor's specification, and a sensor
/// outside three times its spread is not that sensor.
pub const SENSOR_BOUND_SIGMA: f64 = 3.0;

/// How much faster the resistance scale walks while the temperature is
/// unknown to a profile that knows temperature: a pack that cools or warms
/// in the air changes its resistance by tens of percent in minutes, and
/// a resistance the filter has not learnt yet is otherwise read as charge.
const UNKNOWN_TEMPERATURE_R_WALK: f64 = 10.0;

/// SOC standard deviation (fraction) the filter starts from before the
/// first voltage is weighed: wide, so the first update (linearised at the
/// voltage's own SOC, innovation zero) sets it.
const START_SOC_STD_AT_REST: f64 = 0.3;
/// Under load the first SOC rests on the profile's resistance: wider still
/// in effect, since the resistance scale is uncertain too.
const START_SOC_STD_LOADED: f64 = 0.15;

/// The SOC estimator for one pack.
#[derive(Debug, Clone)]
pub struct Estimator {
    cfg: EstimatorConfig,
    /// A sample's voltage and current may be from different instants
    /// (see [`Estimator::set_skewed_readings`]).
    skewed_readings: bool,
    model: PackModel,
    ocv: MonotoneCubic,
    /// Half the charge/discharge OCV gap against SOC (pack volts), and the
    /// coulombs over which the cell moves 1/e of the way to the other
    /// branch.
    hysteresis: Option<(Table, f64)>,
    /// Where the cell is between its branches: −1 discharge, +1 charge.
    /// Driven by the corrected current, not a filter state: a drone pack
    /// discharges almost all the time, and the gap is known from the C/20
    /// test.
    branch: f64,
    thresholds: Thresholds,
    cells: f64,
    /// Prior spread of the OCV offset (pack volts) and its random walk per
    /// √(10 % of SOC): the configuration's, with the profile's own
    /// uncertainty about its table added in quadrature.
    ocv_std_v: f64,
    ocv_shape_v: f64,
    /// Bounds of the current-sensor offset (A) and gain error.
    i_offset_max: f64,
    i_gain_max: f64,
    /// Prior spread of the RC pairs' proportions to the series resistance:
    /// the profile's `model.rc_uncertainty`, or the configuration's.
    rc_ratio_std: f64,
    cell_v_min: f64,
    max_current_a: f64,
    /// Charge at 100 % at the present temperature, C: the profile's
    /// capacity times the temperature's capacity factor.
    qc: f64,
    /// The profile's capacity, C, at its reference temperature.
    qc_ref: f64,
    /// The profile's `[temperature]` table, when it has one.
    temperature: Option<TemperatureModel>,
    /// The factors at the present temperature (or the last known one).
    factors: Factors,
    /// The temperature of the last sample that had one, °C.
    temperature_c: Option<f64>,
    /// [soc fraction, v_short V, v_long V, current offset A, current gain
    /// error, resistance scale, OCV offset V (pack)].
    x: VecN,
    p: MatN,
    initialised: bool,
    rested_start: bool,
    rest_since: Option<f64>,
    load_seen: bool,
    last: Option<(f64, f64, f64)>,
    consumed_c: f64,
    energy_j: f64,
    avg_current: f64,
    charge_state: ChargeState,
    below_min_since: Option<f64>,
    estimate: Estimate,
}

impl Estimator {
    pub fn new(profile: &Profile, cfg: &EstimatorConfig) -> Self {
        let model = PackModel::new(profile, Mismatch::NONE);
        let cells = f64::from(profile.cells());
        let table_u = profile.spec.ocv.uncertainty_v_per_cell.unwrap_or(0.0);
        let mut est = Self {
            skewed_readings: false,
            ocv_std_v: cfg.ocv_uncertainty_v_per_cell.hypot(table_u) * cells,
            ocv_shape_v: cfg.ocv_shape_v_per_cell.hypot(table_u) * cells,
            i_offset_max: (SENSOR_BOUND_SIGMA * cfg.current_offset_std_a).min(MAX_I_OFFSET_A),
            i_gain_max: (SENSOR_BOUND_SIGMA * cfg.current_gain_std).min(MAX_I_GAIN),
            rc_ratio_std: profile
                .spec
                .model
                .rc_uncertainty
                .unwrap_or(cfg.rc_ratio_std),
            cfg: cfg.clone(),
            qc: model.charge_capacity_c(),
            qc_ref: model.charge_capacity_c(),
            temperature: profile.temperature.clone(),
            factors: Factors::ONE,
            temperature_c: None,
            model,
            ocv: MonotoneCubic::new(&profile.ocv),
            hysteresis: profile.hysteresis.clone().map(|t| {
                (
                    t,
                    profile.spec.ocv.hysteresis_switch_pct / 100.0 * profile.charge_capacity_c(),
                )
            }),
            // A pack at boot was most likely discharged last, or is full,
            // where the branches meet.
            branch: -1.0,
            thresholds: profile.spec.thresholds,
            cells,
            cell_v_min: profile.spec.cell_v_min,
            max_current_a: profile.spec.max_current_a,
            x: VecN::zeros(),
            p: MatN::zeros(),
            initialised: false,
            rested_start: false,
            rest_since: None,
            load_seen: false,
            last: None,
            consumed_c: 0.0,
            energy_j: 0.0,
            avg_current: 0.0,
            charge_state: ChargeState::Unknown,
            below_min_since: None,
            estimate: Estimate {
                t: Seconds(0.0),
                status: SocStatus::Unknown,
                soc: Percent(0.0),
                soc_std: Percent(100.0),
                consumed_mah: 0.0,
                energy_wh: 0.0,
                ocv: Volts(0.0),
                r_internal_ohm: 0.0,
                current_bias: Amps(0.0),
                volts: Volts(0.0),
                amps: Amps(0.0),
                time_remaining_s: None,
                charge_state: ChargeState::Unknown,
                faults: Faults::empty(),
            },
        };
        est.reset_state(0.0, 0.5);
        est
    }

    /// Says that a sample's voltage and current need not be of one
    /// instant: an autopilot's power module filters them separately and
    /// averages its readings over 100 ms, and 2 Hz data span manoeuvres.
    /// The voltage's noise then grows with the change in current since the
    /// last sample, so a load step between readings is not taken for a
    /// spike nor pulls the SOC. Off for socpilot's ADC, which converts the
    /// two back to back: there the wider noise would only slow the
    /// voltage's corrections.
    pub fn set_skewed_readings(&mut self, on: bool) {
        self.skewed_readings = on;
    }

    /// The latest estimate.
    pub fn estimate(&self) -> &Estimate {
        &self.estimate
    }

    /// What the filter has learnt about this pack and its sensor, beyond
    /// SOC (for a replay's report).
    pub fn learnt(&self) -> Learnt {
        Learnt {
            current_offset_a: self.x[I_OFFSET],
            current_gain_error: self.x[I_GAIN],
            resistance_scale: self.x[R_SCALE],
            short_rc_scale: self.x[R_SCALE] * self.x[SHORT_RATIO],
            long_rc_scale: self.x[R_SCALE] * self.x[LONG_RATIO],
            short_rc_ratio: self.x[SHORT_RATIO],
            long_rc_ratio: self.x[LONG_RATIO],
            ocv_offset_v: self.x[OCV_OFFSET],
        }
    }

    /// The pack rested unmeasured for `gap_s` after the last sample (two
    /// logs of one pack, nothing logged between them): the RC pairs relax
    /// at zero current, no charge is counted, the spread grows by the
    /// random walks, and the next sample starts the integration afresh.
    pub fn rest_unmeasured(&mut self, gap_s: f64) {
        if self.initialised && gap_s.is_finite() && gap_s > 0.0 {
            // The measured current of a true zero is the sensor's offset.
            self.predict(self.x[I_OFFSET], gap_s);
        }
        self.last = None;
        self.rest_since = None;
        self.below_min_since = None;
    }

    /// Feeds one sample. Invalid or non-finite samples are skipped (the
    /// state is untouched and INVALID_SAMPLE is flagged); time that does not
    /// advance is not integrated.
    pub fn update(&mut self, sample: &Sample) -> &Estimate {
        if !sample.is_usable() {
            self.estimate.faults.insert(Faults::INVALID_SAMPLE);
            return &self.estimate;
        }
        let (t, v, i) = (sample.t.0, sample.volts.0, sample.amps.0);
        let mut faults = Faults::empty();
        self.set_temperature(sample.temperature.map(|c| c.0));

        // Rest detection.
        if i.abs() < self.cfg.rest_current_a {
            self.rest_since.get_or_insert(t);
        } else {
            self.rest_since = None;
            self.load_seen = true;
        }
        let rested = self
            .rest_since
            .is_some_and(|since| t - since >= self.cfg.rest_time_s);

        if !self.initialised {
            self.initialise(v, i, rested);
        } else if rested {
            // The filter's RC states carry the relaxation, so the first rest
            // after a loaded start needs no reset: from here on the SOC
            // rests on a rested voltage.
            self.rested_start = true;
        }

        if let Some((t0, _, i0)) = self.last {
            let dt = t - t0;
            if dt > 0.0 {
                // Trapezoid current over the interval: exact for a ramp.
                let i_mean = 0.5 * (i0 + i);
                let ic = self.true_current(i_mean);
                self.predict(i_mean, dt);
                let a = 1.0 - (-dt / self.cfg.average_current_tau_s).exp();
                let (consumed, energy) = (self.consumed_c + ic * dt, self.energy_j + ic * dt * v);
                let avg = self.avg_current + a * (ic - self.avg_current);
                if consumed.is_finite() && energy.is_finite() && avg.is_finite() {
                    self.consumed_c = consumed;
                    self.energy_j = energy;
                    self.avg_current = avg;
                }
            }
        }
        if !self.correct(v, i) {
            faults.insert(Faults::SPIKES);
        }
        self.last = Some((t, v, i));

        if i.abs() > self.max_current_a {
            faults.insert(Faults::OVER_CURRENT);
        }
        if v / self.cells < self.cell_v_min {
            let since = *self.below_min_since.get_or_insert(t);
            if t - since >= self.cfg.deep_discharge_time_s {
                faults.insert(Faults::DEEP_DISCHARGE);
            }
        } else {
            self.below_min_since = None;
        }
        self.publish(sample, faults);
        &self.estimate
    }

    /// Moves the circuit to the temperature `t_c` (None: unknown, the last
    /// known one stays). The charge drawn is what is conserved when the
    /// capacity factor changes: SOC is against the capacity at the present
    /// temperature, as the cycler's reference is, so a cell warming under
    /// load moves its SOC by the drawn fraction times the change, smoothly
    /// with the temperature, never by a jump of charge.
    fn set_temperature(&mut self, t_c: Option<f64>) {
        let (Some(model), Some(t)) = (&self.temperature, t_c.filter(|t| t.is_finite())) else {
            return;
        };
        self.temperature_c = Some(t);
        self.factors = model.factors(t);
        let qc = self.qc_ref * self.factors.capacity;
        if qc != self.qc && self.initialised {
            let ratio = self.qc / qc;
            self.x[SOC] = 1.0 - (1.0 - self.x[SOC]) * ratio;
            for j in 0..N {
                self.p[(SOC, j)] *= ratio;
                self.p[(j, SOC)] *= ratio;
            }
        }
        self.qc = qc;
    }

    /// Whether the profile knows temperature but the samples have not
    /// said it (or its table is a chemistry's typical one): the resistance
    /// and capacity may then be far from the profile's.
    fn temperature_unknown(&self) -> bool {
        self.temperature
            .as_ref()
            .is_some_and(|m| m.generic || self.temperature_c.is_none())
    }

    /// How far the capacity may be from the profile's (one standard
    /// deviation, fraction) while the temperature is unknown: half the
    /// table's largest capacity change.
    fn capacity_std(&self) -> f64 {
        match &self.temperature {
            Some(m) if self.temperature_unknown() => {
                let (lo, hi) = m.span_c();
                let c = |t: f64| (1.0 - m.factors(t).capacity).abs();
                0.5 * c(lo).max(c(hi))
            }
            _ => 0.0,
        }
    }

    /// The circuit at `soc` (a fraction) at the present temperature.
    fn elements(&self, soc: f64) -> Elements {
        self.elements_with(self.factors, soc)
    }

    /// The circuit at `soc` (0–1) with the temperature factors `f`.
    fn elements_with(&self, f: Factors, soc: f64) -> Elements {
        let mut el = self.model.elements(soc);
        if f != Factors::ONE {
            el.rs *= f.resistance;
            el.rts *= f.resistance;
            el.rtl *= f.long_resistance;
            el.cts *= f.tau / f.resistance;
            el.ctl *= f.tau / f.long_resistance;
        }
        el
    }

    /// The charge the pack can still deliver at `load_a` before its
    /// loaded terminal voltage reaches the profile's cell minimum, C: the
    /// SOC above the cutoff under that load, at the present temperature
    /// and learnt resistance, times the capacity at that temperature.
    pub fn usable_charge_c(&self, load_a: f64) -> f64 {
        let cut = usable::cutoff_soc_pct(
            |soc| self.ocv_at(soc).0,
            |soc| self.x[R_SCALE] * self.elements(soc / 100.0).r_total(),
            load_a,
            self.cell_v_min * self.cells,
        );
        ((self.x[SOC] * 100.0 - cut).max(0.0) / 100.0) * self.qc
    }

    /// How much less a full pack delivers at `load_a` at the temperature
    /// last measured than at the profile's reference temperature, as a
    /// fraction (0.15 = 15 % less), with that temperature; `None` without
    /// a measured temperature or a profile that knows temperature. The
    /// capacity and the sag both count: a cold pack holds less and reaches
    /// the cutoff sooner.
    pub fn cold_capacity_loss(&self, load_a: f64) -> Option<(f64, f64)> {
        let (model, t) = (self.temperature.as_ref()?, self.temperature_c?);
        let v_cut = self.cell_v_min * self.cells;
        let deliverable = |f: Factors, shift: &dyn Fn(f64) -> f64| {
            let cut = usable::cutoff_soc_pct(
                |soc| self.ocv.eval(soc) + shift(soc),
                |soc| self.elements_with(f, soc / 100.0).r_total(),
                load_a,
                v_cut,
            );
            (100.0 - cut) / 100.0 * f.capacity
        };
        let cold = deliverable(model.factors(t), &|soc| {
            model.ocv_shift(t, soc).0 * self.cells
        });
        let warm = deliverable(model.factors(model.reference_c), &|soc| {
            model.ocv_shift(model.reference_c, soc).0 * self.cells
        });
        (warm > 0.0).then(|| (t, (1.0 - cold / warm).max(0.0)))
    }

    /// The OCV table's pack voltage at `soc_pct` at the present
    /// temperature, and its slope per % SOC.
    fn ocv_at(&self, soc_pct: f64) -> (f64, f64) {
        let (v, slope) = (self.ocv.eval(soc_pct), self.ocv.slope(soc_pct));
        match (&self.temperature, self.temperature_c) {
            (Some(m), Some(t)) => {
                let (dv, ds) = m.ocv_shift(t, soc_pct);
                (v + dv * self.cells, slope + ds * self.cells)
            }
            _ => (v, slope),
        }
    }

    /// The true current for a measured one, by the estimated sensor error:
    /// measured = (1 + gain)·true + offset.
    fn true_current(&self, measured: f64) -> f64 {
        (measured - self.x[I_OFFSET]) / (1.0 + self.x[I_GAIN])
    }

    /// Sets the state to `soc` with the priors of every other state, the
    /// RC pairs discharged.
    fn reset_state(&mut self, soc: f64, soc_std: f64) {
        self.x = VecN::zeros();
        self.x[SOC] = soc;
        self.x[R_SCALE] = 1.0;
        self.x[SHORT_RATIO] = 1.0;
        self.x[LONG_RATIO] = 1.0;
        let ocv_std = self.ocv_std_v;
        self.p = MatN::from_diagonal(&VecN::from_column_slice(&[
            soc_std * soc_std,
            1e-4,
            1e-4,
            self.cfg.current_offset_std_a.powi(2),
            self.cfg.current_gain_std.powi(2),
            self.cfg.resistance_scale_std.powi(2),
            ocv_std * ocv_std,
            self.rc_ratio_std.powi(2),
            self.rc_ratio_std.powi(2),
        ]));
    }

    /// First usable sample: a first SOC from the voltage, where the
    /// linearised update that follows (on this same sample) sees no
    /// innovation, and a wide spread that the update narrows to what the
    /// voltage really tells, given the OCV-offset and resistance priors. At
    /// rest the voltage is OCV; under load the sag is added back with the
    /// profile's resistance, the RC pairs start at their steady state, and
    /// the start is marked uncertain.
    fn initialise(&mut self, v: f64, i: f64, rested: bool) {
        let at_rest = i.abs() < self.cfg.rest_current_a;
        let mut soc = self.ocv.invert(v) / 100.0;
        for _ in 0..3 {
            let sag = if at_rest {
                0.0
            } else {
                i * self.elements(soc).r_total()
            };
            let shift = self.ocv_at(soc * 100.0).0 - self.ocv.eval(soc * 100.0);
            soc = self
                .ocv
                .invert(v + sag - shift - self.hysteresis_v(soc * 100.0))
                / 100.0;
        }
        let soc_std = if at_rest {
            START_SOC_STD_AT_REST
        } else {
            START_SOC_STD_LOADED
        };
        self.reset_state(soc, soc_std);
        if !at_rest {
            let el = self.elements(soc);
            self.x[V_SHORT] = i * el.rts;
            self.x[V_LONG] = i * el.rtl;
            self.p[(V_SHORT, V_SHORT)] = (0.5 * i * el.rts).powi(2) + 1e-4;
            self.p[(V_LONG, V_LONG)] = (0.5 * i * el.rtl).powi(2) + 1e-4;
        }
        self.sanitise();
        self.initialised = true;
        self.rested_start = rested;
    }

    /// Time update over `dt` with the mean measured current `i` (eqs. 8–10,
    /// RC pairs discretised exactly for a current held over the step).
    fn predict(&mut self, i: f64, dt: f64) {
        let x = self.x;
        let el = self.elements(x[SOC]);
        let a1 = (-dt / el.tau_short()).exp();
        let a2 = (-dt / el.tau_long()).exp();
        let g = 1.0 + x[I_GAIN];
        let ic = (i - x[I_OFFSET]) / g;
        // d(true current)/d(offset) and d(true current)/d(gain error).
        let dic_do = -1.0 / g;
        let dic_dg = -ic / g;
        self.x[SOC] = x[SOC] - ic * dt / self.qc;
        if let Some((_, switch_c)) = &self.hysteresis
            && ic.is_finite()
            && ic != 0.0
        {
            let target = if ic > 0.0 { -1.0 } else { 1.0 };
            let a = (-(ic * dt).abs() / switch_c).exp();
            self.branch = target + (self.branch - target) * a;
        }
        let r = x[R_SCALE];
        self.x[V_SHORT] = a1 * x[V_SHORT] + (1.0 - a1) * r * x[SHORT_RATIO] * el.rts * ic;
        self.x[V_LONG] = a2 * x[V_LONG] + (1.0 - a2) * r * x[LONG_RATIO] * el.rtl * ic;

        let mut f = MatN::identity();
        f[(SOC, I_OFFSET)] = -dt / self.qc * dic_do;
        f[(SOC, I_GAIN)] = -dt / self.qc * dic_dg;
        for (k, mk, rk, ak) in [
            (V_SHORT, SHORT_RATIO, el.rts, a1),
            (V_LONG, LONG_RATIO, el.rtl, a2),
        ] {
            let m = x[mk];
            f[(k, k)] = ak;
            f[(k, I_OFFSET)] = (1.0 - ak) * r * m * rk * dic_do;
            f[(k, I_GAIN)] = (1.0 - ak) * r * m * rk * dic_dg;
            f[(k, R_SCALE)] = (1.0 - ak) * m * rk * ic;
            f[(k, mk)] = (1.0 - ak) * r * rk * ic;
        }
        let unknown = self.temperature_unknown();
        let r_walk = self.cfg.resistance_scale_walk
            * if unknown {
                UNKNOWN_TEMPERATURE_R_WALK
            } else {
                1.0
            };
        let mut q = VecN::from_column_slice(&[
            (self.cfg.soc_walk_pct / 100.0).powi(2),
            self.cfg.rc_voltage_walk_v.powi(2),
            self.cfg.rc_voltage_walk_v.powi(2),
            self.cfg.current_offset_walk_a.powi(2),
            self.cfg.current_gain_walk.powi(2),
            r_walk.powi(2),
            (self.cfg.ocv_offset_walk_v_per_cell * self.cells).powi(2),
            0.0,
            0.0,
        ]) * dt;
        // The RC pairs relax on the profile's time constants, not
        // necessarily this pack's: each pair's voltage may stray by
        // rc_ratio_std of itself over one of its time constants, so a
        // relaxation of another shape is absorbed where it is, not read as
        // charge.
        for (k, tau) in [(V_SHORT, el.tau_short()), (V_LONG, el.tau_long())] {
            let wander = (self.rc_ratio_std * x[k]).powi(2) * dt / tau;
            if wander.is_finite() {
                q[k] += wander;
            }
        }
        // The table's error changes with SOC: the offset walks with the
        // charge drawn, by ocv_shape_v over every 10 % of capacity.
        let moved_pct = (ic * dt / self.qc * 100.0).abs();
        if moved_pct.is_finite() {
            q[OCV_OFFSET] += self.ocv_shape_v.powi(2) * moved_pct / 10.0;
            // A capacity known only to σ: the SOC error is σ times the
            // fraction drawn, so its variance grows by σ²·d(drawn²).
            let drawn = (self.consumed_c / self.qc).abs();
            let sigma = self.capacity_std();
            if sigma > 0.0 && drawn.is_finite() {
                q[SOC] += sigma * sigma * 2.0 * drawn * moved_pct / 100.0;
            }
        }
        self.p = f * self.p * f.transpose() + MatN::from_diagonal(&q);
        self.sanitise();
    }

    /// Measurement update with terminal voltage `v` at measured current `i`
    /// (eq. 11, plus the OCV offset). Returns false when the innovation was
    /// beyond the gate: such a sample is flagged and weighed as if its noise
    /// put it exactly on the gate, so a spike moves the state little (the
    /// further out, the less) but a filter that has really lost track is
    /// never locked out of its measurements.
    fn correct(&mut self, v: f64, i: f64) -> bool {
        let x = self.x;
        let el = self.elements(x[SOC]);
        let g = 1.0 + x[I_GAIN];
        let ic = (i - x[I_OFFSET]) / g;
        let r = x[R_SCALE];
        let soc_pct = x[SOC] * 100.0;
        let (ocv, ocv_slope) = self.ocv_at(soc_pct);
        let predicted = ocv + self.hysteresis_v(soc_pct) + x[OCV_OFFSET]
            - x[V_SHORT]
            - x[V_LONG]
            - r * el.rs * ic;
        let mut h = RowN::zeros();
        h[SOC] = (ocv_slope + self.hysteresis_slope(soc_pct)) * 100.0;
        h[V_SHORT] = -1.0;
        h[V_LONG] = -1.0;
        h[I_OFFSET] = r * el.rs / g;
        h[I_GAIN] = r * el.rs * ic / g;
        h[R_SCALE] = -el.rs * ic;
        h[OCV_OFFSET] = 1.0;
        let hph = (h * self.p * h.transpose())[(0, 0)];
        // Skewed readings: the voltage may belong to any instant since the
        // last sample, so it is uncertain by up to the change in current
        // since then times the resistance.
        let di = match self.last {
            Some((_, _, i0)) if self.skewed_readings => (i - i0) / g,
            _ => 0.0,
        };
        let skew = r * el.rs * di;
        // The sag is the model's least certain part: the series drop is
        // uncertain by sag_uncertainty of itself, what the RC pairs hold by
        // as much as their proportions are (their time constants are the
        // profile's, perhaps not this pack's). Read as error, not as SOC,
        // until the pack has relaxed.
        let series = self.cfg.sag_uncertainty * r * el.rs * ic;
        let held = self.rc_ratio_std * (x[V_SHORT].abs() + x[V_LONG].abs());
        let mut noise =
            self.cfg.voltage_noise_v.powi(2) + series.powi(2) + held.powi(2) + skew.powi(2);
        let innovation = v - predicted;
        let gate = self.cfg.innovation_gate_sigma;
        let within = innovation * innovation <= gate * gate * (hph + noise);
        if !within {
            noise = innovation * innovation / (gate * gate) - hph;
        }
        let s = hph + noise;
        if !s.is_finite() || s <= 0.0 {
            return within;
        }
        let k = self.p * h.transpose() / s;
        self.x += k * innovation;
        let ikh = MatN::identity() - k * h;
        self.p = ikh * self.p * ikh.transpose() + k * k.transpose() * noise;
        self.project_soc();
        self.sanitise();
        within
    }

    /// The OCV's departure from the table's mean branch at `soc_pct`, V.
    fn hysteresis_v(&self, soc_pct: f64) -> f64 {
        self.hysteresis
            .as_ref()
            .map_or(0.0, |(t, _)| self.branch * t.eval(soc_pct))
    }

    /// d(hysteresis_v)/d(SOC %).
    fn hysteresis_slope(&self, soc_pct: f64) -> f64 {
        self.hysteresis
            .as_ref()
            .map_or(0.0, |(t, _)| self.branch * t.slope(soc_pct))
    }

    /// After a measurement update, SOC outside [0, 1] is projected back
    /// along the covariance (estimate projection): what the update wanted to
    /// put into an impossible SOC goes to the states correlated with it,
    /// chiefly the OCV offset. A rested pack reading above the table's 100 %
    /// is full, and the excess is its offset. Only the mean moves: the bound
    /// is an inequality, so it does not make SOC certain. (A prediction that
    /// counts the pack past empty is simply clamped: that is charge, not a
    /// voltage to explain.)
    fn project_soc(&mut self) {
        let soc = self.x[SOC];
        let bound = soc.clamp(0.0, 1.0);
        let var = self.p[(SOC, SOC)];
        if soc != bound && var > 0.0 {
            let shift = self.p.column(SOC) * ((soc - bound) / var);
            if shift.iter().all(|v| v.is_finite()) {
                self.x -= shift;
            }
        }
    }

    /// Keeps the state physical and the covariance symmetric, positive and
    /// finite whatever the input did.
    fn sanitise(&mut self) {
        let finite = self.x.iter().all(|v| v.is_finite()) && self.p.iter().all(|v| v.is_finite());
        if !finite {
            // Fall back to the last published SOC with a wide spread.
            let soc = self.estimate.soc.0 / 100.0;
            self.reset_state(soc.clamp(0.0, 1.0), 0.1);
            return;
        }
        let ocv_max = MAX_OCV_OFFSET_V_PER_CELL * self.cells;
        self.x[SOC] = self.x[SOC].clamp(0.0, 1.0);
        self.x[V_SHORT] = self.x[V_SHORT].clamp(-MAX_RC_V, MAX_RC_V);
        self.x[V_LONG] = self.x[V_LONG].clamp(-MAX_RC_V, MAX_RC_V);
        self.x[I_OFFSET] = self.x[I_OFFSET].clamp(-self.i_offset_max, self.i_offset_max);
        self.x[I_GAIN] = self.x[I_GAIN].clamp(-self.i_gain_max, self.i_gain_max);
        self.x[R_SCALE] = self.x[R_SCALE].clamp(R_SCALE_RANGE.0, R_SCALE_RANGE.1);
        for k in [SHORT_RATIO, LONG_RATIO] {
            self.x[k] = self.x[k].clamp(RC_RATIO_RANGE.0, RC_RATIO_RANGE.1);
        }
        self.x[OCV_OFFSET] = self.x[OCV_OFFSET].clamp(-ocv_max, ocv_max);
        self.p = 0.5 * (self.p + self.p.transpose());
        // Variances are capped at the square of each state's range (more
        // spread than that says nothing more) by scaling the row and column
        // together, which keeps P positive semi-definite.
        let caps = [
            1.0,
            MAX_RC_V,
            MAX_RC_V,
            self.i_offset_max,
            self.i_gain_max,
            R_SCALE_RANGE.1,
            ocv_max,
            RC_RATIO_RANGE.1,
            RC_RATIO_RANGE.1,
        ];
        for (k, cap) in caps.iter().enumerate() {
            let var = self.p[(k, k)];
            if var > cap * cap {
                let scale = cap / var.sqrt();
                for j in 0..N {
                    self.p[(k, j)] *= scale;
                    self.p[(j, k)] *= scale;
                }
            }
            self.p[(k, k)] = self.p[(k, k)].max(1e-14);
        }
    }

    fn publish(&mut self, sample: &Sample, faults: Faults) {
        let soc_pct = (self.x[SOC] * 100.0).clamp(0.0, 100.0);
        let soc_std_pct = (self.p[(SOC, SOC)].max(0.0).sqrt() * 100.0).min(100.0);
        let status = if !self.initialised {
            SocStatus::Unknown
        } else if !self.rested_start && !self.load_seen {
            // Resting since boot, but not yet for long enough.
            SocStatus::Unknown
        } else if soc_std_pct > self.cfg.uncertain_std_pct || !self.rested_start {
            SocStatus::Uncertain
        } else {
            SocStatus::Tracking
        };
        self.charge_state = if status == SocStatus::Unknown {
            ChargeState::Unknown
        } else {
            next_charge_state(
                self.charge_state,
                soc_pct,
                &self.thresholds,
                self.cfg.charge_state_hysteresis_pct,
            )
        };
        let el = self.elements(self.x[SOC]);
        // What the average load can still draw before the cutoff, at the
        // present temperature: not the whole SOC, which a cold pack's sag
        // would reach the cutoff short of.
        let time_remaining_s = (self.avg_current > 0.1)
            .then(|| self.usable_charge_c(self.avg_current) / self.avg_current);
        let amps = sample.amps.0;
        let current_bias = amps - self.true_current(amps);
        let current_bias = if current_bias.is_finite() {
            current_bias
        } else {
            self.x[I_OFFSET]
        };
        self.estimate = Estimate {
            t: sample.t,
            status,
            soc: Percent(soc_pct),
            soc_std: Percent(soc_std_pct),
            consumed_mah: self.consumed_c / 3.6,
            energy_wh: self.energy_j / 3600.0,
            ocv: Volts(self.ocv_at(soc_pct).0 + self.hysteresis_v(soc_pct) + self.x[OCV_OFFSET]),
            r_internal_ohm: self.x[R_SCALE]
                * (el.rs + el.rts * self.x[SHORT_RATIO] + el.rtl * self.x[LONG_RATIO]),
            current_bias: Amps(current_bias),
            volts: sample.volts,
            amps: sample.amps,
            time_remaining_s,
            charge_state: self.charge_state,
            faults,
        };
    }
}

/// The charge state for `soc`, moving to a better state only once SOC is
/// `hysteresis` above the threshold.
fn next_charge_state(
    current: ChargeState,
    soc: f64,
    th: &Thresholds,
    hysteresis: f64,
) -> ChargeState {
    let raw = |soc: f64| {
        if soc < th.emergency_pct {
            ChargeState::Emergency
        } else if soc < th.critical_pct {
            ChargeState::Critical
        } else if soc < th.low_pct {
            ChargeState::Low
        } else {
            ChargeState::Ok
        }
    };
    let now = raw(soc);
    if current == ChargeState::Unknown || now >= current {
        now
    } else {
        // Improving: only as far as SOC minus the hysteresis allows.
        raw(soc - hysteresis).min(current)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sample::InvalidReason;
    use proptest::prelude::*;

    pub(super) fn zippy() -> Profile {
        Profile::builtin("zippy-5000-4s").unwrap()
    }

    pub(super) fn sample(t: f64, v: f64, i: f64) -> Sample {
        Sample::new(Seconds(t), Volts(v), Amps(i))
    }

    fn assert_sane(e: &Estimate) {
        assert!((0.0..=100.0).contains(&e.soc.0), "soc {}", e.soc.0);
        assert!(
            e.soc_std.0.is_finite() && e.soc_std.0 >= 0.0,
            "std {}",
            e.soc_std.0
        );
        for (name, v) in [
            ("consumed_mah", e.consumed_mah),
            ("energy_wh", e.energy_wh),
            ("ocv", e.ocv.0),
            ("r_internal_ohm", e.r_internal_ohm),
            ("current_bias", e.current_bias.0),
        ] {
            assert!(v.is_finite(), "{name} = {v}");
        }
        if let Some(tr) = e.time_remaining_s {
            assert!(tr.is_finite() && tr >= 0.0, "time_remaining {tr}");
        }
    }

    fn any_value() -> impl Strategy<Value = f64> {
        prop_oneof![
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(0.0),
            Just(f64::MAX),
            Just(-f64::MAX),
            -1e6..1e6f64,
            any::<f64>(),
        ]
    }

    fn pack_volts() -> impl Strategy<Value = f64> {
        prop_oneof![3 => 12.0..17.5f64, 1 => any_value()]
    }

    fn pack_amps() -> impl Strategy<Value = f64> {
        prop_oneof![3 => -5.0..60.0f64, 1 => any_value()]
    }

    fn time_step() -> impl Strategy<Value = f64> {
        prop_oneof![
            4 => 0.001..1.0f64,
            1 => Just(0.0),
            1 => -1e3..0.0f64,
            1 => Just(1e9),
            1 => Just(f64::MAX),
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
        ]
    }

    fn validity() -> impl Strategy<Value = Result<(), InvalidReason>> {
        prop_oneof![
            6 => Just(Ok(())),
            1 => Just(Err(InvalidReason::StuckCode)),
            1 => Just(Err(InvalidReason::BusError)),
            1 => Just(Err(InvalidReason::NotFinite)),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(128))]

        /// Whatever arrives, SOC stays in [0, 100], its spread finite and
        /// non-negative, nothing is NaN, and an unusable sample changes no
        /// SOC.
        #[test]
        fn estimate_stays_sane(
            steps in prop::collection::vec(
                (time_step(), pack_volts(), pack_amps(), validity()),
                1..150,
            ),
            maxamps in any::<bool>(),
        ) {
            let profile = if maxamps {
                Profile::builtin("maxamps-11000-4s").unwrap()
            } else {
                zippy()
            };
            let mut est = Estimator::new(&profile, &EstimatorConfig::default());
            let mut t = 0.0f64;
            for (dt, v, i, validity) in steps {
                let ts = t + dt;
                if ts.is_finite() {
                    t = ts;
                }
                let s = Sample {
                    t: Seconds(ts),
                    volts: Volts(v),
                    amps: Amps(i),
                    raw: None,
                    validity,
                    temperature: None,
                };
                let before = est.estimate().soc;
                let e = *est.update(&s);
                assert_sane(&e);
                if !s.is_usable() {
                    prop_assert_eq!(e.soc, before);
                    prop_assert!(e.faults.contains(Faults::INVALID_SAMPLE));
                }
            }
        }
    }

    fn cold_zippy() -> Profile {
        use crate::battery::temperature::{TemperaturePoint, TemperatureSpec};
        let mut spec = zippy().spec;
        spec.temperature = Some(TemperatureSpec {
            source: None,
            generic: false,
            reference_c: 25.0,
            points: vec![TemperaturePoint {
                t_c: 0.0,
                capacity: 0.9,
                resistance: 3.0,
                long_resistance: None,
                tau: 1.0,
                ocv_shift: None,
            }],
        });
        Profile::from_spec(spec).unwrap()
    }

    /// The usable charge at a load is the SOC above the loaded cutoff:
    /// less in the cold (less capacity, more sag), and nothing said of the
    /// cold without a measured temperature.
    #[test]
    fn a_cold_pack_delivers_less_at_a_load() {
        let profile = cold_zippy();
        let cfg = EstimatorConfig::default();
        let at = |t: Option<f64>| {
            let mut est = Estimator::new(&profile, &cfg);
            for k in 0..50 {
                let s = sample(f64::from(k) * 0.1, 16.7, 0.0)
                    .with_temperature(t.map(crate::units::Celsius));
                est.update(&s);
            }
            est
        };
        let (warm, cold, unknown) = (at(Some(25.0)), at(Some(0.0)), at(None));
        let load = profile.capacity_ah(); // 1C
        let (w, c) = (warm.usable_charge_c(load), cold.usable_charge_c(load));
        assert!(w > 0.0 && c < 0.9 * w, "warm {w} C, cold {c} C");
        assert!(w <= warm.qc + 1e-9);
        let (t, loss) = cold
            .cold_capacity_loss(load)
            .expect("measured, and the profile knows");
        assert_eq!(t, 0.0);
        assert!(loss > 0.1 && loss < 0.9, "{loss}");
        let (_, none) = warm.cold_capacity_loss(load).unwrap();
        assert!(none.abs() < 1e-9, "{none}");
        assert_eq!(unknown.cold_capacity_loss(load), None);
        // More load, less usable; no load, all of it.
        assert!(cold.usable_charge_c(2.0 * load) < c);
        assert!((cold.usable_charge_c(0.0) - cold.x[SOC] * cold.qc).abs() / cold.qc < 0.05);
    }

    /// A cold pack discharged on a square load, the temperature given (or
    /// not): the largest SOC step between samples and the last estimate.
    fn cold_discharge(temperature: impl Fn(f64) -> Option<f64>) -> (f64, Estimate) {
        let profile = cold_zippy();
        let mut truth_spec = zippy().spec;
        truth_spec.capacity_mah *= 0.9;
        truth_spec.model.resistance_scale *= 3.0;
        let truth = Profile::from_spec(truth_spec).unwrap();
        let model = PackModel::new(&truth, Mismatch::NONE);
        let mut pack = crate::battery::model::PackState::rested(0.95);
        let mut est = Estimator::new(&profile, &EstimatorConfig::default());
        let mut worst = 0.0f64;
        let mut prev: Option<f64> = None;
        for k in 0..6000u32 {
            let t = f64::from(k) * 0.5;
            let i = if t < 10.0 {
                0.0
            } else if ((t / 60.0) as u64).is_multiple_of(2) {
                15.0
            } else {
                5.0
            };
            let mut s = sample(t, pack.terminal_voltage(&model, i), i);
            s.temperature = temperature(t).map(crate::units::Celsius);
            let e = *est.update(&s);
            if let Some(p) = prev {
                worst = worst.max((e.soc.0 - p).abs());
            }
            prev = Some(e.soc.0);
            pack.step(&model, i, 0.5);
        }
        (worst, *est.estimate())
    }

    #[test]
    fn a_warming_pack_moves_its_soc_smoothly_and_an_unknown_one_is_less_certain() {
        // Warming 0 → 5 °C over the discharge: no step larger than the
        // charge of one sample allows (15 A · 0.5 s is 0.04 % of 5 Ah).
        let (step, known) = cold_discharge(|t| Some(5.0 * t / 3000.0));
        assert!(step < 0.2, "{step} pp in one sample");
        let (_, unknown) = cold_discharge(|_| None);
        assert!(
            unknown.soc_std.0 > known.soc_std.0,
            "{} vs {}",
            unknown.soc_std.0,
            known.soc_std.0
        );
    }

    #[test]
    fn rest_start_waits_then_reads_the_ocv_table() {
        let profile = zippy();
        let cfg = EstimatorConfig::default();
        for v in [16.4, 15.8, 15.4] {
            let mut est = Estimator::new(&profile, &cfg);
            let expected = profile.ocv.invert(v);
            let mut t = 0.0;
            while t < cfg.rest_time_s - 1e-9 {
                let e = est.update(&sample(t, v, 0.1));
                assert_eq!(e.status, SocStatus::Unknown, "t = {t}");
                assert_eq!(e.charge_state, ChargeState::Unknown);
                t += 0.1;
            }
            let e = *est.update(&sample(cfg.rest_time_s + 0.05, v, 0.1));
            assert_eq!(e.status, SocStatus::Tracking, "{v} V");
            assert!(
                (e.soc.0 - expected).abs() < 0.3,
                "{v} V: {} % against the table's {expected} %",
                e.soc.0
            );
            assert_ne!(e.charge_state, ChargeState::Unknown);
        }
    }

    #[test]
    fn load_before_any_rest_is_uncertain() {
        let profile = zippy();
        let cfg = EstimatorConfig::default();
        let mut est = Estimator::new(&profile, &cfg);
        for k in 0..200 {
            let e = est.update(&sample(f64::from(k) * 0.1, 15.3, 12.0));
            assert_eq!(e.status, SocStatus::Uncertain, "sample {k}");
        }
        // A rest long enough makes it a rested start.
        let mut last = *est.estimate();
        for k in 0..50 {
            last = *est.update(&sample(20.0 + f64::from(k) * 0.1, 15.6, 0.0));
        }
        assert_eq!(last.status, SocStatus::Tracking);
    }

    #[test]
    fn charge_state_moves_down_at_once_and_up_with_hysteresis() {
        let th = zippy().spec.thresholds;
        let h = 1.0;
        let mut cs = ChargeState::Unknown;
        let mut go = |soc: f64| {
            cs = next_charge_state(cs, soc, &th, h);
            cs
        };
        use ChargeState::*;
        assert_eq!(go(50.0), Ok);
        assert_eq!(go(th.low_pct - 0.1), Low);
        assert_eq!(go(th.low_pct + 0.5), Low, "within the hysteresis");
        assert_eq!(go(th.low_pct + 1.1), Ok);
        assert_eq!(go(th.low_pct - 0.1), Low);
        assert_eq!(go(th.critical_pct - 0.1), Critical);
        assert_eq!(go(th.emergency_pct - 0.1), Emergency);
        assert_eq!(go(th.emergency_pct + 0.9), Emergency);
        assert_eq!(go(th.emergency_pct + 1.1), Critical);
        assert_eq!(go(th.critical_pct + 0.5), Critical);
        assert_eq!(go(th.critical_pct + 1.5), Low);
        // A big recovery (a fresh pack) goes straight to OK; a big drop
        // straight to EMERGENCY.
        assert_eq!(go(90.0), Ok);
        assert_eq!(go(5.0), Emergency);
        // From Unknown the raw state applies with no hysteresis.
        assert_eq!(next_charge_state(Unknown, th.low_pct + 0.1, &th, h), Ok);
    }

    #[test]
    fn a_voltage_spike_is_flagged_and_barely_moves_soc() {
        let profile = zippy();
        let mut est = Estimator::new(&profile, &EstimatorConfig::default());
        for k in 0..100 {
            est.update(&sample(f64::from(k) * 0.1, 15.8, 0.0));
        }
        let before = est.estimate().soc.0;
        let e = *est.update(&sample(10.0, 11.0, 0.0));
        assert!(e.faults.contains(Faults::SPIKES));
        assert!((e.soc.0 - before).abs() < 0.2, "{before} -> {}", e.soc.0);
        let e = *est.update(&sample(10.1, 15.8, 0.0));
        assert!(!e.faults.contains(Faults::SPIKES));
    }

    #[test]
    fn default_config_is_valid_and_every_field_is_checked() {
        let cfg = EstimatorConfig::default();
        cfg.validate().unwrap();
        let table = toml::Value::try_from(&cfg).unwrap();
        let keys: Vec<String> = table.as_table().unwrap().keys().cloned().collect();
        assert!(keys.len() >= 18, "{keys:?}");
        for key in keys {
            for bad in [f64::NAN, -1e9, 1e9] {
                let mut t = table.clone();
                t.as_table_mut()
                    .unwrap()
                    .insert(key.clone(), toml::Value::Float(bad));
                let broken: EstimatorConfig = t.try_into().unwrap();
                let err = broken
                    .validate()
                    .expect_err(&format!("{key} = {bad} passed"));
                assert_eq!(err.key, key);
            }
        }
        let unknown = toml::from_str::<EstimatorConfig>("bogus = 1.0");
        assert!(unknown.is_err());
        let partial: EstimatorConfig = toml::from_str("rest_time_s = 5.0").unwrap();
        assert_eq!(partial.rest_time_s, 5.0);
        assert_eq!(partial.voltage_noise_v, cfg.voltage_noise_v);
    }

    #[test]
    fn smooth_ocv_passes_through_the_knots_and_stays_monotone() {
        let profile = zippy();
        let smooth = MonotoneCubic::new(&profile.ocv);
        for (x, y) in profile.ocv.points() {
            assert!((smooth.eval(x) - y).abs() < 1e-12);
        }
        let mut prev = smooth.eval(0.0);
        for k in 1..=10_000 {
            let x = f64::from(k) * 0.01;
            let y = smooth.eval(x);
            assert!(y >= prev - 1e-12, "falls at {x} %");
            assert!(smooth.slope(x) >= -1e-12);
            // The slope is the derivative of eval.
            if (1.0..99.0).contains(&x) {
                let num = (smooth.eval(x + 1e-6) - smooth.eval(x - 1e-6)) / 2e-6;
                assert!((num - smooth.slope(x)).abs() < 1e-4, "slope at {x} %");
            }
            if (3.0..100.0).contains(&x) {
                assert!((smooth.invert(y) - x).abs() < 1e-6, "invert at {x} %");
            }
            prev = y;
        }
        // Near the model's own curve, where the chords are mV off.
        let model = PackModel::new(&profile, Mismatch::NONE);
        for k in 200..=1000 {
            let soc = f64::from(k) / 10.0;
            let err = (smooth.eval(soc) - model.elements(soc / 100.0).e0).abs();
            assert!(err < 1e-3, "{err} V at {soc} %");
        }
    }

    #[test]
    fn a_rested_pack_on_its_discharge_branch_is_read_through_the_hysteresis() {
        let mut spec = zippy().spec;
        spec.ocv.hysteresis = Some(vec![[0.0, 0.08], [100.0, 0.08]]);
        let profile = Profile::from_spec(spec).unwrap();
        let cfg = EstimatorConfig::default();
        // 50 % on the discharge branch: 80 mV below the table's mean.
        let v = MonotoneCubic::new(&profile.ocv).eval(50.0) - 0.08;
        let mut with = Estimator::new(&profile, &cfg);
        let mut without = Estimator::new(&zippy(), &cfg);
        for k in 0..100 {
            let s = sample(f64::from(k) * 0.1, v, 0.0);
            with.update(&s);
            without.update(&s);
        }
        let (a, b) = (with.estimate().soc.0, without.estimate().soc.0);
        assert!((a - 50.0).abs() < 1.0, "{a} %");
        assert!(
            b < 48.0,
            "{b} %: without the hysteresis the branch reads low"
        );
    }

    #[test]
    fn the_sensor_states_are_held_within_three_of_their_spreads() {
        // A sensor far outside any specification (reads 40 % high and 3 A
        // off): the filter may not follow it beyond its bounds, and the
        // bounds are the configured spreads', not fixed numbers.
        let profile = zippy();
        let model = PackModel::new(&profile, Mismatch::NONE);
        for (offset_std, gain_std) in [(0.3, 0.05), (0.1, 0.02)] {
            let cfg = EstimatorConfig {
                current_offset_std_a: offset_std,
                current_gain_std: gain_std,
                ..EstimatorConfig::default()
            };
            let mut est = Estimator::new(&profile, &cfg);
            let mut pack = crate::battery::model::PackState::rested(0.9);
            let (mut max_off, mut max_gain) = (0.0f64, 0.0f64);
            for k in 0..6000u64 {
                let t = f64::from(k as u32) * 0.1;
                let i = if ((t / 30.0) as u64).is_multiple_of(2) {
                    2.0
                } else {
                    25.0
                };
                est.update(&sample(t, pack.terminal_voltage(&model, i), 1.4 * i + 3.0));
                pack.step(&model, i, 0.1);
                let l = est.learnt();
                max_off = max_off.max(l.current_offset_a.abs());
                max_gain = max_gain.max(l.current_gain_error.abs());
            }
            assert!(
                max_off <= SENSOR_BOUND_SIGMA * offset_std + 1e-12,
                "{max_off} A"
            );
            assert!(
                max_gain <= SENSOR_BOUND_SIGMA * gain_std + 1e-12,
                "{max_gain}"
            );
        }
    }

    /// Per-cell OCV of another 4.35 V LiCoO2 polymer cell than the LiHV
    /// chemistry's (Pine64 PineTab2's battery, 20 C, from the Linux kernel
    /// device tree rk3566-pinetab2.dtsi): 6 to 29 mV from it over 30–95 %.
    const OTHER_LIHV_CELL: [[f64; 2]; 21] = [
        [0.0, 3.400],
        [5.0, 3.492],
        [10.0, 3.535],
        [15.0, 3.589],
        [20.0, 3.640],
        [25.0, 3.706],
        [30.0, 3.755],
        [35.0, 3.773],
        [40.0, 3.776],
        [45.0, 3.780],
        [50.0, 3.798],
        [55.0, 3.833],
        [60.0, 3.885],
        [65.0, 3.928],
        [70.0, 3.972],
        [75.0, 4.022],
        [80.0, 4.080],
        [85.0, 4.136],
        [90.0, 4.192],
        [95.0, 4.250],
        [100.0, 4.322],
    ];

    /// Three flights of a 6S 4500 mAh pack that is neither the generated
    /// profile's curve nor its circuit (another cell's OCV 40 mV higher, a
    /// series resistance 3x the profile's, relaxation in 8 and 60 s rather
    /// than the published cell's 30 and 200), read through a sensor within
    /// its specification. Per flight: the SOC drop and the charge counted,
    /// in % of capacity, and the learnt sensor states.
    fn fly_another_pack(profile: &Profile) -> Vec<(f64, f64, Learnt)> {
        let curve = Table::new(
            &OTHER_LIHV_CELL,
            crate::battery::table::Monotonicity::Increasing,
        )
        .unwrap();
        let (r0, r1, tau1, r2, tau2): (f64, f64, f64, f64, f64) = (0.05, 0.012, 8.0, 0.004, 60.0);
        let capacity_c = 4.5 * 3600.0;
        let (mut soc, mut v1, mut v2) = (0.97, 0.0, 0.0);
        let mut est = Estimator::new(profile, &EstimatorConfig::default());
        let hz = 5.0;
        let mut t = 0.0;
        let mut out = Vec::new();
        for flight in 0..3 {
            if flight > 0 {
                // The pack rests unlogged between flights.
                let gap = 200.0;
                v1 *= (-gap / tau1).exp();
                v2 *= (-gap / tau2).exp();
                est.rest_unmeasured(gap);
                t += gap;
            }
            let mut start = None;
            let mut counted = 0.0;
            let duration = 20.0 + 200.0 + 40.0;
            for k in 0..(duration * hz) as u64 {
                let tf = f64::from(k as u32) / hz;
                let i = if (20.0..220.0).contains(&tf) {
                    22.0 + 5.0 * (tf / 7.0).sin()
                        + if ((tf / 25.0) as u64).is_multiple_of(2) {
                            4.0
                        } else {
                            -3.0
                        }
                } else {
                    0.0
                };
                let v = 6.0 * (curve.eval(soc * 100.0) + 0.04) - i * r0 - v1 - v2;
                // The sensor: 2 % low, 0.2 A off.
                let soc_now = est.update(&sample(t, v, 0.98 * i - 0.2)).soc.0;
                start.get_or_insert(soc_now);
                let dt = 1.0 / hz;
                counted += (0.98 * i - 0.2) * dt;
                soc -= i * dt / capacity_c;
                v1 = i * r1 + (v1 - i * r1) * (-dt / tau1).exp();
                v2 = i * r2 + (v2 - i * r2) * (-dt / tau2).exp();
                t += dt;
            }
            let drop = start.unwrap_or(0.0) - est.estimate().soc.0;
            out.push((drop, counted / capacity_c * 100.0, est.learnt()));
        }
        out
    }

    #[test]
    fn another_cells_curve_and_circuit_go_to_the_offset_not_to_the_sensor() {
        use crate::battery::chemistry::Chemistry;
        use crate::battery::new_profile::{NewPack, new_profile};
        let generated = new_profile(&NewPack {
            chemistry: Chemistry::Lihv,
            cells: 6,
            parallel: 1,
            capacity_mah: 4500.0,
            c_rating: None,
            name: None,
        })
        .unwrap()
        .profile;
        let cfg = EstimatorConfig::default();
        for (n, (drop, counted, learnt)) in fly_another_pack(&generated).into_iter().enumerate() {
            assert!(
                (drop - counted).abs() <= 3.0,
                "flight {n}: SOC fell {drop:.1} pp, {counted:.1} % counted"
            );
            // Well inside the bounds: the model, not the clamp, keeps them.
            assert!(
                learnt.current_offset_a.abs() < 1.5 * cfg.current_offset_std_a,
                "flight {n}: {learnt:?}"
            );
            assert!(
                learnt.current_gain_error.abs() < 1.5 * cfg.current_gain_std,
                "flight {n}: {learnt:?}"
            );
        }
        // The same profile claiming its curve and circuit are this pack's:
        // the mismatch has nowhere to go but the sensor, which is driven to
        // its bounds (the cause this guards against).
        let mut spec = generated.spec.clone();
        spec.ocv.uncertainty_v_per_cell = None;
        spec.model.rc_uncertainty = None;
        let bare = Profile::from_spec(spec).unwrap();
        let worst = fly_another_pack(&bare)
            .iter()
            .map(|(_, _, l)| l.current_gain_error.abs() / cfg.current_gain_std)
            .fold(0.0, f64::max);
        assert!(worst > 2.0, "{worst} standard deviations");
    }
}
