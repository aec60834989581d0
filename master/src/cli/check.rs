//! `check-config`: load and validate a configuration file, and with `--zenoh-config` the
//! zenoh file the master will use (a `tls/` endpoint there gets the warning the session would
//! log: zenoh 1.10's TLS link is unsound under load, see `teleop_protocol::link::transports`).

use std::path::PathBuf;

use clap::Args;
use teleop_protocol::link::transports;

use super::{load_config, Failure};

/// Arguments of `check-config`.
#[derive(Debug, Args)]
pub(crate) struct CheckArgs {
    /// The configuration file.
    #[arg(value_name = "FILE")]
    config: PathBuf,
    /// Also load this zenoh JSON5 file as `run --zenoh-config` would, and warn about what it
    /// must not use.
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Accept settings outside the safe ranges (a coupling stiffer than the chain renders
    /// stably), for experiments.
    #[arg(long)]
    allow_risky_settings: bool,
}

pub(crate) fn run(args: CheckArgs) -> Result<(), Failure> {
    let c = load_config(Some(&args.config))?;
    teleop_master::config::refuse_risky(
        &teleop_master::config::risky_settings(&c),
        args.allow_risky_settings,
    )
    .map_err(|e| Failure::new(2, e.context(format!("{}", args.config.display()))))?;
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
    if let Some(path) = &args.zenoh_config {
        let (warnings, verdict) = transports::report_file(path).map_err(|e| Failure::new(3, e))?;
        for w in warnings {
            eprintln!("{w}");
        }
        println!("{verdict}");
    }
    Ok(())
}
