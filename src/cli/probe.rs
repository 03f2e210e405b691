//! `socpilot probe`: hardware bring-up. Reads the AD7997 (or a simulated
//! one) at an interval and prints the raw codes, pin voltages, pack volts
//! and amps of its channels, and the pack thermistor's code, resistance and
//! temperature when `[adc.temperature]` configures one.

use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use super::config::InvalidConfig;
use crate::battery::model::Mismatch;
use crate::config::Settings;
use crate::hw::ad7997::{Ad7997, Configuration, CycleTimer, PinMode};
use crate::hw::clock::{Clock, MonotonicClock};
use crate::hw::frontend::FrontEnd;
use crate::hw::linux::{LinuxI2c, OpenError};
use crate::hw::sampler::{Inputs, ReadFailure, read_conversions};
use crate::sample::RawCounts;
use crate::sim::ad7997::{SimAd7997, SimPack, sensor_chain};
use crate::sim::sensors::SensorModel;
use crate::units::Seconds;

/// What to check when the chip does not answer at all.
const WIRING_HINT: &str = "check power, wiring and the address: 0x20 with AS floating, 0x21/0x22 (AD7997-0) or 0x23/0x24 (AD7997-1) with AS to GND/VDD; CONVST must be tied low";

/// Why `socpilot probe` stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError {
    #[error(transparent)]
    Config(#[from] InvalidConfig),
    /// The bus device is not there (exit 69).
    #[error(transparent)]
    Open(OpenError),
    /// Unreachable after validation; refused rather than panic.
    #[error("adc.voltage_channel / adc.current_channel / adc.temperature.channel must be 1 to 8")]
    Channels,
    /// The chip does not take its configuration (exit 69); `missing`: no
    /// device answers at that address at all.
    #[error("AD7997 at {at} does not answer: {reason}")]
    NoAnswer {
        at: String,
        reason: String,
        missing: bool,
    },
    /// Standard output went away (exit 1, nothing said: whoever read it
    /// stopped listening).
    #[error("standard output closed: {0}")]
    Closed(#[source] std::io::Error),
    /// Every reading failed (exit 69; each failure is on its line already).
    #[error("all {attempts} readings failed")]
    NoReading { attempts: u64 },
}

impl ProbeError {
    /// Whether the error has been told already (or needs no telling), so
    /// nothing more goes to standard error.
    pub fn is_quiet(&self) -> bool {
        matches!(self, Self::Closed(_) | Self::NoReading { .. })
    }

    /// A second line for standard error: what to check when no device
    /// answers.
    pub fn hint(&self) -> Option<&'static str> {
        match self {
            Self::NoAnswer { missing: true, .. } => Some(WIRING_HINT),
            _ => None,
        }
    }
}

/// Runs `socpilot probe`.
pub(super) fn run(
    file: Option<&Path>,
    sim: bool,
    count: Option<u64>,
    interval_ms: u64,
) -> Result<(), ProbeError> {
    let (settings, _) = super::config::load_checked(file)?;
    let clock = Arc::new(MonotonicClock::new());
    let adc = &settings.config.adc;
    let plan = ProbePlan {
        settings: &settings,
        count,
        interval_s: interval_ms as f64 / 1000.0,
    };
    if sim {
        // A pack that differs from its profile, at 90 % and hovering at
        // 12.5 A, read through the accuracy benchmark's sensor errors.
        let pack = SimPack::new(
            &settings.profile,
            Mismatch::DEFAULT_TRUTH,
            0.9,
            clock.now(),
            Box::new(|_| 12.5),
        );
        let chain = sensor_chain(adc, &SensorModel::benchmark());
        let (chip, _control) = SimAd7997::new(adc, chain, pack, clock.clone(), 1);
        plan.run(chip, "simulated", clock.as_ref())
    } else {
        let bus = LinuxI2c::open(&adc.bus).map_err(ProbeError::Open)?;
        plan.run(bus, "I2C", clock.as_ref())
    }
}

struct ProbePlan<'a> {
    settings: &'a Settings,
    count: Option<u64>,
    interval_s: f64,
}

