//! Serial ports: 8N1 without flow control, as autopilots' TELEM ports are
//! set up.

use std::io;

use tokio_serial::SerialPortBuilderExt;

use super::Opened;

/// Opens `path` at `baud`.
pub(super) fn open(path: &str, baud: u32) -> io::Result<Opened> {
    let port = tokio_serial::new(path, baud)
        .data_bits(tokio_serial::DataBits::Eight)
        .parity(tokio_serial::Parity::None)
        .stop_bits(tokio_serial::StopBits::One)
        .flow_control(tokio_serial::FlowControl::None)
        .open_native_async()
        .map_err(io::Error::from)?;
    let (read, write) = tokio::io::split(port);
    Ok(Opened::Stream {
        read: Box::new(read),
        write: Box::new(write),
        peer: None,
    })
}
