//! A simulated AD7997 on a simulated pack: an [`embedded_hal::i2c::I2c`]
//! that answers the driver's transactions as the chip does, so the driver,
//! front-end and sampler run on it unchanged.
//!
//! The analog side is a [`SimPack`] (the Chen–Rincón-Mora model under a
//! load) seen through a [`SensorModel`] (divider, hall sensor, their gain,
//! offset and noise errors, 10-bit quantisation). With `[adc.temperature]`
//! the chip also answers the thermistor's input: the configured NTC and
//! divider at the pack's temperature ([`SimPack::at_temperature`],
//! [`SimControl::set_temperature`]; no thermal model, no noise), so the
//! temperature path runs end to end. Time comes from the
//! [`Clock`] the sampler also uses, so in virtual time the pack discharges
//! exactly as fast as the sampler samples.
//!
//! Faults are injected through the [`SimControl`] handle while the sampler
//! owns the chip on its thread: no acknowledge, a bus error, a stuck code,
//! a wrong channel id, a corrupted byte, a power cycle, a hung bus. A fault
//! lasts a number of transactions, until cleared, or over a window of the
//! chip's clock ([`SimControl::inject_between`]), which is what a lockstep
//! run needs: its sampler runs a whole tick, retries and timeouts included,
//! within one call, so only the chip can tell when in that tick the fault
//! ended.
//!
//! Modelled: the address-pointer byte with command bits (single channel,
//! sequence), the configuration, cycle timer, alert status, limit and
//! hysteresis registers, alert flagging for CH1–CH4 (without hysteresis on
//! release), command mode ending at STOP. Not modelled: modes 1 and 3
//! (CONVST pin, cycle timer conversions), BUSY timing, clock stretching.
//! The power-up configuration is taken as 0x0000 (ALERT/BUSY disabled, as
//! the datasheet says; channel enables unverified), which is why the driver
//! always writes it.

use std::sync::{Arc, Mutex, MutexGuard};

use embedded_hal::i2c::{ErrorKind, ErrorType, I2c, NoAcknowledgeSource, Operation};
use rand::SeedableRng;
use rand::rngs::StdRng;

use crate::battery::model::{Mismatch, PackModel, PackState};
use crate::battery::profile::Profile;
use crate::hw::AdcConfig;
use crate::hw::ad7997::Channel;
use crate::hw::clock::Clock;
use crate::hw::thermistor::Thermistor;
use crate::sim::sensors::SensorModel;
use crate::units::{Amps, Celsius, Seconds, Volts};

/// The load on a simulated pack: amps (positive discharging) at a time.
pub type Load = Box<dyn FnMut(f64) -> f64 + Send>;

/// Longest step of the pack model between two conversions; its parameters
/// depend on SOC, so a long gap is integrated in pieces.
const MAX_PACK_STEP_S: f64 = 0.5;

/// A simulated pack's temperature unless set otherwise: a room.
pub const ROOM_TEMPERATURE: Celsius = Celsius(25.0);

/// A pack under a load, advanced in time on demand.
pub struct SimPack {
    model: PackModel,
    state: PackState,
    load: Load,
    t: f64,
    amps: f64,
    temperature: Celsius,
}

impl std::fmt::Debug for SimPack {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimPack")
            .field("state", &self.state)
            .field("t", &self.t)
            .field("amps", &self.amps)
            .finish_non_exhaustive()
    }
}

/// The pack's true state at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PackTruth {
    /// When.
    pub t: Seconds,
    /// Terminal voltage.
    pub volts: Volts,
    /// Load current, positive discharging.
    pub amps: Amps,
    /// State of charge as a fraction.
    pub soc: f64,
    /// The pack's temperature.
    pub temperature: Celsius,
}

impl SimPack {
    /// The pack of `profile`, differing from it by `mismatch`, rested at
    /// `soc` (a fraction) at time `t0`, under `load`.
    pub fn new(profile: &Profile, mismatch: Mismatch, soc: f64, t0: Seconds, load: Load) -> Self {
        let mut pack = Self {
            model: PackModel::new(profile, mismatch),
            state: PackState::rested(soc),
            load,
            t: if t0.0.is_finite() { t0.0 } else { 0.0 },
            amps: 0.0,
            temperature: ROOM_TEMPERATURE,
        };
        pack.amps = (pack.load)(pack.t);
        pack
    }

