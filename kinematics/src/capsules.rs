//! Capsules around the links of an arm and around the robot's body, and the gap between two
//! sets of them: what a guard needs, every control tick, to keep Baxter's two arms apart and
//! each arm off its own torso and head.
//!
//! A capsule (a segment swept by a sphere) is the cheapest shape whose distance to another is
//! exact and smooth: the closest points of two segments, minus the two radii. An arm is one
//! capsule per link, between consecutive joint origins of its DH chain, so the shape follows
//! the same model the controller moves; the radii come from the collision cylinders of
//! Rethink's URDF (6 cm around every arm link, 4 cm around the hand). The body is a capsule
//! up the torso column and the two head spheres of that URDF.
//!
//! Everything here is pure: positions in, distances out, no allocation.

use nalgebra::{Isometry3, Vector3};

use crate::dh::DhChain;

/// A segment `a_m`–`b_m` swept by a sphere of `radius_m`; a sphere when `a_m == b_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    /// One end of the axis, m.
    pub a_m: Vector3<f64>,
    /// The other end, m.
    pub b_m: Vector3<f64>,
    /// Radius, m.
    pub radius_m: f64,
}

/// How far apart two capsules are, and where.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Separation {
    /// Surface to surface, m; negative when they overlap.
    pub gap_m: f64,
    /// The closest point on the first capsule's axis, m.
    pub on_first_m: Vector3<f64>,
    /// The closest point on the second capsule's axis, m.
    pub on_second_m: Vector3<f64>,
}

impl Separation {
    /// The unit direction from the second capsule toward the first (the way the first must
    /// move to open the gap); zero when the axes touch.
    pub fn away_from_second(&self) -> Vector3<f64> {
        let d = self.on_first_m - self.on_second_m;
        let n = d.norm();
        if n > 0.0 {
            d / n
        } else {
            Vector3::zeros()
        }
    }
}

impl Capsule {
    /// The separation of `self` from `other`.
    pub fn separation(&self, other: &Capsule) -> Separation {
        let (p, q) = closest_points(self.a_m, self.b_m, other.a_m, other.b_m);
        Separation {
            gap_m: (p - q).norm() - self.radius_m - other.radius_m,
            on_first_m: p,
            on_second_m: q,
        }
    }
}

