//! The safety stages of the control step, each a small pure function tested on its own.
//!
//! Order in [`super::Controller::step`]: command validation ([`validate_command`]) before a
//! command is used (the network side has put it in sequence); then on every target, in this
//! order:
//! [`clamp_to_margin`] (joint limits minus a margin), [`limit_velocity`] (velocity limits ×
//! speed ratio over the tick's `dt`), [`limit_step`] (an absolute per-tick step cap that also
//! bounds a long tick). The two rate stages start from the previous target, which was inside
//! the margin, so their result stays inside it too. [`TrackingMonitor`] turns a sustained
//! tracking error into a fault; [`Stopper`] makes the controlled stop.

use teleop_protocol::{Command, ControlMode};

use super::events::RejectReason;
use crate::arm::JOINTS;

/// Bounds a command must satisfy to be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandBounds {
    /// Largest accepted distance of `pose.position_m` from the base origin, metres.
    pub max_position_norm_m: f64,
    /// Accepted deviation of the quaternion's norm from 1.
    pub quaternion_norm_tolerance: f64,
}

impl Default for CommandBounds {
    /// 2 m (well beyond Baxter's 1.2 m reach, well below nonsense) and 1e-3.
    fn default() -> Self {
        Self {
            max_position_norm_m: 2.0,
            quaternion_norm_tolerance: 1e-3,
        }
    }
}

/// Stage 1: rejects non-finite or out-of-range values. Only the fields the command's mode
/// uses are checked for range; every field is checked for finiteness.
pub fn validate_command(cmd: &Command, bounds: &CommandBounds) -> Result<(), RejectReason> {
    let p = &cmd.pose.position_m;
    let q = &cmd.pose.orientation_wxyz;
    if p.iter()
        .chain(q)
        .chain(&cmd.omni_angles_rad)
        .any(|v| !v.is_finite())
    {
        return Err(RejectReason::NonFinite);
    }
    match cmd.mode {
        ControlMode::TaskSpace => {
            let norm = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            if norm > bounds.max_position_norm_m {
                return Err(RejectReason::OutOfWorkspace);
            }
            let qn = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if (qn - 1.0).abs() > bounds.quaternion_norm_tolerance {
                return Err(RejectReason::BadQuaternion);
            }
        }
        ControlMode::JointSpace => {
            if cmd
                .omni_angles_rad
                .iter()
                .any(|a| a.abs() > std::f64::consts::PI)
            {
                return Err(RejectReason::AngleOutOfRange);
            }
        }
    }
    Ok(())
}

/// Stage 3: clamps every joint into `[lower + margin, upper − margin]`. Returns whether
/// anything changed.
pub fn clamp_to_margin(
    q_rad: &mut [f64; JOINTS],
    lower_rad: &[f64; JOINTS],
    upper_rad: &[f64; JOINTS],
    margin_rad: f64,
) -> bool {
    let mut changed = false;
    for i in 0..JOINTS {
        let v = q_rad[i].clamp(lower_rad[i] + margin_rad, upper_rad[i] - margin_rad);
        changed |= v != q_rad[i];
        q_rad[i] = v;
    }
    changed
}

/// Stage 4: limits each joint's move from `previous` to `max_velocity × speed_ratio × dt`.
/// Each joint is limited on its own (Baxter's controller does the same per joint).
pub fn limit_velocity(
    q_rad: &mut [f64; JOINTS],
    previous_rad: &[f64; JOINTS],
    max_velocity_rad_s: &[f64; JOINTS],
    speed_ratio: f64,
    dt_s: f64,
) -> bool {
    let mut changed = false;
    for i in 0..JOINTS {
        let step = max_velocity_rad_s[i] * speed_ratio * dt_s;
        let v = q_rad[i].clamp(previous_rad[i] - step, previous_rad[i] + step);
        changed |= v != q_rad[i];
        q_rad[i] = v;
    }
    changed
}

/// Stage 5: caps each joint's move from `previous` at `max_step_rad` per tick, whatever `dt`.
pub fn limit_step(
    q_rad: &mut [f64; JOINTS],
    previous_rad: &[f64; JOINTS],
    max_step_rad: f64,
) -> bool {
    let mut changed = false;
    for i in 0..JOINTS {
        let v = q_rad[i].clamp(
            previous_rad[i] - max_step_rad,
            previous_rad[i] + max_step_rad,
        );
        changed |= v != q_rad[i];
        q_rad[i] = v;
    }
    changed
}

