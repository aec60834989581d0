//! `teleop-lab kin`: look inside the kinematics — FK, IK, workspace clouds, the mapping fit
//! and the TRAC-IK-protocol IK benchmark — as tables or JSON.
//!
//! Each subcommand is a function from parsed arguments to a serialisable report, so tests
//! call the same code as the command line; only [`run`] prints and writes files.
//!
//! One module per subcommand (arguments, report, computation, text); `common` holds what
//! they share. Every public item is re-exported here, so `teleop_lab::cli::kin::…` paths stay
//! as they were.

mod common;
mod fk;
mod ik;
mod ik_bench;
mod mapping;
mod workspace;

#[cfg(test)]
mod tests;

use std::path::Path;

use anyhow::Context as _;
use serde::Serialize;

pub use common::{Lengths, Model, PoseOut};
pub use fk::{fk, text_fk, FkArgs, FkReport};
pub use ik::{ik, text_ik, IkArgs, IkReport};
pub use ik_bench::{ik_bench, text_ik_bench, IkBenchArgs, IkBenchOut};
pub use mapping::{mapping_fit, text_fit, FitArgs, FitOut, MappingOut};
pub use workspace::{render_cloud, workspace_cloud, CloudFormat, WorkspaceArgs};

use workspace::cloud_format;

/// Arguments of `teleop-lab kin`.
#[derive(Debug, clap::Args)]
pub struct KinArgs {
    /// Print JSON instead of a table.
    #[arg(long, global = true)]
    pub json: bool,
    /// What to look at.
    #[command(subcommand)]
    pub command: KinCommand,
}

/// The `kin` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum KinCommand {
    /// Forward kinematics of one joint vector.
    Fk(FkArgs),
    /// Inverse kinematics of one pose.
    Ik(IkArgs),
    /// Monte Carlo workspace cloud, written as CSV or PLY.
    Workspace(WorkspaceArgs),
    /// Workspace mapping of equation (5).
    Mapping {
        /// What to do with the mapping.
        #[command(subcommand)]
        command: MappingCommand,
    },
    /// IK benchmark on TRAC-IK's protocol (random joints, FK targets, mid seed, 1e-5, 5 ms).
    IkBench(IkBenchArgs),
}

/// The `kin mapping` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum MappingCommand {
    /// Fit δ, S, T between the Omni and a Baxter arm and print both quality numbers.
    Fit(FitArgs),
}

fn print<T: Serialize>(
    json: bool,
    report: &T,
    text: impl FnOnce(&T) -> String,
) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(report)?);
    } else {
        print!("{}", text(report));
    }
    Ok(())
}

fn write_file(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Runs `teleop-lab kin`.
pub fn run(args: KinArgs) -> anyhow::Result<()> {
    match &args.command {
        KinCommand::Fk(a) => print(args.json, &fk(a)?, text_fk),
        KinCommand::Ik(a) => print(args.json, &ik(a)?, text_ik),
        KinCommand::Workspace(a) => {
            let format = cloud_format(a)?;
            let (cloud, unit) = workspace_cloud(a)?;
            write_file(&a.out, &render_cloud(&cloud, format, unit))?;
            #[derive(Serialize)]
            struct Written<'a> {
                points: usize,
                unit: &'a str,
                path: String,
            }
            let w = Written {
                points: cloud.len(),
                unit,
                path: a.out.display().to_string(),
            };
            print(args.json, &w, |w| {
                format!("wrote {} points ({}) to {}\n", w.points, w.unit, w.path)
            })
        }
        KinCommand::Mapping {
            command: MappingCommand::Fit(a),
        } => print(args.json, &mapping_fit(a)?, text_fit),
        KinCommand::IkBench(a) => print(args.json, &ik_bench(a)?, text_ik_bench),
    }
}
