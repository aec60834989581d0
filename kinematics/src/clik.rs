//! Closed-loop inverse kinematics (section IV.B): one pure step from the current joints and a
//! desired pose to the next joint targets.
//!
//! The paper's law is the Jacobian transpose, `q̇ = K·Jᵀ·e` (equation 9): cheap and free of
//! matrix inversion. The damped-least-squares variant, `q̇ = Jᵀ(JJᵀ + λ²I)⁻¹·K·e`, converges
//! much faster and stays bounded at singularities because the damping λ grows as the
//! manipulability `w = √det(JJᵀ)` falls below a threshold (and is zero above it, so away from
//! singularities it is the exact pseudo-inverse). A 7-joint arm has one joint more than a pose
//! needs (four more than a position): the spare motion, projected into the null space of the
//! task, pushes each joint toward the middle of its range. The result is then limited: joint
//! speeds scaled (all together, so the direction is kept) to the velocity limits times the
//! speed ratio, and the integrated target clamped so that it never leaves the joint limits.
//!
//! `step` allocates nothing: all matrices live on the stack.

use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};

use crate::dh::{DhChain, FramePose};
use crate::error::{check_finite, KinematicsError};
use crate::math;
use nalgebra::{Isometry3, Rotation3};

/// The CLIK law.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum ClikMethod {
    /// The paper's `q̇ = K·Jᵀ·e` (equation 9).
    JacobianTranspose,
    /// `q̇ = Jᵀ(JJᵀ + λ²I)⁻¹·K·e`, λ growing near singularities.
    DampedLeastSquares,
}

/// Which part of the pose is tracked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum ClikTask {
    /// Position only (3-D); orientation is left to the null space.
    Position,
    /// Position and orientation (6-D).
    Pose,
}

/// Gains and limits of a CLIK controller.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields, default))]
pub struct ClikConfig {
    /// The law.
    pub method: ClikMethod,
    /// The task.
    pub task: ClikTask,
    /// `K` on the position error. For damped least squares it is a bandwidth, 1/s (the
    /// error decays as `e^(−K t)`); for the transpose law it multiplies `Jᵀe`, so its unit is
    /// 1/(s·m²) — for an arm about a metre long the two are comparable.
    pub gain_position_per_s: f64,
    /// `K` on the orientation error (same conventions, radians).
    pub gain_orientation_per_s: f64,
    /// Largest damping λ (at zero manipulability).
    pub damping_max: f64,
    /// Manipulability of the position task below which damping starts to grow (Baxter: ≈0.30
    /// at the neutral pose, ≈0.05 with the arm stretched out).
    pub manipulability_threshold_position: f64,
    /// The same for the pose task (Baxter: ≈0.08 at neutral, ≈0.002 stretched out).
    pub manipulability_threshold_pose: f64,
    /// Speed of the null-space motion toward the middle of the joint ranges, rad/s at a
    /// joint sitting on its limit.
    pub null_space_gain_rad_s: f64,
    /// Fraction of each joint's velocity limit that may be used, in (0, 1].
    pub speed_ratio: f64,
    /// Distance kept from each joint limit, radians (a joint already inside the margin is not
    /// pushed out, only kept from going deeper).
    pub limit_margin_rad: f64,
}

impl Default for ClikConfig {
    fn default() -> Self {
        Self {
            method: ClikMethod::DampedLeastSquares,
            task: ClikTask::Position,
            gain_position_per_s: 20.0,
            gain_orientation_per_s: 10.0,
            damping_max: 0.05,
            manipulability_threshold_position: 0.03,
            manipulability_threshold_pose: 0.01,
            null_space_gain_rad_s: 0.3,
            speed_ratio: 1.0,
            limit_margin_rad: 0.02,
        }
    }
}

impl ClikConfig {
    /// Checks that gains are finite and non-negative, the speed ratio in (0, 1] and the
    /// margin non-negative.
    pub fn validate(&self) -> Result<(), KinematicsError> {
        let non_negative = [
            ("gain_position_per_s", self.gain_position_per_s),
            ("gain_orientation_per_s", self.gain_orientation_per_s),
            ("damping_max", self.damping_max),
            (
                "manipulability_threshold_position",
                self.manipulability_threshold_position,
            ),
            (
                "manipulability_threshold_pose",
                self.manipulability_threshold_pose,
            ),
            ("null_space_gain_rad_s", self.null_space_gain_rad_s),
            ("limit_margin_rad", self.limit_margin_rad),
        ];
        for (name, value) in non_negative {
            check_finite(name, value)?;
            if value < 0.0 {
                return Err(KinematicsError::InvalidParameter {
                    name,
                    value,
                    reason: "must not be negative",
                });
            }
        }
        check_finite("speed_ratio", self.speed_ratio)?;
        if self.speed_ratio <= 0.0 || self.speed_ratio > 1.0 {
            return Err(KinematicsError::InvalidParameter {
                name: "speed_ratio",
                value: self.speed_ratio,
                reason: "must lie in (0, 1]",
            });
        }
        Ok(())
    }
}

