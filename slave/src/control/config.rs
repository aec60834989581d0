//! The controller's settings, validated (the file form and its checks are in
//! `crate::config`), and their defaults.

use teleop_kinematics::baxter::{BaxterLengths, Side};
use teleop_kinematics::clik::ClikConfig;
use teleop_kinematics::joint_map::JointMapping;

use super::feedforward::FeedforwardConfig;
use super::keep_clear::KeepClearConfig;
use super::passivity::PassivityConfig;
use super::safety::{CommandBounds, TrackingLimits};
use crate::arm::JOINTS;

/// Settings of the controller (validated; see `crate::config` for the file form).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlConfig {
    /// Which arm.
    pub side: Side,
    /// DH lengths of the model the controller inverts.
    pub lengths: BaxterLengths,
    /// CLIK law, task (position only or full pose), gains.
    pub clik: ClikConfig,
    /// Direct angle mapping for joint-space mode.
    pub joint_mapping: JointMapping,
    /// Watchdog: no valid command for this long → Holding.
    pub cmd_timeout_ns: u64,
    /// After a hold the link caused (the watchdog, the master's liveliness), engage again
    /// by itself when the same press's commands come back (same session, same engage epoch,
    /// operator present, clutch released), from where the arm is held: offsets re-captured,
    /// as after a clutch. Off: every hold needs a new press.
    pub resume_after_link_loss: bool,
    /// A command whose one-way delay lies more than this above the link's recent minimum
    /// waited in a queue on the way and is stale (see [`super::queueing`]); `None` turns the check
    /// off.
    pub max_command_queue_ns: Option<u64>,
    /// Fraction of the velocity limits the targets may use, (0, 1].
    pub speed_ratio: f64,
    /// Distance kept from every joint limit, radians.
    pub joint_limit_margin_rad: f64,
    /// Largest target change of one joint in one tick, radians.
    pub max_step_rad: f64,
    /// Deceleration of the controlled stop, per joint, rad/s².
    pub stop_decel_rad_s2: [f64; JOINTS],
    /// Joint-space engage threshold, radians.
    pub engage_max_joint_error_rad: f64,
    /// Tracking-error fault limits: how far, and how long, the arm may be from the joint
    /// targets it was sent.
    pub tracking: TrackingLimits,
    /// Command validation bounds.
    pub bounds: CommandBounds,
    /// Longest `dt` one step integrates (a late tick does not make a big step), seconds.
    pub max_dt_s: f64,
    /// Task-space velocity feedforward: how far ahead of the commanded position, in seconds
    /// of the commanded velocity, CLIK aims (see [`super::feedforward`]). `None` turns it off.
    pub feedforward: Option<FeedforwardConfig>,
    /// The slave's port of the two-port passivity controller (see [`super::passivity`]).
    pub passivity: PassivityConfig,
    /// Keep clear of the robot's other arm and body (see [`super::keep_clear`]); `None`
    /// turns the stage off.
    pub clearance: Option<KeepClearConfig>,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            side: Side::Left,
            lengths: BaxterLengths::Urdf,
            clik: ClikConfig::default(),
            joint_mapping: JointMapping::default(),
            cmd_timeout_ns: 100_000_000,
            resume_after_link_loss: true,
            max_command_queue_ns: Some(100_000_000),
            speed_ratio: 0.5,
            joint_limit_margin_rad: 0.05,
            max_step_rad: 0.02,
            stop_decel_rad_s2: [4.0, 4.0, 4.0, 4.0, 8.0, 8.0, 8.0],
            engage_max_joint_error_rad: 0.3,
            tracking: TrackingLimits {
                max_position_error_m: 0.1,
                max_orientation_error_rad: 0.5,
                sustain_ns: 200_000_000,
            },
            bounds: CommandBounds::default(),
            max_dt_s: 0.02,
            feedforward: Some(FeedforwardConfig::default()),
            passivity: PassivityConfig::default(),
            clearance: None,
        }
    }
}
