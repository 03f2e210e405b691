//! The sampling policy: read the pack at a fixed rate, retry a failed
//! transfer a bounded number of times, mark the data stale after a while
//! without a good sample, and find the chip again by itself when the bus
//! comes back.
//!
//! [`Sampler`] is the policy as a plain blocking step function over any
//! [`I2c`] bus and any [`Clock`]: tests drive it tick by tick in virtual
//! time. [`spawn`] runs it on its own OS thread (blocking I2C never touches
//! the async runtime) and hands its events over in batches
//! ([`SamplerEvents`]).
//!
//! Policy, per tick:
//! 1. Wait for the tick (the rate's period, phase kept; missed ticks are
//!    skipped and counted, not caught up).
//! 2. If the chip is not known to be configured (start-up, or any failure
//!    since: it may have lost power), turn its cycle timer off and write
//!    and verify the configuration register.
//! 3. Read `oversample` sequence conversions (voltage, current and, with
//!    `[adc.temperature]`, the thermistor: see [`Inputs`]). A failed transfer, a wrong
//!    channel id or a corrupted word is retried up to `retries` times after
//!    `retry_backoff_us`, doubling each time; validation keeps the whole
//!    backoff inside one period.
//! 4. Emit [`SamplerEvent::Sample`]: the front-end's sample, or an invalid
//!    one ([`InvalidReason::BusError`] / [`InvalidReason::BadResponse`])
//!    when every attempt failed, so the pipeline stops trusting the data at
//!    once rather than only when it turns stale.
//! 5. After `stale_after_ms` without a usable sample, emit
//!    [`SamplerEvent::Stale`] once. While stale and the bus keeps failing,
//!    ticks slow to a reconnect backoff (`reconnect_min_ms` doubling to
//!    `reconnect_max_ms`) instead of hammering a dead bus at full rate.
//! 6. The first usable sample after that emits [`SamplerEvent::Recovered`]
//!    and the normal rate resumes.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

use embedded_hal::i2c::{ErrorKind, I2c};
use serde::{Deserialize, Serialize};
use tokio::sync::mpsc::error::TryRecvError;
use tokio::sync::{Notify, mpsc};

use crate::hw::AdcConfig;
use crate::hw::ad7997::{
    Ad7997, Channel, ChannelSet, Configuration, CycleTimer, DecodeError, Error, MAX_SEQUENCE,
    PinMode, Reading,
};
use crate::hw::clock::Clock;
use crate::hw::frontend::FrontEnd;
use crate::sample::{InvalidReason, RawCounts, Sample};
use crate::units::Seconds;
use crate::validate::{FieldError, check_range};

/// `[sampling]`: how often and how stubbornly the ADC is read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplingConfig {
    /// Samples per second, up to the paper's 512 Hz control rate.
    pub rate_hz: f64,
    /// Extra attempts after a failed read within one tick.
    pub retries: u32,
    /// Wait before the first retry; doubles for each further one.
    pub retry_backoff_us: u64,
    /// No usable sample for this long: the data are stale.
    pub stale_after_ms: u64,
    /// While stale with a failing bus, the first reconnect wait; doubles up
    /// to `reconnect_max_ms`.
    pub reconnect_min_ms: u64,
    /// Longest reconnect wait.
    pub reconnect_max_ms: u64,
}

impl Default for SamplingConfig {
    fn default() -> Self {
        Self {
            rate_hz: 100.0,
            retries: 2,
            retry_backoff_us: 200,
            stale_after_ms: 200,
            reconnect_min_ms: 10,
            reconnect_max_ms: 1000,
        }
    }
}

impl SamplingConfig {
    /// Seconds between ticks.
    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Checks every key; the error names it relative to `[sampling]`.
    pub fn validate(&self) -> Result<(), FieldError> {
        check_range("rate_hz", self.rate_hz, 1.0, 512.0)?;
        check_range("retries", f64::from(self.retries), 0.0, 10.0)?;
        let period_us = self.period_s() * 1e6;
        let total_backoff_us =
            self.retry_backoff_us as f64 * (2f64.powi(self.retries as i32) - 1.0);
        if total_backoff_us >= period_us {
            return Err(FieldError::new(
                "retry_backoff_us",
                format!(
                    "{} retries from {} us back off {total_backoff_us} us in all, more than one sample period ({period_us:.0} us)",
                    self.retries, self.retry_backoff_us
                ),
            ));
        }
        let two_periods_ms = 2000.0 * self.period_s();
        check_range(
            "stale_after_ms",
            self.stale_after_ms as f64,
            two_periods_ms.ceil(),
            60_000.0,
        )?;
        check_range(
            "reconnect_min_ms",
            self.reconnect_min_ms as f64,
            1.0,
            60_000.0,
        )?;
        check_range(
            "reconnect_max_ms",
            self.reconnect_max_ms as f64,
            self.reconnect_min_ms as f64,
            60_000.0,
        )?;
        Ok(())
    }
}

