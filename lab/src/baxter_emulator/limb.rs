//! One emulated limb: what a Baxter arm does with `JointCommand`s, on top of the slave's
//! physics simulator ([`SimArm`]).
//!
//! - `POSITION_MODE` moves the motor targets toward the commanded positions no faster than
//!   `speed_ratio` × each joint's velocity limit (the robot's own filter);
//!   `RAW_POSITION_MODE` hands the positions to the motors directly. Velocity and torque
//!   modes are refused (not emulated).
//! - A command may name any subset of the limb's joints; the others keep their goal.
//! - When no command arrives for `joint_command_timeout`, the limb leaves the mode and holds
//!   its *current* joint angles, as the robot does.
//!
//! Time is explicit ([`EmulatedLimb::step_to`] takes `now_ns`), so the behaviour is tested
//! on a virtual clock.

use teleop_kinematics::baxter::Side;
use teleop_slave::arm::model::{joint_names, ArmModel};
use teleop_slave::arm::sim::{SimArm, SimConfig, SimError};
use teleop_slave::arm::{Arm, ArmState, JOINTS};

/// `JointCommand.mode` values.
pub mod mode {
    /// Position, through the speed-ratio filter.
    pub const POSITION: i32 = 1;
    /// Velocity (not emulated).
    pub const VELOCITY: i32 = 2;
    /// Torque (not emulated).
    pub const TORQUE: i32 = 3;
    /// Position, straight to the motors.
    pub const RAW_POSITION: i32 = 4;
}

/// A validated joint command for one limb.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimbCommand {
    /// `mode::POSITION` or `mode::RAW_POSITION`.
    pub mode: i32,
    /// Commanded positions s0 … w2 (only where `present`).
    pub q_rad: [f64; JOINTS],
    /// Which joints the command named.
    pub present: [bool; JOINTS],
}

/// Why a `JointCommand` was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CommandError {
    /// Not a position mode.
    #[error("mode {mode} is not emulated (only POSITION_MODE 1 and RAW_POSITION_MODE 4)")]
    Mode {
        /// The mode.
        mode: i32,
    },
    /// `names` and `command` differ in length.
    #[error("{names} names but {values} values")]
    Lengths {
        /// Names.
        names: usize,
        /// Values.
        values: usize,
    },
    /// A name that is not a joint of this limb.
    #[error("{name:?} is not a joint of this limb")]
    UnknownJoint {
        /// The name.
        name: String,
    },
    /// A NaN or infinite value.
    #[error("joint {name} has a non-finite command")]
    NonFinite {
        /// The joint.
        name: String,
    },
    /// No joint named.
    #[error("the command names no joint")]
    Empty,
}

/// Parses one `JointCommand`'s fields for the limb whose joints are `limb_names`.
pub fn parse_command(
    limb_names: &[&str; JOINTS],
    mode: i32,
    names: &[String],
    values: &[f64],
) -> Result<LimbCommand, CommandError> {
    if mode != self::mode::POSITION && mode != self::mode::RAW_POSITION {
        return Err(CommandError::Mode { mode });
    }
    if names.len() != values.len() {
        return Err(CommandError::Lengths {
            names: names.len(),
            values: values.len(),
        });
    }
    if names.is_empty() {
        return Err(CommandError::Empty);
    }
    let mut cmd = LimbCommand {
        mode,
        q_rad: [0.0; JOINTS],
        present: [false; JOINTS],
    };
    for (name, value) in names.iter().zip(values) {
        let j = limb_names
            .iter()
            .position(|n| n == name)
            .ok_or_else(|| CommandError::UnknownJoint { name: name.clone() })?;
        if !value.is_finite() {
            return Err(CommandError::NonFinite { name: name.clone() });
        }
        cmd.q_rad[j] = *value;
        cmd.present[j] = true;
    }
    Ok(cmd)
}

