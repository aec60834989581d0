//! The slave's configuration file, in two stages: a raw serde form that refuses unknown
//! fields, then a validated typed form whose errors name the field.
//!
//! Every field has a default, so an empty file is a valid configuration and
//! `teleop-slave --show-default-config` prints the complete file with its defaults.

use std::path::Path;

use serde::{Deserialize, Serialize};
use teleop_kinematics::baxter::{BaxterLengths, Side};
use teleop_kinematics::clik::{ClikConfig, ClikTask};
use teleop_kinematics::joint_map::JointMapping;
use teleop_record::{RawRecord, RecordConfigError, RecordSettings, SlaveStatsSampler};

use crate::arm::kinematic::KinematicConfig;
use crate::arm::model::NEUTRAL_Q_RAD;
use crate::arm::ros1::{RawRos1, Ros1Config};
use crate::arm::sim::{PdGains, Scene, SimConfig};
use crate::arm::JOINTS;
use crate::control::keep_clear::KeepClearConfig;
use crate::control::safety::{CommandBounds, TrackingLimits};
use crate::control::{ControlConfig, FeedforwardConfig, PassivityConfig};

/// Errors of the configuration.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The TOML did not parse (the message names the field and the line).
    #[error("config does not parse: {source}")]
    Parse {
        /// The parser's error.
        #[from]
        source: toml::de::Error,
    },
    /// A value is out of range.
    #[error("config field `{field}` is invalid ({value}): {reason}")]
    Invalid {
        /// The dotted field name.
        field: &'static str,
        /// The offending value, printed.
        value: String,
        /// What is expected.
        reason: &'static str,
    },
    /// `[record]` holds a value out of range (the field is named).
    #[error(transparent)]
    Record(#[from] RecordConfigError),
    /// A key file or key line of `[auth]` is unusable.
    #[error("config field `{field}`: {error}")]
    Key {
        /// The dotted field name.
        field: &'static str,
        /// What is wrong with the key (named `error`, not `source`: the message already
        /// says it, and a source would be printed twice).
        error: teleop_protocol::auth::files::KeyFileError,
    },
}

/// `[auth]`: who the robot is and which operators may hold it (PROTOCOL.md section 6).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RawAuth {
    /// The robot's secret key file (`teleop-slave keygen --out FILE` writes one); masters
    /// pin its public key. Unset: ephemeral keys only (anyone can answer for the robot).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub identity_key_file: Option<std::path::PathBuf>,
    /// The public key lines (`teleop-x25519 <hex> [comment]`) of the operators that may hold
    /// the slave, as `teleop-master keygen` prints them. Empty: any master may.
    pub authorized_operators: Vec<String>,
}

/// Task-space tracking: position only, or the full pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TaskKind {
    /// Position only (3-D); the orientation follows the null space.
    Position,
    /// Position and orientation (6-D).
    Pose,
}

/// Which DH lengths the controller's model uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LengthsKind {
    /// The lengths of the robot's URDF (matches the simulator).
    Urdf,
    /// The paper's rounded lengths (Table II).
    Paper,
}

/// `[control]`: rates, timeouts and safety limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawControl {
    /// Control loop rate, Hz.
    pub rate_hz: f64,
    /// Watchdog: no valid command for this long → Holding, milliseconds.
    pub cmd_timeout_ms: f64,
    /// After a hold the link caused, engage again when the same press's commands return
    /// (from where the arm is held, offsets re-captured); false: every hold needs a new press.
    pub resume_after_link_loss: bool,
    /// A command that waited on the way (its one-way delay this much above the link's
    /// recent minimum: a queue in the transport) is dropped as stale, milliseconds; 0 turns
    /// the check off.
    pub max_command_queue_ms: f64,
    /// Task-space tracking: `position` or `pose`.
    pub task: TaskKind,
    /// DH lengths of the controller's model: `urdf` or `paper`.
    pub lengths: LengthsKind,
    /// Fraction of the joint velocity limits the targets may use, (0, 1].
    pub speed_ratio: f64,
    /// Distance kept from every joint limit, radians.
    pub joint_limit_margin_rad: f64,
    /// Largest target change of one joint in one tick, radians.
    pub max_step_rad: f64,
    /// Deceleration of the controlled stop, per joint, rad/s².
    pub stop_decel_rad_s2: [f64; JOINTS],
    /// Joint-space mode: largest joint difference at which engaging is allowed, radians.
    pub engage_max_joint_error_rad: f64,
    /// Tracking-error fault: position limit, metres.
    pub max_position_error_m: f64,
    /// Tracking-error fault: orientation limit (pose task), radians.
    pub max_orientation_error_rad: f64,
    /// Tracking-error fault: how long the error must stay above a limit, milliseconds.
    pub tracking_sustain_ms: f64,
    /// Commands farther than this from the base origin are rejected, metres.
    pub max_command_position_m: f64,
    /// Task space: aim CLIK ahead of the target by its commanded velocity (removes the
    /// `v / K` lag of the paper's CLIK law).
    pub velocity_feedforward: bool,
    /// With feedforward: extra lead for the arm's own position servo, milliseconds.
    pub feedforward_servo_lag_ms: f64,
    /// Run the control thread under `SCHED_FIFO` (needs the privilege; without it the loop
    /// runs at normal priority and says so).
    pub realtime: bool,
}

