//! The slave's port of the two-port passivity controller (see `teleop_protocol::energy`):
//! the channel gives the arm no more energy than the master reported the operator putting in,
//! and the drift this costs the target is worked off whenever there is energy to spare.
//!
//! The port (position–position TDPA, Artigas et al.): the channel ends at the slave in the
//! coupling spring between the target and the arm, `F = κ (x_d − x_arm)`, with `κ` the
//! master's stiffness expressed at this side (`Command.coupling_n_per_m`). The arm moving
//! along that force takes energy out of the channel, `F · Δx_arm`; the arm pushed back against
//! it (by the table, or by its own overshoot) puts energy in. The port is the arm's
//! *measured* motion, not the target's: the arm is driven by an active servo (CLIK with
//! velocity feedforward, the robot's own joint controllers), and only its measured motion
//! tells what the channel really gave it: a port on the target's motion alone would call a
//! servo that lags and overshoots passive.
//!
//! Each tick (an impedance-type passivity controller, acting on the force through the
//! target):
//!
//! 1. the force held over the tick just ended is accounted against the arm's measured
//!    displacement, `W = F_{k−1} · (x_arm,k − x_arm,k−1)`, into the port's sums (exact);
//! 2. the proposed target is the command's motion plus a drift-compensation step toward the
//!    commanded position (`k_dc · drift · Δt`, at most `max_drift_speed · Δt`: Artigas et al.
//!    2016's compensation, here paid from the same budget);
//! 3. the force it gives, held over the coming tick at the arm's current velocity, would give
//!    out `F · Δx_arm`; if that exceeds the budget (the master's reported input plus a small
//!    credit minus what this port has given out), the target moves back along the arm's
//!    motion until it fits: the force loses exactly the component that would pay for the
//!    excess, `F ← F − β Δx_arm`, as a damper on the arm would take it.
//!
//! The cut is at most the force's whole component along the motion (a damper, never a push
//! back, which the arm's servo would turn into an oscillation). A motion whose velocity
//! changes within one tick can exceed the prediction by that change, and an arm at rest
//! predicts nothing: so once the budget is spent (or in deficit) the target may also not
//! stretch the spring any further, which is what would pull an arm at rest out for free.
//! The harness measures the channel's energy to show it stays non-negative. The
//! orientation is not part of the port: the Omni renders no torque. The step does a handful
//! of floating-point operations and allocates nothing.

use nalgebra::Vector3;
use teleop_protocol::PortEnergy;

/// Settings of the slave's passivity controller (the `[passivity]` table of the slave's
/// file).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PassivityConfig {
    /// Hold the target back when the coupling force would give out more than the master put
    /// in (default false: the two-port scheme is experimental until the delay sweep shows it
    /// passive). When false the port's energy is still accounted and reported.
    pub enabled: bool,
    /// Energy this port may give out before the master has reported any, J (default 1e-4:
    /// the first millimetres of an engagement, before the master's first report arrives).
    pub credit_j: f64,
    /// Rate at which a drift is worked off when the energy allows, 1/s (default 2).
    pub drift_gain_per_s: f64,
    /// Fastest the compensation moves the target toward the command, m/s (default 0.05).
    pub max_drift_speed_m_s: f64,
}

impl Default for PassivityConfig {
    fn default() -> Self {
        PassivityConfig {
            enabled: false,
            credit_j: 1e-4,
            drift_gain_per_s: 2.0,
            max_drift_speed_m_s: 0.05,
        }
    }
}

/// What one step of the port reads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PortInput {
    /// The commanded position (engage offsets applied), slave base frame, m.
    pub commanded_m: Vector3<f64>,
    /// The arm's end-effector position, m.
    pub arm_m: Vector3<f64>,
    /// The master's coupling stiffness at this side, N/m (`Command.coupling_n_per_m`).
    pub coupling_n_per_m: f64,
    /// The master's reported input, J (`Command.energy.input_j`).
    pub master_input_j: f64,
}

/// The slave's port: the passive target, its drift from the command and the energy sums of
/// the current engagement.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SlavePort {
    energy: PortEnergy,
    /// The target the arm tracks (the command, held back by the controller), m.
    target_m: Option<Vector3<f64>>,
    /// The commanded position at the last step, m.
    last_commanded_m: Vector3<f64>,
    /// The arm's position at the last step, m.
    last_arm_m: Vector3<f64>,
    /// The coupling force held since the last step, N.
    last_force_n: Vector3<f64>,
    /// Steps in which the controller cut the target's motion.
    active_steps: u64,
}

impl SlavePort {
    /// Forgets the target and the sums (a new engagement).
    pub fn reset(&mut self) {
        self.energy = PortEnergy::ZERO;
        self.target_m = None;
        self.last_force_n = Vector3::zeros();
    }

    /// The sums of this engagement.
    pub fn energy(&self) -> PortEnergy {
        self.energy
    }

