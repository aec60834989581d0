//! Time-domain passivity observer and controller at the device port.
//!
//! The delay-scheduled damping of [`super::DampingSchedule`] keeps the delayed spring passive
//! for the round trip it was computed for; it cannot know about a sudden jump of the delay,
//! a stiffness the analysis did not model (a contact on the slave side, the ramp-in of the
//! gain), or a jittery link. The observer measures instead of assuming: every tick it adds
//! up the energy exchanged at the port between the operator's hand and the device, and when
//! the device has given out more than it took in (the master behaved as an energy source),
//! the controller adds just enough viscous damping in that tick to dissipate the excess
//! (Hannaford & Ryu, Ryu–Kwon–Hannaford: the time-domain passivity approach).
//!
//! ## Sign convention
//!
//! `f` is the force the device applies to the stylus (the force written), `v` the stylus
//! velocity. The device delivers power `f·v` to the operator, so the master port *absorbs*
//! `p = −f·v`. The observed energy is what the port absorbed since the last reset,
//!
//! ```text
//! E_k = E_{k−1} − f_k · v_k · Δt_k
//! ```
//!
//! `v_k` is the stylus displacement over the last tick divided by its length (no filter: the
//! sum is then `Σ −f_k · Δx_k`), `f_k` the force written this tick. This is the usual
//! bookkeeping of the approach: the force of a tick is held during the next one, so it
//! assumes the stylus keeps its last velocity for one tick (at 1 kHz against a hand this is
//! a small error; the deterministic harness also integrates the exact port energy to check
//! it). A passive master keeps `E ≥ 0`: a spring gives back at most what was pushed into
//! it, a damper only takes.
//!
//! ## Control law
//!
//! With `f` the force rendered this tick (eq. 10, scheduled damping, gain, clamp), the
//! observer first predicts `W = E_{k−1} − f · v · Δt`. If `W < 0` it adds the damping force
//! `−α v` with `α = −W / (|v|² Δt)`, so that `E_k = 0` exactly, bounded by the device's
//! maximum damping `α ≤ α_max`; if the bound bites, `E_k` stays negative and the next ticks
//! keep dissipating. After the tick, `E` is capped at the largest credit. A force larger than the device's peak after the damping is scaled down
//! in norm, which keeps `E_k ≥ min(E_{k−1}, 0)` (scaling shrinks the delivered energy too).
//! When disabled it still observes (the energy shows how active plain rendering is) but
//! never injects.
//!
//! ## Reset rules
//!
//! While the master renders no force (disengaged or clutched) the observer is reset and
//! reports `E = 0`, `α = 0`, inactive. Each engagement (and each clutch release, which
//! starts a new engage epoch) starts from the small initial credit
//! [`PassivityConfig::initial_energy_j`], as the gain ramps in from zero; energy absorbed
//! during one engagement is never spent in the next one. The credit is capped at
//! [`PassivityConfig::max_stored_energy_j`], so energy the operator spent long ago (pushing
//! against the drag of a fast move) cannot pay for an oscillation much later.
//!
//! The step does a handful of floating-point operations and allocates nothing.

use nalgebra::Vector3;

/// Which passivity controller guards the device's force.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PassivityScheme {
    /// This module's observer at the device port alone, with the RTT-scheduled damping of
    /// [`super::DampingSchedule`]: passive up to the round trips the schedule covers.
    OnePort,
    /// The two-port controller of [`super::two_port`] (pools and grants: each end spends
    /// only what it holds), with the slave's own controller at the other end: the whole
    /// channel passive under any delay, jitter or loss. The default, with the contact model
    /// ([`super::DesiredVariant::Model`]).
    #[default]
    TwoPort,
}

impl PassivityScheme {
    /// The config name.
    pub fn as_str(self) -> &'static str {
        match self {
            PassivityScheme::OnePort => "one-port",
            PassivityScheme::TwoPort => "two-port",
        }
    }
}

