//! What a pack can still deliver at a load: the charge between now and the
//! state of charge at which its loaded terminal voltage reaches the
//! cutoff. A cold pack's resistance is several times a warm one's, so at
//! the same load it reaches the cutoff with charge still in it: that
//! charge is in the SOC but not usable at that load.

/// Where the search for the cutoff stops, in SOC percentage points.
const SOC_RESOLUTION_PCT: f64 = 0.01;

/// The SOC (%) at which the steady terminal voltage under `load_a`,
/// `ocv(soc) − load_a · r_total(soc)`, falls to `v_cut`: 0 when it never
/// does above empty, 100 when even a full pack sags below it. `ocv` and
/// `r_total` take the SOC in percent and give the pack's OCV (V) and
/// steady-state resistance (Ω); the OCV rises with SOC and the resistance
/// does not fall faster than the OCV rises, so the terminal voltage rises
/// with SOC and a bisection finds the crossing.
pub fn cutoff_soc_pct(
    ocv: impl Fn(f64) -> f64,
    r_total: impl Fn(f64) -> f64,
    load_a: f64,
    v_cut: f64,
) -> f64 {
    let load = if load_a.is_finite() {
        load_a.max(0.0)
    } else {
        0.0
    };
    let terminal = |soc: f64| ocv(soc) - load * r_total(soc);
    if !v_cut.is_finite() || terminal(0.0) >= v_cut {
        return 0.0;
    }
    if terminal(100.0).is_nan() || terminal(100.0) < v_cut {
        return 100.0;
    }
    let (mut lo, mut hi) = (0.0, 100.0);
    while hi - lo > SOC_RESOLUTION_PCT {
        let mid = 0.5 * (lo + hi);
        if terminal(mid) >= v_cut {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi
}

/// The share of a pack at `soc_pct` that `load_a` can still draw before
/// the cutoff, in percentage points of its capacity (0 when it is at or
/// below the cutoff already).
pub fn usable_pct(
    soc_pct: f64,
    ocv: impl Fn(f64) -> f64,
    r_total: impl Fn(f64) -> f64,
    load_a: f64,
    v_cut: f64,
) -> f64 {
    (soc_pct - cutoff_soc_pct(ocv, r_total, load_a, v_cut)).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A linear 4S pack: 12.8 V empty, 16.8 V full.
    fn ocv(soc: f64) -> f64 {
        12.8 + 0.04 * soc
    }

    #[test]
    fn at_no_load_the_cutoff_is_where_the_ocv_is() {
        // 13.6 V is the OCV at 20 %.
        let cut = cutoff_soc_pct(ocv, |_| 0.05, 0.0, 13.6);
        assert!((cut - 20.0).abs() < 0.02, "{cut}");
    }

    #[test]
    fn more_resistance_or_load_moves_the_cutoff_up() {
        // 20 A through 50 mΩ sags 1 V: the cutoff moves 25 pp up.
        let warm = cutoff_soc_pct(ocv, |_| 0.05, 20.0, 13.6);
        assert!((warm - 45.0).abs() < 0.02, "{warm}");
        // Three times the resistance (a cold pack): 3 V of sag.
        let cold = cutoff_soc_pct(ocv, |_| 0.15, 20.0, 13.6);
        assert!((cold - 95.0).abs() < 0.02, "{cold}");
        assert!((usable_pct(80.0, ocv, |_| 0.05, 20.0, 13.6) - 35.0).abs() < 0.02);
        assert_eq!(usable_pct(80.0, ocv, |_| 0.15, 20.0, 13.6), 0.0);
    }

    #[test]
    fn a_resistance_that_grows_near_empty_is_found_too() {
        let r = |soc: f64| 0.02 + 0.1 * (1.0 - soc / 100.0).powi(4);
        let cut = cutoff_soc_pct(ocv, r, 10.0, 13.0);
        let terminal = |s: f64| ocv(s) - 10.0 * r(s);
        assert!(
            terminal(cut) >= 13.0 && terminal(cut - 0.02) < 13.0,
            "{cut}"
        );
    }

    #[test]
    fn the_edges_and_garbage() {
        // Never reached above empty, or reached even when full.
        assert_eq!(cutoff_soc_pct(ocv, |_| 0.0, 0.0, 12.0), 0.0);
        assert_eq!(cutoff_soc_pct(ocv, |_| 1.0, 10.0, 13.0), 100.0);
        // A negative (charging) or NaN load counts as none; a NaN cutoff
        // as no cutoff.
        assert!((cutoff_soc_pct(ocv, |_| 0.05, -20.0, 13.6) - 20.0).abs() < 0.02);
        assert!((cutoff_soc_pct(ocv, |_| 0.05, f64::NAN, 13.6) - 20.0).abs() < 0.02);
        assert_eq!(cutoff_soc_pct(ocv, |_| 0.05, 10.0, f64::NAN), 0.0);
    }
}
