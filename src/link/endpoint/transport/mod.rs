//! Opening an endpoint's transport: one module per kind, each with its
//! opening and its I/O adapters. A listener's socket is bound when the
//! link starts and kept across sessions, so its port stays the same.

mod serial;
mod tcp;
mod udp;

use std::io;
use std::net::{SocketAddr, ToSocketAddrs};
use std::sync::Arc;

use tokio::io::{AsyncRead, AsyncWrite};
use tokio::net::{TcpListener, TcpStream, UdpSocket};

use super::spec::{EndpointSpec, HostPort};
use super::status::EndpointStatus;
use super::supervisor::EndpointCtx;

pub(super) use udp::{UdpRecv, is_transient_udp};

/// A listener socket bound by the caller before the link starts (the fake
/// autopilot's tests bind `127.0.0.1:0` and learn the port first).
#[derive(Debug)]
pub(crate) enum BoundSocket {
    Udp(std::net::UdpSocket),
    Tcp(std::net::TcpListener),
}

/// A listener's socket, kept across sessions so its port stays the same.
pub(super) enum Bound {
    UdpIn(Kept<std::net::UdpSocket>),
    TcpIn {
        kept: Kept<std::net::TcpListener>,
        listener: Option<TcpListener>,
    },
    None,
}

impl Bound {
    /// Binds a listener's address synchronously (no runtime needed), or
    /// takes the socket the caller bound for it, noting the address or the
    /// error in the status. A socket of the other kind than the spec's is
    /// not used.
    pub(super) fn bind_now(
        spec: &EndpointSpec,
        socket: Option<BoundSocket>,
        status: &mut EndpointStatus,
    ) -> Self {
        match (spec, socket) {
            (EndpointSpec::UdpIn(_), Some(BoundSocket::Udp(s))) => {
                Self::UdpIn(Kept::new(Ok(s), status))
            }
            (EndpointSpec::TcpIn(_), Some(BoundSocket::Tcp(l))) => Self::TcpIn {
                kept: Kept::new(Ok(l), status),
                listener: None,
            },
            _ => {
                if let Some(r) = spec.bind_udp() {
                    return Self::UdpIn(Kept::new(r, status));
                }
                if let Some(r) = spec.bind_tcp() {
                    return Self::TcpIn {
                        kept: Kept::new(r, status),
                        listener: None,
                    };
                }
                Self::None
            }
        }
    }

    /// The TCP listener a `tcpin` session watches for a newer client.
    pub(super) fn tcp_listener(&self) -> Option<&TcpListener> {
        match self {
            Self::TcpIn { listener, .. } => listener.as_ref(),
            _ => None,
        }
    }
}

/// A std listener socket (UDP socket or TCP listener), for [`Kept`].
pub(super) trait StdSocket: Sized {
    fn bind_to(addr: impl ToSocketAddrs) -> io::Result<Self>;
    fn nonblocking(&self) -> io::Result<()>;
    fn local(&self) -> io::Result<SocketAddr>;
}

macro_rules! std_socket {
    ($t:ty) => {
        impl StdSocket for $t {
            fn bind_to(addr: impl ToSocketAddrs) -> io::Result<Self> {
                <$t>::bind(addr)
            }
            fn nonblocking(&self) -> io::Result<()> {
                self.set_nonblocking(true)
            }
            fn local(&self) -> io::Result<SocketAddr> {
                self.local_addr()
            }
        }
    };
}
std_socket!(std::net::UdpSocket);
std_socket!(std::net::TcpListener);

/// A listener's bound socket until a session takes it, and the address it
/// had, to bind again after a failure.
pub(super) struct Kept<S> {
    socket: Option<S>,
    local: Option<SocketAddr>,
}

impl<S: StdSocket> Kept<S> {
    fn new(bound: io::Result<S>, status: &mut EndpointStatus) -> Self {
        let bound = bound.and_then(|s| s.nonblocking().map(|()| s));
        let local = match bound.as_ref().map_err(clone_io).and_then(|s| s.local()) {
            Ok(a) => {
                status.local_addr = Some(a);
                Some(a)
            }
            Err(e) => {
                status.last_error = Some(format!("cannot bind: {e}"));
                None
            }
        };
        Self {
            socket: bound.ok(),
            local,
        }
    }

    /// The socket bound at the start, or a new one on the port learnt
    /// before (so peers keep reaching it), noted in the status.
    fn take(&mut self, ctx: &EndpointCtx, hp: &HostPort) -> io::Result<S> {
        let s = match self.socket.take() {
            Some(s) => s,
            None => {
                let s = match self.local {
                    Some(a) => S::bind_to(a)?,
                    None => S::bind_to(hp.to_string())?,
                };
                s.nonblocking()?;
                s
            }
        };
        let addr = s.local()?;
        self.local = Some(addr);
        ctx.status(|s| s.local_addr = Some(addr));
        Ok(s)
    }
}

fn clone_io(e: &io::Error) -> io::Error {
    io::Error::new(e.kind(), e.to_string())
}

/// A freshly opened transport.
pub(super) enum Opened {
    Udp {
        socket: Arc<UdpSocket>,
        /// The destination, known for `udpout`, learnt for `udpin`.
        peer: Option<SocketAddr>,
        /// Connected (`udpout`): `send` rather than `send_to`.
        connected: bool,
    },
    Stream {
        read: Box<dyn AsyncRead + Unpin + Send>,
        write: Box<dyn AsyncWrite + Unpin + Send>,
        peer: Option<SocketAddr>,
    },
}

impl Opened {
    /// Who frames go to, where known.
    pub(super) fn peer(&self) -> Option<SocketAddr> {
        match self {
            Self::Udp { peer, .. } | Self::Stream { peer, .. } => *peer,
        }
    }
}

/// Opens the endpoint's transport (for a listener: binds if needed, and for
/// TCP waits for a client, or takes the one that arrived during the last
/// session, `pending`).
pub(super) async fn open(
    ctx: &EndpointCtx,
    bound: &mut Bound,
    pending: &mut Option<(TcpStream, SocketAddr)>,
) -> io::Result<Opened> {
    match (ctx.spec(), bound) {
        (EndpointSpec::UdpIn(hp), Bound::UdpIn(kept)) => udp::open_in(ctx, hp, kept),
        (EndpointSpec::UdpOut(hp), _) => udp::open_out(hp).await,
        (EndpointSpec::TcpIn(hp), Bound::TcpIn { kept, listener }) => {
            tcp::open_in(ctx, hp, kept, listener, pending).await
        }
        (EndpointSpec::TcpOut(hp), _) => tcp::open_out(hp).await,
        (EndpointSpec::Serial { path, baud }, _) => serial::open(path, *baud),
        (spec, _) => Err(io::Error::other(format!(
            "{spec}: listener socket state lost"
        ))),
    }
}
