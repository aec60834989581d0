//! The slave's port of the two-port passivity controller (see `teleop_protocol::energy`):
//! the target moves against the coupling force only as far as this port's pool pays for, and
//! the drift this costs the target is worked off whenever there is energy to spare.
//!
//! The port (admittance type: the controller chooses the motion, knowing the force): the
//! channel ends at the slave in the coupling spring between the target and the arm,
//! `F = κ (x_d − x_arm)`, with `κ` the master's stiffness expressed at this side
//! (`Command.coupling_n_per_m`), and its velocity is the **target's**. Moving the target by
//! `d` against the arm where it was measured gives out `κ (e·d + |d|²/2)` (`e = x_d − x_arm`),
//! exactly, before the target moves: stretching the spring costs, relaxing it (the target
//! coming back toward the arm) earns. The arm, its servo (CLIK with velocity feedforward, the
//! robot's own joint controllers) and whatever it touches are the environment beyond the
//! port: an arm that lags or overshoots changes what the next step costs, never the books.
//! (A port on the arm's measured motion was tried before: the servo keeps the arm moving for
//! several ticks after its target is cut, and the channel leaked 0.35 J at 50 ms.)
//!
//! The coupling's work goes to the environment only while the arm is **held**: far from its
//! target (`held_error_m`) and not moving toward it (`still_speed_m_s`), as an arm pressed
//! into a table is. An arm that follows its target turns that work into its own motion
//! (its servo, its inertia, gravity), not into anything it touches, so free motion costs the
//! channel nothing and the arm tracks the command exactly, at any delay. (Booking the
//! servo's lag as well starved the port in free motion: the target was held back, the arm
//! drifted behind the command for seconds, and the force that followed it kept the stylus
//! creeping.)
//!
//! Each tick:
//!
//! 1. the master's grant (`Command.energy.granted_j`, a monotonic sum) adds what it grew by
//!    to the pool;
//! 2. the target goes toward the command, as far as the pool pays (the larger root of the
//!    cost's quadratic in the step's fraction): a drift left by an earlier step is worked off
//!    as soon as the energy allows, and at once when the command comes back toward the arm
//!    (relaxing the spring costs nothing); the pool never goes below zero;
//! 3. what the port earned itself beyond its reserve is granted to the master, and the pool
//!    leaks with `pool_time_constant_s`, so that energy stored long ago cannot feed an
//!    oscillation.
//!
//! A static push into the table costs the target's first stretch and nothing to hold. The
//! orientation is not part of the port: the Omni renders no torque. The step does a handful
//! of floating-point operations and allocates nothing.

use nalgebra::Vector3;
use teleop_protocol::{EnergyReport, PortEnergy};

/// Settings of the slave's passivity controller (the `[passivity]` table of the slave's
/// file).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PassivityConfig {
    /// Hold the target back when moving it would give out more than the pool holds (default
    /// true, with the master's two-port scheme; a one-port master grants nothing, so turn it
    /// off there). When false the port's energy is still accounted and reported.
    pub enabled: bool,
    /// Energy the pool starts each engagement with, J (default 0: the channel starts empty,
    /// and the master's grants fill it).
    pub credit_j: f64,
    /// Energy this port keeps in its pool before granting what it earned to the master, J
    /// (default 0.02).
    pub reserve_j: f64,
    /// Time constant of the pool's leak, s (default 5; 0: none). Energy the pool holds
    /// unspent is let go at this rate, so that what the channel once stored cannot keep an
    /// oscillation going.
    pub pool_time_constant_s: f64,
    /// Distance of the target from the arm beyond which a still arm is *held* (by what it
    /// touches, or by its own limits), m (default 0.005: more than the servo's lag at rest).
    pub held_error_m: f64,
    /// Speed of the arm toward its target below which it counts as still, m/s (default 0.02).
    pub still_speed_m_s: f64,
}

