//! The one check of the configuration: the typed file ([`super::raw`]) into a
//! [`MasterConfig`], every range and every rule between fields, each error naming the dotted
//! key. Why one function: every rule of the file is in one place to read, as in the slave's
//! `RawConfig::validate`, and none is left to the code that uses the values.

use std::time::Duration;

use nalgebra::Vector3;
use teleop_kinematics::baxter::Side;
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_kinematics::omni::OmniCalibration;
use teleop_protocol::common::ControlMode;

use super::raw::{RawArm, RawAuth, RawConfig, RawLink, RawMode, RawPreset};
use super::{ConfigError, MasterConfig};
use crate::control::{ControlConfig, DampingConfig, ForceConfig, PassivityConfig};
use crate::device::sim::hand::HandParams;
use crate::device::sim::SimConfig;
use crate::haptic_loop::LoopConfig;
use crate::pairing::Target;

fn invalid(field: &str, value: impl ToString, reason: &str) -> ConfigError {
    ConfigError::Invalid {
        field: field.to_string(),
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

fn positive(field: &str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(invalid(field, v, "must be a positive number"))
    }
}

fn non_negative(field: &str, v: f64) -> Result<f64, ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(invalid(field, v, "must be zero or positive"))
    }
}

fn side(arm: RawArm) -> Side {
    match arm {
        RawArm::Left => Side::Left,
        RawArm::Right => Side::Right,
    }
}

fn robot_name(field: &str, robot: &str) -> Result<String, ConfigError> {
    if robot.is_empty()
        || robot.len() > 64
        || !robot
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-')
    {
        return Err(invalid(
            field,
            robot,
            "must be a name of 1 to 64 letters, digits, _ or -",
        ));
    }
    Ok(robot.to_owned())
}

/// The targets (`[[link.targets]]`, or the one of `link.robot`/`link.arm`) and the index of
/// the one to start on: the one `link.robot`/`link.arm` name when given, the first otherwise.
fn targets(l: &RawLink) -> Result<(Vec<Target>, usize), ConfigError> {
    let named = Target {
        robot: robot_name("link.robot", l.robot.as_deref().unwrap_or("baxter"))?,
        arm: side(l.arm.unwrap_or_default()),
    };
    if l.targets.is_empty() {
        return Ok((vec![named], 0));
    }
    let mut targets: Vec<Target> = Vec::with_capacity(l.targets.len());
    for (i, t) in l.targets.iter().enumerate() {
        let target = Target {
            robot: robot_name(&format!("link.targets[{i}].robot"), &t.robot)?,
            arm: side(t.arm),
        };
        if targets.contains(&target) {
            return Err(invalid(
                &format!("link.targets[{i}]"),
                &target,
                "names a target listed before it",
            ));
        }
        targets.push(target);
    }
    if l.robot.is_none() && l.arm.is_none() {
        return Ok((targets, 0));
    }
    match targets.iter().position(|t| *t == named) {
        Some(i) => Ok((targets, i)),
        None => Err(invalid(
            if l.robot.is_some() {
                "link.robot"
            } else {
                "link.arm"
            },
            &named,
            "with [[link.targets]], link.robot and link.arm pick the target to start on: it must be one of them",
        )),
    }
}

impl RawConfig {
    /// Checks the file into the typed configuration.
    pub(super) fn validate(self) -> Result<MasterConfig, ConfigError> {
        let control = self.control_config()?;
        control.validate()?;

        let l = &self.link;
        let (targets, start) = targets(l)?;
        let command_rate_hz = positive("link.command_rate_hz", l.command_rate_hz)?;
        if command_rate_hz > 10_000.0 {
            return Err(invalid(
                "link.command_rate_hz",
                command_rate_hz,
                "must be at most 10000",
            ));
        }
        let handshake_timeout_s = positive("link.handshake_timeout_s", l.handshake_timeout_s)?;

        let haptic_loop = self.loop_config()?;
        let sim = self.sim_config(control.calibration)?;
        let openhaptics = self.device.validate()?;
        let record = self.record.validate()?;
        let deadband = self.deadband;
        deadband
            .validate()
            .map_err(|e| invalid(e.field, e.value, e.reason))?;
        let auth = self.auth.validate()?;
        Ok(MasterConfig {
            auth,
            deadband,
            record,
            control,
            robot: targets[start].robot.clone(),
            arm: targets[start].arm,
            targets,
            start_target: start,
            command_rate_hz,
            handshake_timeout: Duration::from_secs_f64(handshake_timeout_s),
            haptic_loop,
            sim,
            openhaptics,
        })
    }

