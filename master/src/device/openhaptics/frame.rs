//! The servo callback that runs on the OpenHaptics scheduler's thread, once per frame.
//!
//! Each frame: begin, read joint angles, gimbal angles, transform, buttons and calibration,
//! run the servo (the master's pure step and its mailboxes), clamp the force to the device's
//! limits, write it (device axes, N), end the frame, check for errors, continue. Nothing here
//! allocates, locks, logs or blocks: what the rest of the program needs to know leaves through
//! atomics ([`FrameShared`]) and a latest-value mailbox ([`FrameReport`]).
//!
//! On an error after a frame (`HD_COMM_ERROR` or any other: the callback cannot tell a
//! harmless one from a failing scheduler, so it treats them all as fatal) it writes a zero
//! force in a frame of its own, disengages the controller, records the error and returns
//! `HD_CALLBACK_DONE`; the thread that started the scheduler sees the fault and shuts down.

use std::ffi::{c_int, c_void};
use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU32, AtomicU64, Ordering};

use nalgebra::Vector3;
use teleop_protocol::mailbox::Mailbox;

use super::ffi::{
    HdApi, HdCallbackCode, HdEnum, HdErrorInfo, Hhd, HD_CALIBRATION_NEEDS_UPDATE,
    HD_CALIBRATION_OK, HD_CALLBACK_CONTINUE, HD_CALLBACK_DONE, HD_CURRENT_BUTTONS,
    HD_CURRENT_FORCE, HD_CURRENT_GIMBAL_ANGLES, HD_CURRENT_JOINT_ANGLES, HD_CURRENT_TRANSFORM,
    HD_DEVICE_BUTTON_1, HD_DEVICE_BUTTON_2,
};
use super::limit::ForceLimiter;
use crate::device::{DeviceButtons, DeviceSample, ServoCallback};

/// No fault.
pub(crate) const FAULT_NONE: u32 = 0;
/// The driver reported an error (code in `fault_code`).
pub(crate) const FAULT_DRIVER: u32 = 1;
/// The servo panicked.
pub(crate) const FAULT_PANIC: u32 = 2;

/// Frames between two `hdUpdateCalibration` calls while the device still needs one.
const UPDATE_EVERY_FRAMES: u32 = 100;

/// What the callback tells the thread that runs the scheduler. Atomics only.
#[derive(Debug, Default)]
pub(crate) struct FrameShared {
    /// Frames run.
    pub(crate) frames: AtomicU64,
    /// `hdCheckCalibration` in the latest frame.
    pub(crate) calibration_state: AtomicU32,
    /// Calibration has been OK once: the servo runs from then on.
    pub(crate) gate_open: AtomicBool,
    /// Set by the owner: write zero force from now on.
    pub(crate) stop_requested: AtomicBool,
    /// A zero-force frame has ended after `stop_requested`.
    pub(crate) released: AtomicBool,
    /// The callback returned `HD_CALLBACK_DONE` (the scheduler dropped it).
    pub(crate) done: AtomicBool,
    /// `FAULT_*`, stored last (release) so the fields below are complete when it is seen.
    pub(crate) fault_kind: AtomicU32,
    pub(crate) fault_code: AtomicU32,
    pub(crate) fault_internal: AtomicI32,
    pub(crate) fault_frame: AtomicU64,
    /// Frames whose force the device limits reduced.
    pub(crate) clamped_frames: AtomicU64,
    /// Largest force norm written, N (f64 bits).
    pub(crate) max_written_bits: AtomicU64,
    /// `hdUpdateCalibration` calls made.
    pub(crate) calibration_updates: AtomicU64,
}

impl FrameShared {
    pub(crate) fn max_written_n(&self) -> f64 {
        f64::from_bits(self.max_written_bits.load(Ordering::Relaxed))
    }
}

