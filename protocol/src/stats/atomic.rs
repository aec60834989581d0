//! Lock-free histograms for the real-time paths: a 1 kHz tick records into fixed arrays of
//! atomic counters (no allocation, no lock), and any other thread reads percentiles, as the
//! workspace's one [`HistogramSummary`]. Why not HDR histograms here: recording into one
//! needs `&mut`, so a reader on another thread would need a lock the tick could wait on.

use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

use super::{serialize_us, HistogramSummary};

/// Bucket width of [`AtomicHistogram::for_loop_periods`], ns.
pub const LOOP_PERIOD_RESOLUTION_NS: u64 = 1_000;
/// Buckets of [`AtomicHistogram::for_loop_periods`] (20 ms at 1 µs).
pub const LOOP_PERIOD_BUCKETS: usize = 20_000;

/// A fixed-resolution histogram of durations, written by one thread, read by any.
#[derive(Debug)]
pub struct AtomicHistogram {
    resolution_ns: u64,
    buckets: Box<[AtomicU32]>,
    overflow: AtomicU64,
    count: AtomicU64,
    min_ns: AtomicU64,
    max_ns: AtomicU64,
    sum_ns: AtomicU64,
}

impl AtomicHistogram {
    /// `buckets` buckets of `resolution_ns` each; larger values count as overflow (their
    /// percentile reads as the range's end, the max stays exact).
    pub fn new(resolution_ns: u64, buckets: usize) -> AtomicHistogram {
        AtomicHistogram {
            resolution_ns: resolution_ns.max(1),
            buckets: (0..buckets.max(1)).map(|_| AtomicU32::new(0)).collect(),
            overflow: AtomicU64::new(0),
            count: AtomicU64::new(0),
            min_ns: AtomicU64::new(u64::MAX),
            max_ns: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
        }
    }

    /// 1 µs buckets up to 20 ms: the histogram of every real-time loop's timing (the
    /// master's period deviation, the slave's achieved period), so that the two programs'
    /// figures read at the same resolution. Allocates its buckets (80 KB) once, here.
    pub fn for_loop_periods() -> AtomicHistogram {
        AtomicHistogram::new(LOOP_PERIOD_RESOLUTION_NS, LOOP_PERIOD_BUCKETS)
    }

