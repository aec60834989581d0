//! `kin ik-bench`: the IK benchmark on TRAC-IK's protocol (random joints, FK targets, mid
//! seed, 1e-5, 5 ms), counting late and refused solves as failures.

use std::time::Duration;

use anyhow::bail;
use serde::Serialize;
use teleop_kinematics::baxter::Side;

use super::common::{arm, Lengths};
use crate::cli::side::side_parser;
use crate::ik_bench::{self, IkBenchConfig};

/// `kin ik-bench` arguments.
#[derive(Debug, clap::Args)]
pub struct IkBenchArgs {
    /// Baxter arm.
    #[arg(long, value_parser = side_parser(), default_value = "left")]
    pub side: Side,
    /// Baxter link lengths.
    #[arg(long, value_enum, default_value = "paper")]
    pub lengths: Lengths,
    /// Random joint vectors.
    #[arg(long, default_value_t = 10_000)]
    pub samples: usize,
    /// Pose tolerance (m and rad).
    #[arg(long, default_value_t = 1e-5)]
    pub tolerance: f64,
    /// Timeout per solve, milliseconds.
    #[arg(long, default_value_t = 5.0)]
    pub timeout_ms: f64,
    /// Seed of the joint vectors.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
}

/// What `kin ik-bench` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IkBenchOut {
    /// Arm.
    pub side: Side,
    /// Lengths.
    pub lengths: Lengths,
    /// Samples.
    pub samples: usize,
    /// Successes.
    pub successes: usize,
    /// Solves that reached the tolerance after the timeout (failures).
    pub late: usize,
    /// Solves whose answer failed the FK and limits check (failures).
    pub refused: usize,
    /// Success rate, 0–1.
    pub success_rate: f64,
    /// Mean time, failures at the timeout, milliseconds.
    pub mean_ms: f64,
    /// Median, milliseconds.
    pub median_ms: f64,
    /// 99th percentile, milliseconds.
    pub p99_ms: f64,
    /// Mean iterations.
    pub mean_iterations: f64,
    /// Tolerance.
    pub tolerance: f64,
    /// Timeout, milliseconds.
    pub timeout_ms: f64,
}

/// `kin ik-bench`.
pub fn ik_bench(args: &IkBenchArgs) -> anyhow::Result<IkBenchOut> {
    if args.samples == 0 {
        bail!("--samples must be at least 1");
    }
    if !(args.tolerance.is_finite() && args.tolerance > 0.0) {
        bail!(
            "--tolerance must be a positive number, got {}",
            args.tolerance
        );
    }
    if !(args.timeout_ms.is_finite() && args.timeout_ms > 0.0) {
        bail!(
            "--timeout-ms must be a positive number, got {}",
            args.timeout_ms
        );
    }
    let r = ik_bench::run(
        &arm(args.side, args.lengths),
        &IkBenchConfig {
            samples: args.samples,
            tolerance: args.tolerance,
            timeout: Duration::from_secs_f64(args.timeout_ms / 1000.0),
            seed: args.seed,
            ..IkBenchConfig::default()
        },
    );
    Ok(IkBenchOut {
        side: args.side,
        lengths: args.lengths,
        samples: r.samples,
        successes: r.successes,
        late: r.late,
        refused: r.refused,
        success_rate: r.success_rate,
        mean_ms: r.mean_s * 1e3,
        median_ms: r.median_s * 1e3,
        p99_ms: r.p99_s * 1e3,
        mean_iterations: r.mean_iterations,
        tolerance: r.tolerance,
        timeout_ms: r.timeout_s * 1e3,
    })
}

/// Text of a report of `kin ik-bench`.
pub fn text_ik_bench(r: &IkBenchOut) -> String {
    format!(
        "IK benchmark (TRAC-IK protocol): Baxter {:?} arm, {:?} lengths\n\
         samples      {}\n\
         tolerance    {:e} (m and rad, full pose)\n\
         timeout      {} ms\n\
         success      {:.2} % ({} of {}; checked by FK and the joint limits, within the timeout)\n\
         failures     {} converged only after the timeout, {} refused by the check\n\
         mean         {:.4} ms (failures counted at the timeout)\n\
         median       {:.4} ms\n\
         p99          {:.4} ms\n\
         iterations   {:.1} mean\n\
         reference    TRAC-IK 99.83 % / 0.37 ms, KDL 61.43 % / 2.15 ms (published, their hardware)\n{}",
        r.side,
        r.lengths,
        r.samples,
        r.tolerance,
        r.timeout_ms,
        100.0 * r.success_rate,
        r.successes,
        r.samples,
        r.late,
        r.refused,
        r.mean_ms,
        r.median_ms,
        r.p99_ms,
        r.mean_iterations,
        if cfg!(debug_assertions) {
            "note         a debug build of teleop-lab: time figures need `cargo run --release`\n"
        } else {
            ""
        }
    )
}
