//! The paper's figures, drawn from a recorded trace: Fig. 6 (workspace clouds after mapping),
//! Fig. 8 (master and slave trajectories), Fig. 9 (trajectories with force arrows), plus
//! position error and force over time and the RTT histogram.
//!
//! SVG, so that no font or image library is needed to build or run them; every axis names its
//! quantity and unit, and every series is in the legend.

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

/// One sample of a teleoperation trace, in the slave's base frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TraceSample {
    /// Time since the start of the trace, s.
    pub t_s: f64,
    /// Where the master asks the arm's end effector to be (after mapping), m.
    pub desired_m: [f64; 3],
    /// Where the arm's end effector is, m.
    pub slave_m: [f64; 3],
    /// The feedback force of eq. 10 in the slave frame, N (before mapping to the device).
    pub force_n: [f64; 3],
    /// The norm of the force actually written to the device, N.
    pub device_force_n: f64,
}

impl TraceSample {
    /// Distance between desired and actual end-effector positions, m.
    pub fn error_m(&self) -> f64 {
        let d: f64 = (0..3)
            .map(|i| (self.slave_m[i] - self.desired_m[i]).powi(2))
            .sum();
        d.sqrt()
    }
}

/// Where a trace's force norm (`device_force_n`) comes from, as the figures name it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ForceSource {
    /// The force written to the stylus, as recorded (a master's recording, the harness).
    Rendered,
    /// Recomputed from the recorded error by eq. 10's spring, `K_f · e` clamped (a
    /// recording without the master's forces: the slave's or an observer's). Not what the
    /// operator felt (no ramp, fade, damping or passivity), and a copy of the error panel.
    Spring,
}

impl ForceSource {
    fn label(self) -> &'static str {
        match self {
            Self::Rendered => "force on the stylus, as rendered (N)",
            Self::Spring => "spring force K_f·e, recomputed: no rendered force recorded (N)",
        }
    }
}

/// The largest force norm of a trace (`device_force_n`), N: the "longest" of Fig. 9.
pub fn max_force_n(trace: &[TraceSample]) -> f64 {
    trace.iter().map(|s| s.device_force_n).fold(0.0, f64::max)
}

/// A figure could not be drawn.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FigureError {
    /// Nothing to draw.
    #[error("figure {figure}: no data")]
    Empty {
        /// Which figure.
        figure: &'static str,
    },
    /// The drawing backend failed (usually: the file cannot be written).
    #[error("figure {figure}: {message}")]
    Draw {
        /// Which figure.
        figure: &'static str,
        /// The backend's message.
        message: String,
    },
}

fn draw_err<E: std::fmt::Display>(figure: &'static str) -> impl Fn(E) -> FigureError {
    move |e| FigureError::Draw {
        figure,
        message: e.to_string(),
    }
}

const AXES: [&str; 3] = ["x", "y", "z"];
const PLANES: [(usize, usize); 3] = [(0, 1), (0, 2), (1, 2)];
const MASTER_COLOR: RGBColor = RGBColor(31, 119, 180);
const SLAVE_COLOR: RGBColor = RGBColor(44, 160, 44);
const FORCE_COLOR: RGBColor = RGBColor(214, 39, 40);

fn bounds(points: impl Iterator<Item = (f64, f64)>) -> Option<((f64, f64), (f64, f64))> {
    let mut b: Option<((f64, f64), (f64, f64))> = None;
    for (x, y) in points {
        let ((x0, x1), (y0, y1)) = b.unwrap_or(((x, x), (y, y)));
        b = Some(((x0.min(x), x1.max(x)), (y0.min(y), y1.max(y))));
    }
    b.map(|((x0, x1), (y0, y1))| {
        // Equal padding; never a zero-width range.
        let pad = 0.08 * (x1 - x0).max(y1 - y0).max(1e-3);
        ((x0 - pad, x1 + pad), (y0 - pad, y1 + pad))
    })
}

