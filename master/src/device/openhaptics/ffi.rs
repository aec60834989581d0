//! The slice of the OpenHaptics HD C API (`libHD.so`) the backend uses: constants, types,
//! and a table of function pointers resolved from the library at run time.
//!
//! The library is opened with `dlopen` rather than linked, so the program builds and runs on
//! machines without the SDK; only `--device openhaptics` needs it. Constant values are those
//! of OpenHaptics 3.x `hdDefines.h`.

use std::ffi::{c_char, c_double, c_int, c_uint, c_ulong, c_ushort, c_void};
use std::path::Path;

use libloading::Library;

use super::HdError;

/// Device handle (`HHD`).
pub type Hhd = c_uint;
/// Parameter and capability names (`HDenum`).
pub type HdEnum = c_uint;
/// Error codes (`HDerror`).
pub type HdErrorCode = c_uint;
/// What a scheduler callback returns (`HDCallbackCode`).
pub type HdCallbackCode = c_uint;
/// Handle of a scheduled callback (`HDSchedulerHandle`).
pub type HdSchedulerHandle = c_ulong;
/// A scheduler callback (`HDSchedulerCallback`; no calling-convention decoration on Linux).
pub type HdSchedulerCallback = unsafe extern "C" fn(user: *mut c_void) -> HdCallbackCode;

/// `HDErrorInfo`, returned by value from `hdGetError`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HdErrorInfo {
    /// `HD_SUCCESS` or an error code.
    pub error_code: HdErrorCode,
    /// The driver's own code (vendor specific).
    pub internal_error_code: c_int,
    /// Device the error belongs to.
    pub hhd: Hhd,
}

/// `HD_DEFAULT_DEVICE`: a null name selects the default device.
pub const HD_DEFAULT_DEVICE: *const c_char = std::ptr::null();
/// `HD_INVALID_HANDLE`.
pub const HD_INVALID_HANDLE: Hhd = 0xFFFF_FFFF;
/// `HD_SUCCESS`.
pub const HD_SUCCESS: HdErrorCode = 0;
/// `HD_COMM_ERROR`: the link to the device failed.
pub const HD_COMM_ERROR: HdErrorCode = 0x0302;

/// Every error code of `hdDefines.h`, with its name.
pub const ERROR_NAMES: [(HdErrorCode, &str); 21] = [
    (HD_SUCCESS, "HD_SUCCESS"),
    (0x0100, "HD_INVALID_ENUM"),
    (0x0101, "HD_INVALID_VALUE"),
    (0x0102, "HD_INVALID_OPERATION"),
    (0x0103, "HD_INVALID_INPUT_TYPE"),
    (0x0104, "HD_BAD_HANDLE"),
    (0x0200, "HD_WARM_MOTORS"),
    (0x0201, "HD_EXCEEDED_MAX_FORCE"),
    (0x0202, "HD_EXCEEDED_MAX_FORCE_IMPULSE"),
    (0x0203, "HD_EXCEEDED_MAX_VELOCITY"),
    (0x0204, "HD_FORCE_ERROR"),
    (0x0300, "HD_DEVICE_FAULT"),
    (0x0301, "HD_DEVICE_ALREADY_INITIATED"),
    (HD_COMM_ERROR, "HD_COMM_ERROR"),
    (0x0303, "HD_COMM_CONFIG_ERROR"),
    (0x0304, "HD_TIMER_ERROR"),
    (0x0400, "HD_ILLEGAL_BEGIN"),
    (0x0401, "HD_ILLEGAL_END"),
    (0x0402, "HD_FRAME_ERROR"),
    (0x0500, "HD_INVALID_PRIORITY"),
    (0x0501, "HD_SCHEDULER_FULL"),
];

