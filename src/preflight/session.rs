//! The I/O: connect as a ground station would, learn the autopilot from
//! its HEARTBEAT, download its parameters, time its altitude telemetry and
//! note how its frames are signed; the [`Facts`] the rules judge.
//!
//! - It sends a HEARTBEAT once a second as [`PREFLIGHT_IDENTITY`] (the
//!   monitor's: typed MAV_TYPE_GENERIC, so no autopilot takes it for its
//!   ground station and trips a GCS failsafe when preflight quits); a
//!   `udpin` autopilot (mavlink-router, the fake) replies only to a peer
//!   that has sent it something.
//! - Parameters: PARAM_REQUEST_LIST (asked again while nothing answers,
//!   up to five times),
//!   then, once the list goes quiet, PARAM_REQUEST_READ by index for every
//!   index missing, a batch at a time, until all are in or the time is up.
//!   It never sends PARAM_SET.
//! - In set-point mode it asks for GLOBAL_POSITION_INT at 50 Hz as the
//!   daemon does and measures its interval with the daemon's own
//!   [`AutopilotTracker`] once the parameters are in (a download slows
//!   telemetry down). The rate stays as asked afterwards: the daemon asks
//!   for the same.
//! - Signing: with `[mavlink.signing]` a key, the link verifies with it but
//!   never enforces, so an autopilot that does not sign is seen and
//!   reported rather than unheard.

use std::collections::BTreeMap;
use std::time::Duration;

use mavlink::dialects::common::{MavAutopilot, MavMessage, MavType, PARAM_REQUEST_READ_DATA};
use mavlink::types::CharArray;
use tokio::time::Instant;

use super::rules::{Facts, LinkFacts, ParamValue};
use crate::config::Settings;
use crate::link::endpoint::{EndpointSpec, Link, LinkHandle, LinkOptions, Signing};
use crate::link::ids::Identity;
use crate::link::messages::{
    self, MessageInterval, PARAM_ID_MAX_LEN, ParamId, component_heartbeat,
};
use crate::link::signing::SigningError;
use crate::link::tracker::{ALTITUDE_GAPS, AutopilotTracker, Flavour, TrackerConfig};
use crate::monitor::command::MONITOR_IDENTITY;
use crate::units::Seconds;

/// Who preflight says it is: the monitor's identity (system 254,
/// component 190), a ground-station tool no autopilot mistakes for its
/// ground station.
pub const PREFLIGHT_IDENTITY: Identity = MONITOR_IDENTITY;

/// GLOBAL_POSITION_INT's message id.
const MSG_GLOBAL_POSITION_INT: u32 = 33;
/// The altitude interval the daemon asks for (50 Hz).
const ALTITUDE_INTERVAL: Duration = Duration::from_millis(20);
/// How often the HEARTBEAT goes out.
const HEARTBEAT: Duration = Duration::from_secs(1);
/// How long the parameter stream may pause before the missing ones are
/// asked for one by one (or the list again, if nothing came).
const PARAM_QUIET: Duration = Duration::from_millis(700);
/// PARAM_REQUEST_LISTs sent before an autopilot that answers none is
/// given up on (it may be refusing preflight's frames: signing).
const MAX_LISTS: u32 = 5;
/// Indices asked for at once by PARAM_REQUEST_READ.
const READ_BATCH: usize = 16;
/// PARAM_VALUE's index for a parameter read by name, not in the list.
const NOT_LISTED: u16 = u16::MAX;

/// How long each step may take.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timeouts {
    /// For the autopilot's first HEARTBEAT.
    pub heartbeat: Duration,
    /// For the whole parameter download.
    pub params: Duration,
    /// For the altitude rate after the download.
    pub altitude: Duration,
}

impl Default for Timeouts {
    fn default() -> Self {
        Self {
            heartbeat: Duration::from_secs(10),
            params: Duration::from_secs(60),
            altitude: Duration::from_secs(3),
        }
    }
}

/// Why nothing could be checked.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("cannot open {endpoint}: {reason}")]
    Open { endpoint: String, reason: String },
    #[error("mavlink.signing: {0}")]
    Signing(#[from] SigningError),
    #[error("no autopilot heard on {endpoint} within {seconds} s{detail}")]
    NoAutopilot {
        endpoint: String,
        seconds: f64,
        detail: String,
    },
}

/// Connects to `endpoint`, reads the autopilot and returns what it found.
/// Must run within a tokio runtime with I/O and time enabled.
pub async fn gather(
    settings: &Settings,
    endpoint: &EndpointSpec,
    timeouts: Timeouts,
) -> Result<Facts, SessionError> {
    let sig = &settings.config.mavlink.signing;
    let signing = match &sig.key_file {
        Some(path) => Some(Signing::from_key_file(path, sig.link_id, false)?),
        None => None,
    };
    let options = LinkOptions {
        signing,
        ..LinkOptions::default()
    };
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let (link, supervisor) = Link::spawn(vec![endpoint.clone()], options, async move {
        let _ = stop_rx.await;
    });
    let result = Session::new(settings, endpoint, link, timeouts).run().await;
    let _ = stop_tx.send(());
    let _ = supervisor.await;
    result
}

