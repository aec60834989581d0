//! Safety wrappers around any [`Arm`]: the last boundary before the motors.
//!
//! The pure controller already limits its targets; these wrappers enforce the same rules
//! again where the target leaves the process, so that a bug upstream (or a new caller that
//! bypasses the controller) can never send a non-finite, out-of-range or too-fast target to a
//! robot. They implement [`Arm`] themselves, so they stack: `TargetGuard::new(SimArm …)`.
//!
//! This is the one place a joint target is checked on its way to an arm: the backends
//! (physics simulator, kinematic arm, ROS 1) take targets as given, and the program wraps
//! each of them in a [`TargetGuard`].

use super::{Arm, ArmError, ArmFault, ArmState, ArmStatus, JOINTS};

/// Limits enforced by [`TargetGuard`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardLimits {
    /// Lower joint limits, rad.
    pub lower_rad: [f64; JOINTS],
    /// Upper joint limits, rad.
    pub upper_rad: [f64; JOINTS],
    /// Margin kept inside the limits, rad.
    pub margin_rad: f64,
    /// Velocity limit per joint (already scaled by any speed ratio), rad/s.
    pub max_velocity_rad_s: [f64; JOINTS],
}

/// Rejects non-finite targets (and latches a fault), clamps targets into the joint limits
/// minus a margin, and limits how fast the target may move between two commands given the
/// time that passed (from [`Arm::advance`]).
#[derive(Debug)]
pub struct TargetGuard<A> {
    inner: A,
    limits: GuardLimits,
    last_target: Option<[f64; JOINTS]>,
    last_command_ns: u64,
    now_ns: u64,
    fault: Option<ArmFault>,
    clamped: u64,
}

impl<A: Arm> TargetGuard<A> {
    /// Wraps `inner`.
    pub fn new(inner: A, limits: GuardLimits) -> Self {
        Self {
            inner,
            limits,
            last_target: None,
            last_command_ns: 0,
            now_ns: 0,
            fault: None,
            clamped: 0,
        }
    }

    /// The wrapped arm.
    pub fn inner(&self) -> &A {
        &self.inner
    }

    /// The wrapped arm, mutably (tests, simulator access).
    pub fn inner_mut(&mut self) -> &mut A {
        &mut self.inner
    }

    /// How many commands this guard had to change (clamped or rate-limited).
    pub fn clamped_count(&self) -> u64 {
        self.clamped
    }

    fn limit(&mut self, target: &[f64; JOINTS]) -> [f64; JOINTS] {
        let dt_s = (self.now_ns.saturating_sub(self.last_command_ns)) as f64 * 1e-9;
        let reference = self
            .last_target
            .or_else(|| self.inner.state().map(|s| s.q_rad));
        let mut out = *target;
        let mut changed = false;
        for i in 0..JOINTS {
            let lo = self.limits.lower_rad[i] + self.limits.margin_rad;
            let hi = self.limits.upper_rad[i] - self.limits.margin_rad;
            let mut v = out[i].clamp(lo, hi);
            if let Some(r) = reference {
                // At least one millisecond's worth, so two commands in one tick are not frozen.
                let step = self.limits.max_velocity_rad_s[i] * dt_s.max(1e-3);
                v = v.clamp(r[i] - step, r[i] + step);
            }
            changed |= v != out[i];
            out[i] = v;
        }
        if changed {
            self.clamped += 1;
        }
        out
    }
}

impl<A: Arm> Arm for TargetGuard<A> {
    fn joint_names(&self) -> [&'static str; JOINTS] {
        self.inner.joint_names()
    }

    fn advance(&mut self, now_ns: u64) {
        self.now_ns = now_ns;
        self.inner.advance(now_ns);
    }

    fn state(&self) -> Option<ArmState> {
        self.inner.state()
    }

    fn status(&self) -> ArmStatus {
        let mut s = self.inner.status();
        if s.fault.is_none() {
            s.fault = self.fault;
        }
        s
    }

