//! Settings of the ROS 1 backend: the `[ros1]` section of the slave's configuration file
//! (raw, serde, every field defaulted) and its validated form.
//!
//! Two settings are deliberately *not* in the file: enabling the robot's motors and the raw
//! position mode. Both change what the robot does beyond following targets, so they are
//! command-line flags that an operator types for one run (`--enable-robot`,
//! `--raw-position-mode`), never a value left behind in a file.

use serde::{Deserialize, Serialize};
use teleop_kinematics::baxter::Side;

/// The default rosmaster when neither the file nor `ROS_MASTER_URI` names one.
pub const DEFAULT_MASTER_URI: &str = "http://localhost:11311";

/// `[ros1]`: how the slave talks to a Baxter through its ROS 1 SDK.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawRos1 {
    /// The rosmaster, e.g. `http://011502P0001.local:11311`. Empty: `ROS_MASTER_URI`, else
    /// `http://localhost:11311`.
    pub master_uri: String,
    /// This node's name in the ROS graph.
    pub node_name: String,
    /// The robot holds its joints when no joint command arrives for this long, seconds
    /// (published latched on `/robot/limb/<side>/joint_command_timeout`; the robot's default
    /// is 0.2 s).
    pub joint_command_timeout_s: f64,
    /// The robot's own joint speed limit in position mode, a fraction of the joint velocity
    /// limits, (0, 1] (latched on `/robot/limb/<side>/set_speed_ratio`). Absent: the same as
    /// `control.speed_ratio`, so the robot's filter matches what the controller may send.
    pub speed_ratio: Option<f64>,
    /// Ask the robot to publish `/robot/joint_states` at this rate, Hz (0 = leave the
    /// robot's rate alone; it is shared by every program on the robot).
    pub joint_state_rate_hz: u16,
    /// Joint states older than this stop the commands (the robot then holds), milliseconds.
    pub state_timeout_ms: f64,
    /// How long to wait for the robot's first state (and for it to enable), seconds.
    pub startup_timeout_s: f64,
    /// How often the rosmaster is checked, milliseconds.
    pub master_check_interval_ms: f64,
    /// Disable the motors when the slave exits (after holding). Off by default: the arm stays
    /// enabled and holds its last position, as it does after any SDK program ends.
    pub disable_on_exit: bool,
}

impl Default for RawRos1 {
    fn default() -> Self {
        Self {
            master_uri: String::new(),
            node_name: "teleop_slave".into(),
            joint_command_timeout_s: 0.2,
            speed_ratio: None,
            joint_state_rate_hz: 0,
            state_timeout_ms: 100.0,
            startup_timeout_s: 10.0,
            master_check_interval_ms: 250.0,
            disable_on_exit: false,
        }
    }
}

/// How joint targets are sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CommandMode {
    /// `POSITION_MODE`: through the robot's safety filters (collision avoidance, speed ratio).
    #[default]
    Position,
    /// `RAW_POSITION_MODE`: straight to the motor controllers, bypassing the filters.
    RawPosition,
}

impl CommandMode {
    /// The `JointCommand.mode` value.
    pub fn ros_mode(self) -> i32 {
        match self {
            CommandMode::Position => 1,
            CommandMode::RawPosition => 4,
        }
    }
}

/// The validated `[ros1]` settings for one arm.
#[derive(Debug, Clone, PartialEq)]
pub struct Ros1Config {
    /// Which arm.
    pub side: Side,
    /// The rosmaster's URI (empty: resolve from `ROS_MASTER_URI` at connect time).
    pub master_uri: String,
    /// Node name.
    pub node_name: String,
    /// Robot-side command timeout, seconds.
    pub joint_command_timeout_s: f64,
    /// Robot-side speed ratio, (0, 1].
    pub speed_ratio: f64,
    /// Requested joint state rate, Hz (0 = unchanged).
    pub joint_state_rate_hz: u16,
    /// Stale joint state limit, nanoseconds.
    pub state_timeout_ns: u64,
    /// Startup wait, seconds.
    pub startup_timeout_s: f64,
    /// Rosmaster check period, seconds.
    pub master_check_interval_s: f64,
    /// Disable the motors on exit.
    pub disable_on_exit: bool,
    /// Enable the motors through `/robot/set_super_enable` when they are off (and allow a
    /// reset through `/robot/set_super_reset`). Only from the command line.
    pub enable_robot: bool,
    /// How targets are sent. Only from the command line.
    pub mode: CommandMode,
}

/// A value of the `[ros1]` section out of range. The backend checks its own section, so the
/// arm does not import the configuration file that holds it; the file's validation turns it
/// into its own `ConfigError::Invalid`, field and all.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("config field `{field}` is invalid ({value}): {reason}")]
pub struct Ros1ConfigError {
    /// The dotted field name.
    pub field: &'static str,
    /// The offending value, printed.
    pub value: String,
    /// What is expected.
    pub reason: &'static str,
}

fn invalid(
    field: &'static str,
    value: impl std::fmt::Display,
    reason: &'static str,
) -> Ros1ConfigError {
    Ros1ConfigError {
        field,
        value: value.to_string(),
        reason,
    }
}