/// Stage 6: raises a fault when the arm's error from its own joint targets stays above its
/// limit for a sustained time. A single spike (a contact, a noisy sample) does not fault.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrackingMonitor {
    above_since_ns: Option<u64>,
}

/// Limits of the tracking-error monitor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingLimits {
    /// Position error limit, metres.
    pub max_position_error_m: f64,
    /// Orientation error limit (pose task only), radians.
    pub max_orientation_error_rad: f64,
    /// How long the error must stay above a limit, nanoseconds.
    pub sustain_ns: u64,
}

impl TrackingMonitor {
    /// Feeds one sample; returns true when the fault must be raised.
    pub fn update(
        &mut self,
        now_ns: u64,
        position_error_m: f64,
        orientation_error_rad: f64,
        limits: &TrackingLimits,
    ) -> bool {
        let above = position_error_m > limits.max_position_error_m
            || orientation_error_rad > limits.max_orientation_error_rad
            || !position_error_m.is_finite()
            || !orientation_error_rad.is_finite();
        if !above {
            self.above_since_ns = None;
            return false;
        }
        let since = *self.above_since_ns.get_or_insert(now_ns);
        now_ns.saturating_sub(since) >= limits.sustain_ns
    }

    /// Forgets any running excursion.
    pub fn reset(&mut self) {
        self.above_since_ns = None;
    }
}

/// The controlled stop: from a position and velocity, decelerate every joint at its limit
/// until it rests, then hold. Pure; stepped with `dt`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stopper {
    q_rad: [f64; JOINTS],
    v_rad_s: [f64; JOINTS],
}

impl Stopper {
    /// Starts a stop at `q_rad` moving at `v_rad_s`.
    pub fn new(q_rad: [f64; JOINTS], v_rad_s: [f64; JOINTS]) -> Self {
        Self { q_rad, v_rad_s }
    }

    /// Advances by `dt_s` with deceleration `decel_rad_s2`; returns the hold target.
    pub fn step(&mut self, dt_s: f64, decel_rad_s2: &[f64; JOINTS]) -> [f64; JOINTS] {
        for i in 0..JOINTS {
            let v = self.v_rad_s[i];
            let dv = decel_rad_s2[i] * dt_s;
            let next = if v.abs() <= dv {
                0.0
            } else {
                v - dv * v.signum()
            };
            // Trapezoidal integration of the decelerating ramp.
            self.q_rad[i] += 0.5 * (v + next) * dt_s;
            self.v_rad_s[i] = next;
        }
        self.q_rad
    }

    /// True once every joint rests.
    pub fn at_rest(&self) -> bool {
        self.v_rad_s.iter().all(|v| *v == 0.0)
    }

