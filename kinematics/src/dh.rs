//! Serial chains in standard Denavit–Hartenberg form, their forward kinematics and their
//! geometric Jacobian.
//!
//! Both devices of the paper are described by DH tables (Tables I and II), so one chain type
//! with a const-generic joint count serves both: `DhChain<6>` for the Omni, `DhChain<7>` for a
//! Baxter arm. Everything is on the stack, so FK and the Jacobian can run inside a 1 kHz loop.
//!
//! The link transform is the ordinary standard-DH one,
//! `ⁱ⁻¹Aᵢ = Rz(θᵢ)·Tz(dᵢ)·Tx(aᵢ)·Rx(αᵢ)` with `θᵢ = qᵢ + offsetᵢ`. The paper's equation (1)
//! prints `cos θ` in row 2, column 1; the correct entry (used here) is `sin θ`.

use nalgebra::{
    Isometry3, Matrix3, Quaternion, Rotation3, SMatrix, Translation3, UnitQuaternion, Vector3,
};

use crate::error::{check_finite, KinematicsError};
use crate::math;

/// One row of a DH table, with the joint's limits.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct DhJoint {
    /// Link length `a` along the new x axis, metres.
    pub a_m: f64,
    /// Link twist `α` about the new x axis, radians.
    pub alpha_rad: f64,
    /// Link offset `d` along the previous z axis, metres.
    pub d_m: f64,
    /// Constant added to the joint variable: `θ = q + offset`.
    pub offset_rad: f64,
    /// Lowest joint value `q` (before the offset is added), radians.
    pub lower_rad: f64,
    /// Highest joint value `q`, radians.
    pub upper_rad: f64,
    /// Largest joint speed, rad/s (`f64::INFINITY` for a passive joint).
    pub max_velocity_rad_s: f64,
}

impl DhJoint {
    /// The link transform `ⁱ⁻¹Aᵢ(q)` (correct standard DH, see the module docs).
    pub fn transform(&self, q_rad: f64) -> Isometry3<f64> {
        let (s, c) = math::sin_cos(q_rad + self.offset_rad);
        let (sa, ca) = alpha_sin_cos(self.alpha_rad);
        let m = Matrix3::new(c, -s * ca, s * sa, s, c * ca, -c * sa, 0.0, sa, ca);
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
        Isometry3::from_parts(
            Translation3::new(self.a_m * c, self.a_m * s, self.d_m),
            rotation,
        )
    }

    /// The middle of the joint's range.
    pub fn mid_rad(&self) -> f64 {
        0.5 * (self.lower_rad + self.upper_rad)
    }
}

/// `sin α`, `cos α`, exact for the twists every DH table uses (0, ±π/2, π).
#[inline]
fn alpha_sin_cos(alpha: f64) -> (f64, f64) {
    use core::f64::consts::{FRAC_PI_2, PI};
    if alpha == 0.0 {
        (0.0, 1.0)
    } else if alpha == FRAC_PI_2 {
        (1.0, 0.0)
    } else if alpha == -FRAC_PI_2 {
        (-1.0, 0.0)
    } else if alpha == PI || alpha == -PI {
        (0.0, -1.0)
    } else {
        math::sin_cos(alpha)
    }
}

/// A pose as a rotation matrix and a position: what the recursions work on (cheaper than
/// quaternions when frames are chained many times).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FramePose {
    /// Orientation (columns are the frame's x, y, z axes in the reference frame).
    pub rotation: Matrix3<f64>,
    /// Origin in the reference frame, metres.
    pub position_m: Vector3<f64>,
}

impl FramePose {
    /// As an `Isometry3`.
    pub fn to_isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.position_m),
            quaternion_from_matrix(&self.rotation),
        )
    }

    /// From an `Isometry3`.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        Self {
            rotation: *iso.rotation.to_rotation_matrix().matrix(),
            position_m: iso.translation.vector,
        }
    }
}

