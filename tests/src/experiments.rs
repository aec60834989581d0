//! The paper's experiments (section V) on the deterministic harness, with the figures of
//! merit the paper reports and the ones it should have:
//!
//! - **A, free-space motion**: a translation, then a turn of the stylus; the paper reports a
//!   maximum master–slave position error of at most 0.1 m. We report max and RMS error for
//!   CLIK (task space) and for direct angle mapping (joint space).
//! - **B, haptic feedback**: the force must be proportional to the position error and point
//!   toward the manipulator. We report the fitted gain against `K_f`, the correlation of force
//!   and error magnitudes, and the worst angle between force and error directions.

use crate::figures::{self, TraceSample};
use crate::harness::{self, ArmBackend, FeedbackSample, ModeName, RunMetrics, RunResult, Scenario};
use anyhow::Context;
use nalgebra::{Point3, Vector3};
use std::path::{Path, PathBuf};
use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
use teleop_kinematics::frames::omni_to_baxter;
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::omni::omni_chain;
use teleop_kinematics::workspace::monte_carlo;
use teleop_record::messages::{CommandRecord, StateRecord, TOPIC_COMMAND, TOPIC_STATE};
use teleop_record::{RecorderBuilder, RecorderConfig};

/// The experiments by name.
pub const EXPERIMENTS: [&str; 3] = ["a", "a-joint", "b"];

/// The scenario of a named experiment.
pub fn scenario(name: &str) -> anyhow::Result<Scenario> {
    Ok(match name {
        "a" => Scenario {
            name: "experiment A, free space, CLIK".into(),
            ..Scenario::default()
        },
        "a-joint" => Scenario {
            name: "experiment A, free space, direct angle mapping".into(),
            mode: ModeName::JointSpace,
            ..Scenario::default()
        },
        "b" => Scenario {
            name: "experiment B, haptic feedback (pushing into the table)".into(),
            script: "push-down".into(),
            arm: ArmBackend::Physics,
            ..Scenario::default()
        },
        other => anyhow::bail!(
            "unknown experiment `{other}`; known: {}",
            EXPERIMENTS.join(", ")
        ),
    })
}

/// How well the rendered force follows eq. 10.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct FeedbackReport {
    /// Ticks analysed (fully ramped in, error ≥ the threshold, force below the clamp).
    pub samples: usize,
    /// Ticks excluded because the force was at the device's clamp.
    pub clamped: usize,
    /// Least-squares gain of |force| on |error| through the origin, N/m.
    pub fitted_gain_n_per_m: f64,
    /// The configured `K_f`, N/m.
    pub k_f_n_per_m: f64,
    /// Pearson correlation of |force| and |error|.
    pub correlation: f64,
    /// Largest angle between the force and the error (actual − desired), degrees.
    pub worst_angle_deg: f64,
    /// 99th percentile of that angle, degrees.
    pub p99_angle_deg: f64,
    /// Errors smaller than this were not analysed (their direction is noise), m.
    pub min_error_m: f64,
}

/// Analyses feedback samples against eq. 10.
pub fn feedback_report(
    samples: &[FeedbackSample],
    k_f_n_per_m: f64,
    max_force_n: f64,
    min_error_m: f64,
) -> FeedbackReport {
    let mut clamped = 0;
    let mut pairs = Vec::new();
    let mut angles = Vec::new();
    for s in samples {
        let e = Vector3::from(s.error_m);
        let f = Vector3::from(s.force_slave_n);
        if s.gain < 0.999 || e.norm() < min_error_m {
            continue;
        }
        if f.norm() >= 0.999 * max_force_n {
            clamped += 1;
            continue;
        }
        pairs.push((e.norm(), f.norm()));
        let cos = if f.norm() > 0.0 {
            (e.dot(&f) / (e.norm() * f.norm())).clamp(-1.0, 1.0)
        } else {
            -1.0
        };
        angles.push(cos.acos().to_degrees());
    }
    let n = pairs.len();
    if n == 0 {
        return FeedbackReport {
            clamped,
            k_f_n_per_m,
            min_error_m,
            ..FeedbackReport::default()
        };
    }
    let sxy: f64 = pairs.iter().map(|(e, f)| e * f).sum();
    let sxx: f64 = pairs.iter().map(|(e, _)| e * e).sum();
    let (mx, my) = (
        pairs.iter().map(|p| p.0).sum::<f64>() / n as f64,
        pairs.iter().map(|p| p.1).sum::<f64>() / n as f64,
    );
    let cov: f64 = pairs.iter().map(|(e, f)| (e - mx) * (f - my)).sum();
    let vx: f64 = pairs.iter().map(|(e, _)| (e - mx).powi(2)).sum();
    let vy: f64 = pairs.iter().map(|(_, f)| (f - my).powi(2)).sum();
    angles.sort_by(f64::total_cmp);
    FeedbackReport {
        samples: n,
        clamped,
        fitted_gain_n_per_m: sxy / sxx,
        k_f_n_per_m,
        correlation: if vx > 0.0 && vy > 0.0 {
            cov / (vx * vy).sqrt()
        } else {
            f64::NAN
        },
        worst_angle_deg: angles[n - 1],
        p99_angle_deg: angles[((n - 1) as f64 * 0.99).round() as usize],
        min_error_m,
    }
}

