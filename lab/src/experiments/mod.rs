//! The paper's experiments (section V) on the deterministic harness, with the figures of
//! merit the paper reports and the ones it should have:
//!
//! - **A, free-space motion**: a translation, then a turn of the stylus; the paper reports a
//!   maximum master–slave position error of at most 0.1 m. We report max and RMS error for
//!   CLIK (task space) and for direct angle mapping (joint space).
//! - **B, haptic feedback**: the force must be proportional to the position error and point
//!   toward the manipulator. We report the fitted gain against `K_f`, the correlation of force
//!   and error magnitudes, and the worst angle between force and error directions.
//! - **stability** (ours, not in the paper): after a quick move the operator's hand holds
//!   still, at 0, 50, 100 and 200 ms of round trip; plain eq. 10 against our rendering
//!   (RTT-scheduled damping and the passivity controller): settling time, residual motion,
//!   the observer's energy, and the drag felt in free motion (the price of passivity).
//! - **delay sweep** ([`delay_sweep`]), **deadband** ([`deadband`]) and **Z-width**
//!   ([`zwidth`]): force feedback from a zero round trip to a second, the perceptual
//!   deadband's packet reduction, and the stiffest wall the chain renders stably.

pub mod campaign;
pub mod deadband;
pub mod delay_sweep;
pub mod zwidth;

use crate::figures::{self, TraceSample};
use crate::harness::stability::{
    drag_report, hold_report, hold_scenario, DragReport, HoldCriteria, HoldReport, Rendering,
};
use crate::harness::{
    self, ArmBackend, DesiredName, FeedbackSample, HandScenario, ModeName, RunMetrics, RunResult,
    Scenario,
};
use anyhow::Context;
use nalgebra::{Point3, Vector3};
use std::path::{Path, PathBuf};
use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
use teleop_kinematics::frames::omni_to_baxter;
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::omni::omni_chain;
use teleop_kinematics::workspace::monte_carlo;
use teleop_record::messages::{
    CommandRecord, ForceRecord, StateRecord, TOPIC_COMMAND, TOPIC_FORCE, TOPIC_STATE,
};
use teleop_record::{RecorderBuilder, RecorderConfig};

