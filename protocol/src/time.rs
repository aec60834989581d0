//! The clock every `_ns` field is stamped with.
//!
//! Each process measures time on its own monotonic clock, counted from the first call in the
//! process. Peers never assume their clocks agree: the link statistics estimate the offset
//! between them from four timestamps. Controllers never read this clock; their shells pass
//! the time into `step`.

use std::sync::OnceLock;
use std::time::{Duration, Instant};

fn epoch() -> Instant {
    static EPOCH: OnceLock<Instant> = OnceLock::new();
    *EPOCH.get_or_init(Instant::now)
}

/// Nanoseconds of this process's monotonic clock (0 at the first call in the process).
///
/// Saturates after about 584 years of uptime.
#[inline]
pub fn monotonic_ns() -> u64 {
    u64::try_from(epoch().elapsed().as_nanos()).unwrap_or(u64::MAX)
}

/// Nanoseconds since the Unix epoch on the system's wall clock (0 if it reads before 1970).
///
/// Only for what two processes on one machine (or on machines whose clocks are kept in step,
/// as a robot's computers are) must compare directly: the age of a sibling arm's state
/// ([`crate::slave_to_slave`]). Everything else is stamped with [`monotonic_ns`].
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// Sleeps until `deadline_ns` of `clock`: an OS sleep for all but the last `spin_ns`, then a
/// spin.
///
/// Why both: an OS sleep alone wakes up to a timer slack late, a spin alone burns a core for
/// the whole period. The real-time loops of both programs (the master's haptic loop, the
/// slave's control loop) wake this way; the clock is passed in so that a loop on a virtual
/// clock sleeps on the same one. A sleep that returns early sleeps again.
pub fn sleep_until(deadline_ns: u64, spin_ns: u64, clock: fn() -> u64) {
    loop {
        let now = clock();
        if now >= deadline_ns {
            return;
        }
        let left = deadline_ns - now;
        if left > spin_ns {
            std::thread::sleep(Duration::from_nanos(left - spin_ns));
        } else {
            std::hint::spin_loop();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_never_goes_back_and_advances() {
        let a = monotonic_ns();
        let mut last = a;
        for _ in 0..10_000 {
            let now = monotonic_ns();
            assert!(now >= last);
            last = now;
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
        assert!(monotonic_ns() >= a + 2_000_000);
    }
}
