//! The robot's topics (the Baxter SDK's names) and their registration with the rosmaster:
//! what the node advertises and subscribes to, each failure named by its topic.

use roslibrust::ros1::{NodeHandle, Publisher, Subscriber};

use super::error::{topic_err, Ros1Error};

/// Advertises `topic` (latched or not) on the node.
pub(super) async fn advertise<T: roslibrust::RosMessageType>(
    nh: &NodeHandle,
    topic: &str,
    queue: usize,
    latched: bool,
) -> Result<Publisher<T>, Ros1Error> {
    nh.advertise::<T>(topic, queue, latched)
        .await
        .map_err(|e| topic_err("advertise", topic, e))
}

/// Subscribes to `topic` on the node.
pub(super) async fn subscribe<T: roslibrust::RosMessageType>(
    nh: &NodeHandle,
    topic: &str,
    queue: usize,
) -> Result<Subscriber<T>, Ros1Error> {
    nh.subscribe::<T>(topic, queue)
        .await
        .map_err(|e| topic_err("subscribe to", topic, e))
}

/// Topic names of one limb.
#[derive(Debug, Clone)]
pub(super) struct Topics {
    pub(super) command: String,
    pub(super) timeout: String,
    pub(super) speed_ratio: String,
    pub(super) endpoint: String,
}

impl Topics {
    pub(super) fn new(limb: &str) -> Self {
        let base = format!("/robot/limb/{limb}");
        Self {
            command: format!("{base}/joint_command"),
            timeout: format!("{base}/joint_command_timeout"),
            speed_ratio: format!("{base}/set_speed_ratio"),
            endpoint: format!("{base}/endpoint_state"),
        }
    }
}

pub(super) const JOINT_STATES: &str = "/robot/joint_states";
pub(super) const ROBOT_STATE: &str = "/robot/state";
pub(super) const ENABLE: &str = "/robot/set_super_enable";
pub(super) const RESET: &str = "/robot/set_super_reset";
pub(super) const STATE_RATE: &str = "/robot/joint_state_publish_rate";

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::ros1::config::CommandMode;
    use crate::arm::ros1::msgs::baxter_core_msgs::{AssemblyState, EndpointState, JointCommand};
    use crate::arm::ros1::msgs::sensor_msgs::JointState;
    use crate::arm::ros1::msgs::std_msgs::{Bool, Empty, Float64, UInt16};
    use roslibrust::RosMessageType;

    #[test]
    fn md5sums_are_the_robots() {
        assert_eq!(
            JointCommand::DESCRIPTION.md5sum,
            "19bfec8434dd568ab3c633d187c36f2e"
        );
        assert_eq!(
            AssemblyState::DESCRIPTION.md5sum,
            "356d9dd237ce73b2667da9235f541933"
        );
        assert_eq!(
            JointState::DESCRIPTION.md5sum,
            "3066dcd76a6cfaef579bd0f34173e9fd"
        );
        assert_eq!(
            EndpointState::DESCRIPTION.md5sum,
            "44bea01d596ff699fa1447bec34167ac"
        );
        assert_eq!(
            Float64::DESCRIPTION.md5sum,
            "fdb28210bfa9d7c91146260178d9a584"
        );
        assert_eq!(Bool::DESCRIPTION.md5sum, "8b94c1b53db61fb6aed406028ad6332a");
        assert_eq!(
            Empty::DESCRIPTION.md5sum,
            "d41d8cd98f00b204e9800998ecf8427e"
        );
        assert_eq!(
            UInt16::DESCRIPTION.md5sum,
            "1df79edf208b629fe6b81923a544552d"
        );
        assert_eq!(
            JointCommand::DESCRIPTION.ros_type_name,
            "baxter_core_msgs/JointCommand"
        );
        assert_eq!(
            JointCommand::POSITION_MODE,
            CommandMode::Position.ros_mode()
        );
        assert_eq!(
            JointCommand::RAW_POSITION_MODE,
            CommandMode::RawPosition.ros_mode()
        );
    }

    #[test]
    fn topics_of_a_limb() {
        let t = Topics::new("left");
        assert_eq!(t.command, "/robot/limb/left/joint_command");
        assert_eq!(t.timeout, "/robot/limb/left/joint_command_timeout");
        assert_eq!(t.speed_ratio, "/robot/limb/left/set_speed_ratio");
        assert_eq!(t.endpoint, "/robot/limb/left/endpoint_state");
    }
}