impl RawRos1 {
    /// Validates for `side`; `control_speed_ratio` is the default of `speed_ratio`.
    pub fn validate(
        &self,
        side: Side,
        control_speed_ratio: f64,
    ) -> Result<Ros1Config, Ros1ConfigError> {
        let uri = self.master_uri.trim();
        let uri_ok = uri.is_empty() || (uri.starts_with("http://") && uri.len() > "http://".len());
        if !uri_ok {
            return Err(invalid(
                "ros1.master_uri",
                uri,
                "must be an http URI such as http://localhost:11311 (or empty for ROS_MASTER_URI)",
            ));
        }
        let name_ok = !self.node_name.is_empty()
            && self
                .node_name
                .chars()
                .next()
                .is_some_and(|c| c.is_ascii_alphabetic())
            && self
                .node_name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !name_ok {
            return Err(invalid(
                "ros1.node_name",
                &self.node_name,
                "must be a ROS base name: a letter, then letters, digits or underscores",
            ));
        }
        let t = self.joint_command_timeout_s;
        if !(t.is_finite() && t > 0.0 && t <= 5.0) {
            return Err(invalid(
                "ros1.joint_command_timeout_s",
                t,
                "must lie in (0, 5] seconds",
            ));
        }
        let speed_ratio = self.speed_ratio.unwrap_or(control_speed_ratio);
        if !(speed_ratio.is_finite() && speed_ratio > 0.0 && speed_ratio <= 1.0) {
            return Err(invalid(
                "ros1.speed_ratio",
                speed_ratio,
                "must lie in (0, 1]",
            ));
        }
        if self.joint_state_rate_hz > 1000 {
            return Err(invalid(
                "ros1.joint_state_rate_hz",
                self.joint_state_rate_hz,
                "must be at most 1000 Hz (0 leaves the robot's rate)",
            ));
        }
        let s = self.state_timeout_ms;
        if !(5.0..=1000.0).contains(&s) {
            return Err(invalid(
                "ros1.state_timeout_ms",
                s,
                "must lie in [5, 1000] milliseconds",
            ));
        }
        let w = self.startup_timeout_s;
        if !(w.is_finite() && w > 0.0 && w <= 300.0) {
            return Err(invalid(
                "ros1.startup_timeout_s",
                w,
                "must lie in (0, 300] seconds",
            ));
        }
        let m = self.master_check_interval_ms;
        if !(10.0..=10_000.0).contains(&m) {
            return Err(invalid(
                "ros1.master_check_interval_ms",
                m,
                "must lie in [10, 10000] milliseconds",
            ));
        }
        Ok(Ros1Config {
            side,
            master_uri: uri.to_owned(),
            node_name: self.node_name.clone(),
            joint_command_timeout_s: t,
            speed_ratio,
            joint_state_rate_hz: self.joint_state_rate_hz,
            state_timeout_ns: (s * 1e6).round() as u64,
            startup_timeout_s: w,
            master_check_interval_s: m * 1e-3,
            disable_on_exit: self.disable_on_exit,
            enable_robot: false,
            mode: CommandMode::Position,
        })
    }
}

impl Ros1Config {
    /// The rosmaster to use: the configured one, else `ROS_MASTER_URI`, else the default.
    pub fn resolved_master_uri(&self) -> String {
        if !self.master_uri.is_empty() {
            return self.master_uri.clone();
        }
        match std::env::var("ROS_MASTER_URI") {
            Ok(v) if !v.trim().is_empty() => v.trim().to_owned(),
            _ => DEFAULT_MASTER_URI.to_owned(),
        }
    }

    /// The limb's name in topic paths.
    pub fn limb(&self) -> &'static str {
        self.side.as_str()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_follow_the_controller_speed_ratio() {
        let c = RawRos1::default().validate(Side::Right, 0.4).unwrap();
        assert_eq!(c.speed_ratio, 0.4);
        assert_eq!(c.state_timeout_ns, 100_000_000);
        assert_eq!(c.joint_command_timeout_s, 0.2);
        assert_eq!(c.limb(), "right");
        assert!(!c.enable_robot, "never enabled from a file");
        assert_eq!(c.mode, CommandMode::Position);
        assert_eq!(c.mode.ros_mode(), 1);
        assert_eq!(CommandMode::RawPosition.ros_mode(), 4);
    }

    #[test]
    fn bad_values_name_their_field() {
        let cases: [(&str, RawRos1); 6] = [
            (
                "ros1.master_uri",
                RawRos1 {
                    master_uri: "localhost:11311".into(),
                    ..RawRos1::default()
                },
            ),
            (
                "ros1.node_name",
                RawRos1 {
                    node_name: "teleop slave".into(),
                    ..RawRos1::default()
                },
            ),
            (
                "ros1.joint_command_timeout_s",
                RawRos1 {
                    joint_command_timeout_s: 0.0,
                    ..RawRos1::default()
                },
            ),
            (
                "ros1.speed_ratio",
                RawRos1 {
                    speed_ratio: Some(1.5),
                    ..RawRos1::default()
                },
            ),
            (
                "ros1.state_timeout_ms",
                RawRos1 {
                    state_timeout_ms: f64::NAN,
                    ..RawRos1::default()
                },
            ),
            (
                "ros1.joint_state_rate_hz",
                RawRos1 {
                    joint_state_rate_hz: 5000,
                    ..RawRos1::default()
                },
            ),
        ];
        for (field, raw) in cases {
            let err = raw.validate(Side::Left, 0.5).unwrap_err();
            assert!(err.field == field, "{field}: {err}");
        }
    }

    #[test]
    fn explicit_uri_wins_over_the_environment() {
        let c = RawRos1 {
            master_uri: "http://robot:11311".into(),
            ..RawRos1::default()
        }
        .validate(Side::Left, 0.5)
        .unwrap();
        assert_eq!(c.resolved_master_uri(), "http://robot:11311");
    }
}
