//! `meta/stats.json`: per feature and per element, over every frame, the statistics LeRobot
//! normalises with (`min`, `max`, `mean`, `std`, `count` and the quantiles `q01` … `q99`).
//!
//! Why computed here rather than left to LeRobot: a dataset without them cannot be trained
//! on as it is, and LeRobot computes them once, at recording time, exactly so (per element,
//! reducing over the frames only, so a `[20, 3]` window has `[20, 3]` statistics).

use super::build::{Column, Values};
use serde_json::{json, Map, Value};

/// The quantiles LeRobot records, with their keys.
const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

/// Statistics of one column over frames `frames` (all of the dataset's, or one episode's),
/// each a JSON array of the column's shape.
pub(crate) fn column_stats(col: &Column, frames: std::ops::Range<usize>) -> Value {
    let width = col.width();
    let value = |f: usize, e: usize| -> f64 {
        match &col.values {
            Values::F32(d) => f64::from(d[f * width + e]),
            Values::I64(d) => d[f * width + e] as f64,
        }
    };
    let mut stats: Vec<(&str, Vec<f64>)> = ["min", "max", "mean", "std"]
        .iter()
        .map(|k| (*k, Vec::with_capacity(width)))
        .chain(
            QUANTILES
                .iter()
                .map(|(k, _)| (*k, Vec::with_capacity(width))),
        )
        .collect();
    let mut element = Vec::with_capacity(frames.len());
    for e in 0..width {
        element.clear();
        element.extend(frames.clone().map(|f| value(f, e)));
        let n = element.len().max(1) as f64;
        let mean = element.iter().sum::<f64>() / n;
        let var = element.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        element.sort_by(f64::total_cmp);
        let (min, max) = (
            element.first().copied().unwrap_or(0.0),
            element.last().copied().unwrap_or(0.0),
        );
        stats[0].1.push(min);
        stats[1].1.push(max);
        stats[2].1.push(mean);
        stats[3].1.push(var.sqrt());
        for (i, (_, q)) in QUANTILES.iter().enumerate() {
            stats[4 + i].1.push(quantile(&element, *q));
        }
    }
    let mut out = Map::new();
    for (k, v) in stats {
        out.insert(k.to_owned(), shaped(&v, &col.shape));
    }
    out.insert("count".to_owned(), json!([frames.len()]));
    Value::Object(out)
}

/// The `q`-quantile of sorted values, linearly interpolated (numpy's default).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    match sorted.len() {
        0 => 0.0,
        n => {
            let pos = q * (n - 1) as f64;
            let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
            sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
        }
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

    #[test]
    fn statistics_are_per_element_over_frames_in_the_feature_shape() {
        let col = Column {
            name: "w",
            shape: vec![2, 2],
            names: None,
            values: Values::F32(vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]),
        };
        let s = column_stats(&col, 0..2);
        assert_eq!(s["min"], json!([[0.0, 1.0], [2.0, 3.0]]));
        assert_eq!(s["max"], json!([[4.0, 5.0], [6.0, 7.0]]));
        assert_eq!(s["mean"], json!([[2.0, 3.0], [4.0, 5.0]]));
        assert_eq!(s["std"], json!([[2.0, 2.0], [2.0, 2.0]]));
        assert_eq!(s["q50"], json!([[2.0, 3.0], [4.0, 5.0]]));
        assert_eq!(s["count"], json!([2]));
        let second = column_stats(&col, 1..2);
        assert_eq!(second["mean"], json!([[4.0, 5.0], [6.0, 7.0]]));
        assert_eq!(second["count"], json!([1]));
    }

    #[test]
    fn quantiles_interpolate_as_numpy_does() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&v, 0.5), 2.5);
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert!((quantile(&v, 0.99) - 3.97).abs() < 1e-12);
    }
}
