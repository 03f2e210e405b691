//! `socpilot profiles`: the built-in pack profiles, or the one in a file.

use std::path::Path;

use super::output::{StdoutError, emit};
use crate::battery::profile::Profile;
use crate::config::{self, ConfigError};

/// A pack profile file that does not load (exit 78).
#[derive(Debug, thiserror::Error)]
#[error("invalid pack profile: {0}")]
pub struct InvalidProfile(#[source] pub ConfigError);

/// Why `socpilot profiles` failed.
#[derive(Debug, thiserror::Error)]
pub enum ProfilesError {
    #[error(transparent)]
    Invalid(#[from] InvalidProfile),
    #[error(transparent)]
    Stdout(#[from] StdoutError),
}

/// One line per profile: capacity, cells, packs and kb at 100/50/10 %.
pub fn profile_line(p: &Profile) -> String {
    format!(
        "{:<20} {:>8} mAh  {:>2}S {:>2}P  kb(100%) {:.4}  kb(50%) {:.4}  kb(10%) {:.4}  {}",
        p.name(),
        p.spec.capacity_mah,
        p.cells(),
        p.spec.packs_parallel,
        p.kb_at(100.0),
        p.kb_at(50.0),
        p.kb_at(10.0),
        p.spec.description.as_deref().unwrap_or(""),
    )
}

/// The profile in `path`.
pub(super) fn load_file(path: &Path) -> Result<Profile, InvalidProfile> {
    config::load_profile_file(path).map_err(InvalidProfile)
}

/// Runs `socpilot profiles [--file FILE]`.
pub(super) fn run(file: Option<&Path>) -> Result<(), ProfilesError> {
    let list = match file {
        Some(f) => vec![load_file(f)?],
        None => Profile::builtins(),
    };
    let text: String = list.iter().map(|p| profile_line(p) + "\n").collect();
    Ok(emit(&text)?)
}
