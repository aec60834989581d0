//! The Baxter arms: Table II of the paper, the arm mounts of Rethink's URDF, joint names,
//! limits and the neutral pose.
//!
//! Both arms share one DH table; they differ only by their mount (mirrored in the x–z plane
//! of `base`). The chain's `base` is the arm mount plus the offset of the s0 joint, so
//! [`DhChain::fk`] is in Baxter's `base` frame, the frame of `endpoint_state`.
//!
//! Two sets of lengths are offered. [`BaxterLengths::Paper`] (the default) is Table II as
//! printed: it is the model the paper's mapping (equation 5) was fitted on, so the
//! experiments reproduce with it. [`BaxterLengths::Urdf`] uses the lengths of Rethink's URDF
//! and ends at the `<side>_gripper` frame (hand + 25 mm) with its orientation, matching what
//! the robot itself reports; pick it when driving a real robot.

use core::f64::consts::FRAC_PI_2;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::dh::{DhChain, DhJoint};

/// Which arm of the robot: the one name for it in every crate (configuration files, key
/// expressions, command lines).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "lowercase"))]
pub enum Side {
    /// The left arm (the paper's).
    Left,
    /// The right arm.
    Right,
}

impl Side {
    /// `"left"` or `"right"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }

    /// `+1` for the left arm, `−1` for the right: the sign of its mount's y and yaw.
    pub fn sign(self) -> f64 {
        match self {
            Side::Left => 1.0,
            Side::Right => -1.0,
        }
    }
}

impl core::fmt::Display for Side {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Which link lengths (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "lowercase"))]
pub enum BaxterLengths {
    /// Table II as printed (default).
    #[default]
    Paper,
    /// Rethink's URDF, ending at the gripper frame.
    Urdf,
}

/// The seven lengths of Table II, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaxterLinkLengths {
    /// s0 → s1 height (d1).
    pub l0_m: f64,
    /// s0 → s1 offset (a1).
    pub l1_m: f64,
    /// s1 → e1 along the upper arm (d3).
    pub l2_m: f64,
    /// Elbow offset (a3).
    pub l3_m: f64,
    /// e1 → w1 along the forearm (d5).
    pub l4_m: f64,
    /// Wrist offset (a5).
    pub l5_m: f64,
    /// w1 → end effector (d7).
    pub l6_m: f64,
}

/// Table II's lengths.
pub const PAPER_LENGTHS: BaxterLinkLengths = BaxterLinkLengths {
    l0_m: 0.27,
    l1_m: 0.069,
    l2_m: 0.364,
    l3_m: 0.069,
    l4_m: 0.375,
    l5_m: 0.01,
    l6_m: 0.28,
};

/// The URDF's lengths, to the `<side>_gripper` frame (w1 → hand 229.525 mm, + 25 mm).
pub const URDF_LENGTHS: BaxterLinkLengths = BaxterLinkLengths {
    l0_m: 0.270_35,
    l1_m: 0.069,
    l2_m: 0.364_42,
    l3_m: 0.069,
    l4_m: 0.374_29,
    l5_m: 0.01,
    l6_m: 0.254_525,
};

/// Lower joint limits (URDF; the same as Table II's degrees), radians.
pub const LOWER_LIMITS_RAD: [f64; 7] = [
    -1.701_679_938_78,
    -2.147,
    -3.054_179_938_78,
    -0.05,
    -3.059,
    -FRAC_PI_2,
    -3.059,
];

/// Upper joint limits, radians.
pub const UPPER_LIMITS_RAD: [f64; 7] = [
    1.701_679_938_78,
    1.047,
    3.054_179_938_78,
    2.618,
    3.059,
    2.094,
    3.059,
];

/// Velocity limits of the URDF, rad/s.
pub const VELOCITY_LIMITS_RAD_S: [f64; 7] = [1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0];

/// Baxter's neutral pose (s0 … w2), radians.
pub const NEUTRAL_POSE_RAD: [f64; 7] = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0];

/// Yaw of the arm mounts as the URDF gives it (0.7854, not exactly π/4).
#[allow(clippy::approx_constant)]
const MOUNT_YAW_RAD: f64 = 0.7854;

/// Arm mount in `base` (URDF `<side>_torso_arm_mount`; `base → torso` is identity).
pub fn arm_mount(side: Side) -> Isometry3<f64> {
    let s = side.sign();
    Isometry3::from_parts(
        Translation3::new(0.024_645, s * 0.219_645, 0.118_588),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), s * MOUNT_YAW_RAD),
    )
}

/// DH frame 0 (on the s0 axis, at the s0 joint origin) in `base`.
pub fn dh_base(side: Side) -> Isometry3<f64> {
    arm_mount(side) * Translation3::new(0.055_695, 0.0, 0.011_038)
}

/// Joint names on the robot (`left_s0` … `left_w2`).
pub fn joint_names(side: Side) -> [&'static str; 7] {
    match side {
        Side::Left => [
            "left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2",
        ],
        Side::Right => [
            "right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2",
        ],
    }
}

/// Table II with the given lengths (no base, no tool).
pub fn baxter_dh(l: &BaxterLinkLengths) -> [DhJoint; 7] {
    let alphas = [
        -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2, 0.0,
    ];
    let a = [l.l1_m, 0.0, l.l3_m, 0.0, l.l5_m, 0.0, 0.0];
    let d = [l.l0_m, 0.0, l.l2_m, 0.0, l.l4_m, 0.0, l.l6_m];
    core::array::from_fn(|i| DhJoint {
        a_m: a[i],
        alpha_rad: alphas[i],
        d_m: d[i],
        offset_rad: if i == 1 { FRAC_PI_2 } else { 0.0 },
        lower_rad: LOWER_LIMITS_RAD[i],
        upper_rad: UPPER_LIMITS_RAD[i],
        max_velocity_rad_s: VELOCITY_LIMITS_RAD_S[i],
    })
}

/// One Baxter arm, FK in Baxter's `base` frame.
pub fn baxter_arm(side: Side, lengths: BaxterLengths) -> DhChain<7> {
    // DH frame 7 of Table II has the orientation of the URDF's gripper frame (a test checks
    // it against the URDF chain), so no tool transform is needed for either variant.
    let l = match lengths {
        BaxterLengths::Paper => PAPER_LENGTHS,
        BaxterLengths::Urdf => URDF_LENGTHS,
    };
    DhChain {
        joints: baxter_dh(&l),
        base: dh_base(side),
        tool: Isometry3::identity(),
        names: joint_names(side),
    }
}

/// Mirrors a joint vector of one arm onto the other: the roll joints (s0, e0, w0, w2) change
/// sign, the pitch joints (s1, e1, w1) keep it. With it, `right.fk(mirror(q))` is the
/// reflection of `left.fk(q)` in the x–z plane of `base`.
pub fn mirror_joints(q_rad: &[f64; 7]) -> [f64; 7] {
    let s = [-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0];
    core::array::from_fn(|i| s[i] * q_rad[i])
}
