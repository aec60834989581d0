//! `teleop-lab`: see `teleop_tests::lab`.
use clap::Parser;

fn main() -> std::process::ExitCode {
    teleop_protocol::link::logging::init();
    let cli = teleop_tests::lab::Cli::parse();
    match teleop_tests::lab::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("teleop-lab: error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