/// Draws 2-D projections (x–y, x–z, y–z) of several point sets side by side.
fn projections<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    figure: &'static str,
    sets: &[(&str, RGBColor, &[[f64; 3]], bool)],
) -> Result<(), FigureError>
where
    DB::ErrorType: 'static,
{
    let panels = root.split_evenly((1, 3));
    for (panel, &(a, b)) in panels.iter().zip(PLANES.iter()) {
        let all = sets
            .iter()
            .flat_map(|(_, _, pts, _)| pts.iter().map(move |p| (p[a], p[b])));
        let ((x0, x1), (y0, y1)) = bounds(all).ok_or(FigureError::Empty { figure })?;
        let mut chart = ChartBuilder::on(panel)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .caption(
                format!("{}–{} projection", AXES[a], AXES[b]),
                ("sans-serif", 18),
            )
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(draw_err(figure))?;
        chart
            .configure_mesh()
            .x_desc(format!("{} (m)", AXES[a]))
            .y_desc(format!("{} (m)", AXES[b]))
            .draw()
            .map_err(draw_err(figure))?;
        for &(label, color, pts, as_line) in sets {
            let series = pts.iter().map(|p| (p[a], p[b]));
            let anno = if as_line {
                chart
                    .draw_series(LineSeries::new(series, color.stroke_width(2)))
                    .map_err(draw_err(figure))?
            } else {
                chart
                    .draw_series(series.map(|(x, y)| Circle::new((x, y), 1, color.filled())))
                    .map_err(draw_err(figure))?
            };
            anno.label(label).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(3))
            });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.7))
            .border_style(BLACK)
            .draw()
            .map_err(draw_err(figure))?;
    }
    Ok(())
}

fn svg_root(path: &Path, size: (u32, u32)) -> DrawingArea<SVGBackend<'_>, Shift> {
    let root = SVGBackend::new(path, size).into_drawing_area();
    let _ = root.fill(&WHITE);
    root
}

fn titled<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    figure: &'static str,
) -> Result<DrawingArea<DB, Shift>, FigureError>
where
    DB::ErrorType: 'static,
{
    const FONT_PX: f64 = 22.0;
    // An SVG's text is laid out by whoever views it, so the width is estimated: a
    // sans-serif's characters average about 0.55 of its size.
    let (w, _) = root.dim_in_pixel();
    let max_chars = ((f64::from(w) - 24.0) / (0.55 * FONT_PX)).max(12.0) as usize;
    let lines = wrap(title, max_chars);
    if lines.len() <= 1 {
        return root
            .titled(title, ("sans-serif", FONT_PX))
            .map_err(draw_err(figure));
    }
    let style = ("sans-serif", FONT_PX)
        .into_text_style(root)
        .pos(Pos::new(HPos::Center, VPos::Top));
    let line_px = (1.3 * FONT_PX) as i32;
    for (i, line) in lines.iter().enumerate() {
        root.draw(&Text::new(
            line.clone(),
            ((w / 2) as i32, 6 + i as i32 * line_px),
            style.clone(),
        ))
        .map_err(draw_err(figure))?;
    }
    Ok(root.margin(6 + lines.len() as i32 * line_px + 4, 0, 0, 0))
}

/// `text` broken at spaces into lines of at most `max_chars` characters (a longer word
/// stays whole on its own line).
fn wrap(text: &str, max_chars: usize) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for word in text.split_whitespace() {
        match lines.last_mut() {
            Some(l) if l.chars().count() + 1 + word.chars().count() <= max_chars => {
                l.push(' ');
                l.push_str(word);
            }
            _ => lines.push(word.to_owned()),
        }
    }
    lines
}

/// Fig. 6: the master's workspace after mapping and the slave's workspace.
pub fn workspace_clouds(
    path: &Path,
    master_mapped_m: &[[f64; 3]],
    slave_m: &[[f64; 3]],
) -> Result<(), FigureError> {
    const FIG: &str = "workspace clouds";
    let root = svg_root(path, (1500, 520));
    let area = titled(
        &root,
        "Fig. 6 — workspaces in the Baxter base frame: slave (red) and mapped master (blue)",
        FIG,
    )?;
    projections(
        &area,
        FIG,
        &[
            ("slave workspace", FORCE_COLOR, slave_m, false),
            (
                "master workspace, mapped",
                MASTER_COLOR,
                master_mapped_m,
                false,
            ),
        ],
    )?;
    root.present().map_err(draw_err(FIG))
}