    /// The same pack at temperature `t` (default [`ROOM_TEMPERATURE`]).
    pub fn at_temperature(self, t: Celsius) -> Self {
        Self {
            temperature: t,
            ..self
        }
    }

    /// Integrates the pack up to `t` and returns its state there.
    pub fn advance_to(&mut self, t: Seconds) -> PackTruth {
        while t.0.is_finite() && t.0 > self.t {
            let dt = (t.0 - self.t).min(MAX_PACK_STEP_S);
            self.state.step(&self.model, self.amps, dt);
            // Land on `t` exactly, so the truth's time equals the clock's.
            self.t = if dt < MAX_PACK_STEP_S {
                t.0
            } else {
                self.t + dt
            };
            let amps = (self.load)(self.t);
            self.amps = if amps.is_finite() { amps } else { 0.0 };
        }
        self.truth()
    }

    /// The state at the last time advanced to.
    pub fn truth(&self) -> PackTruth {
        PackTruth {
            t: Seconds(self.t),
            volts: Volts(self.state.terminal_voltage(&self.model, self.amps)),
            amps: Amps(self.amps),
            soc: self.state.soc,
            temperature: self.temperature,
        }
    }
}

/// A fault the simulated chip can be made to show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// Nobody acknowledges the address (unplugged, unpowered).
    NoAcknowledge,
    /// The transfer fails with a bus error (noise, a stuck SDA).
    BusError,
    /// Every conversion of `channel` returns `code`.
    StuckCode { channel: Channel, code: u16 },
    /// Result words name the next channel up (VIN8 wraps to VIN1): what a
    /// floating CONVST pin does to command-mode reads.
    WrongChannelId,
    /// Byte `index` of each read is XORed with `xor`.
    CorruptByte { index: usize, xor: u8 },
    /// The chip loses power once and comes back with its power-up
    /// registers (one transaction's worth; the count is ignored).
    PowerCycle,
    /// A device holds SCL low: each transfer blocks the calling thread for
    /// `wall_ms` of wall time, whatever the chip's clock, then fails with a
    /// bus error, as a Linux I2C driver does at its timeout (ETIMEDOUT).
    /// For tests at wall speed.
    Hang { wall_ms: u32 },
    /// As [`Fault::Hang`], on the chip's clock instead of the wall's: each
    /// transfer waits `timeout_ms` on the clock the chip shares with the
    /// sampler (in virtual time the clock jumps ahead, so a lockstep
    /// sampler comes out of the tick that much later; on a scaled
    /// monotonic clock the thread sleeps), then fails with a bus error.
    HangOnClock { timeout_ms: u32 },
}

/// Linux's default I2C adapter timeout (one second, `HZ` jiffies, when a
/// bus driver sets none): how long a transfer on a held bus blocks before
/// it fails.
pub const LINUX_I2C_TIMEOUT_MS: u32 = 1000;

#[derive(Debug, Clone, Copy)]
struct ActiveFault {
    fault: Fault,
    /// Transactions left; `None` until cleared.
    remaining: Option<u32>,
    /// Only transactions starting in `[from, until)` of the chip's clock
    /// see it (`None`: every one); gone once the clock passes `until`.
    window: Option<(f64, f64)>,
}

impl ActiveFault {
    fn applies_at(&self, now: f64) -> bool {
        self.window
            .is_none_or(|(from, until)| now >= from && now < until)
    }

    /// Whether it has nothing more to do from `now` on (a power cycle that
    /// applied is over too, see the transaction).
    fn over_at(&self, now: f64) -> bool {
        self.remaining == Some(0) || self.window.is_some_and(|(_, until)| now >= until)
    }
}

/// Counters of what the chip has seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SimStats {
    /// Transactions addressed to the chip, failed ones included.
    pub transactions: u64,
    /// Channel conversions performed.
    pub conversions: u64,
    /// Writes to the configuration register.
    pub config_writes: u64,
    /// Injected power cycles that took effect.
    pub power_cycles: u64,
}

