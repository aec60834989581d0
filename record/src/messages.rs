//! The recorded forms of the protocol's messages and of the master's force output, with their
//! JSON Schemas. Flat, named, unit-suffixed fields, so that Foxglove plots them as they are.

use crate::schema::{object, FieldType, Recordable};
use serde::{Deserialize, Serialize};
use teleop_protocol::{Command, ControlMode, SlaveMode, State};

/// Topic of commands (master → slave).
pub const TOPIC_COMMAND: &str = "/teleop/command";
/// Topic of states (slave → master).
pub const TOPIC_STATE: &str = "/teleop/state";
/// Topic of rendered forces (master).
pub const TOPIC_FORCE: &str = "/teleop/force";

/// A command as recorded.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CommandRecord {
    /// Sequence number.
    pub seq: u64,
    /// Master send time, ns (master clock).
    pub sent_ns: u64,
    /// `true` in task space (CLIK), `false` in joint space.
    pub task_space: bool,
    /// Desired position, slave base frame, m.
    pub position_m: [f64; 3],
    /// Desired orientation, `[w, x, y, z]`.
    pub orientation_wxyz: [f64; 4],
    /// Omni DH angles, rad.
    pub omni_angles_rad: [f64; 6],
    /// Operator-present button.
    pub operator_present: bool,
    /// Clutch button.
    pub clutch: bool,
    /// Engage epoch.
    pub engage_epoch: u32,
}

impl From<&Command> for CommandRecord {
    fn from(c: &Command) -> Self {
        Self {
            seq: c.seq,
            sent_ns: c.sent_ns,
            task_space: c.mode == ControlMode::TaskSpace,
            position_m: c.pose.position_m,
            orientation_wxyz: c.pose.orientation_wxyz,
            omni_angles_rad: c.omni_angles_rad,
            operator_present: c.buttons.operator_present,
            clutch: c.buttons.clutch,
            engage_epoch: c.engage_epoch,
        }
    }
}

impl Recordable for CommandRecord {
    const SCHEMA_NAME: &'static str = "teleop.Command";
    fn json_schema() -> serde_json::Value {
        use FieldType::*;
        object(
            "Command",
            &[
                ("seq", Integer, "sequence number"),
                ("sent_ns", Integer, "master send time, ns, master clock"),
                ("task_space", Boolean, "task space (CLIK) or joint space"),
                (
                    "position_m",
                    Numbers(3),
                    "desired position, slave base frame, m",
                ),
                (
                    "orientation_wxyz",
                    Numbers(4),
                    "desired orientation quaternion",
                ),
                ("omni_angles_rad", Numbers(6), "Omni DH joint angles, rad"),
                ("operator_present", Boolean, "button 1 held"),
                ("clutch", Boolean, "button 2 held"),
                ("engage_epoch", Integer, "changes at every engagement"),
            ],
        )
    }
}

/// A state as recorded (read it back as [`StateRecordOwned`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StateRecord {
    /// Slave sequence number.
    pub seq: u64,
    /// Sequence of the command it answers.
    pub echo_seq: u64,
    /// That command's master send time, ns (master clock).
    pub echo_sent_ns: u64,
    /// Slave receive time of that command, ns (slave clock).
    pub slave_recv_ns: u64,
    /// Slave send time, ns (slave clock).
    pub slave_sent_ns: u64,
    /// Joint positions, rad.
    pub q_rad: [f64; 7],
    /// Joint velocities, rad/s.
    pub qd_rad_s: [f64; 7],
    /// End-effector position, slave base frame, m.
    pub ee_position_m: [f64; 3],
    /// End-effector orientation `[w, x, y, z]`.
    pub ee_orientation_wxyz: [f64; 4],
    /// Actual minus target position, slave base frame, m.
    pub position_error_m: [f64; 3],
    /// Norm of the tracking error, m.
    pub tracking_error_m: f64,
    /// `disabled`, `holding`, `engaged` or `fault`.
    pub mode: &'static str,
}

fn mode_name(m: SlaveMode) -> &'static str {
    match m {
        SlaveMode::Disabled => "disabled",
        SlaveMode::Holding => "holding",
        SlaveMode::Engaged => "engaged",
        SlaveMode::Fault => "fault",
    }
}

