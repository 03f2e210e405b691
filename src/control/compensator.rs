//! The battery gain kb: the profile's kb(SOC) clamped to configured limits
//! and slew-rate limited, so the thrust scaling never steps.
//!
//! The profile's piecewise-linear kb(SOC) (the paper's Table 2) has small
//! jumps at its seams, and switching compensation on or off would otherwise
//! step the gain from 1 to kb(SOC) at once (a 25 % thrust step on a half-empty
//! pack). Both are smoothed here by one rule: the output moves toward its
//! target at most `slew_per_s · dt` per update.

use serde::{Deserialize, Serialize};

use super::limit::{bound, elapsed, slew};
use crate::validate::{FieldError, check_positive, check_range};

/// Largest gain any configuration may allow. Table 2's steepest profile
/// (Zippy 5000 mAh at 0 % SOC) asks for 2.14; a gain above 3 would triple
/// the thrust command, which no usable pack needs.
pub const KB_CEILING: f64 = 3.0;

/// Where the set-point loop's battery gain is applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KbApplication {
    /// On the whole output, which also restores the feedback loop's gain
    /// on a sagging pack: eq. 15 as printed,
    /// `u = (kp·e + kI·∫e + kD·de/dt + kff) · kb`; the cascade's
    /// `u = kb · h0 · (1 + a/g)`.
    #[default]
    Output,
    /// On the hover term only: the paper's block diagram,
    /// `u = kp·e + kI·∫e + kD·de/dt + kff · kb`; the cascade's
    /// `u = h0 · (kb + a/g)`.
    Feedforward,
}

/// `[compensation]`: limits and rate of the battery gain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CompensationConfig {
    /// Scale thrust by kb(SOC) at all; when false the gain slews to 1.
    /// Default `true`.
    pub enabled: bool,
    /// Lowest gain ever applied. Default `1.0`: never command less thrust than
    /// the uncompensated loop would.
    pub kb_min: f64,
    /// Highest gain ever applied. Default `1.6`, above both Table 2 profiles
    /// at the paper's 10 % SOC end of flight (about 1.25 and 1.36).
    pub kb_max: f64,
    /// Largest change of the gain, in kb units per second. Default `0.05`:
    /// a seam jump of 0.005 passes in 0.1 s, switching on at kb = 1.25 takes
    /// 5 s, slow enough for the altitude loop to follow.
    pub slew_per_s: f64,
    /// Whether the gain scales the whole eq. 15 output or only the
    /// feed-forward term; read by [`AltitudeController`](super::AltitudeController)
    /// in `setpoint` mode. Default `output`.
    pub apply_to: KbApplication,
}

impl Default for CompensationConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            kb_min: 1.0,
            kb_max: 1.6,
            slew_per_s: 0.05,
            apply_to: KbApplication::Output,
        }
    }
}

impl CompensationConfig {
    /// Checks the limits and rate; keys are relative to the section
    /// (`kb_min`, not `compensation.kb_min`).
    pub fn validate(&self) -> Result<(), FieldError> {
        check_positive("kb_min", self.kb_min)?;
        check_range("kb_min", self.kb_min, 0.0, KB_CEILING)?;
        check_positive("kb_max", self.kb_max)?;
        check_range("kb_max", self.kb_max, 0.0, KB_CEILING)?;
        if self.kb_min > self.kb_max {
            return Err(FieldError::new(
                "kb_min",
                format!(
                    "kb_min ({}) must not exceed kb_max ({})",
                    self.kb_min, self.kb_max
                ),
            ));
        }
        check_positive("slew_per_s", self.slew_per_s)?;
        Ok(())
    }
}

/// Runtime state of the battery gain: limits, target and the slewed output.
///
/// Starts at kb = 1 (no compensation) and slews toward the first valid
/// target, because 1 is the gain the autopilot has been flying with until now;
/// jumping straight to kb(SOC) on a part-used pack would step the thrust. Use
/// [`set_initial`](Self::set_initial) to skip the ramp while no thrust is
/// being commanded.
#[derive(Debug, Clone, PartialEq)]
pub struct KbCompensator {
    enabled: bool,
    kb_min: f64,
    kb_max: f64,
    slew_per_s: f64,
    target: f64,
    kb: f64,
}