#[derive(Debug)]
struct Shared {
    pack: SimPack,
    faults: Vec<ActiveFault>,
    stats: SimStats,
    last_truth: Option<PackTruth>,
}

/// The test's and the simulator's handle on a chip owned by someone else:
/// inject faults, read the pack's truth.
#[derive(Debug, Clone)]
pub struct SimControl {
    shared: Arc<Mutex<Shared>>,
}

fn lock(m: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    // A panic elsewhere must not take the simulated chip down with it.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl SimControl {
    /// Makes the chip show `fault` for the next `transactions` transactions
    /// (`None`: until [`Self::clear_faults`]).
    pub fn inject(&self, fault: Fault, transactions: Option<u32>) {
        lock(&self.shared).faults.push(ActiveFault {
            fault,
            remaining: transactions,
            window: None,
        });
    }

    /// Makes the chip show `fault` to every transaction that starts from
    /// `from` until `until` on the chip's clock (a power cycle: the first
    /// of them only). Nothing happens for an empty or non-finite window.
    pub fn inject_between(&self, fault: Fault, from: Seconds, until: Seconds) {
        if !(from.0.is_finite() && until.0.is_finite() && until.0 > from.0) {
            return;
        }
        lock(&self.shared).faults.push(ActiveFault {
            fault,
            remaining: None,
            window: Some((from.0, until.0)),
        });
    }

    /// Sets the pack's temperature from the next transaction on.
    pub fn set_temperature(&self, t: Celsius) {
        lock(&self.shared).pack.temperature = t;
    }

    /// Removes every fault.
    pub fn clear_faults(&self) {
        lock(&self.shared).faults.clear();
    }

    /// The pack's state at the chip's latest conversion (or at the start).
    pub fn truth(&self) -> PackTruth {
        let s = lock(&self.shared);
        s.last_truth.unwrap_or_else(|| s.pack.truth())
    }

    /// Integrates the pack up to `t` and returns its state there: the
    /// simulator's physics step, which sets the load the pack integrates.
    pub fn advance_to(&self, t: Seconds) -> PackTruth {
        lock(&self.shared).pack.advance_to(t)
    }

    /// What the chip has seen so far.
    pub fn stats(&self) -> SimStats {
        lock(&self.shared).stats
    }
}

/// The chip's registers, as after power-up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Registers {
    pointer: u8,
    config: u16,
    cycle_timer: u8,
    alert_status: u8,
    low: [u16; 4],
    high: [u16; 4],
    hysteresis: [u16; 4],
    result: u16,
}

impl Registers {
    fn power_up() -> Self {
        Self {
            pointer: 0,
            config: 0x0000,
            cycle_timer: 0,
            alert_status: 0,
            // Datasheet: DATA_HIGH full scale, DATA_LOW zero, hysteresis 2
            // LSBs on the AD7997; 10-bit values sit at bits 11..2.
            low: [0; 4],
            high: [0x0FFC; 4],
            hysteresis: [2 << 2; 4],
            result: 0,
        }
    }
}

/// What the command bits of the last pointer byte asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Command {
    None,
    Single(Channel),
    Sequence { next: usize },
}

/// The simulated AD7997.
#[derive(Debug)]
pub struct SimAd7997<C> {
    address: u8,
    voltage: Channel,
    current: Channel,
    thermistor: Option<(Channel, Thermistor)>,
    sensors: SensorModel,
    clock: C,
    rng: StdRng,
    regs: Registers,
    command: Command,
    shared: Arc<Mutex<Shared>>,
}

/// A sensor chain with the nominal values of `adc` (reference, divider,
/// sensitivity at the sensor's actual supply, zero) and the errors
/// (gains, offset, noise) of `errors`, so a front-end configured from `adc`
/// reads it as the real installation would.
pub fn sensor_chain(adc: &AdcConfig, errors: &SensorModel) -> SensorModel {
    let c = &adc.current;
    let supply = if c.ratiometric {
        adc.reference_v
    } else {
        c.supply_v
    };
    let sign = if c.invert { -1.0 } else { 1.0 };
    SensorModel {
        reference_v: adc.reference_v,
        bits: 10,
        divider_ratio: adc.voltage.divider_ratio,
        sensitivity_v_per_a: sign * c.sensitivity_mv_per_a / 1000.0 * supply / c.rated_supply_v,
        zero_fraction: c.zero_fraction * supply / adc.reference_v,
        oversample: adc.oversample,
        ..errors.clone()
    }
}

