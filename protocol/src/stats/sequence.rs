//! Loss, reordering and duplicates from the sequence numbers of one stream: the workspace's
//! one way of reading them, for the master's states, the slave's commands and the probe
//! benchmark's replies.
//!
//! Why one lock-free counter for all three: the master counts states and the slave filters
//! commands inside zenoh's callbacks, which may run on several threads at once (one per peer
//! link), and a real-time thread or a status line reads the counts meanwhile; a counter that
//! needed `&mut` would need a lock there. One `fetch_max` decides what each number is, so two
//! callbacks racing on the same number agree that exactly one of them saw it first.
//!
//! Sequence numbers start at 1 (PROTOCOL.md, section 7: one more per message sent); 0 means
//! "none yet", so a 0 is never above the highest and counts as a duplicate. Loss is counted
//! RTP-style: every gap adds the numbers it skipped, every late arrival takes one back (it
//! was not lost after all), so `expected = received + lost`.

use std::sync::atomic::{AtomicU64, Ordering};

/// What one sequence number says about the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqEvent {
    /// The first, or exactly one more than the highest so far.
    InOrder,
    /// Above the highest with `missing` numbers skipped (lost, or still to come late).
    Gap {
        /// How many numbers were skipped.
        missing: u64,
    },
    /// Below the highest: it arrived out of order.
    Late,
    /// Equal to the highest.
    Duplicate,
}

impl SeqEvent {
    /// Whether the number was above every one seen before (in order or after a gap): the
    /// messages a receiver that wants only newer ones passes on.
    pub fn advances(self) -> bool {
        matches!(self, SeqEvent::InOrder | SeqEvent::Gap { .. })
    }
}

/// The counts of one stream of sequence numbers, written by any thread, read by any.
#[derive(Debug, Default)]
pub struct SequenceCounter {
    /// Highest number seen since the start or the last [`SequenceCounter::restart`] (0: none).
    highest: AtomicU64,
    arrivals: AtomicU64,
    lost: AtomicU64,
    reordered: AtomicU64,
    duplicates: AtomicU64,
}

impl Clone for SequenceCounter {
    /// A counter holding the counts of this one now.
    fn clone(&self) -> Self {
        let copy = |a: &AtomicU64| AtomicU64::new(a.load(Ordering::Relaxed));
        SequenceCounter {
            highest: copy(&self.highest),
            arrivals: copy(&self.arrivals),
            lost: copy(&self.lost),
            reordered: copy(&self.reordered),
            duplicates: copy(&self.duplicates),
        }
    }
}

impl SequenceCounter {
    /// Notes one sequence number. Lock-free: a `fetch_max` and a few counter adds.
    pub fn observe(&self, seq: u64) -> SeqEvent {
        self.arrivals.fetch_add(1, Ordering::Relaxed);
        let before = self.highest.fetch_max(seq, Ordering::AcqRel);
        if seq > before {
            let missing = if before == 0 { 0 } else { seq - before - 1 };
            if missing == 0 {
                SeqEvent::InOrder
            } else {
                self.lost.fetch_add(missing, Ordering::Relaxed);
                SeqEvent::Gap { missing }
            }
        } else if seq == before {
            self.duplicates.fetch_add(1, Ordering::Relaxed);
            SeqEvent::Duplicate
        } else {
            self.reordered.fetch_add(1, Ordering::Relaxed);
            // Counted as lost when its gap was seen; it arrived after all, out of order.
            let _ = self
                .lost
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |v| v.checked_sub(1));
            SeqEvent::Late
        }
    }

    /// Starts the sequence again (a new session numbers from 1): the next number is a first
    /// one. The counts so far stay.
    pub fn restart(&self) {
        self.highest.store(0, Ordering::Release);
    }

    /// Every number observed, duplicates included.
    pub fn arrivals(&self) -> u64 {
        self.arrivals.load(Ordering::Relaxed)
    }

    /// Messages received, duplicates excluded.
    pub fn received(&self) -> u64 {
        self.arrivals().saturating_sub(self.duplicates())
    }

    /// Numbers skipped by a gap and not arrived late since.
    pub fn lost(&self) -> u64 {
        self.lost.load(Ordering::Relaxed)
    }

    /// Messages that arrived below the highest number seen.
    pub fn reordered(&self) -> u64 {
        self.reordered.load(Ordering::Relaxed)
    }

    /// Messages that repeated the highest number seen.
    pub fn duplicates(&self) -> u64 {
        self.duplicates.load(Ordering::Relaxed)
    }

    /// Messages that were above every one seen before ([`SeqEvent::advances`]).
    pub fn advanced(&self) -> u64 {
        self.received().saturating_sub(self.reordered())
    }

    /// Messages that were not ([`SeqEvent::Late`] and [`SeqEvent::Duplicate`]).
    pub fn not_advanced(&self) -> u64 {
        self.reordered() + self.duplicates()
    }

    /// Distinct messages the stream should have delivered so far (received + lost).
    pub fn expected(&self) -> u64 {
        self.received() + self.lost()
    }

    /// `lost / expected`, 0 when nothing was expected.
    pub fn loss_ratio(&self) -> f64 {
        match self.expected() {
            0 => 0.0,
            e => self.lost() as f64 / e as f64,
        }
    }
}