/// The experiments by name.
pub const EXPERIMENTS: [&str; 8] = [
    "a",
    "a-joint",
    "a-no-feedforward",
    "b",
    "stability",
    "delay-sweep",
    "deadband",
    "zwidth",
];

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
        "a-no-feedforward" => Scenario {
            name: "experiment A, free space, CLIK without the slave's velocity feedforward".into(),
            slave_feedforward: false,
            ..Scenario::default()
        },
        "b" => Scenario {
            name: "experiment B, haptic feedback (the stylus moves down and back)".into(),
            script: "push-down".into(),
            arm: ArmBackend::Physics,
            ..Scenario::default()
        },
        "delay-sweep" => anyhow::bail!(
            "experiment `delay-sweep` is a set of runs: use `run_delay_sweep` (teleop-lab experiment delay-sweep)"
        ),
        "stability" => anyhow::bail!(
            "experiment `stability` is a set of runs: use `run_stability` (teleop-lab experiment stability)"
        ),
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
        queue_capacity: result
            .states
            .len()
            .max(result.commands.len())
            .max(result.stylus.len())
            .max(1),
        ..RecorderConfig::default()
    })
    .metadata("recorder", "teleop-lab experiment (deterministic harness)");
    let states = b.channel::<StateRecord>(TOPIC_STATE)?;
    let commands = b.channel::<CommandRecord>(TOPIC_COMMAND)?;
    let forces = b.channel::<ForceRecord>(TOPIC_FORCE)?;
    let rec = b.start(path)?;
    for (t, s) in &result.states {
        states.record(*t, StateRecord::from(s));
    }
    for (t, c) in &result.commands {
        commands.record(*t, CommandRecord::from(c));
    }
    // The master's force while engaged, with its passivity observer's activity.
    for s in result.stylus.iter().filter(|s| s.engaged) {
        forces.record(
            (s.t_s * 1e9).round() as u64,
            ForceRecord {
                force_n: s.force_vec_n,
                norm_n: s.force_n,
                gain: s.gain,
                damping_n_s_per_m: s.damping_n_s_per_m,
                rtt_s: s.rtt_estimate_s,
                state_age_s: if s.state_age_s.is_finite() {
                    s.state_age_s
                } else {
                    -1.0
                },
                observed_energy_j: s.observed_energy_j,
                injected_damping_n_s_per_m: s.injected_damping_n_s_per_m,
                passivity_active: s.passivity_active,
            },
        );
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
        // CLIK with velocity feedforward on the physics arm: about twice the measured 5.1 mm
        // max and 1.5 mm RMS (the paper's bound is 100 mm). The harness is deterministic:
        // the margin is for changes of the controller, not for noise.
        assert!(
            r.metrics.max_error_m <= 0.010,
            "max error {:.2} mm",
            r.metrics.max_error_m * 1e3
        );
        assert!(
            r.metrics.rms_error_m <= 0.003,
            "RMS error {:.2} mm",
            r.metrics.rms_error_m * 1e3
        );
        for f in &r.files {
            assert!(f.exists(), "{} missing", f.display());
        }
        // The recording carries the master's forces with the passivity observer's fields.
        let rec = teleop_record::read_recording(&dir.path().join("session.mcap")).unwrap();
        let forces: Vec<(u64, ForceRecord)> = rec.topic(TOPIC_FORCE).unwrap();
        assert!(forces.len() > 15_000, "{} force records", forces.len());
        assert!(forces.iter().any(|(_, f)| f.observed_energy_j > 0.0));
    }

    /// The paper's CLIK law alone lags a moving target by `v / K`: the slave's feedforward
    /// is what takes experiment A from 13.6 mm to 5.1 mm (measured). The bounds are half and
    /// twice the measured 13.6 mm, and the feedforward must at least halve it (2.7×).
    #[test]
    fn without_the_feedforward_experiment_a_lags_more_than_twice_as_far() {
        let dir = tempfile::tempdir().unwrap();
        let with = run_on_harness("a", &dir.path().join("a")).unwrap();
        let without = run_on_harness("a-no-feedforward", &dir.path().join("b")).unwrap();
        let (with_m, without_m) = (with.metrics.max_error_m, without.metrics.max_error_m);
        eprintln!(
            "max error: {:.2} mm with the feedforward, {:.2} mm without",
            with_m * 1e3,
            without_m * 1e3
        );
        assert!(
            (0.0068..=0.0272).contains(&without_m),
            "{:.2} mm",
            without_m * 1e3
        );
        assert!(without_m >= 2.0 * with_m);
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
        // The paper's bound is 100 mm; ours are about twice the measured 9.6 mm max and 2.8 mm
        // RMS (the harness is deterministic: the margin is for changes of the controller, not
        // for noise).
        assert!(
            r.metrics.max_error_m < 0.02,
            "joint-space max error {:.1} mm",
            r.metrics.max_error_m * 1e3
        );
        assert!(
            r.metrics.rms_error_m < 0.0056,
            "joint-space RMS error {:.2} mm",
            r.metrics.rms_error_m * 1e3
        );
    }

    #[test]
    fn experiment_b_force_is_proportional_and_points_at_the_arm() {
        let dir = tempfile::tempdir().unwrap();
        let r = run_on_harness("b", dir.path()).unwrap();
        eprintln!("{}", describe(&r));
        let f = &r.feedback;
        assert!(f.samples > 500, "only {} samples", f.samples);
        // About twice the measured figures (1 − correlation 0.0002, gain 5.6 % above K_f, p99
        // angle 3.6°): the harness is deterministic, so the margin is for changes of the
        // controller, not for noise.
        assert!(f.correlation > 0.9995, "correlation {}", f.correlation);
        assert!(
            (f.fitted_gain_n_per_m / f.k_f_n_per_m - 1.0).abs() < 0.11,
            "fitted gain {} vs K_f {}",
            f.fitted_gain_n_per_m,
            f.k_f_n_per_m
        );
        assert!(f.p99_angle_deg < 7.5, "p99 angle {}°", f.p99_angle_deg);
    }

    #[test]
    fn stability_experiment_writes_its_tables_and_figures() {
        let dir = tempfile::tempdir().unwrap();
        let r = run_stability(dir.path()).unwrap();
        assert_eq!(
            r.rows.len(),
            (2 * Rendering::ALL.len() + 1) * STABILITY_RTTS_S.len()
        );
        for f in &r.files {
            assert!(f.exists(), "{} missing", f.display());
        }
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&r.files[2]).unwrap()).unwrap();
        assert_eq!(json["rows"].as_array().unwrap().len(), r.rows.len());
        let text = describe_stability(&r);
        eprintln!("{text}");
        assert!(text.contains("| 200 ms |"));
        // The scheduled damping grows with the delay until it saturates, then the stiffness
        // is lowered.
        let ours = |rtt| r.row("current", rtt, Rendering::Passive).unwrap();
        assert!(ours(0.05).scheduled_damping_n_s_per_m > ours(0.0).scheduled_damping_n_s_per_m);
        assert!(ours(0.2).stiffness_scale < 1.0);
        assert_eq!(
            r.row("current", 0.2, Rendering::Plain)
                .unwrap()
                .stiffness_scale,
            1.0
        );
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

