//! Fitting equation (5) so that the two workspaces "overlap as much as possible".
//!
//! Quality of a mapping, measured on the master's Monte Carlo cloud:
//! (a) **reachable fraction**: the share of mapped master points the slave reaches (position
//! IK within 1 mm); (b) **usable volume**: the volume of the slave workspace the operator can
//! use, `S_x·S_y·S_z · V_master · (a)` (the mapping is affine, so it scales the master
//! workspace's volume by `det S`), also given as a share of the slave workspace's volume.
//!
//! The fit maximises (b) subject to (a) ≥ 99 %. Matching the clouds point by point goes through
//! a voxel grid of the slave cloud that stores each voxel's depth inside the workspace: a
//! pattern search over δ and T pushes the mapped master cloud as deep into the slave
//! workspace as it goes, while the scales grow (all together, then axis by axis) as long as
//! the cloud stays inside. The result is then checked with the real IK, shrinking the scale
//! until (a) holds.

use alloc::vec::Vec;

use nalgebra::{Point3, Rotation3, Vector3};

use super::grid::DepthGrid;
use super::WorkspaceMapping;
use crate::baxter::NEUTRAL_POSE_RAD;
use crate::dh::DhChain;
use crate::frames;
use crate::ik::{IkConfig, IkSolver};
use crate::omni::omni_chain;
use crate::workspace::monte_carlo;

/// Sizes and thresholds of the fit and of the quality measure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitConfig {
    /// Master cloud size (the paper: 8000).
    pub master_samples: usize,
    /// Slave samples for the depth grid.
    pub slave_samples: usize,
    /// Voxel edge of the slave grid, metres.
    pub slave_voxel_m: f64,
    /// Master samples for its volume estimate.
    pub master_volume_samples: usize,
    /// Voxel edge of the master volume estimate, millimetres.
    pub master_voxel_mm: f64,
    /// Required reachable fraction (a).
    pub reach_target: f64,
    /// IK position tolerance of "reachable", metres.
    pub reach_tolerance_m: f64,
    /// IK iteration cap per point (deterministic, no clock).
    pub ik_iterations: u32,
    /// Seed of every cloud.
    pub seed: u64,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            master_samples: 8000,
            slave_samples: 1_000_000,
            slave_voxel_m: 0.04,
            master_volume_samples: 400_000,
            master_voxel_mm: 6.0,
            reach_target: 0.99,
            reach_tolerance_m: 1e-3,
            ik_iterations: 1500,
            seed: 2015,
        }
    }
}

/// The two numbers of a mapping's quality (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MappingQuality {
    /// (a) Share of mapped master points the slave reaches.
    pub reachable_fraction: f64,
    /// Points checked for (a).
    pub points_checked: usize,
    /// (b) Usable slave volume, m³.
    pub usable_volume_m3: f64,
    /// Volume of the slave workspace, m³ (voxel estimate).
    pub slave_volume_m3: f64,
    /// (b) as a share of the slave workspace.
    pub usable_fraction_of_slave: f64,
}

/// The clouds a fit works on.
#[derive(Debug, Clone)]
pub struct Workspaces {
    /// Aligned Omni positions (equation 3), millimetres.
    pub master_mm: Vec<Point3<f64>>,
    /// Volume of the Omni workspace, mm³.
    pub master_volume_mm3: f64,
    /// Depth grid of the slave cloud (metres).
    pub slave_grid: DepthGrid,
}

/// The Omni's Monte Carlo cloud in aligned millimetres (the input space of equation 5).
pub fn master_cloud_mm(n: usize, seed: u64) -> Vec<Point3<f64>> {
    monte_carlo(&omni_chain(), n, seed)
        .into_iter()
        .map(|p| Point3::from(frames::omni_to_baxter() * p.coords * 1000.0))
        .collect()
}

impl Workspaces {
    /// Samples both devices.
    pub fn new(slave: &DhChain<7>, cfg: &FitConfig) -> Self {
        let master_mm = master_cloud_mm(cfg.master_samples, cfg.seed);
        let volume_cloud = master_cloud_mm(cfg.master_volume_samples, cfg.seed ^ 0x9e37);
        let master_volume_mm3 = DepthGrid::new(&volume_cloud, cfg.master_voxel_mm).volume();
        let slave_cloud = monte_carlo(slave, cfg.slave_samples, cfg.seed ^ 0x51a7e);
        Self {
            master_mm,
            master_volume_mm3,
            slave_grid: DepthGrid::new(&slave_cloud, cfg.slave_voxel_m),
        }
    }
}

/// Measures (a) with IK and (b) from the volumes.
pub fn quality(
    ws: &Workspaces,
    slave: &DhChain<7>,
    mapping: &WorkspaceMapping,
    cfg: &FitConfig,
) -> MappingQuality {
    let solver = IkSolver::new(
        slave.clone(),
        IkConfig {
            max_iterations: cfg.ik_iterations,
            seed: cfg.seed,
            ..IkConfig::position(cfg.reach_tolerance_m)
        },
    );
    let shoulder = slave.base.translation.vector;
    let reach = slave.reach_bound_m();
    let reached = ws
        .master_mm
        .iter()
        .filter(|p| {
            let goal = mapping.master_to_slave(p).coords;
            if (goal - shoulder).norm() > reach {
                return false;
            }
            let target = nalgebra::Isometry3::translation(goal.x, goal.y, goal.z);
            matches!(
                solver.solve_best(&target, &NEUTRAL_POSE_RAD, || false),
                Ok(s) if s.converged
            )
        })
        .count();
    let n = ws.master_mm.len().max(1);
    let reachable_fraction = reached as f64 / n as f64;
    let s = mapping.scale_m_per_mm;
    let usable_volume_m3 = s.x * s.y * s.z * ws.master_volume_mm3 * reachable_fraction;
    let slave_volume_m3 = ws.slave_grid.volume();
    MappingQuality {
        reachable_fraction,
        points_checked: ws.master_mm.len(),
        usable_volume_m3,
        slave_volume_m3,
        usable_fraction_of_slave: usable_volume_m3 / slave_volume_m3,
    }
}