/// Passes a message only when its sequence number is above every one seen in the current
/// session (a generation number that changes at each new session), so that neither a late
/// nor a replayed message overwrites a newer one in a latest-value slot. Lock-free, like the
/// [`SequenceCounter`] it is made of.
#[derive(Debug, Default)]
pub struct SessionSequenceFilter {
    sequence: SequenceCounter,
    generation: AtomicU64,
}

impl SessionSequenceFilter {
    /// Whether `seq` of session `generation` is newer than every one seen in it; a new
    /// `generation` forgets the sequence.
    pub fn admit(&self, generation: u64, seq: u64) -> bool {
        let known = self.generation.load(Ordering::Acquire);
        if known != generation
            && self
                .generation
                .compare_exchange(known, generation, Ordering::AcqRel, Ordering::Acquire)
                .is_ok()
        {
            self.sequence.restart();
        }
        self.sequence.observe(seq).advances()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn gaps_give_loss_and_late_arrivals_take_it_back() {
        let t = SequenceCounter::default();
        assert_eq!(t.observe(10), SeqEvent::InOrder, "the first number");
        assert_eq!(t.observe(11), SeqEvent::InOrder);
        assert_eq!(t.observe(14), SeqEvent::Gap { missing: 2 });
        assert_eq!(t.lost(), 2);
        assert_eq!(t.observe(12), SeqEvent::Late);
        assert_eq!(t.lost(), 1);
        assert_eq!(t.observe(14), SeqEvent::Duplicate);
        assert_eq!(t.observe(15), SeqEvent::InOrder);
        assert_eq!(t.arrivals(), 6);
        assert_eq!(t.expected(), 6);
        assert_eq!(t.received(), 5);
        assert_eq!(t.lost(), 1);
        assert_eq!(t.reordered(), 1);
        assert_eq!(t.duplicates(), 1);
        assert_eq!((t.advanced(), t.not_advanced()), (4, 2));
        assert!((t.loss_ratio() - 1.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn zero_is_none_and_a_late_one_below_the_first_loses_nothing() {
        let t = SequenceCounter::default();
        assert_eq!(t.observe(0), SeqEvent::Duplicate);
        assert_eq!(t.observe(5), SeqEvent::InOrder);
        assert_eq!(t.observe(3), SeqEvent::Late);
        assert_eq!(t.lost(), 0, "never below zero");
        assert_eq!(SequenceCounter::default().loss_ratio(), 0.0);
    }

    #[test]
    fn a_restart_forgets_the_sequence_and_keeps_the_counts() {
        let t = SequenceCounter::default();
        assert!(t.observe(1).advances());
        assert!(t.observe(2).advances());
        assert!(!t.observe(2).advances(), "a duplicate");
        assert!(!t.observe(1).advances(), "an old one");
        assert!(t.observe(10).advances(), "gaps are fine");
        assert!(!t.observe(9).advances());
        t.restart();
        assert_eq!(t.observe(1), SeqEvent::InOrder, "no gap across a restart");
        assert!(!t.observe(1).advances());
        assert_eq!((t.advanced(), t.not_advanced()), (4, 4));
        let copy = t.clone();
        assert_eq!((copy.arrivals(), copy.lost()), (8, 6));
    }

    #[test]
    fn concurrent_observers_agree_on_which_one_advanced() {
        let t = Arc::new(SequenceCounter::default());
        let threads: Vec<_> = (0..4)
            .map(|_| {
                let t = Arc::clone(&t);
                std::thread::spawn(move || {
                    (1..=10_000u64).filter(|&s| t.observe(s).advances()).count()
                })
            })
            .collect();
        let advanced: usize = threads.into_iter().map(|h| h.join().unwrap()).sum();
        // A number advances for at most one thread (the one whose `fetch_max` raised the
        // highest to it), and the counts agree with what the callers were told.
        assert!((1..=10_000).contains(&advanced), "{advanced}");
        assert_eq!(t.arrivals(), 40_000);
        assert_eq!(t.advanced(), advanced as u64);
        assert_eq!(t.advanced() + t.not_advanced(), 40_000);
        // Every number arrived at least once: nothing is lost.
        assert_eq!(t.lost(), 0);
    }
}
