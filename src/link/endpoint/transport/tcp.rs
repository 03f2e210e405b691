//! TCP: `tcpin` accepting on its kept listener, `tcpout` connecting with a
//! timeout.

use std::io;
use std::net::SocketAddr;
use std::time::Duration;

use tokio::net::{TcpListener, TcpStream};

use super::super::spec::HostPort;
use super::super::supervisor::EndpointCtx;
use super::{Kept, Opened};

/// Longest wait for a TCP connection to be established.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

/// `tcpin`: the client that replaced the last one (`pending`), or the next
/// to connect to the kept listener (made a tokio listener on first use).
pub(super) async fn open_in(
    ctx: &EndpointCtx,
    hp: &HostPort,
    kept: &mut Kept<std::net::TcpListener>,
    listener: &mut Option<TcpListener>,
    pending: &mut Option<(TcpStream, SocketAddr)>,
) -> io::Result<Opened> {
    if listener.is_none() {
        *listener = Some(TcpListener::from_std(kept.take(ctx, hp)?)?);
    }
    let (stream, addr) = match pending.take() {
        Some(p) => p,
        None => match listener {
            Some(l) => l.accept().await?,
            None => return Err(io::Error::other("TCP listener missing")),
        },
    };
    Ok(stream_opened(stream, addr))
}

/// `tcpout`: connects, giving up after [`CONNECT_TIMEOUT`].
pub(super) async fn open_out(hp: &HostPort) -> io::Result<Opened> {
    let stream = tokio::time::timeout(CONNECT_TIMEOUT, TcpStream::connect(hp.to_string()))
        .await
        .map_err(|_| io::Error::new(io::ErrorKind::TimedOut, "TCP connect timed out"))??;
    let addr = stream.peer_addr()?;
    Ok(stream_opened(stream, addr))
}

fn stream_opened(stream: TcpStream, addr: SocketAddr) -> Opened {
    // Small frames, latency matters more than throughput.
    let _ = stream.set_nodelay(true);
    let (read, write) = stream.into_split();
    Opened::Stream {
        read: Box::new(read),
        write: Box::new(write),
        peer: Some(addr),
    }
}
