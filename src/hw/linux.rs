//! The production bus: `/dev/i2c-*` through linux-embedded-hal's `I2cdev`,
//! with two things it does not do itself: an open error that names the
//! device, and an error classification that also knows the adapters which
//! report a missing acknowledge as `EREMOTEIO` (the Raspberry Pi's
//! i2c-bcm2835 does; linux-embedded-hal 0.5 calls that `Other`).

use std::path::{Path, PathBuf};

use embedded_hal::i2c::{ErrorKind, ErrorType, I2c, NoAcknowledgeSource, Operation};
use linux_embedded_hal::I2cdev;

/// The bus device could not be opened.
#[derive(Debug, thiserror::Error)]
#[error("cannot open {}: {source}", path.display())]
pub struct OpenError {
    /// The device that would not open.
    pub path: PathBuf,
    /// Why: missing (ENOENT), permissions (EACCES), not an adapter (ENOTTY).
    pub source: std::io::Error,
}

/// An I2C transfer on Linux failed.
pub struct LinuxI2cError {
    errno: Option<i32>,
    message: String,
}

impl LinuxI2cError {
    /// The errno behind the failure, when the kernel gave one.
    pub fn errno(&self) -> Option<i32> {
        self.errno
    }

    fn hint(&self) -> &'static str {
        match self.errno {
            Some(libc::EBUSY) => {
                " (is the kernel's ad799x driver bound to this address? unbind it, or remove its device-tree node)"
            }
            Some(libc::EOPNOTSUPP) => " (the adapter cannot do plain I2C transfers)",
            Some(libc::ENXIO | libc::EREMOTEIO) => " (no acknowledge: no device at this address?)",
            _ => "",
        }
    }
}

impl std::fmt::Display for LinuxI2cError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}{}", self.message, self.hint())
    }
}

/// Shown as its message: the driver's error prints the bus error with
/// `{:?}`, and an errno text reads better than a struct dump.
impl std::fmt::Debug for LinuxI2cError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Display::fmt(self, f)
    }
}

impl std::error::Error for LinuxI2cError {}

impl From<linux_embedded_hal::I2CError> for LinuxI2cError {
    fn from(e: linux_embedded_hal::I2CError) -> Self {
        let errno = match e.inner() {
            i2cdev::linux::LinuxI2CError::Errno(n) => Some(*n),
            i2cdev::linux::LinuxI2CError::Io(io) => io.raw_os_error(),
        };
        Self {
            errno,
            message: e.to_string(),
        }
    }
}

/// Linux's I2C fault codes (Documentation/i2c/fault-codes.rst) mapped to
/// embedded-hal kinds, so the sampler can tell "nobody answers" from "the
/// bus is disturbed".
pub fn classify_errno(errno: i32) -> ErrorKind {
    match errno {
        libc::ENXIO => ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address),
        libc::ENODEV => ErrorKind::NoAcknowledge(NoAcknowledgeSource::Data),
        libc::EREMOTEIO => ErrorKind::NoAcknowledge(NoAcknowledgeSource::Unknown),
        libc::EAGAIN => ErrorKind::ArbitrationLoss,
        libc::EIO | libc::EBUSY | libc::EINVAL | libc::ETIMEDOUT | libc::EPROTO => ErrorKind::Bus,
        _ => ErrorKind::Other,
    }
}

impl embedded_hal::i2c::Error for LinuxI2cError {
    fn kind(&self) -> ErrorKind {
        self.errno.map_or(ErrorKind::Other, classify_errno)
    }
}

/// An open `/dev/i2c-*` bus.
pub struct LinuxI2c {
    dev: I2cdev,
    path: PathBuf,
}

impl std::fmt::Debug for LinuxI2c {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LinuxI2c")
            .field("path", &self.path)
            .finish()
    }
}

impl LinuxI2c {
    /// Opens the bus device. Fails cleanly, naming the path, when it does
    /// not exist (no `i2c-dev` module, wrong bus number) or is not an I2C
    /// adapter.
    pub fn open(path: &Path) -> Result<Self, OpenError> {
        let dev = I2cdev::new(path).map_err(|e| OpenError {
            path: path.to_path_buf(),
            source: e.into(),
        })?;
        Ok(Self {
            dev,
            path: path.to_path_buf(),
        })
    }

    /// The device path, for messages.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl ErrorType for LinuxI2c {
    type Error = LinuxI2cError;
}

impl I2c for LinuxI2c {
    fn transaction(
        &mut self,
        address: u8,
        operations: &mut [Operation<'_>],
    ) -> Result<(), Self::Error> {
        self.dev
            .transaction(address, operations)
            .map_err(LinuxI2cError::from)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_bus_is_named_in_the_error() {
        let e = LinuxI2c::open(Path::new("/nonexistent/i2c-7")).unwrap_err();
        assert_eq!(
            e.to_string().split(" (os error").next().unwrap(),
            "cannot open /nonexistent/i2c-7: No such file or directory"
        );
    }

    #[test]
    fn remote_io_is_a_missing_acknowledge() {
        assert!(matches!(
            classify_errno(libc::EREMOTEIO),
            ErrorKind::NoAcknowledge(_)
        ));
        assert_eq!(
            classify_errno(libc::ENXIO),
            ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address)
        );
        assert_eq!(classify_errno(libc::EIO), ErrorKind::Bus);
        assert_eq!(classify_errno(libc::EAGAIN), ErrorKind::ArbitrationLoss);
        assert_eq!(classify_errno(libc::ENOMEM), ErrorKind::Other);
    }
}
