#![allow(clippy::needless_range_loop)]
//! Physics simulator behaviour: PD step response, gravity with the motors off, contact with
//! the table, determinism. Simulated time is kept short because debug builds of the physics
//! engine run slower than real time.

use teleop_kinematics::baxter::Side;
use teleop_slave::arm::model::{ArmModel, NEUTRAL_Q_RAD};
use teleop_slave::arm::sim::scene::DEFAULT_TABLE_TOP_M;
use teleop_slave::arm::sim::{Scene, SimArm, SimConfig};
use teleop_slave::arm::{Arm, JOINTS};

fn sim(scene: Scene) -> SimArm {
    let config = SimConfig {
        scene,
        ..SimConfig::default()
    };
    SimArm::new(&ArmModel::baxter(), config).unwrap()
}

#[test]
fn holds_the_neutral_pose_against_gravity() {
    let mut arm = sim(Scene::empty());
    // Advanced tick by tick (one call may run at most `max_catch_up_steps` steps).
    for k in 1..=150 {
        arm.advance(k * 2_000_000);
    }
    let s = arm.state().unwrap();
    assert_eq!(s.stamp_ns, 300_000_000);
    assert_eq!(arm.dropped_ns(), 0);
    for i in 0..JOINTS {
        assert!(
            (s.q_rad[i] - NEUTRAL_Q_RAD[i]).abs() < 1e-4,
            "joint {i}: {:?}",
            s.q_rad
        );
        assert!(s.qd_rad_s[i].abs() < 1e-3);
    }
    // The true end-effector pose is the model's forward kinematics.
    let expected = ArmModel::baxter().link_poses(Side::Left, &s.q_rad).1;
    let ee = s.ee_pose.unwrap();
    assert!((ee.translation.vector - expected.translation.vector).norm() < 1e-6);
}

/// Documented settling time of the PD motors: a 0.2 rad step on every joint at once settles
/// to within 2 % (0.004 rad) in 0.6 s and stays there.
#[test]
fn pd_step_response_settles_within_0_6_s() {
    let mut arm = sim(Scene::empty());
    let mut target = NEUTRAL_Q_RAD;
    for q in &mut target {
        *q += 0.2;
    }
    arm.command_positions(&target).unwrap();
    let mut max_overshoot = 0.0_f64;
    for k in 1..=800u64 {
        arm.step();
        let s = arm.state().unwrap();
        for i in 0..JOINTS {
            let e = s.q_rad[i] - target[i];
            max_overshoot = max_overshoot.max(e);
            if k >= 600 {
                assert!(e.abs() < 0.004, "joint {i} at {k} ms: error {e}");
            }
        }
    }
    // Well damped: overshoot below 15 % of the step.
    assert!(max_overshoot < 0.03, "overshoot {max_overshoot}");
}

#[test]
fn motors_off_the_arm_falls_under_gravity() {
    let mut arm = sim(Scene::empty());
    let z0 = arm.state().unwrap().ee_pose.unwrap().translation.z;
    arm.disable().unwrap();
    arm.step_n(400);
    let s = arm.state().unwrap();
    let z1 = s.ee_pose.unwrap().translation.z;
    assert!(z1 < z0 - 0.2, "end effector only dropped from {z0} to {z1}");
    // The shoulder pitch moved down (positive s1 lowers the arm).
    assert!(s.q_rad[1] > NEUTRAL_Q_RAD[1] + 0.3, "{:?}", s.q_rad);
    assert!(arm.command_positions(&NEUTRAL_Q_RAD).is_err());
}

#[test]
fn the_table_stops_the_end_effector_at_its_surface() {
    let model = ArmModel::baxter();
    // Find a shoulder pitch that would put the end effector 8 cm below the table top.
    let goal_z = DEFAULT_TABLE_TOP_M - 0.08;
    let mut target = NEUTRAL_Q_RAD;
    while model.link_poses(Side::Left, &target).1.translation.z > goal_z {
        target[1] += 0.005;
    }
    let mut arm = sim(Scene::default());
    arm.step_n(20);
    assert!(
        !arm.in_contact(),
        "the neutral pose must be clear of the table"
    );
    // Ramp the target down over 0.4 s, then hold it for 0.4 s.
    for k in 1..=800u64 {
        let a = (k as f64 / 400.0).min(1.0);
        let q: [f64; JOINTS] =
            std::array::from_fn(|i| NEUTRAL_Q_RAD[i] + a * (target[i] - NEUTRAL_Q_RAD[i]));
        arm.command_positions(&q).unwrap();
        arm.step();
    }
    let s = arm.state().unwrap();
    let z = s.ee_pose.unwrap().translation.z;
    assert!(arm.in_contact());
    assert!(
        z > DEFAULT_TABLE_TOP_M - 0.01 && z < DEFAULT_TABLE_TOP_M + 0.05,
        "end effector at z = {z}"
    );
    // The motors push but the arm does not reach its target: that gap is the tracking error.
    assert!(
        target[1] - s.q_rad[1] > 0.03,
        "{} vs {}",
        s.q_rad[1],
        target[1]
    );
}

#[test]
fn same_inputs_give_bit_identical_trajectories() {
    let run = || {
        let mut arm = sim(Scene::default());
        let mut target = NEUTRAL_Q_RAD;
        target[0] += 0.3;
        arm.command_positions(&target).unwrap();
        arm.advance(150_000_000);
        arm.state().unwrap()
    };
    assert_eq!(run(), run());
}

#[test]
fn shipped_scene_files_load_and_table_matches_the_default() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let scene = Scene::from_toml(&std::fs::read_to_string(&path).unwrap())
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        SimArm::new(
            &ArmModel::baxter(),
            SimConfig {
                scene: scene.clone(),
                ..SimConfig::default()
            },
        )
        .unwrap();
        if path.ends_with("table.toml") {
            assert_eq!(scene, Scene::default());
        }
        n += 1;
    }
    assert!(n >= 2);
}

#[test]
fn example_config_validates() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/slave.example.toml");
    let raw = teleop_slave::config::RawConfig::from_file(std::path::Path::new(path)).unwrap();
    raw.validate(Side::Left).unwrap();
    raw.validate(Side::Right).unwrap();
}

#[test]
fn model_forward_kinematics_matches_the_dh_chain() {
    use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
    let model = ArmModel::baxter();
    for (side, kside) in [(Side::Left, Side::Left), (Side::Right, Side::Right)] {
        let chain = baxter_arm(kside, BaxterLengths::Urdf);
        for k in 0..50 {
            let q: [f64; JOINTS] = std::array::from_fn(|i| {
                let j = &model.joints[i];
                let t = ((k * 7 + i * 13) % 17) as f64 / 16.0;
                j.lower_rad + t * (j.upper_rad - j.lower_rad)
            });
            let a = model.link_poses(side, &q).1;
            let b = chain.fk(&q);
            assert!(
                (a.translation.vector - b.translation.vector).norm() < 1e-6,
                "{side:?} {q:?}"
            );
            assert!(a.rotation.angle_to(&b.rotation) < 1e-6);
        }
    }
}
