//! Driver for the Analog Devices AD7997: 10-bit, 8-channel successive
//! approximation ADC with an I2C interface (the AD7998 is its 12-bit
//! sibling; only the AD7997 is handled here).
//!
//! The driver is generic over [`embedded_hal::i2c::I2c`], owns the bus while
//! it lives and hands it back with [`Ad7997::release`]: production runs it on
//! `linux_embedded_hal::I2cdev` (through [`crate::hw::linux::LinuxI2c`]),
//! tests on embedded-hal-mock, and the simulator on a simulated chip that
//! answers the same bus transactions.
//!
//! Conversions use the chip's command mode ("mode 2"): the high nibble of
//! the address-pointer byte asks for a conversion of one channel or of the
//! sequence enabled in the configuration register, and the result is read
//! back after a repeated start. Register map and command bytes follow the
//! datasheet (Rev. 0) and the Linux kernel's `drivers/iio/adc/ad799x.c`.
//!
//! Every result word is checked, because the protocol has no checksum: the
//! channel id must be the one asked for (a floating CONVST pin or a glitch
//! on the bus gives another channel's result), and the two bits below the
//! AD7997's 10 data bits must read zero. Either failure is an error, never a
//! silently wrong value.

use embedded_hal::i2c::{ErrorKind, I2c};

/// Register addresses (the low nibble of the address-pointer byte).
pub mod reg {
    /// Conversion result, 16 bits, read only.
    pub const CONVERSION: u8 = 0b0000;
    /// Alert status, 8 bits: bit 2k = CH(k+1) under its low limit, bit
    /// 2k+1 = over its high limit.
    pub const ALERT_STATUS: u8 = 0b0001;
    /// Configuration, 16 bits.
    pub const CONFIG: u8 = 0b0010;
    /// Cycle timer of the automatic mode, 8 bits.
    pub const CYCLE_TIMER: u8 = 0b0011;
    /// DATA_LOW limit of CH1; CH2..CH4 follow at steps of three.
    pub const DATA_LOW_CH1: u8 = 0b0100;
    /// DATA_HIGH limit of CH1; CH2..CH4 follow at steps of three.
    pub const DATA_HIGH_CH1: u8 = 0b0101;
    /// Hysteresis of CH1; CH2..CH4 follow at steps of three.
    pub const HYSTERESIS_CH1: u8 = 0b0110;
    /// Register distance between the limit sets of two channels.
    pub const LIMIT_STRIDE: u8 = 3;
}

/// Command bits (the high nibble of the address-pointer byte).
pub mod cmd {
    /// Convert the channels enabled in the configuration register, in
    /// ascending order.
    pub const CONVERT_SEQUENCE: u8 = 0b0111_0000;
    /// Convert one channel: `CONVERT_SINGLE | index << 4`, index 0 = VIN1.
    pub const CONVERT_SINGLE: u8 = 0b1000_0000;
    /// Where the channel index sits in the pointer byte.
    pub const CHANNEL_SHIFT: u8 = 4;
}

/// Bits of the configuration register.
pub mod conf {
    /// Channel enables: bit 4 = VIN1 … bit 11 = VIN8.
    pub const CHANNEL_SHIFT: u16 = 4;
    pub const CHANNEL_MASK: u16 = 0b0000_1111_1111_0000;
    /// I2C input filter (glitch rejection on SDA and SCL).
    pub const FLTR: u16 = 0b0000_0000_0000_1000;
    /// Pin 13 acts as ALERT (with BUSY_ALERT clear).
    pub const ALERT_EN: u16 = 0b0000_0000_0000_0100;
    /// Pin 13 acts as BUSY (with ALERT_EN clear); both set resets the
    /// alert status.
    pub const BUSY_ALERT: u16 = 0b0000_0000_0000_0010;
    /// ALERT/BUSY pin active high.
    pub const POLARITY_HIGH: u16 = 0b0000_0000_0000_0001;
    /// Bits that read back; the top nibble is always zero.
    pub const USED: u16 = 0b0000_1111_1111_1111;
}