/// `HD_CURRENT_BUTTONS` (integer bit mask).
pub const HD_CURRENT_BUTTONS: HdEnum = 0x2000;
/// `HD_CURRENT_TRANSFORM` (16 doubles, column-major, mm).
pub const HD_CURRENT_TRANSFORM: HdEnum = 0x2052;
/// `HD_CURRENT_JOINT_ANGLES` (3 doubles, rad).
pub const HD_CURRENT_JOINT_ANGLES: HdEnum = 0x2100;
/// `HD_CURRENT_GIMBAL_ANGLES` (3 doubles, rad).
pub const HD_CURRENT_GIMBAL_ANGLES: HdEnum = 0x2150;
/// `HD_CALIBRATION_STYLE` (integer bit mask of the styles the device supports).
pub const HD_CALIBRATION_STYLE: HdEnum = 0x2555;
/// `HD_NOMINAL_MAX_FORCE` (double, N).
pub const HD_NOMINAL_MAX_FORCE: HdEnum = 0x2603;
/// `HD_NOMINAL_MAX_CONTINUOUS_FORCE` (double, N).
pub const HD_NOMINAL_MAX_CONTINUOUS_FORCE: HdEnum = 0x2604;
/// `HD_NOMINAL_MAX_DAMPING` (double, N·s/mm).
pub const HD_NOMINAL_MAX_DAMPING: HdEnum = 0x2609;
/// `HD_CURRENT_FORCE` (3 doubles, N, device axes).
pub const HD_CURRENT_FORCE: HdEnum = 0x2700;
/// `HD_FORCE_OUTPUT` capability.
pub const HD_FORCE_OUTPUT: HdEnum = 0x4000;
/// `HD_MAX_FORCE_CLAMPING` capability: the driver clamps forces to the nominal maximum.
pub const HD_MAX_FORCE_CLAMPING: HdEnum = 0x4001;
/// `HD_CALIBRATION_OK`.
pub const HD_CALIBRATION_OK: HdEnum = 0x5000;
/// `HD_CALIBRATION_NEEDS_UPDATE`: the device can calibrate itself (`hdUpdateCalibration`).
pub const HD_CALIBRATION_NEEDS_UPDATE: HdEnum = 0x5001;
/// `HD_CALIBRATION_NEEDS_MANUAL_INPUT`: the operator must act (the stylus in the inkwell).
pub const HD_CALIBRATION_NEEDS_MANUAL_INPUT: HdEnum = 0x5002;
/// Calibration style: hold the device in its reset pose (the operator's job, not ours).
pub const HD_CALIBRATION_ENCODER_RESET: c_int = 1 << 0;
/// Calibration style: the device calibrates as it moves.
pub const HD_CALIBRATION_AUTO: c_int = 1 << 1;
/// Calibration style: the stylus in the inkwell (the Omni's).
pub const HD_CALIBRATION_INKWELL: c_int = 1 << 2;
/// `HD_DEVICE_BUTTON_1`.
pub const HD_DEVICE_BUTTON_1: c_int = 1;
/// `HD_DEVICE_BUTTON_2`.
pub const HD_DEVICE_BUTTON_2: c_int = 2;
/// `HD_CALLBACK_DONE`: the scheduler drops the callback.
pub const HD_CALLBACK_DONE: HdCallbackCode = 0;
/// `HD_CALLBACK_CONTINUE`: call again next frame.
pub const HD_CALLBACK_CONTINUE: HdCallbackCode = 1;
/// `HD_MAX_SCHEDULER_PRIORITY`.
pub const HD_MAX_SCHEDULER_PRIORITY: c_ushort = 65535;

/// A readable name for an error code.
pub fn error_name(code: HdErrorCode) -> &'static str {
    ERROR_NAMES
        .iter()
        .find(|(c, _)| *c == code)
        .map_or("an HD error not in hdDefines.h", |(_, n)| n)
}

/// A readable name for a calibration state.
pub fn calibration_name(state: HdEnum) -> &'static str {
    match state {
        HD_CALIBRATION_OK => "HD_CALIBRATION_OK",
        HD_CALIBRATION_NEEDS_UPDATE => "HD_CALIBRATION_NEEDS_UPDATE",
        HD_CALIBRATION_NEEDS_MANUAL_INPUT => "HD_CALIBRATION_NEEDS_MANUAL_INPUT",
        _ => "an unknown calibration state",
    }
}

/// The HD entry points, resolved from the library. Plain function pointers: `Copy`, so the
/// servo callback keeps its own copy and never touches the [`Library`] object.
#[derive(Debug, Clone, Copy)]
pub struct HdApi {
    pub(crate) init_device: unsafe extern "C" fn(*const c_char) -> Hhd,
    pub(crate) disable_device: unsafe extern "C" fn(Hhd),
    pub(crate) get_current_device: unsafe extern "C" fn() -> Hhd,
    pub(crate) get_error: unsafe extern "C" fn() -> HdErrorInfo,
    pub(crate) enable: unsafe extern "C" fn(HdEnum),
    pub(crate) disable: unsafe extern "C" fn(HdEnum),
    pub(crate) begin_frame: unsafe extern "C" fn(Hhd),
    pub(crate) end_frame: unsafe extern "C" fn(Hhd),
    pub(crate) get_doublev: unsafe extern "C" fn(HdEnum, *mut c_double),
    pub(crate) get_integerv: unsafe extern "C" fn(HdEnum, *mut c_int),
    pub(crate) set_doublev: unsafe extern "C" fn(HdEnum, *const c_double),
    pub(crate) check_calibration: unsafe extern "C" fn() -> HdEnum,
    pub(crate) update_calibration: unsafe extern "C" fn(HdEnum),
    pub(crate) schedule_asynchronous:
        unsafe extern "C" fn(HdSchedulerCallback, *mut c_void, c_ushort) -> HdSchedulerHandle,
    pub(crate) unschedule: unsafe extern "C" fn(HdSchedulerHandle),
    pub(crate) set_scheduler_rate: unsafe extern "C" fn(c_ulong),
    pub(crate) start_scheduler: unsafe extern "C" fn(),
    pub(crate) stop_scheduler: unsafe extern "C" fn(),
}