/// The parameter download's progress.
#[derive(Debug, Default)]
struct Download {
    params: BTreeMap<ParamId, ParamValue>,
    count: Option<u16>,
    /// Which list indices have come.
    seen: Vec<bool>,
    last_at: Option<Instant>,
    /// PARAM_REQUEST_LISTs sent.
    lists: u32,
}

impl Download {
    fn missing(&self) -> Vec<u16> {
        (0..self.seen.len())
            .filter(|&i| !self.seen[i])
            .map(|i| i as u16)
            .collect()
    }

    fn complete(&self) -> bool {
        self.count.is_some() && self.seen.iter().all(|&s| s)
    }

    /// One PARAM_VALUE, its value decoded as the autopilot encodes it
    /// (PX4 copies an integer's bytes into the float).
    fn note(
        &mut self,
        id: Option<ParamId>,
        v: &mavlink::dialects::common::PARAM_VALUE_DATA,
        encoding: messages::ParamEncoding,
    ) {
        self.last_at = Some(Instant::now());
        let value = messages::param_value_decoded(v.param_value, v.param_type, encoding);
        if let Some(id) = id
            && value.is_finite()
        {
            self.params.insert(
                id,
                ParamValue {
                    value,
                    param_type: v.param_type,
                },
            );
        }
        if v.param_index == NOT_LISTED {
            return;
        }
        if self.count != Some(v.param_count) {
            // The first answer, or the table changed (the script started):
            // count again.
            self.count = Some(v.param_count);
            self.seen = vec![false; usize::from(v.param_count)];
        }
        if let Some(s) = self.seen.get_mut(usize::from(v.param_index)) {
            *s = true;
        }
    }
}

struct Session<'a> {
    settings: &'a Settings,
    endpoint: &'a EndpointSpec,
    link: LinkHandle,
    timeouts: Timeouts,
    start: Instant,
    link_facts: LinkFacts,
}

impl<'a> Session<'a> {
    fn new(
        settings: &'a Settings,
        endpoint: &'a EndpointSpec,
        link: LinkHandle,
        timeouts: Timeouts,
    ) -> Self {
        Self {
            settings,
            endpoint,
            link,
            timeouts,
            start: Instant::now(),
            link_facts: LinkFacts::default(),
        }
    }

    fn now(&self) -> Seconds {
        Seconds(self.start.elapsed().as_secs_f64())
    }

    fn send(&self, msg: &MavMessage) {
        self.link.send(&PREFLIGHT_IDENTITY.header(), msg);
    }

    async fn run(mut self) -> Result<Facts, SessionError> {
        let status = self.link.status().into_iter().next();
        if self.endpoint.is_listener() && status.as_ref().is_none_or(|s| s.local_addr.is_none()) {
            return Err(SessionError::Open {
                endpoint: self.endpoint.to_string(),
                reason: status
                    .and_then(|s| s.last_error)
                    .unwrap_or_else(|| "cannot bind".to_string()),
            });
        }
        let beat = component_heartbeat(MavType::MAV_TYPE_GENERIC);
        let mut heartbeat = tokio::time::interval(HEARTBEAT);
        heartbeat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);

        // 1. The autopilot's HEARTBEAT.
        let deadline = self.start + self.timeouts.heartbeat;
        let (autopilot, flavour, mut tracker) = loop {
            let r = tokio::select! {
                _ = heartbeat.tick() => { self.send(&beat); continue; }
                () = tokio::time::sleep_until(deadline) => return Err(self.unheard()),
                r = self.link.recv() => r,
            };
            let Some(r) = r else {
                return Err(self.unheard());
            };
            if let MavMessage::HEARTBEAT(h) = &r.msg
                && h.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
                && h.mavtype != MavType::MAV_TYPE_GCS
            {
                let Some(id) = Identity::of_sender(&r.header) else {
                    continue;
                };
                let flavour = match h.autopilot {
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Flavour::ArduPilot,
                    MavAutopilot::MAV_AUTOPILOT_PX4 => Flavour::Px4,
                    other => Flavour::Other(other),
                };
                let config = TrackerConfig {
                    autopilot: id,
                    ..TrackerConfig::new(id.system)
                };
                let mut tracker = AutopilotTracker::new(config);
                tracker.update(self.now(), &r.header, &r.msg);
                self.note_signing(&r);
                break (id, flavour, tracker);
            }
        };
        tracing::info!(?autopilot, ?flavour, "autopilot heard");