/// What an experiment reports.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExperimentReport {
    /// The experiment's name.
    pub name: String,
    /// Where it ran.
    pub runner: &'static str,
    /// Tracking metrics.
    pub metrics: RunMetrics,
    /// Feedback analysis.
    pub feedback: FeedbackReport,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// Runs a named experiment on the harness and writes its recording, metrics and figures into
/// `out` (created if needed).
pub fn run_on_harness(name: &str, out: &Path) -> anyhow::Result<ExperimentReport> {
    let scenario = scenario(name)?;
    run_scenario(name, &scenario, out)
}

/// Runs `scenario` and writes its files into `out`.
pub fn run_scenario(
    name: &str,
    scenario: &Scenario,
    out: &Path,
) -> anyhow::Result<ExperimentReport> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let result = harness::run(scenario)?;
    let master = scenario.master_config();
    let feedback = feedback_report(
        &result.feedback,
        master.force.k_f_n_per_m,
        master.force.max_force_n,
        1e-3,
    );
    let mut files = write_recording(&result, &out.join("session.mcap"))?;
    files.extend(figures::trace_figures(out, &result.trace)?);
    if !result.rtt_us.is_empty() {
        let rtt = out.join("rtt-histogram.svg");
        figures::rtt_histogram(&rtt, &result.rtt_us)?;
        files.push(rtt);
    }
    let clouds = out.join("fig6-workspaces.svg");
    write_workspace_figure(&clouds, &master.mapping, 4000)?;
    files.push(clouds);
    let report = ExperimentReport {
        name: scenario.name.clone(),
        runner: "deterministic harness",
        metrics: result.metrics,
        feedback,
        files,
    };
    let metrics_path = out.join(format!("experiment-{name}.json"));
    std::fs::write(&metrics_path, serde_json::to_vec_pretty(&report)?)?;
    let mut report = report;
    report.files.push(metrics_path);
    Ok(report)
}

fn write_recording(result: &RunResult, path: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let mut b = RecorderBuilder::new(RecorderConfig {
        queue_capacity: result.states.len().max(result.commands.len()).max(1),
        ..RecorderConfig::default()
    })
    .metadata("recorder", "teleop-lab experiment (deterministic harness)");
    let states = b.channel::<StateRecord>(TOPIC_STATE)?;
    let commands = b.channel::<CommandRecord>(TOPIC_COMMAND)?;
    let rec = b.start(path)?;
    for (t, s) in &result.states {
        states.record(*t, StateRecord::from(s));
    }
    for (t, c) in &result.commands {
        commands.record(*t, CommandRecord::from(c));
    }
    rec.finish()?;
    Ok(vec![path.to_owned()])
}

/// Fig. 6: Monte Carlo workspaces of the Omni (mapped by `mapping`) and of Baxter's left arm.
pub fn write_workspace_figure(
    path: &Path,
    mapping: &WorkspaceMapping,
    samples: usize,
) -> anyhow::Result<()> {
    let align = omni_to_baxter();
    let master: Vec<[f64; 3]> = monte_carlo(&omni_chain(), samples, 1)
        .iter()
        .map(|p| {
            let mm = Point3::from(align * p.coords * 1000.0);
            mapping.master_to_slave(&mm).coords.into()
        })
        .collect();
    let slave: Vec<[f64; 3]> =
        monte_carlo(&baxter_arm(Side::Left, BaxterLengths::Urdf), samples, 2)
            .iter()
            .map(|p| p.coords.into())
            .collect();
    figures::workspace_clouds(path, &master, &slave)?;
    Ok(())
}

