//! TRAC-IK's published benchmark protocol, so our solver can be compared with the figures
//! TRAC-IK reports (Baxter: TRAC-IK 99.83 % / 0.37 ms, KDL 61.43 % / 2.15 ms):
//! random joint vectors uniform within the limits, FK of each as the target, the seed midway
//! between the limits, the full 6-D pose within a tolerance (1e-5), a timeout per solve
//! (5 ms), and the mean time counting each failure at the timeout.

use std::time::{Duration, Instant};

use crate::dh::DhChain;
use crate::ik::{IkConfig, IkSolver};
use crate::workspace::sample_joints;

/// Parameters of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkBenchConfig {
    /// Random joint vectors (TRAC-IK: 10 000).
    pub samples: usize,
    /// Position (m) and orientation (rad) tolerance (TRAC-IK: 1e-5).
    pub tolerance: f64,
    /// Timeout per solve (TRAC-IK: 5 ms).
    pub timeout: Duration,
    /// Seed of the joint vectors.
    pub seed: u64,
    /// The solver's configuration (its tolerances are replaced by `tolerance`).
    pub solver: IkConfig,
}

impl Default for IkBenchConfig {
    fn default() -> Self {
        Self {
            samples: 10_000,
            tolerance: 1e-5,
            timeout: Duration::from_millis(5),
            seed: 42,
            solver: IkConfig::default(),
        }
    }
}

/// Results of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkBenchReport {
    /// Samples solved.
    pub samples: usize,
    /// Samples solved within tolerance before the timeout.
    pub successes: usize,
    /// `successes / samples`.
    pub success_rate: f64,
    /// Mean time per solve, failures counted at the timeout, seconds.
    pub mean_s: f64,
    /// Median time per solve (failures at the timeout), seconds.
    pub median_s: f64,
    /// 99th percentile, seconds.
    pub p99_s: f64,
    /// Mean iterations per solve.
    pub mean_iterations: f64,
    /// Tolerance used.
    pub tolerance: f64,
    /// Timeout used, seconds.
    pub timeout_s: f64,
}

/// Runs the protocol on a 7-joint arm (single-threaded). Not generic on purpose: it is
/// compiled (optimised) in this crate, so the figures do not depend on the caller's profile.
pub fn run(chain: &DhChain<7>, config: &IkBenchConfig) -> IkBenchReport {
    let solver = IkSolver::new(
        chain.clone(),
        IkConfig {
            position_tolerance_m: config.tolerance,
            orientation_tolerance_rad: config.tolerance,
            ..config.solver
        },
    );
    let seed = chain.mid_limits();
    let mut times = Vec::with_capacity(config.samples);
    let mut successes = 0;
    let mut iterations = 0u64;
    for q in sample_joints(chain, config.samples, config.seed) {
        let target = chain.fk(&q);
        let start = Instant::now();
        let result = solver.solve_best(&target, &seed, || start.elapsed() >= config.timeout);
        let elapsed = start.elapsed();
        match result {
            Ok(s) if s.converged => {
                successes += 1;
                iterations += u64::from(s.iterations);
                times.push(elapsed.as_secs_f64());
            }
            Ok(s) => {
                iterations += u64::from(s.iterations);
                times.push(config.timeout.as_secs_f64());
            }
            Err(_) => times.push(config.timeout.as_secs_f64()),
        }
    }
    let n = times.len().max(1);
    let mean_s = times.iter().sum::<f64>() / n as f64;
    times.sort_by(f64::total_cmp);
    let pick = |f: f64| {
        times
            .get(((n - 1) as f64 * f).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    IkBenchReport {
        samples: config.samples,
        successes,
        success_rate: successes as f64 / n as f64,
        mean_s,
        median_s: pick(0.5),
        p99_s: pick(0.99),
        mean_iterations: iterations as f64 / n as f64,
        tolerance: config.tolerance,
        timeout_s: config.timeout.as_secs_f64(),
    }
}