impl Default for PassivityConfig {
    fn default() -> Self {
        PassivityConfig {
            enabled: true,
            credit_j: 0.0,
            reserve_j: 0.02,
            pool_time_constant_s: 5.0,
            held_error_m: 0.005,
            still_speed_m_s: 0.02,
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
    /// What the master has granted this port in this engagement, J
    /// (`Command.energy.granted_j`).
    pub master_granted_j: f64,
}

/// The slave's port: the passive target, its drift from the command, the pool and the
/// grants, and the energy sums of the current engagement.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SlavePort {
    energy: PortEnergy,
    /// Energy this port may spend on moving the target, J.
    pool_j: f64,
    /// Part of the pool this port earned itself and has not granted, J.
    unshared_j: f64,
    /// Energy granted to the master in this engagement, J.
    granted_j: f64,
    /// Largest grant the master reported in this engagement, J.
    peer_granted_j: f64,
    /// The target the arm tracks (the command, held back by the controller), m.
    target_m: Option<Vector3<f64>>,
    /// The commanded position at the last step, m.
    last_commanded_m: Vector3<f64>,
    /// Steps in which the controller cut the target's motion.
    active_steps: u64,
    /// The arm's position at the last step, m.
    last_arm_m: Option<Vector3<f64>>,
    /// Its velocity, filtered, m/s.
    arm_velocity_m_s: Vector3<f64>,
    /// Whether the arm was held at the last step.
    held: bool,
    /// What the coupling's spring was paid since the arm was last held, J.
    stored_j: f64,
}

impl SlavePort {
    /// Forgets the target, the pool, the grants and the sums (a new engagement).
    pub fn reset(&mut self) {
        self.energy = PortEnergy::ZERO;
        self.pool_j = 0.0;
        self.unshared_j = 0.0;
        self.granted_j = 0.0;
        self.peer_granted_j = 0.0;
        self.target_m = None;
        self.held = false;
        self.stored_j = 0.0;
    }

    /// The target starts again at `target_m` (the offsets were re-captured where the arm is
    /// held, in a press that goes on): the sums, the pool and the grants go on, as the
    /// master's do; the hold's spring, released by the re-capture, is no longer stored.
    pub fn reanchor(&mut self, target_m: Vector3<f64>) {
        self.target_m = Some(target_m);
        self.last_commanded_m = target_m;
        self.last_arm_m = None;
        self.held = false;
        self.stored_j = 0.0;
    }

    /// The sums of this engagement.
    pub fn energy(&self) -> PortEnergy {
        self.energy
    }

    /// The pool, J.
    pub fn pool_j(&self) -> f64 {
        self.pool_j
    }

    /// Energy granted to the master in this engagement, J.
    pub fn granted_j(&self) -> f64 {
        self.granted_j
    }

