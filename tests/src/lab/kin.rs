//! `teleop-lab kin`: look inside the kinematics.

/// Arguments of `teleop-lab kin`.
#[derive(Debug, clap::Args)]
pub struct KinArgs {}

/// Runs `teleop-lab kin`.
pub fn run(_args: KinArgs) -> anyhow::Result<()> {
    anyhow::bail!("teleop-lab kin: not built yet")
}
