//! The monotonic clock the sampler and the simulated chip read, passed in
//! so tests can run them in virtual time: no sleeps, no races, the same
//! result on every run.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::units::Seconds;

/// A monotonic time source that can also wait.
pub trait Clock: Send + Sync {
    /// Seconds since the clock's origin; never goes backwards.
    fn now(&self) -> Seconds;
    /// Returns once `now() >= deadline` (at once if it already is).
    fn sleep_until(&self, deadline: Seconds);
}

impl<T: Clock + ?Sized> Clock for Arc<T> {
    fn now(&self) -> Seconds {
        (**self).now()
    }
    fn sleep_until(&self, deadline: Seconds) {
        (**self).sleep_until(deadline);
    }
}

/// The system's monotonic clock (`CLOCK_MONOTONIC` through
/// [`std::time::Instant`]), so NTP steps never reach the sampler.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    origin: Instant,
}

impl MonotonicClock {
    /// A clock whose origin is now.
    pub fn new() -> Self {
        Self {
            origin: Instant::now(),
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Seconds {
        Seconds(self.origin.elapsed().as_secs_f64())
    }

    fn sleep_until(&self, deadline: Seconds) {
        let wait = deadline.0 - self.now().0;
        if wait.is_finite() && wait > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(wait.min(3600.0)));
        }
    }
}

/// Virtual time for tests and the lockstep simulator: `sleep_until` jumps
/// the clock forward instead of waiting, and [`ManualClock::advance`] moves
/// it by hand. Shared between threads behind an `Arc`.
#[derive(Debug, Default)]
pub struct ManualClock {
    now: Mutex<f64>,
}

impl ManualClock {
    /// A clock reading `start` seconds.
    pub fn new(start: f64) -> Self {
        Self {
            now: Mutex::new(if start.is_finite() { start } else { 0.0 }),
        }
    }

    /// Moves the clock forward by `dt_s` (negative or NaN: no change).
    pub fn advance(&self, dt_s: f64) {
        if dt_s.is_finite() && dt_s > 0.0 {
            *self.lock() += dt_s;
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, f64> {
        // A poisoned lock still holds a valid f64.
        self.now.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Clock for ManualClock {
    fn now(&self) -> Seconds {
        Seconds(*self.lock())
    }

    fn sleep_until(&self, deadline: Seconds) {
        let mut now = self.lock();
        if deadline.0.is_finite() && deadline.0 > *now {
            *now = deadline.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_clock_jumps_and_never_goes_back() {
        let c = ManualClock::new(1.0);
        c.sleep_until(Seconds(2.5));
        assert_eq!(c.now(), Seconds(2.5));
        c.sleep_until(Seconds(1.0));
        c.advance(-3.0);
        c.advance(f64::NAN);
        assert_eq!(c.now(), Seconds(2.5));
        c.advance(0.5);
        assert_eq!(c.now(), Seconds(3.0));
    }

    #[test]
    fn monotonic_clock_is_monotonic() {
        let c = MonotonicClock::new();
        let a = c.now();
        c.sleep_until(Seconds(a.0 + 0.001));
        assert!(c.now().0 >= a.0 + 0.001);
    }
}