/// Why a read failed, without the bus's error type (events cross threads
/// and outlive the bus). The kind alone decides the reaction: a missing
/// acknowledge means nobody answers (wiring, power, address), the others a
/// disturbed bus or chip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadFailure {
    /// The transfer failed; embedded-hal's classification.
    Bus(ErrorKind),
    /// The chip answered for another channel.
    ChannelMismatch { expected: Channel, got: Channel },
    /// A result word with its padding bits set: corrupted on the bus.
    Corrupt { word: u16 },
    /// The configuration register did not read back as written.
    ConfigMismatch { wrote: u16, read: u16 },
    /// The driver refused the request (a bug, not the bus).
    Driver,
}

impl ReadFailure {
    /// Classifies a driver error.
    pub fn from_error<E: embedded_hal::i2c::Error>(e: &Error<E>) -> Self {
        match e {
            Error::I2c(bus) => Self::Bus(bus.kind()),
            Error::ChannelMismatch { expected, got, .. } => Self::ChannelMismatch {
                expected: *expected,
                got: *got,
            },
            Error::Decode(DecodeError::Padding { word }) => Self::Corrupt { word: *word },
            Error::ConfigMismatch { wrote, read } => Self::ConfigMismatch {
                wrote: *wrote,
                read: *read,
            },
            _ => Self::Driver,
        }
    }

    /// Nobody acknowledged: the device is missing, unpowered or at another
    /// address.
    pub fn is_missing_device(&self) -> bool {
        matches!(self, Self::Bus(ErrorKind::NoAcknowledge(_)))
    }

    /// The reason a sample without a reading carries.
    pub fn reason(&self) -> InvalidReason {
        match self {
            Self::Bus(_) => InvalidReason::BusError,
            _ => InvalidReason::BadResponse,
        }
    }
}

impl std::fmt::Display for ReadFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Bus(ErrorKind::NoAcknowledge(_)) => {
                f.write_str("no acknowledge (device missing, unpowered or at another address)")
            }
            Self::Bus(ErrorKind::ArbitrationLoss) => f.write_str("I2C arbitration lost"),
            Self::Bus(ErrorKind::Bus) => f.write_str("I2C bus error"),
            Self::Bus(kind) => write!(f, "I2C failure ({kind:?})"),
            Self::ChannelMismatch { expected, got } => {
                write!(f, "asked for {expected}, got a result for {got}")
            }
            Self::Corrupt { word } => write!(f, "corrupted result word {word:#06x}"),
            Self::ConfigMismatch { wrote, read } => write!(
                f,
                "configuration reads back {read:#06x} after writing {wrote:#06x}"
            ),
            Self::Driver => f.write_str("driver refused the request"),
        }
    }
}

/// What the sampler reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SamplerEvent {
    /// One tick's sample, usable or not. `retries` attempts failed before
    /// the one that counted; `last_failure` is the latest failure of the
    /// tick (the reason for the invalid sample when all attempts failed).
    Sample {
        sample: Sample,
        retries: u32,
        last_failure: Option<ReadFailure>,
    },
    /// No usable sample for `stale_after_ms` (once per outage).
    Stale {
        at: Seconds,
        last_good: Option<Seconds>,
        last_failure: Option<ReadFailure>,
    },
    /// The first usable sample after [`SamplerEvent::Stale`].
    Recovered { at: Seconds, outage_s: f64 },
}

/// Counters for logs and health reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SamplerStats {
    /// Ticks read (attempted).
    pub ticks: u64,
    /// Ticks that gave a usable sample.
    pub usable: u64,
    /// Failed attempts, retried or not.
    pub failed_transfers: u64,
    /// Chip (re)configurations: one at start-up, one per recovery.
    pub configurations: u64,
    /// Ticks skipped because a tick ran late.
    pub overruns: u64,
}

/// The sampling policy over one AD7997.
#[derive(Debug)]
pub struct Sampler<I2C, C> {
    adc: Ad7997<I2C>,
    frontend: FrontEnd,
    sequence: Configuration,
    inputs: Inputs,
    oversample: usize,
    cfg: SamplingConfig,
    period: f64,
    clock: C,
    started: Seconds,
    next_at: Seconds,
    configured: bool,
    last_good: Option<Seconds>,
    last_failure: Option<ReadFailure>,
    stale: bool,
    reconnect_delay: f64,
    conversions: Vec<RawCounts>,
    stats: SamplerStats,
}

