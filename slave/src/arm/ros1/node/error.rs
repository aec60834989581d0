//! What can go wrong when the backend joins the ROS graph. A leaf shared by the node and its
//! tasks. (A repeated error of the running link is logged through
//! `teleop_protocol::throttle`: the first at once, then one line a second with the count, so
//! a broken link cannot flood the log at the control rate.)

/// Errors of connecting to the robot.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Ros1Error {
    /// The rosmaster cannot be reached.
    #[error(
        "cannot reach the rosmaster at {uri}: {reason} (is roscore running there? \
         set ROS_MASTER_URI or [ros1].master_uri; on a robot network also ROS_IP or ROS_HOSTNAME)"
    )]
    Master {
        /// The URI tried.
        uri: String,
        /// What failed.
        reason: String,
    },
    /// A publisher or subscriber could not be registered.
    #[error("cannot {action} {topic}: {reason}")]
    Topic {
        /// `advertise` or `subscribe to`.
        action: &'static str,
        /// The topic.
        topic: String,
        /// What failed.
        reason: String,
    },
    /// Nothing arrived on a topic the robot always publishes.
    #[error("nothing usable on {topic} within {waited_s} s: {hint}")]
    NoData {
        /// The topic.
        topic: String,
        /// How long it waited.
        waited_s: f64,
        /// What to check.
        hint: String,
    },
    /// The robot reports a stop, an e-stop or an error.
    #[error("{problem}")]
    RobotFault {
        /// What the robot says, and what to do.
        problem: String,
    },
    /// The motors are off and enabling was not allowed.
    #[error(
        "the robot's motors are disabled: enable them (`rosrun baxter_tools enable_robot.py -e`) \
         or run with --enable-robot"
    )]
    Disabled,
    /// Enabling was requested but the robot did not enable.
    #[error("the robot did not enable within {waited_s} s after /robot/set_super_enable")]
    EnableTimeout {
        /// How long it waited.
        waited_s: f64,
    },
    /// The command thread could not be started.
    #[error("cannot start the ROS command thread: {reason}")]
    Thread {
        /// The OS error.
        reason: String,
    },
}

/// A registration or publication on `topic` that failed.
pub(super) fn topic_err(action: &'static str, topic: &str, e: impl std::fmt::Display) -> Ros1Error {
    Ros1Error::Topic {
        action,
        topic: topic.to_owned(),
        reason: e.to_string(),
    }
}
