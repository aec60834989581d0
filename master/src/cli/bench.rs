//! `bench`: latency of the link to the slave, with probes.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use teleop_master::bench::{BenchConfig, BenchError};

use super::{load_config, Failure, LinkArgs};

/// Arguments of `bench`.
#[derive(Debug, Args)]
pub(crate) struct BenchArgs {
    #[command(flatten)]
    link: LinkArgs,
    /// Configuration file (for robot and arm names).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Probes per second.
    #[arg(long, default_value_t = 1000.0)]
    rate: f64,
    /// Seconds to measure.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Write the report as JSON to this file.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

pub(crate) fn run(args: BenchArgs) -> Result<(), Failure> {
    let c = load_config(args.config.as_ref())?;
    if !(args.rate.is_finite() && args.rate > 0.0 && args.rate <= 10_000.0) {
        return Err(Failure::new(
            2,
            anyhow::anyhow!("--rate {} must be in (0, 10000]", args.rate),
        ));
    }
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        return Err(Failure::new(
            2,
            anyhow::anyhow!("--seconds {} must be positive", args.seconds),
        ));
    }
    let cfg = BenchConfig {
        link: args.link.link_config(),
        robot: c.robot,
        arm: c.arm,
        rate_hz: args.rate,
        duration: Duration::from_secs_f64(args.seconds),
        answer_timeout: Duration::from_secs(10),
        auth: c.auth,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    let report = rt
        .block_on(teleop_master::bench::run(&cfg))
        .map_err(|e| match e {
            BenchError::NoAnswer { .. } => Failure::new(5, e),
            other => Failure::new(1, other),
        })?;
    println!("{}", report.text());
    if let Some(path) = &args.json {
        let json = serde_json::to_string_pretty(&report).context("cannot encode the report")?;
        std::fs::write(path, json).with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}
