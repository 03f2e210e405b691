//! The supervisor: [`Link::spawn`] starts one task per endpoint, which
//! opens its transport, runs sessions on it and reopens it with back-off;
//! [`LinkHandle`] and [`LinkSender`] are the daemon's side of it.

use std::collections::HashMap;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, Message, write_v2_msg};
use tokio::net::TcpStream;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use tokio::time::Instant;

use super::backoff::Backoff;
use super::lock;
use super::options::{LinkOptions, Reception, Signing};
use super::queue::{Frame, Offer, OutQueue};
use super::session::{Ended, session};
use super::spec::EndpointSpec;
use super::status::{EndpointId, EndpointStatus, LinkState, Received};
use super::transport::{Bound, BoundSocket, open};
use crate::link::sign_clock::{SigningClock, system_wall_clock};
use crate::link::signing::{Verifier, sign_frame};

/// Frames from all endpoints wait here for [`LinkHandle::recv`]; a reader
/// that finds it full waits (back-pressure on that endpoint only).
const RECV_QUEUE: usize = 1024;

/// Starts MAVLink endpoints; see the module docs.
pub struct Link;

impl Link {
    /// Starts one task per endpoint and returns the handle to use them and
    /// the supervising task, which completes once `shutdown` has completed
    /// and every endpoint has flushed its queue (for at most 0.5 s) and
    /// closed. `udpin` and `tcpin` addresses are bound before this returns,
    /// so [`LinkHandle::local_addr`] is known at once and a busy port shows
    /// up in the status straight away (it is retried like any failure).
    /// Must be called within a tokio runtime with I/O and time enabled.
    /// Out-of-range options are clamped (see [`LinkOptions`]).
    pub fn spawn(
        specs: Vec<EndpointSpec>,
        options: LinkOptions,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> (LinkHandle, JoinHandle<()>) {
        let endpoints = specs.into_iter().map(|spec| (spec, None)).collect();
        Self::spawn_with(endpoints, options, Reception::default(), shutdown)
    }

    /// As [`spawn`](Self::spawn), for the crate's own peers: a listener may
    /// come with the socket its caller bound already (which the link then
    /// keeps, as it keeps its own), and reception may be relaxed as
    /// [`Reception`] says.
    /// The fake autopilot runs its traffic through here.
    pub(crate) fn spawn_with(
        specs: Vec<(EndpointSpec, Option<BoundSocket>)>,
        options: LinkOptions,
        reception: Reception,
        shutdown: impl Future<Output = ()> + Send + 'static,
    ) -> (LinkHandle, JoinHandle<()>) {
        let reconnect_min = options.reconnect_min.max(Duration::from_millis(1));
        let reconnect_max = options.reconnect_max.max(reconnect_min);
        let capacity = options.send_queue.max(1);
        let signing = options.signing.clone();

        let (in_tx, in_rx) = mpsc::channel(RECV_QUEUE);
        let (stop_tx, stop_rx) = watch::channel(false);
        let mut endpoints = Vec::with_capacity(specs.len());
        let mut starts = Vec::with_capacity(specs.len());
        for (i, (spec, socket)) in specs.into_iter().enumerate() {
            let id = EndpointId(i);
            let mut status = EndpointStatus::new(id, spec.clone());
            let bound = Bound::bind_now(&spec, socket, &mut status);
            let (status_tx, _) = watch::channel(status);
            endpoints.push(EndpointShared {
                spec,
                status: status_tx,
                queue: OutQueue::new(capacity),
            });
            starts.push((id, bound));
        }
        let shared = Arc::new(Shared {
            endpoints,
            signer: signing.as_ref().map(|s| Signer {
                setup: s.clone(),
                clock: options
                    .signing_clock
                    .clone()
                    .unwrap_or_else(|| Arc::new(SigningClock::in_memory(system_wall_clock()))),
            }),
            sequences: Mutex::new(HashMap::new()),
            udp_peer_systems: options.udp_peer_systems.clone(),
            reception,
        });
        let mut tasks = Vec::with_capacity(starts.len());
        for (id, bound) in starts {
            let ctx = EndpointCtx {
                id,
                shared: shared.clone(),
                verifier: signing.as_ref().map(|s| Mutex::new(Verifier::new(s))),
                reconnect_min,
                reconnect_max,
            };
            tasks.push(tokio::spawn(endpoint_task(
                ctx,
                bound,
                in_tx.clone(),
                stop_rx.clone(),
            )));
        }
        drop(in_tx);
        let supervisor = tokio::spawn(async move {
            shutdown.await;
            let _ = stop_tx.send(true);
            for t in tasks {
                if let Err(e) = t.await {
                    tracing::error!("a MAVLink endpoint task ended abnormally: {e}");
                }
            }
        });
        let handle = LinkHandle {
            sender: LinkSender { shared },
            rx: in_rx,
        };
        (handle, supervisor)
    }
}

/// The daemon's side of a running link: send, receive, status. Its
/// [`LinkSender`] half can be cloned into other tasks.
pub struct LinkHandle {
    sender: LinkSender,
    rx: mpsc::Receiver<Received>,
}

impl LinkHandle {
    /// The next frame from any endpoint; `None` once the link has shut
    /// down (or has no endpoints).
    pub async fn recv(&mut self) -> Option<Received> {
        self.rx.recv().await
    }

