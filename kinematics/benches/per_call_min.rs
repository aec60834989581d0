//! Per-call cost as the best batch mean: on a shared machine other processes only ever add
//! time, so the fastest of many short batches estimates the undisturbed cost (criterion's
//! mean, in `benches/kinematics.rs`, includes the interference).
//!
//! `cargo bench -p teleop-kinematics --bench per_call_min`

use std::hint::black_box;
use std::time::Instant;

use nalgebra::{Point3, Translation3};
use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side, NEUTRAL_POSE_RAD};
use teleop_kinematics::clik::{Clik, ClikConfig, ClikMethod, ClikTask};
use teleop_kinematics::force::ForceLaw;

fn best_ns(mut f: impl FnMut()) -> f64 {
    const BATCH: u32 = 2_000;
    let mut best = f64::INFINITY;
    for _ in 0..400 {
        let t = Instant::now();
        for _ in 0..BATCH {
            f();
        }
        best = best.min(t.elapsed().as_secs_f64() * 1e9 / f64::from(BATCH));
    }
    best
}

fn main() {
    let arm = baxter_arm(Side::Left, BaxterLengths::Paper);
    let q = [0.3, -0.4, 0.2, 1.1, -0.3, 0.9, 0.4];
    let target = Translation3::new(0.02, -0.01, 0.03) * arm.fk(&NEUTRAL_POSE_RAD);
    let mut rows = vec![
        (
            "baxter fk",
            best_ns(|| {
                black_box(arm.fk(black_box(&q)));
            }),
        ),
        (
            "baxter fk + jacobian",
            best_ns(|| {
                black_box(arm.fk_and_jacobian(black_box(&q)));
            }),
        ),
        (
            "baxter fk + jacobian (frame pose)",
            best_ns(|| {
                black_box(arm.fk_frame_and_jacobian(black_box(&q)));
            }),
        ),
    ];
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
        rows.push((
            name,
            best_ns(|| {
                black_box(clik.step(black_box(&NEUTRAL_POSE_RAD), black_box(&target), 0.001));
            }),
        ));
    }
    let law = ForceLaw {
        k_f_n_per_m: 50.0,
        max_force_n: 2.0,
    };
    let (xs, xd) = (Point3::new(0.6, 0.7, 0.1), Point3::new(0.62, 0.69, 0.12));
    rows.push((
        "force law (slave frame)",
        best_ns(|| {
            black_box(law.force(black_box(&xs), black_box(&xd)));
        }),
    ));
    println!("{:<36} {:>10}", "operation", "best ns");
    for (name, ns) in rows {
        println!("{name:<36} {ns:>10.1}");
    }
}
