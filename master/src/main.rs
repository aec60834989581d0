//! `teleop-master`: the program on the operator's laptop.
//!
//! Exit codes: 0 success; 1 runtime failure; 2 usage error; 3 invalid configuration;
//! 4 handshake refused (protocol version or arm mismatch); 5 no slave answered in time.

mod cli;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    teleop_protocol::link::logging::init();
    teleop_protocol::program::exit_code("teleop-master", cli::dispatch(args))
}
