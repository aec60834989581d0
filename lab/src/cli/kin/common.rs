//! What every `kin` subcommand shares: the model and link-length choices of the command
//! line, the pose as printed, and the checks of joint and vector arguments. A leaf, so the
//! subcommand modules depend on it and never on each other or on their parent.

use std::fmt::Write as _;

use anyhow::bail;
use serde::Serialize;
use teleop_kinematics::baxter::{self, BaxterLengths, Side};
use teleop_kinematics::dh::DhChain;
use teleop_kinematics::nalgebra::Isometry3;

/// A kinematic model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Model {
    /// Baxter's left arm (FK in Baxter's `base` frame).
    BaxterLeft,
    /// Baxter's right arm.
    BaxterRight,
    /// The Phantom Omni (Table I; FK in the device frame).
    Omni,
}

/// Link lengths of the Baxter model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Lengths {
    /// Table II as printed.
    Paper,
    /// Rethink's URDF.
    Urdf,
}

impl From<Lengths> for BaxterLengths {
    fn from(l: Lengths) -> Self {
        match l {
            Lengths::Paper => BaxterLengths::Paper,
            Lengths::Urdf => BaxterLengths::Urdf,
        }
    }
}

/// A pose as printed: position in metres, quaternion w, x, y, z.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseOut {
    /// Position, metres.
    pub position_m: [f64; 3],
    /// Orientation quaternion `[w, x, y, z]`.
    pub orientation_wxyz: [f64; 4],
}

impl From<&Isometry3<f64>> for PoseOut {
    fn from(p: &Isometry3<f64>) -> Self {
        let q = p.rotation.quaternion();
        Self {
            position_m: [p.translation.x, p.translation.y, p.translation.z],
            orientation_wxyz: [q.w, q.i, q.j, q.k],
        }
    }
}

/// The Baxter chain of one arm with the chosen link lengths.
pub(super) fn arm(side: Side, lengths: Lengths) -> DhChain<7> {
    baxter::baxter_arm(side, lengths.into())
}

/// Checks that `v` holds `n` finite values, naming the argument `what` if not.
pub(super) fn finite_vec(what: &str, v: &[f64], n: usize) -> anyhow::Result<()> {
    if v.len() != n {
        bail!("{what}: expected {n} values, got {}", v.len());
    }
    if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        bail!("{what}: value {i} is not finite ({x})");
    }
    Ok(())
}

/// Values with six decimals, comma separated.
pub(super) fn fmt_vec(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.6}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The two lines of a pose in the text reports.
pub(super) fn text_pose(s: &mut String, pose: &PoseOut) {
    let _ = writeln!(s, "position_m        [{}]", fmt_vec(&pose.position_m));
    let _ = writeln!(s, "orientation_wxyz  [{}]", fmt_vec(&pose.orientation_wxyz));
}
