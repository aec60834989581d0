//! `teleop-lab`: see `teleop_lab::cli`.
use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = teleop_lab::cli::Cli::parse();
    // The demo shows its children's lines beside its own: each names its program.
    if matches!(cli.command, teleop_lab::cli::Command::Demo(_)) {
        teleop_protocol::link::logging::init_prefixed(teleop_lab::cli::demo::PREFIX);
    } else {
        teleop_protocol::link::logging::init();
    }
    match teleop_lab::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(err) => {
            if let Some(i) = err.downcast_ref::<teleop_lab::cli::demo::Interrupted>() {
                // Said and reported already; a shell expects 128 + the signal.
                return std::process::ExitCode::from((128 + i.signal).clamp(0, 255) as u8);
            }
            eprintln!("teleop-lab: error: {err:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
