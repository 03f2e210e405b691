//! Pack profiles: everything socpilot knows about one kind of pack —
//! capacity, cells, the OCV→SOC and kb(SOC) tables, charge-state thresholds
//! and the equivalent-circuit parameters. Built-ins ship as TOML in
//! config/batteries/ and are compiled in.

use serde::{Deserialize, Serialize};

use crate::battery::table::{Monotonicity, Table};
use crate::battery::temperature::{TemperatureModel, TemperatureSpec};
use crate::battery::thrust_curve::{CubicBSpline, ThrustCurveSpec};
use crate::validate::{FieldError, check_below, check_interval, check_positive, check_range};

/// The profiles compiled into the binary, by name.
pub const BUILTIN: &[(&str, &str)] = &[
    (
        "maxamps-11000-4s",
        include_str!("../../config/batteries/maxamps-11000-4s.toml"),
    ),
    (
        "zippy-5000-4s",
        include_str!("../../config/batteries/zippy-5000-4s.toml"),
    ),
];

/// Why a profile could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ProfileError {
    /// Not TOML, or a key of the wrong type or unknown.
    #[error("{key}: {message}")]
    Parse { key: String, message: String },
    /// Parsed, but a value makes no sense.
    #[error(transparent)]
    Invalid(#[from] FieldError),
    /// No built-in profile has that name.
    #[error("no built-in pack profile named {name:?} (built-ins: {known})")]
    UnknownBuiltin { name: String, known: String },
}

/// Charge-state boundaries on SOC, strictly descending.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Thresholds {
    /// Below this SOC the pack is LOW.
    pub low_pct: f64,
    /// Below this SOC the pack is CRITICAL.
    pub critical_pct: f64,
    /// Below this SOC the pack is EMERGENCY: land now.
    pub emergency_pct: f64,
}

impl Thresholds {
    pub fn validate(&self) -> Result<(), FieldError> {
        check_range("low_pct", self.low_pct, 0.0, 100.0)?;
        check_range("critical_pct", self.critical_pct, 0.0, 100.0)?;
        check_range("emergency_pct", self.emergency_pct, 0.0, 100.0)?;
        check_below("critical_pct", self.critical_pct, "low_pct", self.low_pct)?;
        check_below(
            "emergency_pct",
            self.emergency_pct,
            "critical_pct",
            self.critical_pct,
        )
    }
}

/// One line of the paper's Table 2: kb = alpha·SOC + k for SOC in
/// [soc_from, soc_to] percent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KbSegment {
    pub soc_from: f64,
    pub soc_to: f64,
    pub alpha: f64,
    pub k: f64,
}

impl KbSegment {
    fn at(&self, soc: f64) -> f64 {
        self.alpha * soc + self.k
    }
}

/// kb(SOC) as given: the paper's segments, or knots directly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KbSpec {
    /// Where the numbers come from.
    #[serde(default)]
    pub source: Option<String>,
    /// Table 2 form. Segments may leave the paper's one-percent gaps
    /// (10–11, 50–51, 90–91).
    #[serde(default)]
    pub segments: Option<Vec<KbSegment>>,
    /// Knots `[soc_pct, kb]`, as an alternative to `segments`.
    #[serde(default)]
    pub points: Option<Vec<[f64; 2]>>,
}

