//! Direct joint-angle mapping (section IV.A): Omni q1…q6 drive Baxter s0, s1, e1, w0, w1, w2
//! one by one, with e0 held at 0 (the paper fixes the third joint so that the two arms have
//! the same structure).

use core::f64::consts::FRAC_PI_2;

use crate::dh::DhChain;
use crate::error::{check_finite, KinematicsError};

/// The Baxter joint each Omni joint drives: s0, s1, e1, w0, w1, w2.
pub const BAXTER_TARGET_JOINTS: [usize; 6] = [0, 1, 3, 4, 5, 6];

/// Index of e0, held at [`JointMapping::e0_rad`].
pub const E0_INDEX: usize = 2;

/// `baxter[BAXTER_TARGET_JOINTS[i]] = sign[i]·scale[i]·omni[i] + offset[i]`, then clamped.
///
/// Defaults (from the two DH tables, both in Baxter's axes after equation 3): the waist and
/// s0 turn the same way; the Omni shoulder lifts with positive q2 while Baxter's s1 lifts
/// with negative values (sign −1); the Omni elbow is square at q3 = 0 and opens with positive
/// q3, Baxter's e1 is straight at 0 and bends with positive values, so `e1 = π/2 − q3`; the
/// wrist joints map one to one. Scales are 1.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields, default))]
pub struct JointMapping {
    /// Sign per Omni joint, `±1`.
    pub sign: [f64; 6],
    /// Scale per Omni joint (positive).
    pub scale: [f64; 6],
    /// Offset per Omni joint, radians, added after sign and scale.
    pub offset_rad: [f64; 6],
    /// The value e0 is held at (the paper: 0).
    pub e0_rad: f64,
}

impl Default for JointMapping {
    fn default() -> Self {
        Self {
            sign: [1.0, -1.0, -1.0, 1.0, 1.0, 1.0],
            scale: [1.0; 6],
            offset_rad: [0.0, 0.0, FRAC_PI_2, 0.0, 0.0, 0.0],
            e0_rad: 0.0,
        }
    }
}

impl JointMapping {
    /// Checks signs (±1), scales (positive) and offsets (finite).
    pub fn validate(&self) -> Result<(), KinematicsError> {
        for i in 0..6 {
            if self.sign[i] != 1.0 && self.sign[i] != -1.0 {
                return Err(KinematicsError::InvalidParameter {
                    name: "sign",
                    value: self.sign[i],
                    reason: "must be 1 or -1",
                });
            }
            check_finite("scale", self.scale[i])?;
            if self.scale[i] <= 0.0 {
                return Err(KinematicsError::InvalidParameter {
                    name: "scale",
                    value: self.scale[i],
                    reason: "must be positive",
                });
            }
            check_finite("offset_rad", self.offset_rad[i])?;
        }
        check_finite("e0_rad", self.e0_rad)
    }

    /// Baxter joint targets for Omni DH angles, clamped into `chain`'s limits. A non-finite
    /// Omni angle is treated as 0 rad (callers that must refuse such input use
    /// [`JointMapping::try_map`]).
    pub fn map(&self, omni_q_rad: &[f64; 6], chain: &DhChain<7>) -> [f64; 7] {
        let mut q = [0.0; 7];
        q[E0_INDEX] = self.e0_rad;
        for (i, &target) in BAXTER_TARGET_JOINTS.iter().enumerate() {
            let v = if omni_q_rad[i].is_finite() {
                omni_q_rad[i]
            } else {
                0.0
            };
            q[target] = self.sign[i] * self.scale[i] * v + self.offset_rad[i];
        }
        chain.clamp_to_limits(&q)
    }

    /// As [`JointMapping::map`], but a non-finite Omni angle is an error.
    pub fn try_map(
        &self,
        omni_q_rad: &[f64; 6],
        chain: &DhChain<7>,
    ) -> Result<[f64; 7], KinematicsError> {
        for &v in omni_q_rad {
            check_finite("omni_q_rad", v)?;
        }
        Ok(self.map(omni_q_rad, chain))
    }
}
