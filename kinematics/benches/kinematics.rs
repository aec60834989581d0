//! Per-call costs of the kinematics: what the 1 kHz loops and the engage path pay.
//!
//! `cargo bench -p teleop-kinematics --bench kinematics`

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Point3, Translation3};
use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side, NEUTRAL_POSE_RAD};
use teleop_kinematics::clik::{Clik, ClikConfig, ClikMethod, ClikTask};
use teleop_kinematics::force::ForceLaw;
use teleop_kinematics::ik::{IkConfig, IkSolver};
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::omni::omni_chain;
use teleop_kinematics::workspace::{monte_carlo, sample_joints, DEFAULT_SAMPLES};

fn fk(c: &mut Criterion) {
    let arm = baxter_arm(Side::Left, BaxterLengths::Paper);
    let q = [0.3, -0.4, 0.2, 1.1, -0.3, 0.9, 0.4];
    c.bench_function("baxter fk", |b| b.iter(|| arm.fk(black_box(&q))));
    c.bench_function("baxter fk + jacobian", |b| {
        b.iter(|| arm.fk_and_jacobian(black_box(&q)))
    });
    c.bench_function("baxter fk + jacobian (frame pose)", |b| {
        b.iter(|| arm.fk_frame_and_jacobian(black_box(&q)))
    });
    // Baseline arm: the textbook product of 4×4 link transforms.
    c.bench_function("baxter fk (baseline: product of link isometries)", |b| {
        b.iter(|| {
            let q = black_box(&q);
            let mut t = arm.base;
            for (j, &qi) in arm.joints.iter().zip(q.iter()) {
                t *= j.transform(qi);
            }
            t * arm.tool
        })
    });
}

fn clik(c: &mut Criterion) {
    let arm = baxter_arm(Side::Left, BaxterLengths::Paper);
    let target = Translation3::new(0.02, -0.01, 0.03) * arm.fk(&NEUTRAL_POSE_RAD);
    for (name, method, task) in [
        (
            "clik step dls position",
            ClikMethod::DampedLeastSquares,
            ClikTask::Position,
        ),
        (
            "clik step dls pose",
            ClikMethod::DampedLeastSquares,
            ClikTask::Pose,
        ),
        (
            "clik step transpose position",
            ClikMethod::JacobianTranspose,
            ClikTask::Position,
        ),
    ] {
        let clik = Clik::new(
            arm.clone(),
            ClikConfig {
                method,
                task,
                ..ClikConfig::default()
            },
        );
        c.bench_function(name, |b| {
            b.iter(|| clik.step(black_box(&NEUTRAL_POSE_RAD), black_box(&target), 0.001))
        });
    }
}

fn ik(c: &mut Criterion) {
    let arm = baxter_arm(Side::Left, BaxterLengths::Paper);
    let solver = IkSolver::new(arm.clone(), IkConfig::default());
    let seed = arm.mid_limits();
    // A fixed set of reachable poses, solved in turn from the mid-range seed.
    let targets: Vec<_> = sample_joints(&arm, 64, 99)
        .iter()
        .map(|q| arm.fk(q))
        .collect();
    let mut i = 0;
    c.bench_function("ik solve full pose 1e-5 (mean over 64 random poses)", |b| {
        b.iter(|| {
            i = (i + 1) % targets.len();
            solver.solve(black_box(&targets[i]), &seed, Duration::from_millis(5))
        })
    });
}

fn workspace(c: &mut Criterion) {
    let arm = baxter_arm(Side::Left, BaxterLengths::Paper);
    let omni = omni_chain();
    c.bench_function("monte carlo workspace baxter 8000", |b| {
        b.iter(|| monte_carlo(&arm, DEFAULT_SAMPLES, black_box(1)))
    });
    c.bench_function("monte carlo workspace omni 8000", |b| {
        b.iter(|| monte_carlo(&omni, DEFAULT_SAMPLES, black_box(1)))
    });
}

fn force(c: &mut Criterion) {
    let law = ForceLaw {
        k_f_n_per_m: 50.0,
        max_force_n: 2.0,
    };
    let m = WorkspaceMapping::paper_left();
    let xs = Point3::new(0.6, 0.7, 0.1);
    let xd = Point3::new(0.62, 0.69, 0.12);
    c.bench_function("force law (slave frame)", |b| {
        b.iter(|| law.force(black_box(&xs), black_box(&xd)))
    });
    c.bench_function("force law (device frame)", |b| {
        b.iter(|| law.force_in_device(black_box(&xs), black_box(&xd), &m))
    });
}

criterion_group!(benches, fk, clik, ik, workspace, force);
criterion_main!(benches);
