//! Monte Carlo workspaces (section III.B): joint vectors drawn uniformly within the limits,
//! pushed through FK. The point clouds are what the workspace mapping is fitted on.

use alloc::vec::Vec;

use nalgebra::Point3;

use crate::dh::DhChain;
use crate::rng::SplitMix64;

/// The paper's sample count.
pub const DEFAULT_SAMPLES: usize = 8000;

/// `n` joint vectors uniform within the chain's limits, reproducible from `seed`.
pub fn sample_joints<const N: usize>(chain: &DhChain<N>, n: usize, seed: u64) -> Vec<[f64; N]> {
    let mut rng = SplitMix64::new(seed);
    (0..n).map(|_| random_joints(chain, &mut rng)).collect()
}

/// One joint vector uniform within the limits.
pub fn random_joints<const N: usize>(chain: &DhChain<N>, rng: &mut SplitMix64) -> [f64; N] {
    core::array::from_fn(|i| rng.uniform(chain.joints[i].lower_rad, chain.joints[i].upper_rad))
}

/// Tool positions of `n` random joint vectors (metres, the chain's reference frame).
pub fn monte_carlo<const N: usize>(chain: &DhChain<N>, n: usize, seed: u64) -> Vec<Point3<f64>> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| Point3::from(chain.fk_position(&random_joints(chain, &mut rng))))
        .collect()
}

/// Axis-aligned bounds of a cloud: `(min, max)`, or `None` if it is empty.
pub fn bounds(points: &[Point3<f64>]) -> Option<(Point3<f64>, Point3<f64>)> {
    let first = *points.first()?;
    Some(
        points
            .iter()
            .fold((first, first), |(lo, hi), p| (lo.inf(p), hi.sup(p))),
    )
}
