//! A kinematic arm: joints follow their targets through a first-order lag, limited in velocity
//! and acceleration. No physics, no contacts; fast and exactly predictable, for tests and for
//! the deterministic harness.
//!
//! Each fixed step: desired velocity `(target − q) / τ`, clamped to the joint's velocity
//! limit, then the change of velocity clamped to `max_accel · dt`, then integrated. The end
//! effector pose comes from the arm model ([`super::model`]) the physics simulator is built from.
//!
//! Targets are taken as given: the arm guard ([`super::guard::TargetGuard`]), which the
//! program puts around every backend, refuses non-finite targets and keeps the others inside
//! the joint limits before they get here. The joints themselves still stop at their limits.

use nalgebra::Isometry3;
use teleop_kinematics::baxter::Side;

use super::model::{joint_names, ArmModel, NEUTRAL_Q_RAD};
use super::{Arm, ArmError, ArmState, ArmStatus, JOINTS};

/// Settings of the kinematic arm.
#[derive(Debug, Clone, PartialEq)]
pub struct KinematicConfig {
    /// Which arm.
    pub side: Side,
    /// Fixed integration step, seconds.
    pub dt_s: f64,
    /// Time constant of the first-order lag, seconds.
    pub lag_s: f64,
    /// Velocity limit per joint, rad/s.
    pub max_velocity_rad_s: [f64; JOINTS],
    /// Acceleration limit per joint, rad/s².
    pub max_accel_rad_s2: [f64; JOINTS],
    /// Joint positions at start.
    pub initial_q_rad: [f64; JOINTS],
}

impl Default for KinematicConfig {
    /// Baxter's velocity limits, 10 rad/s² everywhere, a 50 ms lag, 1 ms step, neutral pose.
    fn default() -> Self {
        Self {
            side: Side::Left,
            dt_s: 0.001,
            lag_s: 0.05,
            max_velocity_rad_s: [1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0],
            max_accel_rad_s2: [10.0; JOINTS],
            initial_q_rad: NEUTRAL_Q_RAD,
        }
    }
}

