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
///
/// It may run faster than wall time ([`MonotonicClock::scaled`]): the
/// real-time SITL runs the unchanged daemon N times faster, and every
/// period the daemon derives from this clock shrinks with it.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    origin: Instant,
    speedup: f64,
}

impl MonotonicClock {
    /// A clock whose origin is now, at wall speed.
    pub fn new() -> Self {
        Self::scaled(Instant::now(), 1.0)
    }

    /// A clock reading `speedup` seconds per wall-clock second since
    /// `origin`. A speedup that is not finite and positive means 1.
    pub fn scaled(origin: Instant, speedup: f64) -> Self {
        let speedup = if speedup.is_finite() && speedup > 0.0 {
            speedup
        } else {
            1.0
        };
        Self { origin, speedup }
    }

    /// Clock seconds per wall-clock second.
    pub fn speedup(&self) -> f64 {
        self.speedup
    }

    /// The wall-clock duration of `clock_s` seconds of this clock.
    pub fn wall(&self, clock_s: f64) -> Duration {
        let wall = clock_s / self.speedup;
        if wall.is_finite() && wall > 0.0 {
            Duration::from_secs_f64(wall.min(1e9))
        } else {
            Duration::ZERO
        }
    }

    /// The instant this clock reads `t`.
    pub fn instant_at(&self, t: Seconds) -> Instant {
        self.origin + self.wall(t.0)
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> Seconds {
        Seconds(self.origin.elapsed().as_secs_f64() * self.speedup)
    }

    fn sleep_until(&self, deadline: Seconds) {
        let wait = deadline.0 - self.now().0;
        if wait.is_finite() && wait > 0.0 {
            std::thread::sleep(self.wall(wait.min(3600.0)));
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

    #[test]
    fn a_scaled_clock_runs_faster_and_sleeps_shorter() {
        let origin = Instant::now();
        let c = MonotonicClock::scaled(origin, 50.0);
        assert_eq!(c.wall(1.0), Duration::from_millis(20));
        assert_eq!(
            c.instant_at(Seconds(2.0)),
            origin + Duration::from_millis(40)
        );
        let start = Instant::now();
        let a = c.now();
        c.sleep_until(Seconds(a.0 + 0.5));
        // Half a clock second is 10 ms of wall time at 50×.
        assert!(c.now().0 >= a.0 + 0.5);
        assert!(
            start.elapsed() < Duration::from_millis(400),
            "{:?}",
            start.elapsed()
        );
        for bad in [0.0, -2.0, f64::NAN, f64::INFINITY] {
            assert_eq!(MonotonicClock::scaled(origin, bad).speedup(), 1.0);
        }
    }
}
