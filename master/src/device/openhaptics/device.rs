//! The device wrapper: opens the Omni through the loaded library in the vendor's order,
//! brings its calibration up to date, reads its force limits, hands the servo to the HD
//! scheduler, and shuts everything down in reverse on every way out (the module docs of
//! `openhaptics` give the sequence).

use std::ffi::{c_void, CString};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use teleop_protocol::mailbox::Mailbox;

use super::error::call_failed;
use super::ffi::{self, Hhd, LoadedHd};
use super::frame::{FrameContext, FrameReport, FrameShared};
use super::limit::{ForceLimiter, ForceLimits};
use super::scheduler::{monitor, Scheduler, SchedulerSummary};
use super::{HdError, OpenHapticsConfig, NAME, SCHEDULER_RATE_HZ};
use crate::device::{
    DeviceError, DeviceInfo, DeviceSample, ForceCommand, HapticDevice, ServoCallback, ServoTiming,
};

/// An Omni opened through OpenHaptics.
pub struct OpenHapticsDevice {
    hhd: Option<Hhd>,
    force_enabled: bool,
    config: OpenHapticsConfig,
    limits: ForceLimits,
    /// `HD_NOMINAL_MAX_DAMPING` in N·s/m, when the device reports it.
    max_damping_n_s_per_m: Option<f64>,
    update_style: Option<ffi::HdEnum>,
    report: Arc<Mailbox<FrameReport>>,
    last_summary: Option<SchedulerSummary>,
    clock: fn() -> u64,
    // Dropped after `Drop::drop` has shut the device down.
    hd: LoadedHd,
}

impl std::fmt::Debug for OpenHapticsDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OpenHapticsDevice")
            .field("library", &self.hd.library_name)
            .field("hhd", &self.hhd)
            .field("limits", &self.limits)
            .finish_non_exhaustive()
    }
}

