//! Incoming MAVLink bytes through the daemon: an endpoint's frame reader
//! (framing, MAVLink 1 rejection, signing checks, counts) and the service's
//! message handlers with a control tick after each frame
//! (`fuzz/harness.rs`, on `socpilot::daemon::replay::Replay`).
//!
//! The first byte picks the configuration (thrust mode, sensor source,
//! signing); the rest is the byte stream. Besides "no panic", every run
//! checks that the counts add up and that no command was acted on from a
//! system that may not command socpilot.

#![no_main]

use std::sync::LazyLock;

use libfuzzer_sys::fuzz_target;

// Shared with the property tests, which also use its encoder.
#[allow(dead_code)]
#[path = "../harness.rs"]
mod harness;
use harness::Harness;
use socpilot::config::{Config, Settings};
use socpilot::control::ThrustMode;
use socpilot::config::SensorSource;
use socpilot::daemon::service::Observation;
use socpilot::link::endpoint::Signing;

static SHIPPED: LazyLock<Settings> = LazyLock::new(|| {
    Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../config/socpilot.toml").as_ref())
        .expect("the shipped configuration is valid")
});

/// The signing key of the seed corpus's signed frames.
pub const KEY: [u8; 32] = [0x5a; 32];

fuzz_target!(|data: &[u8]| {
    let Some((&select, bytes)) = data.split_first() else {
        return;
    };
    let mut settings = SHIPPED.clone();
    settings.config.thrust.mode = match select & 0b11 {
        0 => ThrustMode::Off,
        1 => ThrustMode::Setpoint,
        2 => ThrustMode::Feedforward,
        _ => ThrustMode::Rc,
    };
    settings.config.sensor.source = if select & 0b100 != 0 {
        SensorSource::Sim
    } else {
        SensorSource::Mavlink
    };
    let signing = match (select >> 3) & 0b11 {
        0 => None,
        s => Some(Signing {
            key: KEY,
            link_id: 1,
            enforce: s != 1,
        }),
    };
    let mut harness = Harness::new(settings, signing).expect("a current-thread runtime");
    let fed = harness.feed(bytes);
    assert_eq!(fed.bytes_read, bytes.len() as u64, "every byte read");
    assert!(fed.rejected.skipped_bytes <= fed.bytes_read);
    // A MAVLink 2 frame is at least 12 bytes, a MAVLink 1 frame 8.
    assert!((fed.frames_in + fed.rejected.frames()) * 8 <= fed.bytes_read);
    for c in &fed.commands {
        if let Observation::Command {
            from,
            result: Some(_),
            ..
        } = c
        {
            let system = u8::try_from(from.system_id).expect("a MAVLink system id is a byte");
            assert!(harness.may_command(system), "command acted on: {c:?}");
        }
    }
});
