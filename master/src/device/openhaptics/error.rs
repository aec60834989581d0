//! What can go wrong in the OpenHaptics backend, by call: a library that will not load, a
//! driver call that fails, a scheduler that stalls. Why one enum: the program reports any of
//! them as the device's error (`DeviceError::Backend`) and the message names the call.

use super::ffi::{self, HdErrorInfo};
use crate::device::DeviceError;

/// Errors of the OpenHaptics backend.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HdError {
    /// The library could not be opened.
    #[error(
        "cannot load the OpenHaptics library `{library}` ({reason}); install OpenHaptics for \
         Linux (it provides libHD.so) and the Touch device driver, or give the library's path \
         with --hd-library or `[device.openhaptics] library`"
    )]
    LibraryMissing {
        /// What was opened.
        library: String,
        /// The dynamic linker's message.
        reason: String,
    },
    /// A function the backend needs is not in the library.
    #[error(
        "`{library}` has no `{symbol}` ({reason}): not the OpenHaptics HD library, or an older \
         one; install OpenHaptics 3.x and point --hd-library at its libHD.so"
    )]
    SymbolMissing {
        /// What was opened.
        library: String,
        /// The missing function.
        symbol: &'static str,
        /// The dynamic linker's message.
        reason: String,
    },
    /// The configured device name cannot be passed to C.
    #[error("device name {name:?} contains a NUL byte")]
    BadDeviceName {
        /// The name.
        name: String,
    },
    /// `hdInitDevice` failed.
    #[error(
        "hdInitDevice({device}) failed: {code_name} (0x{code:04x}, driver code {internal}); is \
         the device plugged in, powered and set up (Geomagic Touch Setup), and no other program \
         using it?"
    )]
    InitFailed {
        /// Device name asked for.
        device: String,
        /// `HDErrorInfo.errorCode`.
        code: u32,
        /// Its name.
        code_name: &'static str,
        /// `HDErrorInfo.internalErrorCode`.
        internal: i32,
    },
    /// Another HD call failed outside the servo loop.
    #[error("{call} failed: {code_name} (0x{code:04x}, driver code {internal})")]
    CallFailed {
        /// The call.
        call: &'static str,
        /// `HDErrorInfo.errorCode`.
        code: u32,
        /// Its name.
        code_name: &'static str,
        /// `HDErrorInfo.internalErrorCode`.
        internal: i32,
    },
    /// The device reported a force limit that cannot be right.
    #[error("the device reports {what} = {value} N, which is not a usable force limit")]
    BadForceLimit {
        /// `HD_NOMINAL_MAX_FORCE` or `HD_NOMINAL_MAX_CONTINUOUS_FORCE`.
        what: &'static str,
        /// Value read.
        value: f64,
    },
    /// Calibration never became OK.
    #[error(
        "the device is not calibrated ({state_name}, 0x{state:04x}) after {waited_s} s: put the \
         stylus in the inkwell (or calibrate it in Geomagic Touch Diagnostic) and start again"
    )]
    NotCalibrated {
        /// Last `hdCheckCalibration` result.
        state: u32,
        /// Its name.
        state_name: &'static str,
        /// How long the backend waited, s.
        waited_s: f64,
    },
    /// The driver reported an error in a servo frame.
    #[error(
        "the device failed in the servo loop after {frame} frames: {code_name} (0x{code:04x}, \
         driver code {internal}); forces stopped and the master disengaged"
    )]
    ServoFault {
        /// Frames run before the fault.
        frame: u64,
        /// `HDErrorInfo.errorCode`.
        code: u32,
        /// Its name.
        code_name: &'static str,
        /// `HDErrorInfo.internalErrorCode`.
        internal: i32,
    },
    /// The servo panicked inside the callback.
    #[error("the servo callback panicked after {frame} frames; forces stopped")]
    ServoPanicked {
        /// Frames run before the panic.
        frame: u64,
    },
    /// The scheduler stopped calling the servo.
    #[error(
        "the OpenHaptics scheduler has not called the servo for {stalled_ms} ms; forces stopped"
    )]
    SchedulerStalled {
        /// How long it had been silent, ms.
        stalled_ms: u64,
    },
    /// The device was already shut down.
    #[error("the device has been shut down")]
    Closed,
}

impl From<HdError> for DeviceError {
    fn from(e: HdError) -> DeviceError {
        DeviceError::Backend(Box::new(e))
    }
}

pub(super) fn call_failed(call: &'static str, e: HdErrorInfo) -> HdError {
    HdError::CallFailed {
        call,
        code: e.error_code,
        code_name: ffi::error_name(e.error_code),
        internal: e.internal_error_code,
    }
}