impl OpenHapticsDevice {
    /// Loads the library, initialises the device, reads its force limits and enables force
    /// output. `clock` stamps each servo frame (the process's monotonic clock).
    pub fn open(config: &OpenHapticsConfig, clock: fn() -> u64) -> Result<Self, HdError> {
        let hd = LoadedHd::open(config.library_path())?;
        let api = hd.api;
        let name = config
            .device_name
            .as_deref()
            .map(CString::new)
            .transpose()
            .map_err(|_| HdError::BadDeviceName {
                name: config.device_name.clone().unwrap_or_default(),
            })?;
        let shown = config
            .device_name
            .clone()
            .unwrap_or_else(|| "HD_DEFAULT_DEVICE".to_string());
        let _ = api.drain_errors();
        // SAFETY: a null name (HD_DEFAULT_DEVICE) or a NUL-terminated string that outlives
        // the call.
        let hhd = unsafe {
            (api.init_device)(name.as_ref().map_or(ffi::HD_DEFAULT_DEVICE, |n| n.as_ptr()))
        };
        if let Some(e) = api.drain_errors() {
            return Err(HdError::InitFailed {
                device: shown,
                code: e.error_code,
                code_name: ffi::error_name(e.error_code),
                internal: e.internal_error_code,
            });
        }
        if hhd == ffi::HD_INVALID_HANDLE {
            return Err(HdError::InitFailed {
                device: shown,
                code: 0,
                code_name: "HD_INVALID_HANDLE",
                internal: 0,
            });
        }
        let mut dev = OpenHapticsDevice {
            hhd: Some(hhd),
            force_enabled: false,
            config: config.clone(),
            limits: ForceLimits {
                peak_n: 0.0,
                continuous_n: 0.0,
            },
            max_damping_n_s_per_m: None,
            update_style: None,
            report: Arc::new(Mailbox::new()),
            last_summary: None,
            clock,
            hd,
        };
        let read = |what: &'static str, pname| -> Result<f64, HdError> {
            let mut v = f64::NAN;
            // SAFETY: a static device parameter of one double, read after hdInitDevice.
            unsafe { (api.get_doublev)(pname, &mut v) };
            if let Some(e) = api.drain_errors() {
                return Err(call_failed(what, e));
            }
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(HdError::BadForceLimit { what, value: v })
            }
        };
        let peak_n = read("HD_NOMINAL_MAX_FORCE", ffi::HD_NOMINAL_MAX_FORCE)?;
        let continuous_n = read(
            "HD_NOMINAL_MAX_CONTINUOUS_FORCE",
            ffi::HD_NOMINAL_MAX_CONTINUOUS_FORCE,
        )?;
        if continuous_n > peak_n {
            return Err(HdError::BadForceLimit {
                what: "HD_NOMINAL_MAX_CONTINUOUS_FORCE (above HD_NOMINAL_MAX_FORCE)",
                value: continuous_n,
            });
        }
        dev.limits = ForceLimits {
            peak_n,
            continuous_n,
        };
        // Optional: older devices and drivers do not report it (an HD error, cleared here).
        let mut damping_n_s_per_mm = f64::NAN;
        // SAFETY: a static device parameter of one double, read after hdInitDevice.
        unsafe { (api.get_doublev)(ffi::HD_NOMINAL_MAX_DAMPING, &mut damping_n_s_per_mm) };
        dev.max_damping_n_s_per_m = match api.drain_errors() {
            None if damping_n_s_per_mm.is_finite() && damping_n_s_per_mm > 0.0 => {
                Some(damping_n_s_per_mm * 1000.0)
            }
            _ => None,
        };
        let mut styles: std::ffi::c_int = 0;
        // SAFETY: a static device parameter of one int, read after hdInitDevice.
        unsafe { (api.get_integerv)(ffi::HD_CALIBRATION_STYLE, &mut styles) };
        if let Some(e) = api.drain_errors() {
            return Err(call_failed("hdGetIntegerv(HD_CALIBRATION_STYLE)", e));
        }
        // Inkwell or automatic calibration can be brought up to date by the program; an
        // encoder reset needs the device held in its reset pose, which is the operator's job.
        dev.update_style = [ffi::HD_CALIBRATION_INKWELL, ffi::HD_CALIBRATION_AUTO]
            .into_iter()
            .find(|s| styles & s != 0)
            .map(|s| s as ffi::HdEnum);
        // SAFETY: capability switches on the current device.
        unsafe { (api.enable)(ffi::HD_FORCE_OUTPUT) };
        if let Some(e) = api.drain_errors() {
            return Err(call_failed("hdEnable(HD_FORCE_OUTPUT)", e));
        }
        dev.force_enabled = true;
        if config.driver_clamping {
            // SAFETY: as above.
            unsafe { (api.enable)(ffi::HD_MAX_FORCE_CLAMPING) };
            if let Some(e) = api.drain_errors() {
                return Err(call_failed("hdEnable(HD_MAX_FORCE_CLAMPING)", e));
            }
        }
        tracing::info!(
            library = %dev.hd.library_name,
            device = %shown,
            peak_n,
            continuous_n,
            calibration_styles = styles,
            "OpenHaptics device open"
        );
        Ok(dev)
    }

    /// The device's nominal force limits.
    pub fn limits(&self) -> ForceLimits {
        self.limits
    }

    /// The latest servo frame (sample, transform, force written), updated every frame.
    pub fn frames(&self) -> Arc<Mailbox<FrameReport>> {
        Arc::clone(&self.report)
    }

    /// What the last run of the scheduler did.
    pub fn last_summary(&self) -> Option<SchedulerSummary> {
        self.last_summary
    }

    /// Disables force output and the device (idempotent).
    fn close(&mut self) {
        let api = self.hd.api;
        if let Some(hhd) = self.hhd.take() {
            // SAFETY: the scheduler is stopped (or was never started); plain HD calls.
            unsafe {
                if self.force_enabled {
                    (api.disable)(ffi::HD_FORCE_OUTPUT);
                }
                (api.disable_device)(hhd);
            }
            self.force_enabled = false;
            if let Some(e) = api.drain_errors() {
                tracing::warn!(
                    code = e.error_code,
                    name = ffi::error_name(e.error_code),
                    "error while disabling the device"
                );
            }
        }
    }
}

impl Drop for OpenHapticsDevice {
    fn drop(&mut self) {
        self.close();
    }
}