    /// A cloneable handle for sending and status, for other tasks.
    pub fn sender(&self) -> LinkSender {
        self.sender.clone()
    }

    /// See [`LinkSender::send`].
    pub fn send(&self, header: &MavHeader, msg: &MavMessage) -> usize {
        self.sender.send(header, msg)
    }

    /// See [`LinkSender::status`].
    pub fn status(&self) -> Vec<EndpointStatus> {
        self.sender.status()
    }

    /// See [`LinkSender::local_addr`].
    pub fn local_addr(&self, endpoint: EndpointId) -> Option<SocketAddr> {
        self.sender.local_addr(endpoint)
    }

    /// See [`LinkSender::wait_status`].
    pub async fn wait_status(
        &self,
        endpoint: EndpointId,
        f: impl FnMut(&EndpointStatus) -> bool,
    ) -> Option<EndpointStatus> {
        self.sender.wait_status(endpoint, f).await
    }
}

/// Sending half of a link; cheap to clone.
#[derive(Clone)]
pub struct LinkSender {
    shared: Arc<Shared>,
}

impl LinkSender {
    /// Encodes `msg` as one MAVLink 2 frame from `header`'s system and
    /// component (signed when signing is configured) and queues it for every
    /// endpoint that can send now. Never blocks and never fails: a full
    /// queue drops its oldest frame, an endpoint that cannot send skips it,
    /// both counted in its status. Returns how many endpoints took it.
    /// The sequence number is assigned here, per sending system and
    /// component, so a ground station's loss statistics stay right when
    /// several components share the link (`header.sequence` is ignored).
    pub fn send(&self, header: &MavHeader, msg: &MavMessage) -> usize {
        let frame = match self.shared.encode(header, msg) {
            Ok(f) => f,
            Err(e) => {
                tracing::error!("cannot encode MAVLink message {}: {e}", msg.message_name());
                return 0;
            }
        };
        let mut taken = 0;
        for ep in &self.shared.endpoints {
            match ep.queue.offer(&frame) {
                Offer::Queued => taken += 1,
                Offer::Overflowed => {
                    taken += 1;
                    ep.status.send_modify(|s| s.dropped += 1);
                }
                Offer::Offline => ep.status.send_modify(|s| s.skipped_offline += 1),
            }
        }
        taken
    }

