//! MAVLink system and component ids as distinct types.
//!
//! A MAVLink message names two ids side by side (sender system and
//! component, or target system and component), both small integers; passing
//! them positionally invites swapping them. Here they are newtypes, and a
//! pair always travels as an [`Identity`] with named fields.

use mavlink::MavHeader;
use mavlink::Message;
use serde::{Deserialize, Serialize};

/// A MAVLink system id: one vehicle, ground station or other node. A
/// companion computer shares its vehicle's system id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct SystemId(pub u8);

impl SystemId {
    /// 0 as a *target* addresses every system; never a valid sender.
    pub const BROADCAST: Self = Self(0);
    /// The conventional ground-station system id (ArduPilot's `SYSID_MYGCS`
    /// default), from which ArduPilot accepts RC overrides.
    pub const GCS: Self = Self(255);

    /// The bare id.
    pub const fn get(self) -> u8 {
        self.0
    }

    /// Whether a message targeting `target` (a wire value, 0 = everyone) is
    /// meant for this system.
    pub fn is_targeted_by(self, target: u8) -> bool {
        target == 0 || target == self.0
    }
}

impl std::fmt::Display for SystemId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "system {}", self.0)
    }
}

/// A MAVLink component id within a system (MAV_COMPONENT).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ComponentId(pub u8);

impl ComponentId {
    /// MAV_COMP_ID_ALL: as a *target*, every component of the system.
    pub const ALL: Self = Self(0);
    /// MAV_COMP_ID_AUTOPILOT1: the flight controller.
    pub const AUTOPILOT: Self = Self(1);
    /// MAV_COMP_ID_BATTERY: a smart battery that reports for itself; socpilot
    /// sends its BATTERY_STATUS from this component.
    pub const BATTERY: Self = Self(180);
    /// MAV_COMP_ID_MISSIONPLANNER: the usual ground-station component.
    pub const MISSION_PLANNER: Self = Self(190);
    /// MAV_COMP_ID_ONBOARD_COMPUTER: the companion computer socpilot runs on.
    pub const ONBOARD_COMPUTER: Self = Self(191);

    /// The bare id.
    pub const fn get(self) -> u8 {
        self.0
    }

    /// Whether a message targeting `target` (a wire value, 0 = every
    /// component) is meant for this component.
    pub fn is_targeted_by(self, target: u8) -> bool {
        target == 0 || target == self.0
    }
}

impl std::fmt::Display for ComponentId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "component {}", self.0)
    }
}

/// A MAVLink node: who sends a message, or whom it is addressed to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Identity {
    pub system: SystemId,
    pub component: ComponentId,
}

impl Identity {
    /// A node by its two ids, named so they cannot be swapped.
    pub const fn new(system: SystemId, component: ComponentId) -> Self {
        Self { system, component }
    }

    /// The header to send this node's messages with. Every header socpilot
    /// builds comes from here: `MavHeader::default()` is system 255 /
    /// component 0, which would impersonate a ground station. The sequence
    /// is left 0; rust-mavlink's connections number the frames themselves.
    pub const fn header(self) -> MavHeader {
        MavHeader {
            system_id: self.system.0 as u32,
            component_id: self.component.0,
            sequence: 0,
        }
    }

    /// The sender of a received frame; `None` for a MAVLink 2 system id above
    /// 255, which no node on a MAVLink 1-compatible network can have.
    pub fn of_sender(header: &MavHeader) -> Option<Self> {
        let system = u8::try_from(header.system_id).ok()?;
        Some(Self::new(
            SystemId(system),
            ComponentId(header.component_id),
        ))
    }

    /// Whether `header` was sent by this node.
    pub fn sent(self, header: &MavHeader) -> bool {
        Self::of_sender(header) == Some(self)
    }

    /// Whether `msg` is meant for this node: it carries no target, or its
    /// target system and component are this node's or broadcast (0). A
    /// message with a target system but no target component (SET_MODE)
    /// needs only the system to match.
    pub fn is_addressed_by<M: Message>(self, msg: &M) -> bool {
        msg.target_system_id()
            .is_none_or(|t| self.system.is_targeted_by(t))
            && msg
                .target_component_id()
                .is_none_or(|t| self.component.is_targeted_by(t))
    }
}

impl std::fmt::Display for Identity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.system.0, self.component.0)
    }
}

#[cfg(test)]
#[allow(deprecated)] // SET_MODE_DATA
mod tests {
    use super::*;
    use mavlink::dialects::common::{
        HEARTBEAT_DATA, MavMessage, PARAM_REQUEST_LIST_DATA, SET_MODE_DATA,
    };

    const AP: Identity = Identity::new(SystemId(7), ComponentId::AUTOPILOT);

    #[test]
    fn header_carries_both_ids_explicitly() {
        let h = Identity::new(SystemId(7), ComponentId::ONBOARD_COMPUTER).header();
        assert_eq!((h.system_id, h.component_id), (7, 191));
        assert!(Identity::new(SystemId(7), ComponentId::ONBOARD_COMPUTER).sent(&h));
        assert!(!AP.sent(&h));
    }

    #[test]
    fn sender_above_255_has_no_identity() {
        let h = MavHeader {
            system_id: 300,
            component_id: 1,
            sequence: 0,
        };
        assert_eq!(Identity::of_sender(&h), None);
    }

    #[test]
    fn addressing_honours_broadcast_and_exact_targets() {
        let list = |system, component| {
            MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: system,
                target_component: component,
            })
        };
        assert!(AP.is_addressed_by(&list(7, 1)));
        assert!(AP.is_addressed_by(&list(0, 0)));
        assert!(AP.is_addressed_by(&list(7, 0)));
        assert!(!AP.is_addressed_by(&list(8, 1)));
        assert!(!AP.is_addressed_by(&list(7, 191)));
        // No target at all: for everyone.
        assert!(AP.is_addressed_by(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())));
        // Target system only.
        let set_mode = |system| {
            MavMessage::SET_MODE(SET_MODE_DATA {
                target_system: system,
                ..SET_MODE_DATA::default()
            })
        };
        assert!(AP.is_addressed_by(&set_mode(7)));
        assert!(!AP.is_addressed_by(&set_mode(9)));
    }

    #[test]
    fn ids_serialise_as_bare_numbers() {
        let id: Identity = toml::from_str("system = 3\ncomponent = 191").unwrap();
        assert_eq!(
            id,
            Identity::new(SystemId(3), ComponentId::ONBOARD_COMPUTER)
        );
        assert_eq!(id.to_string(), "3/191");
    }
}
