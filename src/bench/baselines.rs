//! The estimators socpilot is compared against, fed the same samples.

use crate::battery::model::{Mismatch, PackModel};
use crate::battery::profile::Profile;
use crate::battery::table::Table;

/// Plain coulomb counting (eqs. 16–17) from a fixed start. From 100 % it is
/// what ArduPilot does; from the OCV start it is the paper's method.
#[derive(Debug, Clone)]
pub struct CoulombCounter {
    soc_pct: f64,
    qc: f64,
    last: Option<(f64, f64)>,
}

impl CoulombCounter {
    pub fn new(profile: &Profile, start_soc_pct: f64) -> Self {
        Self {
            soc_pct: start_soc_pct,
            qc: profile.charge_capacity_c(),
            last: None,
        }
    }

    pub fn update(&mut self, t: f64, amps: f64) -> f64 {
        if let Some((t0, i0)) = self.last {
            let dt = t - t0;
            if dt > 0.0 {
                self.soc_pct -= 100.0 * 0.5 * (i0 + amps) * dt / self.qc;
            }
        }
        self.last = Some((t, amps));
        self.soc_pct.clamp(0.0, 100.0)
    }
}

/// PX4's battery estimator shape: a voltage-based SOC with internal
/// resistance compensation, blended into the coulomb count with weight
/// 0.03·(1 − SOC_v) per update. Given the profile's OCV table and
/// steady-state resistance, which is more than PX4 itself has (it
/// interpolates linearly between BAT_V_EMPTY and BAT_V_CHARGED).
#[derive(Debug, Clone)]
pub struct Px4Blend {
    ocv: Table,
    r_ohm: f64,
    qc: f64,
    soc: Option<f64>,
    last: Option<(f64, f64)>,
}

impl Px4Blend {
    pub fn new(profile: &Profile) -> Self {
        let model = PackModel::new(profile, Mismatch::NONE);
        Self {
            ocv: profile.ocv.clone(),
            r_ohm: model.elements(0.5).r_total(),
            qc: profile.charge_capacity_c(),
            soc: None,
            last: None,
        }
    }

    pub fn update(&mut self, t: f64, volts: f64, amps: f64) -> f64 {
        let soc_v = self.ocv.invert(volts + amps * self.r_ohm) / 100.0;
        let mut soc = self.soc.unwrap_or(soc_v);
        if let Some((t0, i0)) = self.last {
            let dt = t - t0;
            if dt > 0.0 {
                let w = 0.03 * (1.0 - soc_v);
                soc = (1.0 - w) * soc + w * soc_v;
                soc -= 0.5 * (i0 + amps) * dt / self.qc;
            }
        }
        let soc = soc.clamp(0.0, 1.0);
        self.soc = Some(soc);
        self.last = Some((t, amps));
        soc * 100.0
    }
}
