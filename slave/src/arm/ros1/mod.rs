//! Baxter through its ROS 1 SDK: the [`Arm`] the controller drives on the real robot.
//!
//! [`Ros1Node::connect`] joins the ROS graph at `ROS_MASTER_URI` (roslibrust's native ROS 1
//! client, messages generated from the project's own `.msg` files, see [`msgs`]), sets the
//! limb's `joint_command_timeout` and speed ratio (latched), waits for the robot's first
//! `/robot/state` and joint state, and checks that the robot is enabled and free of faults —
//! enabling it through `/robot/set_super_enable` only when the operator passed the explicit
//! flag. It returns the [`Ros1Arm`] for the control thread and the [`Ros1Node`] that owns
//! the ROS side.
//!
//! The control loop never waits for ROS: [`Ros1Arm`] only reads and writes lock-free
//! mailboxes ([`bridge`]). Subscriber tasks on the tokio runtime fill the joint state
//! (`/robot/joint_states`, the arm's joints picked by name), the end-point pose and the robot
//! state; a command thread, woken by each new target, publishes one
//! `baxter_core_msgs/JointCommand` (POSITION_MODE unless raw mode was asked for, all seven
//! joint names) — so the commands go out at the control rate.
//!
//! Safety: a robot error, stop or e-stop is an [`ArmFault`] (the controller faults). Joint
//! states older than `state_timeout_ms` (100 ms) or a rosmaster that stopped answering make
//! the arm report "not following": no command is sent, the robot holds its joints after its
//! own `joint_command_timeout`, and the ROS side logs a clear error until the link is back.
//! On exit the commands stop (the robot holds); the motors are disabled only when configured.
//!
//! Targets are published as given: the arm guard ([`crate::arm::guard::TargetGuard`]), which
//! the program puts around this arm, has refused non-finite ones and kept the others inside
//! the joint limits and the velocity limit.

pub mod bridge;
pub mod config;
pub mod joints;
pub mod msgs;
mod node;
pub mod robot;

pub use config::{CommandMode, RawRos1, Ros1Config, Ros1ConfigError};
pub use node::{Ros1Error, Ros1Node, Ros1Stats};

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::Thread;

use teleop_protocol::time::monotonic_ns;

use self::bridge::Bridge;
use crate::arm::model::joint_names;
use crate::arm::{Arm, ArmError, ArmFault, ArmState, ArmStatus, JOINTS};

/// The control thread's side of the ROS 1 backend. Every method is lock-free and returns at
/// once.
#[derive(Debug)]
pub struct Ros1Arm {
    bridge: Arc<Bridge>,
    names: [&'static str; JOINTS],
    enable_allowed: bool,
    disable_on_exit: bool,
    sender: Thread,
    /// `monotonic_ns() − now_ns` of the latest [`Arm::advance`], so state stamps are on the
    /// caller's clock.
    clock_offset_ns: AtomicU64,
}

impl Ros1Arm {
    fn new(bridge: Arc<Bridge>, config: &Ros1Config, sender: Thread) -> Self {
        Self {
            bridge,
            names: joint_names(config.side),
            enable_allowed: config.enable_robot,
            disable_on_exit: config.disable_on_exit,
            sender,
            clock_offset_ns: AtomicU64::new(0),
        }
    }

    fn fault(&self) -> Option<ArmFault> {
        self.bridge.robot_state().fault()
    }
}

impl Arm for Ros1Arm {
    fn joint_names(&self) -> [&'static str; JOINTS] {
        self.names
    }

    fn advance(&mut self, now_ns: u64) {
        // The robot's time passes by itself; only remember how the caller's clock relates to
        // the monotonic clock the samples are stamped with.
        self.clock_offset_ns
            .store(monotonic_ns().saturating_sub(now_ns), Ordering::Relaxed);
    }