fn split_trace(trace: &[TraceSample]) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    (
        trace.iter().map(|s| s.desired_m).collect(),
        trace.iter().map(|s| s.slave_m).collect(),
    )
}

/// Fig. 8: the master's (mapped) and the slave's end-effector trajectories.
pub fn trajectories(path: &Path, trace: &[TraceSample]) -> Result<(), FigureError> {
    const FIG: &str = "trajectories";
    let (desired, slave) = split_trace(trace);
    let root = svg_root(path, (1500, 520));
    let area = titled(
        &root,
        "Fig. 8 — master (mapped) and slave end-effector trajectories",
        FIG,
    )?;
    projections(
        &area,
        FIG,
        &[
            ("master (desired)", MASTER_COLOR, &desired, true),
            ("slave (actual)", SLAVE_COLOR, &slave, true),
        ],
    )?;
    root.present().map_err(draw_err(FIG))
}

/// Fig. 9: trajectories with the feedback force drawn as arrows from the desired position,
/// `arrows` of them evenly spaced in time, scaled so the largest is a tenth of the plot. An
/// arrow points along eq. 10's force in the slave frame (`force_n`) and is as long as the
/// trace's force norm (`device_force_n`: as rendered, when the recording has it), so that
/// its "longest" is the largest force of the trace, the summaries' maximum.
pub fn force_arrows(path: &Path, trace: &[TraceSample], arrows: usize) -> Result<(), FigureError> {
    const FIG: &str = "force arrows";
    let (desired, slave) = split_trace(trace);
    let root = svg_root(path, (1500, 520));
    let area = titled(
        &root,
        "Fig. 9 — feedback force (arrows: the force rendered, along eq. 10's) on the master (dashed) and slave (solid) paths",
        FIG,
    )?;
    let panels = area.split_evenly((1, 3));
    let max_force = max_force_n(trace);
    let step = (trace.len() / arrows.max(1)).max(1);
    for (panel, &(a, b)) in panels.iter().zip(PLANES.iter()) {
        let all = desired.iter().chain(slave.iter()).map(|p| (p[a], p[b]));
        let ((x0, x1), (y0, y1)) = bounds(all).ok_or(FigureError::Empty { figure: FIG })?;
        let scale = if max_force > 0.0 {
            0.1 * (x1 - x0).max(y1 - y0) / max_force
        } else {
            0.0
        };
        let mut chart = ChartBuilder::on(panel)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .caption(
                format!("{}–{} projection", AXES[a], AXES[b]),
                ("sans-serif", 18),
            )
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(draw_err(FIG))?;
        chart
            .configure_mesh()
            .x_desc(format!("{} (m)", AXES[a]))
            .y_desc(format!("{} (m)", AXES[b]))
            .draw()
            .map_err(draw_err(FIG))?;
        // Dashed master path: every other short segment.
        chart
            .draw_series(
                desired
                    .windows(2)
                    .enumerate()
                    .filter(|(i, _)| (i / 8) % 2 == 0)
                    .map(|(_, w)| {
                        PathElement::new(
                            vec![(w[0][a], w[0][b]), (w[1][a], w[1][b])],
                            MASTER_COLOR.stroke_width(2),
                        )
                    }),
            )
            .map_err(draw_err(FIG))?
            .label("master (desired)")
            .legend(|(x, y)| {
                // Dashed, as drawn: two dashes.
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (7, 0)], MASTER_COLOR.stroke_width(2))
                    + PathElement::new(vec![(11, 0), (18, 0)], MASTER_COLOR.stroke_width(2))
            });
        chart
            .draw_series(LineSeries::new(
                slave.iter().map(|p| (p[a], p[b])),
                SLAVE_COLOR.stroke_width(2),
            ))
            .map_err(draw_err(FIG))?
            .label("slave (actual)")
            .legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], SLAVE_COLOR.stroke_width(2))
            });
        let arrows_iter = trace.iter().step_by(step).flat_map(|s| {
            let from = (s.desired_m[a], s.desired_m[b]);
            // eq. 10's direction, the trace's norm.
            let spring = s.force_n.iter().map(|f| f * f).sum::<f64>().sqrt();
            let k = if spring > 0.0 {
                scale * s.device_force_n / spring
            } else {
                0.0
            };
            let to = (from.0 + k * s.force_n[a], from.1 + k * s.force_n[b]);
            arrow(from, to, (x1 - x0).max(y1 - y0) * 0.012)
        });
        chart
            .draw_series(arrows_iter)
            .map_err(draw_err(FIG))?
            .label(format!("force (longest = {max_force:.2} N)"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], FORCE_COLOR));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.7))
            .border_style(BLACK)
            .draw()
            .map_err(draw_err(FIG))?;
    }
    root.present().map_err(draw_err(FIG))
}