/// The outcome of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClikStep<const N: usize = 7> {
    /// Next joint targets (within the joint limits).
    pub q_rad: [f64; N],
    /// The joint velocities that lead there (within velocity limits × speed ratio).
    pub qd_rad_s: [f64; N],
    /// Position error `|x_d − x|` at the input joints, metres.
    pub position_error_m: f64,
    /// Orientation error angle at the input joints, radians.
    pub orientation_error_rad: f64,
    /// `√det(JJᵀ)` of the task Jacobian at the input joints.
    pub manipulability: f64,
    /// The damping λ used (0 away from singularities and for the transpose law's task term).
    pub damping: f64,
    /// Factor the velocity limits scaled the joint velocities by (1 = not limited).
    pub velocity_scale: f64,
}

/// A CLIK controller for one chain.
#[derive(Debug, Clone)]
pub struct Clik<const N: usize = 7> {
    chain: DhChain<N>,
    config: ClikConfig,
}

/// Position and orientation error of `pose` against `target`, in the reference frame:
/// `(x_d − x, log(R_d·Rᵀ))`.
pub fn pose_error(current: &FramePose, target: &FramePose) -> (Vector3<f64>, Vector3<f64>) {
    let r_err = target.rotation * current.rotation.transpose();
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r_err));
    (target.position_m - current.position_m, q.scaled_axis())
}

impl<const N: usize> Clik<N> {
    /// A controller. The configuration is validated by [`Clik::try_new`]; `new` keeps a
    /// configuration as given (for presets known to be valid).
    pub fn new(chain: DhChain<N>, config: ClikConfig) -> Self {
        Self { chain, config }
    }

    /// A controller with a validated configuration and chain.
    pub fn try_new(chain: DhChain<N>, config: ClikConfig) -> Result<Self, KinematicsError> {
        chain.validate()?;
        config.validate()?;
        Ok(Self { chain, config })
    }

    /// The chain.
    pub fn chain(&self) -> &DhChain<N> {
        &self.chain
    }

    /// The configuration.
    pub fn config(&self) -> &ClikConfig {
        &self.config
    }

    /// Replaces the configuration (e.g. a new speed ratio).
    pub fn set_config(&mut self, config: ClikConfig) {
        self.config = config;
    }

    /// One step. Non-finite input or `dt_s ≤ 0` holds the joints (zero velocity, joints
    /// clamped into their limits) and reports NaN errors; use [`Clik::try_step`] to get an
    /// error instead.
    pub fn step(&self, q_rad: &[f64; N], target: &Isometry3<f64>, dt_s: f64) -> ClikStep<N> {
        match self.try_step(q_rad, target, dt_s) {
            Ok(s) => s,
            Err(_) => ClikStep {
                q_rad: self.chain.clamp_to_limits(q_rad),
                qd_rad_s: [0.0; N],
                position_error_m: f64::NAN,
                orientation_error_rad: f64::NAN,
                manipulability: f64::NAN,
                damping: f64::NAN,
                velocity_scale: 0.0,
            },
        }
    }

    /// One step, or an error naming the non-finite input.
    pub fn try_step(
        &self,
        q_rad: &[f64; N],
        target: &Isometry3<f64>,
        dt_s: f64,
    ) -> Result<ClikStep<N>, KinematicsError> {
        for &v in q_rad {
            check_finite("q_rad", v)?;
        }
        for &v in target.translation.vector.iter() {
            check_finite("target position", v)?;
        }
        for &v in target.rotation.coords.iter() {
            check_finite("target orientation", v)?;
        }
        check_finite("dt_s", dt_s)?;
        if dt_s <= 0.0 {
            return Err(KinematicsError::InvalidParameter {
                name: "dt_s",
                value: dt_s,
                reason: "must be positive",
            });
        }
        Ok(self.step_frame(q_rad, &FramePose::from_isometry(target), dt_s))
    }

    /// The step on checked input.
    fn step_frame(&self, q_rad: &[f64; N], target: &FramePose, dt_s: f64) -> ClikStep<N> {
        let cfg = &self.config;
        let (pose, jac) = self.chain.fk_frame_and_jacobian(q_rad);
        let (e_p, e_o) = pose_error(&pose, target);
        let q0 = self.null_space_velocity(q_rad);
        let (qd, w, lambda) = match cfg.task {
            ClikTask::Position => {
                let j: SMatrix<f64, 3, N> = jac.fixed_rows::<3>(0).into_owned();
                let xdot = e_p * cfg.gain_position_per_s;
                resolve(&j, &xdot, &q0, cfg, cfg.manipulability_threshold_position)
            }
            ClikTask::Pose => {
                let mut xdot = SVector::<f64, 6>::zeros();
                xdot.fixed_rows_mut::<3>(0)
                    .copy_from(&(e_p * cfg.gain_position_per_s));
                xdot.fixed_rows_mut::<3>(3)
                    .copy_from(&(e_o * cfg.gain_orientation_per_s));
                resolve(&jac, &xdot, &q0, cfg, cfg.manipulability_threshold_pose)
            }
        };
        let (q_next, qd_out, scale) = self.limit(q_rad, &qd, dt_s);
        ClikStep {
            q_rad: q_next,
            qd_rad_s: qd_out,
            position_error_m: e_p.norm(),
            orientation_error_rad: e_o.norm(),
            manipulability: w,
            damping: lambda,
            velocity_scale: scale,
        }
    }

