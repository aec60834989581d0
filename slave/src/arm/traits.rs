//! The `Arm` trait: what the controller needs from a robot arm.
//!
//! Shaped after a position-controlled robot such as Baxter under ROS 1: state arrives on its
//! own schedule (so reading returns the latest snapshot, never blocks), commands are joint
//! positions (the robot's own PD loop tracks them), and enable/disable and faults belong to the
//! robot. Simulators implement [`Arm::advance`] to move their virtual time to `now`; a real
//! robot, and a simulator on a thread of its own ([`crate::arm::threaded`]), only note the
//! caller's clock, because their time passes by itself.

use super::{ArmError, ArmState, ArmStatus, JOINTS};

/// A position-controlled seven-joint arm.
///
/// All methods are called from the control thread and must not block: a backend that talks to
/// a robot over a network keeps a background task that fills a latest-value slot.
pub trait Arm: Send {
    /// Joint names in order s0 … w2 (for the handshake and for logs).
    fn joint_names(&self) -> [&'static str; JOINTS];

    /// Lets the backend catch up to `now_ns` (simulators integrate up to it with their own
    /// fixed step; a real robot does nothing). Called once per control tick, before reading.
    fn advance(&mut self, now_ns: u64);

    /// The latest state, or `None` if the arm has not reported one yet.
    fn state(&self) -> Option<ArmState>;

    /// Enabled flag and faults as the arm reports them.
    fn status(&self) -> ArmStatus;

    /// Sends joint position targets; the robot's own position loop tracks them until the next
    /// command. Backends take the targets as given: checking them (finite, inside the joint
    /// limits, not too fast) is the job of [`crate::arm::guard::TargetGuard`], which the
    /// program puts around every backend.
    fn command_positions(&mut self, q_target_rad: &[f64; JOINTS]) -> Result<(), ArmError>;

    /// Enables the motors (they hold the current position until commanded).
    fn enable(&mut self) -> Result<(), ArmError>;

    /// Disables the motors (a real arm goes limp under its own brakes/gravity compensation;
    /// the physics simulator lets it fall).
    fn disable(&mut self) -> Result<(), ArmError>;

    /// Clears a fault the arm reported, if the arm allows it.
    fn reset(&mut self) -> Result<(), ArmError>;
}

/// A boxed arm is an arm (the program picks the backend at run time).
impl<A: Arm + ?Sized> Arm for Box<A> {
    fn joint_names(&self) -> [&'static str; JOINTS] {
        (**self).joint_names()
    }
    fn advance(&mut self, now_ns: u64) {
        (**self).advance(now_ns)
    }
    fn state(&self) -> Option<ArmState> {
        (**self).state()
    }
    fn status(&self) -> ArmStatus {
        (**self).status()
    }
    fn command_positions(&mut self, q_target_rad: &[f64; JOINTS]) -> Result<(), ArmError> {
        (**self).command_positions(q_target_rad)
    }
    fn enable(&mut self) -> Result<(), ArmError> {
        (**self).enable()
    }
    fn disable(&mut self) -> Result<(), ArmError> {
        (**self).disable()
    }
    fn reset(&mut self) -> Result<(), ArmError> {
        (**self).reset()
    }
}