    fn command_positions(&mut self, q_target_rad: &[f64; JOINTS]) -> Result<(), ArmError> {
        if let Some(fault) = self.fault {
            return Err(ArmError::Faulted { fault });
        }
        if let Some((joint, value)) = q_target_rad
            .iter()
            .enumerate()
            .find(|(_, v)| !v.is_finite())
        {
            self.fault = Some(ArmFault::NonFiniteTarget);
            return Err(ArmError::NonFinite {
                joint,
                value: *value,
            });
        }
        let target = self.limit(q_target_rad);
        self.inner.command_positions(&target)?;
        self.last_target = Some(target);
        self.last_command_ns = self.now_ns;
        Ok(())
    }

    fn enable(&mut self) -> Result<(), ArmError> {
        self.last_target = None;
        self.inner.enable()
    }

    fn disable(&mut self) -> Result<(), ArmError> {
        self.last_target = None;
        self.inner.disable()
    }

    fn reset(&mut self) -> Result<(), ArmError> {
        self.fault = None;
        self.last_target = None;
        self.inner.reset()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::kinematic::{KinematicArm, KinematicConfig};
    use crate::arm::model::{ArmModel, NEUTRAL_Q_RAD};

    fn guarded() -> TargetGuard<KinematicArm> {
        let model = ArmModel::baxter();
        let limits = GuardLimits {
            lower_rad: std::array::from_fn(|i| model.joints[i].lower_rad),
            upper_rad: std::array::from_fn(|i| model.joints[i].upper_rad),
            margin_rad: 0.1,
            max_velocity_rad_s: [1.0; JOINTS],
        };
        TargetGuard::new(
            KinematicArm::new(model, KinematicConfig::default()).unwrap(),
            limits,
        )
    }

    #[test]
    fn non_finite_target_latches_a_fault_until_reset() {
        let mut g = guarded();
        let mut t = NEUTRAL_Q_RAD;
        t[2] = f64::INFINITY;
        assert!(matches!(
            g.command_positions(&t),
            Err(ArmError::NonFinite { joint: 2, .. })
        ));
        assert_eq!(g.status().fault, Some(ArmFault::NonFiniteTarget));
        assert!(matches!(
            g.command_positions(&NEUTRAL_Q_RAD),
            Err(ArmError::Faulted { .. })
        ));
        g.reset().unwrap();
        g.command_positions(&NEUTRAL_Q_RAD).unwrap();
    }

    #[test]
    fn non_finite_targets_never_reach_the_backend() {
        // The backends take targets as given, so the guard is what refuses these (the NaN on
        // joint 3 was the kinematic arm's own test, the one on joint 2 the ROS 1 arm's).
        for joint in [3, 2] {
            let mut g = guarded();
            let mut t = NEUTRAL_Q_RAD;
            t[joint] = f64::NAN;
            assert!(matches!(
                g.command_positions(&t),
                Err(ArmError::NonFinite { joint: j, .. }) if j == joint
            ));
            // The backend kept its last target: a second of stepping leaves it at rest.
            g.advance(1_000_000_000);
            let s = g.state().unwrap();
            assert_eq!(s.q_rad, NEUTRAL_Q_RAD);
        }
    }

    #[test]
    fn target_is_rate_limited_and_kept_inside_the_margin() {
        let mut g = guarded();
        g.advance(10_000_000);
        let mut t = NEUTRAL_Q_RAD;
        t[0] = 5.0; // far beyond the 1.70 rad limit
        g.command_positions(&t).unwrap();
        // First command: at most 1 rad/s × 10 ms from the current position.
        let first = g.last_target.unwrap()[0];
        assert!((first - 0.01).abs() < 1e-9, "{first}");
        for k in 2..400 {
            g.advance(k * 10_000_000);
            g.command_positions(&t).unwrap();
        }
        let last = g.last_target.unwrap()[0];
        assert!((last - (1.70167993878 - 0.1)).abs() < 1e-9, "{last}");
        assert!(g.clamped_count() > 0);
    }
}
