//! `teleop-lab kin`: look inside the kinematics — FK, IK, workspace clouds, the mapping fit
//! and the TRAC-IK-protocol IK benchmark — as tables or JSON.
//!
//! Each subcommand is a function from parsed arguments to a serialisable report, so tests
//! call the same code as the command line; only [`run`] prints and writes files.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context as _};
use serde::Serialize;
use teleop_kinematics::baxter::{self, BaxterLengths, Side};
use teleop_kinematics::dh::DhChain;
use teleop_kinematics::frames;
use teleop_kinematics::ik::{IkConfig, IkSolver};
use teleop_kinematics::ik_bench::{self, IkBenchConfig};
use teleop_kinematics::mapping::fit::{self, FitConfig, MappingQuality, Workspaces};
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use teleop_kinematics::omni::omni_chain;
use teleop_kinematics::workspace::{monte_carlo, DEFAULT_SAMPLES};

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

/// A kinematic model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Model {
    /// Baxter's left arm (FK in Baxter's `base` frame).
    BaxterLeft,
    /// Baxter's right arm.
    BaxterRight,
    /// The Phantom Omni (Table I; FK in the device frame).
    Omni,
}

/// Link lengths of the Baxter model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Lengths {
    /// Table II as printed.
    Paper,
    /// Rethink's URDF.
    Urdf,
}

impl From<Lengths> for BaxterLengths {
    fn from(l: Lengths) -> Self {
        match l {
            Lengths::Paper => BaxterLengths::Paper,
            Lengths::Urdf => BaxterLengths::Urdf,
        }
    }
}

/// `kin fk` arguments.
#[derive(Debug, clap::Args)]
pub struct FkArgs {
    /// Model.
    #[arg(long, value_enum, default_value = "baxter-left")]
    pub model: Model,
    /// Baxter link lengths.
    #[arg(long, value_enum, default_value = "paper")]
    pub lengths: Lengths,
    /// Joint angles, radians, comma separated (7 for Baxter, 6 for the Omni).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    pub q: Vec<f64>,
}

/// `kin ik` arguments.
#[derive(Debug, clap::Args)]
pub struct IkArgs {
    /// Baxter arm.
    #[arg(long, value_enum, default_value = "left")]
    pub side: Side,
    /// Baxter link lengths.
    #[arg(long, value_enum, default_value = "paper")]
    pub lengths: Lengths,
    /// Target position in `base`, metres: x,y,z.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    pub position: Vec<f64>,
    /// Target orientation quaternion w,x,y,z; without it only the position is solved.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub quat: Option<Vec<f64>>,
    /// Seed joints, radians (default: Baxter's neutral pose).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub seed: Option<Vec<f64>>,
    /// Tolerance: metres for position, radians for orientation.
    #[arg(long, default_value_t = 1e-5)]
    pub tolerance: f64,
    /// Deadline, milliseconds.
    #[arg(long, default_value_t = 50.0)]
    pub timeout_ms: f64,
}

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

/// `kin mapping fit` arguments.
#[derive(Debug, clap::Args)]
pub struct FitArgs {
    /// Baxter arm.
    #[arg(long, value_enum, default_value = "left")]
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

/// `kin ik-bench` arguments.
#[derive(Debug, clap::Args)]
pub struct IkBenchArgs {
    /// Baxter arm.
    #[arg(long, value_enum, default_value = "left")]
    pub side: Side,
    /// Baxter link lengths.
    #[arg(long, value_enum, default_value = "paper")]
    pub lengths: Lengths,
    /// Random joint vectors.
    #[arg(long, default_value_t = 10_000)]
    pub samples: usize,
    /// Pose tolerance (m and rad).
    #[arg(long, default_value_t = 1e-5)]
    pub tolerance: f64,
    /// Timeout per solve, milliseconds.
    #[arg(long, default_value_t = 5.0)]
    pub timeout_ms: f64,
    /// Seed of the joint vectors.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
}

/// A pose as printed: position in metres, quaternion w, x, y, z.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseOut {
    /// Position, metres.
    pub position_m: [f64; 3],
    /// Orientation quaternion `[w, x, y, z]`.
    pub orientation_wxyz: [f64; 4],
}

