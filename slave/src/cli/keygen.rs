//! `teleop-slave keygen`: issues the robot's identity key (PROTOCOL.md section 6).

use std::path::PathBuf;

use teleop_protocol::program::Failure;

/// Arguments of `keygen`.
#[derive(Debug, clap::Args)]
pub(crate) struct KeygenArgs {
    /// Write a new secret key to this file (mode 0600; an existing file is never
    /// overwritten) and print its public key line.
    #[arg(long, value_name = "FILE", conflicts_with = "show")]
    out: Option<PathBuf>,
    /// Print the public key line of this existing secret key file.
    #[arg(long, value_name = "FILE")]
    show: Option<PathBuf>,
    /// A comment appended to the public key line (who or where the key is).
    #[arg(long, default_value = "")]
    comment: String,
}

/// Prints the public key line on stdout.
pub(crate) fn run(args: KeygenArgs) -> Result<(), Failure> {
    let line = teleop_protocol::auth::files::keygen(
        args.out.as_deref(),
        args.show.as_deref(),
        &args.comment,
    )
    .map_err(|e| Failure::new(2, e))?;
    println!("{line}");
    Ok(())
}
