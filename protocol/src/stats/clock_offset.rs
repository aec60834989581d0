//! The slave's clock seen from the master, so that ages can be measured across machines.
//!
//! Every `State` closes a four-timestamp exchange: the echoed command's send time `t1`
//! (master clock), the slave's receive time `t2` and send time `t3` (slave clock), and our
//! receive time `t4`. NTP's estimate of the offset (slave clock minus master clock) is
//! `θ = ((t2 − t1) + (t3 − t4)) / 2`; it is off by half the path's asymmetry, so, as NTP does,
//! we keep the estimate of the exchange with the smallest network round trip `(t4 − t1) −
//! (t3 − t2)` seen recently: a quick exchange had little room for asymmetry. "Recently" is
//! the current and the previous window of [`WINDOW`] exchanges, so the estimate follows a
//! drifting clock within two windows. Each process counts its clock from its own start
//! (`teleop_protocol::time`), so even on one host θ is the difference of the start times.
//!
//! `t1` is the command's stamp, taken when the haptic tick made it; the network side
//! publishes it up to one command period later, so that wait counts as forward delay: on a
//! LAN, where round trips are a fraction of a millisecond, θ is biased by up to half a
//! command period, and the command age includes the master's own publishing wait (which is
//! part of how old the command is when the slave acts on it).
//!
//! With θ, the master measures what the slave cannot: the age of the command the slave acted
//! on (`t3 − θ − t1`, one-way delay plus the slave's hold) and the age of the state each force
//! is rendered from (`now − (t3 − θ)`). One writer (the zenoh subscriber callback), any number
//! of readers, atomics only: unlike [`LinkStats`](super::LinkStats)'s filter, which one
//! owner updates, this one is read by the haptic tick while the network side writes it.

use std::sync::atomic::{AtomicI64, AtomicU64, Ordering};

use super::Exchange;

/// Exchanges per window of the minimum-delay filter (one per state: at the slave's default
/// 500 Hz, half a second).
pub const WINDOW: u64 = 256;

/// No estimate yet.
const NONE: i64 = i64::MIN;

/// The minimum-delay offset filter. Written by one thread, read by any.
#[derive(Debug)]
pub struct ClockOffset {
    /// Published estimate, ns (`NONE` before the first exchange).
    offset_ns: AtomicI64,
    /// Best (smallest network RTT) exchange of the current window: delay and offset.
    current_delay_ns: AtomicU64,
    current_offset_ns: AtomicI64,
    /// Best exchange of the previous window.
    previous_delay_ns: AtomicU64,
    previous_offset_ns: AtomicI64,
    /// Exchanges seen.
    exchanges: AtomicU64,
}

impl Default for ClockOffset {
    fn default() -> Self {
        ClockOffset {
            offset_ns: AtomicI64::new(NONE),
            current_delay_ns: AtomicU64::new(u64::MAX),
            current_offset_ns: AtomicI64::new(0),
            previous_delay_ns: AtomicU64::new(u64::MAX),
            previous_offset_ns: AtomicI64::new(0),
            exchanges: AtomicU64::new(0),
        }
    }
}

impl ClockOffset {
    /// Feeds one exchange (single writer). Inconsistent exchanges are ignored; returns
    /// whether it was used.
    pub fn observe(&self, ex: &Exchange) -> bool {
        let Some(delay) = ex.checked_network_rtt_ns() else {
            return false;
        };
        let r = Ordering::Relaxed;
        let offset = ex.offset_ns();
        let n = self.exchanges.fetch_add(1, r);
        if n > 0 && n.is_multiple_of(WINDOW) {
            self.previous_delay_ns
                .store(self.current_delay_ns.load(r), r);
            self.previous_offset_ns
                .store(self.current_offset_ns.load(r), r);
            self.current_delay_ns.store(u64::MAX, r);
        }
        if delay < self.current_delay_ns.load(r) {
            self.current_delay_ns.store(delay, r);
            self.current_offset_ns.store(offset, r);
        }
        let best = if self.previous_delay_ns.load(r) < self.current_delay_ns.load(r) {
            self.previous_offset_ns.load(r)
        } else {
            self.current_offset_ns.load(r)
        };
        self.offset_ns.store(best, Ordering::Release);
        true
    }

    /// The estimate, slave clock minus master clock, ns; `None` before the first exchange.
    pub fn offset_ns(&self) -> Option<i64> {
        match self.offset_ns.load(Ordering::Acquire) {
            NONE => None,
            v => Some(v),
        }
    }

    /// A slave timestamp on the master's clock (the raw value when there is no estimate yet).
    pub fn to_master_ns(&self, slave_ns: u64) -> u64 {
        let offset = self.offset_ns().unwrap_or(0);
        (slave_ns as i128 - offset as i128).clamp(0, u64::MAX as i128) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ex(t1: u64, forward: u64, hold: u64, backward: u64, offset: i64) -> Exchange {
        let t2 = (t1 + forward) as i64 + offset;
        Exchange {
            sent_ns: t1,
            peer_recv_ns: t2 as u64,
            peer_sent_ns: (t2 + hold as i64) as u64,
            recv_ns: t1 + forward + hold + backward,
        }
    }

    #[test]
    fn a_symmetric_exchange_gives_the_true_offset() {
        let c = ClockOffset::default();
        assert_eq!(c.offset_ns(), None);
        assert!(c.observe(&ex(1_000_000, 5_000, 300, 5_000, 123_456_789)));
        assert_eq!(c.offset_ns(), Some(123_456_789));
        assert_eq!(c.to_master_ns(123_456_789 + 42), 42);
    }

    #[test]
    fn the_quickest_exchange_wins_over_asymmetric_slow_ones() {
        let c = ClockOffset::default();
        let truth = -7_000_000;
        // Slow and asymmetric (forward 9 ms, back 1 ms): estimate off by 4 ms.
        c.observe(&ex(0, 9_000_000, 0, 1_000_000, truth));
        assert_eq!(c.offset_ns(), Some(truth + 4_000_000));
        // A quick symmetric one replaces it, and later slow ones do not.
        c.observe(&ex(10_000_000, 200_000, 0, 200_000, truth));
        c.observe(&ex(20_000_000, 9_000_000, 0, 1_000_000, truth));
        assert_eq!(c.offset_ns(), Some(truth));
    }

    #[test]
    fn the_estimate_follows_a_changed_clock_within_two_windows() {
        let c = ClockOffset::default();
        for i in 0..WINDOW {
            c.observe(&ex(i * 1_000_000, 100_000, 0, 100_000, 0));
        }
        assert_eq!(c.offset_ns(), Some(0));
        for i in WINDOW..3 * WINDOW {
            c.observe(&ex(i * 1_000_000, 300_000, 0, 300_000, 5_000_000));
        }
        assert_eq!(c.offset_ns(), Some(5_000_000));
    }

    #[test]
    fn inconsistent_exchanges_are_ignored() {
        let c = ClockOffset::default();
        let bad = Exchange {
            sent_ns: 10,
            peer_recv_ns: 100,
            peer_sent_ns: 50,
            recv_ns: 20,
        };
        assert!(!c.observe(&bad));
        assert_eq!(c.offset_ns(), None);
    }
}
