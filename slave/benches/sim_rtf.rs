//! Simulator speed: one 1 ms physics step of the Baxter arm (PD motors, gravity
//! compensation, the default table scene) and of the kinematic arm. The real-time factor
//! is 1 ms divided by the time per step (printed at the end as simulated s per wall s).

use std::time::Instant;

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use teleop_slave::arm::kinematic::{KinematicArm, KinematicConfig};
use teleop_slave::arm::model::{ArmModel, NEUTRAL_Q_RAD};
use teleop_slave::arm::sim::{Scene, SimArm, SimConfig};
use teleop_slave::arm::{Arm, JOINTS};

fn moving_sim(scene: Scene) -> SimArm {
    let mut arm = SimArm::new(
        &ArmModel::baxter(),
        SimConfig {
            scene,
            ..SimConfig::default()
        },
    )
    .unwrap();
    let mut q = NEUTRAL_Q_RAD;
    q[0] += 0.3;
    q[3] += 0.2;
    arm.command_positions(&q).unwrap();
    arm
}

fn bench(c: &mut Criterion) {
    let mut arm = moving_sim(Scene::default());
    c.bench_function("sim_step_1ms_table_scene", |b| {
        b.iter(|| black_box(&mut arm).step())
    });
    let mut arm = moving_sim(Scene::empty());
    c.bench_function("sim_step_1ms_free_space", |b| {
        b.iter(|| black_box(&mut arm).step())
    });
    let mut kin = KinematicArm::new(ArmModel::baxter(), KinematicConfig::default()).unwrap();
    kin.command_positions(&[0.3; JOINTS]).unwrap();
    c.bench_function("kinematic_step_1ms", |b| {
        b.iter(|| black_box(&mut kin).step())
    });

    // Real-time factor over 10 simulated seconds with a moving target.
    let mut arm = moving_sim(Scene::default());
    let start = Instant::now();
    for k in 0..10_000u64 {
        if k % 2 == 0 {
            let a = (k as f64 * 0.002).sin() * 0.3;
            let q: [f64; JOINTS] =
                std::array::from_fn(|i| NEUTRAL_Q_RAD[i] + if i == 0 || i == 3 { a } else { 0.0 });
            arm.command_positions(&q).unwrap();
        }
        arm.step();
    }
    let wall = start.elapsed().as_secs_f64();
    println!(
        "sim real-time factor: {:.1} simulated s per wall s (10 s simulated in {:.3} s)",
        10.0 / wall,
        wall
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
