//! The master's port of the two-port passivity controller (see `teleop_protocol::energy`):
//! the device gives the operator no more energy than the operator put in plus what the slave
//! granted, whatever the delay, the jitter or the losses in between.
//!
//! The one-port observer of [`super::passivity`] keeps the master's port passive on its own.
//! That is not enough across a delayed channel: the energy that comes out at the stylus may
//! have been put in at the *slave's* end, a round trip earlier, and a one-port check can
//! neither see it nor bound it. Here each end keeps a **pool** and the ends **grant** each
//! other energy from it (cumulative sums in every message): the channel's stored energy is
//! both pools, the energy held in the master's spring and the grants in flight, each of them
//! non-negative, so the channel is passive by construction, not by prediction.
//!
//! The port books the force as a spring of stiffness `k` (a multiple of the force's gradient
//! at the stylus), which is what makes the bookkeeping exact without predicting the hand —
//! for any `k`: the force `f` written at a tick acts, held, during the next tick's motion `Δx`, and
//! `f·Δx = U − U' + k|Δx|²/2` with `U = |f|²/2k` the spring's store and `U'` that of the force
//! carried by the spring to the new position, `g = f − kΔx`. So the store pays for the hand's
//! motion whatever it is, and only two things draw on the pool: the hold's excess
//! `k|Δx|²/2` (the zero-order hold's own activity, known once the motion is measured) and a
//! change of force away from the spring's, `(|f_new|² − |g|²)/2k` (known before writing). The
//! renderer's force follows the spring while the arm's reported position stands still
//! (a contact costs nothing to hold); it changes when the arm moves. If the pool cannot pay,
//! the force moves from `g` toward the renderer's only as far as it can, and a deficit (the
//! hold's excess) shrinks the spring's force until the books are even. The pool keeps the
//! coming tick's predicted hold excess, twice, as a margin.
//!
//! Energy enters the pool from the slave's grants, from the port's own earnings (the arm's
//! motion toward the stylus relaxes the spring: the force falls faster than the spring's),
//! and from a small harvest damping against the stylus's motion, which is what starts the
//! channel: the slave needs energy to move the arm before the arm's motion earns any. What
//! the port earned beyond its reserve it grants to the slave.
//!
//! The step does a handful of floating-point operations and allocates nothing.

use nalgebra::Vector3;
use teleop_protocol::PortEnergy;

/// One tick of the master's port.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoPortStep {
    /// Force to write, device axes, N.
    pub force_n: Vector3<f64>,
    /// Damping the port added against the motion this tick, N·s/m (its harvest damping).
    pub damping_n_s_per_m: f64,
    /// Factor the wanted change of force was scaled by to fit the pool (1: none).
    pub force_scale: f64,
    /// Whether the pool held the force back this tick.
    pub active: bool,
}

/// Fewest N/m the spring of the bookkeeping uses: a lower rendering stiffness would make
/// every change of force dear without making the books any more exact.
pub const MIN_BOOK_STIFFNESS_N_PER_M: f64 = 1.0;

/// What one tick of the master's port works with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PortSettings {
    /// Stiffness of the spring of the bookkeeping, N/m: the rendering's at the stylus times
    /// the configured ratio (the identity below holds for any stiffness; see
    /// `PassivityConfig::book_stiffness_ratio`).
    pub stiffness_n_per_m: f64,
    /// Damping the port adds against the stylus's motion, N·s/m.
    pub harvest_n_s_per_m: f64,
    /// Energy the port keeps before granting what it earned, J.
    pub reserve_j: f64,
    /// Time constant of the pool's leak, s (0 or infinite: none).
    pub pool_time_constant_s: f64,
    /// The device's ceiling, N: the force written never exceeds it, so the device renders
    /// what the books account.
    pub max_force_n: f64,
}

/// The master's port: its exact sums, its pool, the grants both ways, the force written last.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MasterPort {
    energy: PortEnergy,
    /// Energy this port may spend on changes of force, J (the spring's store excluded).
    pool_j: f64,
    /// Part of the pool this port earned itself and has not granted yet, J.
    unshared_j: f64,
    /// This tick's own balance so far (damping in, hold's excess out), J.
    pending_j: f64,
    /// Energy granted to the slave in this engagement, J (only grows).
    granted_j: f64,
    /// Largest grant the slave reported in this engagement, J.
    peer_granted_j: f64,
    /// The force written last tick, device axes, N.
    last_force_n: Vector3<f64>,
    /// The damping part of it, N.
    last_damping_n: Vector3<f64>,
    /// Its spring part, carried by the spring to the stylus's measured position once the
    /// tick's motion is accounted, N.
    spring_n: Vector3<f64>,
    /// Stiffness of the spring of the bookkeeping, N/m (0 until the first step).
    stiffness_n_per_m: f64,
}

