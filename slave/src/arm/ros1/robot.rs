//! The robot's own state (`/robot/state`, `baxter_core_msgs/AssemblyState`) in a `Copy` form
//! that fits a lock-free mailbox, and what it means for the controller.
//!
//! `error`, `stopped` and a pressed (or still latched) e-stop are faults: the controller goes
//! to Fault and only an operator's reset leaves it. A robot that is merely disabled is not a
//! fault; it does not follow commands.

use super::msgs::baxter_core_msgs::AssemblyState;
use crate::arm::ArmFault;

/// `AssemblyState.estop_button` values.
pub mod estop_button {
    /// Not pressed.
    pub const UNPRESSED: u8 = 0;
    /// Pressed.
    pub const PRESSED: u8 = 1;
    /// The stop came from elsewhere.
    pub const UNKNOWN: u8 = 2;
    /// Released, robot still stopped (needs a reset).
    pub const RELEASED: u8 = 3;
}

/// `AssemblyState.estop_source` values.
pub mod estop_source {
    /// No e-stop.
    pub const NONE: u8 = 0;
    /// The button.
    pub const USER: u8 = 1;
    /// Unknown.
    pub const UNKNOWN: u8 = 2;
    /// A motor controller after a joint fault.
    pub const FAULT: u8 = 3;
    /// A motor controller after losing the main computer's heartbeat.
    pub const BRAIN: u8 = 4;
}

/// The robot's state as last reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RobotState {
    /// Enabled and able to operate.
    pub ready: bool,
    /// The motors are enabled.
    pub enabled: bool,
    /// An e-stop is asserted.
    pub stopped: bool,
    /// A component reports an error.
    pub error: bool,
    /// The e-stop button, see [`estop_button`].
    pub estop_button: u8,
    /// What stopped the robot, see [`estop_source`].
    pub estop_source: u8,
}

impl From<&AssemblyState> for RobotState {
    fn from(m: &AssemblyState) -> Self {
        Self {
            ready: m.ready,
            enabled: m.enabled,
            stopped: m.stopped,
            error: m.error,
            estop_button: m.estop_button,
            estop_source: m.estop_source,
        }
    }
}

impl From<RobotState> for AssemblyState {
    fn from(s: RobotState) -> Self {
        Self {
            ready: s.ready,
            enabled: s.enabled,
            stopped: s.stopped,
            error: s.error,
            estop_button: s.estop_button,
            estop_source: s.estop_source,
        }
    }
}

impl RobotState {
    /// The fault this state means for the controller, if any: an e-stop (the button pressed,
    /// or any asserted stop) or a hardware error.
    pub fn fault(&self) -> Option<ArmFault> {
        if self.stopped || self.estop_button == estop_button::PRESSED {
            Some(ArmFault::EStop)
        } else if self.error {
            Some(ArmFault::Hardware)
        } else {
            None
        }
    }

    /// Enabled and free of faults: the arm follows commands.
    pub fn operational(&self) -> bool {
        self.enabled && self.fault().is_none()
    }

    /// A sentence for an operator: what is wrong and what to do.
    pub fn describe_problem(&self) -> Option<String> {
        if self.estop_button == estop_button::PRESSED {
            return Some(
                "the robot's e-stop button is pressed: release it, then reset the robot \
                 (`rosrun baxter_tools enable_robot.py -r`), then start the slave again"
                    .into(),
            );
        }
        if self.stopped {
            let source = match self.estop_source {
                estop_source::USER => "the e-stop button",
                estop_source::FAULT => "a motor controller after a joint fault",
                estop_source::BRAIN => "a motor controller that lost the robot computer",
                estop_source::NONE => "a software stop",
                _ => "an unknown source",
            };
            return Some(format!(
                "the robot is stopped (e-stop asserted by {source}): reset it \
                 (`rosrun baxter_tools enable_robot.py -r`), then start the slave again"
            ));
        }
        if self.error {
            return Some(
                "the robot reports an error: check its display and logs, then reset it".into(),
            );
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_follow_the_assembly_state() {
        let ok = RobotState {
            ready: true,
            enabled: true,
            ..RobotState::default()
        };
        assert_eq!(ok.fault(), None);
        assert!(ok.operational());
        assert!(ok.describe_problem().is_none());

        let disabled = RobotState::default();
        assert_eq!(disabled.fault(), None, "disabled is not a fault");
        assert!(!disabled.operational());

        let pressed = RobotState {
            stopped: true,
            estop_button: estop_button::PRESSED,
            estop_source: estop_source::USER,
            ..ok
        };
        assert_eq!(pressed.fault(), Some(ArmFault::EStop));
        assert!(pressed
            .describe_problem()
            .unwrap()
            .contains("button is pressed"));

        let released_still_stopped = RobotState {
            stopped: true,
            estop_button: estop_button::RELEASED,
            estop_source: estop_source::USER,
            ..ok
        };
        assert_eq!(released_still_stopped.fault(), Some(ArmFault::EStop));

        let error = RobotState { error: true, ..ok };
        assert_eq!(error.fault(), Some(ArmFault::Hardware));
        assert!(!error.operational());
    }

    #[test]
    fn converts_both_ways() {
        let s = RobotState {
            ready: true,
            enabled: true,
            stopped: false,
            error: true,
            estop_button: 3,
            estop_source: 4,
        };
        let m = AssemblyState::from(s);
        assert_eq!(RobotState::from(&m), s);
    }
}
