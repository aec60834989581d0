//! The Z-width of the whole chain (Colgate and Brown 1994): the range of impedances the
//! operator can be shown without the chain turning active.
//!
//! The stylus strikes the simulated table through the arm (the contact task, a quicker strike
//! and a shorter hold) with the barely holding hand of the stability experiment, the rendering
//! plain (no RTT-scheduled damping, no passivity controller: the chain itself, as a Z-width is
//! defined) and a fixed damping `B` at the stylus. For each damping and round trip, the largest
//! coupling stiffness that stays
//!
//! - **passive**: the operator's exact net input to the device (the hand model's motion
//!   against the force written, from the engagement on) never below `−PASSIVE_TOLERANCE_J`;
//! - **without limit cycles**: over the last second of the hold before the release
//!   (`REST_WINDOW_END_S` before it: the hand's lift-off is not an oscillation), so about
//!   4.5 s after the strike, the stylus moves faster than 5 mm/s in at most
//!   `MAX_MOVING_FRACTION` of the ticks (a sustained oscillation moves in most of them; the
//!   arm slipping once on the table moves the stylus for a few tens of milliseconds); and the
//!   slave engaged throughout (a fault that ends the session is a failure);
//!
//! found by bisection on a log scale between `K_LOW` and `K_HIGH`. The boundary need not be
//! monotonic in the damping once the delay is long (a damper acting on a delayed force can
//! itself feed a slow oscillation); the bisection finds one boundary in the bracket, and the
//! JSON keeps the verdicts on both sides of it. The stiffness is reported
//! at the stylus (the coupling `K_f` times the mapping's 4.1 m of arm per metre of stylus),
//! where Colgate's envelope is drawn.

use crate::figures::{panels, Panel, Series};
use crate::harness::stability::{hold_scenario, HoldCriteria, Rendering};
use crate::harness::{self, Contact, LinkScenario, RunResult, Scenario};
use crate::link_model::Impairment;
use anyhow::Context;
use std::path::{Path, PathBuf};

/// Round trips of the experiment, ms.
pub const ZWIDTH_RTTS_MS: [f64; 4] = [0.0, 50.0, 200.0, 500.0];

/// Dampings rendered at the stylus, N·s/m (the device's ceiling is 3).
pub const ZWIDTH_DAMPINGS_N_S_PER_M: [f64; 4] = [0.0, 1.0, 2.0, 3.0];

/// The bisection's bracket of the coupling stiffness `K_f`, N/m (slave side).
pub const K_LOW_N_PER_M: f64 = 2.0;
/// See [`K_LOW_N_PER_M`].
pub const K_HIGH_N_PER_M: f64 = 1000.0;

/// Bisection steps (on a log scale: the bracket narrows to a factor of 500^(1/2^7) ≈ 1.05).
pub const BISECTIONS: usize = 7;

/// How far below zero the operator's net input may go and still count as passive, J: the
/// strike's transient gives out at most 0.15 mJ at the stable points measured; a chain that
/// turns active gives out tens of millijoules within a few seconds (36 mJ at 50 ms, no
/// damping, just above the boundary).
pub const PASSIVE_TOLERANCE_J: f64 = 1e-3;

/// The rest window ends this long before the hold does, s.
pub const REST_WINDOW_END_S: f64 = 0.25;

/// The largest share of the rest window's ticks in which the stylus may move.
pub const MAX_MOVING_FRACTION: f64 = 0.2;

/// Length of one strike, s.
pub const STRIKE_RUN_S: f64 = 10.0;

/// The strike: 60 mm down in 1 s from 2 s on, held 6 s, 1 s up.
pub fn strike() -> Contact {
    Contact {
        depth_m: 0.06,
        start_s: 2.0,
        move_s: 1.0,
        hold_s: 6.0,
    }
}

/// The scenario of one strike.
pub fn strike_scenario(rtt_ms: f64, damping_n_s_per_m: f64, k_f_n_per_m: f64) -> Scenario {
    let base = hold_scenario(0.0, Rendering::Plain);
    Scenario {
        name: format!(
            "strike, {rtt_ms:.0} ms, B = {damping_n_s_per_m} N·s/m, K_f = {k_f_n_per_m:.1} N/m"
        ),
        script: "contact".into(),
        duration_s: STRIKE_RUN_S,
        contact: strike(),
        k_f_n_per_m,
        min_damping_n_s_per_m: damping_n_s_per_m,
        link: LinkScenario::symmetric(Impairment::delay(rtt_ms * 0.5e-3, 0.0)),
        ..base
    }
}

