//! Haptic devices: the trait, the samples they produce and the backends.
//!
//! A sample is what OpenHaptics reports for one servo frame: the three actuator ("joint")
//! angles and the three gimbal angles as the vendor defines them (not DH angles: converting
//! them is the controller's job, with the device's calibration), the two stylus buttons, and
//! whether the encoders are calibrated. The sample and the force are defined in a leaf module
//! below the controller (`sample`, re-exported here). Backends: [`sim`] (a scripted operator with a hand
//! model), [`replay`] (a recording played back verbatim) and [`openhaptics`] (a real Omni).

mod haptic_device;
pub mod openhaptics;
pub mod recording;
pub mod replay;
pub(crate) mod sample;
pub mod sim;

pub use haptic_device::{HapticDevice, ServoCallback, ServoTiming};
pub use sample::{DeviceButtons, DeviceSample, ForceCommand};

/// Static facts about a device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceInfo {
    /// Backend name, for logs and errors.
    pub name: &'static str,
    /// Peak force the device can render, N, when it reports one (`HD_NOMINAL_MAX_FORCE`).
    pub max_force_n: Option<f64>,
    /// Most damping the device renders stably, N·s/m, when it reports it
    /// (`HD_NOMINAL_MAX_DAMPING`): the ceiling of the passivity controller's injection.
    pub max_damping_n_s_per_m: Option<f64>,
    /// Servo rate the device runs at (self-clocked) or expects (polled), Hz.
    pub servo_rate_hz: f64,
}

/// Errors of device backends.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DeviceError {
    /// `run_scheduler` on a device that is polled.
    #[error("device `{device}` is polled: it has no scheduler of its own")]
    NotSelfClocked {
        /// Backend name.
        device: &'static str,
    },
    /// A force with a non-finite component was written.
    #[error("non-finite force [{x}, {y}, {z}] N written to `{device}`")]
    NonFiniteForce {
        /// Backend name.
        device: &'static str,
        /// Components.
        x: f64,
        /// Components.
        y: f64,
        /// Components.
        z: f64,
    },
    /// A recording has ended (replay).
    #[error("recording of `{device}` ended at {end_s} s")]
    RecordingEnded {
        /// Backend name.
        device: &'static str,
        /// Last time in the recording, s.
        end_s: f64,
    },
    /// A backend's own error (the OpenHaptics backend's `HdError`, for one), boxed: this
    /// module is below every backend and names none of them; whoever needs the details
    /// downcasts. Displayed as the backend wrote it.
    #[error(transparent)]
    Backend(Box<dyn std::error::Error + Send + Sync>),
    /// The vendor driver reported an error.
    #[error("device `{device}` failed: {reason}")]
    Driver {
        /// Backend name.
        device: &'static str,
        /// What the driver said.
        reason: String,
    },
}

/// Checks a force before it reaches a device.
pub(crate) fn check_force(device: &'static str, force: &ForceCommand) -> Result<(), DeviceError> {
    let f = force.force_n;
    if f.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(DeviceError::NonFiniteForce {
            device,
            x: f.x,
            y: f.y,
            z: f.z,
        })
    }
}
