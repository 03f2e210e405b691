//! The accuracy benchmark on measured data: a real cell's drive cycle,
//! recorded by a lab cycler whose own Ah counter is the SOC reference,
//! replayed through socpilot's estimator and the baselines with the true
//! current and with a biased current sensor. Pure: the caller reads the
//! files and builds the profile (`crate::calibrate::cell`).

use serde::Serialize;

use crate::battery::estimator::{Estimator, EstimatorConfig};
use crate::battery::profile::Profile;
use crate::bench::accuracy::{Accumulator as Acc, ErrorStats};
use crate::bench::baselines::{CoulombCounter, Px4Blend};
use crate::sample::Sample;
use crate::units::{Amps, Celsius, Seconds, Volts};

/// A recorded cycle: time, terminal voltage, current (positive
/// discharging) and the reference SOC, one entry per sample.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Recording {
    pub name: String,
    pub time_s: Vec<f64>,
    pub voltage_v: Vec<f64>,
    pub current_a: Vec<f64>,
    pub soc_ref_pct: Vec<f64>,
    /// The cell's temperature per sample, °C (empty when not recorded).
    pub temperature_c: Vec<f64>,
}

impl Recording {
    /// The samples with `t_s` in `[from, to)`, time kept as recorded.
    pub fn window(&self, from: f64, to: f64) -> Self {
        let keep: Vec<usize> = (0..self.time_s.len())
            .filter(|&k| self.time_s[k] >= from && self.time_s[k] < to)
            .collect();
        let pick = |v: &[f64]| keep.iter().map(|&k| v[k]).collect();
        Self {
            name: self.name.clone(),
            time_s: pick(&self.time_s),
            voltage_v: pick(&self.voltage_v),
            current_a: pick(&self.current_a),
            soc_ref_pct: pick(&self.soc_ref_pct),
            temperature_c: if self.temperature_c.is_empty() {
                Vec::new()
            } else {
                pick(&self.temperature_c)
            },
        }
    }

    pub fn duration_s(&self) -> f64 {
        match (self.time_s.first(), self.time_s.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        }
    }
}

/// A current-sensor error added to the recorded current: measured =
/// (1 + gain)·true + offset.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SensorBias {
    pub gain: f64,
    pub offset_a: f64,
}

impl SensorBias {
    /// How the tables name it: "true" for none, else the gain and offset.
    pub fn label(&self) -> String {
        if *self == Self::NONE {
            "true".to_string()
        } else {
            format!(
                "{:+.0} % {:+.0} mA",
                self.gain * 100.0,
                self.offset_a * 1000.0
            )
        }
    }

    pub const NONE: Self = Self {
        gain: 0.0,
        offset_a: 0.0,
    };
    /// The issue's biased sensor: +5 % gain, +50 mA offset.
    pub const ISSUE: Self = Self {
        gain: 0.05,
        offset_a: 0.05,
    };

    fn apply(&self, amps: f64) -> f64 {
        (1.0 + self.gain) * amps + self.offset_a
    }
}

/// Scores of one replay, percentage points against the reference.
#[derive(Debug, Clone, Serialize)]
pub struct RealCase {
    pub recording: String,
    pub sensor: SensorBias,
    pub duration_s: f64,
    pub coulomb_from_full: ErrorStats,
    pub px4_blend: ErrorStats,
    pub socpilot: ErrorStats,
    /// Reference minus socpilot at the end.
    pub socpilot_final_error_pp: f64,
    /// Error statistics of socpilot over the second half of the recording
    /// alone (the part a fit on the first half never saw).
    pub socpilot_second_half: ErrorStats,
    /// Share of the samples whose error is within twice the reported
    /// `soc_std`.
    pub within_2sigma: f64,
    /// Whether socpilot was given the recorded temperature.
    pub temperature_input: bool,
}

