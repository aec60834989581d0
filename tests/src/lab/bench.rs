//! `teleop-lab bench`: link benchmarks.

/// Arguments of `teleop-lab bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {}

/// Runs `teleop-lab bench`.
pub fn run(_args: BenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("teleop-lab bench: not built yet")
}
