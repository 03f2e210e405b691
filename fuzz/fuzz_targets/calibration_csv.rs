//! The calibration log reader (`socpilot::calibrate::log`): CSV with a
//! header, as `socpilot sim --csv` writes and a bench logger records.
//! Built only with the `calibrate` feature, which run.sh turns on once
//! src/calibrate/log.rs exists on the branch being fuzzed.
//!
//! The first byte picks what is read: a calibration log with or without
//! thrust (every cell finite, time increasing) or a plot's columns (gaps
//! allowed). A refused log must name the line.

#![no_main]

use libfuzzer_sys::fuzz_target;
use socpilot::calibrate::log::{self, Cells, LogError, Request, Samples};

fuzz_target!(|data: &[u8]| {
    let Some((&select, text)) = data.split_first() else {
        return;
    };
    match select % 3 {
        0 | 1 => match Samples::read(text, "fuzz.csv", select % 3 == 1) {
            Ok(s) => {
                assert!(s.len() >= 2);
                assert_eq!(s.current_a.len(), s.len());
                assert_eq!(s.voltage_v.len(), s.len());
                assert_eq!(s.lines.len(), s.len());
                assert!(s.time_s.windows(2).all(|w| w[0] < w[1]));
                assert!(s.current_a.iter().chain(&s.voltage_v).all(|v| v.is_finite()));
            }
            Err(e) => check_error(&e),
        },
        _ => {
            let request = Request {
                required: &[log::TIME],
                optional: &[log::CURRENT, log::VOLTAGE, log::THRUST],
                text: &["mode"],
                cells: Cells::Gaps,
            };
            match log::read(text, "fuzz.csv", &request) {
                Ok(c) => {
                    for v in c.values.iter().flatten() {
                        assert_eq!(v.len(), c.len());
                    }
                }
                Err(e) => check_error(&e),
            }
        }
    }
});

fn check_error(e: &LogError) {
    let shown = e.to_string();
    assert!(shown.starts_with("fuzz.csv:"), "error names the file: {shown}");
}
