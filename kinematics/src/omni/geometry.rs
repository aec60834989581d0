//! Closed-form position kinematics of the Omni's first three joints (Table I), and the
//! inverse of the raw-angle conversion.
//!
//! The simulated operator moves the stylus in Cartesian space and must report what a real
//! device would: raw actuator and gimbal angles. Joints 4–6 form a spherical wrist, so the
//! wrist centre depends on `q1..q3` only and has a closed-form inverse:
//!
//! ```text
//! r = L1 cos q2 + L2 sin(q2 + q3)      p = (r cos q1, r sin q1, h)
//! h = L1 sin q2 − L2 cos(q2 + q3)
//! ```
//!
//! (standard DH with the rows of Table I: α1 = π/2, a2 = L1, α3 = −π/2, d4 = −L2), in the
//! DH frame 0. The `_device` variants work in the OpenHaptics device axes (x right, y up,
//! z toward the operator), the frame of [`omni_chain`](super::omni_chain)'s FK and of the
//! forces written to a device. It lives next to the Omni model because it is the same
//! Table I, and pure math like the rest of it: the master's simulated operator and replay
//! device use it, and so may any other crate without depending on the master.

use nalgebra::Point3;

use super::dh_to_device;
use crate::math;

/// Omni link lengths L1 = L2, m (Table I).
pub const OMNI_LINK_M: f64 = 0.13335;

/// DH joint limits of the Omni's position joints, rad (Table I: ±60°, 0–105°, ±100°).
pub const POSITION_LIMITS_RAD: [(f64, f64); 3] = [
    (-60.0 * DEG, 60.0 * DEG),
    (0.0, 105.0 * DEG),
    (-100.0 * DEG, 100.0 * DEG),
];

/// DH limits of the gimbal joints, rad (Table I: ±145°, ±70°, ±145°).
pub const GIMBAL_LIMITS_RAD: [(f64, f64); 3] = [
    (-145.0 * DEG, 145.0 * DEG),
    (-70.0 * DEG, 70.0 * DEG),
    (-145.0 * DEG, 145.0 * DEG),
];

const DEG: f64 = core::f64::consts::PI / 180.0;

/// Wrist-centre position for DH angles `q1..q3`, m, in the DH base frame.
pub fn wrist_position_m(q_rad: &[f64; 3]) -> Point3<f64> {
    let [q1, q2, q3] = *q_rad;
    let r = OMNI_LINK_M * math::cos(q2) + OMNI_LINK_M * math::sin(q2 + q3);
    let h = OMNI_LINK_M * math::sin(q2) - OMNI_LINK_M * math::cos(q2 + q3);
    Point3::new(r * math::cos(q1), r * math::sin(q1), h)
}

/// Result of the position inverse kinematics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionIk {
    /// DH angles `q1..q3`, rad, clamped into [`POSITION_LIMITS_RAD`].
    pub q_rad: [f64; 3],
    /// True when the target was out of reach or outside the limits and the answer is the
    /// nearest pose the mechanism allows (a mechanical stop).
    pub clamped: bool,
}

/// DH angles `q1..q3` that put the wrist centre at `p_m` (DH base frame, m).
///
/// Of the up to four solutions (waist in front or folded back, two elbow branches) the first
/// inside the limits is returned, the usual one (wrist in front, elbow below) first. Targets
/// beyond reach or outside the limits give the usual branch clamped into the limits, flagged.
/// Never returns non-finite angles for finite input.
pub fn wrist_ik(p_m: &Point3<f64>) -> PositionIk {
    use core::f64::consts::{FRAC_PI_2, PI};
    let (l1, l2) = (OMNI_LINK_M, OMNI_LINK_M);
    let rho = math::sqrt(p_m.x * p_m.x + p_m.y * p_m.y);
    let h = p_m.z;
    let d2 = rho * rho + h * h;
    let cos_beta_raw = (d2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
    let out_of_reach = !(-1.0..=1.0).contains(&cos_beta_raw);
    let acos_beta = math::acos(cos_beta_raw.clamp(-1.0, 1.0));
    let q1_front = if rho > 1e-12 {
        math::atan2(p_m.y, p_m.x)
    } else {
        0.0
    };
    let wrap = |a: f64| {
        let mut a = a % (2.0 * PI);
        if a > PI {
            a -= 2.0 * PI;
        } else if a <= -PI {
            a += 2.0 * PI;
        }
        a
    };
    // Candidates, most usual first: wrist in front of the waist axis (r > 0) or folded back
    // (waist turned by π, r < 0); elbow with beta = q3 − π/2 below or above the forearm line.
    let mut first = None;
    for (q1, r) in [(q1_front, rho), (wrap(q1_front + PI), -rho)] {
        for beta in [-acos_beta, acos_beta] {
            let q3 = wrap(FRAC_PI_2 + beta);
            let q2 = wrap(
                math::atan2(h, r) - math::atan2(l2 * math::sin(beta), l1 + l2 * math::cos(beta)),
            );
            let q = [q1, q2, q3];
            let inside = q
                .iter()
                .zip(POSITION_LIMITS_RAD)
                .all(|(v, (lo, hi))| *v >= lo - 1e-12 && *v <= hi + 1e-12);
            if inside && !out_of_reach {
                return PositionIk {
                    q_rad: core::array::from_fn(|i| {
                        q[i].clamp(POSITION_LIMITS_RAD[i].0, POSITION_LIMITS_RAD[i].1)
                    }),
                    clamped: false,
                };
            }
            first.get_or_insert(q);
        }
    }
    // Nothing inside the limits (or out of reach): the usual branch, clamped — a
    // mechanical stop.
    let q = first.unwrap_or([0.0; 3]);
    PositionIk {
        q_rad: core::array::from_fn(|i| {
            q[i].clamp(POSITION_LIMITS_RAD[i].0, POSITION_LIMITS_RAD[i].1)
        }),
        clamped: true,
    }
}

/// Wrist-centre position in the device axes, m.
pub fn wrist_position_device_m(q_rad: &[f64; 3]) -> Point3<f64> {
    dh_to_device() * wrist_position_m(q_rad)
}

/// [`wrist_ik`] for a position in the device axes, m.
pub fn wrist_ik_device(p_device_m: &Point3<f64>) -> PositionIk {
    wrist_ik(&(dh_to_device().inverse() * p_device_m))
}
