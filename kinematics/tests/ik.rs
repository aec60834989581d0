//! The IK solver: random reachable poses, the position task, unreachable targets, bad input.

use nalgebra::{Isometry3, Translation3};
use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side, NEUTRAL_POSE_RAD};
use teleop_kinematics::ik::{IkConfig, IkError, IkSolver};
use teleop_kinematics::workspace::sample_joints;

#[test]
fn solves_random_reachable_poses_from_the_mid_seed() {
    for lengths in [BaxterLengths::Paper, BaxterLengths::Urdf] {
        let chain = baxter_arm(Side::Left, lengths);
        let solver = IkSolver::try_new(chain.clone(), IkConfig::default()).unwrap();
        let seed = chain.mid_limits();
        for q in sample_joints(&chain, 200, 7) {
            let target = chain.fk(&q);
            let mut budget = 20_000;
            let s = solver
                .solve_with(&target, &seed, || {
                    budget -= 1;
                    budget == 0
                })
                .unwrap_or_else(|e| panic!("{q:?}: {e}"));
            assert!(chain.within_limits(&s.q_rad));
            let got = chain.fk(&s.q_rad);
            assert!((got.translation.vector - target.translation.vector).norm() <= 1e-5);
            assert!(got.rotation.angle_to(&target.rotation) <= 1e-5);
            assert!(s.position_error_m <= 1e-5 && s.orientation_error_rad <= 1e-5);
        }
    }
}

#[test]
fn position_task_ignores_orientation() {
    let chain = baxter_arm(Side::Right, BaxterLengths::Paper);
    let solver = IkSolver::new(chain.clone(), IkConfig::position(1e-3));
    let p = chain.fk(&[-0.4, -0.2, 0.3, 1.2, 0.1, 0.4, 0.0]).translation;
    let target = Isometry3::from_parts(p, nalgebra::UnitQuaternion::identity());
    let s = solver
        .solve(
            &target,
            &NEUTRAL_POSE_RAD,
            std::time::Duration::from_millis(200),
        )
        .unwrap();
    assert!((chain.fk(&s.q_rad).translation.vector - p.vector).norm() <= 1e-3);
}

#[test]
fn unreachable_targets_end_at_the_deadline_with_the_best_answer() {
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    let solver = IkSolver::new(
        chain.clone(),
        IkConfig {
            max_iterations: 500,
            ..IkConfig::default()
        },
    );
    let far = Translation3::new(3.0, 0.0, 0.0) * chain.fk(&NEUTRAL_POSE_RAD);
    match solver.solve_with(&far, &NEUTRAL_POSE_RAD, || false) {
        Err(IkError::NotConverged {
            iterations,
            position_error_m,
            ..
        }) => {
            assert_eq!(iterations, 500);
            // The best reach is still close to the target's distance minus the arm's length.
            assert!(
                position_error_m > 1.0 && position_error_m < 3.0,
                "{position_error_m}"
            );
        }
        other => panic!("{other:?}"),
    }
    let best = solver
        .solve_best(&far, &NEUTRAL_POSE_RAD, || false)
        .unwrap();
    assert!(!best.converged && chain.within_limits(&best.q_rad));
    // The deadline is honoured.
    let mut calls = 0;
    let r = solver.solve_with(&far, &NEUTRAL_POSE_RAD, || {
        calls += 1;
        calls > 10
    });
    assert!(
        matches!(r, Err(IkError::NotConverged { iterations: 10, .. })),
        "{r:?}"
    );
}

#[test]
fn bad_input_is_refused() {
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    let solver = IkSolver::new(chain.clone(), IkConfig::default());
    let t = Translation3::new(f64::NAN, 0.0, 0.0) * chain.fk(&NEUTRAL_POSE_RAD);
    assert!(matches!(
        solver.solve_with(&t, &NEUTRAL_POSE_RAD, || false),
        Err(IkError::Invalid(_))
    ));
    let mut seed = NEUTRAL_POSE_RAD;
    seed[0] = f64::INFINITY;
    let e = solver
        .solve_with(&chain.fk(&NEUTRAL_POSE_RAD), &seed, || false)
        .unwrap_err();
    assert!(e.to_string().contains("seed_rad"), "{e}");
    assert!(IkSolver::try_new(
        chain,
        IkConfig {
            position_tolerance_m: 0.0,
            ..IkConfig::default()
        }
    )
    .is_err());
}

#[test]
fn solves_are_reproducible() {
    let chain = baxter_arm(Side::Left, BaxterLengths::Paper);
    let solver = IkSolver::new(chain.clone(), IkConfig::default());
    let target = chain.fk(&[1.2, 0.5, -2.5, 2.4, 2.9, -1.4, 2.0]);
    let a = solver
        .solve_with(&target, &chain.mid_limits(), || false)
        .unwrap();
    let b = solver
        .solve_with(&target, &chain.mid_limits(), || false)
        .unwrap();
    assert_eq!(a, b);
}
