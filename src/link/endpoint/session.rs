//! One session: an open transport, read and written until it fails, a
//! newer TCP client arrives, or the link stops.

use std::io;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::{mpsc, watch};
use tokio::time::Instant;

use super::frames::{Accepted, FrameReader};
use super::lock;
use super::spec::EndpointSpec;
use super::status::{LinkState, Received};
use super::supervisor::{EndpointCtx, stopped};
use super::transport::{Opened, UdpRecv, is_transient_udp};

/// A stream write that takes longer than this means a stalled peer: the
/// link is treated as lost and reopened.
const WRITE_STALL: Duration = Duration::from_secs(5);
/// At shutdown, how long queued frames (an override release, a last
/// STATUSTEXT) may take to go out.
const FLUSH_GRACE: Duration = Duration::from_millis(500);

/// Why a session ended.
pub(super) enum Ended {
    Stopped,
    Lost(String),
    /// A newer TCP client arrived (tcpin): serve it instead.
    Replaced(TcpStream, SocketAddr),
}

/// How the writer reaches the peer.
enum Tx {
    Udp {
        socket: Arc<UdpSocket>,
        connected: bool,
    },
    Stream(Box<dyn AsyncWrite + Unpin + Send>),
}

/// Runs an open transport until it fails, a newer TCP client arrives, or
/// the link stops (after flushing the queue).
pub(super) async fn session(
    ctx: &EndpointCtx,
    opened: Opened,
    listener: Option<&TcpListener>,
    inbound: &mpsc::Sender<Received>,
    stop: &watch::Receiver<bool>,
) -> Ended {
    let mut stop_writer = stop.clone();
    let mut stop_grace = stop.clone();
    let stop_read = stop.clone();
    let is_udp_in = matches!(ctx.spec(), EndpointSpec::UdpIn(_));
    // For UDP: the sender of the latest datagram (read side) and the reply
    // address (write side).
    let src = Arc::new(Mutex::new(None));
    let dest = Mutex::new(None::<SocketAddr>);
    let (read, mut tx): (Box<dyn AsyncRead + Unpin + Send>, Tx) = match opened {
        Opened::Udp {
            socket,
            peer,
            connected,
        } => {
            *lock(&dest) = peer;
            (
                Box::new(UdpRecv {
                    socket: socket.clone(),
                    src: src.clone(),
                }),
                Tx::Udp { socket, connected },
            )
        }
        Opened::Stream { read, write, .. } => (read, Tx::Stream(write)),
    };
    let enforcing = ctx.shared.signer.as_ref().is_some_and(|s| s.setup.enforce);
    let mut frames = FrameReader::new(
        read,
        ctx.verifier
            .as_ref()
            .zip(ctx.shared.signer.as_ref().map(|s| &*s.clock)),
    )
    .accepting_mavlink1(ctx.shared.reception.mavlink1 && !enforcing);
    let stream = matches!(tx, Tx::Stream(_));

    let read_loop = async {
        loop {
            let verdict = match frames.next().await {
                Ok(verdict) => verdict,
                Err(e) => {
                    if !stream && is_transient_udp(&e) {
                        // An ICMP "port unreachable" for an earlier datagram:
                        // the peer is not listening yet. Not a failure.
                        ctx.status(|s| s.last_error = Some(e.to_string()));
                        continue;
                    }
                    if e.kind() == io::ErrorKind::UnexpectedEof {
                        return Ended::Lost("closed by the peer".to_string());
                    }
                    return Ended::Lost(e.to_string());
                }
            };
            let skipped = frames.skipped_bytes();
            let (accepted, rejected) = match verdict {
                Ok(Accepted {
                    header,
                    msg,
                    signed,
                    carried_signature,
                }) => (
                    Some(Received {
                        endpoint: ctx.id,
                        header,
                        msg,
                        signed,
                        carried_signature,
                    }),
                    None,
                ),
                Err(why) => (None, Some(why)),
            };
            // For udpin, the sender of an accepted frame (from an allowed
            // system, if any are set) becomes the peer; or of any frame,
            // where reception says so.
            let may_lead = ctx.shared.reception.udp_peer_from_any_frame
                || accepted.as_ref().is_some_and(|r| {
                    ctx.shared.udp_peer_systems.as_ref().is_none_or(|allowed| {
                        u8::try_from(r.header.system_id).is_ok_and(|s| allowed.contains(&s))
                    })
                });
            let new_peer = if is_udp_in && may_lead {
                let from = *lock(&src);
                let mut d = lock(&dest);
                if from.is_some() && *d != from {
                    *d = from;
                    from
                } else {
                    None
                }
            } else {
                None
            };
            if new_peer.is_some() {
                ctx.queue().open();
                tracing::info!(endpoint = %ctx.spec(), peer = ?new_peer, "MAVLink {}: replying to a new UDP peer", ctx.id);
            }
            ctx.status(|s| {
                s.rejected.skipped_bytes = skipped;
                match rejected {
                    None => {
                        s.frames_in += 1;
                        s.last_frame_in = Some(Instant::now());
                    }
                    Some(why) => s.rejected.count(why),
                }
                if let Some(p) = new_peer {
                    s.peer = Some(p);
                    s.state = LinkState::Connected;
                }
            });
            if let Some(r) = accepted {
                // If nobody receives any more, the frames go nowhere; the
                // endpoint keeps sending.
                let _ = inbound.send(r).await;
            }
        }
    };

    let write_loop = async {
        let mut stop_requested = false;
        loop {
            let frame = if stop_requested {
                match ctx.queue().try_pop() {
                    Some(f) => f,
                    None => return Ended::Stopped,
                }
            } else {
                tokio::select! {
                    biased;
                    () = stopped(&mut stop_writer) => { stop_requested = true; continue; }
                    f = ctx.queue().pop() => f,
                }
            };
            match &mut tx {
                Tx::Udp { socket, connected } => {
                    let r = if *connected {
                        socket.send(&frame).await
                    } else {
                        let to = *lock(&dest);
                        match to {
                            Some(to) => socket.send_to(&frame, to).await,
                            None => continue,
                        }
                    };
                    match r {
                        Ok(_) => ctx.status(|s| s.frames_out += 1),
                        Err(e) => {
                            // UDP send errors (no route, port unreachable)
                            // pass; the datagram is lost, the socket fine.
                            ctx.status(|s| {
                                s.dropped += 1;
                                s.last_error = Some(format!("send: {e}"));
                            });
                        }
                    }
                }
                Tx::Stream(w) => {
                    match tokio::time::timeout(WRITE_STALL, w.write_all(&frame)).await {
                        Ok(Ok(())) => ctx.status(|s| s.frames_out += 1),
                        Ok(Err(e)) => return Ended::Lost(format!("write: {e}")),
                        Err(_) => {
                            return Ended::Lost(format!("write stalled for {WRITE_STALL:?}"));
                        }
                    }
                }
            }
        }
    };
    // After a stop the writer flushes what is queued, but not for ever.
    let write_loop = async {
        tokio::pin!(write_loop);
        tokio::select! {
            e = &mut write_loop => e,
            () = async {
                stopped(&mut stop_grace).await;
                tokio::time::sleep(FLUSH_GRACE).await;
            } => Ended::Stopped,
        }
    };
    let accept = async {
        match listener {
            Some(l) => loop {
                match l.accept().await {
                    Ok((s, a)) => return Ended::Replaced(s, a),
                    Err(e) => {
                        tracing::debug!(endpoint = %ctx.spec(), "accept failed: {e}");
                        ctx.status(|s| s.last_error = Some(format!("accept: {e}")));
                        // Do not spin on a persistent accept error.
                        tokio::time::sleep(ctx.reconnect_min).await;
                    }
                }
            },
            None => std::future::pending().await,
        }
    };
    tokio::select! {
        e = read_loop => {
            // Lost or not, a stop request wins.
            if *stop_read.borrow() { Ended::Stopped } else { e }
        }
        e = write_loop => e,
        e = accept => e,
    }
}