/// What happened to one limb, for the emulator's summary.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct LimbStats {
    /// Commands accepted.
    pub commands: u64,
    /// Commands in POSITION_MODE.
    pub position_mode_commands: u64,
    /// Commands in RAW_POSITION_MODE.
    pub raw_position_mode_commands: u64,
    /// Commands refused (bad mode, names or values).
    pub rejected: u64,
    /// Commands that arrived while the motors were off (ignored).
    pub ignored_disabled: u64,
    /// Times the limb left its mode on the command timeout and held.
    pub timeouts: u64,
    /// At the last timeout: time since the last command, milliseconds.
    pub last_timeout_gap_ms: f64,
    /// Largest goal change between two consecutive accepted commands, rad.
    pub max_goal_step_rad: f64,
}

/// The robot-level settings one limb obeys.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimbSettings {
    /// No command for this long → hold, nanoseconds.
    pub command_timeout_ns: u64,
    /// POSITION_MODE speed limit, fraction of the velocity limits, [0, 1].
    pub speed_ratio: f64,
}

impl Default for LimbSettings {
    /// The robot's defaults: 0.2 s and 0.3.
    fn default() -> Self {
        Self {
            command_timeout_ns: 200_000_000,
            speed_ratio: 0.3,
        }
    }
}

/// One arm of the emulated robot.
#[derive(Debug)]
pub struct EmulatedLimb {
    side: Side,
    arm: SimArm,
    max_velocity_rad_s: [f64; JOINTS],
    lower_rad: [f64; JOINTS],
    upper_rad: [f64; JOINTS],
    /// The mode the limb is in (None: holding, out of any mode).
    mode: Option<i32>,
    goal_rad: [f64; JOINTS],
    target_rad: [f64; JOINTS],
    last_command_ns: Option<u64>,
    last_step_ns: u64,
    enabled: bool,
    stats: LimbStats,
}

impl EmulatedLimb {
    /// A limb at `sim.initial_q_rad`, motors as `sim.start_enabled`.
    pub fn new(model: &ArmModel, sim: SimConfig) -> Result<Self, SimError> {
        let side = sim.side;
        let enabled = sim.start_enabled;
        let arm = SimArm::new(model, sim)?;
        let q = arm.state().map_or([0.0; JOINTS], |s| s.q_rad);
        Ok(Self {
            side,
            arm,
            max_velocity_rad_s: std::array::from_fn(|i| model.joints[i].max_velocity_rad_s),
            lower_rad: std::array::from_fn(|i| model.joints[i].lower_rad),
            upper_rad: std::array::from_fn(|i| model.joints[i].upper_rad),
            mode: None,
            goal_rad: q,
            target_rad: q,
            last_command_ns: None,
            last_step_ns: 0,
            enabled,
            stats: LimbStats::default(),
        })
    }

    /// Which arm.
    pub fn side(&self) -> Side {
        self.side
    }

    /// Joint names of this limb.
    pub fn names(&self) -> [&'static str; JOINTS] {
        joint_names(self.side)
    }

    /// Counters so far.
    pub fn stats(&self) -> LimbStats {
        self.stats
    }

    /// The mode the limb is in (None while holding).
    pub fn mode(&self) -> Option<i32> {
        self.mode
    }

    /// The simulated arm's state.
    pub fn state(&self) -> ArmState {
        self.arm.state().expect("the simulator always has a state")
    }

    /// Motors on or off. Off leaves any mode; on holds the current angles.
    pub fn set_enabled(&mut self, on: bool) {
        if on == self.enabled {
            return;
        }
        self.enabled = on;
        self.mode = None;
        if on {
            let q = self.state().q_rad;
            self.goal_rad = q;
            self.target_rad = q;
            // Infallible for the simulator.
            let _ = self.arm.enable();
        } else {
            let _ = self.arm.disable();
        }
    }

