//! The one bounded queue between a thread that must never wait and one that drains it.
//!
//! Why one type: a 1 kHz loop or a zenoh callback hands values (events, samples, records) to
//! a slower thread, and neither may block nor allocate when the consumer falls behind. Each
//! such hand-over is the same three things: a fixed-capacity lock-free queue, a push that
//! drops the value when the queue is full instead of waiting, and a count of what was dropped
//! so that a summary can say how much the consumer missed. [`DropQueue`] is those three, so
//! that no site forgets the count or counts differently.

use std::sync::atomic::{AtomicU64, Ordering};

use crossbeam_queue::ArrayQueue;

/// A bounded multi-producer multi-consumer queue whose full pushes drop and are counted.
/// Lock-free; it allocates once, at construction.
#[derive(Debug)]
pub struct DropQueue<T> {
    queue: ArrayQueue<T>,
    dropped: AtomicU64,
}

impl<T> DropQueue<T> {
    /// A queue holding at most `capacity` values (at least 1).
    pub fn new(capacity: usize) -> Self {
        DropQueue {
            queue: ArrayQueue::new(capacity.max(1)),
            dropped: AtomicU64::new(0),
        }
    }

    /// Queues `value`, or drops and counts it when the queue is full; whether it was queued.
    /// Never blocks.
    pub fn push(&self, value: T) -> bool {
        if self.queue.push(value).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            false
        } else {
            true
        }
    }

    /// The oldest value, if any.
    pub fn pop(&self) -> Option<T> {
        self.queue.pop()
    }

    /// Values dropped because the queue was full, since construction.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Values queued now.
    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// Whether nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// The most values it holds.
    pub fn capacity(&self) -> usize {
        self.queue.capacity()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_queue_drops_the_new_value_and_counts_it() {
        let q = DropQueue::new(2);
        assert!(q.push(1) && q.push(2));
        assert!(!q.push(3), "full");
        assert_eq!((q.len(), q.dropped()), (2, 1));
        assert_eq!((q.pop(), q.pop(), q.pop()), (Some(1), Some(2), None));
        assert!(q.is_empty() && q.push(4));
        assert_eq!(q.dropped(), 1, "the count stays");
        assert_eq!(DropQueue::<u8>::new(0).capacity(), 1);
    }
}
