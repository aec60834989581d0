//! Equation (10): the force the operator feels, `f = K_f (x_s − x_d)`.
//!
//! It points from where the operator asks the slave to be toward where the slave actually
//! is, so the stylus is pulled toward the slave, with a magnitude proportional to the
//! tracking error. The norm is clamped (a haptic device has a peak force it must never be
//! asked for). The law is computed in the slave frame and can be turned into the master's
//! aligned frame and into the device frame for writing `HD_CURRENT_FORCE`.

use nalgebra::{Point3, Vector3};

use crate::error::{check_finite, KinematicsError};
use crate::frames;
use crate::mapping::WorkspaceMapping;
use crate::math;

/// Stiffness and saturation of the rendered force.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct ForceLaw {
    /// `K_f`, newtons per metre of slave tracking error.
    pub k_f_n_per_m: f64,
    /// Largest force norm ever returned, newtons.
    pub max_force_n: f64,
}

impl ForceLaw {
    /// A validated law: `k_f ≥ 0`, `max_force > 0`, both finite.
    pub fn new(k_f_n_per_m: f64, max_force_n: f64) -> Result<Self, KinematicsError> {
        let law = Self {
            k_f_n_per_m,
            max_force_n,
        };
        law.validate()?;
        Ok(law)
    }

    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), KinematicsError> {
        check_finite("k_f_n_per_m", self.k_f_n_per_m)?;
        check_finite("max_force_n", self.max_force_n)?;
        if self.k_f_n_per_m < 0.0 {
            return Err(KinematicsError::InvalidParameter {
                name: "k_f_n_per_m",
                value: self.k_f_n_per_m,
                reason: "must not be negative",
            });
        }
        if self.max_force_n <= 0.0 {
            return Err(KinematicsError::InvalidParameter {
                name: "max_force_n",
                value: self.max_force_n,
                reason: "must be positive",
            });
        }
        Ok(())
    }

    /// `K_f (x_s − x_d)` in the slave frame, clamped to `max_force_n`. Non-finite input gives
    /// zero force (never a NaN to a motor).
    pub fn force(&self, x_slave_m: &Point3<f64>, x_desired_m: &Point3<f64>) -> Vector3<f64> {
        self.force_from_error(&(x_slave_m - x_desired_m))
    }

    /// The same from the error `x_s − x_d` directly (as the slave reports it).
    pub fn force_from_error(&self, error_m: &Vector3<f64>) -> Vector3<f64> {
        clamp_norm(error_m * self.k_f_n_per_m, self.max_force_n)
    }

    /// The force in the master's aligned frame (Baxter axes, equation 3 applied): the slave
    /// force turned back by the mapping's rotation `−δ`. Only the direction is mapped; the
    /// magnitude is `K_f` times the slave error, as in equation (10).
    pub fn force_in_master(
        &self,
        x_slave_m: &Point3<f64>,
        x_desired_m: &Point3<f64>,
        mapping: &WorkspaceMapping,
    ) -> Vector3<f64> {
        mapping.rotate_slave_to_master(&self.force(x_slave_m, x_desired_m))
    }

    /// The force in the Omni device frame (what `HD_CURRENT_FORCE` takes).
    pub fn force_in_device(
        &self,
        x_slave_m: &Point3<f64>,
        x_desired_m: &Point3<f64>,
        mapping: &WorkspaceMapping,
    ) -> Vector3<f64> {
        frames::baxter_to_omni_vector(&self.force_in_master(x_slave_m, x_desired_m, mapping))
    }
}

/// `v` scaled down so that its norm is at most `max`; non-finite input gives zero.
pub fn clamp_norm(v: Vector3<f64>, max: f64) -> Vector3<f64> {
    let n2 = v.norm_squared();
    if !n2.is_finite() {
        return Vector3::zeros();
    }
    if n2 > max * max {
        v * (max / math::sqrt(n2))
    } else {
        v
    }
}