    /// The sums and the grant as a state carries them.
    pub fn report(&self) -> EnergyReport {
        self.energy.report_with_grant(self.granted_j)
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

    /// Whether the arm was held at the last step (still, short of its target).
    pub fn held(&self) -> bool {
        self.held
    }

    /// One step over `dt_s`; returns the target to track. `apply = false` (joint space,
    /// where the target is the mapped angles, or the controller disabled) accounts the
    /// target's motion and returns the command unchanged.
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
            master_granted_j,
        } = *input;
        if master_granted_j.is_finite() && master_granted_j > self.peer_granted_j {
            self.pool_j += master_granted_j - self.peer_granted_j;
            self.peer_granted_j = master_granted_j;
        }
        // The arm's velocity, from its positions (the port needs only whether it moves
        // toward its target).
        if let Some(prev) = self.last_arm_m {
            if dt_s > 0.0 && dt_s.is_finite() {
                let v = (arm_m - prev) / dt_s;
                let a = dt_s / (dt_s + ARM_VELOCITY_TIME_CONSTANT_S);
                self.arm_velocity_m_s += (v - self.arm_velocity_m_s) * a;
            }
        }
        self.last_arm_m = Some(arm_m);
        let Some(target) = self.target_m else {
            self.target_m = Some(commanded_m);
            self.last_commanded_m = commanded_m;
            self.pool_j += cfg.credit_j.max(0.0);
            return commanded_m;
        };
        let kappa = if coupling_n_per_m.is_finite() {
            coupling_n_per_m.max(0.0)
        } else {
            0.0
        };
        let apply = apply && cfg.enabled;
        // The target goes to the command, as far as the pool pays: a drift left by an
        // earlier step is worked off as soon as the energy allows (and at once when the
        // command comes back toward the arm, which costs nothing).
        let wanted = commanded_m;
        // Moving the target by `λ d` against the spring to the arm, `F = κ (x_d − x_arm)`,
        // gives out `κ (λ e·d + λ² |d|² / 2)` (e = target − arm): quadratic in λ. It goes to
        // what the arm touches only while the arm is held there; an arm that follows its
        // target turns the coupling's work into its own motion, not into the environment.
        let e = target - arm_m;
        let e_norm = e.norm();
        // Held: far from its target and not moving toward it (an arm that moves toward its
        // target, however slowly its limits let it, follows).
        self.held = e_norm > cfg.held_error_m
            && self.arm_velocity_m_s.dot(&(e / e_norm)) < cfg.still_speed_m_s;
        let d = wanted - target;
        let kappa = if self.held { kappa } else { 0.0 };
        let a = 0.5 * kappa * d.norm_squared();
        let b = kappa * e.dot(&d);
        let cost = |l: f64| l * (b + a * l);
        let mut lambda = 1.0;
        // Against the pool floored at zero: the solve below can leave it an ulp under zero,
        // and a free step (cost 0) compared with that was cut to nothing, every tick, for
        // good (the arm stayed 90 mm short of the command after a press with the deadband).
        if apply && cost(1.0) > self.pool_j.max(0.0) {
            // The largest λ in [0, 1] with cost(λ) ≤ pool (cost(0) = 0 ≤ pool ≥ 0).
            let p = self.pool_j.max(0.0);
            let disc = b * b + 4.0 * a * p;
            lambda = if a > 0.0 {
                ((-b + disc.max(0.0).sqrt()) / (2.0 * a)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            self.active_steps += 1;
        }
        let next = target + d * lambda;
        // The spring gives back at most what it was paid while the arm was held: the stretch
        // an arm that still followed made for free is not the channel's to earn.
        if !self.held {
            self.stored_j = 0.0;
        }
        let spent = cost(lambda).max(-self.stored_j);
        self.stored_j = (self.stored_j + spent).max(0.0);
        self.energy.account(-spent);
        // Never below zero: what rounding takes past it is not energy the port holds.
        self.pool_j = (self.pool_j - spent).max(0.0);
        if spent < 0.0 {
            self.unshared_j -= spent;
        } else {
            self.unshared_j = (self.unshared_j - spent).max(0.0);
        }
        let grant = self
            .unshared_j
            .min(self.pool_j - cfg.reserve_j.max(0.0))
            .max(0.0);
        self.pool_j -= grant;
        self.unshared_j -= grant;
        self.granted_j += grant;
        // The pool leaks, as the master's does: energy not spent within about
        // `pool_time_constant_s` is let go, so that it cannot feed an oscillation long after.
        let tau = cfg.pool_time_constant_s;
        if tau > 0.0 && tau.is_finite() && self.pool_j > 0.0 && dt_s.is_finite() && dt_s > 0.0 {
            self.pool_j *= (-dt_s / tau).exp();
            self.unshared_j = self.unshared_j.min(self.pool_j);
        }
        self.target_m = Some(next);
        self.last_commanded_m = commanded_m;
        next
    }
}

/// Time constant of the port's estimate of the arm's velocity, s.
const ARM_VELOCITY_TIME_CONSTANT_S: f64 = 0.01;

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.002;

    /// On, without the leak: the books below are exact.
    fn on() -> PassivityConfig {
        PassivityConfig {
            enabled: true,
            pool_time_constant_s: 0.0,
            reserve_j: 0.002,
            ..PassivityConfig::default()
        }
    }

    fn inp(commanded_m: Vector3<f64>, arm_m: Vector3<f64>, k: f64, granted: f64) -> PortInput {
        PortInput {
            commanded_m,
            arm_m,
            coupling_n_per_m: k,
            master_granted_j: granted,
        }
    }