/// An arrow as three segments: the shaft and two barbs of length `head`.
fn arrow(from: (f64, f64), to: (f64, f64), head: f64) -> Vec<PathElement<(f64, f64)>> {
    let style = FORCE_COLOR.mix(0.8).stroke_width(1);
    let (dx, dy) = (to.0 - from.0, to.1 - from.1);
    let len = (dx * dx + dy * dy).sqrt();
    let mut out = vec![PathElement::new(vec![from, to], style)];
    if len > 0.0 {
        let (ux, uy) = (dx / len, dy / len);
        let h = head.min(0.5 * len);
        for sign in [-1.0, 1.0] {
            let (c, s) = (0.866, 0.5 * sign);
            let bx = -(ux * c - uy * s) * h;
            let by = -(ux * s + uy * c) * h;
            out.push(PathElement::new(vec![to, (to.0 + bx, to.1 + by)], style));
        }
    }
    out
}

/// Position error (mm) and the trace's force norm (N, named after `source`) over time, one
/// above the other.
pub fn error_and_force(
    path: &Path,
    trace: &[TraceSample],
    source: ForceSource,
) -> Result<(), FigureError> {
    const FIG: &str = "error and force";
    let last = trace.last().ok_or(FigureError::Empty { figure: FIG })?;
    let t1 = last.t_s.max(trace[0].t_s + 1e-3);
    let root = svg_root(path, (1100, 700));
    let area = titled(&root, "Tracking error and feedback force over time", FIG)?;
    let (top, bottom) = area.split_vertically(330);
    let error_mm = |s: &TraceSample| s.error_m() * 1e3;
    let force_n = |s: &TraceSample| s.device_force_n;
    type Value<'a> = &'a dyn Fn(&TraceSample) -> f64;
    let series: [(&_, &str, Value<'_>, RGBColor); 2] = [
        (&top, "position error (mm)", &error_mm, SLAVE_COLOR),
        (&bottom, source.label(), &force_n, FORCE_COLOR),
    ];
    for (panel, label, value, color) in series {
        let y1 = trace.iter().map(value).fold(0.0, f64::max).max(1e-6) * 1.1;
        let mut chart = ChartBuilder::on(panel)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(trace[0].t_s..t1, 0.0..y1)
            .map_err(draw_err(FIG))?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc(label)
            .draw()
            .map_err(draw_err(FIG))?;
        chart
            .draw_series(LineSeries::new(
                trace.iter().map(|s| (s.t_s, value(s))),
                color.stroke_width(2),
            ))
            .map_err(draw_err(FIG))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.7))
            .border_style(BLACK)
            .draw()
            .map_err(draw_err(FIG))?;
    }
    root.present().map_err(draw_err(FIG))
}

