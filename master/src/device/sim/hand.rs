//! The operator's hand: a mass-spring-damper that pulls the stylus toward where the operator
//! wants it, while the rendered force pushes back.
//!
//! `m ẍ = k (x_target − x) + b (ẋ_target − ẋ) + f_rendered + f_tremor`
//!
//! A constant rendered force `f` therefore deflects the stylus by `f / k` at rest, which is
//! what makes force feedback visible in simulation: a stiff environment on the slave side
//! pushes the operator's hand back, and a badly damped delayed loop shows up as oscillation.
//! Integration is semi-implicit Euler on a fixed substep, so the result depends only on the
//! sequence of times it is advanced to.

use nalgebra::{Point3, Vector3};

/// Physical parameters of the hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandParams {
    /// Effective mass of hand and stylus, kg.
    pub mass_kg: f64,
    /// Grip stiffness toward the intended position, N/m.
    pub stiffness_n_per_m: f64,
    /// Damping toward the intended velocity, N·s/m.
    pub damping_n_s_per_m: f64,
}

impl Default for HandParams {
    /// A relaxed grip: 0.3 kg, 300 N/m, 12 N·s/m (damping ratio ≈ 0.63). 1 N of feedback
    /// deflects the stylus by 3.3 mm.
    fn default() -> Self {
        HandParams {
            mass_kg: 0.3,
            stiffness_n_per_m: 300.0,
            damping_n_s_per_m: 12.0,
        }
    }
}

impl HandParams {
    /// Static deflection under a constant force, m.
    pub fn static_deflection_m(&self, force_n: &Vector3<f64>) -> Vector3<f64> {
        force_n / self.stiffness_n_per_m
    }
}

/// State of the hand-held stylus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandState {
    /// Stylus (wrist-centre) position, m.
    pub position_m: Point3<f64>,
    /// Stylus velocity, m/s.
    pub velocity_m_s: Vector3<f64>,
}

impl HandState {
    /// At rest at `position_m`.
    pub fn at_rest(position_m: Point3<f64>) -> HandState {
        HandState {
            position_m,
            velocity_m_s: Vector3::zeros(),
        }
    }

    /// Advances by `dt_s` under a target position/velocity and an external force.
    pub fn step(
        &mut self,
        params: &HandParams,
        target_m: &Point3<f64>,
        target_velocity_m_s: &Vector3<f64>,
        external_force_n: &Vector3<f64>,
        dt_s: f64,
    ) {
        let spring = (target_m - self.position_m) * params.stiffness_n_per_m;
        let damper = (target_velocity_m_s - self.velocity_m_s) * params.damping_n_s_per_m;
        let accel = (spring + damper + external_force_n) / params.mass_kg;
        self.velocity_m_s += accel * dt_s;
        self.position_m += self.velocity_m_s * dt_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_force_deflects_by_force_over_stiffness() {
        let params = HandParams::default();
        let target = Point3::new(0.1, 0.0, -0.02);
        let mut hand = HandState::at_rest(target);
        let force = Vector3::new(1.0, -0.5, 2.0);
        for _ in 0..20_000 {
            hand.step(&params, &target, &Vector3::zeros(), &force, 1e-4);
        }
        let deflection = hand.position_m - target;
        let expected = params.static_deflection_m(&force);
        assert!(
            (deflection - expected).norm() < 1e-9,
            "{deflection} vs {expected}"
        );
        assert!((expected.x - 1.0 / 300.0).abs() < 1e-15);
    }
}
