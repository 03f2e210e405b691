//! Panic-free numeric helpers shared by the control stages.
//!
//! `f64::clamp` panics when a bound is NaN or the bounds are reversed; the
//! runtime types must not panic even when built from a config that was never
//! validated, so they clamp and slew through these instead.

/// The time step to use: `dt_s` when it is finite and positive, otherwise 0
/// ("no time passed"), so a NaN, negative or infinite step never moves state.
pub(crate) fn elapsed(dt_s: f64) -> f64 {
    if dt_s.is_finite() && dt_s > 0.0 {
        dt_s
    } else {
        0.0
    }
}

/// `x` limited to `[lo, hi]` without panicking. A NaN bound is ignored; with
/// reversed bounds `hi` wins. A NaN `x` comes out as `lo` (or `hi`), so callers
/// that must not invent a value check `x` first.
pub(crate) fn bound(x: f64, lo: f64, hi: f64) -> f64 {
    x.max(lo).min(hi)
}

/// `current` moved toward `target` by at most `max_step`. A NaN or negative
/// `max_step` allows no movement, which is the safe reading of a broken rate.
/// Lands exactly on `target` once it is within reach, so a slewed value settles
/// without floating-point creep.
pub(crate) fn slew(current: f64, target: f64, max_step: f64) -> f64 {
    let max_step = if max_step >= 0.0 { max_step } else { 0.0 };
    let diff = target - current;
    if diff.abs() <= max_step {
        target
    } else if diff > 0.0 {
        current + max_step
    } else if diff < 0.0 {
        current - max_step
    } else {
        // diff is NaN (a non-finite target or current): stay put.
        current
    }
}

/// `x` as `f32`, nudged by one ulp if rounding to `f32` would leave
/// `[lo, hi]`, so a bound that holds in `f64` still holds on the wire.
pub(crate) fn to_f32_within(x: f64, lo: f64, hi: f64) -> f32 {
    let mut f = x as f32;
    if f64::from(f) > hi {
        f = f.next_down();
    }
    if f64::from(f) < lo {
        f = f.next_up();
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn elapsed_rejects_bad_steps() {
        assert_eq!(elapsed(0.02), 0.02);
        for dt in [0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(elapsed(dt), 0.0, "dt = {dt}");
        }
    }

    #[test]
    fn bound_never_panics() {
        assert_eq!(bound(2.0, 0.0, 1.0), 1.0);
        assert_eq!(bound(-2.0, 0.0, 1.0), 0.0);
        assert_eq!(bound(0.5, f64::NAN, 1.0), 0.5);
        assert_eq!(bound(0.5, 1.0, 0.0), 0.0);
    }

    #[test]
    fn slew_limits_and_settles() {
        assert_eq!(slew(0.0, 1.0, 0.25), 0.25);
        assert_eq!(slew(1.0, 0.0, 0.25), 0.75);
        assert_eq!(slew(0.9, 1.0, 0.25), 1.0);
        assert_eq!(slew(0.0, 1.0, f64::NAN), 0.0);
        assert_eq!(slew(0.0, 1.0, -1.0), 0.0);
        assert_eq!(slew(0.0, f64::NAN, 1.0), 0.0);
        assert_eq!(slew(0.0, 1.0, f64::INFINITY), 1.0);
    }

    #[test]
    fn f32_stays_inside_f64_bounds() {
        // 0.1 rounds up in f32.
        assert!(0.1_f32 as f64 > 0.1);
        let f = to_f32_within(0.1, 0.0, 0.1);
        assert!(f64::from(f) <= 0.1);
        let f = to_f32_within(0.1, 0.1, 1.0);
        assert!(f64::from(f) >= 0.1);
    }
}