/// A short text table of a report.
pub fn describe(r: &ExperimentReport) -> String {
    let m = &r.metrics;
    let f = &r.feedback;
    format!(
        "{} ({})\n  engaged {:.1} s of {:.1} s\n  position error: max {:.2} mm, RMS {:.2} mm (paper: max ≤ 100 mm)\n  force: max {:.2} N, mean {:.2} N while engaged\n  eq. 10 check: fitted gain {:.1} N/m vs K_f {:.1} N/m, correlation {:.4}, worst angle {:.2}°, p99 {:.2}° ({} ticks, {} at the clamp)\n",
        r.name,
        r.runner,
        m.engaged_s,
        m.duration_s,
        m.max_error_m * 1e3,
        m.rms_error_m * 1e3,
        m.max_force_n,
        m.mean_force_n,
        f.fitted_gain_n_per_m,
        f.k_f_n_per_m,
        f.correlation,
        f.worst_angle_deg,
        f.p99_angle_deg,
        f.samples,
        f.clamped,
    )
}

/// Trace samples of a run (re-exported for callers that only want the figures' input).
pub fn trace(r: &RunResult) -> &[TraceSample] {
    &r.trace
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn experiment_a_meets_the_paper_and_our_target() {
        let dir = tempfile::tempdir().unwrap();
        let r = run_on_harness("a", dir.path()).unwrap();
        eprintln!("{}", describe(&r));
        assert!(r.metrics.engaged_s > 15.0);
        assert!(r.metrics.max_error_m < 0.1, "paper's bound");
        // Ours: CLIK with velocity feedforward on the physics arm.
        assert!(
            r.metrics.max_error_m <= 0.010,
            "max error {:.2} mm above the 10 mm target",
            r.metrics.max_error_m * 1e3
        );
        for f in &r.files {
            assert!(f.exists(), "{} missing", f.display());
        }
    }

    #[test]
    fn experiment_a_with_direct_angles_tracks_too() {
        let dir = tempfile::tempdir().unwrap();
        let r = run_on_harness("a-joint", dir.path()).unwrap();
        eprintln!("{}", describe(&r));
        assert!(
            r.metrics.engaged_s > 10.0,
            "joint-space engaged {} s",
            r.metrics.engaged_s
        );
        assert!(r.metrics.max_error_m < 0.1, "paper's bound");
    }

    #[test]
    fn experiment_b_force_is_proportional_and_points_at_the_arm() {
        let dir = tempfile::tempdir().unwrap();
        let r = run_on_harness("b", dir.path()).unwrap();
        eprintln!("{}", describe(&r));
        let f = &r.feedback;
        assert!(f.samples > 500, "only {} samples", f.samples);
        assert!(f.correlation > 0.95, "correlation {}", f.correlation);
        assert!(
            (f.fitted_gain_n_per_m / f.k_f_n_per_m - 1.0).abs() < 0.2,
            "fitted gain {} vs K_f {}",
            f.fitted_gain_n_per_m,
            f.k_f_n_per_m
        );
        assert!(f.p99_angle_deg < 30.0, "p99 angle {}°", f.p99_angle_deg);
    }

    #[test]
    fn feedback_report_of_an_exact_eq10_is_exact() {
        let s: Vec<FeedbackSample> = (1..100)
            .map(|i| {
                let e = [0.001 * i as f64, -0.0005 * i as f64, 0.0];
                FeedbackSample {
                    t_s: i as f64,
                    error_m: e,
                    force_slave_n: e.map(|v| 50.0 * v),
                    gain: 1.0,
                }
            })
            .collect();
        let r = feedback_report(&s, 50.0, 3.3, 1e-3);
        assert!((r.fitted_gain_n_per_m - 50.0).abs() < 1e-9);
        assert!((r.correlation - 1.0).abs() < 1e-9);
        assert!(r.worst_angle_deg < 1e-3);
        assert!(r.clamped > 0, "large errors hit the 3.3 N clamp");
    }
}
