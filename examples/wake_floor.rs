//! The floor under `benches/daemon_resources.sh`: a process that does
//! nothing but wake at the sampler's rate, by the sampler's own clock and
//! schedule (`MonotonicClock::sleep_until` on a fixed phase). What it costs
//! is what any 512 Hz sampler costs on this host before it reads a byte,
//! so the benchmark reports the daemon against it, measured side by side.
//!
//! Usage: `cargo run --release --example wake_floor -- [RATE_HZ] [SECONDS]`
//! (default 512 Hz until killed).

use socpilot::hw::clock::{Clock, MonotonicClock};
use socpilot::units::Seconds;

fn main() {
    let mut args = std::env::args().skip(1);
    let rate_hz: f64 = match args.next().map(|a| a.parse()) {
        None => 512.0,
        Some(Ok(r)) if r > 0.0 && r <= 100_000.0 => r,
        Some(_) => {
            eprintln!("wake_floor: RATE_HZ must be a number in (0, 100000]");
            std::process::exit(2);
        }
    };
    let seconds: f64 = match args.next().map(|a| a.parse()) {
        None => f64::INFINITY,
        Some(Ok(s)) if s > 0.0 => s,
        Some(_) => {
            eprintln!("wake_floor: SECONDS must be a positive number");
            std::process::exit(2);
        }
    };
    let clock = MonotonicClock::new();
    let period = 1.0 / rate_hz;
    let mut next = clock.now().0;
    while next < seconds {
        next += period;
        clock.sleep_until(Seconds(next));
    }
}
