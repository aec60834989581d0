//! `kin mapping fit`: fits the workspace mapping of equation 5 (δ, S, T) between the Omni and
//! a Baxter arm, and reports both quality numbers for the fit and for the paper's preset.

use std::fmt::Write as _;

use anyhow::bail;
use serde::Serialize;
use teleop_kinematics::baxter::Side;
use teleop_kinematics::mapping::fit::{self, FitConfig, MappingQuality, Workspaces};
use teleop_kinematics::mapping::WorkspaceMapping;

use super::common::{arm, Lengths};
use crate::cli::side::side_parser;

/// `kin mapping fit` arguments.
#[derive(Debug, clap::Args)]
pub struct FitArgs {
    /// Baxter arm.
    #[arg(long, value_parser = side_parser(), default_value = "left")]
    pub side: Side,
    /// Baxter link lengths.
    #[arg(long, value_enum, default_value = "paper")]
    pub lengths: Lengths,
    /// Master cloud size.
    #[arg(long, default_value_t = 8000)]
    pub samples: usize,
    /// Slave samples for the depth grid.
    #[arg(long, default_value_t = 1_000_000)]
    pub slave_samples: usize,
    /// Seed of the clouds.
    #[arg(long, default_value_t = 2015)]
    pub seed: u64,
}

/// One mapping with its quality.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MappingOut {
    /// δ, radians.
    pub delta_rad: f64,
    /// S, metres per millimetre.
    pub scale_m_per_mm: [f64; 3],
    /// T, metres.
    pub translation_m: [f64; 3],
    /// (a) share of mapped master points the slave reaches within 1 mm.
    pub reachable_fraction: f64,
    /// (b) usable slave volume, m³.
    pub usable_volume_m3: f64,
    /// (b) as a share of the slave workspace volume.
    pub usable_fraction_of_slave: f64,
}

impl MappingOut {
    fn new(m: &WorkspaceMapping, q: &MappingQuality) -> Self {
        Self {
            delta_rad: m.delta_rad,
            scale_m_per_mm: m.scale_m_per_mm.into(),
            translation_m: m.translation_m.into(),
            reachable_fraction: q.reachable_fraction,
            usable_volume_m3: q.usable_volume_m3,
            usable_fraction_of_slave: q.usable_fraction_of_slave,
        }
    }
}

/// What `kin mapping fit` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FitOut {
    /// Arm.
    pub side: Side,
    /// Master points checked.
    pub points_checked: usize,
    /// Volume of the Omni workspace, mm³.
    pub master_volume_mm3: f64,
    /// Volume of the arm's workspace, m³.
    pub slave_volume_m3: f64,
    /// The fitted mapping.
    pub fitted: MappingOut,
    /// The paper's preset (left arm values).
    pub paper: MappingOut,
}

/// `kin mapping fit`.
pub fn mapping_fit(args: &FitArgs) -> anyhow::Result<FitOut> {
    if args.samples == 0 || args.slave_samples == 0 {
        bail!("--samples and --slave-samples must be at least 1");
    }
    let chain = arm(args.side, args.lengths);
    let cfg = FitConfig {
        master_samples: args.samples,
        slave_samples: args.slave_samples,
        seed: args.seed,
        ..FitConfig::default()
    };
    let ws = Workspaces::new(&chain, &cfg);
    let fitted = fit::fit(&ws, &chain, &cfg);
    let paper_mapping = WorkspaceMapping::paper_left();
    let paper = fit::quality(&ws, &chain, &paper_mapping, &cfg);
    Ok(FitOut {
        side: args.side,
        points_checked: fitted.quality.points_checked,
        master_volume_mm3: ws.master_volume_mm3,
        slave_volume_m3: fitted.quality.slave_volume_m3,
        fitted: MappingOut::new(&fitted.mapping, &fitted.quality),
        paper: MappingOut::new(&paper_mapping, &paper),
    })
}

/// Text of a report of `kin mapping fit`.
pub fn text_fit(r: &FitOut) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} master points; Omni workspace {:.0} cm³, Baxter {:?} arm workspace {:.2} m³",
        r.points_checked,
        r.master_volume_mm3 / 1000.0,
        r.side,
        r.slave_volume_m3
    );
    let _ = writeln!(
        s,
        "{:<8} {:>8} {:>30} {:>24} {:>11} {:>16}",
        "mapping", "δ rad", "S m/mm", "T m", "reachable", "usable m³ (share)"
    );
    for (name, m) in [("fitted", &r.fitted), ("paper", &r.paper)] {
        let _ = writeln!(
            s,
            "{:<8} {:>8.4} {:>30} {:>24} {:>10.2}% {:>8.3} ({:.1}%)",
            name,
            m.delta_rad,
            format!(
                "{:.5}, {:.5}, {:.5}",
                m.scale_m_per_mm[0], m.scale_m_per_mm[1], m.scale_m_per_mm[2]
            ),
            format!(
                "{:.3}, {:.3}, {:.3}",
                m.translation_m[0], m.translation_m[1], m.translation_m[2]
            ),
            100.0 * m.reachable_fraction,
            m.usable_volume_m3,
            100.0 * m.usable_fraction_of_slave
        );
    }
    s
}
