//! `socpilot profiles new`: a profile for any pack from its chemistry,
//! cell count and capacity, without hand-scaling tables. The per-cell
//! curve of the chemistry ([`super::chemistry`]) times the cells in series
//! is the OCV table; the limits, the current rating, kb and the model
//! follow from the chemistry and the capacity. The file is written as
//! commented TOML (each curve's source beside it) and checked to load back
//! as exactly the profile built.

use crate::battery::chemistry::{Chemistry, Kb, PAPER_PACK};
use crate::battery::profile::{
    KbSpec, ModelSpec, OcvSpec, Profile, ProfileError, ProfileSpec, Thresholds,
};
use crate::validate::FieldError;

/// What `profiles new` is asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct NewPack {
    pub chemistry: Chemistry,
    /// Cells in series.
    pub cells: u32,
    /// Packs (strings of `cells`) in parallel.
    pub parallel: u32,
    /// Capacity of one pack, mAh.
    pub capacity_mah: f64,
    /// Continuous discharge rating, C (default: the chemistry's).
    pub c_rating: Option<f64>,
    pub name: Option<String>,
}

/// A generated profile and its file text.
#[derive(Debug, Clone, PartialEq)]
pub struct NewProfile {
    pub profile: Profile,
    pub text: String,
}

fn round(v: f64, digits: i32) -> f64 {
    let f = 10f64.powi(digits);
    (v * f).round() / f
}

/// The default name: `lipo-5000-4s`, `liion-3000-1s2p`.
pub fn default_name(p: &NewPack) -> String {
    let cap = if p.capacity_mah.fract() == 0.0 {
        format!("{}", p.capacity_mah as u64)
    } else {
        format!("{}", p.capacity_mah)
    };
    let par = if p.parallel > 1 {
        format!("{}p", p.parallel)
    } else {
        String::new()
    };
    format!("{}-{cap}-{}s{par}", p.chemistry.name(), p.cells)
}

/// How far a pack's RC pairs may be from the published cell's, in
/// proportion to its series resistance: unknown until fitted, so one
/// standard deviation is the whole ratio (a pack may relax twice as much,
/// or hardly at all, on the published cell's time scales).
pub const GENERIC_RC_UNCERTAINTY: f64 = 1.0;

/// The Chen–Rincón-Mora cell's E0 at 100 % before any raise (eq. 6), V.
fn chen_full_e0(m: &ModelSpec) -> f64 {
    -m.k16 * (-m.k17).exp() + m.k18 + m.k19 - m.k20 + m.k21
}

