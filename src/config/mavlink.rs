//! `[mavlink]`: the endpoints, identity, rates and signing of the MAVLink
//! side.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::validate::{FieldError, check_range};

/// `[mavlink]`: endpoints, identity and rates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MavlinkConfig {
    /// Connection strings: udpin:HOST:PORT, udpout:HOST:PORT,
    /// tcpin:HOST:PORT, tcpout:HOST:PORT, serial:DEVICE:BAUD. Every message
    /// goes to all of them.
    pub endpoints: Vec<String>,
    /// The vehicle's system id (socpilot shares it with its autopilot).
    pub system_id: u8,
    /// The autopilot's component id.
    pub autopilot_component: u8,
    /// How long without an autopilot HEARTBEAT before it counts as lost.
    pub heartbeat_timeout_ms: u64,
    /// BATTERY_STATUS rate.
    pub battery_status_hz: f64,
    /// BATTERY_STATUS.id of this pack.
    pub battery_id: u8,
    /// Systems (besides the vehicle's own) whose commands are obeyed
    /// (MAV_CMD_REQUEST_MESSAGE and the like). Anything addressed to
    /// socpilot from another system is ignored without a reply and logged.
    pub command_systems: Vec<u8>,
    /// MAVLink 2 signing; off without a key file.
    pub signing: SigningConfig,
}

impl Default for MavlinkConfig {
    fn default() -> Self {
        Self {
            endpoints: vec!["udpout:127.0.0.1:14550".to_string()],
            system_id: 1,
            autopilot_component: 1,
            heartbeat_timeout_ms: 3000,
            battery_status_hz: 2.0,
            battery_id: 0,
            command_systems: vec![255],
            signing: SigningConfig::default(),
        }
    }
}

/// `[mavlink.signing]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SigningConfig {
    /// A file holding the 32-byte secret key (raw or 64 hex digits),
    /// readable by socpilot's user only.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub key_file: Option<PathBuf>,
    /// This link's id in signed frames.
    pub link_id: u8,
    /// Ignore unsigned incoming messages.
    pub enforce: bool,
    /// Where the signature timestamp reservation is kept, so timestamps
    /// never go back across restarts on a board without a real-time clock
    /// (see `link::sign_clock`). Default: `signing-timestamp` beside the
    /// state file; with neither, nothing is kept.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timestamp_file: Option<PathBuf>,
}

impl SigningConfig {
    /// The timestamp file: the configured one, else `signing-timestamp` in
    /// the state file's directory (`state_file`, resolved as
    /// [`PersistenceConfig::resolved_state_file`](super::PersistenceConfig::resolved_state_file)).
    pub fn resolved_timestamp_file(&self, state_file: Option<&std::path::Path>) -> Option<PathBuf> {
        self.timestamp_file.clone().or_else(|| {
            state_file.map(|f| {
                f.parent()
                    .unwrap_or(std::path::Path::new("."))
                    .join("signing-timestamp")
            })
        })
    }
}

impl MavlinkConfig {
    /// Checks endpoints, ids, rates and signing; keys are relative to the
    /// section.
    pub fn validate(&self) -> Result<(), FieldError> {
        if self.endpoints.is_empty() {
            return Err(FieldError::new("endpoints", "needs at least one endpoint"));
        }
        for (i, e) in self.endpoints.iter().enumerate() {
            let scheme = e.split(':').next().unwrap_or("");
            if !matches!(
                scheme,
                "udpin" | "udpout" | "udpbcast" | "tcpin" | "tcpout" | "serial"
            ) {
                return Err(FieldError::new(
                    format!("endpoints[{i}]"),
                    format!("{e:?}: expected udpin:, udpout:, tcpin:, tcpout: or serial:"),
                ));
            }
        }
        if self.system_id == 0 {
            return Err(FieldError::new(
                "system_id",
                "0 is the broadcast id; use 1 to 255",
            ));
        }
        if self.autopilot_component == 0 {
            return Err(FieldError::new("autopilot_component", "must be 1 to 255"));
        }
        check_range(
            "heartbeat_timeout_ms",
            self.heartbeat_timeout_ms as f64,
            500.0,
            60_000.0,
        )?;
        check_range("battery_status_hz", self.battery_status_hz, 0.2, 50.0)?;
        if self.signing.enforce && self.signing.key_file.is_none() {
            return Err(FieldError::new(
                "signing.enforce",
                "enforcing signing needs signing.key_file",
            ));
        }
        Ok(())
    }
}
