//! A lock-free histogram of tick periods: fixed 10 µs buckets of atomic counters, so the
//! control thread records without locking or allocating and any thread reads a summary.

use std::sync::atomic::{AtomicU64, Ordering};

const BUCKET_NS: u64 = 10_000;
const BUCKETS: usize = 2_000; // 0 … 20 ms

/// Histogram of periods, nanoseconds, in 10 µs buckets up to 20 ms (longer ones in the last).
#[derive(Debug)]
pub struct PeriodHistogram {
    buckets: Box<[AtomicU64]>,
    count: AtomicU64,
    sum_ns: AtomicU64,
    max_ns: AtomicU64,
}

/// A summary of the recorded periods, microseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct PeriodSummary {
    /// Periods recorded.
    pub count: u64,
    /// Mean period.
    pub mean_us: f64,
    /// Median (upper edge of its 10 µs bucket).
    pub p50_us: f64,
    /// 99th percentile (upper edge of its bucket).
    pub p99_us: f64,
    /// 99.9th percentile (upper edge of its bucket).
    pub p999_us: f64,
    /// Longest period.
    pub max_us: f64,
}

impl Default for PeriodHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl PeriodHistogram {
    /// An empty histogram (allocates its buckets once).
    pub fn new() -> Self {
        Self {
            buckets: (0..BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
            max_ns: AtomicU64::new(0),
        }
    }

    /// Records one period.
    pub fn record(&self, period_ns: u64) {
        let i = ((period_ns / BUCKET_NS) as usize).min(BUCKETS - 1);
        self.buckets[i].fetch_add(1, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_ns.fetch_add(period_ns, Ordering::Relaxed);
        self.max_ns.fetch_max(period_ns, Ordering::Relaxed);
    }

    /// The summary so far.
    pub fn summary(&self) -> PeriodSummary {
        let count = self.count.load(Ordering::Relaxed);
        if count == 0 {
            return PeriodSummary::default();
        }
        let quantile = |q: f64| {
            let rank = ((count as f64) * q).ceil().max(1.0) as u64;
            let mut seen = 0;
            for (i, b) in self.buckets.iter().enumerate() {
                seen += b.load(Ordering::Relaxed);
                if seen >= rank {
                    return ((i as u64 + 1) * BUCKET_NS) as f64 * 1e-3;
                }
            }
            (BUCKETS as u64 * BUCKET_NS) as f64 * 1e-3
        };
        PeriodSummary {
            count,
            mean_us: self.sum_ns.load(Ordering::Relaxed) as f64 / count as f64 * 1e-3,
            p50_us: quantile(0.5),
            p99_us: quantile(0.99),
            p999_us: quantile(0.999),
            max_us: self.max_ns.load(Ordering::Relaxed) as f64 * 1e-3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_land_in_the_right_buckets() {
        let h = PeriodHistogram::new();
        for _ in 0..98 {
            h.record(2_000_000);
        }
        h.record(2_500_000);
        h.record(9_000_000);
        let s = h.summary();
        assert_eq!(s.count, 100);
        assert_eq!(s.p50_us, 2010.0);
        assert_eq!(s.p99_us, 2510.0);
        assert_eq!(s.max_us, 9000.0);
        assert!((s.mean_us - 2075.0).abs() < 1e-9);
    }
}
