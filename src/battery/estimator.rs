//! State-of-charge estimation: rest detection and an OCV start, coulomb
//! counting (PAPER-NOTES.md eqs. 16–17), and an extended Kalman filter on the
//! two-RC model (eqs. 8–11) that also tracks a current-sensor bias and a
//! resistance scale, so neither a biased sensor nor a pack that is not quite
//! its profile makes SOC drift.
//!
//! Pure: samples carry their own monotonic timestamps; nothing here reads a
//! clock.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::battery::model::{Mismatch, PackModel};
use crate::battery::profile::{Profile, Thresholds};
use crate::battery::table::Table;
use crate::sample::Sample;
use crate::units::{Amps, Percent, Seconds, Volts};
use crate::validate::{FieldError, check_positive, check_range};

/// Estimator tuning. The defaults suit a 4S pack read through a 10-bit ADC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Below this current the pack counts as resting.
    pub rest_current_a: f64,
    /// How long the pack must rest before its voltage is taken as OCV.
    pub rest_time_s: f64,
    /// Standard deviation of a voltage sample against the model (ADC noise,
    /// quantisation and model error together).
    pub voltage_noise_v: f64,
    /// How far a real pack's rested voltage may be from the profile's OCV
    /// table, per cell (one standard deviation).
    pub ocv_uncertainty_v_per_cell: f64,
    /// Initial standard deviation of the current-sensor bias.
    pub current_bias_std_a: f64,
    /// Random-walk rate of the current-sensor bias, A/√s.
    pub current_bias_walk_a: f64,
    /// Initial standard deviation of the resistance scale (1 = profile).
    pub resistance_scale_std: f64,
    /// Random-walk rate of the resistance scale, 1/√s.
    pub resistance_scale_walk: f64,
    /// Random-walk rate of the RC voltages (model error), V/√s.
    pub rc_voltage_walk_v: f64,
    /// Random-walk rate of SOC itself beyond coulomb counting, %/√s.
    pub soc_walk_pct: f64,
    /// Above this standard deviation the SOC is reported as uncertain.
    pub uncertain_std_pct: f64,
    /// Time constant of the average current behind time_remaining.
    pub average_current_tau_s: f64,
    /// Innovations beyond this many standard deviations are rejected as
    /// spikes.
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
            voltage_noise_v: 0.02,
            ocv_uncertainty_v_per_cell: 0.005,
            current_bias_std_a: 0.5,
            current_bias_walk_a: 2e-4,
            resistance_scale_std: 0.3,
            resistance_scale_walk: 1e-3,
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
        check_positive("voltage_noise_v", self.voltage_noise_v)?;
        check_positive(
            "ocv_uncertainty_v_per_cell",
            self.ocv_uncertainty_v_per_cell,
        )?;
        check_positive("current_bias_std_a", self.current_bias_std_a)?;
        check_range("current_bias_walk_a", self.current_bias_walk_a, 0.0, 1.0)?;
        check_positive("resistance_scale_std", self.resistance_scale_std)?;
        check_range(
            "resistance_scale_walk",
            self.resistance_scale_walk,
            0.0,
            1.0,
        )?;
        check_range("rc_voltage_walk_v", self.rc_voltage_walk_v, 0.0, 1.0)?;
        check_range("soc_walk_pct", self.soc_walk_pct, 0.0, 1.0)?;
        check_range("uncertain_std_pct", self.uncertain_std_pct, 0.1, 100.0)?;
        check_positive("average_current_tau_s", self.average_current_tau_s)?;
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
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

/// Everything the estimator knows after one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub t: Seconds,
    pub status: SocStatus,
    pub soc: Percent,
    /// One standard deviation of `soc`.
    pub soc_std: Percent,
    /// Charge drawn since start, from the bias-corrected current.
    pub consumed_mah: f64,
    pub energy_wh: f64,
    /// Open-circuit voltage at the estimated SOC.
    pub ocv: Volts,
    /// Steady-state internal resistance (Rs + Rts + Rtl, scaled).
    pub r_internal_ohm: f64,
    /// Estimated current-sensor bias (measured minus true).
    pub current_bias: Amps,
    /// Last usable measurement.
    pub volts: Volts,
    pub amps: Amps,
    /// Time to empty at the recent average current; None at rest.
    pub time_remaining_s: Option<f64>,
    pub charge_state: ChargeState,
    pub faults: Faults,
}

const SOC: usize = 0;
const V_SHORT: usize = 1;
const V_LONG: usize = 2;
const BIAS: usize = 3;
const R_SCALE: usize = 4;
type Vec5 = SVector<f64, 5>;
type Mat5 = SMatrix<f64, 5, 5>;