impl Default for RawControl {
    fn default() -> Self {
        let c = ControlConfig::default();
        Self {
            rate_hz: 500.0,
            cmd_timeout_ms: c.cmd_timeout_ns as f64 * 1e-6,
            resume_after_link_loss: c.resume_after_link_loss,
            max_command_queue_ms: c.max_command_queue_ns.map_or(0.0, |n| n as f64 * 1e-6),
            task: TaskKind::Position,
            lengths: LengthsKind::Urdf,
            speed_ratio: c.speed_ratio,
            joint_limit_margin_rad: c.joint_limit_margin_rad,
            max_step_rad: c.max_step_rad,
            stop_decel_rad_s2: c.stop_decel_rad_s2,
            engage_max_joint_error_rad: c.engage_max_joint_error_rad,
            max_position_error_m: c.tracking.max_position_error_m,
            max_orientation_error_rad: c.tracking.max_orientation_error_rad,
            tracking_sustain_ms: c.tracking.sustain_ns as f64 * 1e-6,
            max_command_position_m: c.bounds.max_position_norm_m,
            velocity_feedforward: c.feedforward.is_some(),
            feedforward_servo_lag_ms: c.feedforward.unwrap_or_default().servo_lag_s * 1e3,
            realtime: false,
        }
    }
}

/// `[network]`: naming and reporting.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawNetwork {
    /// Robot name in the key space.
    pub robot: String,
    /// Period of the one-line status log, seconds (0 = off).
    pub status_interval_s: f64,
}

impl Default for RawNetwork {
    fn default() -> Self {
        Self {
            robot: "baxter".into(),
            status_interval_s: 2.0,
        }
    }
}

/// `[sim]`: the physics simulator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawSim {
    /// Fixed physics step, seconds.
    pub dt_s: f64,
    /// Motor stiffness per joint, N·m/rad.
    pub kp_nm_per_rad: [f64; JOINTS],
    /// Motor damping per joint, N·m·s/rad.
    pub kd_nms_per_rad: [f64; JOINTS],
    /// Model-based gravity compensation in the motors.
    pub gravity_compensation: bool,
    /// Joint positions at start, radians.
    pub initial_q_rad: [f64; JOINTS],
    /// Constraint solver iterations per step.
    pub solver_iterations: usize,
    /// Most physics steps one advance may run to catch up (the simulation falls behind real
    /// time rather than stall the thread that advances it).
    pub max_catch_up_steps: u32,
    /// Run the simulator on a thread of its own beside the control loop, as a real arm's
    /// controllers run (true), or step it inside each control tick, which then pays for the
    /// physics (false; to compare the two).
    pub own_thread: bool,
    /// The scene: floor and boxes.
    pub scene: Scene,
}

impl Default for RawSim {
    fn default() -> Self {
        let c = SimConfig::default();
        Self {
            dt_s: c.dt_s,
            kp_nm_per_rad: c.gains.kp_nm_per_rad,
            kd_nms_per_rad: c.gains.kd_nms_per_rad,
            gravity_compensation: c.gravity_compensation,
            initial_q_rad: NEUTRAL_Q_RAD,
            solver_iterations: c.solver_iterations,
            max_catch_up_steps: c.max_catch_up_steps,
            own_thread: true,
            scene: c.scene,
        }
    }
}

