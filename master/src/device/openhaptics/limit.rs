//! The last clamp before a force reaches the motors: the device's own limits.
//!
//! The controller already clamps to its configured peak (never above the device's), but the
//! Omni also has a continuous rating well below its peak (about 0.9 N against 3.3 N): held
//! longer than a moment, a peak force heats the motors. The limiter keeps an exponential mean
//! of `|F|²` over a window and allows, each frame, the largest force that keeps that mean at or
//! below the continuous rating, never more than the peak and never less than the continuous
//! rating. A short tap can use the peak; a sustained push settles at the continuous force.
//! The allowance is a continuous function of the mean, so the clamp does not chatter.

use nalgebra::Vector3;

/// Limits of one device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceLimits {
    /// `HD_NOMINAL_MAX_FORCE`, N.
    pub peak_n: f64,
    /// `HD_NOMINAL_MAX_CONTINUOUS_FORCE`, N.
    pub continuous_n: f64,
}

/// Peak and continuous clamp, one call per servo frame. No allocation.
#[derive(Debug, Clone)]
pub struct ForceLimiter {
    limits: ForceLimits,
    decay: f64,
    mean_sq_n2: f64,
}

/// What one frame's clamp did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limited {
    /// Force to write, N.
    pub force_n: Vector3<f64>,
    /// The request was larger than allowed (or not finite) and was reduced.
    pub clamped: bool,
}

impl ForceLimiter {
    /// A limiter for frames `frame_s` apart, averaging over `window_s`. The caller checks
    /// that the limits are positive and `continuous_n <= peak_n`.
    pub fn new(limits: ForceLimits, frame_s: f64, window_s: f64) -> ForceLimiter {
        ForceLimiter {
            limits,
            decay: (-frame_s / window_s).exp(),
            mean_sq_n2: 0.0,
        }
    }

    /// The limits.
    pub fn limits(&self) -> ForceLimits {
        self.limits
    }

    /// The largest force norm allowed this frame, N.
    pub fn allowed_n(&self) -> f64 {
        let c2 = self.limits.continuous_n * self.limits.continuous_n;
        let p2 = self.limits.peak_n * self.limits.peak_n;
        let a = self.decay;
        ((c2 - a * self.mean_sq_n2) / (1.0 - a))
            .clamp(c2, p2)
            .sqrt()
    }

    /// Clamps `force_n` for this frame and accounts for what is written. A non-finite request
    /// becomes zero.
    pub fn limit(&mut self, force_n: &Vector3<f64>) -> Limited {
        let (out, clamped) = if force_n.iter().all(|v| v.is_finite()) {
            let allowed = self.allowed_n();
            let n = force_n.norm();
            if n > allowed {
                (force_n * (allowed / n), true)
            } else {
                (*force_n, false)
            }
        } else {
            (Vector3::zeros(), true)
        };
        self.mean_sq_n2 = self.decay * self.mean_sq_n2 + (1.0 - self.decay) * out.norm_squared();
        Limited {
            force_n: out,
            clamped,
        }
    }

    /// Accounts for a frame written with no force (before calibration, while stopping).
    pub fn idle(&mut self) {
        self.mean_sq_n2 *= self.decay;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: ForceLimits = ForceLimits {
        peak_n: 3.3,
        continuous_n: 0.9,
    };

    #[test]
    fn a_short_push_gets_the_peak_and_a_sustained_one_settles_at_the_continuous_rating() {
        let mut l = ForceLimiter::new(LIMITS, 1e-3, 1.0);
        let ask = Vector3::new(0.0, 10.0, 0.0);
        let first = l.limit(&ask);
        assert!(first.clamped);
        assert!((first.force_n.norm() - 3.3).abs() < 1e-12);
        let mut norms = Vec::new();
        for _ in 0..20_000 {
            norms.push(l.limit(&ask).force_n.norm());
        }
        // Never above the peak, never below the continuous rating, decreasing, and at the
        // end the continuous rating.
        assert!(norms
            .iter()
            .all(|n| (0.9 - 1e-12..=3.3 + 1e-12).contains(n)));
        assert!(norms.windows(2).all(|w| w[1] <= w[0] + 1e-12));
        assert!((norms.last().unwrap() - 0.9).abs() < 1e-6);
        // The direction is kept.
        let f = l.limit(&ask).force_n;
        assert!(f.x == 0.0 && f.z == 0.0 && f.y > 0.0);
    }

    #[test]
    fn forces_within_the_continuous_rating_pass_unchanged_and_rest_restores_the_peak() {
        let mut l = ForceLimiter::new(LIMITS, 1e-3, 0.5);
        let small = Vector3::new(0.3, -0.4, 0.5);
        for _ in 0..5000 {
            let out = l.limit(&small);
            assert!(!out.clamped);
            assert_eq!(out.force_n, small);
        }
        let big = Vector3::new(5.0, 0.0, 0.0);
        for _ in 0..5000 {
            l.limit(&big);
        }
        assert!((l.allowed_n() - 0.9).abs() < 1e-6);
        for _ in 0..10_000 {
            l.idle();
        }
        assert!((l.allowed_n() - 3.3).abs() < 1e-9);
    }

    #[test]
    fn a_non_finite_request_writes_nothing() {
        let mut l = ForceLimiter::new(LIMITS, 1e-3, 1.0);
        let out = l.limit(&Vector3::new(f64::NAN, 0.0, 0.0));
        assert!(out.clamped);
        assert_eq!(out.force_n, Vector3::zeros());
    }
}