/// The unit quaternion of a rotation matrix (Shepperd's method: the largest of w, x, y, z is
/// taken from the diagonal, the others from sums and differences, with one square root and one
/// division), normalised so that rounding in the matrix never leaks into the quaternion's norm.
fn quaternion_from_matrix(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    let (m00, m11, m22) = (m[(0, 0)], m[(1, 1)], m[(2, 2)]);
    let tr = m00 + m11 + m22;
    let q = if tr > 0.0 {
        let r = math::sqrt(1.0 + tr);
        let s = 0.5 / r;
        Quaternion::new(
            0.5 * r,
            (m[(2, 1)] - m[(1, 2)]) * s,
            (m[(0, 2)] - m[(2, 0)]) * s,
            (m[(1, 0)] - m[(0, 1)]) * s,
        )
    } else if m00 > m11 && m00 > m22 {
        let r = math::sqrt(1.0 + m00 - m11 - m22);
        let s = 0.5 / r;
        Quaternion::new(
            (m[(2, 1)] - m[(1, 2)]) * s,
            0.5 * r,
            (m[(0, 1)] + m[(1, 0)]) * s,
            (m[(0, 2)] + m[(2, 0)]) * s,
        )
    } else if m11 > m22 {
        let r = math::sqrt(1.0 + m11 - m00 - m22);
        let s = 0.5 / r;
        Quaternion::new(
            (m[(0, 2)] - m[(2, 0)]) * s,
            (m[(0, 1)] + m[(1, 0)]) * s,
            0.5 * r,
            (m[(1, 2)] + m[(2, 1)]) * s,
        )
    } else {
        let r = math::sqrt(1.0 + m22 - m00 - m11);
        let s = 0.5 / r;
        Quaternion::new(
            (m[(1, 0)] - m[(0, 1)]) * s,
            (m[(0, 2)] + m[(2, 0)]) * s,
            (m[(1, 2)] + m[(2, 1)]) * s,
            0.5 * r,
        )
    };
    UnitQuaternion::new_normalize(q)
}