/// Round trips of the stability experiment, s.
pub const STABILITY_RTTS_S: [f64; 4] = [0.0, 0.05, 0.1, 0.2];

/// One run of the stability experiment.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StabilityRow {
    /// Eq. 10 variant: `current` (the delayed spring, the default), `echoed`, or
    /// [`ECHOED_SUSPENDED`] (`echoed` with the master's default suspension over long round
    /// trips; the two others are never suspended).
    pub desired: &'static str,
    /// Emulated round trip, ms.
    pub rtt_ms: f64,
    /// How the master rendered.
    pub rendering: Rendering,
    /// Round trip the master measured at the end, ms.
    pub measured_rtt_ms: f64,
    /// Damping the schedule chose for it, N·s/m.
    pub scheduled_damping_n_s_per_m: f64,
    /// Stiffness scale the schedule chose (1 unless the damping saturated).
    pub stiffness_scale: f64,
    /// After the hand stopped.
    pub hold: HoldReport,
    /// During the move.
    pub drag: DragReport,
    /// Seconds the slave was engaged (it leaves Engaged on a fault, e.g. a tracking-error
    /// limit, and then no force is rendered: a stylus at rest then proves nothing).
    pub slave_engaged_s: f64,
    /// Times the slave left Engaged for Holding.
    pub slave_disengagements: u64,
    /// The slave was not engaged from the start of the move to the end (a fault, e.g. its
    /// tracking-error limit): its force stopped, so the stylus at rest proves nothing.
    pub slave_dropped_out: bool,
}

/// The stability experiment's results.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StabilityReport {
    /// The operator's grip.
    pub hand: HandScenario,
    /// The stylus is at rest below this speed, m/s.
    pub rest_speed_m_s: f64,
    /// Every run.
    pub rows: Vec<StabilityRow>,
    /// Files written.
    pub files: Vec<PathBuf>,
}

impl StabilityReport {
    /// The row of a variant, delay and rendering.
    pub fn row(&self, desired: &str, rtt_s: f64, rendering: Rendering) -> Option<&StabilityRow> {
        self.rows.iter().find(|r| {
            r.desired == desired
                && (r.rtt_ms - rtt_s * 1e3).abs() < 1e-6
                && r.rendering == rendering
        })
    }
}

fn desired_name(d: DesiredName) -> &'static str {
    match d {
        DesiredName::Echoed => "echoed",
        DesiredName::Model => "model",
        DesiredName::Current => "current",
    }
}

/// The `desired` of the stability rows that run `echoed` as the master does by default: it is
/// suspended (rendered as `current`) above `force.echoed_max_rtt_ms` of measured round trip.
pub const ECHOED_SUSPENDED: &str = "echoed, suspended over long round trips";

