//! The Phantom Omni (Geomagic Touch) through the OpenHaptics HD API.
//!
//! `libHD.so` is opened at run time ([`ffi::LoadedHd`]), so the program builds and runs on a
//! machine without the SDK and only `--device openhaptics` asks for it. The device is
//! self-clocked: OpenHaptics' scheduler calls our servo callback at 1 kHz from its own thread
//! ([`HapticDevice::run_scheduler`]), and the callback runs the same servo as the polled
//! devices (the pure controller behind the lock-free mailboxes).
//!
//! The call sequence is the vendor's: `hdInitDevice`, error check, read the nominal force
//! limits, `hdEnable(HD_FORCE_OUTPUT)` (and the driver's own clamp), then
//! `hdScheduleAsynchronous` at maximum priority, `hdSetSchedulerRate(1000)`,
//! `hdStartScheduler`. Shutdown is the reverse: a zero-force frame, `hdStopScheduler`,
//! `hdUnschedule`, `hdDisable(HD_FORCE_OUTPUT)`, `hdDisableDevice`.
//!
//! Safety gates: no force and no command before `hdCheckCalibration` has said
//! `HD_CALIBRATION_OK` (a device that reports `HD_CALIBRATION_NEEDS_UPDATE` and supports inkwell
//! or automatic calibration is brought up to date with `hdUpdateCalibration`; the program gives
//! up after a configured wait); forces clamped to the
//! device's nominal peak and, over time, its continuous rating ([`limit`]); a driver error in
//! any frame, a panic, or a scheduler that stops calling back zero the force, disengage, and
//! end the run with an error naming the cause.

pub mod ffi;
mod frame;
pub mod limit;

use std::ffi::{c_void, CString};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Deserialize;
use teleop_protocol::mailbox::Mailbox;

use self::ffi::{HdApi, HdErrorInfo, HdSchedulerHandle, Hhd, LoadedHd};
pub use self::frame::FrameReport;
use self::frame::{FrameContext, FrameShared, FAULT_DRIVER, FAULT_NONE};
use self::limit::{ForceLimiter, ForceLimits};
use super::ServoTiming;
use super::{DeviceError, DeviceInfo, DeviceSample, ForceCommand, HapticDevice, ServoCallback};

/// Backend name.
pub const NAME: &str = "openhaptics";
/// What is opened when no library path is configured (found by the dynamic linker's search:
/// `LD_LIBRARY_PATH`, then the system directories where the SDK installs it).
pub const DEFAULT_LIBRARY: &str = "libHD.so";
/// Servo rate asked of the scheduler, Hz.
pub const SCHEDULER_RATE_HZ: u32 = 1000;
/// A scheduler that has not called back for this long is treated as failed, ms.
pub const STALL_LIMIT_MS: u64 = 250;

/// Settings of the backend (`[device.openhaptics]`).
#[derive(Debug, Clone, PartialEq)]
pub struct OpenHapticsConfig {
    /// Path of `libHD.so`; `None`: [`DEFAULT_LIBRARY`] through the default search.
    pub library: Option<PathBuf>,
    /// Device name as set up in Geomagic Touch Setup; `None`: `HD_DEFAULT_DEVICE`.
    pub device_name: Option<String>,
    /// How long to wait for `HD_CALIBRATION_OK` before giving up, s.
    pub calibration_timeout_s: f64,
    /// Averaging window of the continuous-force limit, s.
    pub continuous_window_s: f64,
    /// Also enable the driver's own clamp (`HD_MAX_FORCE_CLAMPING`).
    pub driver_clamping: bool,
}

impl Default for OpenHapticsConfig {
    fn default() -> Self {
        OpenHapticsConfig {
            library: None,
            device_name: None,
            calibration_timeout_s: 30.0,
            continuous_window_s: 5.0,
            driver_clamping: true,
        }
    }
}

impl OpenHapticsConfig {
    /// The library to open.
    pub fn library_path(&self) -> &Path {
        self.library
            .as_deref()
            .unwrap_or(Path::new(DEFAULT_LIBRARY))
    }
}

/// `[device]` of the configuration file, as written.
#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub(crate) struct RawDeviceSection {
    openhaptics: RawOpenHaptics,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawOpenHaptics {
    library: Option<PathBuf>,
    device_name: Option<String>,
    calibration_timeout_s: Option<f64>,
    continuous_window_s: Option<f64>,
    driver_clamping: Option<bool>,
}

/// A value of `[device.openhaptics]` out of range. Its own error rather than the program's
/// `ConfigError`, which wraps it: the backend sits below the configuration file's module and
/// must not import it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("config field `{field}` = {value} is invalid: {reason}")]
pub struct OpenHapticsConfigError {
    /// Dotted field (`device.openhaptics.…`).
    pub field: String,
    /// Value as written.
    pub value: String,
    /// Rule.
    pub reason: &'static str,
}

fn invalid(field: &str, value: impl ToString, reason: &'static str) -> OpenHapticsConfigError {
    OpenHapticsConfigError {
        field: format!("device.openhaptics.{field}"),
        value: value.to_string(),
        reason,
    }
}

impl RawDeviceSection {
    /// Validates the section.
    pub(crate) fn validate(self) -> Result<OpenHapticsConfig, OpenHapticsConfigError> {
        let r = self.openhaptics;
        let d = OpenHapticsConfig::default();
        if let Some(p) = &r.library {
            if p.as_os_str().is_empty() {
                return Err(invalid("library", "\"\"", "must be a path to libHD.so"));
            }
        }
        if let Some(n) = &r.device_name {
            if n.is_empty() || n.contains('\0') {
                return Err(invalid(
                    "device_name",
                    format!("{n:?}"),
                    "must be a non-empty name without NUL bytes",
                ));
            }
        }
        let timeout = r.calibration_timeout_s.unwrap_or(d.calibration_timeout_s);
        if !(timeout.is_finite() && timeout >= 0.0) {
            return Err(invalid(
                "calibration_timeout_s",
                timeout,
                "must be zero or a positive number of seconds",
            ));
        }
        let window = r.continuous_window_s.unwrap_or(d.continuous_window_s);
        if !(window.is_finite() && window >= 0.01) {
            return Err(invalid(
                "continuous_window_s",
                window,
                "must be at least 0.01 s",
            ));
        }
        Ok(OpenHapticsConfig {
            library: r.library,
            device_name: r.device_name,
            calibration_timeout_s: timeout,
            continuous_window_s: window,
            driver_clamping: r.driver_clamping.unwrap_or(d.driver_clamping),
        })
    }
}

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

fn call_failed(call: &'static str, e: HdErrorInfo) -> HdError {
    HdError::CallFailed {
        call,
        code: e.error_code,
        code_name: ffi::error_name(e.error_code),
        internal: e.internal_error_code,
    }
}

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

/// Stops and unschedules on every way out of [`OpenHapticsDevice::run_scheduler`], so the
/// callback's context is never used after the function returns.
struct Scheduler<'a> {
    api: HdApi,
    handle: HdSchedulerHandle,
    shared: &'a FrameShared,
    started: bool,
    finished: bool,
}

impl Scheduler<'_> {
    fn shutdown(&mut self) {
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
fn monitor(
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
                    frame::servo_frame,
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
