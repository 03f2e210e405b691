//! Over-range faults: a voltage or current conversion at full scale.
//!
//! A code of 1023 says only "at least this much": the pack (or the current)
//! is beyond what the front-end lets the ADC measure, so the sample is
//! invalid and BATTERY_STATUS goes FAILED like for any invalid data. Unlike
//! a dead sensor this is usually a configuration fault (a 6S pack on a
//! divider sized for 4S), so the controller says so, with the value the full
//! scale implies and the key to change: the first over-range sample of an
//! episode (after one that was not) gets a STATUSTEXT, at most one per
//! [`REPORT_EVERY_S`] per input, the next carrying the count since the
//! last, so a pack flipping in and out of range several times a second
//! cannot flood the link. The samples are counted for the simulator's
//! report. Pure: the sample's own time is the clock.

use crate::hw::AdcConfig;
use crate::hw::frontend::FrontEnd;
use crate::sample::{InvalidReason, Sample};

/// At most one STATUSTEXT per input in this many seconds.
pub const REPORT_EVERY_S: f64 = 60.0;

/// One input's episodes and counts (the thermistor's faults are tallied
/// the same way).
#[derive(Debug, Clone, Default)]
pub(super) struct Tally {
    in_episode: bool,
    last_report_s: Option<f64>,
    since_report: u64,
    total: u64,
}

impl Tally {
    /// Samples noted as faulty so far.
    pub(super) fn total(&self) -> u64 {
        self.total
    }

    /// Notes whether `sample` was over range on this input; `Some(count)`
    /// when a report is due, with the samples over range since the last
    /// report (this one included) when there was one.
    pub(super) fn note(&mut self, over: bool, t: f64) -> Option<Option<u64>> {
        if !over {
            self.in_episode = false;
            return None;
        }
        self.total += 1;
        self.since_report += 1;
        let starts = !self.in_episode;
        self.in_episode = true;
        let due = self
            .last_report_s
            .is_none_or(|last| t - last >= REPORT_EVERY_S);
        if !(starts && due) {
            return None;
        }
        let count = self.last_report_s.map(|_| self.since_report);
        self.last_report_s = Some(t);
        self.since_report = 0;
        Some(count)
    }
}

/// The over-range record of one front-end.
#[derive(Debug, Clone)]
pub(crate) struct OverRange {
    /// The pack voltage and current at which the inputs reach full scale.
    volts_at_full_scale: f64,
    amps_at_full_scale: f64,
    voltage: Tally,
    current: Tally,
    /// STATUSTEXTs due and not yet handed over.
    pending: Vec<String>,
}

impl OverRange {
    pub fn new(adc: &AdcConfig, cells: u32) -> Self {
        let fe = FrontEnd::new(adc, cells);
        Self {
            volts_at_full_scale: fe.over_range_volts().0,
            amps_at_full_scale: fe.over_range_amps().0,
            voltage: Tally::default(),
            current: Tally::default(),
            pending: Vec::new(),
        }
    }

    pub fn on_sample(&mut self, sample: &Sample) {
        let t = sample.t.0;
        let is = |r: InvalidReason| sample.validity == Err(r);
        let since = |count: Option<u64>| match count {
            Some(n) => format!(" ({n} samples over range since the last report)"),
            None => String::new(),
        };
        if let Some(count) = self.voltage.note(is(InvalidReason::VoltageOverRange), t) {
            self.pending.push(format!(
                "pack voltage at or above {:.1} V: the voltage input is at full scale; \
                 raise adc.voltage.divider_ratio{}",
                self.volts_at_full_scale,
                since(count)
            ));
        }
        if let Some(count) = self.current.note(is(InvalidReason::CurrentOverRange), t) {
            let a = self.amps_at_full_scale;
            let side = if a < 0.0 { "below" } else { "above" };
            self.pending.push(format!(
                "current at or {side} {a:.1} A: the current input is at full scale; \
                 fit a sensor of lower adc.current.sensitivity_mv_per_a (a higher-current \
                 part){}",
                since(count)
            ));
        }
    }

    /// Over-range samples so far, both inputs.
    pub fn total(&self) -> u64 {
        self.voltage.total + self.current.total
    }

    /// The STATUSTEXTs due since the last call.
    pub fn take_reports(&mut self) -> Vec<String> {
        std::mem::take(&mut self.pending)
    }
}

#[cfg(test)]
pub(super) mod tests {
    use mavlink::dialects::common::{MavMessage, MavSeverity};

    use super::*;
    use crate::config::Config;
    use crate::controller::{Action, Controller};
    use crate::sample::RawCounts;
    use crate::units::Seconds;

    /// A default front-end's sample at `t` from one conversion.
    fn sample(t: f64, voltage: u16, current: u16) -> Sample {
        let s = Config::defaults();
        FrontEnd::new(&s.config.adc, s.profile.cells()).sample(
            Seconds(t),
            &[RawCounts {
                voltage,
                current,
                temperature: None,
            }],
        )
    }

    /// 16 V and 10 A on the default front-end.
    const GOOD: (u16, u16) = (697, 532);

    /// The STATUSTEXT chunks among `actions`, with their severities.
    pub(in crate::controller) fn texts(actions: &[Action]) -> Vec<(MavSeverity, String)> {
        actions
            .iter()
            .filter_map(|a| match a {
                Action::Send {
                    msg: MavMessage::STATUSTEXT(t),
                    ..
                } => Some((
                    t.severity,
                    String::from_utf8_lossy(&t.text.to_vec())
                        .trim_end_matches('\0')
                        .to_string(),
                )),
                _ => None,
            })
            .collect()
    }