impl<C: Clock> SimAd7997<C> {
    /// A chip at `adc.address` with the pack on `adc.voltage_channel` and
    /// the sensor on `adc.current_channel`, read through `sensors`
    /// (see [`sensor_chain`]), and the thermistor of `adc.temperature` on
    /// its channel; `seed` fixes the noise. Channels out of range fall back
    /// to VIN1 and VIN2 (a thermistor that does not validate is left out).
    pub fn new(
        adc: &AdcConfig,
        sensors: SensorModel,
        pack: SimPack,
        clock: C,
        seed: u64,
    ) -> (Self, SimControl) {
        let shared = Arc::new(Mutex::new(Shared {
            pack,
            faults: Vec::new(),
            stats: SimStats::default(),
            last_truth: None,
        }));
        let chip = Self {
            address: adc.address,
            voltage: adc.voltage_input().unwrap_or(Channel::Vin1),
            current: adc.current_input().unwrap_or(Channel::Vin2),
            thermistor: adc
                .temperature
                .as_ref()
                .and_then(|t| Some((Channel::from_number(t.channel)?, Thermistor::new(t).ok()?))),
            sensors,
            clock,
            rng: StdRng::seed_from_u64(seed),
            regs: Registers::power_up(),
            command: Command::None,
            shared: shared.clone(),
        };
        (chip, SimControl { shared })
    }

