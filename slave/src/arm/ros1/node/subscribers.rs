//! The subscriber tasks: joint states (this arm's joints picked by name), the end-point pose
//! and the robot's state, each stored into its lock-free slot of the bridge for the control
//! thread; bad messages are counted and logged, never passed on.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use roslibrust::ros1::Subscriber;
use teleop_protocol::throttle::LogThrottle;
use teleop_protocol::throttled;
use teleop_protocol::time::monotonic_ns;

use super::topics::{JOINT_STATES, ROBOT_STATE};
use crate::arm::ros1::bridge::{Bridge, JointSample};
use crate::arm::ros1::joints::JointPicker;
use crate::arm::ros1::msgs::baxter_core_msgs::{AssemblyState, EndpointState};
use crate::arm::ros1::msgs::sensor_msgs::JointState;
use crate::arm::ros1::robot::RobotState;

/// Stores each joint state of this arm (picked by name) into the bridge.
pub(super) async fn joint_states_task(
    mut sub: Subscriber<JointState>,
    bridge: Arc<Bridge>,
    mut picker: JointPicker,
) {
    let (reject_log, decode_log) = (LogThrottle::per_second(), LogThrottle::per_second());
    while let Some(received) = sub.next().await {
        match received {
            Ok(m) => match picker.pick(&m.name, &m.position, &m.velocity) {
                Ok(p) => bridge.joints.store(JointSample {
                    recv_ns: monotonic_ns(),
                    q_rad: p.q_rad,
                    qd_rad_s: p.qd_rad_s,
                }),
                Err(e) => {
                    bridge.joint_state_rejects.fetch_add(1, Ordering::Relaxed);
                    throttled!(reject_log, warn, "ignoring a joint state message: {e}");
                }
            },
            Err(e) => decode_error(&bridge, &decode_log, JOINT_STATES, &e),
        }
    }
}

/// Counts a subscriber error and logs it through the topic's `log`. Messages skipped
/// because this task fell behind (roslibrust's `Lagged`, whose error type is not exported)
/// are no error: the newest message is the one that matters.
fn decode_error(
    bridge: &Bridge,
    log: &LogThrottle,
    topic: &str,
    e: &(impl std::fmt::Debug + std::fmt::Display),
) {
    if format!("{e:?}").starts_with("Lagged") {
        return;
    }
    bridge.decode_errors.fetch_add(1, Ordering::Relaxed);
    throttled!(log, warn, "undecodable message on {topic}: {e}");
}

/// The end-point pose as an isometry, when its values are usable.
pub(crate) fn endpoint_pose(m: &EndpointState) -> Option<Isometry3<f64>> {
    let p = &m.pose.position;
    let o = &m.pose.orientation;
    let q = Quaternion::new(o.w, o.x, o.y, o.z);
    let finite = [p.x, p.y, p.z, o.w, o.x, o.y, o.z]
        .iter()
        .all(|v| v.is_finite());
    if !finite || (q.norm() - 1.0).abs() > 0.1 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(p.x, p.y, p.z),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// Stores each usable end-point pose into the bridge.
pub(super) async fn endpoint_task(mut sub: Subscriber<EndpointState>, bridge: Arc<Bridge>) {
    let log = LogThrottle::per_second();
    while let Some(received) = sub.next().await {
        match received {
            Ok(m) => {
                if let Some(pose) = endpoint_pose(&m) {
                    bridge.endpoint.store(pose);
                }
            }
            Err(e) => decode_error(&bridge, &log, "endpoint_state", &e),
        }
    }
}

/// Stores each robot state into the bridge.
pub(super) async fn robot_state_task(mut sub: Subscriber<AssemblyState>, bridge: Arc<Bridge>) {
    let log = LogThrottle::per_second();
    while let Some(received) = sub.next().await {
        match received {
            Ok(m) => bridge.robot.store(RobotState::from(&m)),
            Err(e) => decode_error(&bridge, &log, ROBOT_STATE, &e),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::ros1::msgs::geometry_msgs::{Point, Pose, Quaternion as RosQuaternion};

    #[test]
    fn endpoint_pose_checks_its_values() {
        let mut m = EndpointState {
            pose: Pose {
                position: Point {
                    x: 0.5,
                    y: 0.2,
                    z: 0.1,
                },
                orientation: RosQuaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                },
            },
            ..EndpointState::default()
        };
        let p = endpoint_pose(&m).unwrap();
        assert_eq!(p.translation.vector.x, 0.5);
        m.pose.orientation.w = 0.0;
        assert!(
            endpoint_pose(&m).is_none(),
            "a zero quaternion is no rotation"
        );
        m.pose.orientation.w = 1.0;
        m.pose.position.z = f64::NAN;
        assert!(endpoint_pose(&m).is_none());
    }
}
