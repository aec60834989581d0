//! The program's configuration file (TOML), in two stages as in the slave: serde reads it
//! into typed sections that refuse unknown fields ([`raw`]), then one `validate` checks the
//! ranges and the rules between fields into a [`MasterConfig`] ([`validate`]). Every error
//! names the dotted key: the validation's by construction, the parser's (an unknown key, a
//! wrong type, a word not among the choices) through the position it reports ([`key`]).
//! `teleop-master --show-default-config` prints [`DEFAULT_CONFIG_TOML`]; every field is
//! optional and defaults to the value shown there.

mod key;
mod raw;
mod validate;

use std::path::Path;
use std::time::Duration;

use teleop_kinematics::baxter::Side;
use teleop_record::{RecordConfigError, RecordSettings};

use crate::control::ControlConfigError;
use crate::device::openhaptics::{OpenHapticsConfig, OpenHapticsConfigError};
use crate::device::sim::SimConfig;
use crate::haptic_loop::LoopConfig;

/// The default configuration, as a commented TOML file.
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../default_config.toml");

/// The validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct MasterConfig {
    /// Controller.
    pub control: crate::control::ControlConfig,
    /// Robot name in the key space of the target the master starts on.
    pub robot: String,
    /// Its arm.
    pub arm: Side,
    /// Every arm the master may drive, in the order the operator's `next` goes through them
    /// (`[[link.targets]]`; the start's alone without it). Never empty.
    pub targets: Vec<crate::pairing::Target>,
    /// Which of them the master starts on (`robot`/`arm`).
    pub start_target: usize,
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
    /// Not valid TOML, or an unknown key, or a value of the wrong type or not among the
    /// choices: the parser's message, with the key it is about when there is one.
    #[error("{}: {message}", parse_place(key.as_deref(), *line))]
    Parse {
        /// The dotted key, when the error is about one.
        key: Option<String>,
        /// Line of the file, from 1, when the parser gave a position.
        line: Option<usize>,
        /// What the parser found wrong (named `message`, not `source`: printed once).
        message: String,
    },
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

impl ConfigError {
    /// The parser's error on `text`, with the key it points at.
    fn parse(text: &str, e: &toml::de::Error) -> ConfigError {
        let at = e.span().map(|s| s.start);
        ConfigError::Parse {
            key: at.and_then(|at| key::key_at(text, at)),
            line: at.map(|at| key::line_of(text, at)),
            message: e.message().trim().to_string(),
        }
    }

    /// The dotted key the error names, when it names one.
    pub fn key(&self) -> Option<&str> {
        match self {
            ConfigError::Parse { key, .. } => key.as_deref(),
            ConfigError::Invalid { field, .. } => Some(field),
            ConfigError::Key { field, .. } => Some(field),
            _ => None,
        }
    }
}