    /// A command arrived at `now_ns`.
    pub fn on_command(&mut self, cmd: &LimbCommand, now_ns: u64) {
        if !self.enabled {
            self.stats.ignored_disabled += 1;
            return;
        }
        if self.mode.is_none() {
            // Entering a mode starts from where the arm is.
            self.goal_rad = self.state().q_rad;
            self.target_rad = self.goal_rad;
        }
        let mut step = 0.0f64;
        for j in 0..JOINTS {
            if cmd.present[j] {
                let g = cmd.q_rad[j].clamp(self.lower_rad[j], self.upper_rad[j]);
                step = step.max((g - self.goal_rad[j]).abs());
                self.goal_rad[j] = g;
            }
        }
        if self.stats.commands > 0 && self.mode.is_some() {
            self.stats.max_goal_step_rad = self.stats.max_goal_step_rad.max(step);
        }
        self.mode = Some(cmd.mode);
        self.last_command_ns = Some(now_ns);
        self.stats.commands += 1;
        match cmd.mode {
            mode::RAW_POSITION => self.stats.raw_position_mode_commands += 1,
            _ => self.stats.position_mode_commands += 1,
        }
    }

    /// A command that was refused by [`parse_command`].
    pub fn on_rejected(&mut self) {
        self.stats.rejected += 1;
    }