/// Turns Table 2 segments into one continuous table: a knot at 0 %, at each
/// seam and at 100 %. At a seam between segments A and B (at A's upper end)
/// both lines are evaluated there and averaged, which removes the paper's
/// gaps and 0.001–0.005 jumps without moving kb by more than half a jump.
pub fn kb_points_from_segments(segments: &[KbSegment]) -> Result<Vec<[f64; 2]>, FieldError> {
    if segments.is_empty() {
        return Err(FieldError::new("segments", "needs at least one segment"));
    }
    for (i, s) in segments.iter().enumerate() {
        let key = format!("segments[{i}]");
        for (name, v) in [
            ("soc_from", s.soc_from),
            ("soc_to", s.soc_to),
            ("alpha", s.alpha),
            ("k", s.k),
        ] {
            if !v.is_finite() {
                return Err(FieldError::new(
                    format!("{key}.{name}"),
                    "must be a finite number",
                ));
            }
        }
        if s.soc_to <= s.soc_from {
            return Err(FieldError::new(
                format!("{key}.soc_to"),
                format!("must exceed soc_from ({} <= {})", s.soc_to, s.soc_from),
            ));
        }
        if i > 0 {
            let gap = s.soc_from - segments[i - 1].soc_to;
            if !(0.0..=1.0).contains(&gap) {
                return Err(FieldError::new(
                    format!("{key}.soc_from"),
                    format!(
                        "must start where the previous segment ends (at most 1 % later): \
                         previous ends at {}, this starts at {}",
                        segments[i - 1].soc_to,
                        s.soc_from
                    ),
                ));
            }
        }
    }
    let first = segments[0];
    let last = segments[segments.len() - 1];
    let mut points = vec![[first.soc_from, first.at(first.soc_from)]];
    for pair in segments.windows(2) {
        let seam = pair[0].soc_to;
        points.push([seam, 0.5 * (pair[0].at(seam) + pair[1].at(seam))]);
    }
    points.push([last.soc_to, last.at(last.soc_to)]);
    Ok(points)
}

/// Chen–Rincón-Mora cell parameters (the paper's eqs. 1–6) and how the
/// cell is scaled to this pack.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// Where the parameters come from.
    #[serde(default)]
    pub source: Option<String>,
    /// Capacity of the cell the k-parameters were fitted on.
    pub cell_capacity_mah: f64,
    /// Multiplies every resistance (and divides every capacitance, keeping
    /// the RC time constants): adapts the fitted cell to a lower-resistance
    /// pack chemistry.
    #[serde(default = "one")]
    pub resistance_scale: f64,
    /// Added to the cell OCV of eq. 6.
    #[serde(default)]
    pub ocv_raise_v: f64,
    /// Identified resistances and time constants of the fitted cell against
    /// SOC (`socpilot calibrate model`). Where given, they replace eqs. 1–5:
    /// a real cell's dynamics are not the published cell's curves scaled.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rc_table: Option<RcTableSpec>,
    /// How far this pack's RC pairs may be from the model's in proportion
    /// to its series resistance (one standard deviation of the ratio), when
    /// the circuit is not fitted to this pack: a pack may relax faster or
    /// slower than the published cell. Absent: the estimator's
    /// `rc_ratio_std`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rc_uncertainty: Option<f64>,
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
    pub k4: f64,
    pub k5: f64,
    pub k6: f64,
    pub k7: f64,
    pub k8: f64,
    pub k9: f64,
    pub k10: f64,
    pub k11: f64,
    pub k12: f64,
    pub k13: f64,
    pub k14: f64,
    pub k15: f64,
    pub k16: f64,
    pub k17: f64,
    pub k18: f64,
    pub k19: f64,
    pub k20: f64,
    pub k21: f64,
}

fn one() -> f64 {
    1.0
}

/// Per-cell circuit parameters at SOC knots, interpolated linearly and
/// clamped at the ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RcTableSpec {
    /// Where the numbers come from.
    #[serde(default)]
    pub source: Option<String>,
    /// `[soc_pct, rs_ohm, rts_ohm, tau_short_s, rtl_ohm, tau_long_s]` per
    /// cell of `cell_capacity_mah`, SOC strictly increasing.
    pub points: Vec<[f64; 6]>,
}