/// The latest frame, for status and diagnostics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameReport {
    /// The sample as the servo saw it.
    pub sample: DeviceSample,
    /// `HD_CURRENT_TRANSFORM`: column-major 4×4, translation in mm.
    pub transform: [f64; 16],
    /// Force written, N, device axes.
    pub force_n: [f64; 3],
    /// `hdCheckCalibration`.
    pub calibration_state: u32,
}

/// Everything the callback works with; lives on the stack of the thread that started the
/// scheduler, which does not touch it (except through `shared`) until the callback is
/// unscheduled.
pub(crate) struct FrameContext<'a> {
    pub(crate) api: HdApi,
    pub(crate) servo: &'a mut dyn ServoCallback,
    pub(crate) shared: &'a FrameShared,
    pub(crate) report: &'a Mailbox<FrameReport>,
    pub(crate) limiter: ForceLimiter,
    pub(crate) clock: fn() -> u64,
    /// Style passed to `hdUpdateCalibration` when the device says it needs an update
    /// (`None`: the device's styles need the operator).
    pub(crate) update_style: Option<HdEnum>,
    /// Frames to wait before the next `hdUpdateCalibration`.
    pub(crate) update_cooldown: u32,
    pub(crate) gate_open: bool,
    pub(crate) in_frame: Option<Hhd>,
    pub(crate) last_sample: Option<DeviceSample>,
}

impl std::fmt::Debug for FrameContext<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameContext")
            .field("gate_open", &self.gate_open)
            .field("limiter", &self.limiter)
            .finish_non_exhaustive()
    }
}

