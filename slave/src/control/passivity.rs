//! The slave's port of the two-port passivity controller (see `teleop_protocol::energy`):
//! the target the slave tracks moves no faster, against the coupling force, than the energy
//! the master reported putting in allows; and the drift this costs is worked off whenever
//! there is energy to spare.
//!
//! The port: the channel delivers the commanded motion `Δx_d` of the target, and meets the
//! coupling force the master renders, `κ (x_d − x_arm)` (`κ` is `Command.coupling_n_per_m`:
//! the master's stiffness expressed at this side). Moving the target away from the arm
//! stretches that spring and takes energy out of the channel, `κ (x_d − x_arm) · Δx_d`;
//! moving it toward the arm gives energy back. The arm itself, tracking its target, only
//! ever relaxes the spring: seen from the port it is a damper, so the slave side is passive
//! and the channel is the part to watch.
//!
//! Each tick (an admittance-type passivity controller, Ryu–Artigas):
//!
//! 1. the proposed step is the command's motion plus a drift-compensation step toward the
//!    commanded position (`k_dc · drift · Δt`, at most `max_drift_speed · Δt`): the target
//!    re-joins the command when the energy allows (Artigas et al. 2016's compensation, here
//!    bounded by the same budget);
//! 2. its energy out of the channel is `W = κ e · Δ`, `e = x_d − x_arm`; the budget is the
//!    master's reported input plus a small credit minus what this port has given out;
//! 3. if `W` exceeds the budget, the component of the step along `e` is cut by exactly the
//!    excess, `Δ ← Δ − ((W − budget) / (κ |e|²)) e`: motion across the error and toward the
//!    arm is never cut, so free-space motion, whose spring is the arm's small lag, is hardly
//!    touched;
//! 4. the energy of the final step goes into the port's sums.
//!
//! The orientation is not part of the port: the Omni renders no torque.
//!
//! The step does a handful of floating-point operations and allocates nothing.

use nalgebra::Vector3;
use teleop_protocol::PortEnergy;

/// Settings of the slave's passivity controller (the `[passivity]` table of the slave's
/// file).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PassivityConfig {
    /// Cut the target's step when it would give out more than the master put in (default
    /// true). When false the port's energy is still accounted and reported.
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
            enabled: true,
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
    /// Steps in which the controller cut the target's motion.
    active_steps: u64,
}

