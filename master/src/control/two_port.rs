//! The master's port of the two-port passivity controller (see `teleop_protocol::energy`):
//! the device gives the operator no more energy than the slave reported putting into the
//! channel, whatever the delay, the jitter or the losses in between.
//!
//! The one-port observer of [`super::passivity`] keeps the master's port passive on its own:
//! it lets the device give back what the operator put in. That is not enough across a delayed
//! channel: the energy that comes out at the stylus was put in at the *slave's* end, a round
//! trip earlier, and a one-port check can neither see it nor bound it. Here the budget of
//! the device's output is the slave's reported input (`State.energy.input_j`, of the current
//! engagement), so that with the slave's own controller the channel as a whole stays passive
//! (Ryu, Artigas et al.: the time-delay power network).
//!
//! Bookkeeping is exact: the force written at a tick acts, held, during the next tick's
//! motion, so each tick first accounts `−f_{k−1} · Δx_k` (the stylus displacement just
//! measured) into the port's sums. The control is a prediction: the force `f` about to be
//! written would give out `f · v · Δt` over the coming tick at the current velocity; if that
//! exceeds the budget the controller adds the damping `−α v` that removes the excess, within
//! the device's damping ceiling, and if the ceiling bites it scales the force down until the
//! prediction fits (scaling a force down never destabilises a device). A stylus whose motion
//! changes within one millisecond can exceed the prediction by that tick's change (a stylus
//! sliding across the force leaks a little every tick): the budget then goes negative and the
//! controller repays the deficit with damping against the motion (within the ceiling), as a
//! classic TDPA dissipates an observed deficit. The harness measures the true channel
//! energy to show it never goes below zero.
//!
//! The step does a handful of floating-point operations and allocates nothing.

use nalgebra::Vector3;
use teleop_protocol::PortEnergy;

/// One tick of the master's port.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwoPortStep {
    /// Force to write, device axes, N.
    pub force_n: Vector3<f64>,
    /// Damping injected this tick, N·s/m.
    pub damping_n_s_per_m: f64,
    /// Factor the force was scaled by after the damping ceiling (1: none).
    pub force_scale: f64,
    /// Whether the controller changed the force this tick.
    pub active: bool,
}

/// The master's port: its energy sums, the slave's reported input, the force written last.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MasterPort {
    energy: PortEnergy,
    /// The slave's reported input in this engagement, J (the largest seen: the sum only
    /// grows, so an older state arriving late cannot lower the budget).
    peer_input_j: f64,
    /// The force written last tick, device axes, N.
    last_force_n: Vector3<f64>,
}

impl MasterPort {
    /// Forgets the sums and the slave's report (a new engagement, or no force rendered).
    pub fn reset(&mut self) {
        *self = MasterPort::default();
    }

    /// The sums of this engagement.
    pub fn energy(&self) -> PortEnergy {
        self.energy
    }

    /// The slave's reported input in use, J.
    pub fn peer_input_j(&self) -> f64 {
        self.peer_input_j
    }

    /// Takes in the slave's reported input of this engagement, J.
    pub fn observe_peer_input(&mut self, input_j: f64) {
        if input_j.is_finite() && input_j > self.peer_input_j {
            self.peer_input_j = input_j;
        }
    }

    /// Accounts the stylus displacement of the tick just ended, during which last tick's
    /// force acted.
    pub fn account(&mut self, displacement_m: &Vector3<f64>) {
        self.energy.account(-self.last_force_n.dot(displacement_m));
    }

    /// The energy this port may still give out, J.
    pub fn budget_j(&self, credit_j: f64) -> f64 {
        self.energy.budget_j(self.peer_input_j, credit_j)
    }

    /// One tick: `force_n` is the force the renderer wants to write (clamped), `velocity_m_s`
    /// the stylus velocity, `dt_s` the tick, `max_damping_n_s_per_m` what may still be
    /// injected; the result is written, and remembered for the next tick's bookkeeping.
    pub fn step(
        &mut self,
        force_n: &Vector3<f64>,
        velocity_m_s: &Vector3<f64>,
        dt_s: f64,
        credit_j: f64,
        max_damping_n_s_per_m: f64,
    ) -> TwoPortStep {
        let mut force = if force_n.iter().all(|x| x.is_finite()) {
            *force_n
        } else {
            Vector3::zeros()
        };
        let mut alpha = 0.0;
        let mut scale = 1.0;
        let usable = velocity_m_s.iter().all(|x| x.is_finite()) && dt_s.is_finite() && dt_s > 0.0;
        if usable {
            // A deficit (ticks whose motion gave out more than predicted) is repaid: a
            // negative budget asks for damping against the motion until the sums balance.
            let allowed_j = self.budget_j(credit_j);
            let out_j = force.dot(velocity_m_s) * dt_s;
            let v_sq = velocity_m_s.norm_squared();
            if out_j > allowed_j && v_sq > 0.0 {
                alpha = ((out_j - allowed_j) / (v_sq * dt_s)).min(max_damping_n_s_per_m.max(0.0));
                force -= velocity_m_s * alpha;
                let still_j = force.dot(velocity_m_s) * dt_s;
                if still_j > allowed_j {
                    scale = (allowed_j / still_j).clamp(0.0, 1.0);
                    force *= scale;
                }
            }
        }
        self.last_force_n = force;
        TwoPortStep {
            force_n: force,
            damping_n_s_per_m: alpha,
            force_scale: scale,
            active: alpha > 0.0 || scale < 1.0,
        }
    }