/// `[kinematic]`: the kinematic arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawKinematic {
    /// Integration step, seconds.
    pub dt_s: f64,
    /// First-order lag, seconds.
    pub lag_s: f64,
    /// Acceleration limit per joint, rad/s².
    pub max_accel_rad_s2: [f64; JOINTS],
    /// Joint positions at start, radians.
    pub initial_q_rad: [f64; JOINTS],
}

impl Default for RawKinematic {
    fn default() -> Self {
        let c = KinematicConfig::default();
        Self {
            dt_s: c.dt_s,
            lag_s: c.lag_s,
            max_accel_rad_s2: c.max_accel_rad_s2,
            initial_q_rad: c.initial_q_rad,
        }
    }
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RawConfig {
    /// Rates, timeouts, safety limits.
    pub control: RawControl,
    /// CLIK law and gains (the task is `control.task`).
    pub clik: ClikConfig,
    /// Joint-space mapping (Omni → Baxter).
    pub joint_mapping: JointMapping,
    /// The slave's port of the two-port passivity controller.
    pub passivity: PassivityConfig,
    /// Naming and reporting.
    pub network: RawNetwork,
    /// The physics simulator.
    pub sim: RawSim,
    /// The kinematic arm.
    pub kinematic: RawKinematic,
    /// Session recording.
    pub record: RawRecord<SlaveStatsSampler>,
    /// The real robot over ROS 1 (`--arm ros1`).
    pub ros1: RawRos1,
    /// The perceptual deadband of the states (off by default).
    pub deadband: teleop_protocol::deadband::DeadbandConfig,
    /// The robot's identity and its authorised operators.
    pub auth: RawAuth,
    /// Keep clear of the robot's other arm and body (off by default).
    pub clearance: RawClearance,
}

/// `[clearance]`: keep clear of the robot's other arm (driven by its own slave) and of the
/// torso and head. Off while `sibling_arm` is empty.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawClearance {
    /// The other arm of the same robot (`"left"` or `"right"`), whose slave's states are
    /// read; empty: the stage is off.
    pub sibling_arm: String,
    /// The gap kept, surface to surface, m.
    pub clearance_m: f64,
    /// Closing steps are slowed over this band above the clearance, m.
    pub slow_band_m: f64,
    /// Also keep clear of the torso and head.
    pub body: bool,
    /// A sibling state older than this is stale: steps toward its last position are held,
    /// ms.
    pub sibling_max_age_ms: f64,
}

impl Default for RawClearance {
    fn default() -> Self {
        let g = crate::arm::clearance::ClearanceConfig::default();
        Self {
            sibling_arm: String::new(),
            clearance_m: g.clearance_m,
            slow_band_m: g.slow_band_m,
            body: g.body,
            sibling_max_age_ms: 100.0,
        }
    }
}

impl RawClearance {
    /// The validated stage for arm `side` and the sibling's arm name, or `None` when off.
    fn validate(
        &self,
        side: Side,
        rate_hz: f64,
    ) -> Result<Option<(KeepClearConfig, String)>, ConfigError> {
        if self.sibling_arm.is_empty() {
            return Ok(None);
        }
        let sibling = match self.sibling_arm.as_str() {
            "left" => Side::Left,
            "right" => Side::Right,
            other => {
                return Err(invalid(
                    "clearance.sibling_arm",
                    format!("{other:?}"),
                    "must be \"left\", \"right\" or empty (off)",
                ))
            }
        };
        if sibling == side {
            return Err(invalid(
                "clearance.sibling_arm",
                format!("{:?}", self.sibling_arm),
                "must be the other arm than this slave's --side",
            ));
        }
        let clearance_m = positive("clearance.clearance_m", self.clearance_m)?;
        if clearance_m > 0.5 {
            return Err(invalid(
                "clearance.clearance_m",
                clearance_m,
                "must be at most 0.5 m",
            ));
        }
        let slow_band_m = non_negative("clearance.slow_band_m", self.slow_band_m)?;
        if slow_band_m > 0.5 {
            return Err(invalid(
                "clearance.slow_band_m",
                slow_band_m,
                "must be at most 0.5 m",
            ));
        }
        let age_ms = positive("clearance.sibling_max_age_ms", self.sibling_max_age_ms)?;
        if age_ms * 1e-3 < 2.0 / rate_hz || age_ms > 1000.0 {
            return Err(invalid(
                "clearance.sibling_max_age_ms",
                age_ms,
                "must cover two control ticks and be at most 1000 ms",
            ));
        }
        Ok(Some((
            KeepClearConfig {
                guard: crate::arm::clearance::ClearanceConfig {
                    clearance_m,
                    slow_band_m,
                    body: self.body,
                },
                sibling_max_age_ns: (age_ms * 1e6).round() as u64,
            },
            self.sibling_arm.clone(),
        )))
    }
}

