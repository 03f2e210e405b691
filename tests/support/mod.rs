//! What several integration tests need: a ground station that reads the
//! daemon's MAVLink frames from a bound loopback socket.

#![allow(dead_code)]

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use mavlink::MavHeader;
use mavlink::dialects::common::MavMessage;

/// A bound UDP socket on 127.0.0.1, port 0.
pub struct Gcs {
    pub socket: UdpSocket,
}

impl Gcs {
    pub fn new() -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        Self { socket }
    }

    /// The daemon's endpoint string for this station.
    pub fn endpoint(&self) -> String {
        format!("udpout:{}", self.socket.local_addr().unwrap())
    }

    /// Reads frames until `pred` accepts one or `deadline` passes.
    pub fn read_until(
        &self,
        deadline: Instant,
        mut pred: impl FnMut(&MavHeader, &MavMessage) -> bool,
    ) -> Option<(MavHeader, MavMessage)> {
        let mut buf = [0u8; 2048];
        while Instant::now() < deadline {
            let Ok(n) = self.socket.recv(&mut buf) else {
                continue;
            };
            let mut reader = mavlink::MavlinkReader::new(&buf[..n]);
            while let Ok((h, m)) = reader.read_any_message::<MavMessage>() {
                if pred(&h, &m) {
                    return Some((h, m));
                }
            }
        }
        None
    }

    /// As [`Gcs::read_until`], for `within` from now.
    pub fn wait_for(
        &self,
        within: Duration,
        pred: impl FnMut(&MavHeader, &MavMessage) -> bool,
    ) -> Option<(MavHeader, MavMessage)> {
        self.read_until(Instant::now() + within, pred)
    }
}

/// A pseudo-terminal in raw mode, as a UART would be: the master for the
/// test, the slave (keep it open or the master reads EIO while nobody else
/// has the device open) and the slave's path for an endpoint.
pub fn pty() -> (std::fs::File, std::os::fd::OwnedFd, String) {
    use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
    let (mut master, mut slave) = (0, 0);
    // SAFETY: openpty writes two descriptors into the given ints; the name,
    // termios and window size arguments may be null.
    let rc = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: both descriptors were just opened and are owned here alone.
    let (master, slave) = unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
    let mut buf = [0 as libc::c_char; 128];
    // SAFETY: buf is writable for its length; slave is an open descriptor.
    let rc = unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        assert_eq!(libc::tcgetattr(slave.as_raw_fd(), &mut t), 0);
        libc::cfmakeraw(&mut t);
        assert_eq!(libc::tcsetattr(slave.as_raw_fd(), libc::TCSANOW, &t), 0);
        libc::ttyname_r(slave.as_raw_fd(), buf.as_mut_ptr(), buf.len())
    };
    assert_eq!(rc, 0, "ttyname_r");
    // SAFETY: ttyname_r wrote a NUL-terminated string into buf.
    let path = unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    (std::fs::File::from(master), slave, path)
}

/// Two pseudo-terminals joined master to master by two copying threads:
/// a null-modem cable between two serial devices.
pub struct NullModem {
    pub a: String,
    pub b: String,
    _slaves: [std::os::fd::OwnedFd; 2],
}

impl NullModem {
    pub fn new() -> Self {
        let (ma, sa, a) = pty();
        let (mb, sb, b) = pty();
        let copy = |mut from: std::fs::File, mut to: std::fs::File| {
            std::thread::spawn(move || {
                use std::io::{Read, Write};
                let mut buf = [0u8; 4096];
                while let Ok(n) = from.read(&mut buf) {
                    if n == 0 || to.write_all(&buf[..n]).is_err() {
                        break;
                    }
                }
            });
        };
        copy(ma.try_clone().unwrap(), mb.try_clone().unwrap());
        copy(mb, ma);
        Self {
            a,
            b,
            _slaves: [sa, sb],
        }
    }
}