/// Replays `rec` through socpilot and the baselines, the current read
/// through `bias`. Every estimator starts as it would on a vehicle: the
/// coulomb counter assumes a full pack, the others read the first voltage.
pub fn replay(
    profile: &Profile,
    cfg: &EstimatorConfig,
    rec: &Recording,
    bias: SensorBias,
) -> RealCase {
    replay_with(profile, cfg, rec, bias, true)
}

/// As [`replay`]; `temperature` says whether socpilot is given the
/// recorded temperature (the baselines never use it).
pub fn replay_with(
    profile: &Profile,
    cfg: &EstimatorConfig,
    rec: &Recording,
    bias: SensorBias,
    temperature: bool,
) -> RealCase {
    let temperature = temperature && rec.temperature_c.len() == rec.time_s.len();
    let mut ours = Estimator::new(profile, cfg);
    let mut cc = CoulombCounter::new(profile, 100.0);
    let mut px4 = Px4Blend::new(profile);
    let (mut e_cc, mut e_px4, mut e_ours, mut e_half) = (
        Acc::default(),
        Acc::default(),
        Acc::default(),
        Acc::default(),
    );
    let t_half = rec.time_s.first().copied().unwrap_or(0.0) + 0.5 * rec.duration_s();
    let mut final_err = 0.0;
    let mut within = 0usize;
    for k in 0..rec.time_s.len() {
        let (t, v) = (rec.time_s[k], rec.voltage_v[k]);
        let i = bias.apply(rec.current_a[k]);
        let mut sample = Sample::new(Seconds(t), Volts(v), Amps(i));
        if temperature {
            sample.temperature = Some(Celsius(rec.temperature_c[k]));
        }
        let est = ours.update(&sample);
        let truth = rec.soc_ref_pct[k];
        let err = est.soc.0 - truth;
        if err.abs() <= 2.0 * est.soc_std.0 {
            within += 1;
        }
        e_ours.add(err);
        if t >= t_half {
            e_half.add(err);
        }
        final_err = -err;
        e_cc.add(cc.update(t, i) - truth);
        e_px4.add(px4.update(t, v, i) - truth);
    }
    RealCase {
        recording: rec.name.clone(),
        sensor: bias,
        duration_s: rec.duration_s(),
        coulomb_from_full: e_cc.stats(),
        px4_blend: e_px4.stats(),
        socpilot: e_ours.stats(),
        socpilot_final_error_pp: final_err,
        socpilot_second_half: e_half.stats(),
        within_2sigma: within as f64 / rec.time_s.len().max(1) as f64,
        temperature_input: temperature,
    }
}

/// The real-data target: with the biased sensor, RMS ≤ 1.0 pp and max ≤
/// 2.5 pp.
pub fn meets_target(r: &RealCase) -> bool {
    r.socpilot.rms_pp <= 1.0 && r.socpilot.max_pp <= 2.5
}

/// A plain-text table of the replays.
pub fn render_table(cases: &[RealCase]) -> String {
    let mut s = String::from(
        "SOC error on measured data, percentage points (max / RMS), the cycler's Ah counter as truth\n",
    );
    s.push_str(&format!(
        "{:<16} {:<16} {:>6} | {:>15} | {:>15} | {:>15} | {:>15} | target\n",
        "recording",
        "current sensor",
        "min",
        "CC from 100 %",
        "PX4-style blend",
        "socpilot EKF",
        "EKF 2nd half"
    ));
    for r in cases {
        let cell = |e: &ErrorStats| format!("{:>6.2} / {:<6.2}", e.max_pp, e.rms_pp);
        let sensor = r.sensor.label();
        s.push_str(&format!(
            "{:<16} {:<16} {:>6.1} | {} | {} | {} | {} | {}\n",
            r.recording,
            sensor,
            r.duration_s / 60.0,
            cell(&r.coulomb_from_full),
            cell(&r.px4_blend),
            cell(&r.socpilot),
            cell(&r.socpilot_second_half),
            if meets_target(r) { "met" } else { "MISSED" }
        ));
    }
    s
}