impl MasterPort {
    /// Forgets the sums, the pool and the grants (a new engagement, or no force rendered).
    pub fn reset(&mut self) {
        *self = MasterPort::default();
    }

    /// The sums of this engagement.
    pub fn energy(&self) -> PortEnergy {
        self.energy
    }

    /// The slave's reported grant in use, J.
    pub fn peer_input_j(&self) -> f64 {
        self.peer_granted_j
    }

    /// Energy granted to the slave so far in this engagement, J.
    pub fn granted_j(&self) -> f64 {
        self.granted_j
    }

    /// The pool, J.
    pub fn pool_j(&self) -> f64 {
        self.pool_j
    }

    /// Energy stored in the spring of the bookkeeping at the stylus's last known position, J.
    pub fn stored_j(&self) -> f64 {
        if self.stiffness_n_per_m > 0.0 {
            self.spring_n.norm_squared() / (2.0 * self.stiffness_n_per_m)
        } else {
            0.0
        }
    }

    /// Takes in the slave's grant of this engagement, J (a sum: an older, smaller report
    /// changes nothing).
    pub fn observe_peer_input(&mut self, granted_j: f64) {
        if granted_j.is_finite() && granted_j > self.peer_granted_j {
            self.pool_j += granted_j - self.peer_granted_j;
            self.peer_granted_j = granted_j;
        }
    }

    /// Accounts the stylus displacement of the tick just ended, during which last tick's
    /// force acted: the output is exact, and it is the drop of the spring's store plus the
    /// hold's excess `k |Δx|² / 2`, which the pool pays.
    pub fn account(&mut self, displacement_m: &Vector3<f64>) {
        if !displacement_m.iter().all(|x| x.is_finite()) {
            return;
        }
        let spring_n = self.last_force_n - self.last_damping_n;
        self.energy.account(-self.last_force_n.dot(displacement_m));
        let k = self.stiffness_n_per_m;
        self.spring_n = spring_n - displacement_m * k;
        // The spring's part is paid by its store but for the hold's excess; the damping's
        // part goes to the pool as it is (against the motion: into it).
        let hold_excess_j = 0.5 * k * displacement_m.norm_squared();
        let damping_in_j = -self.last_damping_n.dot(displacement_m);
        self.pool_j += damping_in_j - hold_excess_j;
        self.pending_j += damping_in_j - hold_excess_j;
    }