    /// `commanded − target`, m (zero before the first step of an engagement).
    pub fn drift_m(&self) -> Vector3<f64> {
        self.target_m
            .map_or_else(Vector3::zeros, |t| self.last_commanded_m - t)
    }

    /// Steps in which the controller cut the target's motion (since the slave started).
    pub fn active_steps(&self) -> u64 {
        self.active_steps
    }

    /// One step over `dt_s`; returns the target to track. `apply = false` (joint space,
    /// where the target is the mapped angles, or the controller disabled) accounts the
    /// arm's motion against the command and returns the command unchanged.
    pub fn step(
        &mut self,
        cfg: &PassivityConfig,
        input: &PortInput,
        dt_s: f64,
        apply: bool,
    ) -> Vector3<f64> {
        let PortInput {
            commanded_m,
            arm_m,
            coupling_n_per_m,
            master_input_j,
        } = *input;
        let Some(target) = self.target_m else {
            self.target_m = Some(commanded_m);
            self.last_commanded_m = commanded_m;
            self.last_arm_m = arm_m;
            self.last_force_n = Vector3::zeros();
            return commanded_m;
        };
        // 1. What the force held over the last tick gave the arm (or took from it).
        let moved_m = arm_m - self.last_arm_m;
        self.energy.account(-self.last_force_n.dot(&moved_m));
        let kappa = if coupling_n_per_m.is_finite() {
            coupling_n_per_m.max(0.0)
        } else {
            0.0
        };
        let apply = apply && cfg.enabled;
        // 2. The proposed target.
        let mut next = if apply {
            target + (commanded_m - self.last_commanded_m) + self.compensation(cfg, target, dt_s)
        } else {
            commanded_m
        };
        // 3. Its force over the coming tick, at the arm's current velocity.
        let mut force = (next - arm_m) * kappa;
        if apply {
            // A deficit (a tick that gave out more than predicted) is repaid: a negative
            // budget turns the force against the arm's motion until the sums balance.
            let allowed_j = self.energy.budget_j(master_input_j.max(0.0), cfg.credit_j);
            let out_j = force.dot(&moved_m);
            let moved_sq = moved_m.norm_squared();
            let mut cut = false;
            if out_j > allowed_j && moved_sq > 0.0 && kappa > 0.0 {
                // At most the whole component along the motion: a damper, never a push
                // against the arm (which a servo would turn into an oscillation).
                let beta = ((out_j - allowed_j) / moved_sq).min(out_j.max(0.0) / moved_sq);
                force -= moved_m * beta;
                next -= moved_m * (beta / kappa);
                cut = beta > 0.0;
            }
            if allowed_j <= 0.0 && kappa > 0.0 {
                // Nothing left to give: the target may not stretch the spring further, or
                // an arm at rest (whose motion predicts nothing) would be pulled out for
                // free. The stretching part of this tick's step is cut.
                let e = target - arm_m;
                let e_sq = e.norm_squared();
                let stretch = e.dot(&(next - target));
                if e_sq > 0.0 && stretch > 0.0 {
                    next -= e * (stretch / e_sq);
                    cut = true;
                } else if e_sq == 0.0 && next != target {
                    // No spring yet: any step would stretch it.
                    next = target;
                    cut = true;
                }
                force = (next - arm_m) * kappa;
            }
            if cut {
                self.active_steps += 1;
            }
        }
        self.target_m = Some(next);
        self.last_commanded_m = commanded_m;
        self.last_arm_m = arm_m;
        self.last_force_n = force;
        next
    }

