//! CLIK, direct joint mapping, workspace mapping inverse and the force law.

use approx::assert_relative_eq;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use teleop_kinematics::baxter::{
    baxter_arm, BaxterLengths, Side, LOWER_LIMITS_RAD, NEUTRAL_POSE_RAD, UPPER_LIMITS_RAD,
    VELOCITY_LIMITS_RAD_S,
};
use teleop_kinematics::clik::{damping, Clik, ClikConfig, ClikMethod, ClikTask};
use teleop_kinematics::force::ForceLaw;
use teleop_kinematics::joint_map::JointMapping;
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::omni::omni_chain;

fn baxter_q() -> impl Strategy<Value = [f64; 7]> {
    let ranges: Vec<_> = (0..7)
        .map(|i| LOWER_LIMITS_RAD[i]..=UPPER_LIMITS_RAD[i])
        .collect();
    ranges.prop_map(|v| core::array::from_fn(|i| v[i]))
}

fn run(clik: &Clik, q0: [f64; 7], target: &Isometry3<f64>, steps: usize) -> ([f64; 7], f64, f64) {
    let mut q = q0;
    let mut last = (f64::NAN, f64::NAN);
    for _ in 0..steps {
        let s = clik.step(&q, target, 0.001);
        q = s.q_rad;
        last = (s.position_error_m, s.orientation_error_rad);
    }
    (q, last.0, last.1)
}

fn config(method: ClikMethod, task: ClikTask) -> ClikConfig {
    ClikConfig {
        method,
        task,
        ..ClikConfig::default()
    }
}

#[test]
fn clik_converges_on_reachable_targets_with_every_law_and_task() {
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    let goal_q = [0.3, -0.3, 0.2, 1.0, -0.2, 0.8, 0.3];
    let target = chain.fk(&goal_q);
    for (method, task, steps, tol_m) in [
        (
            ClikMethod::DampedLeastSquares,
            ClikTask::Position,
            3000,
            1e-4,
        ),
        (ClikMethod::DampedLeastSquares, ClikTask::Pose, 3000, 1e-4),
        (
            ClikMethod::JacobianTranspose,
            ClikTask::Position,
            6000,
            2e-3,
        ),
    ] {
        let clik = Clik::try_new(chain.clone(), config(method, task)).unwrap();
        let (q, _, _) = run(&clik, NEUTRAL_POSE_RAD, &target, steps);
        let err = (chain.fk(&q).translation.vector - target.translation.vector).norm();
        assert!(err < tol_m, "{method:?} {task:?}: {err} m");
        if task == ClikTask::Pose {
            let rot = chain.fk(&q).rotation.angle_to(&target.rotation);
            assert!(rot < 1e-3, "{rot} rad");
        }
    }
}

#[test]
fn clik_step_reports_the_error_at_its_input() {
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    let clik = Clik::new(chain.clone(), ClikConfig::default());
    let here = chain.fk(&NEUTRAL_POSE_RAD);
    let target = Translation3::new(0.0, 0.0, 0.05) * here;
    let s = clik.step(&NEUTRAL_POSE_RAD, &target, 0.001);
    assert_relative_eq!(s.position_error_m, 0.05, epsilon = 1e-12);
    assert!(s.manipulability > 0.2);
    assert_eq!(s.damping, 0.0);
    // It moves the hand up.
    let dz = chain.fk(&s.q_rad).translation.z - here.translation.z;
    assert!(dz > 0.0);
}

#[test]
fn clik_holds_on_bad_input() {
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    let clik = Clik::new(chain.clone(), ClikConfig::default());
    let target = chain.fk(&NEUTRAL_POSE_RAD);
    let mut q = NEUTRAL_POSE_RAD;
    q[3] = f64::NAN;
    let s = clik.step(&q, &target, 0.001);
    assert_eq!(s.qd_rad_s, [0.0; 7]);
    assert!(chain.within_limits(&s.q_rad));
    assert!(clik
        .try_step(&q, &target, 0.001)
        .unwrap_err()
        .to_string()
        .contains("q_rad"));
    assert!(clik.try_step(&NEUTRAL_POSE_RAD, &target, 0.0).is_err());
    let bad = ClikConfig {
        speed_ratio: 1.5,
        ..ClikConfig::default()
    };
    assert!(Clik::try_new(chain, bad).is_err());
}