/// Builds and checks the profile of `p`.
pub fn new_profile(p: &NewPack) -> Result<NewProfile, ProfileError> {
    let chem = p.chemistry;
    if !(p.capacity_mah.is_finite() && p.capacity_mah > 0.0) {
        return Err(FieldError::new(
            "capacity_mah",
            format!("must be a positive number of mAh, got {}", p.capacity_mah),
        )
        .into());
    }
    let c_rating = p.c_rating.unwrap_or_else(|| chem.default_c_rating());
    if !(c_rating.is_finite() && c_rating > 0.0) {
        return Err(FieldError::new(
            "max_current_a",
            format!("the C rating must be a positive number, got {c_rating}"),
        )
        .into());
    }
    let cells = f64::from(p.cells);
    let cell_curve = chem.cell_ocv();
    let points: Vec<[f64; 2]> = cell_curve
        .iter()
        .map(|q| [q[0], round(q[1] * cells, 5)])
        .collect();
    let full_cell = cell_curve.last().map_or(chem.cell_v_max(), |q| q[1]);
    let paper = Profile::builtin(PAPER_PACK)?;
    let (resistance_scale, resistance_note) = chem.resistance_scale();
    let mut model = paper.spec.model.clone();
    model.resistance_scale = resistance_scale;
    model.ocv_raise_v = round(full_cell - chen_full_e0(&model), 4);
    model.rc_uncertainty = Some(GENERIC_RC_UNCERTAINTY);
    model.source = Some(format!(
        "Chen & Rincon-Mora 2006 cell fit (the built-in profiles' model), scaled to this pack's \
         capacity; OCV raised {} V so a full cell is {full_cell} V; resistances {resistance_note}",
        model.ocv_raise_v
    ));
    let (kb, kb_source) = match chem.kb() {
        Kb::Segments { segments, source } => (
            KbSpec {
                source: Some(source.clone()),
                segments: Some(segments),
                points: None,
            },
            source,
        ),
        Kb::Flat { source } => (
            KbSpec {
                source: Some(source.clone()),
                segments: None,
                points: Some(vec![[0.0, 1.0], [100.0, 1.0]]),
            },
            source,
        ),
    };
    let name = p.name.clone().unwrap_or_else(|| default_name(p));
    let spec = ProfileSpec {
        name,
        description: Some(format!(
            "{}S{}P {} mAh {} (socpilot profiles new)",
            p.cells,
            p.parallel,
            p.capacity_mah,
            chem.name()
        )),
        cells_series: p.cells,
        packs_parallel: p.parallel,
        capacity_mah: p.capacity_mah,
        cell_v_min: chem.cell_v_min(),
        cell_v_max: chem.cell_v_max(),
        max_current_a: round(c_rating * p.capacity_mah / 1000.0, 3),
        thresholds: Thresholds {
            low_pct: 30.0,
            critical_pct: 15.0,
            emergency_pct: 10.0,
        },
        ocv: OcvSpec {
            uncertainty_v_per_cell: Some(chem.ocv_uncertainty().0),
            ..OcvSpec::new(points)
        },
        kb,
        model,
        thrust_curve: None,
        actuator: None,
        temperature: None,
    };
    let profile = Profile::from_spec(spec)?;
    let text = render(&profile.spec, chem, c_rating, &kb_source);
    let back = Profile::from_toml(&text)?;
    if back.spec != profile.spec {
        return Err(FieldError::new(
            "name",
            "internal: the written profile does not read back unchanged",
        )
        .into());
    }
    Ok(NewProfile { profile, text })
}

