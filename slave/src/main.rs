//! `teleop-slave`: runs next to the Baxter arm (or its simulator) and executes the master's
//! commands safely.
//!
//! Exit codes: 0 after a clean stop (SIGINT/SIGTERM or `--duration-s`), 1 on a runtime
//! failure, 2 on a bad command line or configuration.

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    teleop_protocol::link::logging::init();
    teleop_protocol::program::exit_code("teleop-slave", cli::dispatch(args))
}
