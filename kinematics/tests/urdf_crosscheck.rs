//! The DH model of Table II against the joint chain of Rethink's URDF (numbers copied from
//! the URDF's `<origin>` tags): same joint directions, same positions, so joint angles mean the
//! same thing to this crate and to the robot.
#![allow(clippy::approx_constant)] // the URDF writes 0.7854 and 1.57079632679

use approx::assert_relative_eq;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use teleop_kinematics::baxter::{
    baxter_arm, BaxterLengths, Side, LOWER_LIMITS_RAD, UPPER_LIMITS_RAD,
};

fn origin(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

/// URDF forward kinematics of one arm to `<side>_gripper`, in `base`.
fn urdf_fk(side: Side, q: &[f64; 7]) -> Isometry3<f64> {
    let s = side.sign();
    let h = core::f64::consts::FRAC_PI_2;
    let joints = [
        origin([0.055695, 0.0, 0.011038], [0.0, 0.0, 0.0]),
        origin([0.069, 0.0, 0.27035], [-h, 0.0, 0.0]),
        origin([0.102, 0.0, 0.0], [h, 0.0, h]),
        origin([0.069, 0.0, 0.26242], [-h, -h, 0.0]),
        origin([0.10359, 0.0, 0.0], [h, 0.0, h]),
        origin([0.01, 0.0, 0.2707], [-h, -h, 0.0]),
        origin([0.115975, 0.0, 0.0], [h, 0.0, h]),
    ];
    let mut t = origin([0.024645, s * 0.219645, 0.118588], [0.0, 0.0, s * 0.7854]);
    for (o, &qi) in joints.iter().zip(q.iter()) {
        t = t * o * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), qi);
    }
    t * Translation3::new(0.0, 0.0, 0.11355 + 0.025)
}

fn sample(i: usize) -> [f64; 7] {
    // A deterministic spread of joint vectors within the limits.
    core::array::from_fn(|j| {
        let u = ((i * 7 + j) as f64 * 0.618_033_988_75).fract();
        LOWER_LIMITS_RAD[j] + u * (UPPER_LIMITS_RAD[j] - LOWER_LIMITS_RAD[j])
    })
}

#[test]
fn urdf_lengths_match_the_urdf_chain_exactly() {
    for side in [Side::Left, Side::Right] {
        let chain = baxter_arm(side, BaxterLengths::Urdf);
        for i in 0..200 {
            let q = sample(i);
            let dh = chain.fk(&q);
            let urdf = urdf_fk(side, &q);
            assert_relative_eq!(
                dh.translation.vector,
                urdf.translation.vector,
                epsilon = 1e-9
            );
            let rel = dh.rotation.inverse() * urdf.rotation;
            assert!(
                rel.angle() < 1e-6,
                "{side:?} {q:?}: rotation differs by {rel:?}"
            );
        }
    }
}

#[test]
fn paper_lengths_stay_within_a_few_centimetres_of_the_urdf() {
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    for i in 0..200 {
        let q = sample(i);
        let d =
            (chain.fk(&q).translation.vector - urdf_fk(Side::Left, &q).translation.vector).norm();
        // Table II stops 25.5 mm past the gripper frame and rounds the other lengths.
        assert!(d < 0.03, "{q:?}: {d} m");
    }
}
