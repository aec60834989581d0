//! Arm backends behind one small trait.
//!
//! The controller only ever talks to an [`Arm`]: it reads the latest joint state, sends joint
//! position targets, and enables or disables the motors. The backends are a rapier3d physics
//! simulation ([`sim`]), a rate-limited kinematic follower for fast tests ([`kinematic`]), and
//! the real robot through its ROS 1 SDK ([`ros1`]). A simulator runs inline on the caller's
//! clock (the lab's harness) or on a thread of its own beside the control loop, as a real
//! robot does ([`threaded`], the program). Safety wrappers ([`guard`]) implement the
//! same trait around any of them, so that a bad target is stopped at the last boundary before
//! the motors even if an upstream stage has a bug. What they all share about the robot —
//! joint names, limits, masses, the neutral pose — is the arm model ([`model`]).

pub mod clearance;
pub mod guard;
pub mod kinematic;
pub mod model;
pub mod ros1;
pub mod sim;
pub mod threaded;
mod traits;

pub use traits::Arm;

use nalgebra::Isometry3;

/// Number of joints of one Baxter arm.
pub const JOINTS: usize = 7;

/// One snapshot of the arm, as a backend last observed it.
///
/// A real robot publishes its state asynchronously (100–1000 Hz), so `stamp_ns` says when the
/// snapshot was taken, on the reader's monotonic clock (or the simulator's virtual clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    /// When this snapshot was taken, in nanoseconds of the clock the arm is advanced with.
    pub stamp_ns: u64,
    /// Joint positions, s0 … w2.
    pub q_rad: [f64; JOINTS],
    /// Joint velocities, s0 … w2.
    pub qd_rad_s: [f64; JOINTS],
    /// The end effector's true pose in the Baxter `base` frame, when the backend knows it
    /// (simulators do; a robot reports its endpoint state).
    pub ee_pose: Option<Isometry3<f64>>,
}

/// What the arm says about itself: whether its motors follow commands, and any fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ArmStatus {
    /// Motors are enabled and follow position commands.
    pub enabled: bool,
    /// A fault the arm itself reports (an e-stop, a hardware error). `None` when healthy.
    pub fault: Option<ArmFault>,
    /// Enabled, but its state is stale or the link to it is down (a robot behind a network):
    /// it holds by itself and must not be commanded. The controller holds, and a new operator
    /// action is needed once the arm is back.
    pub stale: bool,
}

/// A fault raised by the arm or by a safety wrapper around it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ArmFault {
    /// The emergency stop is pressed.
    EStop,
    /// The robot reports an error state.
    Hardware,
    /// A target with a non-finite value reached the arm boundary and was refused.
    NonFiniteTarget,
    /// The state feed stopped (no fresh state for too long).
    StateTimeout,
}

/// Errors of the arm interface.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ArmError {
    /// A command was sent while the motors are disabled.
    #[error("arm is disabled: enable it before commanding joint positions")]
    Disabled,
    /// A target value is NaN or infinite.
    #[error("joint target {joint} is not finite ({value})")]
    NonFinite {
        /// Joint index, 0 = s0.
        joint: usize,
        /// The offending value.
        value: f64,
    },
    /// The arm is in a fault state and refuses to move.
    #[error("arm is in fault {fault:?}")]
    Faulted {
        /// The fault.
        fault: ArmFault,
    },
    /// The backend could not talk to the robot.
    #[error("arm backend failure: {reason}")]
    Backend {
        /// What went wrong.
        reason: String,
    },
}
