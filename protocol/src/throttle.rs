//! Rate-limited log lines for events that can happen once per message.
//!
//! Why: a warning on a network path fires once per message that causes it, and the sender
//! decides how many there are. A peer asking for the session 1,000 times a second while a
//! master holds it was answered `Busy` 1,000 times a second, each with its own warning: 5,000
//! lines and nearly 1 MB of log in 5 s, burying every other event and filling the journal
//! at the attacker's pace. The count of what happened belongs in the programs' counters
//! (status lines and summaries); the log needs only to say that it is happening.
//!
//! So each such warning goes through a [`LogThrottle`]: the first occurrence is logged at
//! once, the ones within the next [`LOG_INTERVAL_NS`] are only counted, and the first one
//! after that is logged with how many were left out since the previous line (`suppressed`)
//! and how many there were in all (`total`). A flood therefore writes one line a second per
//! kind of event, and a rare event is logged every time, exactly as before. The
//! [`throttled!`](crate::throttled) macro wraps a `tracing` call in it.
//!
//! A throttle is a few atomics: it is shared by zenoh's callbacks, which run concurrently,
//! and never takes a lock.

use std::sync::atomic::{AtomicU64, Ordering};

use crate::time::monotonic_ns;

#[doc(hidden)]
pub use tracing;

/// At most one line per kind of event in this interval (1 s).
pub const LOG_INTERVAL_NS: u64 = 1_000_000_000;

/// `last_ns` before the first line.
const NEVER: u64 = u64::MAX;

/// What a line that is due reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tally {
    /// Occurrences since the previous line that were counted but not logged.
    pub suppressed: u64,
    /// Occurrences so far, this one included.
    pub total: u64,
}

/// One kind of event's log limiter: the first at once, then at most one line per interval.
#[derive(Debug)]
pub struct LogThrottle {
    interval_ns: u64,
    /// When the last line was written ([`NEVER`]: not yet).
    last_ns: AtomicU64,
    suppressed: AtomicU64,
    total: AtomicU64,
}

impl Default for LogThrottle {
    fn default() -> Self {
        LogThrottle::per_second()
    }
}

impl LogThrottle {
    /// A throttle with its own interval.
    pub const fn new(interval_ns: u64) -> LogThrottle {
        LogThrottle {
            interval_ns,
            last_ns: AtomicU64::new(NEVER),
            suppressed: AtomicU64::new(0),
            total: AtomicU64::new(0),
        }
    }

    /// At most one line per [`LOG_INTERVAL_NS`].
    pub const fn per_second() -> LogThrottle {
        LogThrottle::new(LOG_INTERVAL_NS)
    }

    /// Counts one occurrence at `now_ns` (any monotonic clock, the same for every call);
    /// `Some` when it is to be logged, with what the line reports.
    pub fn hit(&self, now_ns: u64) -> Option<Tally> {
        let total = self.total.fetch_add(1, Ordering::Relaxed) + 1;
        let last = self.last_ns.load(Ordering::Relaxed);
        let due = last == NEVER || now_ns.saturating_sub(last) >= self.interval_ns;
        // One of concurrent callers wins the line; the others count as suppressed.
        if due
            && self
                .last_ns
                .compare_exchange(last, now_ns, Ordering::Relaxed, Ordering::Relaxed)
                .is_ok()
        {
            Some(Tally {
                suppressed: self.suppressed.swap(0, Ordering::Relaxed),
                total,
            })
        } else {
            self.suppressed.fetch_add(1, Ordering::Relaxed);
            None
        }
    }

    /// [`LogThrottle::hit`] now, on the process's [`monotonic_ns`] clock.
    pub fn hit_now(&self) -> Option<Tally> {
        self.hit(monotonic_ns())
    }

    /// Occurrences counted so far.
    pub fn total(&self) -> u64 {
        self.total.load(Ordering::Relaxed)
    }
}

/// A `tracing` event at `level` (`warn`, `info`, …) through a [`LogThrottle`]: logged only
/// when the throttle says so, with its `suppressed` and `total` fields before the caller's.
///
/// ```
/// use teleop_protocol::throttle::LogThrottle;
/// let busy = LogThrottle::per_second();
/// for zid in ["a", "b", "c"] {
///     // One line for "a"; "b" and "c" are counted in the next line, a second or more later.
///     teleop_protocol::throttled!(busy, warn, zid, "hello answered busy");
/// }
/// assert_eq!(busy.total(), 3);
/// ```
#[macro_export]
macro_rules! throttled {
    ($throttle:expr, $level:ident, $($arg:tt)+) => {
        if let Some(tally) = $throttle.hit_now() {
            $crate::throttle::tracing::$level!(
                suppressed = tally.suppressed,
                total = tally.total,
                $($arg)+
            );
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = LOG_INTERVAL_NS;

    #[test]
    fn the_first_is_logged_then_one_line_a_second_with_the_count_left_out() {
        let t = LogThrottle::per_second();
        // At the clock's very start (0 ns) the first still logs.
        assert_eq!(
            t.hit(0),
            Some(Tally {
                suppressed: 0,
                total: 1
            })
        );
        // A flood within the second: counted, not logged.
        for i in 1..1000 {
            assert_eq!(t.hit(i * 1_000_000), None, "occurrence {i}");
        }
        // The first one a second after the last line carries the 999 left out.
        assert_eq!(
            t.hit(S),
            Some(Tally {
                suppressed: 999,
                total: 1001
            })
        );
        assert_eq!(t.hit(S + 1), None);
        assert_eq!(
            t.hit(3 * S),
            Some(Tally {
                suppressed: 1,
                total: 1003
            })
        );
        assert_eq!(t.total(), 1003);
    }

    #[test]
    fn a_rare_event_is_logged_every_time() {
        let t = LogThrottle::per_second();
        for k in 1..=5 {
            let tally = t.hit(k * 2 * S).expect("two seconds apart: logged");
            assert_eq!(tally.suppressed, 0);
            assert_eq!(tally.total, k);
        }
    }

    #[test]
    fn concurrent_callers_write_one_line_per_interval_and_lose_no_count() {
        let t = std::sync::Arc::new(LogThrottle::per_second());
        let logged = std::sync::Arc::new(AtomicU64::new(0));
        let reported = std::sync::Arc::new(AtomicU64::new(0));
        let threads: Vec<_> = (0..4)
            .map(|_| {
                let (t, logged, reported) = (t.clone(), logged.clone(), reported.clone());
                std::thread::spawn(move || {
                    // Every thread at the same instants: 10 intervals, 1,000 each.
                    for i in 0..10_000u64 {
                        if let Some(tally) = t.hit(1 + (i / 1000) * S) {
                            logged.fetch_add(1, Ordering::Relaxed);
                            reported.fetch_add(1 + tally.suppressed, Ordering::Relaxed);
                        }
                    }
                })
            })
            .collect();
        for th in threads {
            th.join().unwrap();
        }
        assert_eq!(logged.load(Ordering::Relaxed), 10, "one line per interval");
        assert_eq!(t.total(), 40_000);
        // Every occurrence is in a line except those after the last one.
        let pending = t.suppressed.load(Ordering::Relaxed);
        assert_eq!(reported.load(Ordering::Relaxed) + pending, 40_000);
    }

    #[test]
    fn the_macro_logs_only_when_due() {
        let t = LogThrottle::new(u64::MAX);
        for _ in 0..3 {
            crate::throttled!(t, warn, what = "x", "an event");
        }
        assert_eq!(t.total(), 3);
        assert_eq!(t.suppressed.load(Ordering::Relaxed), 2);
    }
}