    /// Records one value. Wait-free: a few relaxed atomic adds.
    pub fn record(&self, value_ns: u64) {
        let i = (value_ns / self.resolution_ns) as usize;
        match self.buckets.get(i) {
            Some(b) => {
                b.fetch_add(1, Ordering::Relaxed);
            }
            None => {
                self.overflow.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_ns.fetch_add(value_ns, Ordering::Relaxed);
        self.min_ns.fetch_min(value_ns, Ordering::Relaxed);
        self.max_ns.fetch_max(value_ns, Ordering::Relaxed);
    }

    /// Clears everything (readers may see a partly cleared histogram for a moment).
    pub fn reset(&self) {
        for b in self.buckets.iter() {
            b.store(0, Ordering::Relaxed);
        }
        self.overflow.store(0, Ordering::Relaxed);
        self.count.store(0, Ordering::Relaxed);
        self.sum_ns.store(0, Ordering::Relaxed);
        self.min_ns.store(u64::MAX, Ordering::Relaxed);
        self.max_ns.store(0, Ordering::Relaxed);
    }

    /// Percentiles now (the upper edge of a value's bucket, never above the exact max).
    pub fn summary(&self) -> HistogramSummary {
        let counts: Vec<u64> = self
            .buckets
            .iter()
            .map(|b| u64::from(b.load(Ordering::Relaxed)))
            .collect();
        let overflow = self.overflow.load(Ordering::Relaxed);
        let total: u64 = counts.iter().sum::<u64>() + overflow;
        if total == 0 {
            return HistogramSummary::default();
        }
        let max_ns = self.max_ns.load(Ordering::Relaxed);
        let quantile = |q: f64| {
            let rank = ((q * total as f64).ceil() as u64).max(1);
            let mut seen = 0;
            for (i, c) in counts.iter().enumerate() {
                seen += c;
                if seen >= rank {
                    // Upper edge of the bucket, never above the exact max.
                    let edge_ns = (i as u64 + 1) * self.resolution_ns;
                    return edge_ns.min(max_ns) as i64;
                }
            }
            max_ns as i64
        };
        HistogramSummary {
            count: total,
            min_ns: self.min_ns.load(Ordering::Relaxed).min(max_ns) as i64,
            p50_ns: quantile(0.5),
            p90_ns: quantile(0.9),
            p99_ns: quantile(0.99),
            p999_ns: quantile(0.999),
            max_ns: max_ns as i64,
            mean_ns: self.sum_ns.load(Ordering::Relaxed) as f64 / total as f64,
        }
    }
}

/// Timing of a real-time loop (the master's haptic loop): how far each period was from
/// nominal, and how long each tick computed.
#[derive(Debug)]
pub struct LoopStats {
    nominal_period_ns: u64,
    /// |period − nominal|, 1 µs buckets up to 20 ms.
    pub period_deviation: AtomicHistogram,
    /// Tick compute time, 50 ns buckets up to 1 ms.
    pub compute: AtomicHistogram,
    /// Periods longer than twice the nominal one.
    pub overruns: AtomicU64,
    /// Ticks run.
    pub ticks: AtomicU64,
}

/// A snapshot of [`LoopStats`].
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct LoopSummary {
    /// Nominal period, µs.
    pub nominal_period_us: f64,
    /// Ticks run.
    pub ticks: u64,
    /// Periods longer than twice the nominal one.
    pub overruns: u64,
    /// Deviation of the period from nominal (in µs in the JSON).
    #[serde(serialize_with = "serialize_us")]
    pub period_deviation: HistogramSummary,
    /// Compute time per tick (in µs in the JSON).
    #[serde(serialize_with = "serialize_us")]
    pub compute: HistogramSummary,
}

impl LoopStats {
    /// Stats for a loop of `nominal_period_ns`.
    pub fn new(nominal_period_ns: u64) -> LoopStats {
        LoopStats {
            nominal_period_ns,
            period_deviation: AtomicHistogram::for_loop_periods(),
            compute: AtomicHistogram::new(50, 20_000),
            overruns: AtomicU64::new(0),
            ticks: AtomicU64::new(0),
        }
    }

    /// Records one tick: the period since the previous one (if any) and the compute time.
    pub fn record(&self, period_ns: Option<u64>, compute_ns: u64) {
        self.ticks.fetch_add(1, Ordering::Relaxed);
        if let Some(p) = period_ns {
            self.period_deviation
                .record(p.abs_diff(self.nominal_period_ns));
            if p > 2 * self.nominal_period_ns {
                self.overruns.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.compute.record(compute_ns);
    }

    /// Snapshot.
    pub fn summary(&self) -> LoopSummary {
        LoopSummary {
            nominal_period_us: self.nominal_period_ns as f64 * 1e-3,
            ticks: self.ticks.load(Ordering::Relaxed),
            overruns: self.overruns.load(Ordering::Relaxed),
            period_deviation: self.period_deviation.summary(),
            compute: self.compute.summary(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let h = AtomicHistogram::new(1_000, 100);
        for v in 1..=1000u64 {
            h.record(v * 50); // 0.05 .. 50 µs
        }
        let s = h.summary().us();
        assert_eq!(s.count, 1000);
        assert!((s.p50_us - 25.0).abs() <= 1.0, "{s:?}");
        assert!((s.p99_us - 49.5).abs() <= 1.0, "{s:?}");
        assert_eq!(s.max_us, 50.0);
        h.record(10_000_000);
        assert_eq!(h.summary().us().max_us, 10_000.0);
        h.reset();
        assert_eq!(h.summary().count, 0);
    }

    #[test]
    fn loop_periods_read_at_a_microsecond_and_a_long_one_as_the_max() {
        let h = AtomicHistogram::for_loop_periods();
        for _ in 0..98 {
            h.record(2_000_400);
        }
        h.record(2_500_000);
        h.record(25_000_000); // beyond the 20 ms range
        let s = h.summary().us();
        assert_eq!(s.count, 100);
        assert_eq!(s.p50_us, 2001.0, "the upper edge of its 1 µs bucket");
        assert_eq!(s.p99_us, 2501.0);
        assert_eq!(s.p999_us, 25_000.0, "an overflow reads as the exact max");
        assert_eq!(s.max_us, 25_000.0);
        assert!((s.mean_us - 2_235.392).abs() < 1e-6, "{}", s.mean_us);
    }

    #[test]
    fn loop_stats_measure_deviation_from_nominal() {
        let s = LoopStats::new(1_000_000);
        s.record(None, 2_000);
        s.record(Some(1_010_000), 3_000);
        s.record(Some(990_000), 3_000);
        s.record(Some(2_500_000), 3_000);
        let sum = s.summary();
        assert_eq!(sum.ticks, 4);
        assert_eq!(sum.overruns, 1);
        assert_eq!(sum.period_deviation.count, 3);
        assert_eq!(sum.period_deviation.us().max_us, 1500.0);
        assert!((sum.period_deviation.us().p50_us - 10.0).abs() <= 1.0);
    }
}