/// The validated configuration (for one arm side, chosen on the command line).
#[derive(Debug, Clone, PartialEq)]
pub struct SlaveConfig {
    /// Control loop rate, Hz.
    pub rate_hz: f64,
    /// Control thread under `SCHED_FIFO` when permitted.
    pub realtime: bool,
    /// The controller's settings.
    pub control: ControlConfig,
    /// The physics simulator's settings.
    pub sim: SimConfig,
    /// The physics simulator on a thread of its own (`sim.own_thread`).
    pub sim_own_thread: bool,
    /// The kinematic arm's settings.
    pub kinematic: KinematicConfig,
    /// Session recording (`[record]`).
    pub record: RecordSettings,
    /// The ROS 1 backend's settings.
    pub ros1: Ros1Config,
    /// Robot name in the key space.
    pub robot: String,
    /// Status log period, seconds (0 = off).
    pub status_interval_s: f64,
    /// The perceptual deadband the state publisher gates the states with.
    pub deadband: teleop_protocol::deadband::DeadbandConfig,
    /// The robot's identity, loaded from `auth.identity_key_file`.
    pub identity: Option<teleop_protocol::auth::Identity>,
    /// The authorised operators' keys with their comments (empty: any).
    pub authorized_operators: Vec<(teleop_protocol::PublicKey, String)>,
    /// The other arm whose states the clearance stage reads (`None`: off).
    pub sibling_arm: Option<String>,
}

fn invalid(
    field: &'static str,
    value: impl std::fmt::Display,
    reason: &'static str,
) -> ConfigError {
    ConfigError::Invalid {
        field,
        value: value.to_string(),
        reason,
    }
}

fn positive(field: &'static str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(invalid(field, v, "must be a positive number"))
    }
}

fn all_positive(field: &'static str, v: &[f64]) -> Result<(), ConfigError> {
    for x in v {
        positive(field, *x)?;
    }
    Ok(())
}

fn non_negative(field: &'static str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(invalid(field, v, "must be zero or a positive number"))
    }
}