/// The bins of a histogram of `sorted` (ascending, not empty): `(lo, hi, width, counts)`.
///
/// From the data, because round trips come in two kinds: the harness's, on a simulated
/// clock, take a few distinct values (whole ticks of the loops), which fixed bins over the
/// range lump into one bar or spread into a comb; the real programs' are continuous with a
/// long tail. So: with at most 40 distinct values on a grid of at most 120 steps, one bar per
/// step, as wide as the smallest gap between two values; otherwise the Freedman–Diaconis width (2·IQR/n^⅓) over
/// p0.1 to p99.9 (one outlier does not flatten the plot), between 10 and 80 bins.
pub fn histogram_bins(sorted: &[f64]) -> (f64, f64, f64, Vec<u32>) {
    let n = sorted.len();
    let q = |p: f64| sorted[((n - 1) as f64 * p).round() as usize];
    let mut distinct: Vec<f64> = sorted.to_vec();
    distinct.dedup();
    let gap = distinct
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min);
    // One value (the harness on a link without jitter: every round trip one tick): a bar a
    // hundredth of it wide, on an axis a fifth of it wide, so that it reads as one value.
    let width = if gap.is_finite() {
        gap
    } else {
        (0.01 * distinct[0].abs()).max(1.0)
    };
    let span_bins = ((distinct[distinct.len() - 1] - distinct[0]) / width).round() as usize + 1;
    // A few values on a grid (not two close values far from a third: that is a comb).
    if distinct.len() <= 40 && span_bins <= 120 {
        let lo = distinct[0] - 0.5 * width;
        let bins = span_bins;
        let mut counts = vec![0u32; bins];
        for &v in sorted {
            let i = (((v - lo) / width) as usize).min(bins - 1);
            counts[i] += 1;
        }
        return (lo, lo + bins as f64 * width, width, counts);
    }
    // The body of the distribution: a long tail (a few late round trips) would squeeze it
    // into a few bars; the samples beyond p99 are counted in the legend.
    let lo = q(0.001);
    let hi = q(0.99).max(lo + 1.0);
    let iqr = (q(0.75) - q(0.25)).max((hi - lo) / 80.0);
    let fd = 2.0 * iqr / (n as f64).cbrt();
    let bins = (((hi - lo) / fd).ceil() as usize).clamp(10, 80);
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0u32; bins];
    for &v in sorted.iter().filter(|v| (lo..=hi).contains(*v)) {
        let i = (((v - lo) / width) as usize).min(bins - 1);
        counts[i] += 1;
    }
    (lo, hi, width, counts)
}

/// Histogram of round-trip times, µs, with p50 and p99 in the title (bins:
/// [`histogram_bins`]).
pub fn rtt_histogram(path: &Path, rtt_us: &[f64]) -> Result<(), FigureError> {
    const FIG: &str = "rtt histogram";
    if rtt_us.is_empty() {
        return Err(FigureError::Empty { figure: FIG });
    }
    let mut sorted = rtt_us.to_vec();
    sorted.sort_by(f64::total_cmp);
    let q = |p: f64| sorted[((sorted.len() - 1) as f64 * p).round() as usize];
    let (lo, hi, width, counts) = histogram_bins(&sorted);
    let top = *counts.iter().max().unwrap_or(&1) as f64 * 1.1;
    let root = svg_root(path, (1000, 600));
    let one_value = sorted[0] == sorted[sorted.len() - 1];
    let axis = if one_value {
        (sorted[0] - 10.0 * width, sorted[0] + 10.0 * width)
    } else {
        (lo - width, hi + width)
    };
    let title = format!(
        "Round-trip time{}: p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs ({} samples)",
        if one_value { ", one value" } else { "" },
        q(0.5),
        q(0.99),
        sorted[sorted.len() - 1],
        sorted.len()
    );
    let area = titled(&root, &title, FIG)?;
    let mut chart = ChartBuilder::on(&area)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(axis.0..axis.1, 0.0..top)
        .map_err(draw_err(FIG))?;
    chart
        .configure_mesh()
        .x_desc("round-trip time (µs)")
        .y_desc("samples")
        .draw()
        .map_err(draw_err(FIG))?;
    chart
        .draw_series(counts.iter().enumerate().map(|(i, &c)| {
            // A sliver between bars, so that neighbours stay apart.
            let x0 = lo + (i as f64 + 0.05) * width;
            Rectangle::new(
                [(x0, 0.0), (x0 + 0.9 * width, c as f64)],
                MASTER_COLOR.filled(),
            )
        }))
        .map_err(draw_err(FIG))?
        .label(format!(
            "RTT samples ({} beyond the axis)",
            sorted.len() - counts.iter().map(|&c| c as usize).sum::<usize>()
        ))
        .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 15, y + 5)], MASTER_COLOR.filled()));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(draw_err(FIG))?;
    root.present().map_err(draw_err(FIG))
}