/// Every symbol the backend needs, in the order they are resolved.
pub const SYMBOLS: [&str; 18] = [
    "hdInitDevice",
    "hdDisableDevice",
    "hdGetCurrentDevice",
    "hdGetError",
    "hdEnable",
    "hdDisable",
    "hdBeginFrame",
    "hdEndFrame",
    "hdGetDoublev",
    "hdGetIntegerv",
    "hdSetDoublev",
    "hdCheckCalibration",
    "hdUpdateCalibration",
    "hdScheduleAsynchronous",
    "hdUnschedule",
    "hdSetSchedulerRate",
    "hdStartScheduler",
    "hdStopScheduler",
];

/// The opened library and its entry points.
///
/// The library is never unloaded: the pointers in `api` are plain `Copy` values that may
/// outlive this struct, and the vendor's driver threads may still run its code after the
/// device is closed, so a `dlclose` could leave either calling into unmapped memory. Opening
/// it again later finds the same loaded copy.
#[derive(Debug)]
pub struct LoadedHd {
    /// Entry points, valid for the rest of the process.
    pub api: HdApi,
    /// What was asked to be opened (a path or a bare name for the default search).
    pub library_name: String,
    _library: &'static Library,
}

impl LoadedHd {
    /// Opens `library` (a path, or a bare name searched like the dynamic linker does) and
    /// resolves every symbol in [`SYMBOLS`].
    pub fn open(library: &Path) -> Result<LoadedHd, HdError> {
        let library_name = library.display().to_string();
        // SAFETY: loading a shared library runs its initialisers; libHD's are the vendor's
        // and do no more than set up the driver's state.
        let lib =
            unsafe { Library::new(library.as_os_str()) }.map_err(|e| HdError::LibraryMissing {
                library: library_name.clone(),
                reason: e.to_string(),
            })?;
        macro_rules! sym {
            ($name:literal) => {{
                // SAFETY: the type is the C prototype of the HD function of that name
                // (OpenHaptics `hd.h`); the pointer is copied out, and the library is never
                // unloaded (see `LoadedHd`).
                let s = unsafe { lib.get(concat!($name, "\0").as_bytes()) }.map_err(|e| {
                    HdError::SymbolMissing {
                        library: library_name.clone(),
                        symbol: $name,
                        reason: e.to_string(),
                    }
                })?;
                *s
            }};
        }
        let api = HdApi {
            init_device: sym!("hdInitDevice"),
            disable_device: sym!("hdDisableDevice"),
            get_current_device: sym!("hdGetCurrentDevice"),
            get_error: sym!("hdGetError"),
            enable: sym!("hdEnable"),
            disable: sym!("hdDisable"),
            begin_frame: sym!("hdBeginFrame"),
            end_frame: sym!("hdEndFrame"),
            get_doublev: sym!("hdGetDoublev"),
            get_integerv: sym!("hdGetIntegerv"),
            set_doublev: sym!("hdSetDoublev"),
            check_calibration: sym!("hdCheckCalibration"),
            update_calibration: sym!("hdUpdateCalibration"),
            schedule_asynchronous: sym!("hdScheduleAsynchronous"),
            unschedule: sym!("hdUnschedule"),
            set_scheduler_rate: sym!("hdSetSchedulerRate"),
            start_scheduler: sym!("hdStartScheduler"),
            stop_scheduler: sym!("hdStopScheduler"),
        };
        Ok(LoadedHd {
            api,
            library_name,
            // Kept loaded for the life of the process (see the type's docs).
            _library: Box::leak(Box::new(lib)),
        })
    }
}

impl HdApi {
    /// The oldest pending error, or `None` on `HD_SUCCESS`.
    pub fn error(&self) -> Option<HdErrorInfo> {
        // SAFETY: hdGetError takes no arguments and may be called from any thread.
        let e = unsafe { (self.get_error)() };
        (e.error_code != HD_SUCCESS).then_some(e)
    }

    /// Pops pending errors (at most a few) and returns the first one.
    pub fn drain_errors(&self) -> Option<HdErrorInfo> {
        let first = self.error();
        if first.is_some() {
            for _ in 0..8 {
                if self.error().is_none() {
                    break;
                }
            }
        }
        first
    }
}