impl SlavePort {
    /// Forgets the target and the sums (a new engagement).
    pub fn reset(&mut self) {
        self.energy = PortEnergy::ZERO;
        self.target_m = None;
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
    /// command's own motion and returns it unchanged.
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
            return commanded_m;
        };
        let apply = apply && cfg.enabled;
        let kappa = if coupling_n_per_m.is_finite() {
            coupling_n_per_m.max(0.0)
        } else {
            0.0
        };
        let mut step = if apply {
            commanded_m - self.last_commanded_m + self.compensation(cfg, target, dt_s)
        } else {
            commanded_m - target
        };
        let e = target - arm_m;
        let out_j = kappa * e.dot(&step);
        if apply {
            let allowed_j = self
                .energy
                .budget_j(master_input_j.max(0.0), cfg.credit_j)
                .max(0.0);
            let stiffness = kappa * e.norm_squared();
            if out_j > allowed_j && stiffness > 0.0 {
                step -= e * ((out_j - allowed_j) / stiffness);
                self.active_steps += 1;
            }
        }
        self.energy.account(-kappa * e.dot(&step));
        let target = target + step;
        self.target_m = Some(target);
        self.last_commanded_m = commanded_m;
        target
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
        p.step(
            &PassivityConfig::default(),
            &inp(x(arm), x(arm), 100.0, 0.0),
            DT,
            true,
        );
        p
    }

    #[test]
    fn without_energy_the_target_cannot_stretch_the_spring() {
        let cfg = PassivityConfig {
            credit_j: 0.0,
            ..PassivityConfig::default()
        };
        // The arm stays at 0 (a wall); the command pushes on by 1 mm a step.
        let mut p = started(0.0);
        let mut target = 0.0;
        for k in 1..=100 {
            target = p
                .step(&cfg, &inp(x(1e-3 * k as f64), x(0.0), 100.0, 0.0), DT, true)
                .x;
        }
        // The first step is free (no spring yet); none after it stretches it further.
        assert!(target <= 1e-3 + 1e-12, "target {target}");
        assert!(p.energy().output_j <= 1e-12, "{:?}", p.energy());
        assert!((p.drift_m().x - (0.1 - target)).abs() < 1e-12);
        assert!(p.active_steps() > 90);
    }

    #[test]
    fn the_output_never_exceeds_the_reported_input_plus_the_credit() {
        let cfg = PassivityConfig::default();
        let mut p = started(0.0);
        let mut input = 0.0;
        for k in 1..=500 {
            // The master reports a slowly growing input; the command pushes into a wall.
            input += 2e-6;
            p.step(
                &cfg,
                &inp(x(2e-4 * k as f64), x(0.0), 200.0, input),
                DT,
                true,
            );
            assert!(
                p.energy().output_j <= input + cfg.credit_j + 1e-15,
                "step {k}: {:?} against {input}",
                p.energy()
            );
        }
        // The budget was spent: the target went as deep as it paid for, 1/2 κ d² = E.
        let e = input + cfg.credit_j;
        let d = p.step(&cfg, &inp(x(0.1), x(0.0), 200.0, input), DT, true).x;
        assert!(
            (0.5 * 200.0 * d * d - e).abs() < 0.05 * e,
            "{d} m for {e} J"
        );
    }

    #[test]
    fn motion_toward_the_arm_and_across_the_error_is_never_cut() {
        let cfg = PassivityConfig {
            credit_j: 0.0,
            ..PassivityConfig::default()
        };
        let mut p = started(0.01);
        // Arm at 0, target at 1 cm: moving the target back toward the arm is free (and puts
        // energy into the channel), and so is moving it sideways.
        let t = p.step(
            &cfg,
            &inp(Vector3::new(0.005, 0.003, 0.0), x(0.0), 100.0, 0.0),
            DT,
            true,
        );
        assert_eq!(t, Vector3::new(0.005, 0.003, 0.0));
        assert!(p.energy().input_j > 0.0 && p.energy().output_j == 0.0);
        assert_eq!(p.active_steps(), 0);
    }

    #[test]
    fn the_drift_is_worked_off_when_the_energy_allows() {
        let cfg = PassivityConfig {
            credit_j: 0.0,
            ..PassivityConfig::default()
        };
        let mut p = started(0.0);
        // No energy: pushing 5 cm into a wall leaves the target at the first millimetre.
        for k in 1..=50 {
            p.step(&cfg, &inp(x(1e-3 * k as f64), x(0.0), 100.0, 0.0), DT, true);
        }
        assert!(p.drift_m().x > 0.04);
        // The wall goes (the arm follows the target) and the master reports plenty: the
        // target re-joins the command: at the speed limit (5 cm/s) down to 2.5 cm, then at
        // 2/s (6 s in all leave 0.025 · e^(−11) m).
        let mut target = x(0.0);
        for _ in 0..3000 {
            target = p.step(&cfg, &inp(x(0.05), target, 100.0, 1.0), DT, true);
        }
        assert!(p.drift_m().norm() < 1e-6, "{:?}", p.drift_m());
        assert!((target.x - 0.05).abs() < 1e-6);
    }

    #[test]
    fn without_applying_the_command_is_followed_and_still_accounted() {
        let cfg = PassivityConfig::default();
        let mut p = started(0.0);
        let t = p.step(&cfg, &inp(x(0.01), x(0.0), 100.0, 0.0), DT, false);
        assert_eq!(t, x(0.01));
        let t = p.step(&cfg, &inp(x(0.02), x(0.0), 100.0, 0.0), DT, false);
        assert_eq!(t, x(0.02));
        // κ e·Δ = 100 · 0.01 · 0.01 out of the channel.
        assert!((p.energy().output_j - 0.01).abs() < 1e-15);
        assert_eq!(p.drift_m(), Vector3::zeros());
    }
}