/// Fields of the conversion result word.
pub mod result {
    /// A limit of some channel has been violated.
    pub const ALERT_FLAG: u16 = 0b1000_0000_0000_0000;
    /// Channel id, 0 = VIN1.
    pub const CHANNEL_SHIFT: u16 = 12;
    pub const CHANNEL_MASK: u16 = 0b0111;
    /// The AD7997's 10 data bits sit at bits 11..2.
    pub const DATA_SHIFT: u16 = 2;
    pub const DATA_MASK: u16 = 0b11_1111_1111;
    /// Bits 1..0 read zero on the AD7997.
    pub const PADDING: u16 = 0b0000_0000_0000_0011;
}

/// Full-scale code of a 10-bit converter.
pub const MAX_CODE: u16 = 1023;

/// One of the eight analog inputs, named as in the datasheet (VIN1…VIN8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub enum Channel {
    #[default]
    Vin1,
    Vin2,
    Vin3,
    Vin4,
    Vin5,
    Vin6,
    Vin7,
    Vin8,
}

impl Channel {
    /// All channels in ascending order.
    pub const ALL: [Self; 8] = [
        Self::Vin1,
        Self::Vin2,
        Self::Vin3,
        Self::Vin4,
        Self::Vin5,
        Self::Vin6,
        Self::Vin7,
        Self::Vin8,
    ];

    /// The chip's channel id, 0 for VIN1 to 7 for VIN8.
    pub const fn index(self) -> u8 {
        self as u8
    }

    /// The channel with chip id `index`, if there is one.
    pub const fn from_index(index: u8) -> Option<Self> {
        if index < 8 {
            Some(Self::ALL[index as usize])
        } else {
            None
        }
    }

    /// The datasheet's number: 1 for VIN1 to 8 for VIN8. Configuration
    /// files use this, so they read like the schematic.
    pub const fn number(self) -> u8 {
        self as u8 + 1
    }

    /// The channel VIN`number`, if `number` is 1 to 8.
    pub const fn from_number(number: u8) -> Option<Self> {
        match number {
            1..=8 => Self::from_index(number - 1),
            _ => None,
        }
    }
}

impl std::fmt::Display for Channel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "VIN{}", self.number())
    }
}

/// A set of channels, as enabled in the configuration register.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct ChannelSet(u8);

impl ChannelSet {
    /// No channel.
    pub const fn empty() -> Self {
        Self(0)
    }

    /// The set from a bit mask, bit 0 = VIN1.
    pub const fn from_bits(bits: u8) -> Self {
        Self(bits)
    }

    /// Bit mask, bit 0 = VIN1.
    pub const fn bits(self) -> u8 {
        self.0
    }

    /// This set plus `ch`.
    pub const fn with(self, ch: Channel) -> Self {
        Self(self.0 | 1 << ch.index())
    }

    /// Whether `ch` is enabled.
    pub const fn contains(self, ch: Channel) -> bool {
        self.0 & (1 << ch.index()) != 0
    }

    /// Channels enabled: the words a sequence read returns.
    pub const fn len(self) -> usize {
        self.0.count_ones() as usize
    }

    /// No channel: a sequence command would convert nothing.
    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    /// The members in ascending order: the order the chip converts a
    /// sequence in.
    pub fn iter(self) -> impl Iterator<Item = Channel> {
        Channel::ALL.into_iter().filter(move |c| self.contains(*c))
    }
}

impl FromIterator<Channel> for ChannelSet {
    fn from_iter<T: IntoIterator<Item = Channel>>(iter: T) -> Self {
        iter.into_iter().fold(Self::empty(), Self::with)
    }
}

/// What the ALERT/BUSY pin (pin 13) does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PinMode {
    /// No signal on the pin (the power-up state).
    #[default]
    Unused,
    /// The pin shows a conversion in progress.
    Busy,
    /// The pin signals a limit violation on CH1–CH4.
    Alert,
}

/// The configuration register's contents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Configuration {
    /// Channels converted by a sequence command.
    pub channels: ChannelSet,
    /// The I2C input filter; keep it on unless the bus is very clean.
    pub i2c_filter: bool,
    /// What pin 13 signals.
    pub pin: PinMode,
    /// ALERT/BUSY pin active high instead of low.
    pub pin_active_high: bool,
}