impl<I2C: I2c, C: Clock> Sampler<I2C, C> {
    /// A sampler on `i2c` for the chain in `adc` and a pack of `cells` in
    /// series. The first tick is due at once. Refuses a configuration that
    /// does not validate.
    pub fn new(
        i2c: I2C,
        adc: &AdcConfig,
        sampling: &SamplingConfig,
        cells: u32,
        clock: C,
    ) -> Result<Self, FieldError> {
        adc.validate().map_err(|e| e.within("adc"))?;
        sampling.validate().map_err(|e| e.within("sampling"))?;
        let inputs = Inputs::of(adc)?;
        let now = clock.now();
        let oversample = adc.oversample.max(1) as usize;
        Ok(Self {
            adc: Ad7997::new(i2c, adc.address),
            frontend: FrontEnd::new(adc, cells),
            sequence: Configuration {
                channels: inputs.channels(),
                i2c_filter: adc.i2c_filter,
                pin: PinMode::Unused,
                pin_active_high: false,
            },
            inputs,
            oversample,
            period: sampling.period_s(),
            reconnect_delay: sampling.reconnect_min_ms as f64 / 1000.0,
            cfg: sampling.clone(),
            clock,
            started: now,
            next_at: now,
            configured: false,
            last_good: None,
            last_failure: None,
            stale: false,
            conversions: Vec::with_capacity(oversample),
            stats: SamplerStats::default(),
        })
    }

    /// Gives the bus back.
    pub fn release(self) -> I2C {
        self.adc.release()
    }

    /// Counters since start.
    pub fn stats(&self) -> SamplerStats {
        self.stats
    }

    /// When the next tick is due.
    pub fn next_due(&self) -> Seconds {
        self.next_at
    }

    /// Whether the data are currently stale.
    pub fn is_stale(&self) -> bool {
        self.stale
    }

    /// The clock it samples by (shared with a simulated chip).
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// The conversions it applies, e.g. for its amps per count.
    pub fn frontend(&self) -> &FrontEnd {
        &self.frontend
    }

    /// Waits for the next tick, reads it, and returns what happened: always
    /// a [`SamplerEvent::Sample`] first, then a `Stale` or `Recovered` when
    /// the state changed.
    pub fn step(&mut self) -> Vec<SamplerEvent> {
        self.clock.sleep_until(self.next_at);
        let t0 = self.clock.now();
        let outcome = self.acquire();
        let t1 = self.clock.now();
        let t = Seconds(0.5 * (t0.0 + t1.0));
        self.stats.ticks += 1;
        let mut events = Vec::with_capacity(2);
        let bus_failed = outcome.is_err();
        match outcome {
            Ok((retries, last_failure)) => {
                let sample = self.frontend.sample(t, &self.conversions);
                events.push(SamplerEvent::Sample {
                    sample,
                    retries,
                    last_failure,
                });
                if sample.is_usable() {
                    self.stats.usable += 1;
                    if self.stale {
                        let outage_s = t.0 - self.last_good.unwrap_or(self.started).0;
                        tracing::info!(outage_s, "ADC data fresh again");
                        events.push(SamplerEvent::Recovered { at: t, outage_s });
                        self.stale = false;
                    }
                    self.last_good = Some(t);
                } else if let Err(reason) = sample.validity {
                    tracing::debug!(%reason, "implausible ADC sample");
                }
            }
            Err((failure, attempts)) => {
                tracing::debug!(%failure, attempts, "ADC read failed");
                events.push(SamplerEvent::Sample {
                    sample: FrontEnd::failed(t, failure.reason()),
                    retries: attempts.saturating_sub(1),
                    last_failure: Some(failure),
                });
            }
        }
        let since = self.last_good.unwrap_or(self.started);
        if !self.stale && t.0 - since.0 >= self.cfg.stale_after_ms as f64 / 1000.0 {
            self.stale = true;
            self.reconnect_delay = self.cfg.reconnect_min_ms as f64 / 1000.0;
            match self.last_failure {
                Some(f) => tracing::warn!(failure = %f, "ADC data stale"),
                None => tracing::warn!("ADC data stale: no plausible sample"),
            }
            events.push(SamplerEvent::Stale {
                at: t,
                last_good: self.last_good,
                last_failure: self.last_failure,
            });
        }
        self.schedule(bus_failed, t1);
        events
    }

    fn schedule(&mut self, bus_failed: bool, now: Seconds) {
        if bus_failed && self.stale {
            self.next_at = Seconds(now.0 + self.reconnect_delay);
            self.reconnect_delay =
                (self.reconnect_delay * 2.0).min(self.cfg.reconnect_max_ms as f64 / 1000.0);
            return;
        }
        if !bus_failed {
            self.reconnect_delay = self.cfg.reconnect_min_ms as f64 / 1000.0;
        }
        let mut next = self.next_at.0 + self.period;
        if next <= now.0 {
            // Late (a slow bus, a stalled thread, a reconnect wait): keep
            // the phase and skip what was missed.
            let missed = ((now.0 - next) / self.period).floor() + 1.0;
            next += missed * self.period;
            self.stats.overruns += missed as u64;
        }
        self.next_at = Seconds(next);
    }