impl KbCompensator {
    /// A compensator at kb = 1 with the configured limits. The config should
    /// have passed [`CompensationConfig::validate`]; an invalid one still
    /// never makes this panic.
    pub fn new(config: &CompensationConfig) -> Self {
        Self {
            enabled: config.enabled,
            kb_min: config.kb_min,
            kb_max: config.kb_max,
            slew_per_s: config.slew_per_s,
            target: 1.0,
            kb: 1.0,
        }
    }

    /// Advances the gain by `dt_s` seconds and returns it.
    ///
    /// `kb_raw` is the profile's kb at the current SOC; `None` (SOC unknown)
    /// or a non-finite value holds the current gain while enabled, since no
    /// SOC means no reason to move. While disabled the target is 1 whatever
    /// the SOC. A non-finite or non-positive `dt_s` moves nothing.
    pub fn update(&mut self, kb_raw: Option<f64>, dt_s: f64) -> f64 {
        let dt = elapsed(dt_s);
        self.target = if !self.enabled {
            1.0
        } else {
            match kb_raw {
                Some(raw) if raw.is_finite() => self.clamp(raw),
                _ => self.kb,
            }
        };
        self.kb = slew(self.kb, self.target, self.slew_per_s * dt);
        self.kb
    }

    /// Jumps the gain to its target for `kb_raw` without slewing (to 1 while
    /// disabled). A step in kb is a step in thrust: call this only while no
    /// thrust command is being sent, for example on the ground before the
    /// output engages. A non-finite `kb_raw` changes nothing.
    pub fn set_initial(&mut self, kb_raw: f64) {
        let target = if !self.enabled {
            1.0
        } else if kb_raw.is_finite() {
            self.clamp(kb_raw)
        } else {
            return;
        };
        self.target = target;
        self.kb = target;
    }

    /// Switches compensation on or off. The gain then slews (from where it
    /// is) toward kb(SOC) or 1 over the following updates, so the switch is
    /// bumpless. On enable the gain holds until the next update brings a SOC.
    pub fn set_enabled(&mut self, enabled: bool) {
        self.enabled = enabled;
        self.target = if enabled { self.kb } else { 1.0 };
    }

    /// Whether compensation is on.
    pub fn is_enabled(&self) -> bool {
        self.enabled
    }

    /// The gain to apply now (slewed).
    pub fn kb(&self) -> f64 {
        self.kb
    }

    /// The gain the output is moving toward: the clamped kb(SOC), 1 while
    /// disabled, or the current gain while SOC is unknown.
    pub fn target(&self) -> f64 {
        self.target
    }