/// Errors of the kinematic arm's settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum KinematicError {
    /// A setting is out of range.
    #[error("kinematic arm setting {field} is invalid ({value})")]
    Invalid {
        /// The setting.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

/// The kinematic arm.
#[derive(Debug, Clone)]
pub struct KinematicArm {
    model: ArmModel,
    config: KinematicConfig,
    q_rad: [f64; JOINTS],
    qd_rad_s: [f64; JOINTS],
    targets_rad: [f64; JOINTS],
    lower_rad: [f64; JOINTS],
    upper_rad: [f64; JOINTS],
    enabled: bool,
    steps: u64,
    dt_ns: u64,
}

impl KinematicArm {
    /// Builds the arm at rest at `config.initial_q_rad`, enabled, at time 0.
    pub fn new(model: ArmModel, config: KinematicConfig) -> Result<Self, KinematicError> {
        let bad = |field: &'static str, value: f64| KinematicError::Invalid { field, value };
        if !(config.dt_s.is_finite() && config.dt_s > 0.0 && config.dt_s <= 0.01) {
            return Err(bad("dt_s", config.dt_s));
        }
        if !(config.lag_s.is_finite() && config.lag_s >= config.dt_s) {
            return Err(bad("lag_s", config.lag_s));
        }
        for v in config
            .max_velocity_rad_s
            .iter()
            .chain(&config.max_accel_rad_s2)
        {
            if !(v.is_finite() && *v > 0.0) {
                return Err(bad("max_velocity_rad_s/max_accel_rad_s2", *v));
            }
        }
        for v in config.initial_q_rad {
            if !v.is_finite() {
                return Err(bad("initial_q_rad", v));
            }
        }
        Ok(Self {
            lower_rad: std::array::from_fn(|i| model.joints[i].lower_rad),
            upper_rad: std::array::from_fn(|i| model.joints[i].upper_rad),
            model,
            q_rad: config.initial_q_rad,
            qd_rad_s: [0.0; JOINTS],
            targets_rad: config.initial_q_rad,
            enabled: true,
            steps: 0,
            dt_ns: (config.dt_s * 1e9).round() as u64,
            config,
        })
    }

    /// Simulated time, nanoseconds.
    pub fn time_ns(&self) -> u64 {
        self.steps * self.dt_ns
    }

    /// One fixed step.
    pub fn step(&mut self) {
        let dt = self.config.dt_s;
        for i in 0..JOINTS {
            let desired = if self.enabled {
                let vmax = self.config.max_velocity_rad_s[i];
                ((self.targets_rad[i] - self.q_rad[i]) / self.config.lag_s).clamp(-vmax, vmax)
            } else {
                0.0
            };
            let dv_max = self.config.max_accel_rad_s2[i] * dt;
            let v = self.qd_rad_s[i] + (desired - self.qd_rad_s[i]).clamp(-dv_max, dv_max);
            let q = (self.q_rad[i] + v * dt).clamp(self.lower_rad[i], self.upper_rad[i]);
            self.qd_rad_s[i] = (q - self.q_rad[i]) / dt;
            self.q_rad[i] = q;
        }
        self.steps += 1;
    }

    /// The end effector pose at the current joint positions.
    pub fn ee_pose(&self) -> Isometry3<f64> {
        self.model.link_poses(self.config.side, &self.q_rad).1
    }
}

impl Arm for KinematicArm {
    fn joint_names(&self) -> [&'static str; JOINTS] {
        joint_names(self.config.side)
    }

    fn advance(&mut self, now_ns: u64) {
        while self.time_ns() + self.dt_ns <= now_ns {
            self.step();
        }
    }

    fn state(&self) -> Option<ArmState> {
        Some(ArmState {
            stamp_ns: self.time_ns(),
            q_rad: self.q_rad,
            qd_rad_s: self.qd_rad_s,
            ee_pose: Some(self.ee_pose()),
        })
    }

    fn status(&self) -> ArmStatus {
        ArmStatus {
            enabled: self.enabled,
            fault: None,
            stale: false,
        }
    }

    fn command_positions(&mut self, q_target_rad: &[f64; JOINTS]) -> Result<(), ArmError> {
        if !self.enabled {
            return Err(ArmError::Disabled);
        }
        self.targets_rad = *q_target_rad;
        Ok(())
    }

    fn enable(&mut self) -> Result<(), ArmError> {
        if !self.enabled {
            self.targets_rad = self.q_rad;
            self.enabled = true;
        }
        Ok(())
    }

    fn disable(&mut self) -> Result<(), ArmError> {
        // A disabled kinematic arm decelerates to rest and stays (it has no gravity).
        self.enabled = false;
        Ok(())
    }

    fn reset(&mut self) -> Result<(), ArmError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm() -> KinematicArm {
        KinematicArm::new(ArmModel::baxter(), KinematicConfig::default()).unwrap()
    }

    #[test]
    fn follows_target_within_velocity_and_acceleration_limits() {
        let mut a = arm();
        let mut target = NEUTRAL_Q_RAD;
        target[0] += 1.0;
        target[6] += 1.0;
        a.command_positions(&target).unwrap();
        let mut prev_v = [0.0; JOINTS];
        for k in 1..=3000 {
            a.advance(k * 1_000_000);
            let s = a.state().unwrap();
            for i in 0..JOINTS {
                assert!(s.qd_rad_s[i].abs() <= a.config.max_velocity_rad_s[i] + 1e-9);
                assert!(
                    (s.qd_rad_s[i] - prev_v[i]).abs()
                        <= a.config.max_accel_rad_s2[i] * 0.001 + 1e-9
                );
            }
            prev_v = s.qd_rad_s;
        }
        let s = a.state().unwrap();
        assert!((s.q_rad[0] - target[0]).abs() < 1e-3, "{:?}", s.q_rad);
        assert!((s.q_rad[6] - target[6]).abs() < 1e-3);
        assert_eq!(s.stamp_ns, 3_000_000_000);
    }

    #[test]
    fn refuses_disabled_commands() {
        let mut a = arm();
        a.disable().unwrap();
        assert_eq!(a.command_positions(&NEUTRAL_Q_RAD), Err(ArmError::Disabled));
    }

    #[test]
    fn ee_pose_matches_model_forward_kinematics() {
        let a = arm();
        let expected = ArmModel::baxter().link_poses(Side::Left, &NEUTRAL_Q_RAD).1;
        assert_eq!(a.state().unwrap().ee_pose, Some(expected));
    }
}
