//! The configuration file as written: one serde struct per section, every field typed (enums
//! for the words, arrays for the vectors) and defaulted to what `default_config.toml` shows,
//! unknown fields refused. Why a separate stage: serde then says what is unknown or of the
//! wrong type, and naming the key is left to [`super::key`]; the ranges and the rules between
//! fields are checked once, in [`super::validate`], on values that are already typed.

use std::path::PathBuf;

use serde::Deserialize;
use teleop_kinematics::omni::OmniCalibration;
use teleop_record::{MasterLinkSampler, RawRecord};

use crate::control::{
    DampingConfig, DesiredVariant, ForceConfig, PassivityConfig, PassivityScheme,
};
use crate::device::openhaptics::RawDeviceSection;
use crate::device::sim::hand::HandParams;
use crate::device::sim::SimConfig;

/// The whole file.
#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawConfig {
    pub control: RawControl,
    pub force: RawForce,
    pub link: RawLink,
    #[serde(rename = "loop")]
    pub haptic_loop: RawLoop,
    pub record: RawRecord<MasterLinkSampler>,
    pub sim: RawSim,
    pub device: RawDeviceSection,
    pub deadband: teleop_protocol::deadband::DeadbandConfig,
    pub auth: RawAuth,
}

/// `control.mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub(super) enum RawMode {
    /// The stylus pose, mapped; the slave runs CLIK.
    #[default]
    TaskSpace,
    /// The Omni's DH angles.
    JointSpace,
}

/// `[control]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawControl {
    pub mode: RawMode,
    pub motion_scale: f64,
    pub mapping: RawMapping,
    pub calibration: RawCalibration,
}

impl Default for RawControl {
    fn default() -> Self {
        RawControl {
            mode: RawMode::default(),
            motion_scale: 1.0,
            mapping: RawMapping::default(),
            calibration: RawCalibration::default(),
        }
    }
}

/// `control.mapping.preset`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub(super) enum RawPreset {
    /// The paper's mapping of the left arm.
    #[default]
    PaperLeft,
    /// The fields below, the missing ones at the paper's values.
    Custom,
}

/// `[control.mapping]`. The three values stay optional: with `custom`, a missing one is the
/// paper's, and with `paper-left` a given one is refused, so absence means something.
#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawMapping {
    pub preset: RawPreset,
    pub delta_rad: Option<f64>,
    pub scale_m_per_mm: Option<[f64; 3]>,
    pub translation_m: Option<[f64; 3]>,
}

/// `[control.calibration]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawCalibration {
    pub sign: [f64; 6],
    pub offset_rad: [f64; 6],
}

impl Default for RawCalibration {
    fn default() -> Self {
        let c = OmniCalibration::default();
        RawCalibration {
            sign: c.sign,
            offset_rad: c.offset_rad,
        }
    }
}

/// `force.desired`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(super) enum RawDesired {
    /// The contact model.
    Model,
    /// The slave against the target sent now.
    Current,
    /// The slave's reported error.
    Echoed,
}

/// `force.passivity.scheme`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(super) enum RawScheme {
    /// The observer at the device port.
    OnePort,
    /// The pools at both ends.
    TwoPort,
}

/// `[force]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawForce {
    pub k_f_n_per_m: f64,
    pub max_force_n: f64,
    pub desired: RawDesired,
    /// 0: never suspended.
    pub echoed_max_rtt_ms: f64,
    pub ramp_s: f64,
    pub max_rate_n_per_s: f64,
    pub clearance_cue_n: f64,
    pub fade_s: f64,
    pub state_timeout_s: f64,
    pub damping: RawDamping,
    pub passivity: RawPassivity,
}

impl Default for RawForce {
    fn default() -> Self {
        let f = ForceConfig::default();
        RawForce {
            k_f_n_per_m: f.k_f_n_per_m,
            max_force_n: f.max_force_n,
            desired: RawDesired::from(f.desired),
            echoed_max_rtt_ms: f.echoed_max_rtt_s.map_or(0.0, |s| s * 1e3),
            ramp_s: f.ramp_s,
            max_rate_n_per_s: f.max_rate_n_per_s,
            clearance_cue_n: f.clearance_cue_n,
            fade_s: f.fade_s,
            state_timeout_s: f.state_timeout_s,
            damping: RawDamping::default(),
            passivity: RawPassivity::default(),
        }
    }
}

/// `[force.damping]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawDamping {
    pub enabled: bool,
    pub passivity_factor: f64,
    pub servo_lag_s: f64,
    pub min_n_s_per_m: f64,
    pub max_n_s_per_m: f64,
    pub rtt_decay_s: f64,
    pub velocity_cutoff_hz: f64,
}

