//! `meta/stats.json` and each episode's `stats/…` columns: per feature and per element, over
//! the frames, the statistics LeRobot normalises with (`min`, `max`, `mean`, `std`, `count`
//! and the quantiles `q01` … `q99`).
//!
//! Why computed here rather than left to LeRobot: a dataset without them cannot be trained
//! on as it is, and LeRobot computes them once, at recording time, exactly so (per element,
//! reducing over the frames only, so a `[20, 3]` window has `[20, 3]` statistics).
//!
//! Why streaming: the frames are written as they are made, so the statistics are kept as
//! running values whose size does not depend on the number of frames: count, min, max,
//! Welford's mean and sum of squared deviations (in `f64`, as exact as the two-pass formula
//! to rounding), and for the quantiles a histogram per element. A histogram is also how
//! LeRobot itself estimates quantiles (`RunningQuantileStats`, 5000 bins over an episode's
//! range; across episodes it averages the episodes' quantiles). Ours:
//!
//! - the first [`Quantiles::bins`] values of an element are kept as they are, so an
//!   episode of up to that many frames has the exact quantiles (numpy's linear
//!   interpolation);
//! - past that, a histogram of as many bins over the range of those values; a value outside
//!   doubles the range toward it (pairs of bins merge, so no count moves between values),
//!   so a bin stays narrower than `4 · (max − min) / bins` (`2 ·` when the range only ever
//!   grew one way); each bin keeps the smallest and largest value it holds,
//!   and a quantile interpolates within them. So a quantile is off by less than one bin's
//!   width (under 0.4 % of the element's range with 1024 bins), and exact where its bin
//!   holds one value (flags, masks, buttons).
//!
//! The bins per element are 1024 up to 512 elements in all (368 at 50 fps: 4.5 MB for the
//! dataset's statistics and as much for an episode's), fewer when a lower fps makes the
//! windows wider ([`bins_for`]: 317 at 10 fps, 64 at 1 fps), so the statistics stay within
//! about 13 MB at any fps. A bin keeps its smallest and largest value as `f32`, the
//! features' precision (an index past 2^24 is rounded there, far inside a bin).

use serde_json::{json, Map, Value};

/// The quantiles LeRobot records, with their keys.
const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

/// Bins per element at most, and in all over a feature set (a budget of about 8 MB).
const MAX_BINS: usize = 1024;
const BIN_BUDGET: usize = 1 << 19;
const MIN_BINS: usize = 64;

/// Bins per element for a dataset of `elements` elements in all features.
pub(crate) fn bins_for(elements: usize) -> usize {
    (BIN_BUDGET / elements.max(1)).clamp(MIN_BINS, MAX_BINS)
}

/// One histogram bin: how many values, and the smallest and largest of them (`f32`, the
/// features' own precision; one cache line holds five bins, so a value costs one miss).
#[derive(Debug, Clone, Copy)]
struct Bin {
    count: u32,
    min: f32,
    max: f32,
}

const EMPTY: Bin = Bin {
    count: 0,
    min: f32::INFINITY,
    max: f32::NEG_INFINITY,
};

/// The quantile estimate of one element: exact values first, then a histogram.
#[derive(Debug, Clone)]
struct Quantiles {
    /// The histogram's size, and the exact values kept before it.
    bins: usize,
    exact: Vec<f64>,
    /// The histogram (empty until `exact` is full): its low edge, bin width (and its
    /// inverse), and the bins.
    lo: f64,
    width: f64,
    per_width: f64,
    hist: Vec<Bin>,
}

impl Quantiles {
    fn new(bins: usize) -> Quantiles {
        Quantiles {
            bins,
            exact: Vec::new(),
            lo: 0.0,
            width: 0.0,
            per_width: 0.0,
            hist: Vec::new(),
        }
    }

    fn add(&mut self, v: f64) {
        if !v.is_finite() {
            return;
        }
        if self.hist.is_empty() {
            if self.exact.len() < self.bins {
                self.exact.push(v);
                return;
            }
            self.start_histogram();
        }
        self.insert(v);
    }