/// The SOC estimator for one pack.
#[derive(Debug, Clone)]
pub struct Estimator {
    cfg: EstimatorConfig,
    model: PackModel,
    ocv: Table,
    thresholds: Thresholds,
    cells: f64,
    cell_v_min: f64,
    max_current_a: f64,
    qc: f64,
    /// [soc fraction, v_short, v_long, bias A, resistance scale].
    x: Vec5,
    p: Mat5,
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
        let mut x = Vec5::zeros();
        x[R_SCALE] = 1.0;
        Self {
            cfg: cfg.clone(),
            qc: model.charge_capacity_c(),
            model,
            ocv: profile.ocv.clone(),
            thresholds: profile.spec.thresholds,
            cells: f64::from(profile.cells()),
            cell_v_min: profile.spec.cell_v_min,
            max_current_a: profile.spec.max_current_a,
            x,
            p: Mat5::zeros(),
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
        }
    }

    /// The latest estimate.
    pub fn estimate(&self) -> &Estimate {
        &self.estimate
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
        } else if !self.rested_start && rested {
            self.restart_from_ocv(v);
        }

        if let Some((t0, _, i0)) = self.last {
            let dt = t - t0;
            if dt > 0.0 {
                // Trapezoid current over the interval: exact for a ramp.
                let i_mean = 0.5 * (i0 + i);
                self.predict(i_mean, dt);
                let ic = i_mean - self.x[BIAS];
                self.consumed_c += ic * dt;
                self.energy_j += ic * dt * v;
                let a = 1.0 - (-dt / self.cfg.average_current_tau_s).exp();
                self.avg_current += a * (ic - self.avg_current);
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

    /// First usable sample: read SOC from the voltage. At rest that is the
    /// OCV; under load the sag is added back with the profile's resistance
    /// and the start is marked uncertain.
    fn initialise(&mut self, v: f64, i: f64, rested: bool) {
        let at_rest = i.abs() < self.cfg.rest_current_a;
        let mut soc = self.ocv.invert(v) / 100.0;
        if !at_rest {
            for _ in 0..3 {
                soc = self.ocv.invert(v + i * self.model.elements(soc).r_total()) / 100.0;
            }
        }
        self.x = Vec5::from_column_slice(&[soc, 0.0, 0.0, 0.0, 1.0]);
        let soc_std = if at_rest { self.ocv_soc_std(soc) } else { 0.15 };
        self.p = Mat5::from_diagonal(&Vec5::from_column_slice(&[
            soc_std * soc_std,
            1e-4,
            1e-4,
            self.cfg.current_bias_std_a.powi(2),
            self.cfg.resistance_scale_std.powi(2),
        ]));
        if !at_rest {
            // Under load the RC pairs are charged; start them at their
            // steady state with a wide spread.
            let el = self.model.elements(soc);
            self.x[V_SHORT] = i * el.rts;
            self.x[V_LONG] = i * el.rtl;
            self.p[(V_SHORT, V_SHORT)] = (0.5 * i * el.rts).powi(2) + 1e-4;
            self.p[(V_LONG, V_LONG)] = (0.5 * i * el.rtl).powi(2) + 1e-4;
        }
        self.initialised = true;
        self.rested_start = rested;
    }

    /// The pack has now rested: take its voltage as OCV and restart SOC
    /// from it, keeping what was learnt about bias and resistance.
    fn restart_from_ocv(&mut self, v: f64) {
        let soc = self.ocv.invert(v) / 100.0;
        let std = self.ocv_soc_std(soc);
        if std * std < self.p[(SOC, SOC)] {
            self.x[SOC] = soc;
            self.x[V_SHORT] = 0.0;
            self.x[V_LONG] = 0.0;
            for k in 0..5 {
                self.p[(SOC, k)] = 0.0;
                self.p[(k, SOC)] = 0.0;
                self.p[(V_SHORT, k)] = 0.0;
                self.p[(k, V_SHORT)] = 0.0;
                self.p[(V_LONG, k)] = 0.0;
                self.p[(k, V_LONG)] = 0.0;
            }
            self.p[(SOC, SOC)] = std * std;
            self.p[(V_SHORT, V_SHORT)] = 1e-6;
            self.p[(V_LONG, V_LONG)] = 1e-6;
        }
        self.rested_start = true;
    }

    /// SOC standard deviation (fraction) of an OCV reading at `soc`.
    fn ocv_soc_std(&self, soc: f64) -> f64 {
        let volt_std =
            (self.cfg.ocv_uncertainty_v_per_cell * self.cells).hypot(self.cfg.voltage_noise_v);
        let slope_per_fraction = self.ocv.slope(soc * 100.0) * 100.0;
        if slope_per_fraction > 1e-6 {
            (volt_std / slope_per_fraction).clamp(0.002, 0.3)
        } else {
            0.3
        }
    }

    /// Time update over `dt` with the mean measured current `i`.
    fn predict(&mut self, i: f64, dt: f64) {
        let x = self.x;
        let el = self.model.elements(x[SOC]);
        let a1 = (-dt / el.tau_short()).exp();
        let a2 = (-dt / el.tau_long()).exp();
        let r = x[R_SCALE];
        let ic = i - x[BIAS];
        self.x[SOC] = x[SOC] - ic * dt / self.qc;
        self.x[V_SHORT] = a1 * x[V_SHORT] + (1.0 - a1) * r * el.rts * ic;
        self.x[V_LONG] = a2 * x[V_LONG] + (1.0 - a2) * r * el.rtl * ic;

        let mut f = Mat5::identity();
        f[(SOC, BIAS)] = dt / self.qc;
        f[(V_SHORT, V_SHORT)] = a1;
        f[(V_SHORT, BIAS)] = -(1.0 - a1) * r * el.rts;
        f[(V_SHORT, R_SCALE)] = (1.0 - a1) * el.rts * ic;
        f[(V_LONG, V_LONG)] = a2;
        f[(V_LONG, BIAS)] = -(1.0 - a2) * r * el.rtl;
        f[(V_LONG, R_SCALE)] = (1.0 - a2) * el.rtl * ic;
        let q = Vec5::from_column_slice(&[
            (self.cfg.soc_walk_pct / 100.0).powi(2),
            self.cfg.rc_voltage_walk_v.powi(2),
            self.cfg.rc_voltage_walk_v.powi(2),
            self.cfg.current_bias_walk_a.powi(2),
            self.cfg.resistance_scale_walk.powi(2),
        ]) * dt;
        self.p = f * self.p * f.transpose() + Mat5::from_diagonal(&q);
        self.sanitise();
    }

    /// Measurement update with terminal voltage `v` at current `i`
    /// (eq. 11). Returns false when the sample was rejected as a spike.
    fn correct(&mut self, v: f64, i: f64) -> bool {
        let x = self.x;
        let el = self.model.elements(x[SOC]);
        let ic = i - x[BIAS];
        let r = x[R_SCALE];
        let soc_pct = x[SOC] * 100.0;
        let predicted = self.ocv.eval(soc_pct) - x[V_SHORT] - x[V_LONG] - r * el.rs * ic;
        let h = SMatrix::<f64, 1, 5>::from_row_slice(&[
            self.ocv.slope(soc_pct) * 100.0,
            -1.0,
            -1.0,
            r * el.rs,
            -el.rs * ic,
        ]);
        let noise = self.cfg.voltage_noise_v.powi(2);
        let s = (h * self.p * h.transpose())[(0, 0)] + noise;
        let innovation = v - predicted;
        if !(s > 0.0) || innovation.abs() > self.cfg.innovation_gate_sigma * s.sqrt() {
            return false;
        }
        let k = self.p * h.transpose() / s;
        self.x += k * innovation;
        let ikh = Mat5::identity() - k * h;
        self.p = ikh * self.p * ikh.transpose() + k * k.transpose() * noise;
        self.sanitise();
        true
    }

    /// Keeps the state physical and the covariance symmetric and finite
    /// whatever the input did.
    fn sanitise(&mut self) {
        let finite = self.x.iter().all(|v| v.is_finite()) && self.p.iter().all(|v| v.is_finite());
        if !finite {
            // Fall back to the last published SOC with a wide spread.
            let soc = self.estimate.soc.0 / 100.0;
            self.x = Vec5::from_column_slice(&[soc, 0.0, 0.0, 0.0, 1.0]);
            self.p = Mat5::from_diagonal(&Vec5::from_column_slice(&[
                0.01,
                1e-4,
                1e-4,
                self.cfg.current_bias_std_a.powi(2),
                self.cfg.resistance_scale_std.powi(2),
            ]));
            return;
        }
        self.x[SOC] = self.x[SOC].clamp(0.0, 1.0);
        self.x[BIAS] = self.x[BIAS].clamp(-5.0, 5.0);
        self.x[R_SCALE] = self.x[R_SCALE].clamp(0.3, 3.0);
        self.x[V_SHORT] = self.x[V_SHORT].clamp(-5.0, 5.0);
        self.x[V_LONG] = self.x[V_LONG].clamp(-5.0, 5.0);
        self.p = 0.5 * (self.p + self.p.transpose());
        for k in 0..5 {
            self.p[(k, k)] = self.p[(k, k)].max(1e-12);
        }
        self.p[(SOC, SOC)] = self.p[(SOC, SOC)].min(1.0);
    }

    fn publish(&mut self, sample: &Sample, faults: Faults) {
        let soc_pct = (self.x[SOC] * 100.0).clamp(0.0, 100.0);
        let soc_std_pct = (self.p[(SOC, SOC)].sqrt() * 100.0).min(100.0);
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
        let el = self.model.elements(self.x[SOC]);
        let time_remaining_s =
            (self.avg_current > 0.1).then(|| self.x[SOC] * self.qc / self.avg_current);
        self.estimate = Estimate {
            t: sample.t,
            status,
            soc: Percent(soc_pct),
            soc_std: Percent(soc_std_pct),
            consumed_mah: self.consumed_c / 3.6,
            energy_wh: self.energy_j / 3600.0,
            ocv: Volts(self.ocv.eval(soc_pct)),
            r_internal_ohm: el.r_total() * self.x[R_SCALE],
            current_bias: Amps(self.x[BIAS]),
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