/// Runs the stability experiment (both eq. 10 variants, every delay, every rendering; and
/// `echoed` with our rendering and the default suspension) and writes its metrics JSON and
/// figures into `out`.
pub fn run_stability(out: &Path) -> anyhow::Result<StabilityReport> {
    use teleop_master::control::{device_stiffness_per_k_f, DampingSchedule};
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let criteria = HoldCriteria::default();
    let mut rows = Vec::new();
    let mut speed_panels = Vec::new();
    let runs = [
        (DesiredName::Current, false, &Rendering::ALL[..]),
        (DesiredName::Echoed, false, &Rendering::ALL[..]),
        (DesiredName::Echoed, true, &[Rendering::Passive][..]),
    ];
    for (desired, suspended, renderings) in runs {
        for rtt_s in STABILITY_RTTS_S {
            let mut series = Vec::new();
            for &rendering in renderings {
                let echoed_max_rtt_ms = if suspended {
                    Scenario::default().echoed_max_rtt_ms
                } else {
                    0.0
                };
                let scenario = Scenario {
                    desired,
                    echoed_max_rtt_ms,
                    ..hold_scenario(rtt_s, rendering)
                };
                let result = harness::run(&scenario)
                    .with_context(|| format!("running `{}`", scenario.name))?;
                let master = scenario.master_config();
                let k_dev = master.force.k_f_n_per_m
                    * device_stiffness_per_k_f(&master.mapping, master.motion_scale);
                let schedule = DampingSchedule::schedule(
                    &master.force.damping,
                    k_dev,
                    result.metrics.final_rtt_estimate_s,
                );
                if desired == DesiredName::Current
                    && matches!(rendering, Rendering::Plain | Rendering::Passive)
                {
                    series.push(figures::Series {
                        label: rendering.as_str().into(),
                        points: result
                            .stylus
                            .iter()
                            .filter(|s| s.t_s >= scenario.move_hold.start_s - 0.5)
                            .step_by(2)
                            .map(|s| (s.t_s, s.speed_m_s))
                            .collect(),
                        markers: false,
                    });
                }
                rows.push(StabilityRow {
                    desired: if suspended {
                        ECHOED_SUSPENDED
                    } else {
                        desired_name(desired)
                    },
                    rtt_ms: rtt_s * 1e3,
                    rendering,
                    measured_rtt_ms: result.metrics.final_rtt_estimate_s * 1e3,
                    scheduled_damping_n_s_per_m: schedule.damping_n_s_per_m,
                    stiffness_scale: schedule.stiffness_scale,
                    hold: hold_report(&result, &scenario.move_hold, &criteria),
                    drag: drag_report(&result, &scenario.move_hold, &criteria),
                    slave_engaged_s: result.metrics.engaged_s,
                    slave_disengagements: result.metrics.disengagements,
                    slave_dropped_out: result.metrics.engaged_s
                        < scenario.duration_s - scenario.move_hold.start_s,
                });
            }
            if desired == DesiredName::Current && !suspended {
                speed_panels.push(figures::Panel {
                    caption: format!("{:.0} ms round trip", rtt_s * 1e3),
                    x_desc: "time (s); the hand stops at 2.4 s".into(),
                    y_desc: "stylus speed (m/s)".into(),
                    series,
                });
            }
        }
    }
    let mut report = StabilityReport {
        hand: hold_scenario(0.0, Rendering::Plain).hand,
        rest_speed_m_s: criteria.rest_speed_m_s,
        rows,
        files: Vec::new(),
    };
    let speed = out.join("stability-speed.svg");
    figures::panels(
        &speed,
        "Move 40 mm, then hold still: stylus speed, plain eq. 10 against ours (current variant)",
        2,
        &speed_panels,
    )?;
    type Value<'a> = &'a dyn Fn(&StabilityRow) -> f64;
    let per_delay = |desired: &str, rendering: Rendering, f: Value<'_>| figures::Series {
        label: format!("{desired}, {}", rendering.as_str()),
        points: STABILITY_RTTS_S
            .iter()
            .filter_map(|&rtt| report.row(desired, rtt, rendering))
            .map(|r| (r.rtt_ms, f(r)))
            .collect(),
        markers: true,
    };
    let drag = |r: &StabilityRow| r.drag.mean_drag_n;
    let residual = |r: &StabilityRow| r.hold.final_peak_speed_m_s * 1e3;
    let drag_panels = [
        figures::Panel {
            caption: "drag felt in free motion, ours".into(),
            x_desc: "round trip (ms)".into(),
            y_desc: "mean force against the motion (N)".into(),
            series: vec![
                per_delay("current", Rendering::Passive, &drag),
                per_delay("echoed", Rendering::Passive, &drag),
                per_delay(ECHOED_SUSPENDED, Rendering::Passive, &drag),
            ],
        },
        figures::Panel {
            caption: "residual motion in the last second of the hold".into(),
            x_desc: "round trip (ms)".into(),
            y_desc: "peak stylus speed (mm/s)".into(),
            series: vec![
                per_delay("current", Rendering::Plain, &residual),
                per_delay("current", Rendering::Passive, &residual),
                per_delay("echoed", Rendering::Plain, &residual),
                per_delay("echoed", Rendering::Passive, &residual),
                per_delay(ECHOED_SUSPENDED, Rendering::Passive, &residual),
            ],
        },
    ];
    let drag_path = out.join("stability-drag.svg");
    figures::panels(
        &drag_path,
        "The price of passivity: drag against delay, and what it buys",
        2,
        &drag_panels,
    )?;
    let metrics = out.join("experiment-stability.json");
    report.files = vec![speed, drag_path, metrics.clone()];
    std::fs::write(&metrics, serde_json::to_vec_pretty(&report)?)?;
    Ok(report)
}