        // 2. Its parameters (and the altitude stream, asked for now).
        let setpoint = self.settings.config.thrust.mode == crate::control::ThrustMode::Setpoint;
        if setpoint {
            self.send(&messages::set_message_interval(
                autopilot,
                MSG_GLOBAL_POSITION_INT,
                MessageInterval::Every(ALTITUDE_INTERVAL),
            ));
        }
        let mut dl = Download::default();
        self.send(&messages::param_request_list(autopilot));
        dl.lists = 1;
        let asked_at = Instant::now();
        let deadline = asked_at + self.timeouts.params;
        while !dl.complete() {
            let quiet_at = dl.last_at.unwrap_or(asked_at) + PARAM_QUIET;
            let r = tokio::select! {
                _ = heartbeat.tick() => { self.send(&beat); continue; }
                () = tokio::time::sleep_until(deadline) => break,
                () = tokio::time::sleep_until(quiet_at) => {
                    if dl.count.is_none() && dl.lists >= MAX_LISTS {
                        break;
                    }
                    self.ask_again(autopilot, &mut dl);
                    continue;
                }
                r = self.link.recv() => r,
            };
            let Some(r) = r else { break };
            if !autopilot.sent(&r.header) {
                continue;
            }
            self.note_signing(&r);
            tracker.update(self.now(), &r.header, &r.msg);
            if let Some((id, v)) = messages::param_value(&r.msg) {
                let encoding = if tracker.flavour() == Some(Flavour::Px4) {
                    messages::ParamEncoding::Bytewise
                } else {
                    messages::ParamEncoding::CCast
                };
                dl.note(id, v, encoding);
            }
        }
        if !dl.complete() {
            tracing::warn!(
                read = dl.params.len(),
                count = ?dl.count,
                "parameter download incomplete"
            );
        }

        // 3. The altitude rate, on intervals from after the download.
        if setpoint {
            let deadline = Instant::now() + self.timeouts.altitude;
            let mut arrivals = 0;
            while arrivals <= ALTITUDE_GAPS {
                let r = tokio::select! {
                    _ = heartbeat.tick() => { self.send(&beat); continue; }
                    () = tokio::time::sleep_until(deadline) => break,
                    r = self.link.recv() => r,
                };
                let Some(r) = r else { break };
                if !autopilot.sent(&r.header) {
                    continue;
                }
                self.note_signing(&r);
                tracker.update(self.now(), &r.header, &r.msg);
                if matches!(r.msg, MavMessage::GLOBAL_POSITION_INT(_)) {
                    arrivals += 1;
                }
            }
            self.link_facts.altitude_measured = true;
            // Fewer than the window after the download: not measured.
            self.link_facts.altitude_period_s = (arrivals > ALTITUDE_GAPS)
                .then(|| tracker.altitude_period())
                .flatten();
        }
        if let Some(s) = self.link.status().into_iter().next() {
            self.link_facts.bad_signature_frames = s.rejected.bad_signature;
        }
        Ok(Facts {
            flavour,
            autopilot,
            params: dl.params,
            param_count: dl.count,
            link: self.link_facts,
        })
    }

    /// The list went quiet: ask for the list again if nothing came, else
    /// for the next batch of missing indices.
    fn ask_again(&self, autopilot: Identity, dl: &mut Download) {
        dl.last_at = Some(Instant::now());
        if dl.count.is_none() {
            dl.lists += 1;
            self.send(&messages::param_request_list(autopilot));
            return;
        }
        for index in dl.missing().into_iter().take(READ_BATCH) {
            self.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: i16::try_from(index).unwrap_or(i16::MAX),
                target_system: autopilot.system.get(),
                target_component: autopilot.component.get(),
                param_id: CharArray::new([0u8; PARAM_ID_MAX_LEN]),
            }));
        }
    }

    fn note_signing(&mut self, r: &crate::link::endpoint::Received) {
        let l = &mut self.link_facts;
        if r.carried_signature {
            l.signed_frames += 1;
        } else {
            l.unsigned_frames += 1;
        }
        if r.signed {
            l.verified_frames += 1;
        }
    }

    /// Nothing heard: say what the link did see.
    fn unheard(&self) -> SessionError {
        let mut detail = String::new();
        if let Some(s) = self.link.status().into_iter().next() {
            let r = s.rejected;
            if r.bad_signature > 0 {
                detail.push_str(&format!(
                    "; {} frames were signed with a key other than mavlink.signing.key_file",
                    r.bad_signature
                ));
            }
            if r.mavlink1 > 0 {
                detail.push_str(&format!(
                    "; {} MAVLink 1 frames (socpilot needs MAVLink 2: SERIALn_PROTOCOL 2)",
                    r.mavlink1
                ));
            }
            if s.frames_in == 0 && detail.is_empty() {
                detail.push_str("; no MAVLink frame arrived at all");
            }
        }
        SessionError::NoAutopilot {
            endpoint: self.endpoint.to_string(),
            seconds: self.timeouts.heartbeat.as_secs_f64(),
            detail,
        }
    }
}
