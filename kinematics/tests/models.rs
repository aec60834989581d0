//! Properties of the models: FK against the link transforms, Jacobian against finite
//! differences, orthonormal rotations, mirrored arms, equation (3), joint conversions.

use approx::assert_relative_eq;
use nalgebra::{Isometry3, Matrix3, Vector3};
use proptest::prelude::*;
use teleop_kinematics::baxter::{
    baxter_arm, mirror_joints, BaxterLengths, Side, LOWER_LIMITS_RAD, NEUTRAL_POSE_RAD,
    UPPER_LIMITS_RAD,
};
use teleop_kinematics::dh::DhChain;
use teleop_kinematics::frames::{align_omni_pose, omni_to_baxter, omni_tool_alignment};
use teleop_kinematics::omni::{
    dh_to_device, dh_to_raw, omni_chain, raw_to_dh, OmniCalibration, OmniRawAngles,
};
use teleop_kinematics::KinematicsError;

fn baxter_q() -> impl Strategy<Value = [f64; 7]> {
    let ranges: Vec<_> = (0..7)
        .map(|i| LOWER_LIMITS_RAD[i]..=UPPER_LIMITS_RAD[i])
        .collect();
    ranges.prop_map(|v| core::array::from_fn(|i| v[i]))
}

fn omni_q() -> impl Strategy<Value = [f64; 6]> {
    let chain = omni_chain();
    let ranges: Vec<_> = chain
        .joints
        .iter()
        .map(|j| j.lower_rad..=j.upper_rad)
        .collect();
    ranges.prop_map(|v| core::array::from_fn(|i| v[i]))
}

/// Central differences of FK: linear from positions, angular from `log(R(q+h)·R(q−h)ᵀ)/2h`.
fn numeric_jacobian<const N: usize>(
    chain: &DhChain<N>,
    q: &[f64; N],
) -> nalgebra::SMatrix<f64, 6, N> {
    let h = 1e-6;
    let mut j = nalgebra::SMatrix::<f64, 6, N>::zeros();
    for i in 0..N {
        let mut qp = *q;
        let mut qm = *q;
        qp[i] += h;
        qm[i] -= h;
        let (fp, fm) = (chain.fk(&qp), chain.fk(&qm));
        let lin = (fp.translation.vector - fm.translation.vector) / (2.0 * h);
        let ang = (fp.rotation * fm.rotation.inverse()).scaled_axis() / (2.0 * h);
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&ang);
    }
    j
}

fn assert_orthonormal(r: &Matrix3<f64>) {
    assert_relative_eq!(r.transpose() * r, Matrix3::identity(), epsilon = 1e-12);
    assert_relative_eq!(r.determinant(), 1.0, epsilon = 1e-12);
}

