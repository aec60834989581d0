//! `teleop-slave`: runs next to the Baxter arm (or its simulator) and executes the master's
//! commands safely.
//!
//! Exit codes: 0 after a clean stop (SIGINT/SIGTERM or `--duration-s`), 1 on a runtime
//! failure, 2 on a bad command line or configuration.

mod cmd;

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = cmd::Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_target(false)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    cmd::dispatch(cli)
}