impl Configuration {
    /// The 16-bit register value.
    pub fn to_bits(&self) -> u16 {
        let mut bits = u16::from(self.channels.bits()) << conf::CHANNEL_SHIFT;
        if self.i2c_filter {
            bits |= conf::FLTR;
        }
        bits |= match self.pin {
            PinMode::Unused => 0,
            PinMode::Busy => conf::BUSY_ALERT,
            PinMode::Alert => conf::ALERT_EN,
        };
        if self.pin_active_high {
            bits |= conf::POLARITY_HIGH;
        }
        bits
    }

    /// Decodes a register value. Both pin bits set (the "reset alerts"
    /// command, which reads back as ALERT) decodes as [`PinMode::Alert`].
    pub fn from_bits(bits: u16) -> Self {
        let pin = match (bits & conf::ALERT_EN != 0, bits & conf::BUSY_ALERT != 0) {
            (false, false) => PinMode::Unused,
            (false, true) => PinMode::Busy,
            (true, _) => PinMode::Alert,
        };
        Self {
            channels: ChannelSet::from_bits(
                ((bits & conf::CHANNEL_MASK) >> conf::CHANNEL_SHIFT) as u8,
            ),
            i2c_filter: bits & conf::FLTR != 0,
            pin,
            pin_active_high: bits & conf::POLARITY_HIGH != 0,
        }
    }
}

/// The automatic-mode conversion interval, as a multiple of the conversion
/// time (cycle timer register bits 2..0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CycleTimer {
    /// Automatic mode off: conversions only on command. socpilot's mode.
    #[default]
    Disabled = 0,
    X32 = 1,
    X64 = 2,
    X128 = 3,
    X256 = 4,
    X512 = 5,
    X1024 = 6,
    X2048 = 7,
}

/// One decoded conversion result. The default (VIN1, code 0) only fills
/// buffers before a read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Reading {
    /// The channel the chip says it converted.
    pub channel: Channel,
    /// The 10-bit code, 0 to 1023.
    pub code: u16,
    /// Some channel's limits were violated (see [`Ad7997::alert_status`]).
    pub alert: bool,
}

/// Why a result word cannot be decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Bits 1..0 must read zero on the AD7997: the word was corrupted on the
    /// bus (or the part is not an AD7997).
    #[error("result word {word:#06x} has non-zero padding bits")]
    Padding { word: u16 },
}

/// Splits a conversion result word (big-endian, as read) into alert flag,
/// channel id and the 10-bit code.
pub fn decode(word: u16) -> Result<Reading, DecodeError> {
    if word & result::PADDING != 0 {
        return Err(DecodeError::Padding { word });
    }
    let index = ((word >> result::CHANNEL_SHIFT) & result::CHANNEL_MASK) as u8;
    // Three bits always name a channel; the fallback is unreachable.
    let channel = Channel::from_index(index).unwrap_or(Channel::Vin1);
    Ok(Reading {
        channel,
        code: (word >> result::DATA_SHIFT) & result::DATA_MASK,
        alert: word & result::ALERT_FLAG != 0,
    })
}

/// Which limit of a channel was violated, from the alert status register.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AlertStatus(pub u8);

impl AlertStatus {
    /// `ch` fell below its DATA_LOW limit. Always false for CH5–CH8.
    pub fn below_low(self, ch: Channel) -> bool {
        ch.index() < 4 && self.0 & (1 << (2 * ch.index())) != 0
    }

    /// `ch` rose above its DATA_HIGH limit. Always false for CH5–CH8.
    pub fn above_high(self, ch: Channel) -> bool {
        ch.index() < 4 && self.0 & (1 << (2 * ch.index() + 1)) != 0
    }

    /// Any limit of any channel violated.
    pub fn any(self) -> bool {
        self.0 != 0
    }
}