    fn clamp(&self, raw: f64) -> f64 {
        bound(raw, self.kb_min, self.kb_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DT: f64 = 0.1;

    fn config() -> CompensationConfig {
        CompensationConfig::default()
    }

    /// Runs `kb_raw` for `seconds` at `DT` and returns the final gain.
    fn run(c: &mut KbCompensator, kb_raw: Option<f64>, seconds: f64) -> f64 {
        let steps = (seconds / DT).round() as usize;
        for _ in 0..steps {
            c.update(kb_raw, DT);
        }
        c.kb()
    }

    #[test]
    fn defaults_are_valid() {
        let c = config();
        assert!(c.enabled);
        assert_eq!((c.kb_min, c.kb_max, c.slew_per_s), (1.0, 1.6, 0.05));
        assert_eq!(c.apply_to, KbApplication::Output);
        c.validate().unwrap();
    }

    #[test]
    fn validate_rejects_nonsense() {
        let bad = |f: fn(&mut CompensationConfig), key: &str| {
            let mut c = config();
            f(&mut c);
            let err = c.validate().unwrap_err();
            assert_eq!(err.key, key, "{err}");
        };
        bad(|c| c.kb_min = 1.7, "kb_min");
        bad(|c| c.kb_min = 0.0, "kb_min");
        bad(|c| c.kb_min = -1.0, "kb_min");
        bad(|c| c.kb_min = f64::NAN, "kb_min");
        bad(|c| c.kb_max = f64::INFINITY, "kb_max");
        bad(|c| c.kb_max = 3.5, "kb_max");
        bad(|c| c.slew_per_s = 0.0, "slew_per_s");
        bad(|c| c.slew_per_s = -0.1, "slew_per_s");
        bad(|c| c.slew_per_s = f64::NAN, "slew_per_s");
        // A fixed gain is allowed.
        let mut c = config();
        c.kb_min = 1.2;
        c.kb_max = 1.2;
        c.validate().unwrap();
    }

    #[test]
    fn config_parses_from_toml() {
        let c: CompensationConfig =
            toml::from_str("kb_max = 1.4\napply_to = \"feedforward\"").unwrap();
        assert_eq!(c.kb_max, 1.4);
        assert_eq!(c.kb_min, 1.0);
        assert_eq!(c.apply_to, KbApplication::Feedforward);
        assert!(toml::from_str::<CompensationConfig>("kb_mni = 1.0").is_err());
        assert!(toml::from_str::<CompensationConfig>("apply_to = \"both\"").is_err());
    }

    #[test]
    fn starts_at_one_and_slews() {
        let mut c = KbCompensator::new(&config());
        assert_eq!(c.kb(), 1.0);
        let kb = c.update(Some(1.3), DT);
        assert!((kb - 1.005).abs() < 1e-12, "{kb}");
        assert_eq!(c.target(), 1.3);
        // 0.3 at 0.05/s takes 6 s.
        assert!((run(&mut c, Some(1.3), 5.8) - 1.295).abs() < 1e-9);
        assert_eq!(run(&mut c, Some(1.3), 0.2), 1.3);
    }

    #[test]
    fn set_initial_jumps_only_when_asked() {
        let mut c = KbCompensator::new(&config());
        c.set_initial(1.3);
        assert_eq!(c.kb(), 1.3);
        c.set_initial(9.0);
        assert_eq!(c.kb(), 1.6);
        c.set_initial(f64::NAN);
        assert_eq!(c.kb(), 1.6);
        c.set_enabled(false);
        c.set_initial(1.3);
        assert_eq!(c.kb(), 1.0);
    }

    #[test]
    fn target_is_clamped() {
        let mut c = KbCompensator::new(&config());
        c.update(Some(2.1), DT);
        assert_eq!(c.target(), 1.6);
        assert_eq!(run(&mut c, Some(2.1), 60.0), 1.6);
        c.update(Some(0.7), DT);
        assert_eq!(c.target(), 1.0);
        assert_eq!(run(&mut c, Some(0.7), 60.0), 1.0);
    }

    #[test]
    fn slew_limit_holds_on_every_step() {
        let cfg = config();
        let mut c = KbCompensator::new(&cfg);
        // A seam jump, a wild swing and irregular steps.
        let inputs = [1.25, 1.255, 1.6, 1.0, 2.0, 1.1, 1.3];
        let dts = [0.02, 0.1, 0.5, 0.013, 1.0];
        let mut prev = c.kb();
        for i in 0..500 {
            let dt = dts[i % dts.len()];
            let kb = c.update(Some(inputs[(i / 37) % inputs.len()]), dt);
            assert!(
                (kb - prev).abs() <= cfg.slew_per_s * dt + 1e-12,
                "step {i}: {prev} -> {kb}"
            );
            prev = kb;
        }
    }

    #[test]
    fn enable_and_disable_are_bumpless() {
        let cfg = config();
        let mut c = KbCompensator::new(&cfg);
        c.set_initial(1.4);
        let mut prev = c.kb();
        let check = |c: &mut KbCompensator, prev: &mut f64| {
            let kb = c.update(Some(1.4), DT);
            assert!((kb - *prev).abs() <= cfg.slew_per_s * DT + 1e-12);
            *prev = kb;
        };
        c.set_enabled(false);
        assert_eq!(c.target(), 1.0);
        for _ in 0..30 {
            check(&mut c, &mut prev);
        }
        assert!(c.kb() > 1.0 && c.kb() < 1.4, "mid-ramp: {}", c.kb());
        c.set_enabled(true);
        for _ in 0..200 {
            check(&mut c, &mut prev);
        }
        assert_eq!(c.kb(), 1.4);
        c.set_enabled(false);
        for _ in 0..200 {
            check(&mut c, &mut prev);
        }
        assert_eq!(c.kb(), 1.0);
    }

    #[test]
    fn disabled_goes_to_one_without_soc() {
        let mut c = KbCompensator::new(&config());
        c.set_initial(1.2);
        c.set_enabled(false);
        assert_eq!(run(&mut c, None, 10.0), 1.0);
    }

    #[test]
    fn unknown_soc_holds_the_gain() {
        let mut c = KbCompensator::new(&config());
        run(&mut c, Some(1.5), 4.0);
        let held = c.kb();
        assert!(held > 1.0 && held < 1.5);
        for raw in [None, Some(f64::NAN), Some(f64::INFINITY)] {
            assert_eq!(run(&mut c, raw, 5.0), held);
            assert_eq!(c.target(), held);
        }
        // Resumes slewing from where it held.
        let kb = c.update(Some(1.5), DT);
        assert!((kb - held - 0.005).abs() < 1e-12);
    }

    #[test]
    fn bad_dt_moves_nothing() {
        let mut c = KbCompensator::new(&config());
        for dt in [0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(c.update(Some(1.5), dt), 1.0, "dt = {dt}");
        }
        // A huge but finite step is allowed and lands on the target.
        assert_eq!(c.update(Some(1.5), 1e300), 1.5);
    }

    #[test]
    fn invalid_config_never_panics() {
        let cfg = CompensationConfig {
            kb_min: 2.0,
            kb_max: f64::NAN,
            slew_per_s: f64::NAN,
            ..config()
        };
        let mut c = KbCompensator::new(&cfg);
        for _ in 0..10 {
            assert!(c.update(Some(1.2), DT).is_finite());
        }
    }

    proptest! {
        #[test]
        fn output_stays_bounded_and_finite(
            kb_min in 0.3f64..2.0,
            span in 0.0f64..1.0,
            slew_per_s in 0.001f64..5.0,
            steps in prop::collection::vec(
                (
                    prop_oneof![
                        Just(None),
                        Just(Some(f64::NAN)),
                        Just(Some(f64::INFINITY)),
                        Just(Some(f64::NEG_INFINITY)),
                        (-10.0f64..10.0).prop_map(Some),
                    ],
                    prop_oneof![
                        Just(f64::NAN),
                        Just(-1.0),
                        Just(0.0),
                        Just(1e300),
                        0.0f64..2.0,
                    ],
                    prop::option::of(any::<bool>()),
                ),
                0..200,
            ),
        ) {
            let cfg = CompensationConfig {
                kb_min,
                kb_max: kb_min + span,
                slew_per_s,
                ..config()
            };
            let lo = cfg.kb_min.min(1.0);
            let hi = cfg.kb_max.max(1.0);
            let mut c = KbCompensator::new(&cfg);
            for (raw, dt, toggle) in steps {
                if let Some(on) = toggle {
                    c.set_enabled(on);
                }
                let before = c.kb();
                let kb = c.update(raw, dt);
                prop_assert!(kb.is_finite());
                prop_assert!((lo..=hi).contains(&kb), "{kb} outside [{lo}, {hi}]");
                let allowed = slew_per_s * elapsed(dt);
                prop_assert!((kb - before).abs() <= allowed + 1e-12);
            }
        }
    }
}