    fn enabled(&self) -> impl Iterator<Item = Channel> + '_ {
        Channel::ALL
            .into_iter()
            .filter(|c| self.regs.config & (1 << (4 + c.index())) != 0)
    }

    fn convert(&mut self, ch: Channel, truth: &PackTruth, faults: &[ActiveFault]) -> u16 {
        let mut code = if ch == self.voltage {
            self.sensors.voltage_code(truth.volts.0, &mut self.rng)
        } else if ch == self.current {
            self.sensors.current_code(truth.amps.0, &mut self.rng)
        } else if let Some((_, t)) = self.thermistor.as_ref().filter(|(c, _)| *c == ch) {
            let code = t.code_at(truth.temperature).floor();
            if code.is_finite() {
                code.clamp(0.0, 1023.0) as u16
            } else {
                0
            }
        } else {
            0
        };
        let mut id = ch.index();
        for f in faults {
            match f.fault {
                Fault::StuckCode { channel, code: c } if channel == ch => code = c.min(1023),
                Fault::WrongChannelId => id = (id + 1) % 8,
                _ => {}
            }
        }
        if let Some(i) = (ch.index() < 4).then_some(ch.index() as usize) {
            let shifted = code << 2;
            if shifted < self.regs.low[i] {
                self.regs.alert_status |= 1 << (2 * i);
            }
            if shifted > self.regs.high[i] {
                self.regs.alert_status |= 1 << (2 * i + 1);
            }
        }
        let alert = if self.regs.alert_status != 0 {
            0x8000
        } else {
            0
        };
        let word = alert | u16::from(id) << 12 | code << 2;
        self.regs.result = word;
        word
    }

    fn handle_write(&mut self, bytes: &[u8], stats: &mut SimStats) {
        let Some((&pointer, data)) = bytes.split_first() else {
            return;
        };
        self.regs.pointer = pointer & 0x0F;
        self.command = match pointer >> 4 {
            0b0111 => Command::Sequence { next: 0 },
            c @ 0b1000..=0b1111 => {
                Command::Single(Channel::from_index(c - 0b1000).unwrap_or(Channel::Vin1))
            }
            _ => Command::None,
        };
        let word = (data.len() >= 2).then(|| u16::from_be_bytes([data[0], data[1]]));
        match (self.regs.pointer, data.first(), word) {
            (0x2, _, Some(w)) => {
                stats.config_writes += 1;
                let mut w = w & 0x0FFF;
                if w & 0b110 == 0b110 {
                    // ALERT EN and BUSY/ALERT together reset the alerts and
                    // read back as ALERT.
                    self.regs.alert_status = 0;
                    w &= !0b010;
                }
                self.regs.config = w;
            }
            (0x1, Some(&b), _) => self.regs.alert_status &= !b,
            (0x3, Some(&b), _) => self.regs.cycle_timer = b & 0b111,
            (p @ 0x4..=0xF, _, Some(w)) => {
                let (ch, which) = (usize::from((p - 4) / 3), (p - 4) % 3);
                let w = w & 0x0FFF;
                match which {
                    0 => self.regs.low[ch] = w,
                    1 => self.regs.high[ch] = w,
                    _ => self.regs.hysteresis[ch] = w,
                }
            }
            _ => {}
        }
    }

    fn handle_read(
        &mut self,
        buf: &mut [u8],
        truth: &PackTruth,
        faults: &[ActiveFault],
        stats: &mut SimStats,
    ) {
        let p = self.regs.pointer;
        match p {
            0x0 => {
                for pair in buf.chunks_mut(2) {
                    let word = match self.command {
                        Command::None => self.regs.result,
                        Command::Single(ch) => {
                            stats.conversions += 1;
                            self.convert(ch, truth, faults)
                        }
                        Command::Sequence { next } => {
                            let seq: Vec<Channel> = self.enabled().collect();
                            if seq.is_empty() {
                                0
                            } else {
                                stats.conversions += 1;
                                self.command = Command::Sequence { next: next + 1 };
                                self.convert(seq[next % seq.len()], truth, faults)
                            }
                        }
                    };
                    let bytes = word.to_be_bytes();
                    pair.copy_from_slice(&bytes[..pair.len()]);
                }
            }
            _ => {
                let value: u16 = match p {
                    0x1 => u16::from(self.regs.alert_status) << 8,
                    0x2 => self.regs.config,
                    0x3 => u16::from(self.regs.cycle_timer) << 8,
                    _ => {
                        let (ch, which) = (usize::from((p - 4) / 3), (p - 4) % 3);
                        match which {
                            0 => self.regs.low[ch],
                            1 => self.regs.high[ch],
                            _ => self.regs.hysteresis[ch],
                        }
                    }
                };
                // 8-bit registers are one byte, 16-bit ones two, big-endian;
                // further bytes read as zero.
                let bytes = value.to_be_bytes();
                let width = if matches!(p, 0x1 | 0x3) { 1 } else { 2 };
                for (i, b) in buf.iter_mut().enumerate() {
                    *b = if i < width { bytes[i] } else { 0 };
                }
            }
        }
    }
}

impl<C> ErrorType for SimAd7997<C> {
    type Error = ErrorKind;
}