    /// The drift-compensation step toward the command, bounded in speed.
    fn compensation(&self, cfg: &PassivityConfig, target: Vector3<f64>, dt_s: f64) -> Vector3<f64> {
        let drift = self.last_commanded_m - target;
        let step = drift * (cfg.drift_gain_per_s * dt_s).clamp(0.0, 1.0);
        let max = cfg.max_drift_speed_m_s * dt_s;
        let n = step.norm();
        if n > max && n > 0.0 {
            step * (max / n)
        } else {
            step
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.002;

    fn on() -> PassivityConfig {
        PassivityConfig {
            enabled: true,
            ..PassivityConfig::default()
        }
    }

    fn inp(commanded_m: Vector3<f64>, arm_m: Vector3<f64>, k: f64, e: f64) -> PortInput {
        PortInput {
            commanded_m,
            arm_m,
            coupling_n_per_m: k,
            master_input_j: e,
        }
    }

    fn x(v: f64) -> Vector3<f64> {
        Vector3::new(v, 0.0, 0.0)
    }

    fn started(arm: f64) -> SlavePort {
        let mut p = SlavePort::default();
        p.step(&on(), &inp(x(arm), x(arm), 100.0, 0.0), DT, true);
        p
    }

    /// A first-order servo: the arm goes `gain` of the way to its target each tick.
    fn servo(arm: f64, target: f64, gain: f64) -> f64 {
        arm + gain * (target - arm)
    }

    #[test]
    fn the_held_force_is_accounted_against_the_arms_measured_motion() {
        let cfg = on();
        let mut p = started(0.0);
        // Target 1 cm ahead of the arm: 100 N/m · 0.01 m = 1 N held over the next tick.
        p.step(&cfg, &inp(x(0.01), x(0.0), 100.0, 1.0), DT, true);
        assert_eq!(p.energy(), PortEnergy::ZERO);
        // The arm moved 4 mm along it: 4 mJ out of the channel. Then 1 mm back against the
        // 0.6 N now held (the table pushes it back): 0.6 mJ in.
        p.step(&cfg, &inp(x(0.01), x(0.004), 100.0, 1.0), DT, true);
        assert!(
            (p.energy().output_j - 4e-3).abs() < 1e-15,
            "{:?}",
            p.energy()
        );
        p.step(&cfg, &inp(x(0.01), x(0.003), 100.0, 1.0), DT, true);
        assert!(
            (p.energy().input_j - 6e-4).abs() < 1e-15,
            "{:?}",
            p.energy()
        );
    }

    #[test]
    fn without_the_masters_input_the_arm_gets_no_more_than_the_credit() {
        let cfg = on();
        let mut p = started(0.0);
        let (mut arm, mut target) = (0.0, 0.0);
        for k in 1..=500 {
            // The command runs away at 5 cm/s; the servo chases the passive target.
            arm = servo(arm, target, 0.3);
            target = p
                .step(&cfg, &inp(x(1e-4 * k as f64), x(arm), 100.0, 0.0), DT, true)
                .x;
        }
        // The credit, and what the prediction missed on top of it: measured 0.16 µJ over;
        // the bound is 1 µJ (without the stretch cut, 300 µJ leak out).
        assert!(
            p.energy().output_j <= cfg.credit_j + 1e-6,
            "{:?}",
            p.energy()
        );
        assert!(arm < 0.01, "the arm went {arm} m on 0.1 mJ");
        assert!((p.drift_m().x - (0.05 - target)).abs() < 1e-12);
        assert!(p.active_steps() > 400);
    }

    #[test]
    fn the_output_follows_the_reported_input_and_the_arm_tracks_what_is_paid() {
        let cfg = on();
        let mut p = started(0.0);
        let (mut arm, mut target) = (0.0, 0.0);
        let mut input = 0.0;
        for k in 1..=1000 {
            // The operator pays 2 µJ a tick: the arm follows a 5 cm/s command as far as that
            // buys, never giving out more than was put in plus the credit.
            input += 2e-6;
            arm = servo(arm, target, 0.3);
            target = p
                .step(
                    &cfg,
                    &inp(x(1e-4 * k as f64), x(arm), 100.0, input),
                    DT,
                    true,
                )
                .x;
            assert!(
                p.energy().output_j <= input + cfg.credit_j + 1e-6,
                "step {k}: {:?} against {input}",
                p.energy()
            );
        }
        assert!(p.energy().output_j > 0.9 * input, "{:?}", p.energy());
    }

    #[test]
    fn the_drift_is_worked_off_when_the_energy_allows() {
        let cfg = on();
        let mut p = started(0.0);
        let (mut arm, mut target) = (0.0, 0.0);
        for k in 1..=50 {
            arm = servo(arm, target, 0.3);
            target = p
                .step(&cfg, &inp(x(1e-3 * k as f64), x(arm), 100.0, 0.0), DT, true)
                .x;
        }
        assert!(p.drift_m().x > 0.04, "{:?}", p.drift_m());
        // The master reports plenty: the target re-joins the command at the speed limit
        // (5 cm/s) down to 2.5 cm, then at 2/s (6 s in all leave 0.025 · e^(−11) m).
        for _ in 0..3000 {
            arm = servo(arm, target, 0.3);
            target = p.step(&cfg, &inp(x(0.05), x(arm), 100.0, 1.0), DT, true).x;
        }
        assert!(p.drift_m().norm() < 1e-6, "{:?}", p.drift_m());
        assert!((target - 0.05).abs() < 1e-6);
    }

    #[test]
    fn without_applying_the_command_is_followed_and_still_accounted() {
        let cfg = on();
        let mut p = started(0.0);
        let t = p.step(&cfg, &inp(x(0.01), x(0.0), 100.0, 0.0), DT, false);
        assert_eq!(t, x(0.01));
        let t = p.step(&cfg, &inp(x(0.02), x(0.005), 100.0, 0.0), DT, false);
        assert_eq!(t, x(0.02));
        // 100 N/m · 0.01 m held while the arm moved 5 mm: 5 mJ out of the channel.
        assert!((p.energy().output_j - 5e-3).abs() < 1e-15);
        assert_eq!(p.drift_m(), Vector3::zeros());
        assert_eq!(p.active_steps(), 0);
    }
}
