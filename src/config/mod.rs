//! The TOML configuration: typed sections with documented defaults,
//! unknown keys rejected, and validation that names the offending key.

pub mod front_end;
mod mavlink;
mod persistence;
mod sensor;
mod thrust;

pub use mavlink::{MavlinkConfig, SigningConfig};
pub use persistence::{PersistenceConfig, ResumePolicy};
pub use sensor::{SensorConfig, SensorSource};

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::battery::estimator::EstimatorConfig;
use crate::battery::profile::{Profile, ProfileError, Thresholds};
use crate::control::{AltitudeConfig, CompensationConfig, ThrustConfig};
use crate::hw::AdcConfig;
use crate::hw::sampler::SamplingConfig;
use crate::validate::{FieldError, check_range, parse_toml};

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    #[serde(default)]
    pub battery: BatteryConfig,
    #[serde(default)]
    pub estimator: EstimatorConfig,
    #[serde(default)]
    pub compensation: CompensationConfig,
    #[serde(default)]
    pub altitude: AltitudeConfig,
    #[serde(default)]
    pub thrust: ThrustConfig,
    #[serde(default)]
    pub safety: SafetyConfig,
    #[serde(default)]
    pub adc: AdcConfig,
    #[serde(default)]
    pub sampling: SamplingConfig,
    #[serde(default)]
    pub mavlink: MavlinkConfig,
    #[serde(default)]
    pub sensor: SensorConfig,
    #[serde(default)]
    pub persistence: PersistenceConfig,
}

/// Which pack profile to use, and per-installation overrides of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BatteryConfig {
    /// Name of a built-in profile (`socpilot profiles` lists them).
    pub profile: String,
    /// A profile TOML file; takes the place of `profile`. A relative path
    /// is relative to the config file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub profile_file: Option<PathBuf>,
    /// Packs wired in parallel, overriding the profile's count.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub packs_parallel: Option<u32>,
    /// Charge-state thresholds overriding the profile's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub thresholds: Option<Thresholds>,
    /// The pack temperature (°C) the estimator assumes where nothing
    /// measures it: no `[adc.temperature]`, or the autopilot as the sensor
    /// saying "unknown". A failed thermistor is unknown, not this; it is
    /// never sent as BATTERY_STATUS `temperature`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub temperature_c: Option<f64>,
}

impl Default for BatteryConfig {
    fn default() -> Self {
        Self {
            profile: "zippy-5000-4s".to_string(),
            profile_file: None,
            packs_parallel: None,
            thresholds: None,
            temperature_c: None,
        }
    }
}

/// Conditions under which thrust may be commanded, beyond the autopilot's
/// own state, and how the override lets go and comes back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Sensor data older than this are stale: thrust commands stop.
    pub stale_after_ms: u64,
    /// After a release for a data, link or sensor fault, engage again only
    /// once the fault has been clear this long, s.
    pub reengage_after_s: f64,
    /// After this many such releases within one armed period, stay released
    /// until the vehicle is disarmed.
    pub max_releases: u32,
    /// Where set-point mode hands the vehicle on a release.
    pub fallback_mode: FallbackMode,
    /// The longest guided timeout (ArduCopter GUID_TIMEOUT, PX4
    /// COM_OF_LOSS_T) set-point mode engages with, s: what a lost link
    /// leaves the vehicle on the last set-point for.
    pub max_guid_timeout_s: f64,
    /// After a handover for a fault, put the vehicle back into the guided
    /// mode once the fault has been clear for `reengage_after_s`, if it is
    /// still in the mode socpilot handed it to (the pilot chose guided
    /// flight, and has not chosen anything else since).
    pub reenter_guided: bool,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            stale_after_ms: 100,
            reengage_after_s: 3.0,
            max_releases: 3,
            fallback_mode: FallbackMode::Previous,
            max_guid_timeout_s: 0.5,
            reenter_guided: true,
        }
    }
}

/// Where set-point mode hands the vehicle when it lets go. An autopilot
/// flies the last set-point until its own timeout (ArduCopter's
/// GUID_TIMEOUT is 3 s by default), so stopping the stream alone is not a
/// safe stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FallbackMode {
    /// The mode the vehicle was in before it entered GUIDED_NOGPS /
    /// OFFBOARD: the pilot's own choice, matching the sticks. ALT_HOLD
    /// (PX4 ALTCTL) when that is not known.
    Previous,
    /// ALT_HOLD (PX4 ALTCTL).
    AltHold,
    /// No mode change: rely on the autopilot's guided timeout (which
    /// set-point mode requires to be at most `max_guid_timeout_s` anyway).
    Timeout,
}

impl SafetyConfig {
    fn validate(&self) -> Result<(), FieldError> {
        check_range("stale_after_ms", self.stale_after_ms as f64, 5.0, 10_000.0)?;
        check_range("reengage_after_s", self.reengage_after_s, 0.0, 600.0)?;
        check_range("max_releases", f64::from(self.max_releases), 1.0, 100.0)?;
        check_range("max_guid_timeout_s", self.max_guid_timeout_s, 0.1, 5.0)
    }
}