impl<C: Clock> I2c for SimAd7997<C> {
    fn transaction(
        &mut self,
        address: u8,
        operations: &mut [Operation<'_>],
    ) -> Result<(), Self::Error> {
        if address != self.address {
            return Err(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address));
        }
        let shared = self.shared.clone();
        let mut guard = lock(&shared);
        let s = &mut *guard;
        s.stats.transactions += 1;
        let started = self.clock.now();
        let faults: Vec<ActiveFault> = s
            .faults
            .iter()
            .filter(|f| f.applies_at(started.0))
            .copied()
            .collect();
        for f in &mut s.faults {
            if f.applies_at(started.0)
                && let Some(n) = &mut f.remaining
            {
                *n = n.saturating_sub(1);
            }
        }
        s.faults.retain(|f| {
            !(f.over_at(started.0) || (f.fault == Fault::PowerCycle && f.applies_at(started.0)))
        });
        if faults.iter().any(|f| f.fault == Fault::PowerCycle) {
            s.stats.power_cycles += 1;
            self.regs = Registers::power_up();
            self.command = Command::None;
        }
        if faults.iter().any(|f| f.fault == Fault::NoAcknowledge) {
            return Err(ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address));
        }
        if faults.iter().any(|f| f.fault == Fault::BusError) {
            return Err(ErrorKind::Bus);
        }
        if let Some(wall_ms) = faults.iter().find_map(|f| match f.fault {
            Fault::Hang { wall_ms } => Some(wall_ms),
            _ => None,
        }) {
            // Not under the lock: the test clears the fault meanwhile.
            drop(guard);
            std::thread::sleep(std::time::Duration::from_millis(u64::from(wall_ms)));
            return Err(ErrorKind::Bus);
        }
        if let Some(timeout_ms) = faults.iter().find_map(|f| match f.fault {
            Fault::HangOnClock { timeout_ms } => Some(timeout_ms),
            _ => None,
        }) {
            // A transfer that started on the held bus waits out the whole
            // timeout, even if the bus is let go meanwhile.
            drop(guard);
            self.clock
                .sleep_until(Seconds(started.0 + f64::from(timeout_ms) / 1000.0));
            return Err(ErrorKind::Bus);
        }
        let truth = s.pack.advance_to(self.clock.now());
        s.last_truth = Some(truth);
        let mut read_index = 0usize;
        for op in operations.iter_mut() {
            match op {
                Operation::Write(bytes) => self.handle_write(bytes, &mut s.stats),
                Operation::Read(buf) => {
                    self.handle_read(buf, &truth, &faults, &mut s.stats);
                    for f in &faults {
                        if let Fault::CorruptByte { index, xor } = f.fault
                            && let Some(b) =
                                index.checked_sub(read_index).and_then(|i| buf.get_mut(i))
                        {
                            *b ^= xor;
                        }
                    }
                    read_index += buf.len();
                }
            }
        }
        // Command mode ends with the STOP.
        self.command = Command::None;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hw::ad7997::{Ad7997, ChannelSet, Configuration, Error};
    use crate::hw::clock::ManualClock;

    fn chip(errors: &SensorModel) -> (SimAd7997<Arc<ManualClock>>, SimControl, Arc<ManualClock>) {
        let clock = Arc::new(ManualClock::new(0.0));
        // The bench's ±50 A ACS756 (40 mV/A), whose codes the tests work
        // out by hand.
        let mut adc = AdcConfig::default();
        adc.current.sensitivity_mv_per_a = 40.0;
        adc.current.range_a = 50.0;
        let profile = Profile::builtin("zippy-5000-4s").unwrap();
        let pack = SimPack::new(
            &profile,
            Mismatch::NONE,
            1.0,
            Seconds(0.0),
            Box::new(|_| 10.0),
        );
        let (chip, ctl) = SimAd7997::new(&adc, sensor_chain(&adc, errors), pack, clock.clone(), 7);
        (chip, ctl, clock)
    }

    fn quiet() -> SensorModel {
        SensorModel {
            current_noise_a: 0.0,
            voltage_noise_v: 0.0,
            ..SensorModel::ideal()
        }
    }

    fn vin12() -> Configuration {
        Configuration {
            channels: ChannelSet::empty().with(Channel::Vin1).with(Channel::Vin2),
            i2c_filter: true,
            ..Configuration::default()
        }
    }

