//! Incoming MAVLink bytes through the daemon, without sockets: the bytes go
//! through an endpoint's own frame reader (framing, MAVLink 1 rejection,
//! signing checks, counts), and every accepted frame through the daemon's
//! own handlers ([`Replay`]), each followed by a control tick, as the
//! daemon's event loop interleaves them. A panic here is a panic the
//! daemon would have on the same bytes.
//!
//! One file for the fuzz target (`fuzz_targets/mavlink.rs`) and the
//! property tests (`tests/`), which include it by path.

use std::future::Future;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Waker};

use mavlink::MavHeader;
use mavlink::dialects::common::MavMessage;
use socpilot::config::Settings;
use socpilot::daemon::replay::Replay;
use socpilot::daemon::service::Observation;
use socpilot::hw::clock::{Clock, MonotonicClock};
use socpilot::link::endpoint::{FrameReader, Rejected, Signing};
use socpilot::link::sign_clock::SigningClock;
use socpilot::link::signing::Verifier;

/// The daemon's handlers behind a frame reader.
pub struct Harness {
    replay: Replay,
    clock: MonotonicClock,
    verifier: Option<(Mutex<Verifier>, Arc<SigningClock>)>,
}

/// What one [`Harness::feed`] did, counted as an endpoint counts.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Fed {
    /// Bytes the frame reader consumed (all of them).
    pub bytes_read: u64,
    /// Frames accepted and handed to the service.
    pub frames_in: u64,
    pub rejected: Rejected,
    /// The COMMAND_LONGs addressed to socpilot and what came of each.
    pub commands: Vec<Observation>,
    /// Control ticks in which the thrust override was engaged.
    pub engaged_ticks: u64,
}

/// Runs a future that never waits (reading from a slice) to its end.
fn ready<F: Future>(f: F) -> F::Output {
    let mut f = std::pin::pin!(f);
    let mut cx = Context::from_waker(Waker::noop());
    loop {
        if let Poll::Ready(v) = f.as_mut().poll(&mut cx) {
            return v;
        }
    }
}

impl Harness {
    /// A daemon on `settings` (as `socpilot run` would start with them),
    /// verifying signatures as `signing` says, on a monotonic clock.
    pub fn new(settings: Settings, signing: Option<Signing>) -> std::io::Result<Self> {
        let clock = MonotonicClock::new();
        let verifier = signing.as_ref().map(|s| Mutex::new(Verifier::new(s)));
        let replay = Replay::new(settings, signing, clock.now())?;
        let verifier = verifier.map(|v| (v, replay.signing_clock()));
        Ok(Self {
            replay,
            clock,
            verifier,
        })
    }

    /// Runs `bytes` through the frame reader and the daemon, as if they
    /// had arrived on one endpoint.
    pub fn feed(&mut self, bytes: &[u8]) -> Fed {
        let mut fed = Fed::default();
        let verifier = self.verifier.as_ref().map(|(v, c)| (v, &**c));
        let mut frames = FrameReader::new(bytes, verifier);
        // A slice ends with UnexpectedEof, the only error it gives.
        while let Ok(verdict) = ready(frames.next()) {
            match verdict {
                Ok(a) => {
                    fed.frames_in += 1;
                    self.replay.message(self.clock.now(), &a.header, &a.msg);
                    self.replay.control_tick(self.clock.now());
                }
                Err(why) => fed.rejected.count(why),
            }
        }
        fed.bytes_read = frames.bytes_read();
        fed.rejected.skipped_bytes = frames.skipped_bytes();
        drop(self.replay.take_sent());
        for o in self.replay.take_observations() {
            match o {
                Observation::Command { .. } => fed.commands.push(o),
                Observation::Tick { engaged: true, .. } => fed.engaged_ticks += 1,
                _ => {}
            }
        }
        fed
    }

    /// Encodes `msg` from `header`'s system and component with the
    /// daemon's own encoder (signed when signing is configured): real
    /// frames for seeds and tests.
    pub fn encode(
        &self,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<Vec<u8>, mavlink::error::MessageWriteError> {
        self.replay.encode(header, msg)
    }

    /// Whether `system` may command socpilot (its own system id or one of
    /// `mavlink.command_systems`).
    pub fn may_command(&self, system: u8) -> bool {
        self.replay.controller().may_command(system.into())
    }
}