impl ProbePlan<'_> {
    fn run<I2C>(&self, i2c: I2C, kind: &str, clock: &dyn Clock) -> Result<(), ProbeError>
    where
        I2C: embedded_hal::i2c::I2c,
        I2C::Error: std::fmt::Debug,
    {
        let cfg = &self.settings.config.adc;
        let Ok(inputs) = Inputs::of(cfg) else {
            // Unreachable after validation; refuse rather than panic.
            return Err(ProbeError::Channels);
        };
        let (vch, ich) = (inputs.voltage, inputs.current);
        let where_ = match kind {
            "simulated" => format!("{:#04x} on a simulated bus", cfg.address),
            _ => format!("{:#04x} on {}", cfg.address, cfg.bus.display()),
        };
        let fe = FrontEnd::new(cfg, self.settings.profile.cells());
        let sequence = Configuration {
            channels: inputs.channels(),
            i2c_filter: cfg.i2c_filter,
            pin: PinMode::Unused,
            pin_active_high: false,
        };
        let mut out = std::io::stdout().lock();
        let thermistor = match (inputs.temperature, &cfg.temperature) {
            (Some(tch), Some(t)) => format!(
                ", {tch} pack thermistor ({:?} position, fixed {} ohm, {} to {} C)",
                t.position, t.fixed_ohm, t.min_c, t.max_c
            ),
            _ => String::new(),
        };
        let header = format!(
            "AD7997 at {where_}: {vch} pack voltage (divider {}), {ich} current ({} mV/A, zero {} x supply){thermistor}, REFIN {} V, {} conversions per reading",
            cfg.voltage.divider_ratio,
            cfg.current.sensitivity_mv_per_a,
            cfg.current.zero_fraction,
            cfg.reference_v,
            cfg.oversample,
        );
        writeln!(out, "{header}").map_err(ProbeError::Closed)?;
        let mut adc = Ad7997::new(i2c, cfg.address);
        let init = |adc: &mut Ad7997<I2C>| {
            adc.set_cycle_timer(CycleTimer::Disabled)?;
            adc.configure(&sequence)
        };
        if let Err(e) = init(&mut adc) {
            return Err(ProbeError::NoAnswer {
                at: where_,
                reason: e.to_string(),
                missing: ReadFailure::from_error(&e).is_missing_device(),
            });
        }
        writeln!(
            out,
            "configuration register {:#06x} written and read back",
            sequence.to_bits()
        )
        .map_err(ProbeError::Closed)?;
        let start = clock.now();
        let (mut good, mut configured) = (0u64, true);
        let mut n = 0u64;
        while self.count.is_none_or(|c| n < c) {
            clock.sleep_until(Seconds(start.0 + n as f64 * self.interval_s));
            let t = clock.now();
            let mut read = || -> Result<Vec<RawCounts>, String> {
                if !configured {
                    init(&mut adc).map_err(|e| e.to_string())?;
                    configured = true;
                }
                let mut codes = Vec::with_capacity(cfg.oversample as usize);
                read_conversions(&mut adc, inputs, cfg.oversample as usize, &mut codes)
                    .map_err(|e| e.to_string())?;
                Ok(codes)
            };
            let line = match read() {
                Ok(codes) => {
                    good += 1;
                    let s = fe.sample(Seconds(t.0 - start.0), &codes);
                    let mean = |f: fn(&RawCounts) -> u16| {
                        codes.iter().map(|c| f64::from(f(c))).sum::<f64>()
                            / codes.len().max(1) as f64
                    };
                    let (cv, ci) = (mean(|c| c.voltage), mean(|c| c.current));
                    let status = match s.validity {
                        Ok(()) => "ok".to_string(),
                        Err(reason) => format!("INVALID: {reason}"),
                    };
                    let temperature = match (inputs.temperature, fe.thermistor()) {
                        (Some(tch), Some(th)) => {
                            let ct = mean(|c| c.temperature.unwrap_or(0));
                            let reading = match th.read(ct) {
                                Ok(r) => format!("{:.1} C", r.celsius.0),
                                Err(fault) => format!("FAULT: {fault}"),
                            };
                            format!(
                                "  {tch} code {ct:6.1} -> {:.0} ohm -> {reading}",
                                th.resistance(ct).0
                            )
                        }
                        _ => String::new(),
                    };
                    format!(
                        "t={:8.3} s  {vch} code {cv:6.1} pin {:.4} V -> {:7.3} V pack  {ich} code {ci:6.1} pin {:.4} V -> {:8.3} A{temperature}  {status}",
                        s.t.0,
                        fe.pin_volts(cv),
                        s.volts.0,
                        fe.pin_volts(ci),
                        s.amps.0,
                    )
                }
                Err(e) => {
                    configured = false;
                    adc.invalidate();
                    format!("t={:8.3} s  read failed: {e}", t.0 - start.0)
                }
            };
            writeln!(out, "{line}")
                .and_then(|()| out.flush())
                .map_err(ProbeError::Closed)?;
            n += 1;
        }
        if good > 0 || n == 0 {
            Ok(())
        } else {
            Err(ProbeError::NoReading { attempts: n })
        }
    }
}