/// Where a parse error is: the key and the line, as far as they are known.
fn parse_place(key: Option<&str>, line: Option<usize>) -> String {
    let mut place = match key {
        Some(k) => format!("config key `{k}`"),
        None => "config".to_string(),
    };
    if let Some(line) = line {
        place.push_str(&format!(" (line {line})"));
    }
    place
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
        let raw: raw::RawConfig = toml::from_str(text).map_err(|e| ConfigError::parse(text, &e))?;
        raw.validate()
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
    use crate::control::{ControlConfig, DesiredVariant};
    use nalgebra::Vector3;
    use teleop_protocol::common::ControlMode;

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

    #[test]
    fn an_unknown_key_is_named_with_its_table() {
        for (text, key) in [
            ("[loop]\nrate_hx = 1000\n", "loop.rate_hx"),
            ("[force.damping]\nenable = true\n", "force.damping.enable"),
            ("[haptic]\nrate_hz = 1000\n", "haptic"),
            ("robot = \"baxter\"\n", "robot"),
        ] {
            let err = MasterConfig::from_toml(text).unwrap_err();
            assert_eq!(err.key(), Some(key), "{text:?}: {err}");
            let msg = err.to_string();
            assert!(msg.contains(&format!("`{key}`")), "{text:?}: {msg}");
            assert!(msg.contains("unknown field"), "{text:?}: {msg}");
        }
    }

    #[test]
    fn a_value_of_the_wrong_type_is_named_with_its_table() {
        for (text, key, line) in [
            ("[loop]\nrate_hz = \"fast\"\n", "loop.rate_hz", 2),
            ("[link]\nrobot = 3\n", "link.robot", 2),
            (
                "# a comment\n[force.passivity]\n\nenabled = 1 # yes\n",
                "force.passivity.enabled",
                4,
            ),
            (
                "[control.calibration]\nsign = [\n  -1.0, 1.0, 1.0,\n  1.0, 1.0, \"x\",\n]\n",
                "control.calibration.sign",
                4,
            ),
            ("[control]\nmode = \"cartesian\"\n", "control.mode", 2),
            ("[link]\narm = \"middle\"\n", "link.arm", 2),
        ] {
            let err = MasterConfig::from_toml(text).unwrap_err();
            assert_eq!(err.key(), Some(key), "{text:?}: {err}");
            let msg = err.to_string();
            assert!(
                msg.contains(&format!("`{key}`")) && msg.contains(&format!("line {line}")),
                "{text:?}: {msg}"
            );
        }
    }

    #[test]
    fn a_value_out_of_range_is_named_with_the_problem() {
        for (text, key, problem) in [
            ("[loop]\nrate_hz = -5\n", "loop.rate_hz", "-5"),
            ("[loop]\nrate_hz = 50\n", "loop.rate_hz", "[100, 10000]"),
            (
                "[link]\ncommand_rate_hz = 20000\n",
                "link.command_rate_hz",
                "at most 10000",
            ),
            ("[link]\nrobot = \"bax ter\"\n", "link.robot", "letters"),
            (
                "[sim]\ntremor_force_n = -1\n",
                "sim.tremor_force_n",
                "positive",
            ),
        ] {
            let err = MasterConfig::from_toml(text).unwrap_err();
            assert_eq!(err.key(), Some(key), "{text:?}: {err}");
            let msg = err.to_string();
            assert!(
                msg.contains(key) && msg.contains(problem),
                "{text:?}: {msg}"
            );
        }
    }

    #[test]
    fn targets_list_the_arms_and_robot_and_arm_pick_the_start() {
        let one = MasterConfig::from_toml("[link]\nrobot = \"r1\"\narm = \"right\"\n").unwrap();
        assert_eq!(one.targets.len(), 1);
        assert_eq!(one.targets[0].to_string(), "r1/right");
        let list =
            "[[link.targets]]\nrobot = \"r0\"\n[[link.targets]]\nrobot = \"r1\"\narm = \"right\"\n";
        let c = MasterConfig::from_toml(list).unwrap();
        let names: Vec<String> = c.targets.iter().map(|t| t.to_string()).collect();
        assert_eq!(names, ["r0/left", "r1/right"]);
        assert_eq!(
            (c.start_target, c.robot.as_str(), c.arm),
            (0, "r0", Side::Left)
        );
        let c =
            MasterConfig::from_toml(&format!("[link]\nrobot = \"r1\"\narm = \"right\"\n{list}"))
                .unwrap();
        assert_eq!(
            (c.start_target, c.robot.as_str(), c.arm),
            (1, "r1", Side::Right)
        );
        for (text, key) in [
            (format!("[link]\nrobot = \"r9\"\n{list}"), "link.robot"),
            (
                "[[link.targets]]\nrobot = \"r0\"\n[[link.targets]]\nrobot = \"r0\"\n".into(),
                "link.targets[1]",
            ),
            (
                "[[link.targets]]\nrobot = \"r 0\"\n".into(),
                "link.targets[0].robot",
            ),
        ] {
            let err = MasterConfig::from_toml(&text).unwrap_err();
            assert_eq!(err.key(), Some(key), "{text:?}: {err}");
        }
    }

    #[test]
    fn a_syntax_error_says_its_line() {
        let err = MasterConfig::from_toml("[loop]\nrate_hz = = 3\n").unwrap_err();
        assert!(err.to_string().contains("line 2"), "{err}");
    }
}