impl Default for RawDamping {
    fn default() -> Self {
        let d = DampingConfig::default();
        RawDamping {
            enabled: d.enabled,
            passivity_factor: d.passivity_factor,
            servo_lag_s: d.servo_lag_s,
            min_n_s_per_m: d.min_n_s_per_m,
            max_n_s_per_m: d.max_n_s_per_m,
            rtt_decay_s: d.rtt_decay_s,
            velocity_cutoff_hz: d.velocity_cutoff_hz,
        }
    }
}

/// `[force.passivity]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawPassivity {
    pub scheme: RawScheme,
    pub enabled: bool,
    pub max_damping_n_s_per_m: f64,
    pub max_stored_energy_j: f64,
    pub initial_energy_j: f64,
    pub harvest_damping_n_s_per_m: f64,
    pub reserve_j: f64,
    pub pool_time_constant_s: f64,
    pub book_stiffness_ratio: f64,
}

impl Default for RawPassivity {
    fn default() -> Self {
        let p = PassivityConfig::default();
        RawPassivity {
            scheme: RawScheme::from(p.scheme),
            enabled: p.enabled,
            max_damping_n_s_per_m: p.max_damping_n_s_per_m,
            max_stored_energy_j: p.max_stored_energy_j,
            initial_energy_j: p.initial_energy_j,
            harvest_damping_n_s_per_m: p.harvest_damping_n_s_per_m,
            reserve_j: p.reserve_j,
            pool_time_constant_s: p.pool_time_constant_s,
            book_stiffness_ratio: p.book_stiffness_ratio,
        }
    }
}

/// `link.arm`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub(super) enum RawArm {
    /// Baxter's left arm.
    #[default]
    Left,
    /// Baxter's right arm.
    Right,
}

/// `[link]`. `robot` and `arm` are options so that, beside `[[link.targets]]`, a file that
/// names them picks the start among the targets.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawLink {
    pub robot: Option<String>,
    pub arm: Option<RawArm>,
    pub targets: Vec<RawTarget>,
    pub command_rate_hz: f64,
    pub handshake_timeout_s: f64,
}

/// One `[[link.targets]]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawTarget {
    pub robot: String,
    #[serde(default)]
    pub arm: RawArm,
}

impl Default for RawLink {
    fn default() -> Self {
        RawLink {
            robot: None,
            arm: None,
            targets: Vec::new(),
            command_rate_hz: 1000.0,
            handshake_timeout_s: 1.0,
        }
    }
}

/// `[loop]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawLoop {
    pub rate_hz: f64,
    pub spin_us: f64,
    pub realtime: bool,
    pub stop_at_end: bool,
}

impl Default for RawLoop {
    fn default() -> Self {
        RawLoop {
            rate_hz: 1000.0,
            spin_us: 150.0,
            realtime: false,
            stop_at_end: true,
        }
    }
}

/// `[sim]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawSim {
    pub hand_mass_kg: f64,
    pub hand_stiffness_n_per_m: f64,
    pub hand_damping_n_s_per_m: f64,
    pub max_force_n: f64,
    pub tremor_force_n: f64,
    pub seed: u64,
}

impl Default for RawSim {
    fn default() -> Self {
        let s = SimConfig::default();
        let h = HandParams::default();
        RawSim {
            hand_mass_kg: h.mass_kg,
            hand_stiffness_n_per_m: h.stiffness_n_per_m,
            hand_damping_n_s_per_m: h.damping_n_s_per_m,
            max_force_n: s.max_force_n,
            tremor_force_n: s.tremor_force_n,
            seed: s.seed,
        }
    }
}

/// `[auth]`. Optional throughout: each key's absence is a choice (no identity, no pin).
#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub(super) struct RawAuth {
    pub identity_key_file: Option<PathBuf>,
    pub robot_key: Option<String>,
    pub known_robots_file: Option<PathBuf>,
}

impl From<DesiredVariant> for RawDesired {
    fn from(d: DesiredVariant) -> Self {
        match d {
            DesiredVariant::Model => RawDesired::Model,
            DesiredVariant::Current => RawDesired::Current,
            DesiredVariant::Echoed => RawDesired::Echoed,
        }
    }
}

impl From<RawDesired> for DesiredVariant {
    fn from(d: RawDesired) -> Self {
        match d {
            RawDesired::Model => DesiredVariant::Model,
            RawDesired::Current => DesiredVariant::Current,
            RawDesired::Echoed => DesiredVariant::Echoed,
        }
    }
}

impl From<PassivityScheme> for RawScheme {
    fn from(s: PassivityScheme) -> Self {
        match s {
            PassivityScheme::OnePort => RawScheme::OnePort,
            PassivityScheme::TwoPort => RawScheme::TwoPort,
        }
    }
}

impl From<RawScheme> for PassivityScheme {
    fn from(s: RawScheme) -> Self {
        match s {
            RawScheme::OnePort => PassivityScheme::OnePort,
            RawScheme::TwoPort => PassivityScheme::TwoPort,
        }
    }
}