/// Settings of the passivity observer/controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PassivityConfig {
    /// Which controller (default [`PassivityScheme::OnePort`]).
    pub scheme: PassivityScheme,
    /// Inject damping when the observed energy goes negative (default true). When false the
    /// energy is still observed and reported, nothing is injected.
    pub enabled: bool,
    /// Largest damping the controller may inject, N·s/m (default 3, the ceiling this project
    /// uses for what the Omni renders stably at 1 kHz; a device that reports
    /// `HD_NOMINAL_MAX_DAMPING` lowers it through [`super::Controller::limit_max_damping`]).
    pub max_damping_n_s_per_m: f64,
    /// Largest energy the observer credits the port with, J (default 0.01). Energy the
    /// operator spends pushing against drag is real, but letting it pay for an oscillation
    /// later only hides one: capping the credit makes the controller act after at most this
    /// much has been given back. Crediting less than was absorbed is conservative (more
    /// damping, never less).
    pub max_stored_energy_j: f64,
    /// Energy credited to the port when it starts rendering, J (default 1e-4). The master
    /// may give back this much before the controller damps, so that the micro-joule
    /// exchanges of a stylus at rest (rounding, encoder noise) do not keep it switching on.
    /// The port stays passive with this much initial storage: the master can never give out
    /// more than the credit plus what it absorbed.
    pub initial_energy_j: f64,
    /// Two-port scheme: damping the master's port adds against the stylus's motion, N·s/m
    /// (default 3, the device's damping ceiling). What it dissipates fills the port's pool, the energy the channel
    /// starts from: it is granted to the slave to move the arm before the arm's motion
    /// earns any.
    pub harvest_damping_n_s_per_m: f64,
    /// Two-port scheme: energy the master's port keeps in its pool before granting what it
    /// earned to the slave, J (default 0.02: a contact of 1.4 N at the stylus's stiffness).
    pub reserve_j: f64,
    /// Two-port scheme: time constant of the pool's leak, s (default 5; 0: none). Energy
    /// the pool holds unspent is let go at this rate, so that what the channel once stored
    /// cannot keep an oscillation going. With the contact model nothing in free space draws
    /// on the pool, so it keeps what the approach harvested until a surface needs it. A
    /// longer leak keeps more of the approach's harvest for a surface found a second late
    /// (60 s: +5 % of force at 1 s of round trip) but also pays a contact the model finds
    /// where an arm lags behind a fast move away from a surface, and the fault campaign's
    /// styluses come to rest less often (94 % against 98 %).
    pub pool_time_constant_s: f64,
    /// Two-port scheme: stiffness of the books' spring over the rendering's, ≥ 1 (default
    /// 4). The books are exact at any stiffness; a stiffer one books less of a held force as
    /// stored (`|f|²/2k`) and charges the pool a larger share of the work the force does
    /// when the hand gives way, so a surface that appears with the stylus already in it
    /// costs the pool what it will do, not all it could. Above 8 the hold's excess
    /// (`k|Δx|²/2` a tick) starts to weigh in free motion.
    pub book_stiffness_ratio: f64,
}

/// Default ceiling of the injected damping, N·s/m.
pub const DEFAULT_MAX_INJECTED_DAMPING_N_S_PER_M: f64 = 3.0;

impl Default for PassivityConfig {
    fn default() -> Self {
        PassivityConfig {
            scheme: PassivityScheme::TwoPort,
            enabled: true,
            max_damping_n_s_per_m: DEFAULT_MAX_INJECTED_DAMPING_N_S_PER_M,
            max_stored_energy_j: 0.01,
            initial_energy_j: 1e-4,
            harvest_damping_n_s_per_m: 3.0,
            reserve_j: 0.02,
            pool_time_constant_s: 5.0,
            book_stiffness_ratio: 4.0,
        }
    }
}

/// One tick of the observer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PassivityStep {
    /// Force to write, device axes, N (the input plus the injected damping, clamped).
    pub force_n: Vector3<f64>,
    /// Energy the port absorbed since the last reset, after this tick, J.
    pub energy_j: f64,
    /// Damping injected this tick, N·s/m.
    pub damping_n_s_per_m: f64,
    /// Whether damping was injected this tick.
    pub active: bool,
}

/// The observer/controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PassivityObserver {
    cfg: PassivityConfig,
    energy_j: f64,
    /// Damping the renderer already applies this tick, N·s/m (the injection's ceiling is
    /// what is left of the maximum).
    scheduled_n_s_per_m: f64,
}