    /// Advances the limb to `now_ns`: the command timeout, the speed filter, the physics.
    pub fn step_to(&mut self, now_ns: u64, settings: &LimbSettings) {
        let dt_s = now_ns.saturating_sub(self.last_step_ns) as f64 * 1e-9;
        self.last_step_ns = now_ns;
        if let (Some(_), Some(last)) = (self.mode, self.last_command_ns) {
            let gap = now_ns.saturating_sub(last);
            if gap > settings.command_timeout_ns {
                self.mode = None;
                self.stats.timeouts += 1;
                self.stats.last_timeout_gap_ms = gap as f64 * 1e-6;
                let q = self.state().q_rad;
                self.goal_rad = q;
                self.target_rad = q;
            }
        }
        if self.enabled {
            match self.mode {
                Some(mode::RAW_POSITION) => self.target_rad = self.goal_rad,
                Some(_) => {
                    let ratio = settings.speed_ratio.clamp(0.0, 1.0);
                    for j in 0..JOINTS {
                        let max = ratio * self.max_velocity_rad_s[j] * dt_s;
                        let d = (self.goal_rad[j] - self.target_rad[j]).clamp(-max, max);
                        self.target_rad[j] += d;
                    }
                }
                None => {}
            }
            // Infallible: enabled, finite, clamped into the limits.
            let _ = self.arm.command_positions(&self.target_rad);
        }
        self.arm.advance(now_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_slave::arm::model::NEUTRAL_Q_RAD;

    fn limb() -> EmulatedLimb {
        EmulatedLimb::new(
            &ArmModel::baxter(),
            SimConfig {
                side: Side::Left,
                ..SimConfig::default()
            },
        )
        .unwrap()
    }

    fn names(side: Side) -> Vec<String> {
        joint_names(side).iter().map(|s| (*s).to_owned()).collect()
    }

    #[test]
    fn commands_are_parsed_by_name() {
        let limb_names = joint_names(Side::Left);
        let mut n = names(Side::Left);
        n.reverse();
        let v: Vec<f64> = (0..JOINTS).map(|i| i as f64).collect();
        let c = parse_command(&limb_names, mode::POSITION, &n, &v).unwrap();
        assert_eq!(c.q_rad[6], 0.0, "w2 was named first");
        assert_eq!(c.q_rad[0], 6.0);
        assert!(c.present.iter().all(|p| *p));
        let partial = parse_command(&limb_names, mode::RAW_POSITION, &n[..2], &v[..2]).unwrap();
        assert_eq!(partial.present.iter().filter(|p| **p).count(), 2);
        assert!(matches!(
            parse_command(&limb_names, mode::VELOCITY, &n, &v),
            Err(CommandError::Mode { mode: 2 })
        ));
        assert!(matches!(
            parse_command(&limb_names, mode::POSITION, &names(Side::Right), &v),
            Err(CommandError::UnknownJoint { .. })
        ));
        assert!(matches!(
            parse_command(&limb_names, mode::POSITION, &n, &v[..3]),
            Err(CommandError::Lengths { .. })
        ));
        let mut bad = v.clone();
        bad[0] = f64::INFINITY;
        assert!(matches!(
            parse_command(&limb_names, mode::POSITION, &n, &bad),
            Err(CommandError::NonFinite { .. })
        ));
    }

    #[test]
    fn position_mode_obeys_the_speed_ratio_and_reaches_the_goal() {
        let mut l = limb();
        let settings = LimbSettings {
            command_timeout_ns: 10_000_000_000,
            speed_ratio: 0.2,
        };
        let mut goal = NEUTRAL_Q_RAD;
        goal[0] += 0.3; // s0: 1.5 rad/s × 0.2 = 0.3 rad/s → one second
        let c = LimbCommand {
            mode: mode::POSITION,
            q_rad: goal,
            present: [true; JOINTS],
        };
        l.on_command(&c, 0);
        let mut max_speed = 0.0f64;
        for k in 1..=2000u64 {
            l.step_to(k * 1_000_000, &settings);
            max_speed = max_speed.max(l.state().qd_rad_s[0].abs());
            if k == 500 {
                let q0 = l.state().q_rad[0];
                assert!(
                    q0 < NEUTRAL_Q_RAD[0] + 0.2,
                    "at 0.5 s the filter allows at most 0.15 rad, got {}",
                    q0 - NEUTRAL_Q_RAD[0]
                );
            }
        }
        assert!(max_speed < 0.3 * 1.3, "speed {max_speed} above the ratio");
        assert!((l.state().q_rad[0] - goal[0]).abs() < 0.01);
        assert_eq!(l.stats().position_mode_commands, 1);
    }

    #[test]
    fn holds_the_current_angles_after_the_timeout() {
        let mut l = limb();
        let settings = LimbSettings {
            command_timeout_ns: 150_000_000,
            speed_ratio: 1.0,
        };
        let mut goal = NEUTRAL_Q_RAD;
        goal[1] -= 0.5;
        let c = LimbCommand {
            mode: mode::POSITION,
            q_rad: goal,
            present: [true; JOINTS],
        };
        l.on_command(&c, 0);
        for k in 1..=1000u64 {
            l.step_to(k * 1_000_000, &settings);
        }
        assert_eq!(l.mode(), None);
        let s = l.stats();
        assert_eq!(s.timeouts, 1);
        assert!((150.0..152.0).contains(&s.last_timeout_gap_ms), "{s:?}");
        // It stopped short of the goal (0.5 rad at 1.5 rad/s takes 0.33 s) and stays there.
        let q = l.state().q_rad[1];
        assert!(q > goal[1] + 0.1, "held on its way, not at the goal: {q}");
        for k in 1001..=1500u64 {
            l.step_to(k * 1_000_000, &settings);
        }
        assert!((l.state().q_rad[1] - q).abs() < 2e-3, "it holds");
    }

    #[test]
    fn disabled_motors_ignore_commands() {
        let mut l = EmulatedLimb::new(
            &ArmModel::baxter(),
            SimConfig {
                start_enabled: false,
                ..SimConfig::default()
            },
        )
        .unwrap();
        let c = LimbCommand {
            mode: mode::POSITION,
            q_rad: NEUTRAL_Q_RAD,
            present: [true; JOINTS],
        };
        l.on_command(&c, 0);
        assert_eq!(l.stats().ignored_disabled, 1);
        assert_eq!(l.mode(), None);
        l.set_enabled(true);
        l.on_command(&c, 1_000_000);
        assert_eq!(l.stats().commands, 1);
    }
}
