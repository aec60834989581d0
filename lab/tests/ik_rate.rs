//! The IK figures of docs/results.md (TRAC-IK's protocol: 100.00 % of 10,000 poses, 0.031 ms
//! mean, `cargo bench -p teleop-lab --bench ik_protocol`) as checks that fail on a 2×
//! regression, on a shared and noisy machine:
//!
//! - the success rate and the mean iterations per solve are counts on a fixed set of poses
//!   (seeded), not timings, with a timeout long enough never to cut a solve;
//! - the solve time is a ratio within one run: against a fixed reference computation, FK and
//!   Jacobian of the same chain (what each iteration does besides its 6×7 solve), each the
//!   fastest of several interleaved rounds, so that other processes (which only ever add
//!   time) and the build's optimisation level cancel out as much as they can.

use std::hint::black_box;
use std::time::{Duration, Instant};

use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
use teleop_kinematics::ik::{IkConfig, IkSolver};
use teleop_kinematics::workspace::sample_joints;
use teleop_lab::ik_bench::{run, IkBenchConfig};

#[test]
fn the_ik_solves_every_pose_in_as_many_iterations_as_measured() {
    let arm = baxter_arm(Side::Left, BaxterLengths::Urdf);
    let r = run(
        &arm,
        &IkBenchConfig {
            samples: 2_000,
            // Long enough never to cut a solve, even in a debug build on a loaded machine:
            // the rate counted is the solver's, not the machine's.
            timeout: Duration::from_secs(2),
            ..IkBenchConfig::default()
        },
    );
    eprintln!(
        "{} of {} solved, {:.2} iterations a solve on average",
        r.successes, r.samples, r.mean_iterations
    );
    // Measured: all 2,000 (100.00 % of 10,000 in the benchmark); twice our failures (none)
    // is still none, so the bound is the benchmark's target, 99.9 % (TRAC-IK's: 99.83 %).
    assert!(r.success_rate >= 0.999, "{:?}", r);
    // Measured: 27.76 iterations on average (deterministic: the poses and the seed are
    // fixed); 2× is 55.
    assert!(r.mean_iterations <= 55.0, "{:?}", r);
}

#[test]
fn an_ik_solve_costs_as_many_fk_and_jacobians_as_measured() {
    let arm = baxter_arm(Side::Left, BaxterLengths::Urdf);
    let solver = IkSolver::new(
        arm.clone(),
        IkConfig {
            position_tolerance_m: 1e-5,
            orientation_tolerance_rad: 1e-5,
            ..IkConfig::default()
        },
    );
    // Short rounds (about 1 ms each), many of them: a burst of another process spoils a
    // few, and the fastest of 40 is the undisturbed cost.
    let poses: Vec<_> = sample_joints(&arm, 40, 7)
        .iter()
        .map(|q| arm.fk(q))
        .collect();
    let joints = sample_joints(&arm, 40, 8);
    let seed = arm.mid_limits();
    let mut ik_s = f64::INFINITY;
    let mut reference_s = f64::INFINITY;
    // Interleaved rounds, the fastest of each kept.
    for _ in 0..40 {
        let t = Instant::now();
        for p in &poses {
            let s = solver
                .solve(black_box(p), &seed, Duration::from_secs(2))
                .expect("a reachable pose");
            black_box(s);
        }
        ik_s = ik_s.min(t.elapsed().as_secs_f64() / poses.len() as f64);
        let t = Instant::now();
        for _ in 0..10 {
            for q in &joints {
                black_box(arm.fk_and_jacobian(black_box(q)));
            }
        }
        reference_s = reference_s.min(t.elapsed().as_secs_f64() / (10 * joints.len()) as f64);
    }
    let ratio = ik_s / reference_s;
    eprintln!(
        "an IK solve {:.1} µs, an FK and Jacobian {:.3} µs: a solve costs {ratio:.1} of them",
        ik_s * 1e6,
        reference_s * 1e6
    );
    // Measured: 80.1 to 80.7 FK-and-Jacobians a solve in five runs (28 iterations of about
    // three each); 2× is 160. (The test profile builds the kinematics crate and nalgebra
    // optimised, as a release does.)
    assert!(ratio <= 160.0, "a solve costs {ratio:.1} FK and Jacobians");
}