    fn state(&self) -> Option<ArmState> {
        let s = self.bridge.joints.load()?;
        let offset = self.clock_offset_ns.load(Ordering::Relaxed);
        Some(ArmState {
            stamp_ns: s.recv_ns.saturating_sub(offset),
            q_rad: s.q_rad,
            qd_rad_s: s.qd_rad_s,
            ee_pose: self.bridge.endpoint.load(),
        })
    }

    fn status(&self) -> ArmStatus {
        let robot = self.bridge.robot_state();
        ArmStatus {
            enabled: self.bridge.commanding.load(Ordering::Acquire) && robot.operational(),
            fault: robot.fault(),
            stale: !self.bridge.health(monotonic_ns()).is_ok(),
        }
    }

    fn command_positions(&mut self, q_target_rad: &[f64; JOINTS]) -> Result<(), ArmError> {
        if let Some(fault) = self.fault() {
            return Err(ArmError::Faulted { fault });
        }
        if !self.bridge.may_command(monotonic_ns()) {
            return Err(ArmError::Disabled);
        }
        self.bridge.targets.store(*q_target_rad);
        self.sender.unpark();
        Ok(())
    }

    fn enable(&mut self) -> Result<(), ArmError> {
        let robot = self.bridge.robot_state();
        if let Some(fault) = robot.fault() {
            return Err(ArmError::Faulted { fault });
        }
        if !robot.enabled {
            if !self.enable_allowed {
                return Err(ArmError::Backend {
                    reason: "the robot's motors are disabled and enabling was not allowed \
                             (--enable-robot)"
                        .into(),
                });
            }
            self.bridge.enable_requested.store(true, Ordering::Release);
            self.sender.unpark();
        }
        self.bridge.commanding.store(true, Ordering::Release);
        Ok(())
    }

    fn disable(&mut self) -> Result<(), ArmError> {
        // Stopping the commands is the hold: the robot keeps its joints where they are once
        // its command timeout passes.
        self.bridge.commanding.store(false, Ordering::Release);
        if self.disable_on_exit {
            self.bridge.disable_requested.store(true, Ordering::Release);
            self.sender.unpark();
        }
        Ok(())
    }