    /// Remembers the force another controller wrote (the one-port scheme), for the next
    /// tick's bookkeeping: the sums are kept, and reported, whatever the scheme.
    pub fn record_written(&mut self, force_n: &Vector3<f64>) {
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

    fn x(v: f64) -> Vector3<f64> {
        Vector3::new(v, 0.0, 0.0)
    }

    #[test]
    fn the_bookkeeping_is_the_held_force_over_the_measured_motion() {
        let mut p = MasterPort::default();
        p.observe_peer_input(1.0);
        // Write 1 N along +x; the stylus moves 1 mm with it (the device gives out 1 mJ), then
        // 2 mm back against it (the operator puts in 2 mJ).
        p.step(&x(1.0), &x(0.0), DT, 0.0, 3.0);
        p.account(&x(1e-3));
        assert!((p.energy().output_j - 1e-3).abs() < 1e-15);
        p.step(&x(1.0), &x(0.0), DT, 0.0, 3.0);
        p.account(&x(-2e-3));
        assert!((p.energy().input_j - 2e-3).abs() < 1e-15);
        assert!((p.budget_j(0.0) - (1.0 - 1e-3)).abs() < 1e-15);
    }

    #[test]
    fn without_the_slaves_input_the_device_gives_nothing_out() {
        let mut p = MasterPort::default();
        // A force along the motion: the damping ceiling is not enough, the force is scaled to
        // zero output.
        let s = p.step(&x(2.0), &x(0.1), DT, 0.0, 3.0);
        assert!(s.active);
        assert_eq!(s.damping_n_s_per_m, 3.0);
        assert!(s.force_n.dot(&x(0.1)) <= 1e-15, "{:?}", s.force_n);
        // A force against the motion is the operator's input: untouched.
        let s = p.step(&x(-2.0), &x(0.1), DT, 0.0, 3.0);
        assert!(!s.active);
        assert_eq!(s.force_n, x(-2.0));
    }

    #[test]
    fn the_output_is_bounded_by_the_reported_input_tick_by_tick() {
        let mut p = MasterPort::default();
        p.observe_peer_input(1e-4);
        let mut out = 0.0;
        for _ in 0..200 {
            // The stylus runs along the force at 0.1 m/s: each tick would give out 0.1 mJ.
            let s = p.step(&x(1.0), &x(0.1), DT, 0.0, 3.0);
            let d = x(0.1) * DT;
            out += s.force_n.dot(&d);
            p.account(&d);
            assert!(out <= 1e-4 + 1e-15, "{out}");
        }
        assert!((p.energy().output_j - out).abs() < 1e-15);
        // Once spent, only the damping-limited force (none along the motion) remains.
        assert!(out > 0.99e-4);
    }

    #[test]
    fn an_older_report_never_lowers_the_budget() {
        let mut p = MasterPort::default();
        p.observe_peer_input(0.5);
        p.observe_peer_input(0.25);
        p.observe_peer_input(f64::NAN);
        assert_eq!(p.peer_input_j(), 0.5);
        p.reset();
        assert_eq!(p.peer_input_j(), 0.0);
    }

    #[test]
    fn a_deficit_is_repaid_with_damping_against_the_motion() {
        let mut p = MasterPort::default();
        // The stylus was at rest when 1 N was written (nothing to predict), then moved 1 mm
        // along it: 1 mJ out with no budget, a deficit.
        p.step(&x(1.0), &x(0.0), DT, 0.0, 3.0);
        p.account(&x(1e-3));
        assert!(p.budget_j(0.0) < 0.0);
        // Still moving along the force at 1 m/s: the damping that repays the whole deficit
        // over the coming tick (2 N·s/m: 1 N − 2 N = −1 N against 1 mm) is within the
        // ceiling, and the port takes the energy back in.
        let s = p.step(&x(1.0), &x(1.0), DT, 0.0, 3.0);
        assert!(s.active);
        assert!((s.damping_n_s_per_m - 2.0).abs() < 1e-12);
        assert!((s.force_n.x + 1.0).abs() < 1e-12, "{:?}", s.force_n);
        p.account(&x(1e-3));
        assert!(p.energy().input_j > 0.0);
    }
}