#[test]
fn damping_grows_as_manipulability_falls() {
    let mut last = -1.0;
    for i in (0..=10).rev() {
        let w = 0.03 * i as f64 / 10.0;
        let l = damping(w, 0.05, 0.03);
        assert!(l >= last, "w = {w}: {l} < {last}");
        last = l;
    }
    assert_eq!(damping(0.03, 0.05, 0.03), 0.0);
    assert_relative_eq!(damping(0.0, 0.05, 0.03), 0.05);
    // At the stretched-out arm the pose task is damped, at neutral it is not.
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    let clik = Clik::new(
        chain.clone(),
        config(ClikMethod::DampedLeastSquares, ClikTask::Pose),
    );
    let far = Translation3::new(0.3, 0.3, 0.0) * chain.fk(&[0.0; 7]);
    let s = clik.step(&[0.0; 7], &far, 0.001);
    assert!(s.damping > 0.0 && s.qd_rad_s.iter().all(|v| v.is_finite()));
    assert_eq!(
        clik.step(&NEUTRAL_POSE_RAD, &chain.fk(&NEUTRAL_POSE_RAD), 0.001)
            .damping,
        0.0
    );
}

#[test]
fn null_space_pulls_joints_away_from_limits_without_moving_the_hand() {
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    let cfg = ClikConfig {
        null_space_gain_rad_s: 1.0,
        ..config(ClikMethod::DampedLeastSquares, ClikTask::Pose)
    };
    let clik = Clik::new(chain.clone(), cfg);
    let mut q0 = NEUTRAL_POSE_RAD;
    q0[2] = 2.8; // e0 near its upper limit
    let target = chain.fk(&q0);
    let (q, _, _) = run(&clik, q0, &target, 2000);
    assert!(q[2] < 2.6, "e0 stayed at {}", q[2]);
    let p = (chain.fk(&q).translation.vector - target.translation.vector).norm();
    assert!(p < 1e-3, "hand moved {p} m");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn clik_never_leaves_joint_or_velocity_limits(
        q in baxter_q(),
        goal in baxter_q(),
        far in proptest::array::uniform3(-2.0f64..2.0),
        ratio in 0.05f64..=1.0,
        pose in any::<bool>(),
        transpose in any::<bool>(),
    ) {
        let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
        let cfg = ClikConfig {
            method: if transpose { ClikMethod::JacobianTranspose } else { ClikMethod::DampedLeastSquares },
            task: if pose { ClikTask::Pose } else { ClikTask::Position },
            speed_ratio: ratio,
            gain_position_per_s: 200.0,
            ..ClikConfig::default()
        };
        let clik = Clik::new(chain.clone(), cfg);
        // Targets anywhere, reachable or not.
        let target = Translation3::from(Vector3::from(far)) * chain.fk(&goal);
        let mut qc = q;
        for _ in 0..20 {
            let s = clik.step(&qc, &target, 0.01);
            for i in 0..7 {
                prop_assert!(s.q_rad[i] >= LOWER_LIMITS_RAD[i] && s.q_rad[i] <= UPPER_LIMITS_RAD[i]);
                prop_assert!(s.qd_rad_s[i].abs() <= VELOCITY_LIMITS_RAD_S[i] * ratio * (1.0 + 1e-9));
            }
            qc = s.q_rad;
        }
    }

    #[test]
    fn workspace_mapping_inverts(p in proptest::array::uniform3(-300.0f64..300.0)) {
        let m = WorkspaceMapping::paper_left();
        let pm = Point3::from(Vector3::from(p));
        let back = m.slave_to_master(&m.master_to_slave(&pm));
        prop_assert!((back - pm).norm() < 1e-9);
        let v = Vector3::from(p);
        prop_assert!((m.vector_slave_to_master(&m.vector_master_to_slave(&v)) - v).norm() < 1e-9);
    }

    #[test]
    fn force_points_toward_the_slave_and_is_clamped(
        xs in proptest::array::uniform3(-1.0f64..1.0),
        xd in proptest::array::uniform3(-1.0f64..1.0),
    ) {
        let law = ForceLaw::new(50.0, 3.0).unwrap();
        let (xs, xd) = (Point3::from(Vector3::from(xs)), Point3::from(Vector3::from(xd)));
        let f = law.force(&xs, &xd);
        prop_assert!(f.norm() <= 3.0 + 1e-12);
        let e = xs - xd;
        if e.norm() > 1e-9 {
            prop_assert!(f.dot(&e) > 0.0);
            prop_assert!((f.normalize() - e.normalize()).norm() < 1e-9);
        }
        if 50.0 * e.norm() < 3.0 {
            prop_assert!((f - e * 50.0).norm() < 1e-12);
        }
    }

    #[test]
    fn joint_mapping_stays_within_limits_and_holds_e0(q in proptest::array::uniform6(-4.0f64..4.0)) {
        let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
        let out = JointMapping::default().map(&q, &chain);
        prop_assert!(chain.within_limits(&out));
        prop_assert_eq!(out[2], 0.0);
    }
}