    /// Turns the exact values into the histogram, over their range.
    fn start_histogram(&mut self) {
        let (lo, hi) = self
            .exact
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(*v), b.max(*v))
            });
        // A range of one value still needs a width: a relative epsilon of it.
        let span = (hi - lo).max(lo.abs().max(1.0) * 1e-9);
        self.lo = lo;
        self.width = span / self.bins as f64 * (1.0 + 1e-9);
        self.per_width = 1.0 / self.width;
        self.hist = vec![EMPTY; self.bins];
        for v in std::mem::take(&mut self.exact) {
            self.insert(v);
        }
    }

    fn insert(&mut self, v: f64) {
        loop {
            let pos = (v - self.lo) * self.per_width;
            if pos < 0.0 {
                self.double(true);
            } else if pos >= self.bins as f64 {
                self.double(false);
            } else {
                let b = &mut self.hist[(pos as usize).min(self.bins - 1)];
                let x = v as f32;
                b.count += 1;
                b.min = b.min.min(x);
                b.max = b.max.max(x);
                return;
            }
        }
    }

    /// Doubles the range toward lower values (`down`) or higher ones, merging pairs of bins.
    fn double(&mut self, down: bool) {
        let n = self.bins;
        let mut hist = vec![EMPTY; n];
        // Old bin i goes to new bin i / 2, shifted up by half the bins when the range grows
        // downward (an odd count of bins leaves the last old bin alone in its pair).
        let shift = if down { n - n.div_ceil(2) } else { 0 };
        for (i, b) in self.hist.iter().enumerate() {
            let j = &mut hist[i / 2 + shift];
            j.count += b.count;
            j.min = j.min.min(b.min);
            j.max = j.max.max(b.max);
        }
        if down {
            self.lo -= shift as f64 * 2.0 * self.width;
        }
        self.width *= 2.0;
        self.per_width = 1.0 / self.width;
        self.hist = hist;
    }

    /// The `q`-quantile, linearly interpolated between ranks as numpy's default does.
    fn quantile(&self, q: f64, n: u64) -> f64 {
        if n == 0 {
            return 0.0;
        }
        if self.hist.is_empty() {
            let mut sorted = self.exact.clone();
            sorted.sort_by(f64::total_cmp);
            return quantile_sorted(&sorted, q);
        }
        let total: u64 = self.hist.iter().map(|b| u64::from(b.count)).sum();
        let pos = q * (total.max(1) - 1) as f64;
        let (lo, hi) = (pos.floor() as u64, pos.ceil() as u64);
        let (a, b) = (self.ranked(lo), self.ranked(hi));
        a + (b - a) * (pos - lo as f64)
    }

    /// The value of rank `r` (0-based): within its bin, spread evenly from the bin's smallest
    /// to its largest value.
    fn ranked(&self, r: u64) -> f64 {
        let mut before = 0u64;
        for b in &self.hist {
            let c = u64::from(b.count);
            if r < before + c {
                let (min, max) = (f64::from(b.min), f64::from(b.max));
                if c == 1 || min == max {
                    return min;
                }
                let f = (r - before) as f64 / (c - 1) as f64;
                return min + (max - min) * f;
            }
            before += c;
        }
        self.hist
            .iter()
            .map(|b| f64::from(b.max))
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// The `q`-quantile of sorted values, linearly interpolated (numpy's default).
fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => 0.0,
        n => {
            let pos = q * (n - 1) as f64;
            let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
            sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
        }
    }
}

/// One element's running statistics.
#[derive(Debug, Clone)]
struct Element {
    n: u64,
    mean: f64,
    m2: f64,
    min: f64,
    max: f64,
    quantiles: Quantiles,
}

impl Element {
    fn new(bins: usize) -> Element {
        Element {
            n: 0,
            mean: 0.0,
            m2: 0.0,
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            quantiles: Quantiles::new(bins),
        }
    }

    fn add(&mut self, v: f64) {
        self.n += 1;
        let d = v - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (v - self.mean);
        self.min = self.min.min(v);
        self.max = self.max.max(v);
        self.quantiles.add(v);
    }
}

/// The running statistics of one feature: an element per value of its shape.
#[derive(Debug, Clone)]
pub(crate) struct FeatureStats {
    shape: Vec<usize>,
    frames: u64,
    elements: Vec<Element>,
}

impl FeatureStats {
    /// Empty statistics of a feature of `shape`, `bins` histogram bins per element.
    pub(crate) fn new(shape: &[usize], bins: usize) -> FeatureStats {
        let width = shape.iter().product();
        FeatureStats {
            shape: shape.to_vec(),
            frames: 0,
            elements: (0..width).map(|_| Element::new(bins)).collect(),
        }
    }

    /// Adds one frame's values (as many as the shape has elements).
    pub(crate) fn add_frame(&mut self, values: impl IntoIterator<Item = f64>) {
        self.frames += 1;
        for (e, v) in self.elements.iter_mut().zip(values) {
            e.add(v);
        }
    }

    /// The statistics as LeRobot stores them, each a JSON array of the feature's shape
    /// (`count` a one-element array); zeros for a feature without frames.
    pub(crate) fn to_json(&self) -> Value {
        let n = self.frames;
        let pick = |f: &dyn Fn(&Element) -> f64| -> Vec<f64> {
            self.elements
                .iter()
                .map(|e| if n == 0 { 0.0 } else { f(e) })
                .collect()
        };
        let mut out = Map::new();
        out.insert("min".into(), shaped(&pick(&|e| e.min), &self.shape));
        out.insert("max".into(), shaped(&pick(&|e| e.max), &self.shape));
        out.insert("mean".into(), shaped(&pick(&|e| e.mean), &self.shape));
        out.insert(
            "std".into(),
            shaped(&pick(&|e| (e.m2 / e.n.max(1) as f64).sqrt()), &self.shape),
        );
        for (key, q) in QUANTILES {
            out.insert(
                key.into(),
                shaped(&pick(&|e| e.quantiles.quantile(q, e.n)), &self.shape),
            );
        }
        out.insert("count".into(), json!([n]));
        Value::Object(out)
    }
}

