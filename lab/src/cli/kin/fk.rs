//! `kin fk`: forward kinematics of one joint vector, of a Baxter arm or of the Omni (with the
//! stylus position after the frame alignment of equation 3, the mapping's input).

use std::fmt::Write as _;

use anyhow::Context as _;
use serde::Serialize;
use teleop_kinematics::baxter::Side;
use teleop_kinematics::frames;
use teleop_kinematics::omni::omni_chain;

use super::common::{arm, fmt_vec, text_pose, Lengths, Model, PoseOut};

/// `kin fk` arguments.
#[derive(Debug, clap::Args)]
pub struct FkArgs {
    /// Model.
    #[arg(long, value_enum, default_value = "baxter-left")]
    pub model: Model,
    /// Baxter link lengths.
    #[arg(long, value_enum, default_value = "paper")]
    pub lengths: Lengths,
    /// Joint angles, radians, comma separated (7 for Baxter, 6 for the Omni).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    pub q: Vec<f64>,
}

/// What `kin fk` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FkReport {
    /// Model.
    pub model: Model,
    /// Joint names.
    pub joints: Vec<&'static str>,
    /// Joint angles, radians.
    pub q_rad: Vec<f64>,
    /// Tool pose (Baxter: `base` frame; Omni: device frame).
    pub pose: PoseOut,
    /// Omni only: the stylus position after equation (3), millimetres (eq. 5's input).
    pub aligned_position_mm: Option<[f64; 3]>,
}

/// `kin fk`.
pub fn fk(args: &FkArgs) -> anyhow::Result<FkReport> {
    match args.model {
        Model::Omni => {
            let chain = omni_chain();
            let q = chain
                .check_joints(&args.q)
                .context("joint angles for the Omni (6: waist, shoulder, elbow, 3 gimbal)")?;
            let pose = chain.fk(&q);
            let a = frames::aligned_position_mm(&pose);
            Ok(FkReport {
                model: args.model,
                joints: chain.names.to_vec(),
                q_rad: q.to_vec(),
                pose: PoseOut::from(&pose),
                aligned_position_mm: Some([a.x, a.y, a.z]),
            })
        }
        Model::BaxterLeft | Model::BaxterRight => {
            let side = if args.model == Model::BaxterLeft {
                Side::Left
            } else {
                Side::Right
            };
            let chain = arm(side, args.lengths);
            let q = chain
                .check_joints(&args.q)
                .context("joint angles for a Baxter arm (7: s0 s1 e0 e1 w0 w1 w2)")?;
            Ok(FkReport {
                model: args.model,
                joints: chain.names.to_vec(),
                q_rad: q.to_vec(),
                pose: PoseOut::from(&chain.fk(&q)),
                aligned_position_mm: None,
            })
        }
    }
}

/// Text of a report of `kin fk`.
pub fn text_fk(r: &FkReport) -> String {
    let mut s = String::new();
    for (n, q) in r.joints.iter().zip(&r.q_rad) {
        let _ = writeln!(s, "{n:<14} {q:>10.6} rad");
    }
    text_pose(&mut s, &r.pose);
    if let Some(a) = r.aligned_position_mm {
        let _ = writeln!(s, "aligned_mm        [{}]", fmt_vec(&a));
    }
    s
}