/// One line of a [`panels`] figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points, in the panel's units.
    pub points: Vec<(f64, f64)>,
    /// Draw markers at the points (for a few points, e.g. one per delay).
    pub markers: bool,
}

/// One panel of a [`panels`] figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Caption.
    pub caption: String,
    /// X axis quantity and unit.
    pub x_desc: String,
    /// Y axis quantity and unit.
    pub y_desc: String,
    /// The lines.
    pub series: Vec<Series>,
}

const SERIES_COLORS: [RGBColor; 4] = [
    FORCE_COLOR,
    MASTER_COLOR,
    SLAVE_COLOR,
    RGBColor(148, 103, 189),
];

/// Bounds with each axis padded by its own span (the panels' axes have different units).
fn axis_bounds(points: impl Iterator<Item = (f64, f64)>) -> Option<((f64, f64), (f64, f64))> {
    let mut b: Option<((f64, f64), (f64, f64))> = None;
    for (x, y) in points.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        let ((x0, x1), (y0, y1)) = b.unwrap_or(((x, x), (y, y)));
        b = Some(((x0.min(x), x1.max(x)), (y0.min(y), y1.max(y))));
    }
    b.map(|((x0, x1), (y0, y1))| {
        let px = 0.05 * (x1 - x0).max(1e-3);
        let py = 0.08 * (y1 - y0).max(1e-3);
        ((x0 - px, x1 + px), (y0 - py, y1 + py))
    })
}

/// Panels side by side (`columns` per row), each with its own axes and legend: the
/// stability experiment's stylus speed over time per delay, and drag against delay.
pub fn panels(
    path: &Path,
    title: &str,
    columns: usize,
    panels: &[Panel],
) -> Result<(), FigureError> {
    const FIG: &str = "panels";
    if panels.is_empty()
        || panels
            .iter()
            .all(|p| p.series.iter().all(|s| s.points.is_empty()))
    {
        return Err(FigureError::Empty { figure: FIG });
    }
    let columns = columns.clamp(1, panels.len());
    let rows = panels.len().div_ceil(columns);
    let root = svg_root(path, (560 * columns as u32, 420 * rows as u32 + 40));
    let area = titled(&root, title, FIG)?;
    let cells = area.split_evenly((rows, columns));
    for (cell, panel) in cells.iter().zip(panels) {
        let all = panel.series.iter().flat_map(|s| s.points.iter().copied());
        let Some(((x0, x1), (y0, y1))) = axis_bounds(all) else {
            continue;
        };
        let mut chart = ChartBuilder::on(cell)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .caption(&panel.caption, ("sans-serif", 18))
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(draw_err(FIG))?;
        chart
            .configure_mesh()
            .x_desc(&panel.x_desc)
            .y_desc(&panel.y_desc)
            .draw()
            .map_err(draw_err(FIG))?;
        for (k, series) in panel.series.iter().enumerate() {
            let color = SERIES_COLORS[k % SERIES_COLORS.len()];
            chart
                .draw_series(LineSeries::new(
                    series.points.iter().copied(),
                    color.stroke_width(2),
                ))
                .map_err(draw_err(FIG))?
                .label(series.label.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(3))
                });
            if series.markers {
                chart
                    .draw_series(
                        series
                            .points
                            .iter()
                            .map(|&p| Circle::new(p, 4, color.filled())),
                    )
                    .map_err(draw_err(FIG))?;
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.7))
            .border_style(BLACK)
            .draw()
            .map_err(draw_err(FIG))?;
    }
    root.present().map_err(draw_err(FIG))
}

/// Writes Fig. 8, Fig. 9 and the error/force plot of `trace` (its forces as rendered: the
/// harness's, a master's recording) into `dir`; returns the paths.
pub fn trace_figures(dir: &Path, trace: &[TraceSample]) -> Result<Vec<PathBuf>, FigureError> {
    trace_figures_of(dir, trace, ForceSource::Rendered)
}

