//! Starting, watching and stopping the HD scheduler. Why a guard: the scheduler's thread
//! calls our callback with a pointer to a context on our stack, so every way out of
//! `run_scheduler` (an error, a panic, `stop`) must stop and unschedule before that context
//! goes; [`Scheduler`]'s drop does. [`monitor`] watches the callback from the starting thread:
//! faults, stalls, and a calibration that never comes.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use teleop_protocol::mailbox::Mailbox;

use super::ffi::{self, HdApi, HdSchedulerHandle};
use super::frame::{FrameReport, FrameShared, FAULT_DRIVER, FAULT_NONE};
use super::{HdError, OpenHapticsConfig, STALL_LIMIT_MS};

/// What a finished run did, for the end-of-run log and tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SchedulerSummary {
    /// Frames run.
    pub frames: u64,
    /// Frames whose force the device limits reduced.
    pub clamped_frames: u64,
    /// Largest force written, N.
    pub max_written_n: f64,
    /// `hdUpdateCalibration` calls made.
    pub calibration_updates: u64,
}

/// Stops and unschedules on every way out of [`OpenHapticsDevice::run_scheduler`](super::OpenHapticsDevice::run_scheduler), so the
/// callback's context is never used after the function returns.
pub(super) struct Scheduler<'a> {
    pub(super) api: HdApi,
    pub(super) handle: HdSchedulerHandle,
    pub(super) shared: &'a FrameShared,
    pub(super) started: bool,
    pub(super) finished: bool,
}

impl Scheduler<'_> {
    pub(super) fn shutdown(&mut self) {
        if std::mem::replace(&mut self.finished, true) {
            return;
        }
        if self.started {
            // One zero-force frame first, so the motors are idle before the scheduler stops.
            self.shared.stop_requested.store(true, Ordering::Release);
            let t0 = Instant::now();
            while !self.shared.released.load(Ordering::Acquire)
                && !self.shared.done.load(Ordering::Acquire)
                && t0.elapsed() < Duration::from_millis(50)
            {
                std::thread::sleep(Duration::from_millis(1));
            }
            // SAFETY: stops the scheduler thread; returns once it no longer runs callbacks.
            unsafe { (self.api.stop_scheduler)() };
        }
        if !self.shared.done.load(Ordering::Acquire) {
            // SAFETY: the handle hdScheduleAsynchronous returned, still scheduled.
            unsafe { (self.api.unschedule)(self.handle) };
        }
        if let Some(e) = self.api.drain_errors() {
            tracing::warn!(
                code = e.error_code,
                name = ffi::error_name(e.error_code),
                "error while stopping the scheduler"
            );
        }
    }
}

impl Drop for Scheduler<'_> {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Watches the callback from the thread that started the scheduler until `stop`, a fault,
/// a stall, or a calibration that never comes.
pub(super) fn monitor(
    shared: &FrameShared,
    report: &Mailbox<FrameReport>,
    config: &OpenHapticsConfig,
    stop: &AtomicBool,
) -> Result<(), HdError> {
    let start = Instant::now();
    let mut last_frames = 0u64;
    let mut last_progress = Instant::now();
    let mut told_to_calibrate = false;
    let mut told_calibrated = false;
    let mut last_debug = Instant::now();
    loop {
        let kind = shared.fault_kind.load(Ordering::Acquire);
        if kind != FAULT_NONE {
            let frame = shared.fault_frame.load(Ordering::Relaxed);
            if kind == FAULT_DRIVER {
                let code = shared.fault_code.load(Ordering::Relaxed);
                return Err(HdError::ServoFault {
                    frame,
                    code,
                    code_name: ffi::error_name(code),
                    internal: shared.fault_internal.load(Ordering::Relaxed),
                });
            }
            return Err(HdError::ServoPanicked { frame });
        }
        if stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        let state = shared.calibration_state.load(Ordering::Relaxed);
        if !shared.gate_open.load(Ordering::Acquire) {
            let waited_s = start.elapsed().as_secs_f64();
            if waited_s >= config.calibration_timeout_s && last_frames > 0 {
                return Err(HdError::NotCalibrated {
                    state,
                    state_name: ffi::calibration_name(state),
                    waited_s: config.calibration_timeout_s,
                });
            }
            if !told_to_calibrate && last_frames > 0 && waited_s > 0.1 {
                let hint = if state == ffi::HD_CALIBRATION_NEEDS_MANUAL_INPUT {
                    "put the stylus in the inkwell"
                } else {
                    "calibrate it with the vendor's Touch Diagnostic tool"
                };
                tracing::warn!(
                    state = ffi::calibration_name(state),
                    "the device is not calibrated ({hint}); no force and no command until it is"
                );
                told_to_calibrate = true;
            }
        } else if !told_calibrated {
            if let Some(r) = report.load() {
                tracing::info!(
                    stylus_mm = ?[r.transform[12], r.transform[13], r.transform[14]],
                    joints_rad = ?r.sample.joints_rad,
                    gimbal_rad = ?r.sample.gimbal_rad,
                    "device calibrated; servo running"
                );
            }
            told_calibrated = true;
        }
        if last_debug.elapsed() >= Duration::from_secs(1) {
            last_debug = Instant::now();
            // For calibrating the gimbal offsets: the raw angles and the device's own
            // stylus position, once a second (RUST_LOG=teleop_master=debug).
            if let Some(r) = report.load() {
                tracing::debug!(
                    joints_rad = ?r.sample.joints_rad,
                    gimbal_rad = ?r.sample.gimbal_rad,
                    stylus_mm = ?[r.transform[12], r.transform[13], r.transform[14]],
                    buttons = ?r.sample.buttons,
                    force_n = ?r.force_n,
                    calibration = ffi::calibration_name(r.calibration_state),
                    "device frame"
                );
            }
        }
        let frames = shared.frames.load(Ordering::Relaxed);
        if frames != last_frames {
            last_frames = frames;
            last_progress = Instant::now();
        } else if last_progress.elapsed() > Duration::from_millis(STALL_LIMIT_MS) {
            return Err(HdError::SchedulerStalled {
                stalled_ms: last_progress.elapsed().as_millis() as u64,
            });
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}