    /// `[control]` and `[force]`: the controller's settings (its own ranges are checked by
    /// [`ControlConfig::validate`]).
    fn control_config(&self) -> Result<ControlConfig, ConfigError> {
        let c = &self.control;
        let mode = match c.mode {
            RawMode::TaskSpace => ControlMode::TaskSpace,
            RawMode::JointSpace => ControlMode::JointSpace,
        };
        let m = &c.mapping;
        let p = WorkspaceMapping::paper_left();
        let mapping = match m.preset {
            RawPreset::PaperLeft => {
                if m.delta_rad.is_some() || m.scale_m_per_mm.is_some() || m.translation_m.is_some()
                {
                    return Err(invalid(
                        "control.mapping.preset",
                        "paper-left",
                        "explicit delta_rad/scale_m_per_mm/translation_m need preset = \"custom\"",
                    ));
                }
                p
            }
            RawPreset::Custom => WorkspaceMapping {
                delta_rad: m.delta_rad.unwrap_or(p.delta_rad),
                scale_m_per_mm: m
                    .scale_m_per_mm
                    .map(Vector3::from)
                    .unwrap_or(p.scale_m_per_mm),
                translation_m: m
                    .translation_m
                    .map(Vector3::from)
                    .unwrap_or(p.translation_m),
            },
        };
        let calibration = OmniCalibration {
            sign: c.calibration.sign,
            offset_rad: c.calibration.offset_rad,
        };
        let f = &self.force;
        let echoed_max_rtt_s = match f.echoed_max_rtt_ms {
            0.0 => None,
            ms if ms.is_finite() && ms > 0.0 => Some(ms * 1e-3),
            ms => {
                return Err(invalid(
                    "force.echoed_max_rtt_ms",
                    ms,
                    "must be a positive number of ms, or 0 (never suspended)",
                ))
            }
        };
        let (d, ps) = (&f.damping, &f.passivity);
        Ok(ControlConfig {
            mode,
            calibration,
            mapping,
            motion_scale: c.motion_scale,
            force: ForceConfig {
                k_f_n_per_m: f.k_f_n_per_m,
                max_force_n: f.max_force_n,
                desired: f.desired.into(),
                echoed_max_rtt_s,
                ramp_s: f.ramp_s,
                max_rate_n_per_s: f.max_rate_n_per_s,
                clearance_cue_n: f.clearance_cue_n,
                fade_s: f.fade_s,
                state_timeout_s: f.state_timeout_s,
                passivity: PassivityConfig {
                    scheme: ps.scheme.into(),
                    enabled: ps.enabled,
                    max_damping_n_s_per_m: ps.max_damping_n_s_per_m,
                    max_stored_energy_j: ps.max_stored_energy_j,
                    initial_energy_j: ps.initial_energy_j,
                    harvest_damping_n_s_per_m: ps.harvest_damping_n_s_per_m,
                    reserve_j: ps.reserve_j,
                    pool_time_constant_s: ps.pool_time_constant_s,
                    book_stiffness_ratio: ps.book_stiffness_ratio,
                },
                damping: DampingConfig {
                    enabled: d.enabled,
                    passivity_factor: d.passivity_factor,
                    servo_lag_s: d.servo_lag_s,
                    min_n_s_per_m: d.min_n_s_per_m,
                    max_n_s_per_m: d.max_n_s_per_m,
                    rtt_decay_s: d.rtt_decay_s,
                    velocity_cutoff_hz: d.velocity_cutoff_hz,
                },
            },
        })
    }

    /// `[loop]`: the rate becomes the loop's period.
    fn loop_config(&self) -> Result<LoopConfig, ConfigError> {
        let lp = &self.haptic_loop;
        let rate_hz = positive("loop.rate_hz", lp.rate_hz)?;
        if !(100.0..=10_000.0).contains(&rate_hz) {
            return Err(invalid("loop.rate_hz", rate_hz, "must be in [100, 10000]"));
        }
        let spin_us = lp.spin_us;
        if !(spin_us.is_finite() && spin_us >= 0.0 && spin_us * 1e3 < 1e9 / rate_hz) {
            return Err(invalid("loop.spin_us", spin_us, "must be in [0, period)"));
        }
        Ok(LoopConfig {
            period_ns: (1e9 / rate_hz).round() as u64,
            spin_ns: (spin_us * 1e3).round() as u64,
            realtime: lp.realtime,
            stop_at_end: lp.stop_at_end,
        })
    }

    /// `[sim]`, with the calibration the controller uses (the simulated device has it).
    fn sim_config(&self, calibration: OmniCalibration) -> Result<SimConfig, ConfigError> {
        let s = &self.sim;
        let sim = SimConfig {
            hand: HandParams {
                mass_kg: positive("sim.hand_mass_kg", s.hand_mass_kg)?,
                stiffness_n_per_m: positive(
                    "sim.hand_stiffness_n_per_m",
                    s.hand_stiffness_n_per_m,
                )?,
                damping_n_s_per_m: non_negative(
                    "sim.hand_damping_n_s_per_m",
                    s.hand_damping_n_s_per_m,
                )?,
            },
            calibration,
            max_force_n: positive("sim.max_force_n", s.max_force_n)?,
            tremor_force_n: non_negative("sim.tremor_force_n", s.tremor_force_n)?,
            seed: s.seed,
            ..SimConfig::default()
        };
        Ok(sim)
    }
}

impl RawAuth {
    /// `[auth]`: the identity loaded, the robot's trust chosen.
    fn validate(&self) -> Result<crate::auth::MasterAuth, ConfigError> {
        use crate::auth::RobotTrust;
        use teleop_protocol::auth::files;
        let identity = self
            .identity_key_file
            .as_deref()
            .map(files::load_identity)
            .transpose()
            .map_err(|error| ConfigError::Key {
                field: "auth.identity_key_file",
                error,
            })?;
        let robot = match (&self.robot_key, &self.known_robots_file) {
            (Some(_), Some(_)) => return Err(invalid(
                "auth.robot_key",
                "set",
                "give either robot_key (a pin) or known_robots_file (trust on first use), not both",
            )),
            (Some(line), None) => RobotTrust::Pinned(
                files::parse_public_key(line, "the key")
                    .map_err(|error| ConfigError::Key {
                        field: "auth.robot_key",
                        error,
                    })?
                    .0,
            ),
            (None, Some(path)) => RobotTrust::FirstUse(files::KnownRobots::new(path)),
            (None, None) => RobotTrust::Unpinned,
        };
        Ok(crate::auth::MasterAuth { identity, robot })
    }
}
