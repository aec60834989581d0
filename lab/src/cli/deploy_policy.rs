//! `teleop-lab deploy policy FILE --out DIR`: the router's access control, each arm's slave
//! configuration and the certificates to issue, from one policy file
//! ([`crate::deploy_policy`]). Nothing is written unless the whole policy is valid, so a
//! refused policy never leaves half a deployment behind.

use std::path::PathBuf;

use anyhow::Context as _;

use crate::deploy_policy::{generate, Policy};

/// Arguments of `teleop-lab deploy`.
#[derive(Debug, clap::Args)]
pub struct DeployArgs {
    /// What to generate.
    #[command(subcommand)]
    pub command: DeployCommand,
}

/// The subcommands of `teleop-lab deploy`.
#[derive(Debug, clap::Subcommand)]
pub enum DeployCommand {
    /// From a policy file (operators, robots, arms, who commands and who watches what):
    /// `zenohd.json5` (the router's access control), `slave-<robot>-<arm>.toml` (each
    /// slave's authorised operators), `certificates.txt` and `make-certs.sh`.
    Policy(PolicyArgs),
}

/// Arguments of `teleop-lab deploy policy`.
#[derive(Debug, clap::Args)]
pub struct PolicyArgs {
    /// The policy (TOML; deploy/README.md, "Several robots and operators").
    pub file: PathBuf,
    /// The folder to write the files into (created when missing; files there of the same
    /// names are replaced).
    #[arg(long)]
    pub out: PathBuf,
}

/// Runs `teleop-lab deploy`.
pub fn run(args: DeployArgs) -> anyhow::Result<()> {
    match args.command {
        DeployCommand::Policy(p) => run_policy(p),
    }
}

fn run_policy(args: PolicyArgs) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.file)
        .with_context(|| format!("cannot read the policy {}", args.file.display()))?;
    let policy =
        Policy::from_toml(&text).with_context(|| format!("policy {}", args.file.display()))?;
    let source = args
        .file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let files = generate(&policy, &source);
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    for f in &files {
        let path = args.out.join(&f.name);
        std::fs::write(&path, &f.text)
            .with_context(|| format!("cannot write {}", path.display()))?;
        if f.name.ends_with(".sh") {
            use std::os::unix::fs::PermissionsExt as _;
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755))
                .with_context(|| format!("cannot make {} executable", path.display()))?;
        }
        println!("{}", path.display());
    }
    eprintln!(
        "{} robot(s), {} arm(s), {} operator(s): {} file(s) in {}",
        policy.robots.len(),
        policy.arms().len(),
        policy.operators.len(),
        files.len(),
        args.out.display()
    );
    Ok(())
}