    /// One tick: `force_n` is the force the renderer wants (clamped), `velocity_m_s` the
    /// stylus velocity over the tick `dt_s`; the force returned is written, and remembered
    /// for the next tick's bookkeeping.
    pub fn step(
        &mut self,
        force_n: &Vector3<f64>,
        velocity_m_s: &Vector3<f64>,
        dt_s: f64,
        settings: &PortSettings,
    ) -> TwoPortStep {
        let k = if settings.stiffness_n_per_m.is_finite() {
            settings.stiffness_n_per_m.max(MIN_BOOK_STIFFNESS_N_PER_M)
        } else {
            MIN_BOOK_STIFFNESS_N_PER_M
        };
        if k != self.stiffness_n_per_m {
            // The store of the force held is re-booked at the new stiffness.
            let before = self.spring_n.norm_squared();
            let old_k = self.stiffness_n_per_m;
            let old_store = if old_k > 0.0 {
                before / (2.0 * old_k)
            } else {
                0.0
            };
            self.pool_j += old_store - before / (2.0 * k);
            self.stiffness_n_per_m = k;
        }
        let harvest_n_s_per_m = settings.harvest_n_s_per_m;
        let reserve_j = settings.reserve_j;
        let max_force_n = settings.max_force_n;
        let mut wanted = if force_n.iter().all(|x| x.is_finite()) {
            *force_n
        } else {
            Vector3::zeros()
        };
        let mut alpha = 0.0;
        let mut damping_n = Vector3::zeros();
        if velocity_m_s.iter().all(|x| x.is_finite()) && harvest_n_s_per_m > 0.0 {
            alpha = harvest_n_s_per_m;
            damping_n = -velocity_m_s * alpha;
        }
        if !wanted.iter().all(|x| x.is_finite()) {
            wanted = Vector3::zeros();
        }
        let g = self.spring_n;
        let g_sq = g.norm_squared();
        // What the coming tick's hold will cost at the current velocity, twice over: the
        // pool keeps it, so a hold never overdraws it unless the stylus's motion changes
        // by more than that within one tick.
        let margin_j = if velocity_m_s.iter().all(|x| x.is_finite()) && dt_s.is_finite() {
            (k * dt_s + harvest_n_s_per_m.max(0.0)) * velocity_m_s.norm_squared() * dt_s * dt_s
        } else {
            0.0
        };
        let pool_j = self.pool_j - margin_j;
        // Changing the force from `g` to `f` costs the change of the spring's store.
        let cost = |f: &Vector3<f64>| (f.norm_squared() - g_sq) / (2.0 * k);
        let mut force = wanted;
        let mut scale = 1.0;
        if cost(&force) > pool_j {
            let d = wanted - g;
            if pool_j >= 0.0 {
                // Along the segment from `g` to the wanted force, as far as the pool pays:
                // |g + λ d|² = |g|² + 2 k P, the larger root in [0, 1] (λ = 0 is paid).
                let a = d.norm_squared();
                let b = 2.0 * g.dot(&d);
                let c = -2.0 * k * pool_j;
                let disc = b * b - 4.0 * a * c;
                let lambda = if a > 0.0 && disc >= 0.0 {
                    ((-b + disc.sqrt()) / (2.0 * a)).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                force = g + d * lambda;
                scale = lambda;
            } else {
                // A deficit (the hold's excess): the spring gives up what is missing, the
                // force shrinks toward zero until the pool is even.
                let keep_sq = (g_sq + 2.0 * k * pool_j).max(0.0);
                force = if g_sq > 0.0 {
                    g * (keep_sq / g_sq).sqrt()
                } else {
                    g
                };
                scale = 0.0;
            }
        }
        // The device's ceiling, on the sum: both parts scaled alike (a smaller spring force
        // costs less, so the books stay exact).
        let norm = (force + damping_n).norm();
        if max_force_n >= 0.0 && norm > max_force_n {
            force *= max_force_n / norm;
            damping_n *= max_force_n / norm;
        }
        let spent = cost(&force);
        self.pool_j -= spent;
        // The tick's own balance (damping, hold, change of force) is what it earned.
        self.unshared_j = (self.unshared_j + self.pending_j - spent)
            .min(self.pool_j)
            .max(0.0);
        self.pending_j = 0.0;
        // Grant what this port earned itself beyond its reserve.
        let grant = self
            .unshared_j
            .min(self.pool_j - reserve_j.max(0.0))
            .max(0.0);
        self.pool_j -= grant;
        self.unshared_j -= grant;
        self.granted_j += grant;
        // Beyond the cap the pool lets energy go: dissipated, not kept to be given back.
        // The pool leaks: energy not spent within about `pool_time_constant_s` is let go
        // (dissipated), so that what the channel once stored cannot feed an oscillation long
        // after.
        let tau = settings.pool_time_constant_s;
        if tau > 0.0 && tau.is_finite() && self.pool_j > 0.0 && dt_s.is_finite() && dt_s > 0.0 {
            self.pool_j *= (-dt_s / tau).exp();
            self.unshared_j = self.unshared_j.min(self.pool_j);
        }
        self.last_damping_n = damping_n;
        self.last_force_n = force + damping_n;
        self.spring_n = force;
        TwoPortStep {
            force_n: self.last_force_n,
            damping_n_s_per_m: alpha,
            force_scale: scale,
            active: scale < 1.0,
        }
    }

    /// Remembers the force another controller wrote (the one-port scheme), for the next
    /// tick's bookkeeping: the sums are kept, and reported, whatever the scheme.
    pub fn record_written(&mut self, force_n: &Vector3<f64>) {
        self.last_damping_n = Vector3::zeros();
        self.last_force_n = if force_n.iter().all(|x| x.is_finite()) {
            *force_n
        } else {
            Vector3::zeros()
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;
    const K: f64 = 200.0;

    fn x(v: f64) -> Vector3<f64> {
        Vector3::new(v, 0.0, 0.0)
    }

    fn settings(harvest: f64, reserve: f64) -> PortSettings {
        PortSettings {
            stiffness_n_per_m: K,
            harvest_n_s_per_m: harvest,
            reserve_j: reserve,
            pool_time_constant_s: 0.0,
            max_force_n: 3.0,
        }
    }

    /// The spring's force at stylus position `p` against an anchor at `a`, N.
    fn spring(a: f64, p: f64) -> Vector3<f64> {
        x(K * (a - p))
    }

    #[test]
    fn a_spring_with_a_still_anchor_costs_nothing_whatever_the_hand_does() {
        // The stylus pushed 1 cm into a wall at 0 and wobbled: the force follows the spring,
        // the pool pays only the hold's excess, and the port gives back what was put in.
        let mut p = MasterPort::default();
        let s = settings(0.0, 1.0);
        let mut pos = 0.0;
        let mut excess = 0.0;
        // A grant pays the hold's excess; without one, the spring would give up that much.
        p.observe_peer_input(1e-3);
        p.step(&spring(0.0, pos), &x(0.0), DT, &s);
        for k in 1..=400 {
            let next = -0.01 * (1.0 - (k as f64 * 0.02).cos()) * 0.5;
            p.account(&x(next - pos));
            excess += 0.5 * K * (next - pos).powi(2);
            pos = next;
            let step = p.step(&spring(0.0, pos), &x(0.0), DT, &s);
            assert_eq!(step.force_n, spring(0.0, pos), "tick {k}");
        }
        assert!((1e-3 - p.pool_j() - excess).abs() < 1e-15, "{}", p.pool_j());
        // Books: net input = store + what the pool paid.
        let e = p.energy();
        assert!(
            (e.net_j() + 1e-3 - (p.stored_j() + p.pool_j())).abs() < 1e-12,
            "{e:?}"
        );
    }

    #[test]
    fn a_change_of_force_is_paid_from_the_pool_and_no_further() {
        let mut p = MasterPort::default();
        let s = settings(0.0, 1.0);
        // Empty pool: a force out of nothing on a stylus at rest is refused.
        let step = p.step(&x(1.0), &x(0.0), DT, &s);
        assert_eq!(step.force_n, x(0.0));
        assert!(step.active);
        // Granted 1 mJ: |f|²/2k = 1 mJ buys f = sqrt(2 k · 1e-3) = 0.632 N.
        p.observe_peer_input(1e-3);
        p.account(&x(0.0));
        let step = p.step(&x(1.0), &x(0.0), DT, &s);
        assert!(
            (step.force_n.x - (2.0 * K * 1e-3f64).sqrt()).abs() < 1e-9,
            "{step:?}"
        );
        assert!(p.pool_j().abs() < 1e-15);
        // The hand yields and the stylus runs along the force: the output is what the store
        // held, never more than the grant (plus the hold's excess, which shows as a deficit).
        let mut out = 0.0;
        for _ in 0..50 {
            let f = p.step(&x(1.0), &x(0.0), DT, &s).force_n;
            let d = x(2e-4);
            out += f.dot(&d);
            p.account(&d);
        }
        // Net output: at most the grant and one tick's hold excess (k |Δx|² / 2 = 4 µJ),
        // which the spring repays at the next tick.
        assert!(out <= 1e-3 + 4e-6, "{out}");
        assert!(-p.energy().net_j() <= 1e-3 + 4e-6, "{:?}", p.energy());
    }

    #[test]
    fn the_harvest_damping_fills_the_pool_and_what_is_earned_is_granted() {
        let mut p = MasterPort::default();
        let s = settings(2.0, 1e-4);
        let v = x(0.1);
        // Free motion, no spring: the damping takes 2 N·s/m · (0.1 m/s)² = 20 mW in.
        for _ in 0..1000 {
            let f = p.step(&Vector3::zeros(), &v, DT, &s).force_n;
            assert!((f.x + 0.2).abs() < 1e-12, "{f:?}");
            p.account(&(v * DT));
        }
        let e = p.energy();
        assert!((e.input_j - 0.02).abs() < 1e-9, "{e:?}");
        // Everything beyond the reserve went to the slave, but for the last tick's 20 µJ
        // (accounted after the last step); the books balance.
        assert!(p.granted_j() > 0.019, "{}", p.granted_j());
        assert!(
            p.pool_j() <= 1e-4 + 2e-5 + 1e-12,
            "{} {}",
            p.pool_j(),
            p.granted_j()
        );
        assert!((e.net_j() - (p.stored_j() + p.pool_j() + p.granted_j())).abs() < 1e-12);
    }

    #[test]
    fn the_force_never_exceeds_the_ceiling_nor_a_non_finite_input() {
        let mut p = MasterPort::default();
        p.observe_peer_input(1.0);
        let s = settings(0.5, 0.0);
        let step = p.step(&x(10.0), &x(0.0), DT, &s);
        assert!((step.force_n.norm() - 3.0).abs() < 1e-12, "{step:?}");
        let step = p.step(&x(f64::NAN), &x(0.0), DT, &s);
        assert!(step.force_n.iter().all(|v| v.is_finite()));
        p.observe_peer_input(f64::NAN);
        assert_eq!(p.peer_input_j(), 1.0);
        p.observe_peer_input(0.5);
        assert_eq!(p.peer_input_j(), 1.0);
        p.reset();
        assert_eq!(p.peer_input_j(), 0.0);
        assert_eq!(p.pool_j(), 0.0);
    }
}