/// A driver error, generic over the bus's error so the caller keeps the
/// bus error and its [`embedded_hal::i2c::Error::kind`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Error<E> {
    /// The I2C transfer itself failed.
    #[error("I2C transfer failed: {0:?}")]
    I2c(E),
    /// The result word names another channel than the one converted.
    #[error("asked for {expected} but the chip answered for {got} (word {word:#06x})")]
    ChannelMismatch {
        expected: Channel,
        got: Channel,
        word: u16,
    },
    /// The result word is malformed.
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// The configuration register reads back differently from what was
    /// written: a wrong part at the address, or a disturbed bus.
    #[error("configuration register reads back {read:#06x} after writing {wrote:#06x}")]
    ConfigMismatch { wrote: u16, read: u16 },
    /// A sequence conversion before the channels were configured.
    #[error("no channels are configured for a sequence conversion")]
    NotConfigured,
    /// Limit and hysteresis registers exist for CH1–CH4 only.
    #[error("{0} has no limit registers (CH1 to CH4 only)")]
    NoLimitRegisters(Channel),
    /// A limit or hysteresis value beyond 10 bits.
    #[error("{0} does not fit in 10 bits")]
    CodeOutOfRange(u16),
    /// The caller's buffer cannot hold a whole sequence.
    #[error("buffer of {len} readings cannot hold a sequence of {needed}")]
    BufferTooSmall { len: usize, needed: usize },
}

impl<E: embedded_hal::i2c::Error> Error<E> {
    /// The bus error's kind, for a transfer failure: tells a missing device
    /// (no acknowledge) from a bus fault. `None` for protocol errors.
    pub fn bus_kind(&self) -> Option<ErrorKind> {
        match self {
            Self::I2c(e) => Some(e.kind()),
            _ => None,
        }
    }
}

/// The AD7997 on an I2C bus.
#[derive(Debug)]
pub struct Ad7997<I2C> {
    i2c: I2C,
    address: u8,
    /// The configuration last written and verified; a sequence read checks
    /// its channel ids against it.
    config: Option<Configuration>,
}

/// Largest sequence: all eight channels.
pub const MAX_SEQUENCE: usize = 8;

impl<I2C: I2c> Ad7997<I2C> {
    /// A driver for the chip at 7-bit `address` (0x20–0x24, set by the AS
    /// pin and the -0/-1 variant). Does no I/O.
    pub fn new(i2c: I2C, address: u8) -> Self {
        Self {
            i2c,
            address,
            config: None,
        }
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.i2c
    }

    /// The chip's 7-bit address, for messages.
    pub fn address(&self) -> u8 {
        self.address
    }

    /// The configuration last written with [`Self::configure`], if any.
    pub fn configuration(&self) -> Option<Configuration> {
        self.config
    }

    /// Forgets the configuration, so sequence reads refuse until the next
    /// [`Self::configure`]; for when the chip may have lost power.
    pub fn invalidate(&mut self) {
        self.config = None;
    }

    fn write_reg16(&mut self, reg: u8, value: u16) -> Result<(), Error<I2C::Error>> {
        let [hi, lo] = value.to_be_bytes();
        self.i2c
            .write(self.address, &[reg, hi, lo])
            .map_err(Error::I2c)
    }

    fn read_reg16(&mut self, reg: u8) -> Result<u16, Error<I2C::Error>> {
        let mut buf = [0u8; 2];
        self.i2c
            .write_read(self.address, &[reg], &mut buf)
            .map_err(Error::I2c)?;
        Ok(u16::from_be_bytes(buf))
    }

    fn write_reg8(&mut self, reg: u8, value: u8) -> Result<(), Error<I2C::Error>> {
        self.i2c
            .write(self.address, &[reg, value])
            .map_err(Error::I2c)
    }

    fn read_reg8(&mut self, reg: u8) -> Result<u8, Error<I2C::Error>> {
        let mut buf = [0u8; 1];
        self.i2c
            .write_read(self.address, &[reg], &mut buf)
            .map_err(Error::I2c)?;
        Ok(buf[0])
    }

    /// Writes the configuration register without reading it back.
    pub fn write_configuration(&mut self, config: &Configuration) -> Result<(), Error<I2C::Error>> {
        self.config = None;
        self.write_reg16(reg::CONFIG, config.to_bits())
    }

    /// Reads the configuration register.
    pub fn read_configuration(&mut self) -> Result<Configuration, Error<I2C::Error>> {
        self.read_reg16(reg::CONFIG).map(Configuration::from_bits)
    }