impl From<&Isometry3<f64>> for PoseOut {
    fn from(p: &Isometry3<f64>) -> Self {
        let q = p.rotation.quaternion();
        Self {
            position_m: [p.translation.x, p.translation.y, p.translation.z],
            orientation_wxyz: [q.w, q.i, q.j, q.k],
        }
    }
}

/// What `kin fk` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FkReport {
    /// Model.
    pub model: Model,
    /// Joint names.
    pub joints: Vec<&'static str>,
    /// Joint angles, radians.
    pub q_rad: Vec<f64>,
    /// Tool pose (Baxter: `base` frame; Omni: device frame).
    pub pose: PoseOut,
    /// Omni only: the stylus position after equation (3), millimetres (eq. 5's input).
    pub aligned_position_mm: Option<[f64; 3]>,
}

/// What `kin ik` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IkReport {
    /// Joint names.
    pub joints: Vec<&'static str>,
    /// Solution, radians.
    pub q_rad: Vec<f64>,
    /// Pose reached.
    pub pose: PoseOut,
    /// Position error, metres.
    pub position_error_m: f64,
    /// Orientation error, radians (0 for a position-only solve).
    pub orientation_error_rad: f64,
    /// Iterations used.
    pub iterations: u32,
    /// Random restarts used.
    pub restarts: u32,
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

/// What `kin ik-bench` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IkBenchOut {
    /// Arm.
    pub side: Side,
    /// Lengths.
    pub lengths: Lengths,
    /// Samples.
    pub samples: usize,
    /// Successes.
    pub successes: usize,
    /// Solves that reached the tolerance after the timeout (failures).
    pub late: usize,
    /// Solves whose answer failed the FK and limits check (failures).
    pub refused: usize,
    /// Success rate, 0–1.
    pub success_rate: f64,
    /// Mean time, failures at the timeout, milliseconds.
    pub mean_ms: f64,
    /// Median, milliseconds.
    pub median_ms: f64,
    /// 99th percentile, milliseconds.
    pub p99_ms: f64,
    /// Mean iterations.
    pub mean_iterations: f64,
    /// Tolerance.
    pub tolerance: f64,
    /// Timeout, milliseconds.
    pub timeout_ms: f64,
}

fn arm(side: Side, lengths: Lengths) -> DhChain<7> {
    baxter::baxter_arm(side, lengths.into())
}

fn finite_vec(what: &str, v: &[f64], n: usize) -> anyhow::Result<()> {
    if v.len() != n {
        bail!("{what}: expected {n} values, got {}", v.len());
    }
    if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        bail!("{what}: value {i} is not finite ({x})");
    }
    Ok(())
}

/// `kin fk`.
pub fn fk(args: &FkArgs) -> anyhow::Result<FkReport> {
    match args.model {
        Model::Omni => {
            let chain = omni_chain();
            let q = chain
                .check_joints(&args.q)
                .context("joint angles for the Omni (6: waist, shoulder, elbow, 3 gimbal)")?;
            let pose = chain.fk(&q);
            let a = frames::aligned_position_mm(&pose);
            Ok(FkReport {
                model: args.model,
                joints: chain.names.to_vec(),
                q_rad: q.to_vec(),
                pose: PoseOut::from(&pose),
                aligned_position_mm: Some([a.x, a.y, a.z]),
            })
        }
        Model::BaxterLeft | Model::BaxterRight => {
            let side = if args.model == Model::BaxterLeft {
                Side::Left
            } else {
                Side::Right
            };
            let chain = arm(side, args.lengths);
            let q = chain
                .check_joints(&args.q)
                .context("joint angles for a Baxter arm (7: s0 s1 e0 e1 w0 w1 w2)")?;
            Ok(FkReport {
                model: args.model,
                joints: chain.names.to_vec(),
                q_rad: q.to_vec(),
                pose: PoseOut::from(&chain.fk(&q)),
                aligned_position_mm: None,
            })
        }
    }
}