impl PassivityObserver {
    /// An observer holding the initial credit.
    pub fn new(cfg: PassivityConfig) -> PassivityObserver {
        PassivityObserver {
            cfg,
            energy_j: cfg.initial_energy_j,
            scheduled_n_s_per_m: 0.0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &PassivityConfig {
        &self.cfg
    }

    /// The damping the renderer itself applies this tick (the RTT schedule), N·s/m: the
    /// injection is bounded by what is left of the maximum.
    pub fn set_scheduled_damping(&mut self, n_s_per_m: f64) {
        self.scheduled_n_s_per_m = if n_s_per_m.is_finite() {
            n_s_per_m.max(0.0)
        } else {
            0.0
        };
    }

    /// Lowers the injected-damping ceiling to `max_n_s_per_m` (a value the device reports);
    /// ignored unless finite, non-negative and lower than the current one.
    pub fn limit_max_damping(&mut self, max_n_s_per_m: f64) {
        if max_n_s_per_m.is_finite() && max_n_s_per_m >= 0.0 {
            self.cfg.max_damping_n_s_per_m = self.cfg.max_damping_n_s_per_m.min(max_n_s_per_m);
        }
    }

    /// Energy absorbed by the port since the last reset, J.
    pub fn energy_j(&self) -> f64 {
        self.energy_j
    }

    /// Forgets the stored energy and restores the initial credit (no force is rendered, or
    /// a new engagement begins).
    pub fn reset(&mut self) {
        self.energy_j = self.cfg.initial_energy_j;
    }

    /// A tick with no force: resets, and reports zero force, zero energy exchanged, nothing
    /// injected.
    pub fn idle(&mut self) -> PassivityStep {
        self.reset();
        PassivityStep {
            force_n: Vector3::zeros(),
            energy_j: 0.0,
            damping_n_s_per_m: 0.0,
            active: false,
        }
    }

    /// One tick: `force_n` is the force the renderer wants to write (already clamped to
    /// `max_force_n`), `velocity_m_s` the stylus displacement of the last tick over `dt_s`.
    pub fn step(
        &mut self,
        force_n: &Vector3<f64>,
        velocity_m_s: &Vector3<f64>,
        dt_s: f64,
        max_force_n: f64,
    ) -> PassivityStep {
        let finite = force_n
            .iter()
            .chain(velocity_m_s.iter())
            .all(|x| x.is_finite());
        let timed = dt_s.is_finite() && dt_s > 0.0;
        if !(finite && timed) {
            // Nothing moved in a measurable time (first tick) or the input is unusable:
            // the energy is unchanged.
            return PassivityStep {
                force_n: if finite { *force_n } else { Vector3::zeros() },
                energy_j: self.energy_j,
                damping_n_s_per_m: 0.0,
                active: false,
            };
        }
        let predicted_j = self.energy_j - force_n.dot(velocity_m_s) * dt_s;
        let v_sq = velocity_m_s.norm_squared();
        let mut force = *force_n;
        let mut alpha = 0.0;
        if self.cfg.enabled && predicted_j < 0.0 && v_sq > 0.0 {
            // Scheduled plus injected damping never exceeds what the device renders stably.
            let ceiling = (self.cfg.max_damping_n_s_per_m - self.scheduled_n_s_per_m).max(0.0);
            alpha = (-predicted_j / (v_sq * dt_s)).min(ceiling);
            force -= velocity_m_s * alpha;
            let norm = force.norm();
            if norm > max_force_n {
                force *= max_force_n / norm;
            }
        }
        self.energy_j =
            (self.energy_j - force.dot(velocity_m_s) * dt_s).min(self.cfg.max_stored_energy_j);
        PassivityStep {
            force_n: force,
            energy_j: self.energy_j,
            damping_n_s_per_m: alpha,
            active: alpha > 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;
    const MAX_F: f64 = 3.3;

    fn x(v: f64) -> Vector3<f64> {
        Vector3::new(v, 0.0, 0.0)
    }

    /// No initial credit, no cap: the bare bookkeeping.
    fn bare(enabled: bool, max_damping_n_s_per_m: f64) -> PassivityObserver {
        PassivityObserver::new(PassivityConfig {
            scheme: PassivityScheme::OnePort,
            enabled,
            max_damping_n_s_per_m,
            max_stored_energy_j: f64::INFINITY,
            initial_energy_j: 0.0,
            ..PassivityConfig::default()
        })
    }

    #[test]
    fn a_force_against_the_motion_is_absorbed_energy() {
        let mut o = bare(true, 3.0);
        // 1 N against a stylus moving at 0.1 m/s for 1 ms: the port absorbs 1e-4 J.
        let s = o.step(&x(-1.0), &x(0.1), DT, MAX_F);
        assert!((s.energy_j - 1e-4).abs() < 1e-15, "{}", s.energy_j);
        assert!(!s.active);
        assert_eq!(s.damping_n_s_per_m, 0.0);
        assert_eq!(s.force_n, x(-1.0));
        // A perpendicular force does no work; a tick of 2 ms counts twice.
        let s = o.step(&Vector3::new(0.0, 2.0, 0.0), &x(0.1), DT, MAX_F);
        assert!((s.energy_j - 1e-4).abs() < 1e-15);
        let s = o.step(&x(-0.5), &Vector3::new(0.2, 0.3, 0.0), 2.0 * DT, MAX_F);
        assert!((s.energy_j - (1e-4 + 0.5 * 0.2 * 2e-3)).abs() < 1e-15);
        assert_eq!(o.energy_j(), s.energy_j);
    }

    #[test]
    fn observing_only_lets_the_energy_go_negative() {
        let mut o = bare(false, 3.0);
        // 1 N along a motion of 0.2 m/s, three ticks: the device gives 3 × 2e-4 J.
        for k in 1..=3 {
            let s = o.step(&x(1.0), &x(0.2), DT, MAX_F);
            assert!(
                (s.energy_j + k as f64 * 2e-4).abs() < 1e-15,
                "{}",
                s.energy_j
            );
            assert!(!s.active);
            assert_eq!(s.force_n, x(1.0));
        }
    }

    #[test]
    fn damping_is_injected_only_once_the_stored_energy_is_spent() {
        let mut o = bare(true, 20.0);
        // Store 1e-3 J: 1 N against 1 m/s for 1 ms.
        o.step(&x(-1.0), &x(1.0), DT, MAX_F);
        // Then give back 1e-4 J per tick: 1 N along 0.1 m/s. Nine ticks spend 9e-4 J with no
        // damping.
        for _ in 0..9 {
            let s = o.step(&x(1.0), &x(0.1), DT, MAX_F);
            assert!(!s.active, "injected with {} J left", s.energy_j);
            assert_eq!(s.force_n, x(1.0));
        }
        assert!((o.energy_j() - 1e-4).abs() < 1e-12);
        // The tenth spends what is left (to within rounding), the eleventh would go
        // negative: W = −1e-4 J, so α = 1e-4 / (0.1² · 1e-3) = 10 N·s/m, which cancels the
        // force along the motion exactly and leaves E = 0.
        o.step(&x(1.0), &x(0.1), DT, MAX_F);
        let s = o.step(&x(1.0), &x(0.1), DT, MAX_F);
        assert!(s.active);
        assert!(
            (s.damping_n_s_per_m - 10.0).abs() < 1e-6,
            "{}",
            s.damping_n_s_per_m
        );
        assert!(s.force_n.norm() < 1e-6, "{}", s.force_n);
        assert!(s.energy_j.abs() < 1e-15, "{}", s.energy_j);
        // Perpendicular force is left alone: only the component along the motion is damped.
        let s = o.step(&Vector3::new(1.0, 0.5, 0.0), &x(0.1), DT, MAX_F);
        assert!((s.force_n - Vector3::new(0.0, 0.5, 0.0)).norm() < 1e-9);
    }

    #[test]
    fn injected_damping_never_exceeds_the_maximum() {
        let mut o = bare(true, 3.0);
        // From zero energy, 1 N along 0.1 m/s needs α = 10 N·s/m; 3 is allowed: the force
        // becomes 1 − 3 · 0.1 = 0.7 N and the energy −0.7 · 0.1 · 1e-3 = −7e-5 J.
        let s = o.step(&x(1.0), &x(0.1), DT, MAX_F);
        assert!(s.active);
        assert_eq!(s.damping_n_s_per_m, 3.0);
        assert!((s.force_n.x - 0.7).abs() < 1e-12);
        assert!((s.energy_j + 7e-5).abs() < 1e-15, "{}", s.energy_j);
        // Held at rest with a negative balance: nothing to damp, the deficit stays.
        let s = o.step(&x(1.0), &Vector3::zeros(), DT, MAX_F);
        assert!(!s.active);
        assert!((s.energy_j + 7e-5).abs() < 1e-15);
        // A device that reports a lower ceiling lowers it; a higher one does not raise it.
        o.limit_max_damping(1.0);
        o.limit_max_damping(50.0);
        o.limit_max_damping(f64::NAN);
        assert_eq!(o.config().max_damping_n_s_per_m, 1.0);
        let s = o.step(&x(1.0), &x(0.1), DT, MAX_F);
        assert_eq!(s.damping_n_s_per_m, 1.0);
        assert!((s.force_n.x - 0.9).abs() < 1e-12);
    }

    #[test]
    fn the_initial_credit_is_spent_before_damping_and_the_credit_is_capped() {
        let mut o = PassivityObserver::new(PassivityConfig {
            initial_energy_j: 2.5e-4,
            max_stored_energy_j: 5e-4,
            ..PassivityConfig::default()
        });
        assert_eq!(o.energy_j(), 2.5e-4);
        // 1e-4 J per tick along the motion: two ticks are free, the third is damped.
        assert!(!o.step(&x(1.0), &x(0.1), DT, MAX_F).active);
        assert!(!o.step(&x(1.0), &x(0.1), DT, MAX_F).active);
        assert!(o.step(&x(1.0), &x(0.1), DT, MAX_F).active);
        // Absorbing 1e-3 J credits only up to the cap.
        let s = o.step(&x(-1.0), &x(1.0), DT, MAX_F);
        assert_eq!(s.energy_j, 5e-4);
        // A reset restores the initial credit, not zero.
        o.reset();
        assert_eq!(o.energy_j(), 2.5e-4);
    }

    #[test]
    fn idle_reports_nothing_and_forgets_the_energy() {
        let mut o = PassivityObserver::new(PassivityConfig::default());
        o.step(&x(-1.0), &x(1.0), DT, MAX_F);
        assert!(o.energy_j() > PassivityConfig::default().initial_energy_j);
        let idle = o.idle();
        assert_eq!(idle.force_n, Vector3::zeros());
        assert_eq!(idle.energy_j, 0.0);
        assert_eq!(idle.damping_n_s_per_m, 0.0);
        assert!(!idle.active);
        assert_eq!(o.energy_j(), PassivityConfig::default().initial_energy_j);
    }

    #[test]
    fn no_time_or_bad_input_changes_nothing() {
        let mut o = bare(true, 3.0);
        let s = o.step(&x(1.0), &x(0.1), 0.0, MAX_F);
        assert_eq!((s.energy_j, s.active, s.force_n), (0.0, false, x(1.0)));
        let s = o.step(&x(f64::NAN), &x(0.1), DT, MAX_F);
        assert_eq!((s.energy_j, s.force_n), (0.0, Vector3::zeros()));
        let s = o.step(&x(1.0), &x(f64::INFINITY), DT, MAX_F);
        assert_eq!(s.energy_j, 0.0);
    }

    #[test]
    fn scheduled_damping_leaves_only_the_rest_of_the_ceiling() {
        let cfg = PassivityConfig {
            initial_energy_j: 0.0,
            ..PassivityConfig::default()
        };
        let mut o = PassivityObserver::new(cfg);
        o.set_scheduled_damping(cfg.max_damping_n_s_per_m - 0.5);
        // A force pushing along the motion with no stored energy: as much as allowed.
        let v = Vector3::new(0.1, 0.0, 0.0);
        let step = o.step(&Vector3::new(1.0, 0.0, 0.0), &v, 0.001, 10.0);
        assert!((step.damping_n_s_per_m - 0.5).abs() < 1e-12, "{step:?}");
        o.set_scheduled_damping(cfg.max_damping_n_s_per_m + 1.0);
        let step = o.step(&Vector3::new(1.0, 0.0, 0.0), &v, 0.001, 10.0);
        assert_eq!(step.damping_n_s_per_m, 0.0);
    }
}
