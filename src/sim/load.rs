//! Loads on a simulated pack over time, for the accuracy benchmark and
//! the simulated pack a bench-top `socpilot run` estimates.

use serde::Serialize;

/// A load applied to the pack over time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LoadProfile {
    /// 12.5 A ± 3 A, varying smoothly as a hover does.
    Hover,
    /// One minute at 12.5 A, one minute at rest (the paper's OCV test).
    Square,
}

impl LoadProfile {
    pub const ALL: [Self; 2] = [Self::Hover, Self::Square];

    /// Current at time `t` since the load started.
    pub fn current_a(self, t: f64, phases: &[f64; 3]) -> f64 {
        match self {
            Self::Hover => {
                use std::f64::consts::TAU;
                12.5 + 1.5 * (TAU * t / 7.0 + phases[0]).sin()
                    + 1.0 * (TAU * t / 23.0 + phases[1]).sin()
                    + 0.5 * (TAU * t / 2.3 + phases[2]).sin()
            }
            Self::Square => {
                if (t / 60.0).floor() as i64 % 2 == 0 {
                    12.5
                } else {
                    0.0
                }
            }
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Hover => "hover",
            Self::Square => "square",
        }
    }
}
