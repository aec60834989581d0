//! The Phantom Omni (Geomagic Touch) through the OpenHaptics HD API.
//!
//! `libHD.so` is opened at run time ([`ffi::LoadedHd`]), so the program builds and runs on a
//! machine without the SDK and only `--device openhaptics` asks for it. The device is
//! self-clocked: OpenHaptics' scheduler calls our servo callback at 1 kHz from its own thread
//! ([`HapticDevice::run_scheduler`](crate::device::HapticDevice::run_scheduler)), and the
//! callback runs the same servo as the polled devices (the pure controller behind the
//! lock-free mailboxes).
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

//!
//! The backend in modules, one concern each: [`ffi`] (the C ABI and the loader of
//! `libHD.so`), `frame` (the servo callback the HD scheduler calls), `scheduler` (starting,
//! watching and stopping that scheduler), `device` (the device wrapper: open, calibrate,
//! limits, close) and `config` (the `[device.openhaptics]` section), plus [`limit`] (the
//! force limits) and `error` (what can go wrong, by call).

mod config;
mod device;
mod error;
pub mod ffi;
mod frame;
pub mod limit;
mod scheduler;

pub(crate) use self::config::RawDeviceSection;
pub use self::config::{OpenHapticsConfig, OpenHapticsConfigError};
pub use self::device::OpenHapticsDevice;
pub use self::error::HdError;
pub use self::frame::FrameReport;
pub use self::scheduler::SchedulerSummary;

/// Backend name.
pub const NAME: &str = "openhaptics";
/// What is opened when no library path is configured (found by the dynamic linker's search:
/// `LD_LIBRARY_PATH`, then the system directories where the SDK installs it).
pub const DEFAULT_LIBRARY: &str = "libHD.so";
/// Servo rate asked of the scheduler, Hz.
pub const SCHEDULER_RATE_HZ: u32 = 1000;
/// A scheduler that has not called back for this long is treated as failed, ms.
pub const STALL_LIMIT_MS: u64 = 250;