/// `kin ik`.
pub fn ik(args: &IkArgs) -> anyhow::Result<IkReport> {
    let chain = arm(args.side, args.lengths);
    finite_vec("--position", &args.position, 3)?;
    let translation = Translation3::new(args.position[0], args.position[1], args.position[2]);
    let (rotation, config) = match &args.quat {
        Some(q) => {
            finite_vec("--quat", q, 4)?;
            let raw = Quaternion::new(q[0], q[1], q[2], q[3]);
            if raw.norm() < 1e-9 {
                bail!("--quat: the zero quaternion is not a rotation");
            }
            (
                UnitQuaternion::from_quaternion(raw),
                IkConfig {
                    position_tolerance_m: args.tolerance,
                    orientation_tolerance_rad: args.tolerance,
                    ..IkConfig::default()
                },
            )
        }
        None => (
            UnitQuaternion::identity(),
            IkConfig::position(args.tolerance),
        ),
    };
    let seed = match &args.seed {
        Some(s) => chain.check_joints(s).context("--seed")?,
        None => baxter::NEUTRAL_POSE_RAD,
    };
    if !(args.timeout_ms.is_finite() && args.timeout_ms > 0.0) {
        bail!(
            "--timeout-ms must be a positive number, got {}",
            args.timeout_ms
        );
    }
    let solver = IkSolver::try_new(chain.clone(), config).context("IK configuration")?;
    let target = Isometry3::from_parts(translation, rotation);
    let s = solver
        .solve(
            &target,
            &seed,
            Duration::from_secs_f64(args.timeout_ms / 1000.0),
        )
        .context("inverse kinematics")?;
    Ok(IkReport {
        joints: chain.names.to_vec(),
        q_rad: s.q_rad.to_vec(),
        pose: PoseOut::from(&chain.fk(&s.q_rad)),
        position_error_m: s.position_error_m,
        orientation_error_rad: s.orientation_error_rad,
        iterations: s.iterations,
        restarts: s.restarts,
    })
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

fn cloud_format(args: &WorkspaceArgs) -> anyhow::Result<CloudFormat> {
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

/// `kin ik-bench`.
pub fn ik_bench(args: &IkBenchArgs) -> anyhow::Result<IkBenchOut> {
    if args.samples == 0 {
        bail!("--samples must be at least 1");
    }
    if !(args.tolerance.is_finite() && args.tolerance > 0.0) {
        bail!(
            "--tolerance must be a positive number, got {}",
            args.tolerance
        );
    }
    if !(args.timeout_ms.is_finite() && args.timeout_ms > 0.0) {
        bail!(
            "--timeout-ms must be a positive number, got {}",
            args.timeout_ms
        );
    }
    let r = ik_bench::run(
        &arm(args.side, args.lengths),
        &IkBenchConfig {
            samples: args.samples,
            tolerance: args.tolerance,
            timeout: Duration::from_secs_f64(args.timeout_ms / 1000.0),
            seed: args.seed,
            ..IkBenchConfig::default()
        },
    );
    Ok(IkBenchOut {
        side: args.side,
        lengths: args.lengths,
        samples: r.samples,
        successes: r.successes,
        late: r.late,
        refused: r.refused,
        success_rate: r.success_rate,
        mean_ms: r.mean_s * 1e3,
        median_ms: r.median_s * 1e3,
        p99_ms: r.p99_s * 1e3,
        mean_iterations: r.mean_iterations,
        tolerance: r.tolerance,
        timeout_ms: r.timeout_s * 1e3,
    })
}

fn fmt_vec(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.6}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn text_pose(s: &mut String, pose: &PoseOut) {
    let _ = writeln!(s, "position_m        [{}]", fmt_vec(&pose.position_m));
    let _ = writeln!(s, "orientation_wxyz  [{}]", fmt_vec(&pose.orientation_wxyz));
}

/// Text of a report of `kin fk`.
pub fn text_fk(r: &FkReport) -> String {
    let mut s = String::new();
    for (n, q) in r.joints.iter().zip(&r.q_rad) {
        let _ = writeln!(s, "{n:<14} {q:>10.6} rad");
    }
    text_pose(&mut s, &r.pose);
    if let Some(a) = r.aligned_position_mm {
        let _ = writeln!(s, "aligned_mm        [{}]", fmt_vec(&a));
    }
    s
}

/// Text of a report of `kin ik`.
pub fn text_ik(r: &IkReport) -> String {
    let mut s = String::new();
    for (n, q) in r.joints.iter().zip(&r.q_rad) {
        let _ = writeln!(s, "{n:<14} {q:>10.6} rad");
    }
    text_pose(&mut s, &r.pose);
    let _ = writeln!(
        s,
        "error             {:.3e} m, {:.3e} rad ({} iterations, {} restarts)",
        r.position_error_m, r.orientation_error_rad, r.iterations, r.restarts
    );
    s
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

/// Text of a report of `kin ik-bench`.
pub fn text_ik_bench(r: &IkBenchOut) -> String {
    format!(
        "IK benchmark (TRAC-IK protocol): Baxter {:?} arm, {:?} lengths\n\
         samples      {}\n\
         tolerance    {:e} (m and rad, full pose)\n\
         timeout      {} ms\n\
         success      {:.2} % ({} of {}; checked by FK and the joint limits, within the timeout)\n\
         failures     {} converged only after the timeout, {} refused by the check\n\
         mean         {:.4} ms (failures counted at the timeout)\n\
         median       {:.4} ms\n\
         p99          {:.4} ms\n\
         iterations   {:.1} mean\n\
         reference    TRAC-IK 99.83 % / 0.37 ms, KDL 61.43 % / 2.15 ms (published, their hardware)\n{}",
        r.side,
        r.lengths,
        r.samples,
        r.tolerance,
        r.timeout_ms,
        100.0 * r.success_rate,
        r.successes,
        r.samples,
        r.late,
        r.refused,
        r.mean_ms,
        r.median_ms,
        r.p99_ms,
        r.mean_iterations,
        if cfg!(debug_assertions) {
            "note         a debug build of teleop-lab: time figures need `cargo run --release`\n"
        } else {
            ""
        }
    )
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

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        kin: KinArgs,
    }

    fn parse(args: &[&str]) -> Result<KinArgs, clap::Error> {
        Cli::try_parse_from(std::iter::once("kin").chain(args.iter().copied())).map(|c| c.kin)
    }

    fn fk_of(args: &[&str]) -> anyhow::Result<FkReport> {
        match parse(args)?.command {
            KinCommand::Fk(a) => fk(&a),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn fk_of_the_neutral_pose() {
        let r = fk_of(&["fk", "--q", "0,-0.55,0,0.75,0,1.26,0"]).unwrap();
        assert_eq!(r.joints[0], "left_s0");
        let expected =
            baxter::baxter_arm(Side::Left, BaxterLengths::Paper).fk(&baxter::NEUTRAL_POSE_RAD);
        assert!((r.pose.position_m[0] - expected.translation.x).abs() < 1e-12);
        let json = serde_json::to_value(&r).unwrap();
        assert!(json["pose"]["orientation_wxyz"].as_array().unwrap().len() == 4);
        let omni = fk_of(&["fk", "--model", "omni", "--q", "0,0,0,0,0,0"]).unwrap();
        let a = omni.aligned_position_mm.unwrap();
        assert!((a[0] - 133.35).abs() < 1e-9 && (a[2] + 133.35).abs() < 1e-9);
    }

    #[test]
    fn bad_input_names_the_problem() {
        let e = fk_of(&["fk", "--q", "0,0,0"]).unwrap_err();
        assert!(
            format!("{e:#}").contains("the model has 7 joints, got 3"),
            "{e:#}"
        );
        let e = fk_of(&["fk", "--q", "0,nan,0,0.75,0,1.26,0"]).unwrap_err();
        assert!(format!("{e:#}").contains("left_s1 is not finite"), "{e:#}");
        let e = parse(&["fk", "--model", "puma", "--q", "0"]).unwrap_err();
        assert!(e.to_string().contains("puma"), "{e}");
        let e = fk_of(&["fk", "--q", "0,0,0,-1,0,0,0"]).unwrap_err();
        assert!(format!("{e:#}").contains("outside its limits"), "{e:#}");
    }

    #[test]
    fn ik_round_trips_fk() {
        let chain = baxter::baxter_arm(Side::Left, BaxterLengths::Paper);
        let pose = chain.fk(&[0.2, -0.3, 0.1, 1.0, 0.2, 0.6, -0.1]);
        let p = PoseOut::from(&pose);
        let args = parse(&[
            "ik",
            "--position",
            &format!(
                "{},{},{}",
                p.position_m[0], p.position_m[1], p.position_m[2]
            ),
            "--quat",
            &p.orientation_wxyz.map(|v| v.to_string()).join(","),
            "--timeout-ms",
            "2000",
        ])
        .unwrap();
        let KinCommand::Ik(a) = args.command else {
            panic!()
        };
        let r = ik(&a).unwrap();
        assert!(
            r.position_error_m <= 1e-5 && r.orientation_error_rad <= 1e-5,
            "{r:?}"
        );
        assert!(text_ik(&r).contains("left_w2"));
        let far = parse(&["ik", "--position", "5,0,0", "--timeout-ms", "20"]).unwrap();
        let KinCommand::Ik(a) = far.command else {
            panic!()
        };
        let e = ik(&a).unwrap_err();
        assert!(format!("{e:#}").contains("no IK solution"), "{e:#}");
        let bad = parse(&["ik", "--position", "1,0"]).unwrap();
        let KinCommand::Ik(a) = bad.command else {
            panic!()
        };
        assert!(format!("{:#}", ik(&a).unwrap_err()).contains("expected 3 values"));
    }

    #[test]
    fn workspace_clouds_render_as_csv_and_ply() {
        let args = parse(&[
            "workspace",
            "--model",
            "omni",
            "--samples",
            "50",
            "--out",
            "x.ply",
        ])
        .unwrap();
        let KinCommand::Workspace(a) = args.command else {
            panic!()
        };
        assert_eq!(cloud_format(&a).unwrap(), CloudFormat::Ply);
        let (cloud, unit) = workspace_cloud(&a).unwrap();
        assert_eq!((cloud.len(), unit), (50, "mm"));
        let ply = render_cloud(&cloud, CloudFormat::Ply, unit);
        assert!(ply.starts_with("ply\n") && ply.contains("element vertex 50\n"));
        assert_eq!(ply.lines().count(), 8 + 50);
        let csv = render_cloud(&cloud, CloudFormat::Csv, "m");
        assert_eq!(csv.lines().next(), Some("x_m,y_m,z_m"));
        let args = parse(&["workspace", "--out", "cloud.txt"]).unwrap();
        let KinCommand::Workspace(a) = args.command else {
            panic!()
        };
        assert!(cloud_format(&a).is_err());
    }

    #[test]
    fn ik_bench_reports_its_protocol() {
        let args = parse(&[
            "--json",
            "ik-bench",
            "--samples",
            "20",
            "--timeout-ms",
            "300",
        ])
        .unwrap();
        assert!(args.json);
        let KinCommand::IkBench(a) = args.command else {
            panic!()
        };
        let r = ik_bench(&a).unwrap();
        assert_eq!((r.samples, r.tolerance, r.timeout_ms), (20, 1e-5, 300.0));
        // The benchmark solves 30,000 poses of this protocol without a failure (README,
        // "Benchmarks"); twenty of them must all succeed, the debug build's speed with the
        // 300 ms timeout included.
        assert_eq!(r.success_rate, 1.0, "{r:?}");
        let json = serde_json::to_value(&r).unwrap();
        for key in [
            "success_rate",
            "mean_ms",
            "median_ms",
            "p99_ms",
            "samples",
            "tolerance",
            "timeout_ms",
        ] {
            assert!(json.get(key).is_some(), "{key}");
        }
    }
}