    /// One tick's reads with retries: Ok((retries, last failure)) or
    /// Err((failure, attempts)).
    fn acquire(&mut self) -> Result<(u32, Option<ReadFailure>), (ReadFailure, u32)> {
        let mut last = None;
        for attempt in 0..=self.cfg.retries {
            if attempt > 0 {
                let backoff =
                    self.cfg.retry_backoff_us as f64 * 1e-6 * 2f64.powi(attempt as i32 - 1);
                let now = self.clock.now();
                self.clock.sleep_until(Seconds(now.0 + backoff));
            }
            match self.read_once() {
                Ok(()) => {
                    self.last_failure = last;
                    return Ok((attempt, last));
                }
                Err(f) => {
                    self.stats.failed_transfers += 1;
                    // Whatever went wrong, the chip may have reset: write
                    // and verify its configuration before the next read.
                    self.configured = false;
                    self.adc.invalidate();
                    self.last_failure = Some(f);
                    last = Some(f);
                }
            }
        }
        Err((last.unwrap_or(ReadFailure::Driver), self.cfg.retries + 1))
    }

    fn read_once(&mut self) -> Result<(), ReadFailure> {
        let fail = |e: Error<I2C::Error>| ReadFailure::from_error(&e);
        if !self.configured {
            self.adc
                .set_cycle_timer(CycleTimer::Disabled)
                .map_err(fail)?;
            self.adc.configure(&self.sequence).map_err(fail)?;
            self.configured = true;
            self.stats.configurations += 1;
        }
        read_conversions(
            &mut self.adc,
            self.inputs,
            self.oversample,
            &mut self.conversions,
        )
        .map_err(fail)
    }
}

/// The inputs one sample reads, all converted in one sequence.
///
/// The thermistor is read with every conversion of every tick, though a
/// pack's temperature needs about 1 Hz: it costs two bytes per conversion
/// (0.18 ms a tick at 400 kHz and the default oversampling, well inside
/// even a 512 Hz period), keeps every tick's transfer the same length, and
/// needs neither a second configuration to switch to every Nth tick nor a
/// held temperature that goes stale between reads; the oversampling
/// averages its noise as it does the other inputs'.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Inputs {
    pub voltage: Channel,
    pub current: Channel,
    /// The thermistor's (`[adc.temperature]`), when there is one.
    pub temperature: Option<Channel>,
}

impl Inputs {
    /// The inputs `adc` names; the error names the key under `adc`.
    pub fn of(adc: &AdcConfig) -> Result<Self, FieldError> {
        Ok(Self {
            voltage: adc
                .voltage_input()
                .map_err(|m| FieldError::new("adc.voltage_channel", m))?,
            current: adc
                .current_input()
                .map_err(|m| FieldError::new("adc.current_channel", m))?,
            temperature: adc
                .temperature_input()
                .map_err(|m| FieldError::new("adc.temperature.channel", m))?,
        })
    }

    /// The sequence that converts them.
    pub fn channels(&self) -> ChannelSet {
        let set = ChannelSet::empty().with(self.voltage).with(self.current);
        match self.temperature {
            Some(t) => set.with(t),
            None => set,
        }
    }
}

/// Reads `n` sequence conversions of `inputs` into `out`: the configured
/// sequence must contain them all.
pub fn read_conversions<I2C: I2c>(
    adc: &mut Ad7997<I2C>,
    inputs: Inputs,
    n: usize,
    out: &mut Vec<RawCounts>,
) -> Result<(), Error<I2C::Error>> {
    out.clear();
    let mut readings = [Reading::default(); MAX_SEQUENCE];
    for _ in 0..n {
        let k = adc.convert_sequence(&mut readings)?;
        let code = |ch: Channel| {
            readings[..k]
                .iter()
                .find(|r| r.channel == ch)
                .map(|r| r.code)
        };
        let temperature = match inputs.temperature {
            Some(ch) => Some(code(ch).ok_or(Error::NotConfigured)?),
            None => None,
        };
        match (code(inputs.voltage), code(inputs.current)) {
            (Some(voltage), Some(current)) => out.push(RawCounts {
                voltage,
                current,
                temperature,
            }),
            _ => return Err(Error::NotConfigured),
        }
    }
    Ok(())
}

/// A sampler running on its own thread.
#[derive(Debug)]
pub struct SamplerHandle<I2C, C> {
    stop: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    thread: Option<JoinHandle<Sampler<I2C, C>>>,
}

/// Longest the thread sleeps between looks at the stop flag.
const STOP_POLL_S: f64 = 0.05;