    /// Writes the configuration and reads it back; a mismatch is an error.
    /// Call at start-up and after any loss of contact: the power-up
    /// defaults are not what socpilot needs.
    pub fn configure(&mut self, config: &Configuration) -> Result<(), Error<I2C::Error>> {
        let wrote = config.to_bits();
        self.write_configuration(config)?;
        let read = self.read_reg16(reg::CONFIG)?;
        if read & conf::USED != wrote {
            return Err(Error::ConfigMismatch { wrote, read });
        }
        self.config = Some(*config);
        Ok(())
    }

    /// Sets the automatic-mode interval ([`CycleTimer::Disabled`] for
    /// command mode only).
    pub fn set_cycle_timer(&mut self, timer: CycleTimer) -> Result<(), Error<I2C::Error>> {
        self.write_reg8(reg::CYCLE_TIMER, timer as u8)
    }

    /// Converts one channel and returns its reading, checking the channel
    /// id in the answer.
    pub fn convert(&mut self, channel: Channel) -> Result<Reading, Error<I2C::Error>> {
        let pointer = cmd::CONVERT_SINGLE | channel.index() << cmd::CHANNEL_SHIFT | reg::CONVERSION;
        let mut buf = [0u8; 2];
        self.i2c
            .write_read(self.address, &[pointer], &mut buf)
            .map_err(Error::I2c)?;
        let word = u16::from_be_bytes(buf);
        let reading = decode(word)?;
        if reading.channel != channel {
            return Err(Error::ChannelMismatch {
                expected: channel,
                got: reading.channel,
                word,
            });
        }
        Ok(reading)
    }

    /// Converts the configured sequence in one transaction (both channels
    /// of a sample microseconds apart) into `out`, returning how many
    /// readings it wrote: one per enabled channel, in ascending order.
    pub fn convert_sequence(&mut self, out: &mut [Reading]) -> Result<usize, Error<I2C::Error>> {
        let config = self.config.ok_or(Error::NotConfigured)?;
        let needed = config.channels.len();
        if needed == 0 {
            return Err(Error::NotConfigured);
        }
        if out.len() < needed {
            return Err(Error::BufferTooSmall {
                len: out.len(),
                needed,
            });
        }
        let mut buf = [0u8; 2 * MAX_SEQUENCE];
        let buf = &mut buf[..2 * needed];
        self.i2c
            .write_read(
                self.address,
                &[cmd::CONVERT_SEQUENCE | reg::CONVERSION],
                buf,
            )
            .map_err(Error::I2c)?;
        for ((expected, bytes), slot) in config
            .channels
            .iter()
            .zip(buf.chunks_exact(2))
            .zip(out.iter_mut())
        {
            let word = u16::from_be_bytes([bytes[0], bytes[1]]);
            let reading = decode(word)?;
            if reading.channel != expected {
                return Err(Error::ChannelMismatch {
                    expected,
                    got: reading.channel,
                    word,
                });
            }
            *slot = reading;
        }
        Ok(needed)
    }

    fn limit_base(channel: Channel) -> Result<u8, Error<I2C::Error>> {
        if channel.index() < 4 {
            Ok(channel.index() * reg::LIMIT_STRIDE)
        } else {
            Err(Error::NoLimitRegisters(channel))
        }
    }

    fn check_code(code: u16) -> Result<u16, Error<I2C::Error>> {
        if code > MAX_CODE {
            Err(Error::CodeOutOfRange(code))
        } else {
            Ok(code << result::DATA_SHIFT)
        }
    }

    /// Sets the alert window of CH1–CH4: an alert when a code goes below
    /// `low` or above `high`.
    pub fn set_limits(
        &mut self,
        channel: Channel,
        low: u16,
        high: u16,
    ) -> Result<(), Error<I2C::Error>> {
        let base = Self::limit_base(channel)?;
        let (low, high) = (Self::check_code(low)?, Self::check_code(high)?);
        self.write_reg16(reg::DATA_LOW_CH1 + base, low)?;
        self.write_reg16(reg::DATA_HIGH_CH1 + base, high)
    }

