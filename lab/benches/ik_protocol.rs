//! TRAC-IK's benchmark protocol on both Baxter models, printed as one table of the three
//! models (the same run as `teleop-lab kin ik-bench`, which does one model a call):
//!
//! `cargo bench -p teleop-lab --bench ik_protocol`
//!
//! Set `IK_BENCH_SAMPLES` to change the sample count (default 10 000).

use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
use teleop_lab::ik_bench::{run, IkBenchConfig};

fn main() {
    // `cargo bench` passes `--bench`; a filter argument selects nothing here.
    let samples = std::env::var("IK_BENCH_SAMPLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10_000);
    println!(
        "{:<22} {:>8} {:>10} {:>10} {:>10} {:>10} {:>8}",
        "model", "samples", "success", "mean ms", "median ms", "p99 ms", "iters"
    );
    for (name, side, lengths) in [
        ("left, Table II", Side::Left, BaxterLengths::Paper),
        ("left, URDF", Side::Left, BaxterLengths::Urdf),
        ("right, Table II", Side::Right, BaxterLengths::Paper),
    ] {
        let r = run(
            &baxter_arm(side, lengths),
            &IkBenchConfig {
                samples,
                ..IkBenchConfig::default()
            },
        );
        println!(
            "{:<22} {:>8} {:>9.2}% {:>10.4} {:>10.4} {:>10.4} {:>8.1}",
            name,
            r.samples,
            100.0 * r.success_rate,
            r.mean_s * 1e3,
            r.median_s * 1e3,
            r.p99_s * 1e3,
            r.mean_iterations
        );
    }
    println!("protocol: FK targets of uniform random joints, seed = mid-limits, full pose 1e-5 (m, rad), 5 ms timeout, failures counted at the timeout, one thread");
}