/// Markdown tables of the stability experiment, one per eq. 10 variant.
pub fn describe_stability(r: &StabilityReport) -> String {
    let mut s = format!(
        "Move 40 mm in 0.4 s, then hold still 6 s; hand {:.2} kg, {:.0} N/m, {:.1} N s/m; at rest below {:.0} mm/s\n",
        r.hand.mass_kg,
        r.hand.stiffness_n_per_m,
        r.hand.damping_n_s_per_m,
        r.rest_speed_m_s * 1e3
    );
    let settle = |row: Option<&StabilityRow>| {
        row.map_or("-".to_string(), |x| {
            let s = x.hold.settling_time_s.map_or_else(
                || format!("never ({:.0} mm/s)", x.hold.final_peak_speed_m_s * 1e3),
                |t| format!("{t:.2} s"),
            );
            if x.slave_dropped_out {
                format!("{s}, slave dropped out")
            } else {
                s
            }
        })
    };
    let drag = |row: Option<&StabilityRow>| {
        row.map_or("-".to_string(), |x| {
            format!("{:.2} ({:.1})", x.drag.mean_drag_n, x.drag.drag_n_s_per_m)
        })
    };
    for desired in ["current", "echoed"] {
        s.push_str(&format!(
            "\n`{desired}` variant of eq. 10\n\n| RTT | plain eq. 10: at rest after | ours: at rest after | ours: observer energy at end | ours: B (N s/m), K scale | drag, ours: N (N s/m) | drag, plain: N (N s/m) | RTT damping only | observer only |\n|---|---|---|---|---|---|---|---|---|\n"
        ));
        for rtt in STABILITY_RTTS_S {
            let plain = r.row(desired, rtt, Rendering::Plain);
            let ours = r.row(desired, rtt, Rendering::Passive);
            s.push_str(&format!(
                "| {:.0} ms | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                rtt * 1e3,
                settle(plain),
                settle(ours),
                ours.map_or("-".into(), |x| format!(
                    "{:.1} mJ",
                    x.hold.final_observed_energy_j * 1e3
                )),
                ours.map_or("-".into(), |x| format!(
                    "{:.2}, {:.2}",
                    x.scheduled_damping_n_s_per_m, x.stiffness_scale
                )),
                drag(ours),
                drag(plain),
                settle(r.row(desired, rtt, Rendering::ScheduleOnly)),
                settle(r.row(desired, rtt, Rendering::ObserverOnly)),
            ));
        }
    }
    s.push_str(&format!(
        "\n`echoed` as the master runs it by default: suspended (rendered as `current`) above {:.0} ms of measured round trip\n\n| RTT | ours: at rest after | ours: observer energy at end | drag, ours: N (N s/m) |\n|---|---|---|---|\n",
        Scenario::default().echoed_max_rtt_ms
    ));
    for rtt in STABILITY_RTTS_S {
        let ours = r.row(ECHOED_SUSPENDED, rtt, Rendering::Passive);
        s.push_str(&format!(
            "| {:.0} ms | {} | {} | {} |\n",
            rtt * 1e3,
            settle(ours),
            ours.map_or("-".into(), |x| format!(
                "{:.1} mJ",
                x.hold.final_observed_energy_j * 1e3
            )),
            drag(ours),
        ));
    }
    s
}