impl RcTableSpec {
    fn validate(&self) -> Result<(), FieldError> {
        if self.points.len() < 2 {
            return Err(FieldError::new(
                "rc_table.points",
                format!("needs at least 2 knots, got {}", self.points.len()),
            ));
        }
        for (i, p) in self.points.iter().enumerate() {
            let key = format!("rc_table.points[{i}]");
            check_range(&key, p[0], 0.0, 100.0)?;
            if i > 0 && p[0] <= self.points[i - 1][0] {
                return Err(FieldError::new(key, "SOC must strictly increase"));
            }
            for (j, v) in p.iter().enumerate().skip(1) {
                if !(v.is_finite() && *v > 0.0) {
                    return Err(FieldError::new(
                        format!("{key}[{j}]"),
                        format!("resistances and time constants must be positive, got {v}"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// `[rs, rts, tau_short, rtl, tau_long]` at `soc_pct`.
    pub fn at(&self, soc_pct: f64) -> [f64; 5] {
        let pts = &self.points;
        let pick = |p: &[f64; 6]| [p[1], p[2], p[3], p[4], p[5]];
        let n = pts.len();
        if soc_pct.is_nan() || soc_pct <= pts[0][0] {
            return pick(&pts[0]);
        }
        if soc_pct >= pts[n - 1][0] {
            return pick(&pts[n - 1]);
        }
        let i = pts.partition_point(|p| p[0] <= soc_pct).saturating_sub(1);
        let (a, b) = (&pts[i], &pts[i + 1]);
        let w = (soc_pct - a[0]) / (b[0] - a[0]);
        let mut out = [0.0; 5];
        for (k, o) in out.iter_mut().enumerate() {
            *o = a[k + 1] + w * (b[k + 1] - a[k + 1]);
        }
        out
    }
}

impl ModelSpec {
    /// The k-parameters in paper order (k1 first).
    pub fn k(&self) -> [f64; 21] {
        [
            self.k1, self.k2, self.k3, self.k4, self.k5, self.k6, self.k7, self.k8, self.k9,
            self.k10, self.k11, self.k12, self.k13, self.k14, self.k15, self.k16, self.k17,
            self.k18, self.k19, self.k20, self.k21,
        ]
    }

    fn validate(&self) -> Result<(), FieldError> {
        check_positive("cell_capacity_mah", self.cell_capacity_mah)?;
        check_positive("resistance_scale", self.resistance_scale)?;
        check_range("ocv_raise_v", self.ocv_raise_v, -1.0, 1.0)?;
        if let Some(u) = self.rc_uncertainty {
            check_range("rc_uncertainty", u, 0.0, 3.0)?;
        }
        if let Some(t) = &self.rc_table {
            t.validate()?;
        }
        for (i, k) in self.k().iter().enumerate() {
            // The paper: all ki > 0.
            check_positive(&format!("k{}", i + 1), *k)?;
        }
        Ok(())
    }
}

/// A profile exactly as written in TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProfileSpec {
    pub name: String,
    #[serde(default)]
    pub description: Option<String>,
    pub cells_series: u32,
    #[serde(default = "one_u32")]
    pub packs_parallel: u32,
    /// Rated capacity of one pack.
    pub capacity_mah: f64,
    pub cell_v_min: f64,
    pub cell_v_max: f64,
    pub max_current_a: f64,
    pub thresholds: Thresholds,
    pub ocv: OcvSpec,
    pub kb: KbSpec,
    pub model: ModelSpec,
    /// Thrust against SOC at a constant throttle (Table 1 form), where
    /// measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thrust_curve: Option<ThrustCurveSpec>,
    /// The simulator's actuator on this pack.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actuator: Option<ActuatorSpec>,
    /// Capacity, resistance, time constants and OCV against temperature;
    /// absent: the pack is taken to be at the temperature it was measured
    /// at, whatever the sensor says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub temperature: Option<TemperatureSpec>,
}

/// How the simulated actuator (the paper's motor, ESC and propeller) turns
/// throttle and pack voltage into thrust and current on this pack. Static
/// thrust is the bench map's thrust at the throttle's PWM, scaled by
/// (V / reference_v)^thrust_exponent (thrust ∝ RPM², RPM ∝ duty·V for an
/// exponent of 2); the current is thrust / (efficiency · V), the paper's
/// observation that thrust ∝ electrical power.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorSpec {
    #[serde(default)]
    pub source: Option<String>,
    pub thrust_exponent: f64,
    /// Pack voltage at which the bench PWM map holds.
    pub reference_v: f64,
    /// Grams of thrust per watt drawn.
    pub efficiency_g_per_w: f64,
}

impl ActuatorSpec {
    /// For a profile that does not say: the square law, with the MaxAmps
    /// calibration's reference voltage per cell.
    pub fn default_for(cells: u32) -> Self {
        Self {
            source: None,
            thrust_exponent: 2.0,
            reference_v: 4.0125 * f64::from(cells),
            efficiency_g_per_w: 5.2,
        }
    }

    fn validate(&self) -> Result<(), FieldError> {
        check_range("thrust_exponent", self.thrust_exponent, 0.5, 4.0)?;
        check_positive("reference_v", self.reference_v)?;
        check_range("efficiency_g_per_w", self.efficiency_g_per_w, 0.5, 30.0)
    }
}

fn one_u32() -> u32 {
    1
}

/// The OCV table as written: `[soc_pct, pack_volts]` knots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OcvSpec {
    pub points: Vec<[f64; 2]>,
    /// Half the gap between the charge and the discharge branch of the
    /// OCV, `[soc_pct, pack_volts]`, when `points` is their mean (a C/20
    /// pseudo-OCV): a cell that has been discharging rests this far below
    /// `points`, one that has been charging this far above. Absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hysteresis: Option<Vec<[f64; 2]>>,
    /// Charge throughput, percent of capacity, over which the hysteresis
    /// moves 63 % of the way from one branch to the other.
    #[serde(default = "default_hysteresis_switch_pct")]
    pub hysteresis_switch_pct: f64,
    /// How far a pack of this profile may rest from `points`, volts per
    /// cell (one standard deviation), when the table is not a measurement
    /// of this pack (a chemistry's typical curve): the estimator adds it in
    /// quadrature to its own OCV-offset spread, and lets the offset change
    /// by as much again over every 10 % of SOC, since another cell's curve
    /// differs in shape, not only by a constant. Absent: the table is this
    /// pack's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty_v_per_cell: Option<f64>,
}

fn default_hysteresis_switch_pct() -> f64 {
    2.0
}

impl OcvSpec {
    /// A table without hysteresis (one branch, or rested OCV).
    pub fn new(points: Vec<[f64; 2]>) -> Self {
        Self {
            points,
            hysteresis: None,
            hysteresis_switch_pct: default_hysteresis_switch_pct(),
            uncertainty_v_per_cell: None,
        }
    }
}

/// A validated profile, with its tables built.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    pub spec: ProfileSpec,
    /// SOC (%) → rested pack voltage (V).
    pub ocv: Table,
    /// SOC (%) → half the charge/discharge OCV gap (V), where known.
    pub hysteresis: Option<Table>,
    /// SOC (%) → kb, continuous.
    pub kb: Table,
    /// SOC (%) → thrust (g) at `spec.thrust_curve.throttle`, when known.
    pub thrust_curve: Option<CubicBSpline>,
    /// The `[temperature]` table, when the profile has one.
    pub temperature: Option<TemperatureModel>,
}

impl Profile {
    /// Parses and validates a profile from TOML text.
    pub fn from_toml(text: &str) -> Result<Self, ProfileError> {
        let spec: ProfileSpec = crate::validate::parse_toml(text)
            .map_err(|(key, message)| ProfileError::Parse { key, message })?;
        Self::from_spec(spec)
    }

    /// Validates a parsed profile and builds its tables.
    pub fn from_spec(spec: ProfileSpec) -> Result<Self, ProfileError> {
        if spec.name.trim().is_empty() {
            return Err(FieldError::new("name", "must not be empty").into());
        }
        if spec.cells_series == 0 || spec.cells_series > 24 {
            return Err(FieldError::new(
                "cells_series",
                format!("must be 1 to 24, got {}", spec.cells_series),
            )
            .into());
        }
        if spec.packs_parallel == 0 || spec.packs_parallel > 16 {
            return Err(FieldError::new(
                "packs_parallel",
                format!("must be 1 to 16, got {}", spec.packs_parallel),
            )
            .into());
        }
        check_positive("capacity_mah", spec.capacity_mah)?;
        check_interval(
            ("cell_v_min", spec.cell_v_min),
            ("cell_v_max", spec.cell_v_max),
            2.0,
            4.5,
        )?;
        check_positive("max_current_a", spec.max_current_a)?;
        spec.thresholds
            .validate()
            .map_err(|e| e.within("thresholds"))?;
        spec.model.validate().map_err(|e| e.within("model"))?;

        let ocv = Table::new(&spec.ocv.points, Monotonicity::Increasing)
            .map_err(|e| FieldError::new("ocv.points", e.to_string()))?;
        check_soc_span("ocv.points", &ocv)?;
        check_range(
            "ocv.hysteresis_switch_pct",
            spec.ocv.hysteresis_switch_pct,
            0.01,
            100.0,
        )?;
        if let Some(u) = spec.ocv.uncertainty_v_per_cell {
            check_range("ocv.uncertainty_v_per_cell", u, 0.0, 0.2)?;
        }
        let hysteresis = match &spec.ocv.hysteresis {
            Some(points) => {
                let t = Table::from_any(points)
                    .map_err(|e| FieldError::new("ocv.hysteresis", e.to_string()))?;
                check_soc_span("ocv.hysteresis", &t)?;
                if let Some((soc, v)) = t.points().find(|&(_, v)| !(0.0..=0.5).contains(&v)) {
                    return Err(FieldError::new(
                        "ocv.hysteresis",
                        format!("{v} V at {soc} % is outside 0 to 0.5 V"),
                    )
                    .into());
                }
                Some(t)
            }
            None => None,
        };
        check_ocv_ends(&spec, &ocv)?;

        let kb_points = match (&spec.kb.segments, &spec.kb.points) {
            (Some(segments), None) => {
                kb_points_from_segments(segments).map_err(|e| e.within("kb"))?
            }
            (None, Some(points)) => points.clone(),
            _ => {
                return Err(FieldError::new(
                    "kb",
                    "give exactly one of `segments` (Table 2 form) or `points`",
                )
                .into());
            }
        };
        let kb = Table::new(&kb_points, Monotonicity::Decreasing)
            .map_err(|e| FieldError::new("kb", e.to_string()))?;
        check_soc_span("kb", &kb)?;
        let thrust_curve = match &spec.thrust_curve {
            Some(c) => Some(c.validate().map_err(|e| e.within("thrust_curve"))?),
            None => None,
        };
        if let Some(a) = &spec.actuator {
            a.validate().map_err(|e| e.within("actuator"))?;
        }
        if let Some((soc, v)) = kb.points().find(|&(_, v)| !(0.5..=3.0).contains(&v)) {
            return Err(FieldError::new(
                "kb",
                format!("kb = {v:.4} at {soc} % is outside the plausible 0.5 to 3.0"),
            )
            .into());
        }
        let temperature = match &spec.temperature {
            Some(t) => Some(t.validate().map_err(|e| e.within("temperature"))?),
            None => None,
        };
        Ok(Self {
            spec,
            ocv,
            hysteresis,
            kb,
            thrust_curve,
            temperature,
        })
    }

    /// A built-in profile by name.
    pub fn builtin(name: &str) -> Result<Self, ProfileError> {
        let text = BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, text)| *text)
            .ok_or_else(|| ProfileError::UnknownBuiltin {
                name: name.to_string(),
                known: BUILTIN
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
        Self::from_toml(text)
    }

    /// Every built-in profile.
    pub fn builtins() -> Vec<Self> {
        BUILTIN
            .iter()
            .map(|(name, _)| Self::builtin(name).expect("built-in profiles are valid"))
            .collect()
    }

    pub fn name(&self) -> &str {
        &self.spec.name
    }

    /// Total capacity of the parallel packs, in ampere-hours.
    pub fn capacity_ah(&self) -> f64 {
        self.spec.capacity_mah / 1000.0 * f64::from(self.spec.packs_parallel)
    }

    /// Qc of eq. 17: the charge at 100 % SOC, in coulombs.
    pub fn charge_capacity_c(&self) -> f64 {
        3600.0 * self.capacity_ah()
    }

    /// kb at `soc_pct`, continuous and clamped to the table's range.
    pub fn kb_at(&self, soc_pct: f64) -> f64 {
        self.kb.eval(soc_pct)
    }

    pub fn cells(&self) -> u32 {
        self.spec.cells_series
    }

    /// The simulated actuator on this pack.
    pub fn actuator(&self) -> ActuatorSpec {
        self.spec
            .actuator
            .clone()
            .unwrap_or_else(|| ActuatorSpec::default_for(self.cells()))
    }
}

/// How far below `cell_v_max` a table's 100 % point may sit (a cell
/// rated 4.20 V rests at 4.15 V after a gentle charge, a storage-charged
/// table's top is lower still) and how far above it (meter error).
const FULL_CELL_BELOW_MAX_V: f64 = 0.35;
const FULL_CELL_ABOVE_MAX_V: f64 = 0.05;
/// No lithium cell rests below this at 0 % SOC.
const EMPTY_CELL_MIN_V: f64 = 2.0;

/// The OCV table's ends against the profile's cells: pack volts per cell at
/// 100 % near `cell_v_max`, at 0 % at least 2 V and below the top. A table
/// of another cell count (a 4S table in a 6S profile) fails here rather
/// than read every SOC wrong.
fn check_ocv_ends(spec: &ProfileSpec, ocv: &Table) -> Result<(), FieldError> {
    let cells = f64::from(spec.cells_series);
    let (full, empty) = (ocv.eval(100.0), ocv.eval(0.0));
    let (full_cell, empty_cell) = (full / cells, empty / cells);
    let (lo, hi) = (
        spec.cell_v_max - FULL_CELL_BELOW_MAX_V,
        spec.cell_v_max + FULL_CELL_ABOVE_MAX_V,
    );
    // The cell count the table's top would fit, to say what it looks like.
    let hint = || {
        let n = (full / spec.cell_v_max).round();
        if n >= 1.0 && n != cells && (full / n - spec.cell_v_max).abs() <= FULL_CELL_ABOVE_MAX_V {
            format!(" (it looks like a {n}S table)")
        } else {
            String::new()
        }
    };
    if !(lo..=hi).contains(&full_cell) {
        return Err(FieldError::new(
            "ocv.points",
            format!(
                "the 100 % point is {full} V, {full_cell:.3} V per cell for cells_series = {}: \
                 a full cell must rest at {lo:.2} to {hi:.2} V (cell_v_max {} V){}; \
                 give the table for this pack's cell count",
                spec.cells_series,
                spec.cell_v_max,
                hint()
            ),
        ));
    }
    if empty_cell < EMPTY_CELL_MIN_V || empty >= full {
        return Err(FieldError::new(
            "ocv.points",
            format!(
                "the 0 % point is {empty} V, {empty_cell:.3} V per cell for cells_series = {}: \
                 an empty cell must rest at {EMPTY_CELL_MIN_V} V or more and below the \
                 100 % point ({full_cell:.3} V per cell)",
                spec.cells_series
            ),
        ));
    }
    Ok(())
}

fn check_soc_span(key: &str, table: &Table) -> Result<(), FieldError> {
    let (lo, hi) = table.x_range();
    if lo != 0.0 || hi != 100.0 {
        return Err(FieldError::new(
            key,
            format!("must span SOC 0 to 100 %, spans {lo} to {hi}"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_load() {
        let all = Profile::builtins();
        assert_eq!(all.len(), 2);
        let z = Profile::builtin("zippy-5000-4s").unwrap();
        assert_eq!(z.charge_capacity_c(), 18_000.0);
        let m = Profile::builtin("maxamps-11000-4s").unwrap();
        assert_eq!(m.charge_capacity_c(), 39_600.0);
    }

    #[test]
    fn kb_seams_are_averaged_table_2_lines() {
        let m = Profile::builtin("maxamps-11000-4s").unwrap();
        // 100 %: segment 4, -0.0069*100 + 1.69.
        assert!((m.kb_at(100.0) - 1.0).abs() < 1e-12);
        // 50 %: segment 2 gives 1.188, segment 3 gives 1.1867.
        assert!((m.kb_at(50.0) - 1.18735).abs() < 1e-12);
        // 10 %: segment 1 gives 1.2477, segment 2 gives 1.248.
        assert!((m.kb_at(10.0) - 1.24785).abs() < 1e-12);
        assert!((m.kb_at(0.0) - 1.5737).abs() < 1e-12);
        let z = Profile::builtin("zippy-5000-4s").unwrap();
        assert!((z.kb_at(90.0) - 1.073).abs() < 1e-12);
        assert!((z.kb_at(0.0) - 2.138).abs() < 1e-12);
    }

    /// No step between neighbouring SOC values exceeds the local slope of
    /// the paper's lines (plus the slope change the seam averaging implies),
    /// where the raw Table 2 functions do jump at the seams.
    #[test]
    fn kb_is_bump_free() {
        for profile in Profile::builtins() {
            let segments = profile.spec.kb.segments.clone().unwrap();
            let h = 0.01;
            let mut soc = 0.0;
            while soc + h <= 100.0 + 1e-9 {
                let step = (profile.kb_at(soc + h) - profile.kb_at(soc)).abs();
                let local = segments
                    .iter()
                    .filter(|s| soc + h >= s.soc_from - 1.0 && soc <= s.soc_to + 1.0)
                    .map(|s| s.alpha.abs())
                    .fold(0.0, f64::max);
                assert!(
                    step <= local * h * 1.02 + 1e-12,
                    "{}: step {step} at {soc} % exceeds local slope {local}",
                    profile.name()
                );
                soc += h;
            }
            // The raw paper functions jump where segments meet (seam at 50 %).
            let raw_below = segments[1].alpha * 50.0 + segments[1].k;
            let raw_above = segments[2].alpha * 51.0 + segments[2].k;
            let raw_step_50 = (raw_below - raw_above).abs();
            let ours = (profile.kb_at(50.0) - profile.kb_at(51.0)).abs();
            assert!(ours <= segments[2].alpha.abs() * 1.02);
            assert!(raw_step_50 > 0.0);
        }
    }

    #[test]
    fn rejects_broken_profiles() {
        let good = BUILTIN[1].1;
        let cases: &[(&str, &str, &str)] = &[
            (
                "capacity_mah = 5000.0",
                "capacity_mah = -5000.0",
                "capacity_mah",
            ),
            ("cells_series = 4", "cells_series = 0", "cells_series"),
            (
                "low_pct = 30.0",
                "low_pct = 12.0",
                "thresholds.critical_pct",
            ),
            ("[2, 13.0976]", "[2, 12.0]", "ocv.points"),
            ("alpha = -0.0037", "alpha = 0.5", "kb"),
            (
                "soc_from = 51.0",
                "soc_from = 55.0",
                "kb.segments[2].soc_from",
            ),
            ("k7 = 0.1562", "k7 = -0.1562", "model.k7"),
            ("cell_v_min = 3.0", "cell_v_min = 4.3", "cell_v_min"),
        ];
        for (from, to, key) in cases {
            assert!(good.contains(from), "fixture drifted: {from}");
            let text = good.replacen(from, to, 1);
            match Profile::from_toml(&text) {
                Err(ProfileError::Invalid(e)) => assert_eq!(&e.key, key, "{e}"),
                other => panic!("{to}: expected an invalid {key}, got {other:?}"),
            }
        }
        let unknown = format!("{good}\nbogus = 1\n");
        match Profile::from_toml(&unknown) {
            Err(ProfileError::Parse { message, .. }) => assert!(message.contains("bogus")),
            other => panic!("expected a parse error, got {other:?}"),
        }
        assert!(matches!(
            Profile::builtin("nope"),
            Err(ProfileError::UnknownBuiltin { .. })
        ));
    }

    /// The zippy profile with `cells` in series and its OCV table scaled
    /// from 4S to `table_cells`.
    fn with_table(cells: u32, table_cells: u32) -> Result<Profile, ProfileError> {
        let mut spec = Profile::builtin("zippy-5000-4s").unwrap().spec;
        spec.cells_series = cells;
        let k = f64::from(table_cells) / 4.0;
        for p in &mut spec.ocv.points {
            p[1] *= k;
        }
        Profile::from_spec(spec)
    }

    #[test]
    fn an_ocv_table_of_another_cell_count_is_refused() {
        for (cells, table, per_cell) in [(6, 4, "2.800"), (4, 6, "6.300"), (4, 3, "3.150")] {
            match with_table(cells, table) {
                Err(ProfileError::Invalid(e)) => {
                    assert_eq!(e.key, "ocv.points", "{e}");
                    assert!(e.message.contains(per_cell), "{e}");
                    assert!(
                        e.message.contains(&format!("cells_series = {cells}")),
                        "{e}"
                    );
                    assert!(e.message.contains(&format!("a {table}S table")), "{e}");
                }
                other => panic!("{cells}S with a {table}S table: {other:?}"),
            }
        }
        // Scaled to its own cell count, a 6S or 3S table is fine.
        for cells in [3, 6, 12] {
            let p = with_table(cells, cells).unwrap();
            assert_eq!(p.cells(), cells);
        }
    }

    #[test]
    fn the_ocv_ends_have_their_per_cell_window() {
        let spec = || Profile::builtin("zippy-5000-4s").unwrap().spec;
        let set = |soc_idx: usize, v: f64| {
            let mut s = spec();
            s.ocv.points[soc_idx][1] = v;
            Profile::from_spec(s)
        };
        let last = spec().ocv.points.len() - 1;
        // 100 %: 3.85 to 4.25 V per cell for a 4.20 V cell (4S: 15.4 to 17.0 V).
        assert!(set(last, 17.0).is_ok());
        match set(last, 17.1) {
            Err(ProfileError::Invalid(e)) => {
                assert_eq!(e.key, "ocv.points");
                assert!(
                    e.message.contains("100 % point") && e.message.contains("4.275"),
                    "{e}"
                );
            }
            other => panic!("{other:?}"),
        }
        // 0 %: at least 2.0 V per cell (4S: 8 V).
        assert!(set(0, 8.0).is_ok());
        match set(0, 7.9) {
            Err(ProfileError::Invalid(e)) => {
                assert_eq!(e.key, "ocv.points");
                assert!(
                    e.message.contains("0 % point") && e.message.contains("1.975"),
                    "{e}"
                );
            }
            other => panic!("{other:?}"),
        }
        // A top too low, with a table shaped to fit below it.
        let mut s = spec();
        for p in &mut s.ocv.points {
            p[1] *= 15.2 / 16.8;
        }
        match Profile::from_spec(s) {
            Err(ProfileError::Invalid(e)) => {
                assert!(
                    e.message.contains("100 % point") && e.message.contains("3.800"),
                    "{e}"
                )
            }
            other => panic!("{other:?}"),
        }
    }
}
