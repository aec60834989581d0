//! The one trait every haptic backend implements.
//!
//! Two kinds of device exist and the controller must not care which one it runs on:
//!
//! * **polled** devices (the simulated operator, a replayed recording) are driven by our own
//!   1 kHz thread: it calls [`HapticDevice::read`], hands the sample to the servo, and writes
//!   the returned force with [`HapticDevice::write_force`];
//! * **self-clocked** devices (OpenHaptics: its scheduler calls a callback at 1 kHz from its
//!   own thread) own the servo timing: [`HapticDevice::run_scheduler`] blocks while the device's
//!   scheduler calls [`ServoCallback::servo`] once per frame with the frame's sample.
//!
//! Both paths end in the same [`ServoCallback`], so the pure controller behind it is the same.

use std::sync::atomic::AtomicBool;

use super::{DeviceError, DeviceInfo, DeviceSample, ForceCommand};

/// Who decides when a servo tick happens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServoTiming {
    /// Our own thread polls the device at the loop rate.
    Polled,
    /// The device's scheduler calls back at its own rate ([`HapticDevice::run_scheduler`]).
    SelfClocked,
}

/// One servo tick: a device sample in, the force to render out.
///
/// Implemented by the haptic servo (controller + mailboxes + statistics). Called from the
/// servo thread only; must not allocate, lock or log above trace level.
pub trait ServoCallback: Send {
    /// Handles one sample taken at `now_ns` (the process's monotonic clock, or the virtual
    /// clock of a test) and returns the force to write for this frame.
    fn servo(&mut self, sample: &DeviceSample, now_ns: u64) -> ForceCommand;
}

/// A haptic device: reads stylus samples, renders forces.
///
/// Forces are in the OpenHaptics device axes (x right, y up, z toward the operator; the
/// frame of `HD_CURRENT_FORCE` and of the kinematics crate's `omni_chain()` FK), newtons.
pub trait HapticDevice: Send {
    /// Static facts about the device (name, force limit, rate).
    fn info(&self) -> DeviceInfo;

    /// Whether the device is polled by our thread or owns its servo thread.
    fn timing(&self) -> ServoTiming {
        ServoTiming::Polled
    }

    /// Reads the sample for the frame at `now_ns` (polled devices).
    fn read(&mut self, now_ns: u64) -> Result<DeviceSample, DeviceError>;

    /// Renders `force` until the next write (polled devices).
    fn write_force(&mut self, force: &ForceCommand, now_ns: u64) -> Result<(), DeviceError>;

    /// Runs the device's own scheduler, calling `servo` once per frame, until `stop` is set
    /// (self-clocked devices). Polled devices return [`DeviceError::NotSelfClocked`].
    fn run_scheduler(
        &mut self,
        servo: &mut dyn ServoCallback,
        stop: &AtomicBool,
    ) -> Result<(), DeviceError> {
        let _ = (servo, stop);
        Err(DeviceError::NotSelfClocked {
            device: self.info().name,
        })
    }

    /// True when the device has nothing more to give (a script or a recording ended).
    fn finished(&self) -> bool {
        false
    }

    /// Stops rendering force (called on shutdown and on errors); best effort.
    fn release(&mut self) {
        let _ = self.write_force(&ForceCommand::ZERO, 0);
    }
}