impl From<&State> for StateRecord {
    fn from(s: &State) -> Self {
        Self {
            seq: s.seq,
            echo_seq: s.echo_seq,
            echo_sent_ns: s.echo_sent_ns,
            slave_recv_ns: s.slave_recv_ns,
            slave_sent_ns: s.slave_sent_ns,
            q_rad: s.q_rad.map(f64::from),
            qd_rad_s: s.qd_rad_s.map(f64::from),
            ee_position_m: s.ee_pose.position_m,
            ee_orientation_wxyz: s.ee_pose.orientation_wxyz,
            position_error_m: s.position_error_m.map(f64::from),
            tracking_error_m: f64::from(s.tracking_error_m),
            mode: mode_name(s.mode),
        }
    }
}

impl StateRecord {
    /// Where the slave was asked to be: actual minus error, m.
    pub fn target_m(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.ee_position_m[i] - self.position_error_m[i])
    }
}

/// Owned form of [`StateRecord`] for reading back (the mode as a string).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct StateRecordOwned {
    /// See [`StateRecord::seq`].
    pub seq: u64,
    /// See [`StateRecord::echo_seq`].
    pub echo_seq: u64,
    /// See [`StateRecord::echo_sent_ns`].
    pub echo_sent_ns: u64,
    /// See [`StateRecord::ee_position_m`].
    pub ee_position_m: [f64; 3],
    /// See [`StateRecord::position_error_m`].
    pub position_error_m: [f64; 3],
    /// See [`StateRecord::tracking_error_m`].
    pub tracking_error_m: f64,
    /// See [`StateRecord::mode`].
    pub mode: String,
}

impl StateRecordOwned {
    /// Where the slave was asked to be: actual minus error, m.
    pub fn target_m(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.ee_position_m[i] - self.position_error_m[i])
    }
}

impl Recordable for StateRecord {
    const SCHEMA_NAME: &'static str = "teleop.State";
    fn json_schema() -> serde_json::Value {
        use FieldType::*;
        object(
            "State",
            &[
                ("seq", Integer, "slave sequence number"),
                ("echo_seq", Integer, "sequence of the command answered"),
                (
                    "echo_sent_ns",
                    Integer,
                    "its master send time, ns, master clock",
                ),
                (
                    "slave_recv_ns",
                    Integer,
                    "its slave receive time, ns, slave clock",
                ),
                ("slave_sent_ns", Integer, "slave send time, ns, slave clock"),
                ("q_rad", Numbers(7), "joint positions s0..w2, rad"),
                ("qd_rad_s", Numbers(7), "joint velocities, rad/s"),
                (
                    "ee_position_m",
                    Numbers(3),
                    "end effector, slave base frame, m",
                ),
                (
                    "ee_orientation_wxyz",
                    Numbers(4),
                    "end-effector orientation",
                ),
                ("position_error_m", Numbers(3), "actual minus target, m"),
                ("tracking_error_m", Number, "norm of the error, m"),
                ("mode", String, "disabled, holding, engaged or fault"),
            ],
        )
    }
}

/// A force the master rendered.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ForceRecord {
    /// Force written to the device, device axes, N.
    pub force_n: [f64; 3],
    /// Its norm, N.
    pub norm_n: f64,
    /// Ramp/fade gain, 0..1.
    pub gain: f64,
    /// Damping in use, N·s/m.
    pub damping_n_s_per_m: f64,
    /// Round-trip estimate, s.
    pub rtt_s: f64,
    /// Age of the slave state rendered from, s.
    pub state_age_s: f64,
}

impl Recordable for ForceRecord {
    const SCHEMA_NAME: &'static str = "teleop.Force";
    fn json_schema() -> serde_json::Value {
        use FieldType::*;
        object(
            "Force",
            &[
                ("force_n", Numbers(3), "force on the stylus, device axes, N"),
                ("norm_n", Number, "its norm, N"),
                ("gain", Number, "ramp-in / fade-out gain"),
                ("damping_n_s_per_m", Number, "scheduled damping, N s/m"),
                ("rtt_s", Number, "round-trip estimate, s"),
                ("state_age_s", Number, "age of the slave state used, s"),
            ],
        )
    }
}