    /// The frame [`send`](Self::send) would queue for `msg`, taking the
    /// next sequence number and signed when signing is configured: the
    /// daemon's own bytes, for tests and fuzz seeds.
    pub fn encode(
        &self,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<Vec<u8>, mavlink::error::MessageWriteError> {
        self.shared.encode(header, msg).map(|f| f.to_vec())
    }

    /// A snapshot of every endpoint's status, in the order given.
    pub fn status(&self) -> Vec<EndpointStatus> {
        self.shared
            .endpoints
            .iter()
            .map(|e| e.status.borrow().clone())
            .collect()
    }

    /// The bound address of a `udpin` or `tcpin` endpoint (its real port
    /// when the string said 0).
    pub fn local_addr(&self, endpoint: EndpointId) -> Option<SocketAddr> {
        self.shared
            .endpoints
            .get(endpoint.0)
            .and_then(|e| e.status.borrow().local_addr)
    }

    /// A receiver of one endpoint's status, notified on every change.
    pub fn watch_status(&self, endpoint: EndpointId) -> Option<watch::Receiver<EndpointStatus>> {
        self.shared
            .endpoints
            .get(endpoint.0)
            .map(|e| e.status.subscribe())
    }

    /// Waits until `f` holds for the endpoint's status and returns it; `None`
    /// for an unknown endpoint. Wrap it in a timeout.
    pub async fn wait_status(
        &self,
        endpoint: EndpointId,
        f: impl FnMut(&EndpointStatus) -> bool,
    ) -> Option<EndpointStatus> {
        let mut rx = self.watch_status(endpoint)?;
        rx.wait_for(f).await.ok().map(|s| s.clone())
    }
}

/// The link's signing: the key and link id, and the one clock all its
/// frames' timestamps come from and its verifiers judge by.
pub(super) struct Signer {
    pub(super) setup: Signing,
    pub(super) clock: Arc<SigningClock>,
}

/// What the endpoints' tasks and the senders share.
pub(super) struct Shared {
    pub(super) endpoints: Vec<EndpointShared>,
    /// Signs outgoing frames; one for the link, so the signature timestamps
    /// of all frames increase together.
    pub(super) signer: Option<Signer>,
    /// The next sequence number per (system, component).
    pub(super) sequences: Mutex<HashMap<(u32, u8), u8>>,
    /// See [`LinkOptions::udp_peer_systems`].
    pub(super) udp_peer_systems: Option<Vec<u8>>,
    /// See [`Reception`].
    pub(super) reception: Reception,
}

impl Shared {
    /// One MAVLink 2 frame for `msg`, with the next sequence number of its
    /// sender, signed when signing is configured.
    pub(super) fn encode(
        &self,
        header: &MavHeader,
        msg: &MavMessage,
    ) -> Result<Frame, mavlink::error::MessageWriteError> {
        let sequence = {
            let mut seqs = lock(&self.sequences);
            let next = seqs
                .entry((header.system_id, header.component_id))
                .or_insert(0);
            let s = *next;
            *next = next.wrapping_add(1);
            s
        };
        let header = MavHeader {
            sequence,
            ..*header
        };
        match &self.signer {
            Some(signer) => {
                let mut raw = MAVLinkV2MessageRaw::new();
                raw.serialize_message_for_signing(header, msg);
                let ts = signer.clock.next();
                sign_frame(&mut raw, &signer.setup.key, signer.setup.link_id, ts);
                Ok(Arc::from(raw.raw_bytes()))
            }
            None => {
                let mut buf = Vec::with_capacity(64);
                write_v2_msg(&mut buf, header, msg)?;
                Ok(buf.into())
            }
        }
    }
}

/// One endpoint's part of [`Shared`].
pub(super) struct EndpointShared {
    spec: EndpointSpec,
    status: watch::Sender<EndpointStatus>,
    queue: OutQueue,
}

/// What one endpoint's task works with.
pub(super) struct EndpointCtx {
    pub(super) id: EndpointId,
    pub(super) shared: Arc<Shared>,
    /// Verifies incoming signatures; one per endpoint, so the same frame
    /// arriving over two redundant links is not taken for a replay.
    pub(super) verifier: Option<Mutex<Verifier>>,
    pub(super) reconnect_min: Duration,
    pub(super) reconnect_max: Duration,
}

impl EndpointCtx {
    fn ep(&self) -> &EndpointShared {
        &self.shared.endpoints[self.id.0]
    }

    pub(super) fn spec(&self) -> &EndpointSpec {
        &self.ep().spec
    }

    /// Updates the endpoint's status (watchers are notified).
    pub(super) fn status(&self, f: impl FnOnce(&mut EndpointStatus)) {
        self.ep().status.send_modify(f);
    }

