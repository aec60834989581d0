//! How long a command waited in a queue somewhere on its way, without synchronised clocks.
//!
//! The watchdog sees a command that stops arriving; it does not see one that keeps arriving,
//! on time between commands, but later and later after it was sent: a transport that queues
//! (QUIC's congestion window under loss, a TCP retransmission, a buffer on the path). The
//! slave would then act on what the operator did a second ago, at the usual rate. Each
//! command carries its send time on the master's clock; the two clocks count from unrelated
//! origins, so `recv_ns − sent_ns` is the one-way delay plus an unknown constant. Its minimum
//! over a recent window is the path's own delay plus the same constant, and the excess of a
//! command above that minimum is the time it spent queued (plus jitter): the constant cancels
//! and no clock synchronisation is needed. A long but steady link (a satellite hop) has no
//! excess; a queue building up has.
//!
//! The minimum is kept over a window of two buckets (each `window_ns / 2`): a path that
//! becomes faster lowers it at once; one that becomes slower (a route change) is learnt within
//! a window. The rate difference of the two clocks (tens of ppm) shifts it by well under a
//! millisecond per window.

/// The sliding minimum of `recv_ns − sent_ns`, and each command's excess above it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DelayFloor {
    bucket_ns: u64,
    /// Start of the current bucket, slave clock.
    bucket_start_ns: Option<u64>,
    current_min: Option<i128>,
    previous_min: Option<i128>,
}

impl DelayFloor {
    /// A floor remembered over `window_ns` (at least 2 ns).
    pub fn new(window_ns: u64) -> Self {
        Self {
            bucket_ns: (window_ns / 2).max(1),
            bucket_start_ns: None,
            current_min: None,
            previous_min: None,
        }
    }

    /// Forgets everything (a new master session: its clock has a new origin).
    pub fn reset(&mut self) {
        *self = Self::new(self.bucket_ns * 2);
    }

    /// Takes one command's receive time (slave clock) and send time (master clock); returns
    /// how far its delay lies above the window's minimum, including this command, ns.
    pub fn excess_ns(&mut self, recv_ns: u64, sent_ns: u64) -> u64 {
        let start = *self.bucket_start_ns.get_or_insert(recv_ns);
        let elapsed = recv_ns.saturating_sub(start);
        if elapsed >= self.bucket_ns {
            // One bucket on: the current one becomes the previous one. Two or more: both are
            // older than the window.
            self.previous_min = if elapsed < 2 * self.bucket_ns {
                self.current_min
            } else {
                None
            };
            self.current_min = None;
            self.bucket_start_ns = Some(recv_ns);
        }
        let d = i128::from(recv_ns) - i128::from(sent_ns);
        let cur = self.current_min.map_or(d, |m| m.min(d));
        self.current_min = Some(cur);
        let floor = self.previous_min.map_or(cur, |p| p.min(cur));
        u64::try_from(d - floor).unwrap_or(u64::MAX)
    }

    /// The current floor (`recv − sent` at its minimum), ns, if any command was seen.
    pub fn floor_ns(&self) -> Option<i128> {
        match (self.previous_min, self.current_min) {
            (Some(p), Some(c)) => Some(p.min(c)),
            (p, c) => p.or(c),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_steady_delay_has_no_excess_whatever_the_clock_origins() {
        // The master's clock far ahead of the slave's, and far behind: only the spread counts.
        for offset in [0i64, 5_000_000_000, -3_000_000_000] {
            let mut f = DelayFloor::new(10_000 * MS);
            for i in 0..5000u64 {
                let sent = (10_000_000_000 + i * MS) as i64 + offset;
                let recv = 10_000_000_000 + i * MS + 800 * MS; // 800 ms, steady
                assert_eq!(f.excess_ns(recv, sent as u64), 0, "offset {offset}, i {i}");
            }
        }
    }

    #[test]
    fn a_queue_building_up_shows_as_excess() {
        let mut f = DelayFloor::new(10_000 * MS);
        let mut last = 0;
        for i in 0..1000u64 {
            // 50 ms of path, plus a queue growing by 0.5 ms per command.
            let sent = 1_000 * MS + i * MS;
            let recv = sent + 50 * MS + i * MS / 2;
            last = f.excess_ns(recv, sent);
        }
        assert_eq!(last, 999 * MS / 2);
        assert_eq!(f.floor_ns(), Some(i128::from(50 * MS)));
    }

    #[test]
    fn a_slower_path_is_learnt_within_a_window_and_a_faster_one_at_once() {
        let mut f = DelayFloor::new(2_000 * MS);
        let mut t = 0;
        let send = |f: &mut DelayFloor, delay_ms: u64, t: &mut u64| {
            *t += MS;
            f.excess_ns(*t + delay_ms * MS, *t)
        };
        for _ in 0..3000 {
            send(&mut f, 20, &mut t);
        }
        // The route changes to 70 ms: excess first, then forgotten after one window.
        assert_eq!(send(&mut f, 70, &mut t), 50 * MS);
        for _ in 0..2100 {
            send(&mut f, 70, &mut t);
        }
        assert_eq!(send(&mut f, 70, &mut t), 0);
        // And back to 20 ms: the floor follows at once, nothing looks queued.
        assert_eq!(send(&mut f, 20, &mut t), 0);
        assert_eq!(send(&mut f, 70, &mut t), 50 * MS);
    }

    #[test]
    fn a_gap_longer_than_the_window_forgets_the_old_floor() {
        let mut f = DelayFloor::new(2_000 * MS);
        f.excess_ns(1_000 * MS + 10 * MS, 1_000 * MS);
        // 10 s later, over a 100 ms path.
        assert_eq!(f.excess_ns(11_000 * MS + 100 * MS, 11_000 * MS), 0);
    }

    #[test]
    fn reset_forgets_the_old_sessions_clock() {
        let mut f = DelayFloor::new(10_000 * MS);
        f.excess_ns(5_000 * MS, 4_990 * MS);
        // A new master counts from 0: its `recv − sent` is 5 s larger.
        assert!(f.excess_ns(5_001 * MS, 0) > 4_000 * MS);
        f.reset();
        assert_eq!(f.excess_ns(5_002 * MS, MS), 0);
        assert_eq!(f.excess_ns(5_003 * MS, 2 * MS), 0);
    }
}