    /// Gradient step of `−Σ((q − mid)/half_range)²`: toward the middle of each range,
    /// `null_space_gain_rad_s` at a limit.
    fn null_space_velocity(&self, q_rad: &[f64; N]) -> SVector<f64, N> {
        let k = self.config.null_space_gain_rad_s;
        SVector::<f64, N>::from_fn(|i, _| {
            let j = &self.chain.joints[i];
            let half = 0.5 * (j.upper_rad - j.lower_rad);
            if half > 0.0 {
                -k * (q_rad[i] - j.mid_rad()) / half
            } else {
                0.0
            }
        })
    }

    /// Velocity limits (uniform scaling) and position limits (per-joint clamp).
    fn limit(&self, q: &[f64; N], qd: &SVector<f64, N>, dt_s: f64) -> ([f64; N], [f64; N], f64) {
        let ratio = self.config.speed_ratio;
        let mut worst: f64 = 1.0;
        for i in 0..N {
            let vmax = self.chain.joints[i].max_velocity_rad_s * ratio;
            let r = qd[i].abs() / vmax;
            if r > worst {
                worst = r;
            }
        }
        let scale = if worst.is_finite() { 1.0 / worst } else { 0.0 };
        let margin = self.config.limit_margin_rad;
        let mut q_next = [0.0; N];
        let mut qd_out = [0.0; N];
        for i in 0..N {
            let j = &self.chain.joints[i];
            let (mut lo, mut hi) = (j.lower_rad + margin, j.upper_rad - margin);
            if lo > hi {
                let mid = j.mid_rad();
                lo = mid;
                hi = mid;
            }
            // A joint already inside the margin may stay there but not go deeper; nothing
            // ever leaves the hard limits.
            let lo_eff = lo.min(q[i]).max(j.lower_rad);
            let hi_eff = hi.max(q[i]).min(j.upper_rad);
            let v = if qd[i].is_finite() {
                qd[i] * scale
            } else {
                0.0
            };
            q_next[i] = (q[i] + v * dt_s).clamp(lo_eff, hi_eff);
            qd_out[i] = (q_next[i] - q[i]) / dt_s;
        }
        (q_next, qd_out, scale)
    }
}

/// Resolves a task velocity into joint velocities, with the null-space term:
/// DLS: `q̇ = J⁺·ẋ + (I − J⁺J)·q̇₀`; transpose: `q̇ = Jᵀ·ẋ + (I − J⁺J)·q̇₀`, with the damped
/// `J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹`. Returns `(q̇, w, λ)`.
fn resolve<const D: usize, const N: usize>(
    j: &SMatrix<f64, D, N>,
    xdot: &SVector<f64, D>,
    q0: &SVector<f64, N>,
    cfg: &ClikConfig,
    threshold: f64,
) -> (SVector<f64, N>, f64, f64) {
    let jjt: SMatrix<f64, D, D> = j * j.transpose();
    // √det(JJᵀ) is the product of the Cholesky diagonal; a whisker of regularisation keeps
    // the factorisation defined at an exact singularity.
    let mut reg = jjt;
    for i in 0..D {
        reg[(i, i)] += 1e-18;
    }
    let first = reg.cholesky();
    let w = first.as_ref().map_or(0.0, |c| {
        (0..D).map(|i| c.l_dirty()[(i, i)]).product::<f64>()
    });
    let lambda = damping(w, cfg.damping_max, threshold);
    let chol = if lambda > 0.0 || first.is_none() {
        let l = lambda.max(1e-6);
        let mut a = jjt;
        for i in 0..D {
            a[(i, i)] += l * l;
        }
        match a.cholesky() {
            Some(c) => c,
            None => return (SVector::zeros(), w, lambda),
        }
    } else {
        match first {
            Some(c) => c,
            None => return (SVector::zeros(), w, lambda),
        }
    };
    let jq0 = j * q0;
    let qd = match cfg.method {
        ClikMethod::DampedLeastSquares => j.transpose() * chol.solve(&(xdot - jq0)) + q0,
        ClikMethod::JacobianTranspose => {
            j.transpose() * xdot - j.transpose() * chol.solve(&jq0) + q0
        }
    };
    (qd, w, lambda)
}

/// `λ = λ_max·√(1 − (w/w₀)²)` below the threshold `w₀`, 0 above (Nakamura's schedule):
/// it grows as the manipulability `w` falls.
pub fn damping(w: f64, damping_max: f64, w0: f64) -> f64 {
    if w >= w0 || w0 <= 0.0 {
        0.0
    } else {
        let r = w / w0;
        damping_max * math::sqrt(1.0 - r * r)
    }
}