impl HapticDevice for OpenHapticsDevice {
    fn info(&self) -> DeviceInfo {
        DeviceInfo {
            name: NAME,
            max_force_n: Some(self.limits.peak_n),
            max_damping_n_s_per_m: self.max_damping_n_s_per_m,
            servo_rate_hz: f64::from(SCHEDULER_RATE_HZ),
        }
    }

    fn timing(&self) -> ServoTiming {
        ServoTiming::SelfClocked
    }

    fn read(&mut self, _now_ns: u64) -> Result<DeviceSample, DeviceError> {
        Err(DeviceError::Driver {
            device: NAME,
            reason: "the device is self-clocked: samples come through run_scheduler".into(),
        })
    }

    fn write_force(&mut self, force: &ForceCommand, _now_ns: u64) -> Result<(), DeviceError> {
        // Outside the scheduler nothing is rendered, so "no force" is already true.
        if force.force_n == ForceCommand::ZERO.force_n {
            Ok(())
        } else {
            Err(DeviceError::Driver {
                device: NAME,
                reason: "forces are written by the servo callback only".into(),
            })
        }
    }

    fn run_scheduler(
        &mut self,
        servo: &mut dyn ServoCallback,
        stop: &AtomicBool,
    ) -> Result<(), DeviceError> {
        if self.hhd.is_none() {
            return Err(HdError::Closed.into());
        }
        let api = self.hd.api;
        let shared = FrameShared::default();
        let report = Arc::clone(&self.report);
        let mut ctx = FrameContext {
            api,
            servo,
            shared: &shared,
            report: &report,
            limiter: ForceLimiter::new(
                self.limits,
                1.0 / f64::from(SCHEDULER_RATE_HZ),
                self.config.continuous_window_s,
            ),
            clock: self.clock,
            update_style: self.update_style,
            update_cooldown: 0,
            gate_open: false,
            in_frame: None,
            last_sample: None,
        };
        let user = (&mut ctx as *mut FrameContext<'_>).cast::<c_void>();
        // Errors left over from set-up must not be read as the scheduling's own.
        let _ = api.drain_errors();
        let result = (|| {
            // SAFETY: `user` points to `ctx`, which outlives the scheduling: `sched` below
            // stops and unschedules before `ctx` goes out of scope, on every path.
            let handle = unsafe {
                (api.schedule_asynchronous)(
                    super::frame::servo_frame,
                    user,
                    ffi::HD_MAX_SCHEDULER_PRIORITY,
                )
            };
            let mut sched = Scheduler {
                api,
                handle,
                shared: &shared,
                started: false,
                finished: false,
            };
            if let Some(e) = api.drain_errors() {
                // Whether or not something was scheduled, `sched`'s drop unschedules the
                // handle: unscheduling a handle that was never valid is only an HD error,
                // while a callback left registered would point at `ctx` after it is gone.
                return Err(call_failed("hdScheduleAsynchronous", e));
            }
            // SAFETY: plain scheduler calls, before the scheduler runs.
            unsafe { (api.set_scheduler_rate)(std::ffi::c_ulong::from(SCHEDULER_RATE_HZ)) };
            if let Some(e) = api.drain_errors() {
                return Err(call_failed("hdSetSchedulerRate(1000)", e));
            }
            // SAFETY: starts the scheduler thread, which calls `servo_frame` with `user`.
            unsafe { (api.start_scheduler)() };
            sched.started = true;
            if let Some(e) = api.drain_errors() {
                return Err(call_failed("hdStartScheduler", e));
            }
            let r = monitor(&shared, &report, &self.config, stop);
            sched.shutdown();
            r
        })();
        // The scheduler no longer calls back; `ctx` lives until the end of this function.
        let summary = SchedulerSummary {
            frames: shared.frames.load(Ordering::Relaxed),
            clamped_frames: shared.clamped_frames.load(Ordering::Relaxed),
            max_written_n: shared.max_written_n(),
            calibration_updates: shared.calibration_updates.load(Ordering::Relaxed),
        };
        self.last_summary = Some(summary);
        self.close();
        tracing::info!(
            frames = summary.frames,
            clamped_frames = summary.clamped_frames,
            max_written_n = summary.max_written_n,
            "OpenHaptics device shut down"
        );
        result.map_err(DeviceError::from)
    }
}