impl RawConfig {
    /// Parses a TOML text.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        Ok(toml::from_str(text)?)
    }

    /// Reads and parses a file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text)
    }

    /// The defaults as TOML.
    pub fn default_toml() -> String {
        toml::to_string_pretty(&RawConfig::default()).unwrap_or_default()
    }

    /// Validates into the typed configuration for `side`.
    pub fn validate(&self, side: Side) -> Result<SlaveConfig, ConfigError> {
        let c = &self.control;
        let rate_hz = positive("control.rate_hz", c.rate_hz)?;
        if rate_hz > 2000.0 {
            return Err(invalid(
                "control.rate_hz",
                rate_hz,
                "must be at most 2000 Hz",
            ));
        }
        let timeout_ms = positive("control.cmd_timeout_ms", c.cmd_timeout_ms)?;
        if timeout_ms * 1e-3 < 2.0 / rate_hz {
            return Err(invalid(
                "control.cmd_timeout_ms",
                timeout_ms,
                "must cover at least two control ticks",
            ));
        }
        let queue_ms = non_negative("control.max_command_queue_ms", c.max_command_queue_ms)?;
        if queue_ms > 0.0 && queue_ms * 1e-3 < 2.0 / rate_hz {
            return Err(invalid(
                "control.max_command_queue_ms",
                queue_ms,
                "must be 0 (off) or cover at least two control ticks",
            ));
        }
        let speed_ratio = positive("control.speed_ratio", c.speed_ratio)?;
        if speed_ratio > 1.0 {
            return Err(invalid(
                "control.speed_ratio",
                speed_ratio,
                "must lie in (0, 1]",
            ));
        }
        non_negative("control.joint_limit_margin_rad", c.joint_limit_margin_rad)?;
        if c.joint_limit_margin_rad > 0.5 {
            return Err(invalid(
                "control.joint_limit_margin_rad",
                c.joint_limit_margin_rad,
                "must be at most 0.5 rad",
            ));
        }
        positive("control.max_step_rad", c.max_step_rad)?;
        all_positive("control.stop_decel_rad_s2", &c.stop_decel_rad_s2)?;
        positive(
            "control.engage_max_joint_error_rad",
            c.engage_max_joint_error_rad,
        )?;
        positive("control.max_position_error_m", c.max_position_error_m)?;
        positive(
            "control.max_orientation_error_rad",
            c.max_orientation_error_rad,
        )?;
        non_negative("control.tracking_sustain_ms", c.tracking_sustain_ms)?;
        positive("control.max_command_position_m", c.max_command_position_m)?;
        non_negative(
            "control.feedforward_servo_lag_ms",
            c.feedforward_servo_lag_ms,
        )?;
        if c.feedforward_servo_lag_ms > 500.0 {
            return Err(invalid(
                "control.feedforward_servo_lag_ms",
                c.feedforward_servo_lag_ms,
                "must be at most 500 ms",
            ));
        }

        let p = &self.passivity;
        non_negative("passivity.credit_j", p.credit_j)?;
        non_negative("passivity.reserve_j", p.reserve_j)?;
        non_negative("passivity.pool_time_constant_s", p.pool_time_constant_s)?;
        non_negative("passivity.held_error_m", p.held_error_m)?;
        non_negative("passivity.still_speed_m_s", p.still_speed_m_s)?;
        self.deadband
            .validate()
            .map_err(|e| invalid(e.field, e.value, e.reason))?;

        let mut clik = self.clik;
        let task = match c.task {
            TaskKind::Position => ClikTask::Position,
            TaskKind::Pose => ClikTask::Pose,
        };
        if clik.task != task {
            return Err(invalid(
                "clik.task",
                format!("{:?}", clik.task),
                "must equal control.task (set the task there)",
            ));
        }
        clik.task = task;
        clik.validate()
            .map_err(|e| invalid("clik", e, "see the CLIK settings"))?;
        self.joint_mapping
            .validate()
            .map_err(|e| invalid("joint_mapping", e, "see the joint mapping settings"))?;

        let clearance = self.clearance.validate(side, rate_hz)?;
        let control = ControlConfig {
            clearance: clearance.as_ref().map(|c| c.0),
            side,
            lengths: match c.lengths {
                LengthsKind::Urdf => BaxterLengths::Urdf,
                LengthsKind::Paper => BaxterLengths::Paper,
            },
            clik,
            joint_mapping: self.joint_mapping,
            cmd_timeout_ns: (timeout_ms * 1e6).round() as u64,
            resume_after_link_loss: c.resume_after_link_loss,
            max_command_queue_ns: (queue_ms > 0.0).then(|| (queue_ms * 1e6).round() as u64),
            speed_ratio,
            joint_limit_margin_rad: c.joint_limit_margin_rad,
            max_step_rad: c.max_step_rad,
            stop_decel_rad_s2: c.stop_decel_rad_s2,
            engage_max_joint_error_rad: c.engage_max_joint_error_rad,
            tracking: TrackingLimits {
                max_position_error_m: c.max_position_error_m,
                max_orientation_error_rad: c.max_orientation_error_rad,
                sustain_ns: (c.tracking_sustain_ms * 1e6).round() as u64,
            },
            bounds: CommandBounds {
                max_position_norm_m: c.max_command_position_m,
                ..CommandBounds::default()
            },
            // A late tick integrates at most five nominal periods.
            max_dt_s: 5.0 / rate_hz,
            feedforward: c.velocity_feedforward.then(|| FeedforwardConfig {
                servo_lag_s: c.feedforward_servo_lag_ms * 1e-3,
                ..FeedforwardConfig::default()
            }),
            passivity: self.passivity,
        };

        let s = &self.sim;
        let dt = positive("sim.dt_s", s.dt_s)?;
        if dt > 0.001 {
            return Err(invalid(
                "sim.dt_s",
                dt,
                "must be at most 0.001 s (≥ 1 kHz physics)",
            ));
        }
        for v in s.kp_nm_per_rad.iter().chain(&s.kd_nms_per_rad) {
            non_negative("sim.kp_nm_per_rad/kd_nms_per_rad", *v)?;
        }
        if s.solver_iterations == 0 {
            return Err(invalid("sim.solver_iterations", 0, "must be at least 1"));
        }
        if s.max_catch_up_steps == 0 {
            return Err(invalid("sim.max_catch_up_steps", 0, "must be at least 1"));
        }
        s.scene
            .validate()
            .map_err(|e| invalid("sim.scene", e, "see the scene settings"))?;
        let sim = SimConfig {
            side,
            dt_s: dt,
            gains: PdGains {
                kp_nm_per_rad: s.kp_nm_per_rad,
                kd_nms_per_rad: s.kd_nms_per_rad,
            },
            gravity_compensation: s.gravity_compensation,
            initial_q_rad: s.initial_q_rad,
            solver_iterations: s.solver_iterations,
            max_catch_up_steps: s.max_catch_up_steps,
            scene: s.scene.clone(),
            ..SimConfig::default()
        };

        let k = &self.kinematic;
        positive("kinematic.dt_s", k.dt_s)?;
        positive("kinematic.lag_s", k.lag_s)?;
        all_positive("kinematic.max_accel_rad_s2", &k.max_accel_rad_s2)?;
        let kinematic = KinematicConfig {
            side,
            dt_s: k.dt_s,
            lag_s: k.lag_s,
            max_accel_rad_s2: k.max_accel_rad_s2,
            initial_q_rad: k.initial_q_rad,
            ..KinematicConfig::default()
        };

        if self.network.robot.is_empty() {
            return Err(invalid("network.robot", "\"\"", "must not be empty"));
        }
        let status_interval_s =
            non_negative("network.status_interval_s", self.network.status_interval_s)?;

        let ros1 = self
            .ros1
            .validate(side, speed_ratio)
            .map_err(|e| ConfigError::Invalid {
                field: e.field,
                value: e.value,
                reason: e.reason,
            })?;

        let record = self.record.validate()?;
        let identity = self
            .auth
            .identity_key_file
            .as_deref()
            .map(teleop_protocol::auth::files::load_identity)
            .transpose()
            .map_err(|error| ConfigError::Key {
                field: "auth.identity_key_file",
                error,
            })?;
        let authorized_operators = self
            .auth
            .authorized_operators
            .iter()
            .enumerate()
            .map(|(i, line)| {
                teleop_protocol::auth::files::parse_public_key(
                    line,
                    &format!("entry {} of the list", i + 1),
                )
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|error| ConfigError::Key {
                field: "auth.authorized_operators",
                error,
            })?;
        Ok(SlaveConfig {
            record,
            rate_hz,
            realtime: self.control.realtime,
            control,
            sim,
            sim_own_thread: self.sim.own_thread,
            kinematic,
            ros1,
            robot: self.network.robot.clone(),
            sibling_arm: clearance.map(|c| c.1),
            status_interval_s,
            deadband: self.deadband,
            identity,
            authorized_operators,
        })
    }
}

