//! The daemon's own handlers without sockets, threads or a clock: the
//! service exactly as [`run_in`](super::service::run_in) builds it, on a
//! link with no endpoints, with the time of every input given by the
//! caller. What it would send is kept for the caller to read.
//!
//! For running recorded inputs through the daemon's code (the check that
//! the lockstep simulator and the daemon decide alike, fuzz targets and
//! property tests: a panic here is a panic the daemon would have on the
//! same input). It keeps no state file.

use mavlink::MavHeader;
use mavlink::dialects::common::MavMessage;
use tokio::sync::mpsc;

use super::service::{Observation, Service};
use crate::config::Settings;
use crate::controller::Controller;
use crate::link::endpoint::{Link, LinkOptions, Signing};
use crate::link::sign_clock::SigningClock;
use crate::sample::Sample;
use crate::units::Seconds;

/// The daemon's handlers, driven by hand.
pub struct Replay {
    runtime: tokio::runtime::Runtime,
    svc: Service,
    signing_clock: std::sync::Arc<SigningClock>,
    observations: mpsc::UnboundedReceiver<Observation>,
}

impl Replay {
    /// A service on `settings` (as `socpilot run` would start with them)
    /// starting at `now`, signing what it sends as `signing` says.
    pub fn new(
        settings: Settings,
        signing: Option<Signing>,
        now: Seconds,
    ) -> std::io::Result<Self> {
        let runtime = tokio::runtime::Builder::new_current_thread().build()?;
        let _entered = runtime.enter();
        // The link's own kind of signing clock, in memory: no files.
        let clock = std::sync::Arc::new(SigningClock::in_memory(
            crate::link::sign_clock::system_wall_clock(),
        ));
        let (link, _supervisor) = Link::spawn(
            Vec::new(),
            LinkOptions {
                signing,
                signing_clock: Some(clock.clone()),
                ..LinkOptions::default()
            },
            std::future::pending(),
        );
        let (tx, observations) = mpsc::unbounded_channel();
        let mut svc = Service::new(settings, now, link, Some(tx), None);
        svc.tap();
        Ok(Self {
            runtime,
            svc,
            signing_clock: clock,
            observations,
        })
    }

    /// A sample from the sampler.
    pub fn sample(&mut self, sample: &Sample) {
        self.svc.on_sample(sample);
    }

    /// A message received at `now`.
    pub fn message(&mut self, now: Seconds, header: &MavHeader, msg: &MavMessage) {
        let _entered = self.runtime.enter();
        self.svc.on_message(now, header, msg);
    }

    /// The control timer at `now`.
    pub fn control_tick(&mut self, now: Seconds) {
        let _entered = self.runtime.enter();
        self.svc.control_tick(now);
    }

    /// The BATTERY_STATUS timer at `now`.
    pub fn battery_status(&mut self, now: Seconds) {
        let _entered = self.runtime.enter();
        self.svc.send_battery_status(now);
    }

    /// The controller core inside.
    pub fn controller(&self) -> &Controller {
        self.svc.core()
    }

    /// The controller core inside, to set what a caller sets (an altitude
    /// target, its own engagement gate).
    pub fn controller_mut(&mut self) -> &mut Controller {
        self.svc.core_mut()
    }

    /// What the service sent since the last call, with the headers it
    /// sent them with.
    pub fn take_sent(&mut self) -> Vec<(MavHeader, MavMessage)> {
        self.svc.take_tapped()
    }

    /// What the service told its observer since the last call.
    pub fn take_observations(&mut self) -> Vec<Observation> {
        let mut v = Vec::new();
        while let Ok(o) = self.observations.try_recv() {
            v.push(o);
        }
        v
    }

    /// The signing clock the service signs with, for a verifier that
    /// checks incoming frames against the same time.
    pub fn signing_clock(&self) -> std::sync::Arc<SigningClock> {
        self.signing_clock.clone()
    }

    /// Encodes `msg` from `header`'s system and component with the
    /// service's own encoder (signed when signing is configured): real
    /// frames for seeds and tests.
    pub fn encode(
        &self,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<Vec<u8>, mavlink::error::MessageWriteError> {
        self.svc.link().sender().encode(header, msg)
    }
}