/// The `HDSchedulerCallback`. `user` is a `*mut FrameContext`.
///
/// # Safety
/// `user` must point to a live `FrameContext` that nothing else uses while the scheduler may
/// call this function.
pub(crate) unsafe extern "C" fn servo_frame(user: *mut c_void) -> HdCallbackCode {
    // SAFETY: the caller's contract: `user` is the `FrameContext` handed to
    // hdScheduleAsynchronous, alive and used by this thread only until it is unscheduled.
    let ctx = unsafe { &mut *user.cast::<FrameContext<'_>>() };
    match std::panic::catch_unwind(AssertUnwindSafe(|| ctx.frame())) {
        Ok(code) => code,
        Err(_) => {
            ctx.fail(FAULT_PANIC, None);
            HD_CALLBACK_DONE
        }
    }
}

impl FrameContext<'_> {
    fn frame(&mut self) -> HdCallbackCode {
        let api = self.api;
        let mut joints = [0.0f64; 3];
        let mut gimbal = [0.0f64; 3];
        let mut transform = [0.0f64; 16];
        let mut buttons: c_int = 0;
        // SAFETY: HD calls on the scheduler thread inside a frame; every pointer is to a local
        // buffer of the size the parameter has (3, 3, 16 doubles; one int).
        let (hhd, calibration) = unsafe {
            let hhd = (api.get_current_device)();
            (api.begin_frame)(hhd);
            self.in_frame = Some(hhd);
            (api.get_doublev)(HD_CURRENT_JOINT_ANGLES, joints.as_mut_ptr());
            (api.get_doublev)(HD_CURRENT_GIMBAL_ANGLES, gimbal.as_mut_ptr());
            (api.get_doublev)(HD_CURRENT_TRANSFORM, transform.as_mut_ptr());
            (api.get_integerv)(HD_CURRENT_BUTTONS, &mut buttons);
            (hhd, (api.check_calibration)())
        };
        let now_ns = (self.clock)();
        let calibrated = calibration == HD_CALIBRATION_OK;
        let sample = DeviceSample {
            joints_rad: joints,
            gimbal_rad: gimbal,
            buttons: DeviceButtons {
                button1: buttons & HD_DEVICE_BUTTON_1 != 0,
                button2: buttons & HD_DEVICE_BUTTON_2 != 0,
            },
            calibrated,
        };
        self.shared
            .calibration_state
            .store(calibration, Ordering::Relaxed);
        if calibrated && !self.gate_open {
            self.gate_open = true;
            self.shared.gate_open.store(true, Ordering::Release);
        }
        let stopping = self.shared.stop_requested.load(Ordering::Acquire);
        let mut force = Vector3::zeros();
        if self.gate_open && !stopping {
            let asked = self.servo.servo(&sample, now_ns);
            if calibrated {
                let l = self.limiter.limit(&asked.force_n);
                if l.clamped {
                    self.shared.clamped_frames.fetch_add(1, Ordering::Relaxed);
                }
                force = l.force_n;
            } else {
                // The controller disengages on its own; the motors get nothing meanwhile.
                self.limiter.idle();
            }
        } else {
            self.limiter.idle();
        }
        // SAFETY: inside the frame begun above; `force` is 3 contiguous doubles.
        unsafe {
            (api.set_doublev)(HD_CURRENT_FORCE, force.as_ptr());
            (api.end_frame)(hhd);
        }
        self.in_frame = None;
        self.last_sample = Some(sample);
        self.shared.frames.fetch_add(1, Ordering::Relaxed);
        let norm = force.norm();
        if norm > self.shared.max_written_n() {
            self.shared
                .max_written_bits
                .store(norm.to_bits(), Ordering::Relaxed);
        }
        self.report.store(FrameReport {
            sample,
            transform,
            force_n: [force.x, force.y, force.z],
            calibration_state: calibration,
        });
        if let Some(err) = api.error() {
            self.fail(FAULT_DRIVER, Some(err));
            return HD_CALLBACK_DONE;
        }
        if calibration == HD_CALIBRATION_NEEDS_UPDATE {
            if let Some(style) = self.update_style {
                if self.update_cooldown == 0 {
                    // The device can bring its calibration up to date itself (after the
                    // inkwell, or as it moves); as the vendor's examples do, outside a frame.
                    // SAFETY: an HD call on the scheduler thread, outside a frame.
                    unsafe { (api.update_calibration)(style) };
                    self.shared
                        .calibration_updates
                        .fetch_add(1, Ordering::Relaxed);
                    self.update_cooldown = UPDATE_EVERY_FRAMES;
                    if let Some(err) = api.error() {
                        self.fail(FAULT_DRIVER, Some(err));
                        return HD_CALLBACK_DONE;
                    }
                } else {
                    self.update_cooldown -= 1;
                }
            }
        }
        if stopping {
            self.shared.released.store(true, Ordering::Release);
        }
        HD_CALLBACK_CONTINUE
    }

    /// Zero force, disengage, record the fault. Best effort: with the link down the zero
    /// frame may not reach the device (which then stops rendering on its own).
    fn fail(&mut self, kind: u32, err: Option<HdErrorInfo>) {
        let api = self.api;
        let zero = [0.0f64; 3];
        // SAFETY: HD calls on the scheduler thread; a frame left open by a panic is closed,
        // otherwise a new one is begun; `zero` is 3 doubles.
        unsafe {
            let hhd = match self.in_frame.take() {
                Some(h) => h,
                None => {
                    let h = (api.get_current_device)();
                    (api.begin_frame)(h);
                    h
                }
            };
            (api.set_doublev)(HD_CURRENT_FORCE, zero.as_ptr());
            (api.end_frame)(hhd);
        }
        let _ = api.drain_errors();
        if kind == FAULT_DRIVER && self.gate_open {
            if let Some(mut s) = self.last_sample {
                // Deadman released, device untrusted: the controller drops its force at once
                // and the commands it publishes say the operator has gone.
                s.buttons = DeviceButtons::default();
                s.calibrated = false;
                let _ = self.servo.servo(&s, (self.clock)());
            }
        }
        if let Some(e) = err {
            self.shared
                .fault_code
                .store(e.error_code, Ordering::Relaxed);
            self.shared
                .fault_internal
                .store(e.internal_error_code, Ordering::Relaxed);
        }
        self.shared.fault_frame.store(
            self.shared.frames.load(Ordering::Relaxed),
            Ordering::Relaxed,
        );
        self.shared.done.store(true, Ordering::Release);
        self.shared.fault_kind.store(kind, Ordering::Release);
    }
}