    fn x(v: f64) -> Vector3<f64> {
        Vector3::new(v, 0.0, 0.0)
    }

    fn started(arm: f64) -> SlavePort {
        // The pool is empty and nothing was granted: the wall tests below start here.
        let mut p = SlavePort::default();
        p.step(&on(), &inp(x(arm), x(arm), 100.0, 0.0), DT, true);
        p
    }

    #[test]
    fn a_re_anchored_port_keeps_its_books_and_counts_no_grant_twice() {
        let mut p = started(0.0);
        // The master grants 10 mJ over the press; the port spends some on a press.
        press(&mut p, &on(), 0.0, 0.0, 0.0002, 100, 0.01);
        let (energy, pool, granted) = (p.energy(), p.pool_j(), p.granted_j());
        // A dropout; the offsets re-captured 50 mm away, where the arm is held.
        p.reanchor(x(0.05));
        assert_eq!(
            (p.energy(), p.pool_j(), p.granted_j()),
            (energy, pool, granted)
        );
        // The master's sum has not grown: nothing new in the pool; the target starts at
        // the new anchor, with no credit.
        let t = p.step(&on(), &inp(x(0.05), x(0.05), 100.0, 0.01), DT, true);
        assert_eq!(t, x(0.05));
        assert!(p.pool_j() <= pool + 1e-15, "{} > {pool}", p.pool_j());
    }

    /// The solve can leave the pool an ulp under zero (seen after a press with the
    /// deadband); an arm that follows its target must still get the whole command, which
    /// costs nothing. Compared with the unfloored pool, every step was cut to nothing and
    /// the target stayed 90 mm short of the command for good.
    #[test]
    fn a_pool_rounded_under_zero_still_lets_a_free_arm_follow() {
        let mut p = started(0.0);
        p.pool_j = -1e-18;
        let t = p.step(&on(), &inp(x(0.09), x(0.0), 100.0, 0.0), DT, true);
        assert_eq!(t, x(0.09));
        assert_eq!(p.drift_m(), Vector3::zeros());
        assert!(p.pool_j() >= 0.0);
    }

    /// A first-order servo: the arm goes `gain` of the way to its target each tick.
    fn servo(arm: f64, target: f64, gain: f64) -> f64 {
        arm + gain * (target - arm)
    }

    /// Steps the port with the arm fixed at `arm` (pressed against a wall) and the command
    /// ramping from `from` by `step` per tick, `n` ticks, with the grant `granted`; returns
    /// the last target.
    fn press(
        p: &mut SlavePort,
        cfg: &PassivityConfig,
        arm: f64,
        from: f64,
        step: f64,
        n: u32,
        granted: f64,
    ) -> f64 {
        let mut t = 0.0;
        for k in 1..=n {
            t = p
                .step(
                    cfg,
                    &inp(x(from + step * k as f64), x(arm), 100.0, granted),
                    DT,
                    true,
                )
                .x;
        }
        t
    }

    #[test]
    fn a_held_arm_is_pressed_only_as_far_as_the_grant_pays() {
        let cfg = on();
        let mut p = started(0.0);
        // The arm stands at a wall at 0; the command goes 50 mm past it, nothing granted:
        // the target gets to the held distance (5 mm, free while the arm could still be
        // following) and no further.
        let t0 = press(&mut p, &cfg, 0.0, 0.0, 1e-4, 500, 0.0);
        let t = t0;
        assert!(t <= 0.005 + 1e-4 + 1e-12, "{t}");
        assert!(p.held());
        assert_eq!(p.energy().output_j, 0.0, "{:?}", p.energy());
        assert!(p.active_steps() > 400);
        assert!((p.drift_m().x - (0.05 - t)).abs() < 1e-12);
        // Granted 10 mJ: the target goes on until κ (e·d + d²/2) summed from 5 mm has spent
        // it, κ (e₁² − e₀²) / 2 = 10 mJ → e₁ = sqrt(2 · 10 mJ / κ + e₀²) ≈ 15 mm.
        let t = press(&mut p, &cfg, 0.0, 0.05, 0.0, 10, 0.01);
        assert!((t - (0.0002f64 + t0 * t0).sqrt()).abs() < 1e-9, "{t}");
        assert!(
            (p.energy().output_j - 0.01).abs() < 1e-12,
            "{:?}",
            p.energy()
        );
        assert!(p.pool_j().abs() < 1e-12);
    }

