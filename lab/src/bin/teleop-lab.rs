//! `teleop-lab`: see `teleop_lab::cli`.
use clap::Parser;

fn main() -> std::process::ExitCode {
    teleop_protocol::link::logging::init();
    let cli = teleop_lab::cli::Cli::parse();
    match teleop_lab::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("teleop-lab: error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