/// The consumer's end of a sampler thread: its events in order, handed
/// over in batches.
///
/// Waking another thread costs as much as taking the sample (a context
/// switch and a timer on a small SBC or a virtual machine), so usable
/// samples are not handed over one by one: they queue, and the consumer is
/// woken once per batch. Anything the consumer must act on at once (an
/// invalid sample, stale or recovered data, the thread ending) is handed
/// over immediately. A consumer that wakes for its own reasons (a timer, a
/// message) drains the queue first with [`SamplerEvents::try_recv`] and so
/// always acts on the samples taken up to that moment.
#[derive(Debug)]
pub struct SamplerEvents {
    rx: mpsc::Receiver<SamplerEvent>,
    handed_off: Arc<Notify>,
}

impl SamplerEvents {
    /// Waits until the sampler hands events over (returns at once if it
    /// has since the last wait). Cancel-safe: nothing is taken.
    pub async fn handed_off(&self) {
        self.handed_off.notified().await;
    }

    /// The next queued event without waiting, or why there is none.
    pub fn try_recv(&mut self) -> Result<SamplerEvent, TryRecvError> {
        self.rx.try_recv()
    }

    /// The next event, waiting for a hand-off if none is queued; `None`
    /// once the thread has ended and the queue is empty.
    pub async fn recv(&mut self) -> Option<SamplerEvent> {
        loop {
            match self.rx.try_recv() {
                Ok(ev) => return Some(ev),
                Err(TryRecvError::Disconnected) => return None,
                Err(TryRecvError::Empty) => self.handed_off().await,
            }
        }
    }
}

/// The sampler thread's end of the queue: when to wake the consumer.
struct HandOff {
    tx: Option<mpsc::Sender<SamplerEvent>>,
    handed_off: Arc<Notify>,
    batch_s: f64,
    last_s: f64,
    dropped: Arc<AtomicU64>,
}

impl HandOff {
    /// Queues `events` (dropping and counting them if the queue is full)
    /// and wakes the consumer if one needs acting on at once, the batch is
    /// `batch_s` old or the queue is half full. False once the consumer has
    /// gone.
    fn send(&mut self, events: Vec<SamplerEvent>, now_s: f64) -> bool {
        let Some(tx) = &self.tx else { return false };
        let mut urgent = false;
        for event in events {
            urgent |= !matches!(event, SamplerEvent::Sample { sample, .. } if sample.is_usable());
            match tx.try_send(event) {
                Ok(()) => {}
                Err(mpsc::error::TrySendError::Full(_)) => {
                    urgent = true;
                    if self
                        .dropped
                        .fetch_add(1, Ordering::Relaxed)
                        .is_multiple_of(1000)
                    {
                        tracing::warn!("sampler consumer too slow: events dropped");
                    }
                }
                Err(mpsc::error::TrySendError::Closed(_)) => return false,
            }
        }
        let half_full = tx.capacity() * 2 <= tx.max_capacity();
        if urgent || half_full || now_s - self.last_s >= self.batch_s {
            self.last_s = now_s;
            self.handed_off.notify_one();
        }
        true
    }
}

impl Drop for HandOff {
    /// The consumer learns at once that the thread has ended: the sender
    /// goes first, so its next `try_recv` reports the disconnection.
    fn drop(&mut self) {
        self.tx = None;
        self.handed_off.notify_one();
    }
}

/// Runs `sampler` on a new OS thread, queueing its events for the returned
/// [`SamplerEvents`]: usable samples in batches at most `batch_s` apart on
/// the sampler's clock (0: each one at once), everything else at once.
///
/// The sampler never waits for the consumer: its timing matters more than
/// any one event, so when `capacity` events are queued, new ones are dropped
/// and counted ([`SamplerHandle::dropped`]). The thread ends when the handle
/// is stopped or dropped, or the receiver is dropped.
pub fn spawn<I2C, C>(
    sampler: Sampler<I2C, C>,
    capacity: usize,
    batch_s: f64,
) -> std::io::Result<(SamplerHandle<I2C, C>, SamplerEvents)>
where
    I2C: I2c + Send + 'static,
    C: Clock + 'static,
{
    let (mut hand_off, events) = queue(capacity, batch_s, sampler.clock.now().0);
    let dropped = hand_off.dropped.clone();
    let stop = Arc::new(AtomicBool::new(false));
    let stop_t = stop.clone();
    let thread = std::thread::Builder::new()
        .name("socpilot-sampler".into())
        .spawn(move || {
            let mut s = sampler;
            loop {
                // Wait in slices so a stop is seen within STOP_POLL_S, even
                // during a long reconnect backoff.
                loop {
                    if stop_t.load(Ordering::Relaxed) {
                        return s;
                    }
                    let (now, due) = (s.clock.now(), s.next_at);
                    if now.0 >= due.0 {
                        break;
                    }
                    s.clock.sleep_until(Seconds(due.0.min(now.0 + STOP_POLL_S)));
                }
                let events = s.step();
                if !hand_off.send(events, s.clock.now().0) {
                    return s;
                }
            }
        })?;
    Ok((
        SamplerHandle {
            stop,
            dropped,
            thread: Some(thread),
        },
        events,
    ))
}

