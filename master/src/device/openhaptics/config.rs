//! The backend's configuration section, `[device.openhaptics]`: read raw (unknown fields
//! refused), then checked into an [`OpenHapticsConfig`]. Why here and not in the program's
//! configuration: a backend checks its own section, so the configuration file never reaches
//! into a driver's settings.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::DEFAULT_LIBRARY;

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
