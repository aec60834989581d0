//! `kin ik`: inverse kinematics of one pose of a Baxter arm, position only or full pose,
//! under a deadline.

use std::fmt::Write as _;
use std::time::Duration;

use anyhow::{bail, Context as _};
use serde::Serialize;
use teleop_kinematics::baxter::{self, Side};
use teleop_kinematics::ik::{IkConfig, IkSolver};
use teleop_kinematics::nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::common::{arm, finite_vec, text_pose, Lengths, PoseOut};
use crate::cli::side::side_parser;

/// `kin ik` arguments.
#[derive(Debug, clap::Args)]
pub struct IkArgs {
    /// Baxter arm.
    #[arg(long, value_parser = side_parser(), default_value = "left")]
    pub side: Side,
    /// Baxter link lengths.
    #[arg(long, value_enum, default_value = "paper")]
    pub lengths: Lengths,
    /// Target position in `base`, metres: x,y,z.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    pub position: Vec<f64>,
    /// Target orientation quaternion w,x,y,z; without it only the position is solved.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub quat: Option<Vec<f64>>,
    /// Seed joints, radians (default: Baxter's neutral pose).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub seed: Option<Vec<f64>>,
    /// Tolerance: metres for position, radians for orientation.
    #[arg(long, default_value_t = 1e-5)]
    pub tolerance: f64,
    /// Deadline, milliseconds.
    #[arg(long, default_value_t = 50.0)]
    pub timeout_ms: f64,
}

/// What `kin ik` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IkReport {
    /// Joint names.
    pub joints: Vec<&'static str>,
    /// Solution, radians.
    pub q_rad: Vec<f64>,
    /// Pose reached.
    pub pose: PoseOut,
    /// Position error, metres.
    pub position_error_m: f64,
    /// Orientation error, radians (0 for a position-only solve).
    pub orientation_error_rad: f64,
    /// Iterations used.
    pub iterations: u32,
    /// Random restarts used.
    pub restarts: u32,
}

/// `kin ik`.
pub fn ik(args: &IkArgs) -> anyhow::Result<IkReport> {
    let chain = arm(args.side, args.lengths);
    finite_vec("--position", &args.position, 3)?;
    let translation = Translation3::new(args.position[0], args.position[1], args.position[2]);
    let (rotation, config) = match &args.quat {
        Some(q) => {
            finite_vec("--quat", q, 4)?;
            let raw = Quaternion::new(q[0], q[1], q[2], q[3]);
            if raw.norm() < 1e-9 {
                bail!("--quat: the zero quaternion is not a rotation");
            }
            (
                UnitQuaternion::from_quaternion(raw),
                IkConfig {
                    position_tolerance_m: args.tolerance,
                    orientation_tolerance_rad: args.tolerance,
                    ..IkConfig::default()
                },
            )
        }
        None => (
            UnitQuaternion::identity(),
            IkConfig::position(args.tolerance),
        ),
    };
    let seed = match &args.seed {
        Some(s) => chain.check_joints(s).context("--seed")?,
        None => baxter::NEUTRAL_POSE_RAD,
    };
    if !(args.timeout_ms.is_finite() && args.timeout_ms > 0.0) {
        bail!(
            "--timeout-ms must be a positive number, got {}",
            args.timeout_ms
        );
    }
    let solver = IkSolver::try_new(chain.clone(), config).context("IK configuration")?;
    let target = Isometry3::from_parts(translation, rotation);
    let s = solver
        .solve(
            &target,
            &seed,
            Duration::from_secs_f64(args.timeout_ms / 1000.0),
        )
        .context("inverse kinematics")?;
    Ok(IkReport {
        joints: chain.names.to_vec(),
        q_rad: s.q_rad.to_vec(),
        pose: PoseOut::from(&chain.fk(&s.q_rad)),
        position_error_m: s.position_error_m,
        orientation_error_rad: s.orientation_error_rad,
        iterations: s.iterations,
        restarts: s.restarts,
    })
}

/// Text of a report of `kin ik`.
pub fn text_ik(r: &IkReport) -> String {
    let mut s = String::new();
    for (n, q) in r.joints.iter().zip(&r.q_rad) {
        let _ = writeln!(s, "{n:<14} {q:>10.6} rad");
    }
    text_pose(&mut s, &r.pose);
    let _ = writeln!(
        s,
        "error             {:.3e} m, {:.3e} rad ({} iterations, {} restarts)",
        r.position_error_m, r.orientation_error_rad, r.iterations, r.restarts
    );
    s
}