/// Both ends of a hand-off queue whose first batch starts at `now_s`.
fn queue(capacity: usize, batch_s: f64, now_s: f64) -> (HandOff, SamplerEvents) {
    let (tx, rx) = mpsc::channel(capacity.max(1));
    let handed_off = Arc::new(Notify::new());
    let hand_off = HandOff {
        tx: Some(tx),
        handed_off: handed_off.clone(),
        batch_s: if batch_s.is_finite() {
            batch_s.max(0.0)
        } else {
            0.0
        },
        last_s: now_s,
        dropped: Arc::new(AtomicU64::new(0)),
    };
    (hand_off, SamplerEvents { rx, handed_off })
}

impl<I2C, C> SamplerHandle<I2C, C> {
    /// Events dropped because the receiver was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Stops the thread and returns the sampler (and with it the bus);
    /// `None` if the thread panicked.
    pub fn stop(mut self) -> Option<Sampler<I2C, C>> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().and_then(|t| t.join().ok())
    }
}

impl<I2C, C> Drop for SamplerHandle<I2C, C> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    //! The policy on embedded-hal-mock: exact transactions, bytes from the
    //! datasheet. Fault behaviour on the simulated chip is in
    //! tests/it/sampler.rs.

    use super::*;
    use crate::hw::clock::ManualClock;
    use embedded_hal::i2c::NoAcknowledgeSource;
    use embedded_hal_mock::eh1::i2c::{Mock, Transaction as T};

    const A: u8 = 0x21;

    fn init() -> Vec<T> {
        vec![
            // Cycle timer (register 3) off; configuration (register 2)
            // VIN1 + VIN2 + FLTR = 0x0038, read back.
            T::write(A, vec![0x03, 0x00]),
            T::write(A, vec![0x02, 0x00, 0x38]),
            T::write_read(A, vec![0x02], vec![0x00, 0x38]),
        ]
    }

    // VIN1 code 700 (0x0AF0), VIN2 code 512 (0x1800).
    fn good() -> T {
        T::write_read(A, vec![0x70], vec![0x0A, 0xF0, 0x18, 0x00])
    }

    fn adc() -> AdcConfig {
        AdcConfig {
            oversample: 1,
            ..AdcConfig::default()
        }
    }

    /// A sampler on `tx` with the default sampling, 4 cells, on `clock`.
    fn sampler(tx: &[T], clock: &Arc<ManualClock>) -> Sampler<Mock, Arc<ManualClock>> {
        Sampler::new(
            Mock::new(tx),
            &adc(),
            &SamplingConfig::default(),
            4,
            clock.clone(),
        )
        .unwrap()
    }

    /// The sample, retries and last failure of a tick's first event, which
    /// must be a sample.
    fn first_sample(ev: &[SamplerEvent]) -> (Sample, u32, Option<ReadFailure>) {
        let SamplerEvent::Sample {
            sample,
            retries,
            last_failure,
        } = ev[0]
        else {
            panic!("{ev:?}")
        };
        (sample, retries, last_failure)
    }

    #[test]
    fn configures_once_then_reads_at_the_rate() {
        let mut tx = init();
        tx.extend([good(), good(), good()]);
        let clock = Arc::new(ManualClock::new(10.0));
        let mut s = sampler(&tx, &clock);
        let mut times = vec![];
        for _ in 0..3 {
            let ev = s.step();
            assert_eq!(ev.len(), 1);
            let SamplerEvent::Sample {
                sample,
                retries: 0,
                last_failure: None,
            } = ev[0]
            else {
                panic!("{ev:?}")
            };
            assert!(sample.is_usable(), "{sample:?}");
            assert_eq!(
                sample.raw,
                Some(RawCounts {
                    voltage: 700,
                    current: 512,
                    temperature: None,
                })
            );
            times.push(sample.t.0);
        }
        for (t, expected) in times.iter().zip([10.0, 10.01, 10.02]) {
            assert!((t - expected).abs() < 1e-9, "{times:?}");
        }
        assert_eq!(s.stats().configurations, 1);
        s.release().done();
    }

    #[test]
    fn a_thermistor_input_joins_the_sequence_and_its_temperature_the_sample() {
        use crate::hw::thermistor::TemperatureChannelConfig;
        let adc = AdcConfig {
            oversample: 1,
            temperature: Some(TemperatureChannelConfig::beta_10k(3)),
            ..AdcConfig::default()
        };
        let tx = [
            // VIN1 + VIN2 + VIN3 + FLTR = 0x0078.
            T::write(A, vec![0x03, 0x00]),
            T::write(A, vec![0x02, 0x00, 0x78]),
            T::write_read(A, vec![0x02], vec![0x00, 0x78]),
            // VIN1 700, VIN2 512, VIN3 code 511 (0x2000 | 511 << 2 = 0x27FC).
            T::write_read(A, vec![0x70], vec![0x0A, 0xF0, 0x18, 0x00, 0x27, 0xFC]),
            // The thermistor open: full scale (0x2FFC).
            T::write_read(A, vec![0x70], vec![0x0A, 0xF0, 0x18, 0x00, 0x2F, 0xFC]),
        ];
        let clock = Arc::new(ManualClock::new(0.0));
        let mut s = Sampler::new(
            Mock::new(&tx),
            &adc,
            &SamplingConfig::default(),
            4,
            clock.clone(),
        )
        .unwrap();
        let (sample, _, _) = first_sample(&s.step());
        assert!(sample.is_usable(), "{sample:?}");
        assert_eq!(sample.raw.unwrap().temperature, Some(511));
        // 25.051 °C, as the thermistor's tests work out.
        assert!((sample.temperature.unwrap().0 - 25.051).abs() < 1e-3);
        let (sample, _, _) = first_sample(&s.step());
        assert!(sample.is_usable(), "{sample:?}");
        assert_eq!(sample.temperature, None);
        assert_eq!(sample.raw.unwrap().temperature, Some(1023));
        s.release().done();
    }

    #[test]
    fn a_failed_transfer_is_retried_after_reconfiguring() {
        let nack = ErrorKind::NoAcknowledge(NoAcknowledgeSource::Address);
        let mut tx = init();
        tx.push(T::write_read(A, vec![0x70], vec![0; 4]).with_error(nack));
        tx.extend(init());
        tx.push(good());
        let clock = Arc::new(ManualClock::new(0.0));
        let mut s = sampler(&tx, &clock);
        let (sample, retries, last_failure) = first_sample(&s.step());
        assert!(sample.is_usable());
        assert_eq!(retries, 1);
        assert_eq!(last_failure, Some(ReadFailure::Bus(nack)));
        assert!(last_failure.unwrap().is_missing_device());
        // The retry waited retry_backoff_us.
        assert!((clock.now().0 - 200e-6).abs() < 1e-12);
        assert_eq!(s.stats().configurations, 2);
        s.release().done();
    }

    #[test]
    fn all_attempts_failing_gives_an_invalid_sample() {
        // Three attempts, each failing at the first transfer (the cycle
        // timer write of the re-initialisation).
        let tx = vec![
            T::write(A, vec![0x03, 0x00]).with_error(ErrorKind::Bus),
            T::write(A, vec![0x03, 0x00]).with_error(ErrorKind::Bus),
            T::write(A, vec![0x03, 0x00]).with_error(ErrorKind::Bus),
        ];
        let clock = Arc::new(ManualClock::new(0.0));
        let mut s = sampler(&tx, &clock);
        let (sample, retries, last_failure) = first_sample(&s.step());
        assert_eq!(sample.validity, Err(InvalidReason::BusError));
        assert!(!sample.is_usable());
        assert_eq!(retries, 2);
        assert_eq!(last_failure, Some(ReadFailure::Bus(ErrorKind::Bus)));
        s.release().done();
    }

    #[test]
    fn config_validation_bounds_the_backoff() {
        let ok = SamplingConfig {
            rate_hz: 512.0,
            ..SamplingConfig::default()
        };
        ok.validate().unwrap();
        let slow_retries = SamplingConfig {
            rate_hz: 512.0,
            retry_backoff_us: 1000,
            ..SamplingConfig::default()
        };
        assert_eq!(slow_retries.validate().unwrap_err().key, "retry_backoff_us");
        let too_fast = SamplingConfig {
            rate_hz: 1000.0,
            ..SamplingConfig::default()
        };
        assert_eq!(too_fast.validate().unwrap_err().key, "rate_hz");
        let stale_too_soon = SamplingConfig {
            rate_hz: 10.0,
            stale_after_ms: 150,
            ..SamplingConfig::default()
        };
        assert_eq!(stale_too_soon.validate().unwrap_err().key, "stale_after_ms");
        let backwards = SamplingConfig {
            reconnect_min_ms: 500,
            reconnect_max_ms: 100,
            ..SamplingConfig::default()
        };
        assert_eq!(backwards.validate().unwrap_err().key, "reconnect_max_ms");
    }

    fn usable(t: f64) -> SamplerEvent {
        SamplerEvent::Sample {
            sample: Sample::new(
                Seconds(t),
                crate::units::Volts(16.0),
                crate::units::Amps(10.0),
            ),
            retries: 0,
            last_failure: None,
        }
    }

    /// Whether a hand-off is pending (consumes it).
    fn handed_off(events: &SamplerEvents) -> bool {
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .unwrap();
        rt.block_on(async {
            tokio::select! {
                biased;
                _ = events.handed_off() => true,
                _ = std::future::ready(()) => false,
            }
        })
    }

    fn drain(events: &mut SamplerEvents) -> Vec<SamplerEvent> {
        std::iter::from_fn(|| events.try_recv().ok()).collect()
    }

    #[test]
    fn usable_samples_are_handed_over_once_per_batch() {
        let (mut tx, mut rx) = queue(1024, 0.05, 0.0);
        // 512 Hz for 0.2 s: one hand-off per 50 ms, each with every
        // sample queued since, in order.
        let mut wakes = 0;
        let mut got = vec![];
        for k in 1..=102 {
            let t = k as f64 / 512.0;
            assert!(tx.send(vec![usable(t)], t));
            if handed_off(&rx) {
                wakes += 1;
                got.extend(drain(&mut rx));
            }
        }
        assert_eq!(wakes, 3, "t = 51, 102, 152 ms");
        assert_eq!(got.len(), 78, "the samples up to t = 152 ms");
        let times: Vec<f64> = got
            .iter()
            .map(|e| match e {
                SamplerEvent::Sample { sample, .. } => sample.t.0 * 512.0,
                other => panic!("{other:?}"),
            })
            .collect();
        assert!(times.windows(2).all(|w| (w[1] - w[0] - 1.0).abs() < 1e-9));
        // A consumer woken for its own reasons finds the rest queued.
        assert_eq!(drain(&mut rx).len(), 24);
    }

    #[test]
    fn anything_but_a_usable_sample_is_handed_over_at_once() {
        let failed = SamplerEvent::Sample {
            sample: FrontEnd::failed(Seconds(0.001), InvalidReason::BusError),
            retries: 2,
            last_failure: Some(ReadFailure::Bus(ErrorKind::Bus)),
        };
        let stale = SamplerEvent::Stale {
            at: Seconds(0.002),
            last_good: None,
            last_failure: None,
        };
        let recovered = SamplerEvent::Recovered {
            at: Seconds(0.003),
            outage_s: 0.5,
        };
        let (mut tx, mut rx) = queue(1024, 10.0, 0.0);
        assert!(tx.send(vec![usable(0.0005)], 0.0005));
        assert!(!handed_off(&rx));
        for (k, ev) in [failed, stale, recovered].into_iter().enumerate() {
            assert!(tx.send(vec![ev], 0.001 * (k + 1) as f64));
            assert!(handed_off(&rx), "{ev:?}");
            // Debug form: a failed sample's NaN volts never equal themselves.
            let got = drain(&mut rx);
            assert_eq!(format!("{:?}", got.last()), format!("{:?}", Some(ev)));
        }
    }

    #[test]
    fn a_half_full_queue_is_handed_over_and_a_full_one_drops_and_counts() {
        let (mut tx, mut rx) = queue(8, 10.0, 0.0);
        for k in 0..3 {
            assert!(tx.send(vec![usable(k as f64 * 1e-3)], k as f64 * 1e-3));
        }
        assert!(!handed_off(&rx));
        assert!(tx.send(vec![usable(0.004)], 0.004));
        assert!(handed_off(&rx), "4 of 8 queued");
        for k in 5..12 {
            assert!(tx.send(vec![usable(k as f64 * 1e-3)], k as f64 * 1e-3));
        }
        assert_eq!(tx.dropped.load(Ordering::Relaxed), 3);
        assert_eq!(drain(&mut rx).len(), 8);
    }

    #[test]
    fn a_batch_of_zero_hands_over_every_event() {
        let (mut tx, rx) = queue(16, 0.0, 0.0);
        for k in 1..=5 {
            assert!(tx.send(vec![usable(k as f64)], k as f64));
            assert!(handed_off(&rx));
        }
    }

    #[test]
    fn the_consumer_learns_at_once_that_the_thread_ended() {
        let (mut tx, mut rx) = queue(16, 10.0, 0.0);
        assert!(tx.send(vec![usable(0.001)], 0.001));
        drop(tx);
        assert!(handed_off(&rx));
        assert!(rx.try_recv().is_ok(), "what was queued is still there");
        assert_eq!(rx.try_recv(), Err(TryRecvError::Disconnected));
    }

    #[test]
    fn a_gone_consumer_ends_the_thread() {
        let (mut tx, rx) = queue(16, 10.0, 0.0);
        drop(rx);
        assert!(!tx.send(vec![usable(0.001)], 0.001));
    }
}
