//! Equation (5): the workspace mapping from the aligned Omni position (millimetres) to a
//! Baxter target (metres, `base` frame), its inverse, and the fit that chooses its
//! parameters (in [`fit`]).
//!
//! `p_s = Rz(δ)·(S ⊙ p_m + T)`: a per-axis scale `S` turns the Omni's ~0.3 m workspace into
//! the arm's ~1 m one, `T` places it, and δ turns it about the vertical (Baxter's arm mounts
//! are yawed ±45°, so δ = π/4 for the paper's left arm). The input `p_m` is the stylus
//! position after equation (3) ([`crate::frames::aligned_position_mm`]).

pub mod fit;
pub mod grid;

use core::f64::consts::FRAC_PI_4;

use nalgebra::{Point3, Rotation3, Vector3};

use crate::error::{check_finite, KinematicsError};

/// The parameters of equation (5).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct WorkspaceMapping {
    /// Rotation δ about Baxter's z axis, radians.
    pub delta_rad: f64,
    /// Per-axis scale `S`, metres of slave motion per millimetre of master motion.
    pub scale_m_per_mm: Vector3<f64>,
    /// Translation `T`, metres (applied before the rotation, as printed).
    pub translation_m: Vector3<f64>,
}

impl WorkspaceMapping {
    /// The paper's values for the left arm: δ = π/4, S = (0.0041, 0.0040, 0.0041),
    /// T = (0.701, 0.210, 0.129).
    pub fn paper_left() -> Self {
        Self {
            delta_rad: FRAC_PI_4,
            scale_m_per_mm: Vector3::new(0.0041, 0.0040, 0.0041),
            translation_m: Vector3::new(0.701, 0.210, 0.129),
        }
    }

    /// The fitted mapping for the left arm with Table II's lengths: what
    /// [`fit::fit`] returns on the default clouds ([`fit::FitConfig::default`]). Reachable
    /// share 99.56 %, usable volume 1.61 m³ (paper preset: 54.05 %, 0.69 m³).
    pub fn fitted_left() -> Self {
        Self {
            delta_rad: 1.0329,
            scale_m_per_mm: Vector3::new(
                0.004_437_037_925_005_068,
                0.004_350_037_181_377_517,
                0.004_437_037_925_005_068,
            ),
            translation_m: Vector3::new(
                0.039_661_977_126_989_156,
                0.091_323_744_053_118_02,
                0.127_664_711_340_064_9,
            ),
        }
    }

    /// The fitted mapping for the right arm (Table II lengths, default clouds). Reachable
    /// share 99.0 %, usable volume 1.70 m³.
    pub fn fitted_right() -> Self {
        Self {
            delta_rad: -1.0179,
            scale_m_per_mm: Vector3::new(
                0.004_527_589_719_392_927,
                0.004_527_589_719_392_927,
                0.004_438_813_450_385_222,
            ),
            translation_m: Vector3::new(
                -0.035_377_819_757_518_09,
                -0.073_119_467_976_888_08,
                0.112_570_963_317_126_45,
            ),
        }
    }

    /// Checks that every number is finite and every scale positive.
    pub fn validate(&self) -> Result<(), KinematicsError> {
        check_finite("delta_rad", self.delta_rad)?;
        for i in 0..3 {
            check_finite("scale_m_per_mm", self.scale_m_per_mm[i])?;
            check_finite("translation_m", self.translation_m[i])?;
            if self.scale_m_per_mm[i] <= 0.0 {
                return Err(KinematicsError::InvalidParameter {
                    name: "scale_m_per_mm",
                    value: self.scale_m_per_mm[i],
                    reason: "every axis scale must be positive",
                });
            }
        }
        Ok(())
    }

    /// `Rz(δ)`.
    pub fn rotation(&self) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&Vector3::z_axis(), self.delta_rad)
    }

    /// Equation (5): aligned master position (mm) → slave target (m).
    pub fn master_to_slave(&self, p_master_mm: &Point3<f64>) -> Point3<f64> {
        Point3::from(
            self.rotation()
                * (self.scale_m_per_mm.component_mul(&p_master_mm.coords) + self.translation_m),
        )
    }

    /// The inverse of equation (5): slave position (m) → aligned master position (mm).
    pub fn slave_to_master(&self, p_slave_m: &Point3<f64>) -> Point3<f64> {
        let unrotated = self.rotation().inverse() * p_slave_m.coords - self.translation_m;
        Point3::from(unrotated.component_div(&self.scale_m_per_mm))
    }

    /// A master displacement (mm) as the slave displacement it commands (m).
    pub fn vector_master_to_slave(&self, v_master_mm: &Vector3<f64>) -> Vector3<f64> {
        self.rotation() * self.scale_m_per_mm.component_mul(v_master_mm)
    }

    /// A slave displacement (m) as the master displacement (mm) that would command it: the
    /// direction and length of a slave-frame vector seen in master coordinates.
    pub fn vector_slave_to_master(&self, v_slave: &Vector3<f64>) -> Vector3<f64> {
        (self.rotation().inverse() * v_slave).component_div(&self.scale_m_per_mm)
    }

    /// A slave-frame vector turned into the master's axes without scaling (for forces,
    /// whose magnitude is set by the force law, not by the position scale).
    pub fn rotate_slave_to_master(&self, v_slave: &Vector3<f64>) -> Vector3<f64> {
        self.rotation().inverse() * v_slave
    }
}

impl Default for WorkspaceMapping {
    /// The paper's left-arm preset.
    fn default() -> Self {
        Self::paper_left()
    }
}
