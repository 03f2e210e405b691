//! Who may command socpilot, and a bounded record of who tried anyway.
//!
//! socpilot obeys commands (COMMAND_LONG, COMMAND_INT) addressed to its
//! components only from its own vehicle's system and from the systems in
//! `mavlink.command_systems` (the ground stations). Anything else
//! addressed to it (commands, PARAM_SET and the rest of the parameter
//! protocol, any message with a target) is ignored *silently on the link*:
//! no COMMAND_ACK, not even DENIED, so a stranger learns nothing and a
//! flood of commands cannot make socpilot flood the radio with answers.
//! It is logged instead, the first attempt from each system at once and
//! then a count at most every [`LOG_EVERY_S`], so a flood cannot flood the
//! journal either. Pure: the receive time is passed in.
//!
//! A system id is only as trustworthy as the link: without signing anyone
//! can claim to be the vehicle or the ground station. Enforce signing
//! (`mavlink.signing.enforce`) for the allow-list to mean anything.

use std::collections::HashMap;

use crate::link::ids::SystemId;
use crate::units::Seconds;

/// At most one log line per refused system in this many seconds.
pub const LOG_EVERY_S: f64 = 10.0;

/// At most this many distinct refused systems are tracked (the ids are a
/// byte, so this only bounds the map's growth in principle).
const MAX_TRACKED: usize = 256;

/// The command allow-list.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CommandPolicy {
    own: SystemId,
    allowed: Vec<u8>,
}

impl CommandPolicy {
    /// The vehicle's own system plus `allowed`.
    pub fn new(own: SystemId, allowed: &[u8]) -> Self {
        Self {
            own,
            allowed: allowed.to_vec(),
        }
    }

    /// Whether a message from `system` may command socpilot.
    pub fn allows(&self, system: u32) -> bool {
        u8::try_from(system).is_ok_and(|s| s == self.own.get() || self.allowed.contains(&s))
    }
}

/// A log line to write about refused messages from one system.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RefusalReport {
    pub system: u32,
    pub component: u8,
    /// The latest refused message's name (COMMAND_LONG, PARAM_SET...).
    pub message: &'static str,
    /// Refused since the last report from this system (this one included).
    pub since_last: u64,
    /// Refused from this system in all.
    pub total: u64,
}

#[derive(Debug, Clone, Copy)]
struct Tally {
    since_last: u64,
    total: u64,
    last_report: f64,
}

/// Counts refused messages per sending system and decides when to log.
#[derive(Debug, Clone, Default)]
pub struct Refusals {
    tallies: HashMap<u32, Tally>,
    total: u64,
}

impl Refusals {
    /// Notes one refused message; returns a report when one is due: the
    /// first from a system, then at most every [`LOG_EVERY_S`].
    pub fn note(
        &mut self,
        now: Seconds,
        system: u32,
        component: u8,
        message: &'static str,
    ) -> Option<RefusalReport> {
        self.total += 1;
        if !self.tallies.contains_key(&system) && self.tallies.len() >= MAX_TRACKED {
            return None;
        }
        let t = self.tallies.entry(system).or_insert(Tally {
            since_last: 0,
            total: 0,
            last_report: f64::NEG_INFINITY,
        });
        t.since_last += 1;
        t.total += 1;
        if now.0 - t.last_report < LOG_EVERY_S {
            return None;
        }
        let report = RefusalReport {
            system,
            component,
            message,
            since_last: t.since_last,
            total: t.total,
        };
        t.since_last = 0;
        t.last_report = now.0;
        Some(report)
    }

    /// All refused messages so far.
    pub fn total(&self) -> u64 {
        self.total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_own_system_and_the_listed_ones_may_command() {
        let p = CommandPolicy::new(SystemId(1), &[255, 200]);
        assert!(p.allows(1) && p.allows(255) && p.allows(200));
        for other in [0, 2, 42, 254, 256, 1 + 256, u32::MAX] {
            assert!(!p.allows(other), "{other}");
        }
        assert!(!CommandPolicy::new(SystemId(1), &[]).allows(255));
    }

    #[test]
    fn a_flood_gives_one_line_per_system_per_interval_with_the_count() {
        let mut r = Refusals::default();
        let first = r.note(Seconds(0.0), 42, 190, "COMMAND_LONG").unwrap();
        assert_eq!((first.since_last, first.total), (1, 1));
        // 10 000 a second for 9.9 s: silent.
        let mut t = 0.0;
        for _ in 0..99_000 {
            t += 1e-4;
            assert!(r.note(Seconds(t), 42, 190, "COMMAND_LONG").is_none());
        }
        // Another system is reported at once.
        assert!(r.note(Seconds(t), 7, 1, "PARAM_SET").is_some());
        let next = r.note(Seconds(10.0), 42, 190, "COMMAND_INT").unwrap();
        assert_eq!((next.since_last, next.total), (99_001, 99_002));
        assert_eq!(next.message, "COMMAND_INT");
        assert_eq!(r.total(), 99_003);
    }
}
