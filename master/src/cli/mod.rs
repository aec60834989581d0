//! Command line: one module per subcommand.

mod bench;
mod check;
mod keygen;
mod run;

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use teleop_master::config::{MasterConfig, DEFAULT_CONFIG_TOML};
use teleop_protocol::link::LinkConfig;
pub(crate) use teleop_protocol::program::Failure;

/// Haptic teleoperation master: reads the Omni (or a simulated operator), renders force,
/// and commands the slave over Zenoh.
#[derive(Debug, Parser)]
#[command(name = "teleop-master", version, about)]
pub(crate) struct Cli {
    /// Print the default configuration (TOML) and exit.
    #[arg(long)]
    show_default_config: bool,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the master: device, haptic loop, link to the slave.
    Run(run::RunArgs),
    /// Measure the link to the slave with probes (run before operating).
    Bench(bench::BenchArgs),
    /// Validate a configuration file and print the result.
    CheckConfig(check::CheckArgs),
    /// Issue the operator's identity key (`--out FILE`) or print its public key line
    /// (`--show FILE`), for the slave's `[auth] authorized_operators`.
    Keygen(keygen::KeygenArgs),
}

/// Zenoh options shared by the subcommands.
#[derive(Debug, Args, Clone)]
struct LinkArgs {
    /// Zenoh JSON5 configuration file (flags below override it).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
    /// Endpoint of the slave (e.g. tcp/192.168.1.20:7447); repeatable. Default without a
    /// zenoh config: tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Endpoint to listen on; repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Zenoh mode: peer or client.
    #[arg(long, value_parser = ["peer", "client"])]
    zenoh_mode: Option<String>,
}

impl LinkArgs {
    fn link_config(&self) -> LinkConfig {
        LinkConfig::from_options(
            self.zenoh_config.clone(),
            self.zenoh_mode.as_deref(),
            self.connect.clone(),
            self.listen.clone(),
            teleop_protocol::Role::Master,
        )
    }
}

fn load_config(path: Option<&PathBuf>) -> Result<MasterConfig, Failure> {
    match path {
        Some(p) => MasterConfig::load(p).map_err(|e| {
            Failure::new(
                3,
                anyhow::anyhow!(e).context(format!("config {}", p.display())),
            )
        }),
        None => Ok(MasterConfig::default()),
    }
}

pub(crate) fn dispatch(cli: Cli) -> Result<(), Failure> {
    if cli.show_default_config {
        print!("{DEFAULT_CONFIG_TOML}");
        return Ok(());
    }
    match cli.command {
        Some(Command::Run(a)) => run::run(a),
        Some(Command::Bench(a)) => bench::run(a),
        Some(Command::CheckConfig(a)) => check::run(a),
        Some(Command::Keygen(a)) => keygen::run(a),
        None => Err(Failure::new(
            2,
            anyhow::anyhow!("no subcommand: use run, bench or check-config (see --help)"),
        )),
    }
}
