//! `teleop-lab`: see `teleop_tests::lab`.
use clap::Parser;

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = teleop_tests::lab::Cli::parse();
    match teleop_tests::lab::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("teleop-lab: error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