    /// Reads the alert window of CH1–CH4 as (low, high) codes.
    pub fn limits(&mut self, channel: Channel) -> Result<(u16, u16), Error<I2C::Error>> {
        let base = Self::limit_base(channel)?;
        let low = self.read_reg16(reg::DATA_LOW_CH1 + base)?;
        let high = self.read_reg16(reg::DATA_HIGH_CH1 + base)?;
        let code = |w: u16| (w >> result::DATA_SHIFT) & result::DATA_MASK;
        Ok((code(low), code(high)))
    }

    /// Sets how many codes back inside the window clear an alert of CH1–CH4.
    pub fn set_hysteresis(
        &mut self,
        channel: Channel,
        codes: u16,
    ) -> Result<(), Error<I2C::Error>> {
        let base = Self::limit_base(channel)?;
        let value = Self::check_code(codes)?;
        self.write_reg16(reg::HYSTERESIS_CH1 + base, value)
    }

    /// Which limits have been violated since the last clear.
    pub fn alert_status(&mut self) -> Result<AlertStatus, Error<I2C::Error>> {
        self.read_reg8(reg::ALERT_STATUS).map(AlertStatus)
    }

    /// Clears the alert status register (and with it the ALERT pin).
    pub fn clear_alert_status(&mut self) -> Result<(), Error<I2C::Error>> {
        self.write_reg8(reg::ALERT_STATUS, 0xFF)
    }
}

#[cfg(test)]
mod tests {
    //! Expected bytes are written out from the datasheet and the kernel
    //! driver, not taken from the constants above.

