//! Command-line interface: one module per subcommand.

mod check_config;
mod keygen;
mod run;
mod side;

use std::path::PathBuf;
use teleop_kinematics::baxter::Side;

use clap::{Parser, Subcommand, ValueEnum};
pub(crate) use teleop_protocol::program::Failure;
use teleop_slave::config::RawConfig;

/// The slave side of the haptic teleoperation system: CLIK or joint-space control of a
/// Baxter arm (or its physics simulation) from a remote master over Zenoh.
#[derive(Debug, Parser)]
#[command(name = "teleop-slave", version, about, arg_required_else_help = true)]
pub(crate) struct Cli {
    /// Print the default configuration file (every field with its default) and exit.
    #[arg(long)]
    show_default_config: bool,

    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the slave: control loop, arm backend and network.
    Run(run::RunArgs),
    /// Validate a configuration file and exit (0 when valid, 2 with the error otherwise).
    CheckConfig {
        /// The TOML file.
        file: PathBuf,
        /// Validate for this arm.
        #[arg(long, value_parser = side::side_parser(), default_value_t = Side::Left)]
        side: Side,
        /// Also load this zenoh JSON5 file as `run --zenoh-config` would, and warn about
        /// what it must not use.
        #[arg(long, value_name = "FILE")]
        zenoh_config: Option<PathBuf>,
        /// Accept settings outside the safe ranges (a watchdog above 1 s, an error limit
        /// above 0.5 m, a CLIK gain above the control rate), for experiments.
        #[arg(long)]
        allow_risky_settings: bool,
    },
    /// Issue the robot's identity key (`--out FILE`) or print its public key line
    /// (`--show FILE`), for the masters' `[auth] robot_key`.
    Keygen(keygen::KeygenArgs),
}

/// Which arm backend drives the motors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ArmKind {
    /// The rapier3d physics simulation (masses, PD motors, gravity, contacts).
    Sim,
    /// The kinematic follower (rate-limited, no physics).
    Kinematic,
    /// A real Baxter (or `teleop-lab baxter-emulator`) through its ROS 1 SDK topics, at
    /// `ROS_MASTER_URI` or `[ros1].master_uri`.
    Ros1,
}

/// A bad command line or configuration.
pub(crate) const EXIT_USAGE: u8 = teleop_protocol::program::EXIT_USAGE;

pub(crate) fn dispatch(cli: Cli) -> Result<(), Failure> {
    if cli.show_default_config {
        print!("{}", RawConfig::default_toml());
        return Ok(());
    }
    match cli.command {
        Some(Command::Run(args)) => run::run(args),
        Some(Command::CheckConfig {
            file,
            side,
            zenoh_config,
            allow_risky_settings,
        }) => check_config::check(&file, side, zenoh_config.as_deref(), allow_risky_settings),
        Some(Command::Keygen(args)) => keygen::run(args),
        None => Err(Failure::new(
            EXIT_USAGE,
            anyhow::anyhow!("nothing to do (try --help)"),
        )),
    }
}
