//! Bounded exponential back-off between attempts to open a transport.

use std::time::Duration;

/// The wait before the next attempt: `min` after a success, doubling on
/// each failure up to `max`, so a dead peer is retried often at first and
/// then without flooding the log or the bus.
pub(super) struct Backoff {
    min: Duration,
    max: Duration,
    next: Duration,
}

impl Backoff {
    pub(super) fn new(min: Duration, max: Duration) -> Self {
        Self {
            min,
            max,
            next: min,
        }
    }

    /// Starts again from `min` (after a link that stayed up long enough).
    pub(super) fn reset(&mut self) {
        self.next = self.min;
    }

    /// The wait to use now; the next one doubles.
    pub(super) fn take(&mut self) -> Duration {
        let d = self.next;
        self.next = (self.next * 2).min(self.max);
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_up_to_the_bound_and_resets() {
        let mut b = Backoff::new(Duration::from_millis(100), Duration::from_millis(350));
        let got: Vec<_> = (0..4).map(|_| b.take().as_millis()).collect();
        assert_eq!(got, [100, 200, 350, 350]);
        b.reset();
        assert_eq!(b.take(), Duration::from_millis(100));
    }
}