/// The closest points of segments `p0–p1` and `q0–q1` (one on each), also when either is a
/// point or they are parallel.
pub fn closest_points(
    p0: Vector3<f64>,
    p1: Vector3<f64>,
    q0: Vector3<f64>,
    q1: Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    const TINY: f64 = 1e-12;
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.dot(&d1);
    let e = d2.dot(&d2);
    let f = d2.dot(&r);
    let (s, t) = if a <= TINY && e <= TINY {
        (0.0, 0.0)
    } else if a <= TINY {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e <= TINY {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            // Parallel segments (denom 0): any s works; start from p0's end.
            let mut s = if denom > TINY * a * e {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    (p0 + d1 * s, q0 + d2 * t)
}

/// The smallest separation between any capsule of `first` and any of `second`; `None` when
/// either is empty.
pub fn closest_pair(first: &[Capsule], second: &[Capsule]) -> Option<Separation> {
    let mut best: Option<Separation> = None;
    for a in first {
        for b in second {
            let s = a.separation(b);
            if best.is_none_or(|x| s.gap_m < x.gap_m) {
                best = Some(s);
            }
        }
    }
    best
}

/// Number of link capsules of a seven-joint arm: base to each of the seven joint frames, and
/// the last frame to the tool.
pub const ARM_CAPSULES: usize = 8;

/// Radii of the arm's link capsules, m: the URDF's 6 cm collision cylinders on every link,
/// 4 cm around the hand.
pub const BAXTER_LINK_RADII_M: [f64; ARM_CAPSULES] =
    [0.06, 0.06, 0.06, 0.06, 0.06, 0.06, 0.06, 0.04];

/// The first link capsule that can reach the robot's own body: the shoulder's capsules sit
/// on the torso by construction, the forearm and hand do not.
pub const FIRST_FREE_LINK: usize = 4;

/// The link capsules of a seven-joint arm at `q_rad`, in the chain's reference frame
/// (Baxter's `base` for both arms), with `radii_m` per link.
pub fn arm_capsules(
    chain: &DhChain<7>,
    q_rad: &[f64; 7],
    radii_m: &[f64; ARM_CAPSULES],
) -> [Capsule; ARM_CAPSULES] {
    let frames = chain.frames(q_rad);
    let tool = chain.fk(q_rad);
    let point = |i: usize| -> Vector3<f64> {
        match i {
            0 => chain.base.translation.vector,
            1..=7 => frames[i - 1].translation.vector,
            _ => tool.translation.vector,
        }
    };
    core::array::from_fn(|i| Capsule {
        a_m: point(i),
        b_m: point(i + 1),
        radius_m: radii_m[i],
    })
}

/// Baxter's body in its `base` frame: a capsule up the torso column (between the arm mounts,
/// clear of the shoulders) and the URDF's two head collision spheres (22 cm, centred
/// 0.75 m up). An approximation of the torso mesh, conservative in front of the chest.
pub fn baxter_body() -> [Capsule; 3] {
    let head = |y: f64| {
        let c = Vector3::new(0.04, y, 0.75);
        Capsule {
            a_m: c,
            b_m: c,
            radius_m: 0.22,
        }
    };
    [
        Capsule {
            a_m: Vector3::new(-0.03, 0.0, -0.35),
            b_m: Vector3::new(-0.03, 0.0, 0.45),
            radius_m: 0.12,
        },
        head(0.04),
        head(-0.04),
    ]
}

/// A capsule moved by `iso` (e.g. into another robot's frame).
pub fn transformed(c: &Capsule, iso: &Isometry3<f64>) -> Capsule {
    Capsule {
        a_m: iso.transform_point(&c.a_m.into()).coords,
        b_m: iso.transform_point(&c.b_m.into()).coords,
        radius_m: c.radius_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baxter::{baxter_arm, mirror_joints, BaxterLengths, Side};
    use crate::rng::SplitMix64;

    /// Baxter's neutral pose (left arm).
    const NEUTRAL_Q_RAD: [f64; 7] = [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0];

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    #[test]
    fn closest_points_of_crossing_parallel_and_degenerate_segments() {
        // Crossing at right angles 1 m apart.
        let (p, q) = closest_points(v(-1., 0., 0.), v(1., 0., 0.), v(0., -1., 1.), v(0., 1., 1.));
        assert!((p - v(0., 0., 0.)).norm() < 1e-12 && (q - v(0., 0., 1.)).norm() < 1e-12);
        // Parallel, overlapping in x: 0.5 m apart.
        let (p, q) = closest_points(
            v(0., 0., 0.),
            v(1., 0., 0.),
            v(0.5, 0.5, 0.),
            v(2., 0.5, 0.),
        );
        assert!(((p - q).norm() - 0.5).abs() < 1e-12);
        // Beyond an end: the end is the closest point.
        let (p, q) = closest_points(v(0., 0., 0.), v(1., 0., 0.), v(2., 1., 0.), v(3., 1., 0.));
        assert!((p - v(1., 0., 0.)).norm() < 1e-12 && (q - v(2., 1., 0.)).norm() < 1e-12);
        // A point against a segment, and two points.
        let (p, q) = closest_points(v(0.5, 2., 0.), v(0.5, 2., 0.), v(0., 0., 0.), v(1., 0., 0.));
        assert!((p - v(0.5, 2., 0.)).norm() < 1e-12 && (q - v(0.5, 0., 0.)).norm() < 1e-12);
        let (p, q) = closest_points(v(1., 1., 1.), v(1., 1., 1.), v(0., 0., 0.), v(0., 0., 0.));
        assert!(((p - q).norm() - 3f64.sqrt()).abs() < 1e-12);
    }

    /// Against a brute-force search over 200 × 200 points of each segment: never farther
    /// than the grid's resolution allows, never nearer than the truth.
    #[test]
    fn closest_points_agree_with_a_brute_force_search() {
        let mut rng = SplitMix64::new(7);
        let mut r = || {
            v(
                rng.uniform(-1., 1.),
                rng.uniform(-1., 1.),
                rng.uniform(-1., 1.),
            )
        };
        for _ in 0..200 {
            let (p0, p1, q0, q1) = (r(), r(), r(), r());
            let (p, q) = closest_points(p0, p1, q0, q1);
            let exact = (p - q).norm();
            let mut brute = f64::MAX;
            const N: usize = 200;
            for i in 0..=N {
                let a = p0 + (p1 - p0) * (i as f64 / N as f64);
                for j in 0..=N {
                    let b = q0 + (q1 - q0) * (j as f64 / N as f64);
                    brute = brute.min((a - b).norm());
                }
            }
            // The grid is within 2·(3.5 m / 200) / 2 of the true closest pair.
            assert!(exact <= brute + 1e-12, "{exact} > {brute}");
            assert!(brute - exact < 0.02, "{exact} vs {brute}");
        }
    }

    #[test]
    fn the_arms_at_neutral_are_well_apart_and_reaching_across_they_meet() {
        let left = baxter_arm(Side::Left, BaxterLengths::Urdf);
        let right = baxter_arm(Side::Right, BaxterLengths::Urdf);
        let gap = |ql: &[f64; 7], qr: &[f64; 7]| {
            closest_pair(
                &arm_capsules(&left, ql, &BAXTER_LINK_RADII_M),
                &arm_capsules(&right, qr, &BAXTER_LINK_RADII_M),
            )
            .unwrap()
            .gap_m
        };
        let neutral_gap = gap(&NEUTRAL_Q_RAD, &mirror_joints(&NEUTRAL_Q_RAD));
        assert!(neutral_gap > 0.2, "{neutral_gap}");
        // Each shoulder turned 1.2 rad in toward the midline (s0 −1.2 left, +1.2 right, from
        // mounts yawed 0.79 rad outward): the forearms cross in front of the chest.
        let mut ql = NEUTRAL_Q_RAD;
        ql[0] = -1.2;
        let qr = mirror_joints(&ql);
        let crossed = gap(&ql, &qr);
        assert!(crossed < 0.0, "{crossed}");
    }

    #[test]
    fn the_body_is_clear_of_the_arm_at_neutral() {
        let left = baxter_arm(Side::Left, BaxterLengths::Urdf);
        let caps = arm_capsules(&left, &NEUTRAL_Q_RAD, &BAXTER_LINK_RADII_M);
        let s = closest_pair(&caps[FIRST_FREE_LINK..], &baxter_body()).unwrap();
        assert!(s.gap_m > 0.05, "{}", s.gap_m);
        // Separation's direction points from the body toward the arm (+y for the left arm).
        assert!(s.away_from_second().y > 0.0);
    }
}
