//! A voxel occupancy grid of a point cloud with, per voxel, the distance to the nearest empty
//! voxel: a fast, conservative "is this point inside the workspace, and how deep?" oracle.

use alloc::vec;
use alloc::vec::Vec;

use nalgebra::{Point3, Vector3};

use crate::math;

/// Occupancy and inside-depth of a cloud, one voxel of padding on every side.
#[derive(Debug, Clone)]
pub struct DepthGrid {
    origin: Point3<f64>,
    voxel_m: f64,
    dims: [usize; 3],
    /// Distance to the nearest empty voxel, in voxels (0 = empty).
    depth: Vec<f32>,
    occupied: usize,
}

const FAR: f32 = 1.0e9;

impl DepthGrid {
    /// The grid of `points` at `voxel` edge length (same unit as the points).
    pub fn new(points: &[Point3<f64>], voxel: f64) -> Self {
        let (lo, hi) =
            crate::workspace::bounds(points).unwrap_or((Point3::origin(), Point3::origin()));
        let origin = lo - Vector3::repeat(voxel);
        let span = (hi - origin) / voxel;
        let dims = [
            span.x as usize + 3,
            span.y as usize + 3,
            span.z as usize + 3,
        ];
        let mut depth = vec![0.0f32; dims[0] * dims[1] * dims[2]];
        let mut grid = Self {
            origin,
            voxel_m: voxel,
            dims,
            depth: Vec::new(),
            occupied: 0,
        };
        for p in points {
            if let Some(i) = grid.index(p) {
                if depth[i] == 0.0 {
                    depth[i] = FAR;
                    grid.occupied += 1;
                }
            }
        }
        chamfer(&mut depth, dims);
        grid.depth = depth;
        grid
    }

    /// Number of occupied voxels.
    pub fn occupied(&self) -> usize {
        self.occupied
    }

    /// Volume of the occupied voxels (unit³).
    pub fn volume(&self) -> f64 {
        self.occupied as f64 * self.voxel_m * self.voxel_m * self.voxel_m
    }

    /// Voxel edge length.
    pub fn voxel(&self) -> f64 {
        self.voxel_m
    }

    /// Depth of `p` in voxels (0 outside).
    #[inline]
    pub fn depth(&self, p: &Point3<f64>) -> f32 {
        self.index(p).map_or(0.0, |i| self.depth[i])
    }

    /// Centre of the deepest voxel.
    pub fn deepest(&self) -> Point3<f64> {
        let (mut best, mut at) = (0.0f32, 0usize);
        for (i, &d) in self.depth.iter().enumerate() {
            if d > best {
                best = d;
                at = i;
            }
        }
        let x = at % self.dims[0];
        let y = (at / self.dims[0]) % self.dims[1];
        let z = at / (self.dims[0] * self.dims[1]);
        self.origin + Vector3::new(x as f64 + 0.5, y as f64 + 0.5, z as f64 + 0.5) * self.voxel_m
    }

    #[inline]
    fn index(&self, p: &Point3<f64>) -> Option<usize> {
        let r = (p - self.origin) / self.voxel_m;
        if !(r.x >= 0.0 && r.y >= 0.0 && r.z >= 0.0) {
            return None;
        }
        let (x, y, z) = (r.x as usize, r.y as usize, r.z as usize);
        if x >= self.dims[0] || y >= self.dims[1] || z >= self.dims[2] {
            return None;
        }
        Some(x + self.dims[0] * (y + self.dims[1] * z))
    }
}

/// Two-pass 3-4-5-like chamfer transform with weights 1, √2, √3 over the 26-neighbourhood:
/// each occupied voxel ends with (an upper bound of) its distance to the nearest empty one.
fn chamfer(depth: &mut [f32], dims: [usize; 3]) {
    let [nx, ny, nz] = dims;
    let w = |dx: i64, dy: i64, dz: i64| -> f32 {
        math::sqrt((dx * dx + dy * dy + dz * dz) as f64) as f32
    };
    // Neighbours that come before a voxel in x-fastest order.
    let mut before = Vec::new();
    for dz in -1i64..=1 {
        for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                let lin = dx + dy * nx as i64 + dz * (nx * ny) as i64;
                if lin < 0 {
                    before.push((dx, dy, dz, w(dx, dy, dz)));
                }
            }
        }
    }
    let idx = |x: usize, y: usize, z: usize| x + nx * (y + ny * z);
    let pass = |depth: &mut [f32], forward: bool| {
        for zi in 0..nz {
            let z = if forward { zi } else { nz - 1 - zi };
            for yi in 0..ny {
                let y = if forward { yi } else { ny - 1 - yi };
                for xi in 0..nx {
                    let x = if forward { xi } else { nx - 1 - xi };
                    let i = idx(x, y, z);
                    if depth[i] == 0.0 {
                        continue;
                    }
                    let mut best = depth[i];
                    for &(dx, dy, dz, wt) in &before {
                        let (dx, dy, dz) = if forward {
                            (dx, dy, dz)
                        } else {
                            (-dx, -dy, -dz)
                        };
                        let (xx, yy, zz) = (x as i64 + dx, y as i64 + dy, z as i64 + dz);
                        let v = if xx < 0
                            || yy < 0
                            || zz < 0
                            || xx >= nx as i64
                            || yy >= ny as i64
                            || zz >= nz as i64
                        {
                            0.0
                        } else {
                            depth[idx(xx as usize, yy as usize, zz as usize)]
                        };
                        let cand = v + wt;
                        if cand < best {
                            best = cand;
                        }
                    }
                    depth[i] = best;
                }
            }
        }
    };
    pass(depth, true);
    pass(depth, false);
}