/// A TOML string literal.
fn quoted(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

/// `text` as comment lines of at most about 90 characters.
fn comment(text: &str) -> String {
    let mut out = String::new();
    let mut line = String::from("#");
    for word in text.split_whitespace() {
        if line.len() + word.len() > 88 && line.len() > 1 {
            out.push_str(&line);
            out.push('\n');
            line = String::from("#");
        }
        line.push(' ');
        line.push_str(word);
    }
    out.push_str(&line);
    out.push('\n');
    out
}

fn render(spec: &ProfileSpec, chem: Chemistry, c_rating: f64, kb_source: &str) -> String {
    use std::fmt::Write as _;
    let mut t = String::new();
    t.push_str(&comment(&format!(
        "Pack profile written by socpilot profiles new --chemistry {} --cells {} --parallel {} \
         --capacity-mah {}. Every curve is the chemistry's per-cell curve times cells_series; \
         where each comes from is said beside it.",
        chem.name(),
        spec.cells_series,
        spec.packs_parallel,
        spec.capacity_mah
    )));
    let _ = writeln!(t, "name = {}", quoted(&spec.name));
    if let Some(d) = &spec.description {
        let _ = writeln!(t, "description = {}", quoted(d));
    }
    let _ = writeln!(t, "cells_series = {}", spec.cells_series);
    t.push_str(
        "# Packs (strings of cells_series cells) in parallel; capacity_mah is one pack's.\n",
    );
    let _ = writeln!(t, "packs_parallel = {}", spec.packs_parallel);
    let _ = writeln!(t, "capacity_mah = {:?}", spec.capacity_mah);
    t.push_str(&comment(&format!(
        "{} limits per cell: below cell_v_min the pack is deeply discharged, above cell_v_max \
         it is overcharged.",
        chem.name()
    )));
    let _ = writeln!(t, "cell_v_min = {:?}", spec.cell_v_min);
    let _ = writeln!(t, "cell_v_max = {:?}", spec.cell_v_max);
    t.push_str(&comment(&format!(
        "Continuous current one pack is rated for, {c_rating}C x {} Ah (--c-rating; beyond it: \
         OVER_CURRENT).",
        spec.capacity_mah / 1000.0
    )));
    let _ = writeln!(t, "max_current_a = {:?}", spec.max_current_a);
    t.push_str("\n[thresholds]\n# Charge state from SOC: OK above low_pct, then LOW, CRITICAL, EMERGENCY.\n");
    let th = &spec.thresholds;
    let _ = writeln!(
        t,
        "low_pct = {:?}\ncritical_pct = {:?}\nemergency_pct = {:?}",
        th.low_pct, th.critical_pct, th.emergency_pct
    );
    t.push('\n');
    t.push_str(&comment(&format!(
        "Rested pack voltage against SOC [%, V]: the per-cell curve x {}. Source: {}.",
        spec.cells_series,
        chem.ocv_source()
    )));
    t.push_str("[ocv]\npoints = [\n");
    for p in &spec.ocv.points {
        let _ = writeln!(t, "    [{:?}, {:?}],", p[0], p[1]);
    }
    t.push_str("]\n");
    if let Some(u) = spec.ocv.uncertainty_v_per_cell {
        t.push_str(&comment(&format!(
            "The curve is one cell's, not this pack's: a pack may rest {} mV per cell from it \
             (one standard deviation), and the estimator allows for as much, in level and in \
             shape. Source: {}. Calibrate the pack (socpilot calibrate ocv) to replace the \
             table and remove this line.",
            u * 1000.0,
            chem.ocv_uncertainty().1
        )));
        let _ = writeln!(t, "uncertainty_v_per_cell = {u:?}");
    }
    t.push('\n');
    t.push_str(&comment(&format!("Thrust bonus kb(SOC): {kb_source}.")));
    t.push_str("[kb]\n");
    if let Some(s) = &spec.kb.source {
        let _ = writeln!(t, "source = {}", quoted(s));
    }
    if let Some(segments) = &spec.kb.segments {
        t.push_str("segments = [\n");
        for g in segments {
            let _ = writeln!(
                t,
                "    {{ soc_from = {:?}, soc_to = {:?}, alpha = {:?}, k = {:?} }},",
                g.soc_from, g.soc_to, g.alpha, g.k
            );
        }
        t.push_str("]\n");
    }
    if let Some(points) = &spec.kb.points {
        let pts: Vec<String> = points
            .iter()
            .map(|p| format!("[{:?}, {:?}]", p[0], p[1]))
            .collect();
        let _ = writeln!(t, "points = [{}]", pts.join(", "));
    }
    let m = &spec.model;
    t.push_str("\n[model]\n");
    t.push_str(&comment(
        "Chen and Rincon-Mora, IEEE Trans. Energy Conversion 21(2), 2006: the fitted 850 mAh \
         cell's k1..k21 (the paper's eqs. 1-6), scaled to this pack's capacity by \
         cell_capacity_mah. The estimator reads the OCV from [ocv]; ocv_raise_v lifts the \
         model's own E0 (the simulator's pack) to the table's full cell.",
    ));
    if let Some(s) = &m.source {
        let _ = writeln!(t, "source = {}", quoted(s));
    }
    let _ = writeln!(t, "cell_capacity_mah = {:?}", m.cell_capacity_mah);
    let _ = writeln!(t, "resistance_scale = {:?}", m.resistance_scale);
    let _ = writeln!(t, "ocv_raise_v = {:?}", m.ocv_raise_v);
    if let Some(u) = m.rc_uncertainty {
        t.push_str(&comment(
            "The RC pairs are the published cell's, not this pack's: the estimator learns \
             their share of the sag, from the profile's proportions give or take this \
             ratio (one standard deviation). socpilot calibrate model fits them.",
        ));
        let _ = writeln!(t, "rc_uncertainty = {u:?}");
    }
    for (i, k) in m.k().iter().enumerate() {
        let _ = writeln!(t, "k{} = {k:?}", i + 1);
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pack(chemistry: Chemistry, cells: u32, capacity_mah: f64) -> NewPack {
        NewPack {
            chemistry,
            cells,
            parallel: 1,
            capacity_mah,
            c_rating: None,
            name: None,
        }
    }

    #[test]
    fn every_chemistry_makes_a_profile_that_loads_back() {
        for chem in Chemistry::ALL {
            for cells in [1, 4, 6, 12] {
                let p = new_profile(&pack(chem, cells, 3000.0)).unwrap();
                let full = p.profile.ocv.eval(100.0) / f64::from(cells);
                assert!((full - chem.cell_ocv().last().unwrap()[1]).abs() < 1e-4);
                assert_eq!(p.profile.cells(), cells);
                assert!(p.text.contains("Source: "), "{}", p.text);
                // The model's E0 at full is the table's full cell.
                let model = crate::battery::model::PackModel::new(
                    &p.profile,
                    crate::battery::model::Mismatch::NONE,
                );
                let e0 = model.elements(1.0).e0 / f64::from(cells);
                assert!((e0 - full).abs() < 1e-3, "{chem:?}: {e0} against {full}");
            }
        }
    }

    #[test]
    fn lipo_4s_is_the_builtin_table_and_kb() {
        let p = new_profile(&pack(Chemistry::Lipo, 4, 11_000.0)).unwrap();
        let m = Profile::builtin(PAPER_PACK).unwrap();
        assert_eq!(p.profile.spec.ocv.points, m.spec.ocv.points);
        // Not this pack's curve: the generated profile says how far a pack
        // may be from it, and that its RC pairs are the published cell's.
        assert_eq!(
            p.profile.spec.ocv.uncertainty_v_per_cell,
            Some(Chemistry::Lipo.ocv_uncertainty().0)
        );
        assert_eq!(
            p.profile.spec.model.rc_uncertainty,
            Some(GENERIC_RC_UNCERTAINTY)
        );
        assert!(m.spec.ocv.uncertainty_v_per_cell.is_none());
        assert_eq!(p.profile.spec.kb.segments, m.spec.kb.segments);
        assert_eq!(p.profile.spec.name, "lipo-11000-4s");
        assert!((p.profile.spec.model.ocv_raise_v - m.spec.model.ocv_raise_v).abs() < 1e-4);
        assert_eq!(p.profile.spec.max_current_a, 275.0);
    }

    #[test]
    fn bad_values_name_the_key() {
        let mut p = pack(Chemistry::Liion, 1, -5.0);
        let e = new_profile(&p).unwrap_err();
        assert!(e.to_string().starts_with("capacity_mah"), "{e}");
        p.capacity_mah = 3000.0;
        p.cells = 30;
        let e = new_profile(&p).unwrap_err();
        assert!(e.to_string().starts_with("cells_series"), "{e}");
        p.cells = 1;
        p.c_rating = Some(0.0);
        let e = new_profile(&p).unwrap_err();
        assert!(e.to_string().starts_with("max_current_a"), "{e}");
        p.c_rating = None;
        p.name = Some("with \"quotes\"".into());
        let ok = new_profile(&p).unwrap();
        assert_eq!(ok.profile.name(), "with \"quotes\"");
        assert_eq!(
            default_name(&NewPack {
                parallel: 2,
                ..pack(Chemistry::Lihv, 6, 4500.0)
            }),
            "lihv-4500-6s2p"
        );
    }
}