    /// The STATUSTEXTs as whole texts (chunks joined).
    fn joined(actions: &[Action]) -> Vec<(MavSeverity, String)> {
        let mut joiner = crate::link::telemetry::StatusTextJoiner::default();
        let mut out = Vec::new();
        for a in actions {
            if let Action::Send {
                msg: MavMessage::STATUSTEXT(t),
                ..
            } = a
            {
                out.extend(joiner.push(1, 191, t).into_iter().map(|s| (t.severity, s)));
            }
        }
        out
    }

    #[test]
    fn the_codes_the_tests_use_are_what_they_say() {
        let good = sample(0.0, GOOD.0, GOOD.1);
        assert!(good.is_usable(), "{good:?}");
        assert!((good.volts.0 - 16.0).abs() < 0.05 && (good.amps.0 - 10.0).abs() < 0.5);
        assert_eq!(
            sample(0.0, 1023, GOOD.1).validity,
            Err(InvalidReason::VoltageOverRange)
        );
        assert_eq!(
            sample(0.0, GOOD.0, 1023).validity,
            Err(InvalidReason::CurrentOverRange)
        );
    }

    #[test]
    fn an_episode_is_said_once_with_what_the_full_scale_implies() {
        let s = Config::defaults();
        let mut o = OverRange::new(&s.config.adc, 4);
        for k in 0..500 {
            o.on_sample(&sample(f64::from(k) / 100.0, 1023, GOOD.1));
        }
        let r = o.take_reports();
        assert_eq!(
            r,
            [
                "pack voltage at or above 23.5 V: the voltage input is at full scale; \
              raise adc.voltage.divider_ratio"
            ]
        );
        assert_eq!(o.total(), 500);
        // The current input: 10 mV/A reaches full scale at 249.5 A.
        o.on_sample(&sample(6.0, GOOD.0, 1023));
        let r = o.take_reports();
        assert_eq!(r.len(), 1);
        assert!(
            r[0].starts_with("current at or above 249.5 A")
                && r[0].contains("adc.current.sensitivity_mv_per_a"),
            "{r:?}"
        );
        assert_eq!(o.total(), 501);
    }

    #[test]
    fn a_pack_flipping_in_and_out_of_range_is_said_once_a_minute_with_the_count() {
        let s = Config::defaults();
        let mut o = OverRange::new(&s.config.adc, 4);
        // 100 Hz for 150 s, over range for 20 ms of every 200 ms: 5 episodes
        // a second.
        let mut reports = Vec::new();
        for k in 0..15_000u32 {
            let over = k % 20 < 2;
            let code = if over { 1023 } else { GOOD.0 };
            o.on_sample(&sample(f64::from(k) / 100.0, code, GOOD.1));
            reports.extend(o.take_reports().into_iter().map(|r| (k, r)));
        }
        assert_eq!(o.total(), 1500);
        // At 0 s, 60 s and 120 s; the later ones count what came since.
        let at: Vec<u32> = reports.iter().map(|(k, _)| *k).collect();
        assert_eq!(at, [0, 6000, 12_000], "{reports:?}");
        assert!(!reports[0].1.contains("since the last report"));
        for (_, r) in &reports[1..] {
            assert!(
                r.ends_with("(600 samples over range since the last report)"),
                "{r}"
            );
        }
    }

    #[test]
    fn the_controller_says_it_by_statustext_and_sends_no_battery_status() {
        let mut c = Controller::new(Config::defaults(), Seconds(0.0));
        let mut actions = Vec::new();
        // 10 s of samples at 100 Hz, all at full scale, and control ticks at
        // 10 Hz, with BATTERY_STATUS due once a second. No sample was ever
        // usable, so the SOC is not known: nothing is sent (an "unknown"
        // would read as an emergency to PX4), and the STATUSTEXT says why.
        let mut sent = 0;
        for k in 1..=1000u32 {
            let t = f64::from(k) / 100.0;
            c.on_sample(&sample(t, 1023, GOOD.1));
            if k % 10 == 0 {
                c.control_tick(Seconds(t), &mut actions);
            }
            if k % 100 == 0 && t > 5.0 {
                let mut out = Vec::new();
                c.battery_status(Seconds(t), &mut out);
                sent += out
                    .iter()
                    .filter(|a| {
                        matches!(
                            a,
                            Action::Send {
                                msg: MavMessage::BATTERY_STATUS(_),
                                ..
                            }
                        )
                    })
                    .count();
            }
        }
        assert_eq!(sent, 0);
        assert_eq!(c.over_range_samples(), 1000);
        let said: Vec<_> = joined(&actions)
            .into_iter()
            .filter(|(_, t)| t.contains("full scale"))
            .collect();
        assert_eq!(said.len(), 1, "{:?}", texts(&actions));
        let (severity, text) = &said[0];
        assert_eq!(*severity, MavSeverity::MAV_SEVERITY_ERROR);
        assert_eq!(
            text,
            "socpilot: pack voltage at or above 23.5 V: the voltage input is at full \
             scale; raise adc.voltage.divider_ratio"
        );
        // Good data again: the count stays, and nothing more is said.
        let mut after = Vec::new();
        for k in 1001..=1100u32 {
            let t = f64::from(k) / 100.0;
            c.on_sample(&sample(t, GOOD.0, GOOD.1));
            if k % 10 == 0 {
                c.control_tick(Seconds(t), &mut after);
            }
        }
        assert_eq!(c.over_range_samples(), 1000);
        assert!(
            !joined(&after).iter().any(|(_, t)| t.contains("full scale")),
            "{:?}",
            texts(&after)
        );
    }
}
