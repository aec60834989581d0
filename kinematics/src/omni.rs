//! The Phantom Omni (Geomagic Touch) master: Table I of the paper, and the conversion from
//! what OpenHaptics reports to the DH joint angles of that table.
//!
//! OpenHaptics reports three "actuator" joint angles and three gimbal angles. They are not the
//! DH angles: the third joint is measured relative to ground (so `q3 = j3 − j2`), drivers flip
//! the waist sign, and the gimbal angles carry per-device offsets. Those signs and offsets are
//! therefore a calibration ([`OmniCalibration`]), loaded per device, not constants.

use core::f64::consts::FRAC_PI_2;

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

pub mod geometry;

use crate::dh::{DhChain, DhJoint};
use crate::error::{check_finite, KinematicsError};

/// L1 = L2 = 133.35 mm (Table I), in metres.
pub const OMNI_LINK_M: f64 = 0.133_35;

/// Joint names of the Omni chain (waist, shoulder, elbow, then the three gimbal joints).
pub const OMNI_JOINT_NAMES: [&str; 6] = [
    "waist",
    "shoulder",
    "elbow",
    "gimbal_yaw",
    "gimbal_pitch",
    "gimbal_roll",
];

const fn deg(v: f64) -> f64 {
    v * core::f64::consts::PI / 180.0
}

const fn omni_joint(a_m: f64, alpha_rad: f64, d_m: f64, lower_deg: f64, upper_deg: f64) -> DhJoint {
    DhJoint {
        a_m,
        alpha_rad,
        d_m,
        offset_rad: 0.0,
        lower_rad: deg(lower_deg),
        upper_rad: deg(upper_deg),
        // A passive device: its joints move as fast as the operator's hand.
        max_velocity_rad_s: f64::INFINITY,
    }
}

/// Table I, row by row (lengths in metres, limits as printed).
pub const OMNI_DH: [DhJoint; 6] = [
    omni_joint(0.0, FRAC_PI_2, 0.0, -60.0, 60.0),
    omni_joint(OMNI_LINK_M, 0.0, 0.0, 0.0, 105.0),
    omni_joint(0.0, -FRAC_PI_2, 0.0, -100.0, 100.0),
    omni_joint(0.0, FRAC_PI_2, -OMNI_LINK_M, -145.0, 145.0),
    omni_joint(0.0, -FRAC_PI_2, 0.0, -70.0, 70.0),
    omni_joint(0.0, FRAC_PI_2, 0.0, -145.0, 145.0),
];

/// Orientation of the DH frame 0 in the OpenHaptics device frame.
///
/// Frame 0 of Table I has z up (the waist axis) and x along the upper arm at `q1 = 0`, which
/// points from the device base toward the operator. The OpenHaptics frame has x to the
/// operator's right, y up and z toward the operator. So the DH x, y, z axes are the device's
/// z, x, y axes: a cyclic permutation, a proper rotation.
pub fn dh_to_device() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(Matrix3::new(
        0.0, 1.0, 0.0, //
        0.0, 0.0, 1.0, //
        1.0, 0.0, 0.0,
    ))
}

/// The Omni chain of Table I, with its base set so that [`DhChain::fk`] gives the stylus
/// (gimbal centre) pose in the OpenHaptics device axes (x right, y up, z toward the operator),
/// metres, origin at the intersection of the waist and shoulder axes. Equation (3) then
/// applies to it as printed (see [`crate::frames`]).
pub fn omni_chain() -> DhChain<6> {
    let base = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_rotation_matrix(&dh_to_device()),
    );
    DhChain {
        joints: OMNI_DH,
        base,
        tool: Isometry3::identity(),
        names: OMNI_JOINT_NAMES,
    }
}

/// Angles as OpenHaptics reports them: `HD_CURRENT_JOINT_ANGLES` and
/// `HD_CURRENT_GIMBAL_ANGLES`, radians.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct OmniRawAngles {
    /// Waist, shoulder and elbow actuator angles; the elbow is measured relative to ground.
    pub joints_rad: [f64; 3],
    /// The three gimbal angles.
    pub gimbal_rad: [f64; 3],
}

/// Per-device conversion from raw angles to the DH angles of Table I:
/// `q = sign ⊙ u + offset` with `u = (j1, j2, j3 − j2, g1, g2, g3)`.
///
/// Defaults: the waist sign is flipped (`−1`, as drivers do, so that a positive `q1` turns
/// the arm counter-clockwise seen from above), every other sign is `+1`, and every offset is
/// zero. The gimbal offsets differ between devices: measure them (stylus in the inkwell
/// reads the DH angles of the inkwell pose) and store them in the device's calibration file.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields, default))]
pub struct OmniCalibration {
    /// Sign of each DH joint, `±1`.
    pub sign: [f64; 6],
    /// Offset added after the sign, radians.
    pub offset_rad: [f64; 6],
}

impl Default for OmniCalibration {
    fn default() -> Self {
        Self {
            sign: [-1.0, 1.0, 1.0, 1.0, 1.0, 1.0],
            offset_rad: [0.0; 6],
        }
    }
}

impl OmniCalibration {
    /// Checks that signs are `±1` and offsets finite.
    pub fn validate(&self) -> Result<(), KinematicsError> {
        for &s in &self.sign {
            if s != 1.0 && s != -1.0 {
                return Err(KinematicsError::InvalidParameter {
                    name: "sign",
                    value: s,
                    reason: "must be 1 or -1",
                });
            }
        }
        for &o in &self.offset_rad {
            check_finite("offset_rad", o)?;
        }
        Ok(())
    }
}

/// DH angles of Table I from raw OpenHaptics angles (no clamping: the device is the truth).
pub fn raw_to_dh(raw: &OmniRawAngles, cal: &OmniCalibration) -> [f64; 6] {
    let [j1, j2, j3] = raw.joints_rad;
    let [g1, g2, g3] = raw.gimbal_rad;
    let u = [j1, j2, j3 - j2, g1, g2, g3];
    core::array::from_fn(|i| cal.sign[i] * u[i] + cal.offset_rad[i])
}

/// Raw OpenHaptics angles from DH angles: the inverse of [`raw_to_dh`] (for simulators and
/// replays that think in DH angles).
pub fn dh_to_raw(q_rad: &[f64; 6], cal: &OmniCalibration) -> OmniRawAngles {
    let u: [f64; 6] = core::array::from_fn(|i| (q_rad[i] - cal.offset_rad[i]) * cal.sign[i]);
    OmniRawAngles {
        joints_rad: [u[0], u[1], u[2] + u[1]],
        gimbal_rad: [u[3], u[4], u[5]],
    }
}
