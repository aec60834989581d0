//! Full inverse kinematics for arbitrary reachable poses, under a deadline.
//!
//! Used to engage (find joints for the first commanded pose), to decide whether a point is
//! reachable (the mapping fit's quality measure) and as a benchmark against TRAC-IK's
//! published protocol. The method is Levenberg–Marquardt on the pose error,
//! `Δq = Jᵀ(JJᵀ + λI)⁻¹·e`, with the step clamped into the joint limits, λ adapted (smaller
//! after a step that lowers the error, larger after one that does not), and a restart from a
//! random joint vector within the limits when progress stalls, until the error is within
//! tolerance or the deadline passes.
//!
//! The deadline is a closure (`expired() -> bool`) so the solver works without `std`; with
//! `std`, [`IkSolver::solve`] takes a `Duration`. Restarts draw from a generator seeded by the
//! configuration, so a solve is reproducible (given the same number of iterations before the
//! deadline).

use nalgebra::{Isometry3, SMatrix, SVector};

use crate::clik::{pose_error, ClikTask};
use crate::dh::{DhChain, FramePose};
use crate::error::{check_finite, KinematicsError};
use crate::rng::SplitMix64;
use crate::workspace::random_joints;

/// Tolerances and search parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields, default))]
pub struct IkConfig {
    /// Position only, or the full pose.
    pub task: ClikTask,
    /// Largest accepted position error, metres.
    pub position_tolerance_m: f64,
    /// Largest accepted orientation error, radians (ignored for the position task).
    pub orientation_tolerance_rad: f64,
    /// Iterations without a 1 % improvement before a random restart.
    pub stall_iterations: u32,
    /// Largest change of any joint in one iteration, radians (a trust region: long steps
    /// through a nonlinear map mostly overshoot).
    pub max_step_rad: f64,
    /// Hard cap on iterations over all restarts (a deterministic bound besides the deadline).
    pub max_iterations: u32,
    /// Seed of the restart generator.
    pub seed: u64,
}

impl Default for IkConfig {
    /// Full pose within 1e-5 (m and rad), the TRAC-IK benchmark's tolerance.
    fn default() -> Self {
        Self {
            task: ClikTask::Pose,
            position_tolerance_m: 1e-5,
            orientation_tolerance_rad: 1e-5,
            stall_iterations: 6,
            max_step_rad: 1.0,
            max_iterations: 1_000_000,
            seed: 0x5eed_1c0f_fee0_0001,
        }
    }
}

impl IkConfig {
    /// Position-only reachability within `tolerance_m`.
    pub fn position(tolerance_m: f64) -> Self {
        Self {
            task: ClikTask::Position,
            position_tolerance_m: tolerance_m,
            ..Self::default()
        }
    }

    /// Checks tolerances (positive, finite) and counts (non-zero).
    pub fn validate(&self) -> Result<(), KinematicsError> {
        for (name, v) in [
            ("position_tolerance_m", self.position_tolerance_m),
            ("orientation_tolerance_rad", self.orientation_tolerance_rad),
            ("max_step_rad", self.max_step_rad),
        ] {
            check_finite(name, v)?;
            if v <= 0.0 {
                return Err(KinematicsError::InvalidParameter {
                    name,
                    value: v,
                    reason: "must be positive",
                });
            }
        }
        if self.stall_iterations == 0 || self.max_iterations == 0 {
            return Err(KinematicsError::InvalidParameter {
                name: "stall_iterations/max_iterations",
                value: 0.0,
                reason: "must be at least 1",
            });
        }
        Ok(())
    }
}

/// The best joints found, converged or not.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution<const N: usize = 7> {
    /// Joint angles (within the limits).
    pub q_rad: [f64; N],
    /// Position error at `q_rad`, metres.
    pub position_error_m: f64,
    /// Orientation error at `q_rad`, radians.
    pub orientation_error_rad: f64,
    /// Whether the errors are within tolerance.
    pub converged: bool,
    /// Iterations used (each one FK + Jacobian + a 6×6 solve).
    pub iterations: u32,
    /// Random restarts used.
    pub restarts: u32,
}