    fn reset(&mut self) -> Result<(), ArmError> {
        if !self.enable_allowed {
            return Err(ArmError::Backend {
                reason: "resetting the robot was not allowed (--enable-robot)".into(),
            });
        }
        self.bridge.reset_requested.store(true, Ordering::Release);
        self.sender.unpark();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::bridge::JointSample;
    use super::robot::{estop_button, RobotState};
    use super::*;
    use teleop_kinematics::baxter::Side;

    fn config(enable_robot: bool, disable_on_exit: bool) -> Ros1Config {
        let mut c = RawRos1::default().validate(Side::Left, 0.5).unwrap();
        c.enable_robot = enable_robot;
        c.disable_on_exit = disable_on_exit;
        c
    }

    fn make_arm(enable_robot: bool, disable_on_exit: bool) -> (Ros1Arm, Arc<Bridge>) {
        let c = config(enable_robot, disable_on_exit);
        let bridge = Arc::new(Bridge::new(c.state_timeout_ns));
        let arm = Ros1Arm::new(Arc::clone(&bridge), &c, std::thread::current());
        (arm, bridge)
    }

    fn fresh(bridge: &Bridge, q0: f64) {
        bridge.joints.store(JointSample {
            recv_ns: monotonic_ns(),
            q_rad: [q0; JOINTS],
            qd_rad_s: [0.0; JOINTS],
        });
    }

    const ENABLED: RobotState = RobotState {
        ready: true,
        enabled: true,
        stopped: false,
        error: false,
        estop_button: 0,
        estop_source: 0,
    };

    #[test]
    fn follows_only_an_enabled_healthy_robot_after_enable() {
        let (mut arm, bridge) = make_arm(false, false);
        assert_eq!(arm.joint_names()[0], "left_s0");
        assert!(arm.state().is_none());
        bridge.robot.store(ENABLED);
        fresh(&bridge, 0.1);
        assert!(!arm.status().enabled, "not before enable()");
        arm.enable().unwrap();
        assert!(arm.status().enabled);
        arm.command_positions(&[0.2; JOINTS]).unwrap();
        assert_eq!(bridge.targets.load(), Some([0.2; JOINTS]));

        // Stale joint states (older than the 100 ms limit): not following, commands refused.
        fresh(&bridge, 0.1);
        std::thread::sleep(std::time::Duration::from_millis(150));
        assert!(
            arm.status().stale,
            "stale joint states: the controller holds"
        );
        assert!(arm.status().enabled, "the robot itself is still enabled");
        assert_eq!(
            arm.command_positions(&[0.3; JOINTS]),
            Err(ArmError::Disabled)
        );
        fresh(&bridge, 0.1);
        bridge.master_ok.store(false, Ordering::Release);
        assert!(arm.status().stale, "rosmaster lost");
        bridge.master_ok.store(true, Ordering::Release);
        assert!(arm.status().enabled && !arm.status().stale);

        // Holding on exit: the commands stop, the motors stay on (not configured to disable).
        arm.disable().unwrap();
        assert!(!arm.status().enabled);
        assert!(!bridge.disable_requested.load(Ordering::Acquire));
        assert_eq!(
            arm.command_positions(&[0.3; JOINTS]),
            Err(ArmError::Disabled)
        );
    }

    #[test]
    fn never_enables_or_resets_without_the_flag() {
        let (mut arm, bridge) = make_arm(false, false);
        bridge.robot.store(RobotState::default());
        fresh(&bridge, 0.0);
        assert!(matches!(arm.enable(), Err(ArmError::Backend { .. })));
        assert!(!bridge.enable_requested.load(Ordering::Acquire));
        assert!(matches!(arm.reset(), Err(ArmError::Backend { .. })));
        assert!(!bridge.reset_requested.load(Ordering::Acquire));

        let (mut arm, bridge) = make_arm(true, true);
        bridge.robot.store(RobotState::default());
        fresh(&bridge, 0.0);
        arm.enable().unwrap();
        assert!(bridge.enable_requested.load(Ordering::Acquire));
        assert!(!arm.status().enabled, "enabled only once the robot says so");
        arm.reset().unwrap();
        assert!(bridge.reset_requested.load(Ordering::Acquire));
        arm.disable().unwrap();
        assert!(bridge.disable_requested.load(Ordering::Acquire));
    }

    #[test]
    fn robot_faults_reach_the_controller() {
        let (mut arm, bridge) = make_arm(true, false);
        fresh(&bridge, 0.0);
        bridge.robot.store(RobotState {
            stopped: true,
            estop_button: estop_button::PRESSED,
            ..ENABLED
        });
        let s = arm.status();
        assert_eq!(s.fault, Some(ArmFault::EStop));
        assert!(!s.enabled);
        assert_eq!(
            arm.enable(),
            Err(ArmError::Faulted {
                fault: ArmFault::EStop
            })
        );
        assert_eq!(
            arm.command_positions(&[0.0; JOINTS]),
            Err(ArmError::Faulted {
                fault: ArmFault::EStop
            })
        );
        bridge.robot.store(RobotState {
            error: true,
            ..ENABLED
        });
        assert_eq!(arm.status().fault, Some(ArmFault::Hardware));
    }

    #[test]
    fn state_stamps_are_on_the_callers_clock() {
        let (mut arm, bridge) = make_arm(false, false);
        let t = monotonic_ns();
        bridge.joints.store(JointSample {
            recv_ns: t,
            q_rad: [0.5; JOINTS],
            qd_rad_s: [0.0; JOINTS],
        });
        // The caller's clock reads 1 µs now (its loop just started).
        arm.advance(1_000);
        let s = arm.state().unwrap();
        assert_eq!(s.q_rad, [0.5; JOINTS]);
        assert!(
            s.stamp_ns <= 1_000 + 10_000_000,
            "stamp {} near now",
            s.stamp_ns
        );
        assert!(s.ee_pose.is_none());
    }
}