/// A fitted mapping with its quality.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitReport {
    /// The mapping.
    pub mapping: WorkspaceMapping,
    /// Its quality.
    pub quality: MappingQuality,
    /// Scale reductions the IK check needed after the grid-based search.
    pub shrinks: u32,
}

/// The share of the cloud inside the grid at `mapping`, plus a small reward for depth.
fn score(ws: &Workspaces, m: &WorkspaceMapping) -> (f64, f64) {
    let r = m.rotation();
    let mut inside = 0usize;
    let mut depth = 0.0f64;
    for p in &ws.master_mm {
        let q = Point3::from(r * (m.scale_m_per_mm.component_mul(&p.coords) + m.translation_m));
        let d = ws.slave_grid.depth(&q);
        if d >= 1.0 {
            inside += 1;
        }
        depth += f64::from(d.min(3.0));
    }
    let n = ws.master_mm.len().max(1) as f64;
    let frac = inside as f64 / n;
    (frac, frac + 0.01 * depth / (3.0 * n))
}

/// Pattern search over δ and T at fixed S, maximising the score.
fn place(ws: &Workspaces, start: WorkspaceMapping, voxel_m: f64) -> (WorkspaceMapping, f64) {
    let mut m = start;
    let mut best = score(ws, &m);
    let mut t_step = voxel_m;
    let mut d_step = 0.06;
    while t_step > 0.1 * voxel_m {
        let mut improved = false;
        for axis in 0..4 {
            for sign in [1.0, -1.0] {
                let mut c = m;
                if axis < 3 {
                    c.translation_m[axis] += sign * t_step;
                } else {
                    c.delta_rad += sign * d_step;
                }
                let s = score(ws, &c);
                if s.1 > best.1 {
                    m = c;
                    best = s;
                    improved = true;
                }
            }
        }
        if !improved {
            t_step *= 0.5;
            d_step *= 0.5;
        }
    }
    (m, best.0)
}

/// `m` with scale `s`, keeping where the master cloud's centroid `c` lands.
fn rescale(m: &WorkspaceMapping, s: Vector3<f64>, c: &Vector3<f64>) -> WorkspaceMapping {
    let mut out = *m;
    out.translation_m = m.translation_m + (m.scale_m_per_mm - s).component_mul(c);
    out.scale_m_per_mm = s;
    out
}

/// Fits equation (5) between the Omni and `slave` (see the module docs).
pub fn fit(ws: &Workspaces, slave: &DhChain<7>, cfg: &FitConfig) -> FitReport {
    let n = ws.master_mm.len().max(1) as f64;
    let c = ws
        .master_mm
        .iter()
        .fold(Vector3::zeros(), |acc, p| acc + p.coords)
        / n;
    // The arm mount's yaw is where δ starts (the paper's π/4 for the left arm).
    let (_, _, yaw) = slave.base.rotation.euler_angles();
    let deepest = ws.slave_grid.deepest().coords;
    let s0 = Vector3::repeat(0.001);
    let mut m = WorkspaceMapping {
        delta_rad: yaw,
        scale_m_per_mm: s0,
        translation_m: Rotation3::from_axis_angle(&Vector3::z_axis(), -yaw) * deepest
            - s0.component_mul(&c),
    };
    let voxel = cfg.slave_voxel_m;
    // The grid is only an approximation of reachability: ask it for a margin above (a).
    let oracle_target = 1.0 - 0.5 * (1.0 - cfg.reach_target);
    let (placed, _) = place(ws, m, voxel);
    m = placed;
    // Uniform growth, then axis by axis.
    loop {
        let (cand, frac) = place(ws, rescale(&m, m.scale_m_per_mm * 1.04, &c), voxel);
        if frac < oracle_target {
            break;
        }
        m = cand;
    }
    for _round in 0..40 {
        let mut grew = false;
        for axis in 0..3 {
            let mut s = m.scale_m_per_mm;
            s[axis] *= 1.02;
            let (cand, frac) = place(ws, rescale(&m, s, &c), voxel);
            if frac >= oracle_target {
                m = cand;
                grew = true;
            }
        }
        if !grew {
            break;
        }
    }
    // The IK is the judge: shrink about the centroid until (a) holds.
    let mut shrinks = 0;
    let mut q = quality(ws, slave, &m, cfg);
    while q.reachable_fraction < cfg.reach_target && shrinks < 40 {
        m = rescale(&m, m.scale_m_per_mm * 0.98, &c);
        let (cand, _) = place(ws, m, voxel);
        m = cand;
        shrinks += 1;
        q = quality(ws, slave, &m, cfg);
    }
    FitReport {
        mapping: m,
        quality: q,
        shrinks,
    }
}