    #[test]
    fn an_arm_that_follows_its_target_is_not_held_and_costs_nothing() {
        let cfg = on();
        let mut p = started(0.0);
        let (mut arm, mut target) = (0.0, 0.0);
        for k in 1..=500 {
            // The command runs away at 5 cm/s and the servo follows: the target is the
            // command, whatever was granted (nothing).
            arm = servo(arm, target, 0.3);
            let c = 1e-4 * k as f64;
            target = p.step(&cfg, &inp(x(c), x(arm), 100.0, 0.0), DT, true).x;
            assert_eq!(target, c, "step {k}");
        }
        assert!(!p.held());
        assert_eq!(p.energy().output_j, 0.0, "{:?}", p.energy());
        assert_eq!(p.drift_m(), Vector3::zeros());
        assert_eq!(p.active_steps(), 0);
    }

    #[test]
    fn what_the_port_earns_beyond_its_reserve_is_granted_back_and_a_drift_goes_at_once() {
        let cfg = on();
        let mut p = started(0.0);
        // Granted 20 mJ and pressed 20 mm past the wall; then the command comes back to the
        // arm: the spring relaxes, what it gives back beyond the 2 mJ reserve goes to the
        // master, and nothing is left of the drift.
        press(&mut p, &cfg, 0.0, 0.0, 1e-4, 300, 0.02);
        let out = p.energy().output_j;
        assert!(out > 0.0);
        let t = press(&mut p, &cfg, 0.0, 0.0, 0.0, 1, 0.02);
        assert_eq!(t, 0.0);
        assert_eq!(p.drift_m(), Vector3::zeros());
        assert!((p.energy().input_j - out).abs() < 1e-12, "{:?}", p.energy());
        assert!((p.pool_j() - cfg.reserve_j).abs() < 1e-12, "{}", p.pool_j());
        assert!((p.granted_j() + p.pool_j() - 0.02).abs() < 1e-12);
    }

    #[test]
    fn the_pool_leaks_at_its_time_constant() {
        let cfg = PassivityConfig {
            reserve_j: f64::INFINITY,
            pool_time_constant_s: 0.5,
            ..on()
        };
        let mut p = started(0.0);
        // Granted 10 mJ with nothing to spend it on: after 0.5 s (250 ticks) e⁻¹ is left.
        for _ in 0..250 {
            p.step(&cfg, &inp(x(0.0), x(0.0), 100.0, 0.01), DT, true);
        }
        assert!(
            (p.pool_j() - 0.01 * (-1.0f64).exp()).abs() < 1e-9,
            "{}",
            p.pool_j()
        );
    }

    #[test]
    fn without_applying_the_command_is_followed_and_still_accounted() {
        let cfg = on();
        let mut p = started(0.0);
        // The arm held at a wall at 0: the target follows the command wherever it goes,
        // and what it gives out past the held distance is booked.
        let mut t = 0.0;
        for k in 1..=200 {
            t = p
                .step(
                    &cfg,
                    &inp(x(1e-4 * k as f64), x(0.0), 100.0, 0.0),
                    DT,
                    false,
                )
                .x;
        }
        assert_eq!(t, 0.02);
        assert!(p.energy().output_j > 0.0, "{:?}", p.energy());
        // κ (e₁² − e₀²) / 2 from the held distance (5 mm, 5.1 mm at the first held step) to
        // 20 mm: about 18.7 mJ.
        assert!(
            (p.energy().output_j - 0.0187).abs() < 2e-4,
            "{:?}",
            p.energy()
        );
        assert_eq!(p.drift_m(), Vector3::zeros());
        assert_eq!(p.active_steps(), 0);
    }
}
