//! The arm as one step measured it: the state the arm reported and its end effector's pose
//! through the controller's model, computed once per step.
//!
//! Why a value of its own: one step reads the measured pose in up to five places — the
//! passivity port's arm position and the silence brake's distance to the command (while
//! engaged), a hold's distance from the target (on the way out of `Engaged`), the reported
//! and the monitored errors, and the state message's `ee_pose`. Each used to run the same
//! forward kinematics of the same angles (three times in every engaged tick); computed once
//! at the top of the step and handed down, it is the same value bit for bit, paid once.
//!
//! Only the arm's own angles are here: the forward kinematics of a target (the previous
//! one, a mapped one, the brake's probes) depends on the step's work and stays where it is
//! computed.

use nalgebra::{Isometry3, Vector3};

use crate::arm::ArmState;

/// The arm this step read, and where its end effector is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasuredArm {
    /// The state the arm reported.
    pub state: ArmState,
    /// The end effector's pose at `state.q_rad` through the controller's model, slave base
    /// frame (not the backend's own `state.ee_pose`, which a simulator's physics gives).
    pub ee_pose: Isometry3<f64>,
}

impl MeasuredArm {
    /// The end effector's position, slave base frame, m.
    pub fn ee_m(&self) -> Vector3<f64> {
        self.ee_pose.translation.vector
    }
}
