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