fn product_of_links<const N: usize>(chain: &DhChain<N>, q: &[f64; N]) -> Isometry3<f64> {
    let mut t = chain.base;
    for (j, &qi) in chain.joints.iter().zip(q.iter()) {
        t *= j.transform(qi);
    }
    t * chain.tool
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn baxter_jacobian_matches_finite_differences(q in baxter_q()) {
        for lengths in [BaxterLengths::Paper, BaxterLengths::Urdf] {
            let chain = baxter_arm(Side::Left, lengths);
            let j = chain.jacobian(&q);
            let n = numeric_jacobian(&chain, &q);
            prop_assert!((j - n).abs().max() < 1e-7, "{}", j - n);
        }
    }

    #[test]
    fn omni_jacobian_matches_finite_differences(q in omni_q()) {
        let chain = omni_chain();
        let j = chain.jacobian(&q);
        let n = numeric_jacobian(&chain, &q);
        prop_assert!((j - n).abs().max() < 1e-7, "{}", j - n);
    }

    #[test]
    fn fk_is_the_product_of_the_link_transforms(q in baxter_q()) {
        let chain = baxter_arm(Side::Right, BaxterLengths::Paper);
        let a = chain.fk(&q);
        let b = product_of_links(&chain, &q);
        prop_assert!((a.translation.vector - b.translation.vector).norm() < 1e-12);
        prop_assert!(a.rotation.angle_to(&b.rotation) < 1e-9);
        let (fk2, j2) = chain.fk_and_jacobian(&q);
        prop_assert_eq!(fk2, chain.fk(&q));
        prop_assert_eq!(j2, chain.jacobian(&q));
        let frames = chain.frames(&q);
        prop_assert!((frames[6].translation.vector - a.translation.vector).norm() < 1e-12);
    }

    #[test]
    fn rotations_stay_orthonormal(q in baxter_q(), qo in omni_q()) {
        let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
        assert_orthonormal(&chain.fk_frame(&q).rotation);
        for f in chain.frames(&q) {
            assert_orthonormal(f.rotation.to_rotation_matrix().matrix());
        }
        assert_orthonormal(&omni_chain().fk_frame(&qo).rotation);
    }

    #[test]
    fn left_and_right_arms_are_mirror_images(q in baxter_q()) {
        let m = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0));
        for lengths in [BaxterLengths::Paper, BaxterLengths::Urdf] {
            let left = baxter_arm(Side::Left, lengths).fk_frame(&q);
            let right = baxter_arm(Side::Right, lengths).fk_frame(&mirror_joints(&q));
            prop_assert!((m * left.position_m - right.position_m).norm() < 1e-12);
            // Reflect the frame, then flip its y axis back to a right-handed frame.
            prop_assert!(((m * left.rotation * m) - right.rotation).abs().max() < 1e-12);
        }
    }

    #[test]
    fn raw_angles_round_trip(j in proptest::array::uniform3(-2.0f64..2.0), g in proptest::array::uniform3(-2.0f64..2.0)) {
        let cal = OmniCalibration { sign: [1.0, -1.0, 1.0, -1.0, 1.0, 1.0], offset_rad: [0.1, -0.2, 0.3, 0.4, -0.5, 0.6] };
        let raw = OmniRawAngles { joints_rad: j, gimbal_rad: g };
        let back = dh_to_raw(&raw_to_dh(&raw, &cal), &cal);
        for i in 0..3 {
            prop_assert!((back.joints_rad[i] - j[i]).abs() < 1e-12);
            prop_assert!((back.gimbal_rad[i] - g[i]).abs() < 1e-12);
        }
    }
}

#[test]
fn mirror_holds_at_the_neutral_pose_too() {
    let l = baxter_arm(Side::Left, BaxterLengths::Paper).fk(&NEUTRAL_POSE_RAD);
    let r = baxter_arm(Side::Right, BaxterLengths::Paper).fk(&mirror_joints(&NEUTRAL_POSE_RAD));
    assert_relative_eq!(l.translation.x, r.translation.x, epsilon = 1e-12);
    assert_relative_eq!(l.translation.y, -r.translation.y, epsilon = 1e-12);
    assert!(l.translation.y > 0.5, "the left hand is on the left: {l:?}");
}

#[test]
fn baxter_stretched_out_reaches_the_sum_of_its_links() {
    // All zero (θ2 = π/2): the arm points straight along the mount's x axis, 45° to the left.
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    let p = chain.fk(&[0.0; 7]).translation.vector - chain.base.translation.vector;
    let horizontal = (p.x * p.x + p.y * p.y).sqrt();
    assert_relative_eq!(horizontal, 0.069 + 0.364 + 0.375 + 0.28, epsilon = 1e-12);
    assert_relative_eq!(p.x, p.y, epsilon = 1e-4);
    assert_relative_eq!(p.z, 0.27 - 0.069 - 0.01, epsilon = 1e-12);
}

#[test]
fn dh_link_transform_uses_sin_theta_in_row_two() {
    // The paper's equation (1) prints cos θ in row 2, column 1; standard DH has sin θ.
    let j = baxter_arm(Side::Left, BaxterLengths::Paper).joints[0];
    let t = j.transform(0.3).to_homogeneous();
    assert_relative_eq!(t[(1, 0)], 0.3f64.sin(), epsilon = 1e-12);
    assert_relative_eq!(t[(0, 0)], 0.3f64.cos(), epsilon = 1e-12);
}

