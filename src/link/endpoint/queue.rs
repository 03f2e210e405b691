//! The bounded outgoing queue of one endpoint.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

use tokio::sync::Notify;

use super::lock;

/// An encoded frame, shared by the endpoints it goes to.
pub(super) type Frame = Arc<[u8]>;

/// What became of a frame offered to a queue.
pub(super) enum Offer {
    Queued,
    /// Queued, after dropping the oldest.
    Overflowed,
    /// Not queued: the endpoint cannot send now.
    Offline,
}

/// A bounded queue that drops its oldest frame when full (tokio's mpsc can
/// only refuse the newest, and a stale set-point is worth less than a fresh
/// one). Closed while the endpoint cannot send.
pub(super) struct OutQueue {
    inner: Mutex<QueueInner>,
    notify: Notify,
    capacity: usize,
}

struct QueueInner {
    frames: VecDeque<Frame>,
    open: bool,
}

impl OutQueue {
    pub(super) fn new(capacity: usize) -> Self {
        Self {
            inner: Mutex::new(QueueInner {
                frames: VecDeque::with_capacity(capacity.min(1024)),
                open: false,
            }),
            notify: Notify::new(),
            capacity,
        }
    }

    pub(super) fn offer(&self, frame: &Frame) -> Offer {
        let overflowed = {
            let mut q = lock(&self.inner);
            if !q.open {
                return Offer::Offline;
            }
            let overflowed = q.frames.len() >= self.capacity;
            if overflowed {
                q.frames.pop_front();
            }
            q.frames.push_back(frame.clone());
            overflowed
        };
        self.notify.notify_one();
        if overflowed {
            Offer::Overflowed
        } else {
            Offer::Queued
        }
    }

    pub(super) fn open(&self) {
        lock(&self.inner).open = true;
    }

    /// Closes the queue and returns how many frames it discarded.
    pub(super) fn close(&self) -> usize {
        let mut q = lock(&self.inner);
        q.open = false;
        let n = q.frames.len();
        q.frames.clear();
        n
    }

    pub(super) fn try_pop(&self) -> Option<Frame> {
        lock(&self.inner).frames.pop_front()
    }

    pub(super) async fn pop(&self) -> Frame {
        loop {
            if let Some(f) = self.try_pop() {
                return f;
            }
            self.notify.notified().await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_queue_drops_oldest_and_closed_queue_refuses() {
        let q = OutQueue::new(2);
        let f = |b: u8| -> Frame { Arc::from(vec![b]) };
        assert!(matches!(q.offer(&f(1)), Offer::Offline));
        q.open();
        assert!(matches!(q.offer(&f(1)), Offer::Queued));
        assert!(matches!(q.offer(&f(2)), Offer::Queued));
        assert!(matches!(q.offer(&f(3)), Offer::Overflowed));
        assert_eq!(&*q.try_pop().unwrap(), &[2]);
        assert_eq!(q.close(), 1);
        assert!(q.try_pop().is_none());
        assert!(matches!(q.offer(&f(4)), Offer::Offline));
    }
}
