//! Equation (3): the constant rotation between the Omni's device axes and Baxter's axes.
//!
//! The paper aligns the Omni's transform as
//! `A_o' = Rz(π/2)·Rx(π/2) · A_o · Ry(π/2)·Rz(π/2)·diag(1, −1, −1)`. The left factor turns
//! positions and directions from the OpenHaptics axes (x right, y up, z toward the operator)
//! into Baxter's axes (x forward, y left, z up): device up becomes Baxter up, toward the
//! operator becomes Baxter forward, the operator's right becomes Baxter's left (Fig. 5). The
//! right factor re-labels the stylus axes; `diag(1, −1, −1)` is a rotation by π about x, so
//! both factors are proper rotations and `A_o'` stays a rigid transform.
//!
//! Combined with the Omni chain's base ([`crate::omni::dh_to_device`]), the DH frame 0 of
//! Table I ends up with the same axes as Baxter's, which is why equation (5) needs only the
//! yaw δ of the arm mount.

use core::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Point3, Rotation3, Vector3};

/// `Rz(π/2)·Rx(π/2)`: Omni device axes → Baxter axes (the left factor of equation 3).
pub fn omni_to_baxter() -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2)
}

/// `Ry(π/2)·Rz(π/2)·diag(1, −1, −1)`: the stylus axes re-labelled (the right factor).
pub fn omni_tool_alignment() -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::y_axis(), FRAC_PI_2)
        * Rotation3::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), PI)
}

/// Equation (3) on a pose in the Omni device frame: the same pose in Baxter's axes (same
/// units as the input).
pub fn align_omni_pose(pose_device: &Isometry3<f64>) -> Isometry3<f64> {
    let left = omni_to_baxter();
    let right = omni_tool_alignment();
    let rotation = left * pose_device.rotation.to_rotation_matrix() * right;
    Isometry3::from_parts(
        (left * pose_device.translation.vector).into(),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// The aligned stylus position in millimetres (the input of equation 5) from a device-frame
/// pose in metres, as [`crate::omni::omni_chain`]'s FK gives it.
pub fn aligned_position_mm(pose_device_m: &Isometry3<f64>) -> Point3<f64> {
    Point3::from(omni_to_baxter() * pose_device_m.translation.vector * 1000.0)
}

/// A vector in Baxter's axes seen in the Omni device axes (for writing a force to the device).
pub fn baxter_to_omni_vector(v_baxter: &Vector3<f64>) -> Vector3<f64> {
    omni_to_baxter().inverse() * v_baxter
}