/// What one strike showed.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct StrikeVerdict {
    /// The operator's lowest net input while engaged, J.
    pub min_port_energy_j: f64,
    /// Peak stylus speed over the last second of the hold before the release, m/s.
    pub final_peak_speed_m_s: f64,
    /// Share of that second's ticks in which the stylus moved faster than 5 mm/s.
    pub final_moving_fraction: f64,
    /// Whether the slave left Engaged during the run.
    pub disengaged: bool,
}

impl StrikeVerdict {
    /// Passive and without a limit cycle.
    pub fn stable(&self) -> bool {
        self.min_port_energy_j >= -PASSIVE_TOLERANCE_J
            && self.final_moving_fraction <= MAX_MOVING_FRACTION
            && !self.disengaged
    }
}

/// Judges one strike's run.
pub fn judge(r: &RunResult, contact: &Contact) -> StrikeVerdict {
    let (_, hold_end) = contact.hold_window_s();
    let window = HoldCriteria::default().final_window_s;
    let min_port_energy_j = r
        .stylus
        .iter()
        .filter(|s| s.engaged)
        .map(|s| s.port_energy_j)
        .fold(0.0, f64::min);
    let (t0, t1) = (
        hold_end - REST_WINDOW_END_S - window,
        hold_end - REST_WINDOW_END_S,
    );
    let speeds: Vec<f64> = r
        .stylus
        .iter()
        .filter(|s| s.t_s >= t0 && s.t_s <= t1)
        .map(|s| s.speed_m_s)
        .collect();
    let rest = HoldCriteria::default().rest_speed_m_s;
    let moving = speeds.iter().filter(|&&v| v >= rest).count();
    StrikeVerdict {
        min_port_energy_j,
        final_peak_speed_m_s: speeds.iter().copied().fold(0.0, f64::max),
        final_moving_fraction: moving as f64 / speeds.len().max(1) as f64,
        disengaged: r.metrics.disengagements > 0,
    }
}

/// Runs one strike.
pub fn run_strike(
    rtt_ms: f64,
    damping_n_s_per_m: f64,
    k_f_n_per_m: f64,
) -> anyhow::Result<StrikeVerdict> {
    let sc = strike_scenario(rtt_ms, damping_n_s_per_m, k_f_n_per_m);
    let r = harness::run(&sc).with_context(|| sc.name.clone())?;
    Ok(judge(&r, &sc.contact))
}

/// One point of an envelope.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ZwidthPoint {
    /// Round trip, ms.
    pub rtt_ms: f64,
    /// Damping rendered at the stylus, N·s/m.
    pub damping_n_s_per_m: f64,
    /// The largest stable coupling stiffness found, N/m (slave side, `K_f`); 0 when even
    /// [`K_LOW_N_PER_M`] is not stable.
    pub k_f_max_n_per_m: f64,
    /// The same at the stylus, N/m.
    pub stylus_k_max_n_per_m: f64,
    /// Whether the bracket's top was stable (the envelope is above it).
    pub above_bracket: bool,
    /// The verdict at the largest stable stiffness.
    pub at_max: Option<StrikeVerdict>,
    /// The verdict at the smallest unstable stiffness found.
    pub above_max: Option<StrikeVerdict>,
}

/// The experiment's results.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ZwidthReport {
    /// Stylus metres → arm metres along the axis that moves the most (stiffness at the
    /// stylus = `K_f` × this).
    pub stylus_per_k_f: f64,
    /// Every point, round trip by round trip.
    pub points: Vec<ZwidthPoint>,
    /// The figure, when drawn.
    pub files: Vec<PathBuf>,
}

/// Bisects one point of the envelope.
pub fn zwidth_point(rtt_ms: f64, damping_n_s_per_m: f64) -> anyhow::Result<ZwidthPoint> {
    let stylus_per_k_f = stylus_per_k_f();
    let point =
        |k: f64, at: Option<StrikeVerdict>, above: Option<StrikeVerdict>, top| ZwidthPoint {
            rtt_ms,
            damping_n_s_per_m,
            k_f_max_n_per_m: k,
            stylus_k_max_n_per_m: k * stylus_per_k_f,
            above_bracket: top,
            at_max: at,
            above_max: above,
        };
    let top = run_strike(rtt_ms, damping_n_s_per_m, K_HIGH_N_PER_M)?;
    if top.stable() {
        return Ok(point(K_HIGH_N_PER_M, Some(top), None, true));
    }
    let bottom = run_strike(rtt_ms, damping_n_s_per_m, K_LOW_N_PER_M)?;
    if !bottom.stable() {
        return Ok(point(0.0, None, Some(bottom), false));
    }
    let (mut lo, mut hi) = (K_LOW_N_PER_M, K_HIGH_N_PER_M);
    let (mut at_lo, mut at_hi) = (bottom, top);
    for _ in 0..BISECTIONS {
        let mid = (lo * hi).sqrt();
        let v = run_strike(rtt_ms, damping_n_s_per_m, mid)?;
        if v.stable() {
            (lo, at_lo) = (mid, v);
        } else {
            (hi, at_hi) = (mid, v);
        }
    }
    Ok(point(lo, Some(at_lo), Some(at_hi), false))
}

