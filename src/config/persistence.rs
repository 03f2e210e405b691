//! `[persistence]`: where the estimator's state is kept across restarts,
//! and when a saved state may be resumed.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::validate::{FieldError, check_range};

/// `[persistence]`: the estimator's state across restarts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PersistenceConfig {
    /// The state file; none: nothing is kept.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub state_file: Option<PathBuf>,
    /// How often the state is saved.
    pub save_interval_s: f64,
    /// A saved state older than this is not resumed: the pack may have been
    /// used or charged meanwhile.
    pub max_age_s: f64,
    /// A rested voltage whose SOC differs from the saved one by more than
    /// this means another pack: start afresh.
    pub soc_tolerance_pct: f64,
}

impl Default for PersistenceConfig {
    fn default() -> Self {
        Self {
            state_file: None,
            save_interval_s: 5.0,
            max_age_s: 600.0,
            soc_tolerance_pct: 3.0,
        }
    }
}

impl PersistenceConfig {
    /// Checks the save interval and the resume policy; keys are relative to
    /// the section.
    pub fn validate(&self) -> Result<(), FieldError> {
        check_range("save_interval_s", self.save_interval_s, 0.5, 3600.0)?;
        self.resume_policy().validate()
    }

    /// The rules by which the daemon decides whether a saved state may be
    /// resumed.
    pub fn resume_policy(&self) -> ResumePolicy {
        ResumePolicy {
            max_age_s: self.max_age_s,
            soc_tolerance_pct: self.soc_tolerance_pct,
        }
    }

    /// The state file: the configured one, else `state.json` in systemd's
    /// `$STATE_DIRECTORY`, else none.
    pub fn resolved_state_file(&self) -> Option<PathBuf> {
        self.state_file.clone().or_else(|| {
            std::env::var_os("STATE_DIRECTORY")
                .filter(|d| !d.is_empty())
                .map(|d| PathBuf::from(d).join("state.json"))
        })
    }
}

/// When a saved state is too old, or too different from the pack, to resume.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ResumePolicy {
    /// A state older than this is not resumed: the pack may have been used
    /// (or charged) while no daemon counted.
    pub max_age_s: f64,
    /// A rested voltage whose OCV reading differs from the saved SOC by
    /// more than this many percentage points means another pack, or one
    /// used meanwhile.
    pub soc_tolerance_pct: f64,
}

impl ResumePolicy {
    /// Checks the policy as a config section.
    pub fn validate(&self) -> Result<(), FieldError> {
        check_range("max_age_s", self.max_age_s, 0.0, 7.0 * 86_400.0)?;
        check_range("soc_tolerance_pct", self.soc_tolerance_pct, 0.1, 50.0)
    }
}

impl Default for ResumePolicy {
    fn default() -> Self {
        Self {
            max_age_s: 600.0,
            soc_tolerance_pct: 3.0,
        }
    }
}