#[test]
fn force_law_numbers_and_frames() {
    let law = ForceLaw {
        k_f_n_per_m: 40.0,
        max_force_n: 2.0,
    };
    let f = law.force(&Point3::new(0.51, 0.0, 0.0), &Point3::new(0.5, 0.0, 0.0));
    assert_relative_eq!(f, Vector3::new(0.4, 0.0, 0.0), epsilon = 1e-12);
    let clamped = law.force(&Point3::new(1.0, 0.0, 0.0), &Point3::origin());
    assert_relative_eq!(clamped.norm(), 2.0, epsilon = 1e-12);
    assert_eq!(
        law.force(&Point3::new(f64::NAN, 0.0, 0.0), &Point3::origin()),
        Vector3::zeros()
    );
    // In the master frame the slave's +x (yawed 45° by the mapping) comes back rotated by −45°.
    let m = WorkspaceMapping::paper_left();
    let fm = law.force_in_master(&Point3::new(0.01, 0.01, 0.0), &Point3::origin(), &m);
    assert_relative_eq!(fm.y, 0.0, epsilon = 1e-12);
    assert!(fm.x > 0.0);
    // And in the device frame Baxter's x is the device's z (toward the operator).
    let fd = law.force_in_device(&Point3::new(0.01, 0.01, 0.0), &Point3::origin(), &m);
    assert!(fd.z > 0.0 && fd.x.abs() < 1e-12 && fd.y.abs() < 1e-12);
    assert!(ForceLaw::new(-1.0, 2.0).is_err());
    assert!(ForceLaw::new(1.0, f64::NAN).is_err());
}

#[test]
fn paper_mapping_numbers() {
    let m = WorkspaceMapping::paper_left();
    // The master origin maps to Rz(π/4)·T.
    let p = m.master_to_slave(&Point3::origin());
    let c = core::f64::consts::FRAC_1_SQRT_2;
    assert_relative_eq!(
        p,
        Point3::new(c * (0.701 - 0.210), c * (0.701 + 0.210), 0.129),
        epsilon = 1e-12
    );
    // 10 mm of master motion along x is 41 mm of slave motion, yawed 45°.
    let v = m.vector_master_to_slave(&Vector3::new(10.0, 0.0, 0.0));
    assert_relative_eq!(v, Vector3::new(0.041 * c, 0.041 * c, 0.0), epsilon = 1e-12);
    let mut bad = m;
    bad.scale_m_per_mm.y = 0.0;
    assert!(bad.validate().is_err());
}

#[test]
fn direct_mapping_keeps_the_arm_shape() {
    // The Omni's upper arm and forearm, and Baxter's, point the same way (in their own
    // vertical planes) after the default joint mapping.
    let omni = omni_chain();
    let baxter = baxter_arm(Side::Left, BaxterLengths::Paper);
    let map = JointMapping::default();
    for (q2, q3) in [(0.3, 0.2), (0.8, -0.4), (0.5, 0.9), (1.2, 0.0)] {
        let qo = [0.0, q2, q3, 0.0, 0.0, 0.0];
        let qb = map.map(&qo, &baxter);
        let of = omni.frames(&qo);
        let bf = baxter.frames(&qb);
        let r = teleop_kinematics::frames::omni_to_baxter();
        // Omni: shoulder = origin, elbow = frame 2, wrist = frame 4 (device → Baxter axes).
        let o_upper = r * (of[1].translation.vector - omni.base.translation.vector);
        let o_fore = r * (of[3].translation.vector - of[1].translation.vector);
        // Baxter, seen in its mount's axes: shoulder = frame 1, elbow = frame 3, wrist = frame 5.
        let inv = baxter.base.rotation.inverse();
        let b_upper = inv * (bf[2].translation.vector - bf[0].translation.vector);
        let b_fore = inv * (bf[4].translation.vector - bf[2].translation.vector);
        let angle = |v: Vector3<f64>| v.z.atan2(v.x);
        assert!(
            (angle(o_upper) - angle(b_upper)).abs() < 0.25,
            "upper arm {q2} {q3}: {o_upper} vs {b_upper}"
        );
        assert!(
            (angle(o_fore) - angle(b_fore)).abs() < 0.25,
            "forearm {q2} {q3}: {o_fore} vs {b_fore}"
        );
    }
}

#[test]
fn rotation_offsets_change_nothing_in_position_tasks() {
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    let clik = Clik::new(chain.clone(), ClikConfig::default());
    let p = chain.fk(&NEUTRAL_POSE_RAD);
    let turned = Isometry3::from_parts(
        p.translation,
        UnitQuaternion::from_euler_angles(1.0, 0.0, 0.0) * p.rotation,
    );
    let a = clik.step(&NEUTRAL_POSE_RAD, &p, 0.001);
    let b = clik.step(&NEUTRAL_POSE_RAD, &turned, 0.001);
    assert_eq!(a.q_rad, b.q_rad);
}