pub use teleop_protocol::program::{refuse_risky, RiskySetting};

/// Longest watchdog that is safe, s: a longer one lets the arm act on a command that old.
pub const SAFE_MAX_CMD_TIMEOUT_S: f64 = 1.0;
/// Largest tracking-error limit that is safe, m.
pub const SAFE_MAX_POSITION_ERROR_M: f64 = 0.5;

/// The settings of `cfg` that are valid but not safe.
pub fn risky_settings(cfg: &SlaveConfig) -> Vec<RiskySetting> {
    let c = &cfg.control;
    let mut risky = Vec::new();
    let timeout_s = c.cmd_timeout_ns as f64 * 1e-9;
    if timeout_s > SAFE_MAX_CMD_TIMEOUT_S {
        risky.push(RiskySetting {
            field: "control.cmd_timeout_ms",
            value: timeout_s * 1e3,
            why: "at most 1000 ms: the arm would go on following a command a second old \
                  after the link is gone"
                .into(),
        });
    }
    if c.tracking.max_position_error_m > SAFE_MAX_POSITION_ERROR_M {
        risky.push(RiskySetting {
            field: "control.max_position_error_m",
            value: c.tracking.max_position_error_m,
            why: "at most 0.5 m: an arm that far from its targets is blocked or failing, and \
                  the fault must stop it"
                .into(),
        });
    }
    let k_dt = c.clik.gain_position_per_s / cfg.rate_hz;
    if k_dt > 1.0 {
        risky.push(RiskySetting {
            field: "clik.gain_position_per_s",
            value: c.clik.gain_position_per_s,
            why: "at most the control rate (K·dt ≤ 1): beyond it each CLIK step overshoots \
                  the error it corrects, and at K·dt ≥ 2 it diverges"
                .into(),
        });
    }
    risky
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_the_default_and_validates() {
        let raw = RawConfig::from_toml("").unwrap();
        assert_eq!(raw, RawConfig::default());
        let cfg = raw.validate(Side::Left).unwrap();
        assert_eq!(cfg.rate_hz, 500.0);
        assert_eq!(cfg.control.cmd_timeout_ns, 100_000_000);
        assert_eq!(cfg.control.max_command_queue_ns, Some(100_000_000));
    }

    #[test]
    fn default_toml_round_trips() {
        let text = RawConfig::default_toml();
        assert_eq!(RawConfig::from_toml(&text).unwrap(), RawConfig::default());
    }

    #[test]
    fn unknown_field_is_named() {
        let err = RawConfig::from_toml("[control]\nrate_hx = 100\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("rate_hx"), "{err}");
    }

    #[test]
    fn out_of_range_values_name_their_field() {
        for (text, field) in [
            ("[control]\nspeed_ratio = 1.5\n", "control.speed_ratio"),
            ("[control]\nrate_hz = 0\n", "control.rate_hz"),
            ("[control]\ncmd_timeout_ms = 1\n", "control.cmd_timeout_ms"),
            (
                "[control]\nmax_command_queue_ms = 1\n",
                "control.max_command_queue_ms",
            ),
            (
                "[control]\nmax_command_queue_ms = -5\n",
                "control.max_command_queue_ms",
            ),
            ("[sim]\ndt_s = 0.005\n", "sim.dt_s"),
            ("[network]\nrobot = \"\"\n", "network.robot"),
            ("[clik]\nspeed_ratio = 0\n", "clik"),
            (
                "[clearance]\nsibling_arm = \"middle\"\n",
                "clearance.sibling_arm",
            ),
            (
                "[clearance]\nsibling_arm = \"left\"\n",
                "clearance.sibling_arm",
            ),
            (
                "[clearance]\nsibling_arm = \"right\"\nclearance_m = 0\n",
                "clearance.clearance_m",
            ),
            (
                "[clearance]\nsibling_arm = \"right\"\nsibling_max_age_ms = 1\n",
                "clearance.sibling_max_age_ms",
            ),
        ] {
            let err = RawConfig::from_toml(text)
                .unwrap()
                .validate(Side::Left)
                .unwrap_err();
            assert!(
                matches!(&err, ConfigError::Invalid { field: f, .. } if *f == field),
                "{text}: {err}"
            );
        }
    }

    #[test]
    fn clearance_is_off_without_a_sibling_and_on_with_one() {
        let off = RawConfig::default().validate(Side::Left).unwrap();
        assert!(off.control.clearance.is_none());
        assert!(off.sibling_arm.is_none());
        let on = RawConfig::from_toml("[clearance]\nsibling_arm = \"right\"\nclearance_m = 0.08\n")
            .unwrap()
            .validate(Side::Left)
            .unwrap();
        assert_eq!(on.sibling_arm.as_deref(), Some("right"));
        let c = on.control.clearance.unwrap();
        assert_eq!(c.guard.clearance_m, 0.08);
        assert_eq!(c.sibling_max_age_ns, 100_000_000);
    }

    #[test]
    fn task_and_side_reach_the_typed_config() {
        let cfg = RawConfig::from_toml("[control]\ntask = \"pose\"\n[clik]\ntask = \"pose\"\n")
            .unwrap()
            .validate(Side::Right)
            .unwrap();
        assert_eq!(cfg.control.clik.task, ClikTask::Pose);
        assert_eq!(cfg.control.side, Side::Right);
        assert_eq!(cfg.sim.side, Side::Right);
    }

    #[test]
    fn the_physics_runs_on_its_own_thread_unless_the_file_says_not() {
        let default = RawConfig::from_toml("").unwrap().validate(Side::Left);
        assert!(default.unwrap().sim_own_thread);
        let inline = RawConfig::from_toml("[sim]\nown_thread = false\n")
            .unwrap()
            .validate(Side::Left)
            .unwrap();
        assert!(!inline.sim_own_thread);
    }
}