    #[test]
    fn the_thermistor_reads_the_packs_temperature_through_the_sampler() {
        use crate::hw::sampler::{Sampler, SamplerEvent, SamplingConfig};
        use crate::hw::thermistor::TemperatureChannelConfig;
        let clock = Arc::new(ManualClock::new(0.0));
        let adc = AdcConfig {
            temperature: Some(TemperatureChannelConfig::beta_10k(3)),
            ..AdcConfig::default()
        };
        let profile = Profile::builtin("zippy-5000-4s").unwrap();
        let pack = SimPack::new(
            &profile,
            Mismatch::NONE,
            1.0,
            Seconds(0.0),
            Box::new(|_| 0.0),
        )
        .at_temperature(Celsius(40.0));
        let (chip, ctl) =
            SimAd7997::new(&adc, sensor_chain(&adc, &quiet()), pack, clock.clone(), 7);
        let mut s = Sampler::new(chip, &adc, &SamplingConfig::default(), 4, clock).unwrap();
        let mut read = || match s.step()[0] {
            SamplerEvent::Sample { sample, .. } => sample,
            other => panic!("{other:?}"),
        };
        // 40 °C: 5 758 Ω, 0.3654 of REFIN, code 374; read back as its
        // step's middle, 39.96 °C.
        let got = read();
        assert!(got.is_usable(), "{got:?}");
        assert_eq!(got.raw.unwrap().temperature, Some(374));
        let t = got.temperature.unwrap().0;
        assert!((t - 40.0).abs() < 0.1, "{t}");
        assert_eq!(ctl.truth().temperature, Celsius(40.0));
        // A colder pack, then an open thermistor (the input pulled to full
        // scale): unknown, and the voltage and current still usable.
        ctl.set_temperature(Celsius(-5.0));
        let t = read().temperature.unwrap().0;
        assert!((t + 5.0).abs() < 0.2, "{t}");
        ctl.inject(
            Fault::StuckCode {
                channel: Channel::Vin3,
                code: 1023,
            },
            None,
        );
        let got = read();
        assert!(got.is_usable(), "{got:?}");
        assert_eq!(got.temperature, None);
    }

    #[test]
    fn answers_like_the_datasheet_byte_for_byte() {
        let (mut c, _, _) = chip(&quiet());
        // Power-up configuration reads 0x0000; a write reads back.
        let mut b = [0u8; 2];
        c.write_read(0x21, &[0x02], &mut b).unwrap();
        assert_eq!(b, [0x00, 0x00]);
        c.write(0x21, &[0x02, 0x00, 0x38]).unwrap();
        c.write_read(0x21, &[0x02], &mut b).unwrap();
        assert_eq!(b, [0x00, 0x38]);
        // VIN1 carries 16.8 V - sag: quantised through the 1:4.7 divider on
        // 5 V, VIN2 10 A on 40 mV/A around 2.5 V: code floor((2.5 + 0.4) /
        // 5 * 1024) = 593 = 0x251, word 0x1000 | 0x251 << 2 = 0x1944.
        c.write_read(0x21, &[0x90], &mut b).unwrap();
        assert_eq!(b, [0x19, 0x44]);
        let mut seq = [0u8; 4];
        c.write_read(0x21, &[0x70], &mut seq).unwrap();
        assert_eq!(seq[0] >> 4, 0x0, "VIN1 first");
        assert_eq!(&seq[2..], &[0x19, 0x44]);
        // Nobody at another address.
        assert!(matches!(
            c.write(0x22, &[0x00]),
            Err(ErrorKind::NoAcknowledge(_))
        ));
    }

    #[test]
    fn a_hung_bus_blocks_the_caller_then_times_out_with_a_bus_error() {
        let (mut c, ctl, clock) = chip(&quiet());
        ctl.inject(Fault::Hang { wall_ms: 30 }, Some(1));
        let t0 = std::time::Instant::now();
        let mut b = [0u8; 2];
        assert_eq!(c.write_read(0x21, &[0x02], &mut b), Err(ErrorKind::Bus));
        assert!(t0.elapsed() >= std::time::Duration::from_millis(30));
        assert_eq!(clock.now(), Seconds(0.0), "wall time, not the chip's clock");
        // One transaction's worth: the next one answers.
        c.write_read(0x21, &[0x02], &mut b).unwrap();
    }

    #[test]
    fn a_fault_window_on_the_chips_clock_and_a_hang_that_moves_it() {
        let (mut c, ctl, clock) = chip(&quiet());
        ctl.inject_between(Fault::NoAcknowledge, Seconds(1.0), Seconds(2.0));
        let mut b = [0u8; 2];
        c.write_read(0x21, &[0x02], &mut b).unwrap();
        clock.advance(1.0);
        assert!(matches!(
            c.write_read(0x21, &[0x02], &mut b),
            Err(ErrorKind::NoAcknowledge(_))
        ));
        clock.advance(1.0);
        c.write_read(0x21, &[0x02], &mut b).unwrap();
        // A held bus, on the clock: the transfer that starts inside the
        // window waits out the whole timeout, later ones answer.
        ctl.inject_between(
            Fault::HangOnClock { timeout_ms: 1000 },
            Seconds(2.5),
            Seconds(3.0),
        );
        clock.advance(0.75);
        assert_eq!(c.write_read(0x21, &[0x02], &mut b), Err(ErrorKind::Bus));
        assert_eq!(clock.now(), Seconds(3.75));
        c.write_read(0x21, &[0x02], &mut b).unwrap();
        assert_eq!(clock.now(), Seconds(3.75));
    }

