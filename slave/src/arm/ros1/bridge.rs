//! What the control thread and the ROS side share: latest-value mailboxes and flags, all
//! lock-free, so the control loop never waits for ROS.
//!
//! The ROS side (subscriber tasks on the tokio runtime) stores the newest joint state,
//! endpoint pose and robot state; the control thread stores the newest joint targets and
//! wakes the command thread with `unpark` (a futex, no lock). Health is judged from the same
//! data on both sides: the control thread to stop following, the ROS side to log it.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use nalgebra::Isometry3;
use teleop_protocol::mailbox::Mailbox;

use super::robot::RobotState;
use crate::arm::JOINTS;

/// One arm's joint state as received, stamped on this process's monotonic clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointSample {
    /// When it arrived, `teleop_protocol::time::monotonic_ns`.
    pub recv_ns: u64,
    /// Positions s0 … w2, rad.
    pub q_rad: [f64; JOINTS],
    /// Velocities s0 … w2, rad/s.
    pub qd_rad_s: [f64; JOINTS],
}

/// Whether the link to the robot can be trusted right now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Health {
    /// Fresh joint states, a reachable rosmaster.
    Ok,
    /// No joint state of this arm yet.
    NoState,
    /// The newest joint state is older than the limit.
    Stale {
        /// Its age, nanoseconds.
        age_ns: u64,
    },
    /// The rosmaster does not answer.
    MasterLost,
}

impl Health {
    /// True when commands may be sent.
    pub fn is_ok(self) -> bool {
        self == Health::Ok
    }
}

/// The shared state. Every field is lock-free.
#[derive(Debug)]
pub struct Bridge {
    /// Newest joint state of this arm.
    pub joints: Mailbox<JointSample>,
    /// Newest end-point pose (hand) in the robot's base frame.
    pub endpoint: Mailbox<Isometry3<f64>>,
    /// Newest `/robot/state`.
    pub robot: Mailbox<RobotState>,
    /// The rosmaster answered its last check.
    pub master_ok: AtomicBool,
    /// Newest joint targets from the control thread.
    pub targets: Mailbox<[f64; JOINTS]>,
    /// The control thread wants its targets sent (false after `disable`).
    pub commanding: AtomicBool,
    /// The control thread asked for the motors to be enabled.
    pub enable_requested: AtomicBool,
    /// Disable the motors (on exit, when configured).
    pub disable_requested: AtomicBool,
    /// Reset the robot after an error or e-stop.
    pub reset_requested: AtomicBool,
    /// End the command thread.
    pub stop: AtomicBool,
    /// Joint commands published.
    pub commands_sent: AtomicU64,
    /// Joint state messages that did not carry this arm (or carried bad values).
    pub joint_state_rejects: AtomicU64,
    /// Messages that did not decode, on any subscribed topic.
    pub decode_errors: AtomicU64,
    /// Stale limit, nanoseconds.
    pub state_timeout_ns: u64,
}

impl Bridge {
    /// Empty, with the stale limit `state_timeout_ns`.
    pub fn new(state_timeout_ns: u64) -> Self {
        Self {
            joints: Mailbox::new(),
            endpoint: Mailbox::new(),
            robot: Mailbox::new(),
            master_ok: AtomicBool::new(true),
            targets: Mailbox::new(),
            commanding: AtomicBool::new(false),
            enable_requested: AtomicBool::new(false),
            disable_requested: AtomicBool::new(false),
            reset_requested: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            commands_sent: AtomicU64::new(0),
            joint_state_rejects: AtomicU64::new(0),
            decode_errors: AtomicU64::new(0),
            state_timeout_ns,
        }
    }

    /// Health at `now_ns` (monotonic). Lock-free, no allocation.
    pub fn health(&self, now_ns: u64) -> Health {
        if !self.master_ok.load(Ordering::Acquire) {
            return Health::MasterLost;
        }
        match self.joints.load() {
            None => Health::NoState,
            Some(s) => {
                let age_ns = now_ns.saturating_sub(s.recv_ns);
                if age_ns > self.state_timeout_ns {
                    Health::Stale { age_ns }
                } else {
                    Health::Ok
                }
            }
        }
    }

    /// The robot's state, or the default (disabled, no fault) before the first report.
    pub fn robot_state(&self) -> RobotState {
        self.robot.load().unwrap_or_default()
    }

    /// Whether targets may go to the robot at `now_ns`: the control thread commands, the link
    /// is healthy, and the robot is enabled without a fault.
    pub fn may_command(&self, now_ns: u64) -> bool {
        self.commanding.load(Ordering::Acquire)
            && self.health(now_ns).is_ok()
            && self.robot_state().operational()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(recv_ns: u64) -> JointSample {
        JointSample {
            recv_ns,
            q_rad: [0.0; JOINTS],
            qd_rad_s: [0.0; JOINTS],
        }
    }

    #[test]
    fn health_follows_age_and_master() {
        let b = Bridge::new(100_000_000);
        assert_eq!(b.health(0), Health::NoState);
        b.joints.store(sample(1_000_000_000));
        assert_eq!(b.health(1_050_000_000), Health::Ok);
        assert_eq!(
            b.health(1_150_000_000),
            Health::Stale {
                age_ns: 150_000_000
            }
        );
        b.master_ok.store(false, Ordering::Release);
        assert_eq!(b.health(1_050_000_000), Health::MasterLost);
    }

    #[test]
    fn commands_need_all_three_conditions() {
        let b = Bridge::new(100_000_000);
        b.joints.store(sample(0));
        assert!(!b.may_command(0), "not commanding, robot unknown");
        b.commanding.store(true, Ordering::Release);
        assert!(!b.may_command(0), "robot not reported enabled");
        b.robot.store(RobotState {
            ready: true,
            enabled: true,
            ..RobotState::default()
        });
        assert!(b.may_command(0));
        assert!(!b.may_command(200_000_000), "stale");
        b.robot.store(RobotState {
            enabled: true,
            stopped: true,
            ..RobotState::default()
        });
        assert!(!b.may_command(0), "e-stop");
    }
}
