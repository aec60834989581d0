//! The program's configuration file (TOML), in two stages: a raw serde struct that refuses
//! unknown fields, then a typed, validated [`MasterConfig`] whose errors name the field.
//! `teleop-master --show-default-config` prints [`DEFAULT_CONFIG_TOML`]; every field is
//! optional and defaults to the value shown there.

use std::path::Path;
use std::time::Duration;

use nalgebra::Vector3;
use serde::Deserialize;
use teleop_kinematics::baxter::Side;
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::omni::OmniCalibration;
use teleop_protocol::common::ControlMode;
use teleop_record::{MasterLinkSampler, RawRecord, RecordConfigError, RecordSettings};

use crate::control::{
    ControlConfig, ControlConfigError, DampingConfig, DesiredVariant, ForceConfig, PassivityConfig,
    PassivityScheme,
};
use crate::device::openhaptics::{OpenHapticsConfig, OpenHapticsConfigError, RawDeviceSection};
use crate::device::sim::hand::HandParams;
use crate::device::sim::SimConfig;
use crate::haptic_loop::LoopConfig;

/// The default configuration, as a commented TOML file.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("default_config.toml");

/// The validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct MasterConfig {
    /// Controller.
    pub control: ControlConfig,
    /// Robot name in the key space.
    pub robot: String,
    /// Arm.
    pub arm: Side,
    /// Commands per second.
    pub command_rate_hz: f64,
    /// The perceptual deadband of the commands (`[deadband]`; off by default).
    pub deadband: teleop_protocol::deadband::DeadbandConfig,
    /// Handshake timeout per attempt.
    pub handshake_timeout: Duration,
    /// Haptic loop timing.
    pub haptic_loop: LoopConfig,
    /// Session recording (`[record]`).
    pub record: RecordSettings,
    /// Simulated device (when `--device sim`).
    pub sim: SimConfig,
    /// The Omni through OpenHaptics (when `--device openhaptics`).
    pub openhaptics: OpenHapticsConfig,
    /// The operator's identity and the robot key's trust (`[auth]`).
    pub auth: crate::auth::MasterAuth,
}

