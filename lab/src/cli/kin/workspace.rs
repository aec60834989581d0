//! `kin workspace`: a Monte Carlo cloud of a model's workspace (the Omni's aligned, or mapped
//! into Baxter's frame with the paper's preset), rendered as CSV or ASCII PLY.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::bail;
use teleop_kinematics::baxter::Side;
use teleop_kinematics::mapping::fit;
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::nalgebra::Point3;
use teleop_kinematics::workspace::{monte_carlo, DEFAULT_SAMPLES};

use super::common::{arm, Lengths, Model};

/// Output format of a cloud.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CloudFormat {
    /// `x,y,z` lines with a header.
    Csv,
    /// ASCII PLY (opens in MeshLab, CloudCompare, Blender).
    Ply,
}

/// `kin workspace` arguments.
#[derive(Debug, clap::Args)]
pub struct WorkspaceArgs {
    /// Model.
    #[arg(long, value_enum, default_value = "baxter-left")]
    pub model: Model,
    /// Baxter link lengths.
    #[arg(long, value_enum, default_value = "paper")]
    pub lengths: Lengths,
    /// Number of samples.
    #[arg(long, default_value_t = DEFAULT_SAMPLES)]
    pub samples: usize,
    /// Seed of the samples.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// For the Omni: map the aligned cloud into Baxter's frame with the paper's preset
    /// (Fig. 6) instead of writing aligned millimetres.
    #[arg(long)]
    pub map_paper: bool,
    /// Output file; the format follows the extension unless `--format` is given.
    #[arg(long)]
    pub out: PathBuf,
    /// Output format.
    #[arg(long, value_enum)]
    pub format: Option<CloudFormat>,
}

/// The cloud `kin workspace` writes, with its unit.
pub fn workspace_cloud(args: &WorkspaceArgs) -> anyhow::Result<(Vec<Point3<f64>>, &'static str)> {
    if args.samples == 0 {
        bail!("--samples must be at least 1");
    }
    Ok(match args.model {
        Model::Omni => {
            let cloud = fit::master_cloud_mm(args.samples, args.seed);
            if args.map_paper {
                let m = WorkspaceMapping::paper_left();
                (cloud.iter().map(|p| m.master_to_slave(p)).collect(), "m")
            } else {
                (cloud, "mm")
            }
        }
        Model::BaxterLeft => (
            monte_carlo(&arm(Side::Left, args.lengths), args.samples, args.seed),
            "m",
        ),
        Model::BaxterRight => (
            monte_carlo(&arm(Side::Right, args.lengths), args.samples, args.seed),
            "m",
        ),
    })
}

/// A cloud as CSV or ASCII PLY text.
pub fn render_cloud(points: &[Point3<f64>], format: CloudFormat, unit: &str) -> String {
    let mut s = String::with_capacity(points.len() * 40);
    match format {
        CloudFormat::Csv => {
            let _ = writeln!(s, "x_{unit},y_{unit},z_{unit}");
            for p in points {
                let _ = writeln!(s, "{},{},{}", p.x, p.y, p.z);
            }
        }
        CloudFormat::Ply => {
            let _ = write!(
                s,
                "ply\nformat ascii 1.0\ncomment unit {unit}\nelement vertex {}\n\
                 property double x\nproperty double y\nproperty double z\nend_header\n",
                points.len()
            );
            for p in points {
                let _ = writeln!(s, "{} {} {}", p.x, p.y, p.z);
            }
        }
    }
    s
}

/// The format of the cloud: `--format`, else the output file's extension.
pub(super) fn cloud_format(args: &WorkspaceArgs) -> anyhow::Result<CloudFormat> {
    if let Some(f) = args.format {
        return Ok(f);
    }
    match args.out.extension().and_then(|e| e.to_str()) {
        Some(e) if e.eq_ignore_ascii_case("csv") => Ok(CloudFormat::Csv),
        Some(e) if e.eq_ignore_ascii_case("ply") => Ok(CloudFormat::Ply),
        _ => bail!(
            "cannot tell the format of {} from its extension: use .csv, .ply or --format",
            args.out.display()
        ),
    }
}