/// Why a configuration file was refused. Every variant names the file and,
/// where it can, the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {}{message}", key_prefix(key))]
    Parse {
        path: PathBuf,
        key: String,
        message: String,
    },
    #[error("{path}: {error}")]
    Invalid { path: PathBuf, error: FieldError },
    #[error("{path}: battery.profile_file {profile_path}: {source}")]
    ProfileFile {
        path: PathBuf,
        profile_path: PathBuf,
        source: Box<ConfigError>,
    },
    /// Every section is valid, but `[adc]` cannot measure the pack
    /// ([`front_end::check_front_end`]).
    #[error("{path}: the front-end cannot measure pack {profile}: {error}")]
    FrontEnd {
        path: PathBuf,
        profile: String,
        error: FieldError,
    },
}

fn key_prefix(key: &str) -> String {
    if key.is_empty() {
        String::new()
    } else {
        format!("{key}: ")
    }
}

impl ConfigError {
    /// The dotted key path at fault, when one is known.
    pub fn key(&self) -> Option<&str> {
        match self {
            Self::Parse { key, .. } if !key.is_empty() => Some(key),
            Self::Invalid { error, .. } | Self::FrontEnd { error, .. } => Some(&error.key),
            Self::ProfileFile { source, .. } => source.key(),
            _ => None,
        }
    }
}

/// A configuration with its pack profile resolved and validated.
#[derive(Debug, Clone)]
pub struct Settings {
    pub config: Config,
    pub profile: Profile,
}

impl Config {
    /// Checks every section; the error's key is the full dotted path.
    pub fn validate(&self) -> Result<(), FieldError> {
        self.estimator
            .validate()
            .map_err(|e| e.within("estimator"))?;
        self.compensation
            .validate()
            .map_err(|e| e.within("compensation"))?;
        self.altitude.validate().map_err(|e| e.within("altitude"))?;
        self.thrust.validate().map_err(|e| e.within("thrust"))?;
        thrust::check_wire_format(&self.thrust).map_err(|e| e.within("thrust"))?;
        self.safety.validate().map_err(|e| e.within("safety"))?;
        self.mavlink.validate().map_err(|e| e.within("mavlink"))?;
        self.persistence
            .validate()
            .map_err(|e| e.within("persistence"))?;
        self.adc.validate().map_err(|e| e.within("adc"))?;
        self.sampling.validate().map_err(|e| e.within("sampling"))?;
        if let Some(n) = self.battery.packs_parallel
            && !(1..=16).contains(&n)
        {
            return Err(FieldError::new(
                "battery.packs_parallel",
                format!("must be 1 to 16, got {n}"),
            ));
        }
        if let Some(t) = self.battery.temperature_c {
            check_range("battery.temperature_c", t, -40.0, 85.0)?;
        }
        if let Some(th) = &self.battery.thresholds {
            th.validate().map_err(|e| e.within("battery.thresholds"))?;
        }
        Ok(())
    }

    /// Parses and validates configuration text; `base_dir` resolves a
    /// relative `battery.profile_file`.
    pub fn from_toml(text: &str, path: &Path) -> Result<Settings, ConfigError> {
        let config: Config = parse_toml(text).map_err(|(key, message)| ConfigError::Parse {
            path: path.to_path_buf(),
            key,
            message,
        })?;
        config.validate().map_err(|error| ConfigError::Invalid {
            path: path.to_path_buf(),
            error,
        })?;
        let profile = config.resolve_profile(path)?;
        Ok(Settings { config, profile })
    }

    /// Reads, parses and validates a configuration file.
    pub fn load(path: &Path) -> Result<Settings, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml(&text, path)
    }

    /// The built-in defaults, as `socpilot` runs without a config file.
    pub fn defaults() -> Settings {
        let config = Config::default();
        let profile = config
            .resolve_profile(Path::new("<defaults>"))
            .expect("the default profile is a valid built-in");
        Settings { config, profile }
    }

    fn resolve_profile(&self, path: &Path) -> Result<Profile, ConfigError> {
        let mut profile = match &self.battery.profile_file {
            Some(file) => {
                let file = match path.parent() {
                    Some(dir) if file.is_relative() => dir.join(file),
                    _ => file.clone(),
                };
                load_profile_file(&file).map_err(|source| ConfigError::ProfileFile {
                    path: path.to_path_buf(),
                    profile_path: file.clone(),
                    source: Box::new(source),
                })?
            }
            None => Profile::builtin(&self.battery.profile).map_err(|e| ConfigError::Invalid {
                path: path.to_path_buf(),
                error: FieldError::new("battery.profile", e.to_string()),
            })?,
        };
        if self.battery.packs_parallel.is_some() || self.battery.thresholds.is_some() {
            let mut spec = profile.spec.clone();
            if let Some(n) = self.battery.packs_parallel {
                spec.packs_parallel = n;
            }
            if let Some(th) = self.battery.thresholds {
                spec.thresholds = th;
            }
            profile = Profile::from_spec(spec).map_err(|e| ConfigError::Invalid {
                path: path.to_path_buf(),
                error: FieldError::new("battery", e.to_string()),
            })?;
        }
        Ok(profile)
    }
}

/// Reads a pack profile TOML file, with errors that name the file and key.
pub fn load_profile_file(path: &Path) -> Result<Profile, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    Profile::from_toml(&text).map_err(|e| match e {
        ProfileError::Parse { key, message } => ConfigError::Parse {
            path: path.to_path_buf(),
            key,
            message,
        },
        ProfileError::Invalid(error) => ConfigError::Invalid {
            path: path.to_path_buf(),
            error,
        },
        other @ ProfileError::UnknownBuiltin { .. } => ConfigError::Invalid {
            path: path.to_path_buf(),
            error: FieldError::new("", other.to_string()),
        },
    })
}