/// Errors loading a configuration.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {source}")]
    Io {
        /// Path.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// Not valid TOML, or an unknown field, or a wrong type.
    #[error("not valid TOML, or a field unknown or of the wrong type")]
    Parse(#[from] toml::de::Error),
    /// A value out of range.
    #[error("config field `{field}` = {value} is invalid: {reason}")]
    Invalid {
        /// Dotted field.
        field: String,
        /// Value as written.
        value: String,
        /// Rule.
        reason: String,
    },
    /// The controller refused a value.
    #[error(transparent)]
    Control(#[from] ControlConfigError),
    /// `[device.openhaptics]` holds a value out of range.
    #[error(transparent)]
    Device(#[from] OpenHapticsConfigError),
    /// `[record]` holds a value out of range.
    #[error(transparent)]
    Record(#[from] RecordConfigError),
    /// A key file or key line of `[auth]` is unusable.
    #[error("config field `{field}`: {error}")]
    Key {
        /// The dotted field.
        field: &'static str,
        /// What is wrong with the key (named `error`, not `source`: the message already
        /// says it, and a source would be printed twice).
        error: teleop_protocol::auth::files::KeyFileError,
    },
}

/// `[auth]` as written.
#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawAuth {
    identity_key_file: Option<std::path::PathBuf>,
    robot_key: Option<String>,
    known_robots_file: Option<std::path::PathBuf>,
}

impl RawAuth {
    fn validate(&self) -> Result<crate::auth::MasterAuth, ConfigError> {
        use crate::auth::RobotTrust;
        use teleop_protocol::auth::files;
        let identity = self
            .identity_key_file
            .as_deref()
            .map(files::load_identity)
            .transpose()
            .map_err(|error| ConfigError::Key {
                field: "auth.identity_key_file",
                error,
            })?;
        let robot = match (&self.robot_key, &self.known_robots_file) {
            (Some(_), Some(_)) => return Err(invalid(
                "auth.robot_key",
                "set",
                "give either robot_key (a pin) or known_robots_file (trust on first use), not both",
            )),
            (Some(line), None) => RobotTrust::Pinned(
                files::parse_public_key(line, "the key")
                    .map_err(|error| ConfigError::Key {
                        field: "auth.robot_key",
                        error,
                    })?
                    .0,
            ),
            (None, Some(path)) => RobotTrust::FirstUse(files::KnownRobots::new(path)),
            (None, None) => RobotTrust::Unpinned,
        };
        Ok(crate::auth::MasterAuth { identity, robot })
    }
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawConfig {
    control: RawControl,
    force: RawForce,
    link: RawLink,
    #[serde(rename = "loop")]
    haptic_loop: RawLoop,
    record: RawRecord<MasterLinkSampler>,
    sim: RawSim,
    device: RawDeviceSection,
    deadband: teleop_protocol::deadband::DeadbandConfig,
    auth: RawAuth,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawControl {
    mode: Option<String>,
    motion_scale: Option<f64>,
    mapping: RawMapping,
    calibration: RawCalibration,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawMapping {
    preset: Option<String>,
    delta_rad: Option<f64>,
    scale_m_per_mm: Option<[f64; 3]>,
    translation_m: Option<[f64; 3]>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawCalibration {
    sign: Option<[f64; 6]>,
    offset_rad: Option<[f64; 6]>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawForce {
    k_f_n_per_m: Option<f64>,
    max_force_n: Option<f64>,
    desired: Option<String>,
    echoed_max_rtt_ms: Option<f64>,
    ramp_s: Option<f64>,
    max_rate_n_per_s: Option<f64>,
    fade_s: Option<f64>,
    state_timeout_s: Option<f64>,
    damping: RawDamping,
    passivity: RawPassivity,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawPassivity {
    scheme: Option<String>,
    enabled: Option<bool>,
    max_damping_n_s_per_m: Option<f64>,
    max_stored_energy_j: Option<f64>,
    initial_energy_j: Option<f64>,
    harvest_damping_n_s_per_m: Option<f64>,
    reserve_j: Option<f64>,
    pool_time_constant_s: Option<f64>,
    book_stiffness_ratio: Option<f64>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawDamping {
    enabled: Option<bool>,
    passivity_factor: Option<f64>,
    servo_lag_s: Option<f64>,
    min_n_s_per_m: Option<f64>,
    max_n_s_per_m: Option<f64>,
    rtt_decay_s: Option<f64>,
    velocity_cutoff_hz: Option<f64>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawLink {
    robot: Option<String>,
    arm: Option<String>,
    command_rate_hz: Option<f64>,
    handshake_timeout_s: Option<f64>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawLoop {
    rate_hz: Option<f64>,
    spin_us: Option<f64>,
    realtime: Option<bool>,
    stop_at_end: Option<bool>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct RawSim {
    hand_mass_kg: Option<f64>,
    hand_stiffness_n_per_m: Option<f64>,
    hand_damping_n_s_per_m: Option<f64>,
    max_force_n: Option<f64>,
    tremor_force_n: Option<f64>,
    seed: Option<u64>,
}

fn invalid(field: &str, value: impl ToString, reason: &str) -> ConfigError {
    ConfigError::Invalid {
        field: field.to_string(),
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

fn positive(field: &str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(invalid(field, v, "must be a positive number"))
    }
}

impl Default for MasterConfig {
    fn default() -> Self {
        MasterConfig::from_toml("").expect("the empty config is valid")
    }
}

impl MasterConfig {
    /// Reads and validates a TOML file.
    pub fn load(path: &Path) -> Result<MasterConfig, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        MasterConfig::from_toml(&text)
    }

    /// Parses and validates TOML text (empty text gives the defaults).
    pub fn from_toml(text: &str) -> Result<MasterConfig, ConfigError> {
        let raw: RawConfig = toml::from_str(text)?;
        let c = raw.control;
        let mode = match c.mode.as_deref() {
            None | Some("task-space") => ControlMode::TaskSpace,
            Some("joint-space") => ControlMode::JointSpace,
            Some(other) => {
                return Err(invalid(
                    "control.mode",
                    other,
                    "must be \"task-space\" or \"joint-space\"",
                ))
            }
        };
        let mapping = match c.mapping.preset.as_deref() {
            None | Some("paper-left") => {
                if c.mapping.delta_rad.is_some()
                    || c.mapping.scale_m_per_mm.is_some()
                    || c.mapping.translation_m.is_some()
                {
                    return Err(invalid(
                        "control.mapping.preset",
                        "paper-left",
                        "explicit delta_rad/scale_m_per_mm/translation_m need preset = \"custom\"",
                    ));
                }
                WorkspaceMapping::paper_left()
            }
            Some("custom") => {
                let p = WorkspaceMapping::paper_left();
                WorkspaceMapping {
                    delta_rad: c.mapping.delta_rad.unwrap_or(p.delta_rad),
                    scale_m_per_mm: c
                        .mapping
                        .scale_m_per_mm
                        .map(Vector3::from)
                        .unwrap_or(p.scale_m_per_mm),
                    translation_m: c
                        .mapping
                        .translation_m
                        .map(Vector3::from)
                        .unwrap_or(p.translation_m),
                }
            }
            Some(other) => {
                return Err(invalid(
                    "control.mapping.preset",
                    other,
                    "must be \"paper-left\" or \"custom\"",
                ))
            }
        };
        let dc = OmniCalibration::default();
        let calibration = OmniCalibration {
            sign: c.calibration.sign.unwrap_or(dc.sign),
            offset_rad: c.calibration.offset_rad.unwrap_or(dc.offset_rad),
        };
        let f = raw.force;
        let df = ForceConfig::default();
        let dd = DampingConfig::default();
        let dp = PassivityConfig::default();
        let desired = match f.desired.as_deref() {
            Some("echoed") => DesiredVariant::Echoed,
            Some("current") => DesiredVariant::Current,
            Some("model") => DesiredVariant::Model,
            None => df.desired,
            Some(other) => {
                return Err(invalid(
                    "force.desired",
                    other,
                    "must be \"model\", \"current\" or \"echoed\"",
                ))
            }
        };
        let echoed_max_rtt_s = match f.echoed_max_rtt_ms {
            None => df.echoed_max_rtt_s,
            Some(0.0) => None,
            Some(ms) if ms.is_finite() && ms > 0.0 => Some(ms * 1e-3),
            Some(ms) => {
                return Err(invalid(
                    "force.echoed_max_rtt_ms",
                    ms,
                    "must be a positive number of ms, or 0 (never suspended)",
                ))
            }
        };
        let scheme = match f.passivity.scheme.as_deref() {
            None => dp.scheme,
            Some("one-port") => PassivityScheme::OnePort,
            Some("two-port") => PassivityScheme::TwoPort,
            Some(other) => {
                return Err(invalid(
                    "force.passivity.scheme",
                    other,
                    "must be \"one-port\" or \"two-port\"",
                ))
            }
        };
        let d = f.damping;
        let control = ControlConfig {
            mode,
            calibration,
            mapping,
            motion_scale: c.motion_scale.unwrap_or(1.0),
            force: ForceConfig {
                k_f_n_per_m: f.k_f_n_per_m.unwrap_or(df.k_f_n_per_m),
                max_force_n: f.max_force_n.unwrap_or(df.max_force_n),
                desired,
                echoed_max_rtt_s,
                ramp_s: f.ramp_s.unwrap_or(df.ramp_s),
                max_rate_n_per_s: f.max_rate_n_per_s.unwrap_or(df.max_rate_n_per_s),
                fade_s: f.fade_s.unwrap_or(df.fade_s),
                state_timeout_s: f.state_timeout_s.unwrap_or(df.state_timeout_s),
                passivity: PassivityConfig {
                    scheme,
                    enabled: f.passivity.enabled.unwrap_or(dp.enabled),
                    max_damping_n_s_per_m: f
                        .passivity
                        .max_damping_n_s_per_m
                        .unwrap_or(dp.max_damping_n_s_per_m),
                    max_stored_energy_j: f
                        .passivity
                        .max_stored_energy_j
                        .unwrap_or(dp.max_stored_energy_j),
                    initial_energy_j: f.passivity.initial_energy_j.unwrap_or(dp.initial_energy_j),
                    harvest_damping_n_s_per_m: f
                        .passivity
                        .harvest_damping_n_s_per_m
                        .unwrap_or(dp.harvest_damping_n_s_per_m),
                    reserve_j: f.passivity.reserve_j.unwrap_or(dp.reserve_j),
                    pool_time_constant_s: f
                        .passivity
                        .pool_time_constant_s
                        .unwrap_or(dp.pool_time_constant_s),
                    book_stiffness_ratio: f
                        .passivity
                        .book_stiffness_ratio
                        .unwrap_or(dp.book_stiffness_ratio),
                },
                damping: DampingConfig {
                    enabled: d.enabled.unwrap_or(dd.enabled),
                    passivity_factor: d.passivity_factor.unwrap_or(dd.passivity_factor),
                    servo_lag_s: d.servo_lag_s.unwrap_or(dd.servo_lag_s),
                    min_n_s_per_m: d.min_n_s_per_m.unwrap_or(dd.min_n_s_per_m),
                    max_n_s_per_m: d.max_n_s_per_m.unwrap_or(dd.max_n_s_per_m),
                    rtt_decay_s: d.rtt_decay_s.unwrap_or(dd.rtt_decay_s),
                    velocity_cutoff_hz: d.velocity_cutoff_hz.unwrap_or(dd.velocity_cutoff_hz),
                },
            },
        };
        control.validate()?;

        let l = raw.link;
        let robot = l.robot.unwrap_or_else(|| "baxter".to_string());
        if robot.is_empty()
            || !robot
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-')
        {
            return Err(invalid(
                "link.robot",
                &robot,
                "must be a non-empty name of letters, digits, _ or -",
            ));
        }
        let arm = match l.arm.as_deref() {
            None | Some("left") => Side::Left,
            Some("right") => Side::Right,
            Some(other) => return Err(invalid("link.arm", other, "must be \"left\" or \"right\"")),
        };
        let command_rate_hz =
            positive("link.command_rate_hz", l.command_rate_hz.unwrap_or(1000.0))?;
        if command_rate_hz > 10_000.0 {
            return Err(invalid(
                "link.command_rate_hz",
                command_rate_hz,
                "must be at most 10000",
            ));
        }
        let handshake_timeout_s = positive(
            "link.handshake_timeout_s",
            l.handshake_timeout_s.unwrap_or(1.0),
        )?;

        let lp = raw.haptic_loop;
        let rate_hz = positive("loop.rate_hz", lp.rate_hz.unwrap_or(1000.0))?;
        if !(100.0..=10_000.0).contains(&rate_hz) {
            return Err(invalid("loop.rate_hz", rate_hz, "must be in [100, 10000]"));
        }
        let spin_us = lp.spin_us.unwrap_or(150.0);
        if !(spin_us.is_finite() && spin_us >= 0.0 && spin_us * 1e3 < 1e9 / rate_hz) {
            return Err(invalid("loop.spin_us", spin_us, "must be in [0, period)"));
        }
        let haptic_loop = LoopConfig {
            period_ns: (1e9 / rate_hz).round() as u64,
            spin_ns: (spin_us * 1e3).round() as u64,
            realtime: lp.realtime.unwrap_or(false),
            stop_at_end: lp.stop_at_end.unwrap_or(true),
        };

        let s = raw.sim;
        let ds = SimConfig::default();
        let dh = HandParams::default();
        let sim = SimConfig {
            hand: HandParams {
                mass_kg: positive("sim.hand_mass_kg", s.hand_mass_kg.unwrap_or(dh.mass_kg))?,
                stiffness_n_per_m: positive(
                    "sim.hand_stiffness_n_per_m",
                    s.hand_stiffness_n_per_m.unwrap_or(dh.stiffness_n_per_m),
                )?,
                damping_n_s_per_m: s.hand_damping_n_s_per_m.unwrap_or(dh.damping_n_s_per_m),
            },
            calibration,
            max_force_n: positive("sim.max_force_n", s.max_force_n.unwrap_or(ds.max_force_n))?,
            tremor_force_n: s.tremor_force_n.unwrap_or(ds.tremor_force_n),
            seed: s.seed.unwrap_or(ds.seed),
            ..ds
        };
        if !(sim.hand.damping_n_s_per_m.is_finite() && sim.hand.damping_n_s_per_m >= 0.0) {
            return Err(invalid(
                "sim.hand_damping_n_s_per_m",
                sim.hand.damping_n_s_per_m,
                "must be zero or positive",
            ));
        }
        if !(sim.tremor_force_n.is_finite() && sim.tremor_force_n >= 0.0) {
            return Err(invalid(
                "sim.tremor_force_n",
                sim.tremor_force_n,
                "must be zero or positive",
            ));
        }

        let openhaptics = raw.device.validate()?;

        let record = raw.record.validate()?;
        let deadband = raw.deadband;
        deadband
            .validate()
            .map_err(|e| invalid(e.field, e.value, e.reason))?;
        let auth = raw.auth.validate()?;
        Ok(MasterConfig {
            auth,
            deadband,
            record,
            control,
            robot,
            arm,
            command_rate_hz,
            handshake_timeout: Duration::from_secs_f64(handshake_timeout_s),
            haptic_loop,
            sim,
            openhaptics,
        })
    }
}

pub use teleop_protocol::program::{refuse_risky, RiskySetting};

/// Stiffest coupling at the stylus that is safe, N/m: the chain's Z-width measured undelayed
/// with the device's damping ceiling (`teleop-lab experiment zwidth`: 2,181 N/m at 2–3 N·s/m;
/// docs/force-feedback.md). Stiffer walls ring or go active at the hand.
pub const SAFE_MAX_STYLUS_STIFFNESS_N_PER_M: f64 = 2200.0;

/// The settings of `cfg` that are valid but not safe.
pub fn risky_settings(cfg: &MasterConfig) -> Vec<RiskySetting> {
    let c = &cfg.control;
    let mut risky = Vec::new();
    let per_k_f = crate::control::device_stiffness_per_k_f(&c.mapping, c.motion_scale);
    let stylus_n_per_m = c.force.k_f_n_per_m * per_k_f;
    if stylus_n_per_m > SAFE_MAX_STYLUS_STIFFNESS_N_PER_M {
        risky.push(RiskySetting {
            field: "force.k_f_n_per_m",
            value: c.force.k_f_n_per_m,
            why: format!(
                "at most {:.0} N/m with this mapping: it makes {stylus_n_per_m:.0} N/m at the \
                 stylus, above the {SAFE_MAX_STYLUS_STIFFNESS_N_PER_M:.0} N/m the chain renders \
                 stably (its measured Z-width)",
                SAFE_MAX_STYLUS_STIFFNESS_N_PER_M / per_k_f
            ),
        });
    }
    risky
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_file_gives_the_defaults() {
        let from_file = MasterConfig::from_toml(DEFAULT_CONFIG_TOML).unwrap();
        assert_eq!(from_file, MasterConfig::from_toml("").unwrap());
        assert_eq!(from_file.control, ControlConfig::default());
        assert_eq!(from_file.haptic_loop.period_ns, 1_000_000);
        assert_eq!(from_file.command_rate_hz, 1000.0);
        assert_eq!(from_file.sim, SimConfig::default());
    }

    #[test]
    fn a_coupling_stiffer_than_the_chain_renders_is_risky_and_named() {
        let default = MasterConfig::from_toml("").unwrap();
        assert!(risky_settings(&default).is_empty());
        // 50,000 N/m of K_f is 205,000 N/m at the stylus (the default mapping's 4.1).
        let stiff = MasterConfig::from_toml("[force]\nk_f_n_per_m = 50000.0\n").unwrap();
        let risky = risky_settings(&stiff);
        assert_eq!(risky.len(), 1);
        assert_eq!(risky[0].field, "force.k_f_n_per_m");
        let err = refuse_risky(&risky, false).unwrap_err().to_string();
        assert!(err.contains("force.k_f_n_per_m") && err.contains("--allow-risky-settings"));
        assert!(refuse_risky(&risky, true).is_ok());
        // Just below the bound is safe: 500 N/m of K_f is 2,050 N/m at the stylus.
        let edge = MasterConfig::from_toml("[force]\nk_f_n_per_m = 500.0\n").unwrap();
        assert!(risky_settings(&edge).is_empty());
    }

    #[test]
    fn errors_name_the_field() {
        let cases = [
            ("[force]\nk_f = 3.0\n", "k_f"),
            ("[force]\nfade_s = 0.5\n", "force.fade_s"),
            ("[force]\ndesired = \"later\"\n", "force.desired"),
            (
                "[force]\nechoed_max_rtt_ms = -1\n",
                "force.echoed_max_rtt_ms",
            ),
            ("[control]\nmode = \"cartesian\"\n", "control.mode"),
            (
                "[control.mapping]\ndelta_rad = 0.1\n",
                "control.mapping.preset",
            ),
            (
                "[control.calibration]\nsign = [1, 1, 1, 1, 1, 2]\n",
                "calibration",
            ),
            ("[link]\narm = \"middle\"\n", "link.arm"),
            ("[link]\ncommand_rate_hz = 0\n", "link.command_rate_hz"),
            ("[loop]\nspin_us = 5000\n", "loop.spin_us"),
            (
                "[sim]\nhand_stiffness_n_per_m = -3\n",
                "sim.hand_stiffness_n_per_m",
            ),
            ("[unknown]\n", "unknown"),
        ];
        for (text, field) in cases {
            let err = MasterConfig::from_toml(text).unwrap_err();
            // The message with its causes, as the program prints it.
            let mut msg = err.to_string();
            let mut source = std::error::Error::source(&err);
            while let Some(s) = source {
                msg.push_str(&format!(": {s}"));
                source = s.source();
            }
            assert!(msg.contains(field), "{text:?}: {msg}");
        }
    }

    #[test]
    fn custom_values_are_taken() {
        let c = MasterConfig::from_toml(
            "[control]\nmode = \"joint-space\"\n[control.mapping]\npreset = \"custom\"\n\
             scale_m_per_mm = [0.002, 0.002, 0.002]\n[force]\ndesired = \"current\"\n\
             [link]\narm = \"right\"\ncommand_rate_hz = 250\n[loop]\nrate_hz = 500\n",
        )
        .unwrap();
        assert_eq!(c.control.mode, ControlMode::JointSpace);
        assert_eq!(
            c.control.mapping.scale_m_per_mm,
            Vector3::new(0.002, 0.002, 0.002)
        );
        assert_eq!(c.control.force.desired, DesiredVariant::Current);
        assert_eq!(c.arm, Side::Right);
        assert_eq!(c.command_rate_hz, 250.0);
        assert_eq!(c.haptic_loop.period_ns, 2_000_000);
    }

    #[test]
    fn the_echoed_variants_rtt_limit_is_in_ms_and_zero_turns_it_off() {
        let c = MasterConfig::from_toml("[force]\necho_max_rtt_ms = 5\n");
        assert!(c.is_err(), "a misspelt key is refused");
        let c = MasterConfig::from_toml("[force]\nechoed_max_rtt_ms = 5\n").unwrap();
        assert_eq!(c.control.force.echoed_max_rtt_s, Some(0.005));
        let c = MasterConfig::from_toml("[force]\nechoed_max_rtt_ms = 0\n").unwrap();
        assert_eq!(c.control.force.echoed_max_rtt_s, None);
    }
}