    /// The current hold target.
    pub fn target(&self) -> [f64; JOINTS] {
        self.q_rad
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_protocol::{Buttons, Pose};

    fn cmd() -> Command {
        Command {
            session: teleop_protocol::SessionId::NONE,
            seq: 1,
            sent_ns: 0,
            mode: ControlMode::TaskSpace,
            pose: Pose {
                position_m: [0.6, 0.2, 0.1],
                orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            },
            omni_angles_rad: [0.0; 6],
            buttons: Buttons::default(),
            engage_epoch: 1,
            energy: teleop_protocol::EnergyReport::ZERO,
            coupling_n_per_m: 0.0,
        }
    }

    #[test]
    fn validation_rejects_each_bad_field() {
        let b = CommandBounds::default();
        assert_eq!(validate_command(&cmd(), &b), Ok(()));
        let mut c = cmd();
        c.pose.position_m[1] = f64::NAN;
        assert_eq!(validate_command(&c, &b), Err(RejectReason::NonFinite));
        let mut c = cmd();
        c.omni_angles_rad[5] = f64::INFINITY;
        assert_eq!(validate_command(&c, &b), Err(RejectReason::NonFinite));
        let mut c = cmd();
        c.pose.position_m = [3.0, 0.0, 0.0];
        assert_eq!(validate_command(&c, &b), Err(RejectReason::OutOfWorkspace));
        let mut c = cmd();
        c.pose.orientation_wxyz = [0.9, 0.0, 0.0, 0.0];
        assert_eq!(validate_command(&c, &b), Err(RejectReason::BadQuaternion));
        let mut c = cmd();
        c.mode = ControlMode::JointSpace;
        c.pose.orientation_wxyz = [0.9, 0.0, 0.0, 0.0]; // unused in joint space
        assert_eq!(validate_command(&c, &b), Ok(()));
        c.omni_angles_rad[2] = 3.5;
        assert_eq!(validate_command(&c, &b), Err(RejectReason::AngleOutOfRange));
    }

    #[test]
    fn margin_clamp_keeps_targets_inside() {
        let lo = [-1.0; JOINTS];
        let hi = [1.0; JOINTS];
        let mut q = [0.0, 2.0, -2.0, 0.95, -0.95, 0.5, 0.0];
        assert!(clamp_to_margin(&mut q, &lo, &hi, 0.1));
        assert_eq!(q, [0.0, 0.9, -0.9, 0.9, -0.9, 0.5, 0.0]);
        assert!(!clamp_to_margin(&mut q, &lo, &hi, 0.1));
    }

    #[test]
    fn velocity_limit_scales_with_speed_ratio_and_dt() {
        let prev = [0.0; JOINTS];
        let vmax = [1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0];
        let mut q = [1.0; JOINTS];
        assert!(limit_velocity(&mut q, &prev, &vmax, 0.5, 0.002));
        for i in 0..JOINTS {
            assert!((q[i] - vmax[i] * 0.5 * 0.002).abs() < 1e-15);
        }
        let mut small = [0.0001; JOINTS];
        assert!(!limit_velocity(&mut small, &prev, &vmax, 0.5, 0.002));
    }

    #[test]
    fn step_limit_caps_a_long_tick() {
        let prev = [0.0; JOINTS];
        let mut q = [0.5, -0.5, 0.01, 0.0, 0.0, 0.0, 0.0];
        assert!(limit_step(&mut q, &prev, 0.02));
        assert_eq!(q, [0.02, -0.02, 0.01, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn tracking_monitor_needs_a_sustained_excursion() {
        let limits = TrackingLimits {
            max_position_error_m: 0.1,
            max_orientation_error_rad: 0.5,
            sustain_ns: 200_000_000,
        };
        let mut m = TrackingMonitor::default();
        assert!(!m.update(0, 0.2, 0.0, &limits));
        assert!(!m.update(100_000_000, 0.2, 0.0, &limits));
        // Dropping below resets the timer.
        assert!(!m.update(150_000_000, 0.05, 0.0, &limits));
        assert!(!m.update(200_000_000, 0.2, 0.0, &limits));
        assert!(!m.update(399_000_000, 0.2, 0.0, &limits));
        assert!(m.update(400_000_000, 0.2, 0.0, &limits));
        let mut m = TrackingMonitor::default();
        assert!(!m.update(0, 0.0, 0.6, &limits));
        assert!(m.update(200_000_000, 0.0, 0.6, &limits));
    }

    #[test]
    fn stopper_decelerates_within_limits_then_holds() {
        let mut s = Stopper::new([0.0; JOINTS], [1.0, -1.0, 0.0, 0.0, 2.0, 0.0, 0.0]);
        let decel = [5.0; JOINTS];
        let mut prev = s.target();
        let mut prev_v = [1.0, -1.0, 0.0, 0.0, 2.0, 0.0, 0.0];
        let dt = 0.002;
        for _ in 0..400 {
            let q = s.step(dt, &decel);
            for i in 0..JOINTS {
                let v = (q[i] - prev[i]) / dt;
                assert!((v - prev_v[i]).abs() <= 5.0 * dt * 1.0001 + 1e-12);
                prev_v[i] = v;
            }
            prev = q;
        }
        assert!(s.at_rest());
        // Stopping distance v²/2a: 0.1 rad for joint 0, 0.4 rad for joint 4.
        assert!((s.target()[0] - 0.1).abs() < 1e-3);
        assert!((s.target()[1] + 0.1).abs() < 1e-3);
        assert!((s.target()[4] - 0.4).abs() < 1e-3);
    }
}