/// Flat values as nested JSON arrays of `shape`.
fn shaped(values: &[f64], shape: &[usize]) -> Value {
    match shape {
        [] | [_] => json!(values),
        [_, rest @ ..] => {
            let inner: usize = rest.iter().product();
            Value::Array(
                values
                    .chunks(inner.max(1))
                    .map(|c| shaped(c, rest))
                    .collect(),
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn statistics_are_per_element_over_frames_in_the_feature_shape() {
        let mut s = FeatureStats::new(&[2, 2], 1024);
        s.add_frame([0.0, 1.0, 2.0, 3.0]);
        s.add_frame([4.0, 5.0, 6.0, 7.0]);
        let s = s.to_json();
        assert_eq!(s["min"], json!([[0.0, 1.0], [2.0, 3.0]]));
        assert_eq!(s["max"], json!([[4.0, 5.0], [6.0, 7.0]]));
        assert_eq!(s["mean"], json!([[2.0, 3.0], [4.0, 5.0]]));
        assert_eq!(s["std"], json!([[2.0, 2.0], [2.0, 2.0]]));
        assert_eq!(s["q50"], json!([[2.0, 3.0], [4.0, 5.0]]));
        assert_eq!(s["count"], json!([2]));
    }

    #[test]
    fn quantiles_interpolate_as_numpy_does() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile_sorted(&v, 0.5), 2.5);
        assert_eq!(quantile_sorted(&v, 0.0), 1.0);
        assert!((quantile_sorted(&v, 0.99) - 3.97).abs() < 1e-12);
    }

    fn exact(values: &[f64], q: f64) -> f64 {
        let mut s = values.to_vec();
        s.sort_by(f64::total_cmp);
        quantile_sorted(&s, q)
    }

    #[test]
    fn a_flag_keeps_exact_quantiles_past_the_exact_values() {
        let mut q = Quantiles::new(64);
        let values: Vec<f64> = (0..10_000).map(|i| f64::from(i % 10 < 3)).collect();
        values.iter().for_each(|v| q.add(*v));
        assert!(!q.hist.is_empty(), "past the exact values");
        for (_, p) in QUANTILES {
            assert_eq!(q.quantile(p, 10_000), exact(&values, p), "q{p}");
        }
    }

    proptest! {
        /// Whatever the values (spread, drifting out of the first range one way or both,
        /// repeated), each quantile is within one bin of numpy's: less than
        /// 4 · (max − min) / bins.
        #[test]
        fn histogram_quantiles_are_within_one_bin_of_the_exact_ones(
            base in proptest::collection::vec(-10.0f64..10.0, 1..400),
            drift in -50.0f64..50.0,
            swing in any::<bool>(),
            n in 1usize..6000,
            bins in prop::sample::select(vec![64usize, 256, 1024]),
        ) {
            let values: Vec<f64> = (0..n)
                .map(|i| {
                    let sign = if swing && i % 2 == 1 { -1.0 } else { 1.0 };
                    base[i % base.len()] + sign * drift * (i as f64 / n as f64)
                })
                .collect();
            let mut q = Quantiles::new(bins);
            values.iter().for_each(|v| q.add(*v));
            let (lo, hi) = values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(*v), b.max(*v)));
            let bound = 4.0 * (hi - lo) / bins as f64 + 1e-9;
            for (_, p) in QUANTILES {
                let (got, want) = (q.quantile(p, n as u64), exact(&values, p));
                prop_assert!((got - want).abs() <= bound, "q{}: {} vs {} (bound {})", p, got, want, bound);
            }
        }

        /// Welford's mean and deviation equal the two-pass formulas to rounding.
        #[test]
        fn running_mean_and_std_equal_the_two_pass_ones(
            values in proptest::collection::vec(-1e3f64..1e3, 1..2000),
        ) {
            let mut s = FeatureStats::new(&[1], 64);
            values.iter().for_each(|v| s.add_frame([*v]));
            let j = s.to_json();
            let n = values.len() as f64;
            let mean = values.iter().sum::<f64>() / n;
            let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt();
            prop_assert!((j["mean"][0].as_f64().unwrap() - mean).abs() < 1e-9);
            prop_assert!((j["std"][0].as_f64().unwrap() - std).abs() < 1e-9);
        }
    }
}