    #[test]
    fn the_driver_runs_on_it_and_each_fault_shows() {
        let (c, ctl, _) = chip(&quiet());
        let mut adc = Ad7997::new(c, 0x21);
        adc.configure(&vin12()).unwrap();
        assert_eq!(adc.convert(Channel::Vin2).unwrap().code, 593);

        ctl.inject(Fault::NoAcknowledge, Some(1));
        assert!(matches!(
            adc.convert(Channel::Vin2),
            Err(Error::I2c(ErrorKind::NoAcknowledge(_)))
        ));
        assert!(adc.convert(Channel::Vin2).is_ok(), "one transaction only");

        ctl.inject(Fault::BusError, Some(1));
        assert_eq!(adc.convert(Channel::Vin2), Err(Error::I2c(ErrorKind::Bus)));

        ctl.inject(Fault::WrongChannelId, Some(1));
        assert!(matches!(
            adc.convert(Channel::Vin2),
            Err(Error::ChannelMismatch {
                expected: Channel::Vin2,
                got: Channel::Vin3,
                ..
            })
        ));

        ctl.inject(
            Fault::CorruptByte {
                index: 1,
                xor: 0x01,
            },
            Some(1),
        );
        assert!(matches!(adc.convert(Channel::Vin2), Err(Error::Decode(_))));
        ctl.inject(
            Fault::CorruptByte {
                index: 0,
                xor: 0x10,
            },
            Some(1),
        );
        assert!(matches!(
            adc.convert(Channel::Vin2),
            Err(Error::ChannelMismatch { .. })
        ));

        ctl.inject(
            Fault::StuckCode {
                channel: Channel::Vin2,
                code: 1023,
            },
            None,
        );
        assert_eq!(adc.convert(Channel::Vin2).unwrap().code, 1023);
        ctl.clear_faults();
        assert_eq!(adc.convert(Channel::Vin2).unwrap().code, 593);

        ctl.inject(Fault::PowerCycle, None);
        let mut out = [adc.convert(Channel::Vin1).unwrap(); 2];
        // The chip forgot its sequence: the second word is not VIN2.
        assert!(adc.convert_sequence(&mut out).is_err());
        adc.configure(&vin12()).unwrap();
        assert_eq!(adc.convert_sequence(&mut out).unwrap(), 2);
        assert_eq!(ctl.stats().power_cycles, 1);
    }

    #[test]
    fn alerts_follow_the_limits() {
        let (c, _, _) = chip(&quiet());
        let mut adc = Ad7997::new(c, 0x21);
        adc.set_limits(Channel::Vin2, 0, 500).unwrap();
        let r = adc.convert(Channel::Vin2).unwrap();
        assert!(r.alert);
        assert!(adc.alert_status().unwrap().above_high(Channel::Vin2));
        adc.clear_alert_status().unwrap();
        assert!(!adc.alert_status().unwrap().any());
    }

    #[test]
    fn the_pack_discharges_with_the_clock() {
        let (mut c, ctl, clock) = chip(&quiet());
        let mut b = [0u8; 2];
        c.write_read(0x21, &[0x80], &mut b).unwrap();
        let soc0 = ctl.truth().soc;
        clock.advance(60.0);
        c.write_read(0x21, &[0x80], &mut b).unwrap();
        let t = ctl.truth();
        assert_eq!(t.t, Seconds(60.0));
        // 10 A for a minute out of 5 Ah: 1/30 of the charge.
        let profile = Profile::builtin("zippy-5000-4s").unwrap();
        let expected = 600.0 / profile.charge_capacity_c();
        assert!((soc0 - t.soc - expected).abs() < 1e-9);
    }
}