/// Why IK gave no answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum IkError {
    /// The target, the seed or the configuration is invalid.
    #[error(transparent)]
    Invalid(#[from] KinematicsError),
    /// The deadline or the iteration cap came first.
    #[error(
        "no IK solution within the deadline ({iterations} iterations, {restarts} restarts): \
         best error {position_error_m} m, {orientation_error_rad} rad"
    )]
    NotConverged {
        /// Iterations used.
        iterations: u32,
        /// Restarts used.
        restarts: u32,
        /// Best position error reached, metres.
        position_error_m: f64,
        /// Orientation error at that point, radians.
        orientation_error_rad: f64,
    },
}

/// A numerical IK solver for one chain.
#[derive(Debug, Clone)]
pub struct IkSolver<const N: usize = 7> {
    chain: DhChain<N>,
    config: IkConfig,
}

struct Eval<const N: usize> {
    e: SVector<f64, 6>,
    j: SMatrix<f64, 6, N>,
    cost: f64,
    position_error_m: f64,
    orientation_error_rad: f64,
}

impl<const N: usize> IkSolver<N> {
    /// A solver (configuration checked by [`IkSolver::try_new`]).
    pub fn new(chain: DhChain<N>, config: IkConfig) -> Self {
        Self { chain, config }
    }

    /// A solver with a validated chain and configuration.
    pub fn try_new(chain: DhChain<N>, config: IkConfig) -> Result<Self, KinematicsError> {
        chain.validate()?;
        config.validate()?;
        Ok(Self { chain, config })
    }

    /// The chain.
    pub fn chain(&self) -> &DhChain<N> {
        &self.chain
    }

    /// The configuration.
    pub fn config(&self) -> &IkConfig {
        &self.config
    }

    /// Solves until converged or `timeout` has passed.
    #[cfg(feature = "std")]
    pub fn solve(
        &self,
        target: &Isometry3<f64>,
        seed_rad: &[f64; N],
        timeout: std::time::Duration,
    ) -> Result<IkSolution<N>, IkError> {
        let start = std::time::Instant::now();
        self.solve_with(target, seed_rad, || start.elapsed() >= timeout)
    }

    /// Solves until converged or `expired()` returns true (checked once per iteration).
    pub fn solve_with<F: FnMut() -> bool>(
        &self,
        target: &Isometry3<f64>,
        seed_rad: &[f64; N],
        expired: F,
    ) -> Result<IkSolution<N>, IkError> {
        let best = self.solve_best(target, seed_rad, expired)?;
        if best.converged {
            Ok(best)
        } else {
            Err(IkError::NotConverged {
                iterations: best.iterations,
                restarts: best.restarts,
                position_error_m: best.position_error_m,
                orientation_error_rad: best.orientation_error_rad,
            })
        }
    }

    /// Solves like [`IkSolver::solve_with`] but always returns the best joints found.
    pub fn solve_best<F: FnMut() -> bool>(
        &self,
        target: &Isometry3<f64>,
        seed_rad: &[f64; N],
        mut expired: F,
    ) -> Result<IkSolution<N>, IkError> {
        for &v in target
            .translation
            .vector
            .iter()
            .chain(target.rotation.coords.iter())
        {
            check_finite("target", v)?;
        }
        for &v in seed_rad {
            check_finite("seed_rad", v)?;
        }
        let cfg = &self.config;
        let target = FramePose::from_isometry(target);
        let mut rng = SplitMix64::new(cfg.seed);
        let mut q = self.chain.clamp_to_limits(seed_rad);
        let mut cur = self.eval(&q, &target);
        let mut best_q = q;
        let mut best = (cur.cost, cur.position_error_m, cur.orientation_error_rad);
        let mut lambda = 1e-3;
        let mut iterations = 0u32;
        let mut restarts = 0u32;
        let mut stall = 0u32;
        let mut stall_ref = cur.cost;
        loop {
            if self.within_tolerance(&cur) {
                return Ok(IkSolution {
                    q_rad: q,
                    position_error_m: cur.position_error_m,
                    orientation_error_rad: cur.orientation_error_rad,
                    converged: true,
                    iterations,
                    restarts,
                });
            }
            if iterations >= cfg.max_iterations || expired() {
                return Ok(IkSolution {
                    q_rad: best_q,
                    position_error_m: best.1,
                    orientation_error_rad: best.2,
                    converged: false,
                    iterations,
                    restarts,
                });
            }
            iterations += 1;
            let q_new = self.limited_step(&q, &cur, lambda);
            let next = self.eval(&q_new, &target);
            if next.cost < cur.cost {
                q = q_new;
                cur = next;
                lambda = (lambda * 0.1).max(1e-12);
                if cur.cost < best.0 {
                    best = (cur.cost, cur.position_error_m, cur.orientation_error_rad);
                    best_q = q;
                }
            } else {
                lambda = (lambda * 10.0).min(1e6);
            }
            if cur.cost < 0.98 * stall_ref {
                stall_ref = cur.cost;
                stall = 0;
            } else {
                stall += 1;
            }
            if stall >= cfg.stall_iterations {
                restarts += 1;
                q = random_joints(&self.chain, &mut rng);
                cur = self.eval(&q, &target);
                stall_ref = cur.cost;
                stall = 0;
                lambda = 1e-3;
            }
        }
    }

