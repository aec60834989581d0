//! The clock every `_ns` field is stamped with.
//!
//! Each process measures time on its own monotonic clock, counted from the first call in the
//! process. Peers never assume their clocks agree: the link statistics estimate the offset
//! between them from four timestamps. Controllers never read this clock; their shells pass
//! the time into `step`.

use std::sync::OnceLock;
use std::time::Instant;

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