/// A serial chain of `N` revolute joints in standard DH form, with a base transform (where
/// frame 0 sits in the reference frame) and a tool transform (the end effector in frame `N`).
#[derive(Debug, Clone, PartialEq)]
pub struct DhChain<const N: usize> {
    /// The DH table, base first.
    pub joints: [DhJoint; N],
    /// Frame 0 in the chain's reference frame (for a Baxter arm: the arm mount in `base`).
    pub base: Isometry3<f64>,
    /// The end effector in frame `N`.
    pub tool: Isometry3<f64>,
    /// Joint names, base first.
    pub names: [&'static str; N],
}

impl<const N: usize> DhChain<N> {
    /// A chain with identity base and tool transforms. Validates the table.
    pub fn new(joints: [DhJoint; N], names: [&'static str; N]) -> Result<Self, KinematicsError> {
        let chain = Self {
            joints,
            base: Isometry3::identity(),
            tool: Isometry3::identity(),
            names,
        };
        chain.validate()?;
        Ok(chain)
    }

    /// The same chain with another base transform.
    pub fn with_base(mut self, base: Isometry3<f64>) -> Self {
        self.base = base;
        self
    }

    /// The same chain with another tool transform.
    pub fn with_tool(mut self, tool: Isometry3<f64>) -> Self {
        self.tool = tool;
        self
    }

    /// Checks that every number is finite (velocity limits may be `+∞`), velocity limits are
    /// positive, and no lower limit lies above its upper limit.
    pub fn validate(&self) -> Result<(), KinematicsError> {
        for (i, j) in self.joints.iter().enumerate() {
            check_finite("a_m", j.a_m)?;
            check_finite("alpha_rad", j.alpha_rad)?;
            check_finite("d_m", j.d_m)?;
            check_finite("offset_rad", j.offset_rad)?;
            check_finite("lower_rad", j.lower_rad)?;
            check_finite("upper_rad", j.upper_rad)?;
            if j.max_velocity_rad_s.is_nan() || j.max_velocity_rad_s <= 0.0 {
                return Err(KinematicsError::InvalidParameter {
                    name: "max_velocity_rad_s",
                    value: j.max_velocity_rad_s,
                    reason: "must be positive",
                });
            }
            if j.lower_rad > j.upper_rad {
                return Err(KinematicsError::InvertedLimits {
                    joint: i,
                    lower_rad: j.lower_rad,
                    upper_rad: j.upper_rad,
                });
            }
        }
        let finite = |v: f64| v.is_finite();
        if !self.base.translation.vector.iter().copied().all(finite)
            || !self.base.rotation.coords.iter().copied().all(finite)
        {
            return Err(KinematicsError::NonFinite {
                what: "base",
                value: f64::NAN,
            });
        }
        if !self.tool.translation.vector.iter().copied().all(finite)
            || !self.tool.rotation.coords.iter().copied().all(finite)
        {
            return Err(KinematicsError::NonFinite {
                what: "tool",
                value: f64::NAN,
            });
        }
        Ok(())
    }

    /// Pose of the tool in the chain's reference frame (metres).
    pub fn fk(&self, q_rad: &[f64; N]) -> Isometry3<f64> {
        self.fk_frame(q_rad).to_isometry()
    }

    /// Pose of the tool as a rotation matrix and a position.
    pub fn fk_frame(&self, q_rad: &[f64; N]) -> FramePose {
        let trig = self.joint_trig(q_rad);
        let mut f = self.base_frame();
        for (joint, t) in self.joints.iter().zip(trig.iter()) {
            advance(&mut f, joint, *t);
        }
        self.apply_tool(&f)
    }

    /// `(sin θᵢ, cos θᵢ)` of every joint, computed before the recursion so the independent
    /// evaluations overlap in the CPU's pipeline.
    #[inline(always)]
    fn joint_trig(&self, q_rad: &[f64; N]) -> [(f64, f64); N] {
        core::array::from_fn(|i| math::sin_cos(q_rad[i] + self.joints[i].offset_rad))
    }

    /// Position of the tool only, metres.
    pub fn fk_position(&self, q_rad: &[f64; N]) -> Vector3<f64> {
        self.fk_frame(q_rad).position_m
    }

    /// Frames 1…N (after each joint, before the tool) in the chain's reference frame. Frame 0
    /// is `self.base`; the tool is `fk`.
    pub fn frames(&self, q_rad: &[f64; N]) -> [Isometry3<f64>; N] {
        let trig = self.joint_trig(q_rad);
        let mut f = self.base_frame();
        let mut out = [Isometry3::identity(); N];
        for (i, (joint, t)) in self.joints.iter().zip(trig.iter()).enumerate() {
            advance(&mut f, joint, *t);
            out[i] = f.to_isometry();
        }
        out
    }

    /// Geometric Jacobian of the tool in the reference frame: rows 0..3 linear velocity (m/s
    /// per rad/s), rows 3..6 angular velocity.
    pub fn jacobian(&self, q_rad: &[f64; N]) -> SMatrix<f64, 6, N> {
        self.fk_frame_and_jacobian(q_rad).1
    }

    /// FK and the Jacobian in one pass (the Jacobian needs every frame anyway).
    pub fn fk_and_jacobian(&self, q_rad: &[f64; N]) -> (Isometry3<f64>, SMatrix<f64, 6, N>) {
        let (f, j) = self.fk_frame_and_jacobian(q_rad);
        (f.to_isometry(), j)
    }

    /// FK as a [`FramePose`] and the Jacobian in one pass.
    pub fn fk_frame_and_jacobian(&self, q_rad: &[f64; N]) -> (FramePose, SMatrix<f64, 6, N>) {
        let trig = self.joint_trig(q_rad);
        let mut f = self.base_frame();
        let mut axes = [Vector3::zeros(); N];
        let mut origins = [Vector3::zeros(); N];
        for (i, (joint, t)) in self.joints.iter().zip(trig.iter()).enumerate() {
            axes[i] = f.rotation.column(2).into_owned();
            origins[i] = f.position_m;
            advance(&mut f, joint, *t);
        }
        let end = self.apply_tool(&f);
        let mut jac = SMatrix::<f64, 6, N>::zeros();
        for i in 0..N {
            let z = axes[i];
            let lin = z.cross(&(end.position_m - origins[i]));
            jac[(0, i)] = lin.x;
            jac[(1, i)] = lin.y;
            jac[(2, i)] = lin.z;
            jac[(3, i)] = z.x;
            jac[(4, i)] = z.y;
            jac[(5, i)] = z.z;
        }
        (end, jac)
    }

    /// Each joint clamped into its limits (NaN becomes the middle of the range).
    pub fn clamp_to_limits(&self, q_rad: &[f64; N]) -> [f64; N] {
        let mut out = *q_rad;
        for (v, j) in out.iter_mut().zip(self.joints.iter()) {
            *v = if v.is_nan() {
                j.mid_rad()
            } else {
                v.clamp(j.lower_rad, j.upper_rad)
            };
        }
        out
    }

    /// Whether every joint is finite and within its limits.
    pub fn within_limits(&self, q_rad: &[f64; N]) -> bool {
        q_rad
            .iter()
            .zip(self.joints.iter())
            .all(|(&v, j)| v >= j.lower_rad && v <= j.upper_rad)
    }

    /// Checks a joint vector of unknown length: right count, finite, within limits.
    pub fn check_joints(&self, q_rad: &[f64]) -> Result<[f64; N], KinematicsError> {
        if q_rad.len() != N {
            return Err(KinematicsError::WrongJointCount {
                expected: N,
                got: q_rad.len(),
            });
        }
        let mut out = [0.0; N];
        for (i, (&v, j)) in q_rad.iter().zip(self.joints.iter()).enumerate() {
            check_finite(self.names[i], v)?;
            if v < j.lower_rad || v > j.upper_rad {
                return Err(KinematicsError::OutOfLimits {
                    joint: i,
                    value_rad: v,
                    lower_rad: j.lower_rad,
                    upper_rad: j.upper_rad,
                });
            }
            out[i] = v;
        }
        Ok(out)
    }

    /// An upper bound of the distance between frame 0's origin and the tool, metres (the sum
    /// of every link's offset): a point farther from `base` than this is out of reach.
    pub fn reach_bound_m(&self) -> f64 {
        self.joints
            .iter()
            .map(|j| math::sqrt(j.a_m * j.a_m + j.d_m * j.d_m))
            .sum::<f64>()
            + self.tool.translation.vector.norm()
    }

    /// Lower joint limits, radians.
    pub fn lower_limits(&self) -> [f64; N] {
        core::array::from_fn(|i| self.joints[i].lower_rad)
    }

    /// Upper joint limits, radians.
    pub fn upper_limits(&self) -> [f64; N] {
        core::array::from_fn(|i| self.joints[i].upper_rad)
    }

    /// Middle of each joint's range, radians (the seed of the TRAC-IK protocol).
    pub fn mid_limits(&self) -> [f64; N] {
        core::array::from_fn(|i| self.joints[i].mid_rad())
    }

    /// Velocity limits, rad/s.
    pub fn velocity_limits(&self) -> [f64; N] {
        core::array::from_fn(|i| self.joints[i].max_velocity_rad_s)
    }

    fn base_frame(&self) -> FramePose {
        FramePose::from_isometry(&self.base)
    }

    #[inline]
    fn apply_tool(&self, f: &FramePose) -> FramePose {
        let tool_r = self.tool.rotation.to_rotation_matrix();
        FramePose {
            rotation: f.rotation * tool_r.matrix(),
            position_m: f.position_m + f.rotation * self.tool.translation.vector,
        }
    }
}

/// Moves `f` from frame i−1 to frame i: `f ← f · Rz(θ)·Tz(d)·Tx(a)·Rx(α)`, column by column.
#[inline(always)]
fn advance(f: &mut FramePose, joint: &DhJoint, (s, c): (f64, f64)) {
    let (sa, ca) = alpha_sin_cos(joint.alpha_rad);
    let x = f.rotation.column(0).into_owned();
    let y = f.rotation.column(1).into_owned();
    let z = f.rotation.column(2).into_owned();
    let x1 = x * c + y * s;
    let y1 = y * c - x * s;
    f.position_m += z * joint.d_m + x1 * joint.a_m;
    let y2 = y1 * ca + z * sa;
    let z2 = z * ca - y1 * sa;
    f.rotation.set_column(0, &x1);
    f.rotation.set_column(1, &y2);
    f.rotation.set_column(2, &z2);
}
