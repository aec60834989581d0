//! TRAC-IK's published benchmark protocol, so our solver can be compared with the figures
//! TRAC-IK reports (Baxter: TRAC-IK 99.83 % / 0.37 ms, KDL 61.43 % / 2.15 ms):
//! random joint vectors uniform within the limits, FK of each as the target, the seed midway
//! between the limits, the full 6-D pose within a tolerance (1e-5), a timeout per solve
//! (5 ms), and the mean time counting each failure at the timeout.
//!
//! A solve counts as a success only when it ended within the timeout and its answer passes
//! a check outside the solver: FK of the returned joints against the target (position and
//! rotation angle within the tolerance) and every joint within its limits. The solver's own
//! `converged` flag is not trusted.
//!
//! It lives in the lab, not beside the solver, because it needs a clock: the kinematics
//! crate stays pure math (no_std, no I/O, no time). `kin ik-bench`, the `ik_protocol`
//! benchmark and the `ik_rate` test all run it.

use std::time::{Duration, Instant};

use teleop_kinematics::dh::DhChain;
use teleop_kinematics::ik::{IkConfig, IkSolver};
use teleop_kinematics::nalgebra::Isometry3;
use teleop_kinematics::workspace::sample_joints;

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
    /// Samples solved within tolerance before the timeout, checked by FK and the limits.
    pub successes: usize,
    /// Solves that reached the tolerance only after the timeout (counted as failures).
    pub late: usize,
    /// Solves whose answer the independent check refused (counted as failures).
    pub refused: usize,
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

/// Runs the protocol on a 7-joint arm (single-threaded). What it times is the kinematics
/// crate's solver, which every profile of the workspace builds optimised, so the figures do
/// not depend on the caller's profile; the loop around it only counts and sorts.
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
    let (mut late, mut refused) = (0, 0);
    let mut iterations = 0u64;
    let (lower, upper) = (chain.lower_limits(), chain.upper_limits());
    for q in sample_joints(chain, config.samples, config.seed) {
        let target = chain.fk(&q);
        let start = Instant::now();
        let result = solver.solve_best(&target, &seed, || start.elapsed() >= config.timeout);
        let elapsed = start.elapsed();
        match result {
            Ok(s) if s.converged && elapsed > config.timeout => {
                late += 1;
                iterations += u64::from(s.iterations);
                times.push(config.timeout.as_secs_f64());
            }
            Ok(s) if s.converged => {
                iterations += u64::from(s.iterations);
                if verified(chain, &s.q_rad, &target, config.tolerance, &lower, &upper) {
                    successes += 1;
                    times.push(elapsed.as_secs_f64());
                } else {
                    refused += 1;
                    times.push(config.timeout.as_secs_f64());
                }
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
        late,
        refused,
        success_rate: successes as f64 / n as f64,
        mean_s,
        median_s: pick(0.5),
        p99_s: pick(0.99),
        mean_iterations: iterations as f64 / n as f64,
        tolerance: config.tolerance,
        timeout_s: config.timeout.as_secs_f64(),
    }
}

/// The check a success must pass, outside the solver: FK of `q` reaches `target` within
/// `tolerance` (metres for the position, radians for the rotation angle) and every joint is
/// within its limits.
fn verified(
    chain: &DhChain<7>,
    q: &[f64; 7],
    target: &Isometry3<f64>,
    tolerance: f64,
    lower: &[f64; 7],
    upper: &[f64; 7],
) -> bool {
    let reached = chain.fk(q);
    let position_m = (reached.translation.vector - target.translation.vector).norm();
    let angle_rad = (reached.rotation.inverse() * target.rotation).angle();
    let within = (0..7).all(|i| q[i] >= lower[i] && q[i] <= upper[i]);
    position_m <= tolerance && angle_rad <= tolerance && within
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};

    #[test]
    fn the_check_refuses_a_wrong_answer_and_a_joint_past_its_limit() {
        let chain = baxter_arm(Side::Left, BaxterLengths::Urdf);
        let (lo, hi) = (chain.lower_limits(), chain.upper_limits());
        let q = chain.mid_limits();
        let target = chain.fk(&q);
        assert!(verified(&chain, &q, &target, 1e-5, &lo, &hi));
        let mut off = q;
        off[3] += 1e-3;
        assert!(
            !verified(&chain, &off, &target, 1e-5, &lo, &hi),
            "wrong pose"
        );
        let mut past = q;
        past[0] = hi[0] + 0.1;
        let target = chain.fk(&past);
        assert!(
            !verified(&chain, &past, &target, 1e-5, &lo, &hi),
            "past the limit"
        );
    }
}