    fn eval(&self, q: &[f64; N], target: &FramePose) -> Eval<N> {
        let (pose, mut j) = self.chain.fk_frame_and_jacobian(q);
        let (e_p, mut e_o) = pose_error(&pose, target);
        if self.config.task == ClikTask::Position {
            e_o = nalgebra::Vector3::zeros();
            for c in 0..N {
                for r in 3..6 {
                    j[(r, c)] = 0.0;
                }
            }
        }
        let mut e = SVector::<f64, 6>::zeros();
        e.fixed_rows_mut::<3>(0).copy_from(&e_p);
        e.fixed_rows_mut::<3>(3).copy_from(&e_o);
        Eval {
            cost: e.norm_squared(),
            e,
            j,
            position_error_m: e_p.norm(),
            orientation_error_rad: e_o.norm(),
        }
    }

    /// One LM step from `q`, limited to the trust region and the joint limits. A joint that
    /// sits on a limit and would be pushed past it is frozen and the step re-solved with the
    /// other joints (an active set), so a target near the limits is not blocked by one joint.
    fn limited_step(&self, q: &[f64; N], cur: &Eval<N>, lambda: f64) -> [f64; N] {
        let mut j = cur.j;
        let mut dq = lm_step(&j, &cur.e, lambda);
        for _ in 0..2 {
            let mut frozen = false;
            for i in 0..N {
                let joint = &self.chain.joints[i];
                let at_low = q[i] <= joint.lower_rad && dq[i] < 0.0;
                let at_high = q[i] >= joint.upper_rad && dq[i] > 0.0;
                if (at_low || at_high) && j.column(i).iter().any(|&v| v != 0.0) {
                    j.column_mut(i).fill(0.0);
                    frozen = true;
                }
            }
            if !frozen {
                break;
            }
            dq = lm_step(&j, &cur.e, lambda);
        }
        let longest = dq.amax();
        let shrink = if longest > self.config.max_step_rad {
            self.config.max_step_rad / longest
        } else {
            1.0
        };
        let mut q_new = *q;
        for i in 0..N {
            q_new[i] = q[i] + shrink * dq[i];
        }
        self.chain.clamp_to_limits(&q_new)
    }

    fn within_tolerance(&self, ev: &Eval<N>) -> bool {
        ev.position_error_m <= self.config.position_tolerance_m
            && (self.config.task == ClikTask::Position
                || ev.orientation_error_rad <= self.config.orientation_tolerance_rad)
    }
}

/// `Jᵀ(JJᵀ + λI)⁻¹·e` (zero if the system cannot be factored).
fn lm_step<const N: usize>(
    j: &SMatrix<f64, 6, N>,
    e: &SVector<f64, 6>,
    lambda: f64,
) -> SVector<f64, N> {
    let mut a: SMatrix<f64, 6, 6> = j * j.transpose();
    for i in 0..6 {
        a[(i, i)] += lambda;
    }
    match a.cholesky() {
        Some(c) => j.transpose() * c.solve(e),
        None => SVector::zeros(),
    }
}