#[test]
fn equation_3_is_a_proper_rotation_mapping_the_axes_of_fig_5() {
    let r = omni_to_baxter();
    assert_orthonormal(r.matrix());
    assert_orthonormal(omni_tool_alignment().matrix());
    // Device up (y) is Baxter up (z); toward the operator (z) is Baxter forward (x); the
    // operator's right (x) is Baxter's left (y).
    assert_relative_eq!(r * Vector3::y(), Vector3::z(), epsilon = 1e-12);
    assert_relative_eq!(r * Vector3::z(), Vector3::x(), epsilon = 1e-12);
    assert_relative_eq!(r * Vector3::x(), Vector3::y(), epsilon = 1e-12);
    // With the Omni chain's base, Table I's frame 0 has Baxter's axes.
    assert_relative_eq!(
        (r * dh_to_device()).matrix(),
        &Matrix3::identity(),
        epsilon = 1e-12
    );
    // The full equation (3) keeps a pose rigid.
    let pose = omni_chain().fk(&[0.2, 0.7, -0.3, 0.5, 0.1, -0.4]);
    let aligned = align_omni_pose(&pose);
    assert_relative_eq!(
        aligned.translation.vector.norm(),
        pose.translation.vector.norm(),
        epsilon = 1e-12
    );
    assert_orthonormal(aligned.rotation.to_rotation_matrix().matrix());
}

#[test]
fn omni_home_pose_matches_table_i() {
    // q = 0: upper arm along frame-0 x (toward the operator), forearm straight down.
    let p = omni_chain().fk(&[0.0; 6]).translation.vector;
    let aligned = omni_to_baxter() * p;
    assert_relative_eq!(
        aligned,
        Vector3::new(0.13335, 0.0, -0.13335),
        epsilon = 1e-12
    );
}

#[test]
fn omni_elbow_is_reported_relative_to_ground() {
    let raw = OmniRawAngles {
        joints_rad: [0.1, 0.5, 0.8],
        gimbal_rad: [0.0; 3],
    };
    let q = raw_to_dh(&raw, &OmniCalibration::default());
    assert_relative_eq!(q[2], 0.8 - 0.5);
    assert_relative_eq!(q[0], -0.1, epsilon = 1e-15);
    assert_eq!(OmniCalibration::default().validate(), Ok(()));
    let bad = OmniCalibration {
        sign: [2.0, 1.0, 1.0, 1.0, 1.0, 1.0],
        ..Default::default()
    };
    assert!(matches!(
        bad.validate(),
        Err(KinematicsError::InvalidParameter { name: "sign", .. })
    ));
}

#[test]
fn bad_joint_input_is_named() {
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    assert_eq!(
        chain.check_joints(&[0.0; 6]),
        Err(KinematicsError::WrongJointCount {
            expected: 7,
            got: 6
        })
    );
    let e = chain
        .check_joints(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0])
        .unwrap_err();
    assert!(e.to_string().contains("left_s1"), "{e}");
    let e = chain
        .check_joints(&[0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
        .unwrap_err();
    assert!(
        matches!(e, KinematicsError::OutOfLimits { joint: 3, .. }),
        "{e}"
    );
    let mut broken = chain.clone();
    broken.joints[2].lower_rad = 4.0;
    assert!(matches!(
        broken.validate(),
        Err(KinematicsError::InvertedLimits { joint: 2, .. })
    ));
}

#[test]
fn clamp_to_limits_clamps_and_replaces_nan() {
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    let q = chain.clamp_to_limits(&[10.0, -10.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(q[0], UPPER_LIMITS_RAD[0]);
    assert_eq!(q[1], LOWER_LIMITS_RAD[1]);
    assert_eq!(q[2], 0.0);
    assert!(chain.within_limits(&q));
}

#[test]
fn frame_pose_round_trips_every_quaternion_branch() {
    use nalgebra::UnitQuaternion;
    use teleop_kinematics::dh::FramePose;
    let pi = core::f64::consts::PI;
    let rotations = [
        UnitQuaternion::identity(),
        UnitQuaternion::from_euler_angles(pi, 0.0, 0.0),
        UnitQuaternion::from_euler_angles(0.0, pi, 0.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, pi),
        UnitQuaternion::from_euler_angles(3.0, 0.1, -0.2),
        UnitQuaternion::from_euler_angles(0.2, 3.0, 0.1),
        UnitQuaternion::from_euler_angles(0.1, -0.3, 3.1),
        UnitQuaternion::from_euler_angles(0.3, 0.4, 0.5),
    ];
    for r in rotations {
        let iso = Isometry3::from_parts(nalgebra::Translation3::new(1.0, 2.0, 3.0), r);
        let back = FramePose::from_isometry(&iso).to_isometry();
        assert!(
            back.rotation.angle_to(&r) < 1e-12,
            "{r:?} -> {:?}",
            back.rotation
        );
        assert_relative_eq!(back.translation.vector, iso.translation.vector);
    }
}