/// [`trace_figures`], with the trace's forces from `source`.
pub fn trace_figures_of(
    dir: &Path,
    trace: &[TraceSample],
    source: ForceSource,
) -> Result<Vec<PathBuf>, FigureError> {
    let fig8 = dir.join("fig8-trajectories.svg");
    let fig9 = dir.join("fig9-force-arrows.svg");
    let err = dir.join("error-and-force.svg");
    trajectories(&fig8, trace)?;
    force_arrows(&fig9, trace, 25)?;
    error_and_force(&err, trace, source)?;
    Ok(vec![fig8, fig9, err])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn circle_trace() -> Vec<TraceSample> {
        (0..500)
            .map(|i| {
                let t = i as f64 * 0.01;
                let d = [0.7 + 0.1 * t.cos(), 0.2 + 0.1 * t.sin(), 0.1];
                let s = [
                    0.7 + 0.1 * (t - 0.1).cos(),
                    0.2 + 0.1 * (t - 0.1).sin(),
                    0.1,
                ];
                let f = [50.0 * (s[0] - d[0]), 50.0 * (s[1] - d[1]), 0.0];
                TraceSample {
                    t_s: t,
                    desired_m: d,
                    slave_m: s,
                    force_n: f,
                    device_force_n: (f[0] * f[0] + f[1] * f[1]).sqrt(),
                }
            })
            .collect()
    }

    #[test]
    fn a_title_too_wide_for_its_figure_is_wrapped_not_cut() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("z.svg");
        let title = "Z-width of the chain: the stiffest stable wall against the damping rendered";
        let panel = Panel {
            caption: "c".into(),
            x_desc: "x (s)".into(),
            y_desc: "y (m)".into(),
            series: vec![Series {
                label: "l".into(),
                points: vec![(0.0, 0.0), (1.0, 1.0)],
                markers: false,
            }],
        };
        panels(&path, title, 1, &[panel]).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        // 560 px hold about 44 characters at 22 px: two lines, each whole.
        assert!(
            svg.contains("\nZ-width of the chain: the stiffest stable\n"),
            "{svg}"
        );
        assert!(
            svg.contains("\nwall against the damping rendered\n"),
            "{svg}"
        );
        assert_eq!(wrap("a bb ccc", 4), ["a bb", "ccc"]);
    }

    #[test]
    fn the_histogram_bins_come_from_the_data() {
        // The harness's kind: three values on a 1000 µs grid, one bar each.
        let mut ticks: Vec<f64> = (0..900)
            .map(|i| [2000.0, 3000.0, 3000.0, 5000.0][i % 4])
            .collect();
        ticks.sort_by(f64::total_cmp);
        let (lo, hi, width, counts) = histogram_bins(&ticks);
        assert_eq!(width, 1000.0);
        assert_eq!((lo, hi), (1500.0, 5500.0));
        assert_eq!(counts, [225, 450, 0, 225]);
        // The real programs' kind: continuous, with a tail; many bars, most of the samples
        // in the body.
        let mut rtt: Vec<f64> = (0..5000)
            .map(|i| {
                300.0 + (i * 7919 % 1000) as f64 * 0.1 + if i % 100 == 0 { 2000.0 } else { 0.0 }
            })
            .collect();
        rtt.sort_by(f64::total_cmp);
        let (_, _, _, counts) = histogram_bins(&rtt);
        let filled = counts.iter().filter(|&&c| c > 0).count();
        assert!(filled >= 10, "{counts:?}");
        // One value: one bar, a hundredth of it wide.
        let (lo, hi, width, counts) = histogram_bins(&[1000.0; 10]);
        assert_eq!((lo, hi, width, counts), (995.0, 1005.0, 10.0, vec![10]));
    }

    #[test]
    fn fig9_draws_the_master_dashed_in_its_legend_and_the_rendered_force_longest() {
        let dir = tempfile::tempdir().unwrap();
        let mut trace = circle_trace();
        // The rendered force is not the spring's (ramp, damping): the legend names it.
        for s in &mut trace {
            s.device_force_n *= 1.25;
        }
        let path = dir.path().join("f9.svg");
        force_arrows(&path, &trace, 25).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        let longest = format!("force (longest = {:.2} N)", max_force_n(&trace));
        assert!(svg.contains(&longest), "{longest}");
        // The master's legend entry: two level 7-px dashes in its colour, 4 px apart, in each
        // of the three panels (the path's own dashes are data segments, never level 7 px).
        let dash = |l: &str| -> Option<(i32, i32, i32)> {
            let pts = l.split("points=\"").nth(1)?.split('"').next()?;
            let p: Vec<i32> = pts
                .split([' ', ','])
                .filter(|t| !t.is_empty())
                .map(|t| t.parse().ok())
                .collect::<Option<_>>()?;
            (p.len() == 4 && p[1] == p[3] && p[2] - p[0] == 7).then_some((p[0], p[2], p[1]))
        };
        let dashes: Vec<_> = svg
            .lines()
            .filter(|l| l.contains("<polyline") && l.contains("stroke=\"#1F77B4\""))
            .filter_map(dash)
            .collect();
        assert_eq!(dashes.len(), 6, "{dashes:?}");
        assert_eq!(dashes[1].0 - dashes[0].1, 4, "{dashes:?}");
    }

    #[test]
    fn figures_are_written_with_labels() {
        let dir = tempfile::tempdir().unwrap();
        let paths = trace_figures(dir.path(), &circle_trace()).unwrap();
        for p in &paths {
            let svg = std::fs::read_to_string(p).unwrap();
            assert!(
                svg.contains("(m)") || svg.contains("(mm)"),
                "{}",
                p.display()
            );
            assert!(svg.len() > 5_000, "{} is nearly empty", p.display());
        }
        let fig9 = std::fs::read_to_string(&paths[1]).unwrap();
        assert!(fig9.contains("force (longest"));
        let rtt: Vec<f64> = (0..1000).map(|i| 300.0 + (i % 50) as f64).collect();
        let h = dir.path().join("rtt.svg");
        rtt_histogram(&h, &rtt).unwrap();
        assert!(std::fs::read_to_string(&h).unwrap().contains("p99"));
        let clouds = dir.path().join("fig6.svg");
        workspace_clouds(&clouds, &[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], &[[0.5; 3]]).unwrap();
    }

    #[test]
    fn panels_are_drawn_with_their_axes_and_refuse_no_data() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.svg");
        let panel = |caption: &str| Panel {
            caption: caption.into(),
            x_desc: "time (s)".into(),
            y_desc: "stylus speed (m/s)".into(),
            series: vec![
                Series {
                    label: "plain".into(),
                    points: (0..100)
                        .map(|i| (i as f64 * 0.01, (i as f64).sin()))
                        .collect(),
                    markers: false,
                },
                Series {
                    label: "ours".into(),
                    points: vec![(0.0, 0.0), (1.0, 0.5)],
                    markers: true,
                },
            ],
        };
        panels(
            &path,
            "speed",
            2,
            &[panel("0 ms"), panel("50 ms"), panel("100 ms")],
        )
        .unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        assert!(svg.contains("stylus speed (m/s)") && svg.contains("100 ms"));
        let empty = Panel {
            series: vec![],
            ..panel("none")
        };
        assert!(panels(&path, "none", 1, &[empty]).is_err());
    }

    #[test]
    fn empty_traces_are_an_error_not_a_blank_figure() {
        let dir = tempfile::tempdir().unwrap();
        let err = trajectories(&dir.path().join("x.svg"), &[]).unwrap_err();
        assert!(err.to_string().contains("no data"));
        assert!(rtt_histogram(&dir.path().join("r.svg"), &[]).is_err());
    }

    #[test]
    fn error_is_the_distance() {
        let s = TraceSample {
            t_s: 0.0,
            desired_m: [0.0, 0.0, 0.0],
            slave_m: [0.003, 0.004, 0.0],
            force_n: [0.0; 3],
            device_force_n: 0.0,
        };
        assert!((s.error_m() - 0.005).abs() < 1e-12);
    }
}
