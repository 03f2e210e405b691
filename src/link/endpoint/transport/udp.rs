//! UDP: `udpin` on its kept socket, `udpout` from a free local port to its
//! destination, and the datagram reader.

use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};

use tokio::io::{AsyncRead, ReadBuf};
use tokio::net::UdpSocket;

use super::super::lock;
use super::super::spec::HostPort;
use super::super::supervisor::EndpointCtx;
use super::{Kept, Opened};

/// `udpin`: the kept socket; the peer is learnt from accepted frames.
pub(super) fn open_in(
    ctx: &EndpointCtx,
    hp: &HostPort,
    kept: &mut Kept<std::net::UdpSocket>,
) -> io::Result<Opened> {
    let std = kept.take(ctx, hp)?;
    Ok(Opened::Udp {
        socket: Arc::new(UdpSocket::from_std(std)?),
        peer: None,
        connected: false,
    })
}

/// `udpout`: resolves the destination now (a name may resolve later than
/// the link starts) and connects a socket on a free port to it.
pub(super) async fn open_out(hp: &HostPort) -> io::Result<Opened> {
    let dest = tokio::net::lookup_host(hp.to_string())
        .await?
        .next()
        .ok_or_else(|| io::Error::new(io::ErrorKind::NotFound, "no address for the host"))?;
    let any: SocketAddr = if dest.is_ipv4() {
        "0.0.0.0:0".parse().map_err(io::Error::other)?
    } else {
        "[::]:0".parse().map_err(io::Error::other)?
    };
    let socket = UdpSocket::bind(any).await?;
    socket.connect(dest).await?;
    Ok(Opened::Udp {
        socket: Arc::new(socket),
        peer: Some(dest),
        connected: true,
    })
}

/// One datagram per read, recording its sender. An empty datagram is
/// skipped rather than returned as a 0-byte read, which would read as EOF.
pub(in crate::link::endpoint) struct UdpRecv {
    pub(in crate::link::endpoint) socket: Arc<UdpSocket>,
    pub(in crate::link::endpoint) src: Arc<Mutex<Option<SocketAddr>>>,
}

impl AsyncRead for UdpRecv {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let before = buf.filled().len();
        loop {
            match self.socket.poll_recv_from(cx, buf) {
                Poll::Ready(Ok(src)) => {
                    *lock(&self.src) = Some(src);
                    if buf.filled().len() > before || buf.remaining() == 0 {
                        return Poll::Ready(Ok(()));
                    }
                }
                Poll::Ready(Err(e)) => return Poll::Ready(Err(e)),
                Poll::Pending => return Poll::Pending,
            }
        }
    }
}

/// An ICMP "port unreachable" for an earlier datagram, reported on a later
/// call: the peer is not listening yet, the socket is fine.
pub(in crate::link::endpoint) fn is_transient_udp(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionRefused | io::ErrorKind::ConnectionReset
    )
}
