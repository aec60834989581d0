//! `check-config`: load and validate a configuration file.

use std::path::PathBuf;

use clap::Args;

use super::{load_config, Failure};

/// Arguments of `check-config`.
#[derive(Debug, Args)]
pub(crate) struct CheckArgs {
    /// The configuration file.
    #[arg(value_name = "FILE")]
    config: PathBuf,
}

pub(crate) fn run(args: CheckArgs) -> Result<(), Failure> {
    let c = load_config(Some(&args.config))?;
    println!(
        "{}: valid ({} mode, K_f {} N/m, max force {} N, desired {}, {} Hz loop, {} Hz commands, {}/{})",
        args.config.display(),
        teleop_master::control::mode_name(c.control.mode),
        c.control.force.k_f_n_per_m,
        c.control.force.max_force_n,
        c.control.force.desired.as_str(),
        1e9 / c.haptic_loop.period_ns as f64,
        c.command_rate_hz,
        c.robot,
        c.arm.as_str(),
    );
    println!("force: {}", c.control.force.scheme_summary());
    Ok(())
}