/// Stiffness at the stylus per unit of `K_f` with the default mapping.
pub fn stylus_per_k_f() -> f64 {
    let m = strike_scenario(0.0, 0.0, 1.0).master_config();
    teleop_master::control::device_stiffness_per_k_f(&m.mapping, m.motion_scale)
}

/// Runs the whole grid (round trips in parallel, one thread each on up to two cores) and
/// draws the envelopes into `out` when given.
pub fn run_zwidth(out: Option<&Path>) -> anyhow::Result<ZwidthReport> {
    let mut points: Vec<ZwidthPoint> = Vec::new();
    std::thread::scope(|scope| -> anyhow::Result<()> {
        let handles: Vec<_> = ZWIDTH_RTTS_MS
            .iter()
            .map(|&rtt| {
                scope.spawn(move || -> anyhow::Result<Vec<ZwidthPoint>> {
                    ZWIDTH_DAMPINGS_N_S_PER_M
                        .iter()
                        .map(|&b| zwidth_point(rtt, b))
                        .collect()
                })
            })
            .collect();
        for h in handles {
            let rows = h
                .join()
                .map_err(|_| anyhow::anyhow!("a Z-width thread panicked"))??;
            points.extend(rows);
        }
        Ok(())
    })?;
    let mut files = Vec::new();
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let path = dir.join("zwidth.svg");
        let series = ZWIDTH_RTTS_MS
            .iter()
            .map(|&rtt| Series {
                label: format!("{rtt:.0} ms RTT"),
                points: points
                    .iter()
                    .filter(|p| p.rtt_ms == rtt)
                    .map(|p| (p.damping_n_s_per_m, p.stylus_k_max_n_per_m))
                    .collect(),
                markers: true,
            })
            .collect();
        panels(
            &path,
            "Z-width of the chain: the stiffest stable wall against the damping rendered",
            1,
            &[Panel {
                caption: "largest passive stiffness without limit cycles".into(),
                x_desc: "damping at the stylus (N·s/m)".into(),
                y_desc: "stiffness at the stylus (N/m)".into(),
                series,
            }],
        )?;
        files.push(path);
    }
    Ok(ZwidthReport {
        stylus_per_k_f: stylus_per_k_f(),
        points,
        files,
    })
}

/// A Markdown table: dampings down, round trips across, the stiffness at the stylus.
pub fn describe_zwidth(r: &ZwidthReport) -> String {
    let mut out = String::from("| B (N·s/m) |");
    for rtt in ZWIDTH_RTTS_MS {
        out.push_str(&format!(" {rtt:.0} ms |"));
    }
    out.push_str("\n|---|");
    out.push_str(&"---|".repeat(ZWIDTH_RTTS_MS.len()));
    out.push('\n');
    for b in ZWIDTH_DAMPINGS_N_S_PER_M {
        out.push_str(&format!("| {b:.1} |"));
        for rtt in ZWIDTH_RTTS_MS {
            let cell = r
                .points
                .iter()
                .find(|p| p.rtt_ms == rtt && p.damping_n_s_per_m == b)
                .map_or_else(
                    || "–".to_string(),
                    |p| {
                        if p.above_bracket {
                            format!("≥ {:.0}", p.stylus_k_max_n_per_m)
                        } else if p.k_f_max_n_per_m == 0.0 {
                            format!("< {:.0}", K_LOW_N_PER_M * r.stylus_per_k_f)
                        } else {
                            format!("{:.0}", p.stylus_k_max_n_per_m)
                        }
                    },
                );
            out.push_str(&format!(" {cell} |"));
        }
        out.push('\n');
    }
    for f in &r.files {
        out.push_str(&format!("  wrote {}\n", f.display()));
    }
    out
}