    pub(super) fn queue(&self) -> &OutQueue {
        &self.ep().queue
    }
}

/// Completes once the link is told to stop.
pub(super) async fn stopped(stop: &mut watch::Receiver<bool>) {
    // A dropped sender also means stop.
    let _ = stop.wait_for(|s| *s).await;
}

async fn endpoint_task(
    ctx: EndpointCtx,
    mut bound: Bound,
    inbound: mpsc::Sender<Received>,
    mut stop: watch::Receiver<bool>,
) {
    let spec = ctx.spec().clone();
    let id = ctx.id;
    let mut backoff = Backoff::new(ctx.reconnect_min, ctx.reconnect_max);
    let mut pending: Option<(TcpStream, SocketAddr)> = None;
    // The error of the current failure streak, logged once at warn level.
    let mut streak: Option<String> = None;
    let mut failed_in_streak: u64 = 0;
    loop {
        if *stop.borrow() {
            break;
        }
        ctx.status(|s| {
            s.state = if spec.is_listener() {
                LinkState::AwaitingPeer
            } else {
                LinkState::Connecting
            };
            s.peer = None;
        });
        let opened = tokio::select! {
            r = open(&ctx, &mut bound, &mut pending) => r,
            () = stopped(&mut stop) => break,
        };
        let why = match opened {
            Ok(opened) => {
                let started = Instant::now();
                let peer = opened.peer();
                let can_send = !matches!(spec, EndpointSpec::UdpIn(_));
                if can_send {
                    ctx.queue().open();
                }
                ctx.status(|s| {
                    s.connects += 1;
                    s.reconnects = s.connects - 1;
                    s.peer = peer;
                    s.state = if can_send {
                        LinkState::Connected
                    } else {
                        LinkState::AwaitingPeer
                    };
                });
                if streak.take().is_some() {
                    tracing::info!(endpoint = %spec, "MAVLink {id} open again after {failed_in_streak} failures");
                } else {
                    tracing::info!(endpoint = %spec, peer = ?peer, "MAVLink {id} open");
                }
                failed_in_streak = 0;
                let ended = session(&ctx, opened, bound.tcp_listener(), &inbound, &stop).await;
                let discarded = ctx.queue().close();
                if discarded > 0 {
                    ctx.status(|s| s.dropped += discarded as u64);
                }
                match ended {
                    Ended::Stopped => break,
                    Ended::Replaced(stream, addr) => {
                        tracing::info!(endpoint = %spec, %addr, "MAVLink {id}: a new TCP client replaces the current one");
                        pending = Some((stream, addr));
                        continue;
                    }
                    Ended::Lost(why) => {
                        if started.elapsed() >= ctx.reconnect_max {
                            backoff.reset();
                        }
                        format!("link lost: {why}")
                    }
                }
            }
            Err(e) => format!("cannot open: {e}"),
        };
        let delay = backoff.take();
        failed_in_streak += 1;
        if streak.as_deref() != Some(why.as_str()) {
            tracing::warn!(endpoint = %spec, "MAVLink {id}: {why}; retrying in {delay:?}");
        } else {
            tracing::debug!(endpoint = %spec, "MAVLink {id}: {why}; retrying in {delay:?}");
        }
        ctx.status(|s| {
            s.failures += 1;
            s.last_error = Some(why.clone());
            s.state = LinkState::Backoff(delay);
            s.peer = None;
        });
        streak = Some(why);
        tokio::select! {
            () = tokio::time::sleep(delay) => {}
            () = stopped(&mut stop) => break,
        }
    }
    ctx.queue().close();
    ctx.status(|s| {
        s.state = LinkState::Stopped;
        s.peer = None;
    });
    tracing::debug!(endpoint = %spec, "MAVLink {id} stopped");
}

/// A link with no endpoints, to encode frames in tests.
#[cfg(test)]
impl Shared {
    pub(super) fn without_endpoints(signer: Option<Signer>) -> Self {
        Self {
            endpoints: Vec::new(),
            signer,
            sequences: Mutex::new(HashMap::new()),
            udp_peer_systems: None,
            reception: Reception::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_frames::{decode, heartbeat};
    use super::*;
    use mavlink::MavlinkVersion;

    #[test]
    fn sequences_count_per_component_and_frames_are_mavlink2() {
        let shared = Shared::without_endpoints(None);
        let h = |c| MavHeader {
            system_id: 7,
            component_id: c,
            sequence: 99,
        };
        let seq = |f: Frame| decode(&f).sequence();
        assert_eq!(seq(shared.encode(&h(191), &heartbeat()).unwrap()), 0);
        assert_eq!(seq(shared.encode(&h(191), &heartbeat()).unwrap()), 1);
        assert_eq!(seq(shared.encode(&h(180), &heartbeat()).unwrap()), 0);
        let raw = decode(&shared.encode(&h(180), &heartbeat()).unwrap());
        assert_eq!(raw.version(), MavlinkVersion::V2);
        assert_eq!((raw.system_id(), raw.component_id()), (7, 180));
    }
}