    use super::*;
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};

    const ADDR: u8 = 0x21;

    fn vin12() -> Configuration {
        Configuration {
            channels: [Channel::Vin1, Channel::Vin2].into_iter().collect(),
            i2c_filter: true,
            pin: PinMode::Unused,
            pin_active_high: false,
        }
    }

    #[test]
    fn configure_writes_then_reads_back() {
        // VIN1 and VIN2 enabled (bits 4 and 5) and FLTR (bit 3): 0x0038.
        let mut adc = Ad7997::new(
            Mock::new(&[
                T::write(ADDR, vec![0x02, 0x00, 0x38]),
                T::write_read(ADDR, vec![0x02], vec![0x00, 0x38]),
            ]),
            ADDR,
        );
        adc.configure(&vin12()).unwrap();
        assert_eq!(adc.configuration(), Some(vin12()));
        adc.release().done();
    }

    #[test]
    fn configure_detects_a_read_back_mismatch() {
        let mut adc = Ad7997::new(
            Mock::new(&[
                T::write(ADDR, vec![0x02, 0x00, 0x38]),
                T::write_read(ADDR, vec![0x02], vec![0x0F, 0xF8]),
            ]),
            ADDR,
        );
        let e = adc.configure(&vin12()).unwrap_err();
        assert_eq!(
            e,
            Error::ConfigMismatch {
                wrote: 0x0038,
                read: 0x0FF8
            }
        );
        assert_eq!(adc.configuration(), None);
        adc.release().done();
    }

    #[test]
    fn configuration_bits_for_pin_modes_and_all_channels() {
        // All eight channels: bits 11..4; ALERT EN is bit 2, BUSY/ALERT
        // bit 1, polarity bit 0.
        let all = Configuration {
            channels: Channel::ALL.into_iter().collect(),
            i2c_filter: false,
            pin: PinMode::Alert,
            pin_active_high: true,
        };
        assert_eq!(all.to_bits(), 0x0FF5);
        let busy = Configuration {
            pin: PinMode::Busy,
            ..Configuration::default()
        };
        assert_eq!(busy.to_bits(), 0x0002);
        for bits in [0x0FF5u16, 0x0002, 0x0038, 0x0000, 0x0804] {
            assert_eq!(Configuration::from_bits(bits).to_bits(), bits);
        }
        // Both pin bits (the alert reset) read as ALERT.
        assert_eq!(Configuration::from_bits(0x0006).pin, PinMode::Alert);
    }

    #[test]
    fn single_conversion_command_bytes_for_every_channel() {
        // Command mode: pointer 0x80 | ch << 4 (VIN1 0x80 … VIN8 0xF0); the
        // answer names the channel in bits 14..12, data in bits 11..2.
        let pointers = [0x80u8, 0x90, 0xA0, 0xB0, 0xC0, 0xD0, 0xE0, 0xF0];
        let answers = [
            [0x00u8, 0x04], // VIN1, code 1
            [0x10, 0x00],   // VIN2, code 0
            [0x28, 0x00],   // VIN3, code 512
            [0x3F, 0xF8],   // VIN4, code 1022
            [0x4F, 0xFC],   // VIN5, code 1023
            [0x50, 0x08],   // VIN6, code 2
            [0x6A, 0xAC],   // VIN7, code 0x2AB = 683
            [0xF1, 0x00],   // VIN8, code 64, alert flag
        ];
        let expected_codes = [1u16, 0, 512, 1022, 1023, 2, 683, 64];
        let tx: Vec<_> = pointers
            .iter()
            .zip(answers)
            .map(|(p, a)| T::write_read(ADDR, vec![*p], a.to_vec()))
            .collect();
        let mut adc = Ad7997::new(Mock::new(&tx), ADDR);
        for (i, ch) in Channel::ALL.into_iter().enumerate() {
            let r = adc.convert(ch).unwrap();
            assert_eq!(r.channel, ch);
            assert_eq!(r.code, expected_codes[i], "{ch}");
            assert_eq!(r.alert, ch == Channel::Vin8);
        }
        adc.release().done();
    }

    #[test]
    fn a_result_for_another_channel_is_an_error() {
        // Asked for VIN2 (0x90), the word names VIN3 (id 2).
        let mut adc = Ad7997::new(
            Mock::new(&[T::write_read(ADDR, vec![0x90], vec![0x28, 0x00])]),
            ADDR,
        );
        assert_eq!(
            adc.convert(Channel::Vin2).unwrap_err(),
            Error::ChannelMismatch {
                expected: Channel::Vin2,
                got: Channel::Vin3,
                word: 0x2800
            }
        );
        adc.release().done();
    }

    #[test]
    fn sequence_reads_the_enabled_channels_in_one_transaction() {
        let mut adc = Ad7997::new(
            Mock::new(&[
                T::write(ADDR, vec![0x02, 0x00, 0x38]),
                T::write_read(ADDR, vec![0x02], vec![0x00, 0x38]),
                // 0x70: convert the sequence; four bytes, VIN1 then VIN2.
                T::write_read(ADDR, vec![0x70], vec![0x0B, 0x6C, 0x18, 0x00]),
            ]),
            ADDR,
        );
        adc.configure(&vin12()).unwrap();
        let mut out = [Reading {
            channel: Channel::Vin1,
            code: 0,
            alert: false,
        }; 8];
        assert_eq!(adc.convert_sequence(&mut out).unwrap(), 2);
        assert_eq!((out[0].channel, out[0].code), (Channel::Vin1, 731));
        assert_eq!((out[1].channel, out[1].code), (Channel::Vin2, 512));
        adc.release().done();
    }

    #[test]
    fn sequence_checks_every_channel_id() {
        let mut adc = Ad7997::new(
            Mock::new(&[
                T::write(ADDR, vec![0x02, 0x00, 0x38]),
                T::write_read(ADDR, vec![0x02], vec![0x00, 0x38]),
                // The second word claims VIN1 again.
                T::write_read(ADDR, vec![0x70], vec![0x0B, 0x6C, 0x08, 0x00]),
            ]),
            ADDR,
        );
        adc.configure(&vin12()).unwrap();
        let mut out = [decode(0).unwrap(); 2];
        assert!(matches!(
            adc.convert_sequence(&mut out),
            Err(Error::ChannelMismatch {
                expected: Channel::Vin2,
                got: Channel::Vin1,
                ..
            })
        ));
        adc.release().done();
    }

    #[test]
    fn sequence_refuses_before_configuration() {
        let mut adc = Ad7997::new(Mock::new(&[]), ADDR);
        let mut out = [decode(0).unwrap(); 8];
        assert_eq!(adc.convert_sequence(&mut out), Err(Error::NotConfigured));
        adc.release().done();
    }

    #[test]
    fn bus_errors_keep_their_kind() {
        use embedded_hal::i2c::NoAcknowledgeSource;
        let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);
        let mut adc = Ad7997::new(
            Mock::new(&[
                T::write_read(ADDR, vec![0x80], vec![0, 0]).with_error(nack),
                T::write_read(ADDR, vec![0x80], vec![0, 0]).with_error(ErrorKind::Bus),
            ]),
            ADDR,
        );
        let e = adc.convert(Channel::Vin1).unwrap_err();
        assert_eq!(e.bus_kind(), Some(nack));
        let e = adc.convert(Channel::Vin1).unwrap_err();
        assert_eq!(e.bus_kind(), Some(ErrorKind::Bus));
        adc.release().done();
    }

    #[test]
    fn decode_every_channel_id_and_the_edge_codes() {
        for id in 0u16..8 {
            for code in [0u16, 1, 512, 1022, 1023] {
                let word = id << 12 | code << 2;
                let r = decode(word).unwrap();
                assert_eq!(r.channel.index() as u16, id);
                assert_eq!(r.code, code);
                assert!(!r.alert);
                let r = decode(word | 0x8000).unwrap();
                assert!(r.alert);
                assert_eq!((r.channel.index() as u16, r.code), (id, code));
            }
        }
        // Written out: VIN8 full scale with alert = 0xFFFC; VIN1 zero = 0.
        assert_eq!(
            decode(0xFFFC).unwrap(),
            Reading {
                channel: Channel::Vin8,
                code: 1023,
                alert: true
            }
        );
        for word in [0x0001u16, 0x0002, 0x0003, 0xFFFF] {
            assert_eq!(decode(word), Err(DecodeError::Padding { word }));
        }
    }

    #[test]
    fn limits_hysteresis_and_alert_status() {
        let mut adc = Ad7997::new(
            Mock::new(&[
                // CH2's DATA_LOW is register 0x07, DATA_HIGH 0x08, hysteresis
                // 0x09; 10-bit values sit at bits 11..2: 100 -> 0x0190,
                // 900 -> 0x0E10, 4 -> 0x0010.
                T::write(ADDR, vec![0x07, 0x01, 0x90]),
                T::write(ADDR, vec![0x08, 0x0E, 0x10]),
                T::write(ADDR, vec![0x09, 0x00, 0x10]),
                T::write_read(ADDR, vec![0x07], vec![0x01, 0x90]),
                T::write_read(ADDR, vec![0x08], vec![0x0E, 0x10]),
                // Alert status 0x01 (register 1): CH1 below its low limit;
                // 0x08: CH2 above its high limit. Clear by writing 0xFF.
                T::write_read(ADDR, vec![0x01], vec![0x09]),
                T::write(ADDR, vec![0x01, 0xFF]),
                // Cycle timer (register 3) off.
                T::write(ADDR, vec![0x03, 0x00]),
            ]),
            ADDR,
        );
        adc.set_limits(Channel::Vin2, 100, 900).unwrap();
        adc.set_hysteresis(Channel::Vin2, 4).unwrap();
        assert_eq!(adc.limits(Channel::Vin2).unwrap(), (100, 900));
        let st = adc.alert_status().unwrap();
        assert!(st.below_low(Channel::Vin1) && !st.above_high(Channel::Vin1));
        assert!(st.above_high(Channel::Vin2) && !st.below_low(Channel::Vin2));
        adc.clear_alert_status().unwrap();
        adc.set_cycle_timer(CycleTimer::Disabled).unwrap();
        assert_eq!(
            adc.set_limits(Channel::Vin5, 0, 1),
            Err(Error::NoLimitRegisters(Channel::Vin5))
        );
        assert_eq!(
            adc.set_limits(Channel::Vin1, 0, 1024),
            Err(Error::CodeOutOfRange(1024))
        );
        adc.release().done();
    }

    #[test]
    fn channel_numbers_follow_the_datasheet() {
        assert_eq!(Channel::from_number(1), Some(Channel::Vin1));
        assert_eq!(Channel::from_number(8), Some(Channel::Vin8));
        assert_eq!(Channel::from_number(0), None);
        assert_eq!(Channel::from_number(9), None);
        assert_eq!(Channel::Vin3.to_string(), "VIN3");
        let set: ChannelSet = [Channel::Vin7, Channel::Vin2].into_iter().collect();
        assert_eq!(
            set.iter().collect::<Vec<_>>(),
            [Channel::Vin2, Channel::Vin7]
        );
    }
}
