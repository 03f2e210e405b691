//! `cargo bench --bench latency`: sample → BATTERY_STATUS on the wire, the
//! same as `socpilot bench latency` (30 s at 512 Hz sampling, 10 Hz
//! BATTERY_STATUS).

fn main() {
    use socpilot::bench::latency::{LatencyConfig, render, run};
    match run(&LatencyConfig::default()) {
        Ok(r) => print!("{}", render(&r)),
        Err(e) => {
            eprintln!("latency benchmark failed: {e}");
            std::process::exit(1);
        }
    }
}
