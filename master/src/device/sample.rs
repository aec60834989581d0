//! What a device and the controller exchange each servo frame: the sample read, the force to
//! render.
//!
//! Why a module of its own that imports nothing of the crate: the pure controller
//! ([`crate::control`]) consumes samples and produces forces but must not depend on the device
//! layer (its trait, errors and backends, whose configuration and errors reach up to the
//! program's configuration). Both sides import these values from here; [`crate::device`]
//! re-exports them, so `teleop_master::device::DeviceSample` is the path other crates use.

use nalgebra::Vector3;

/// The two stylus buttons.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DeviceButtons {
    /// Button 1 (dark grey, nearer the tip): operator present, the deadman.
    pub button1: bool,
    /// Button 2 (light grey): clutch.
    pub button2: bool,
}

/// One servo frame of a device, in the vendor's terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceSample {
    /// Actuator angles as OpenHaptics reports them (`HD_CURRENT_JOINT_ANGLES`), rad.
    pub joints_rad: [f64; 3],
    /// Gimbal angles (`HD_CURRENT_GIMBAL_ANGLES`), rad.
    pub gimbal_rad: [f64; 3],
    /// Button state.
    pub buttons: DeviceButtons,
    /// Encoders calibrated (`hdCheckCalibration() == HD_CALIBRATION_OK`). Positions of an
    /// uncalibrated device are meaningless; the controller refuses to engage on them.
    pub calibrated: bool,
}

impl DeviceSample {
    /// The raw angles in the kinematics crate's type.
    pub fn raw_angles(&self) -> teleop_kinematics::omni::OmniRawAngles {
        teleop_kinematics::omni::OmniRawAngles {
            joints_rad: self.joints_rad,
            gimbal_rad: self.gimbal_rad,
        }
    }

    /// True when every angle is a finite number.
    pub fn is_finite(&self) -> bool {
        self.joints_rad
            .iter()
            .chain(&self.gimbal_rad)
            .all(|v| v.is_finite())
    }
}

/// A force to render, in the OpenHaptics device axes (x right, y up, z toward the operator), N.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceCommand {
    /// Force on the stylus, N.
    pub force_n: Vector3<f64>,
}

impl ForceCommand {
    /// No force.
    pub const ZERO: ForceCommand = ForceCommand {
        force_n: Vector3::new(0.0, 0.0, 0.0),
    };
}
