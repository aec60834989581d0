//! The clearance guard: the arm that would close the gap to the robot's other arm (or to its
//! own torso and head) below a configured clearance is slowed, then held; it is never moved
//! to keep the other one out.
//!
//! Why on the robot side and per tick: only the robot side sees both arms at once and every
//! tick, whatever each operator's link does; two operators (or one with two devices) cannot
//! see each other's arm a round trip late and be expected to keep clear. The guard works on
//! joint targets just before they go to the arm, from the capsules of
//! `teleop_kinematics::capsules` (the same DH model the controller moves), so it applies to
//! any controller upstream.
//!
//! The rule, for one arm's step from its previous target to the new one, against the other
//! arm's current position *and* its latest target (whichever is nearer, so that two arms
//! closing in the same tick each see the other's step):
//! - a step that does not shrink the gap passes (moving away is always allowed);
//! - a step that shrinks it is scaled by how much room is left above the clearance, over a
//!   slow-down band: full speed beyond `clearance + band`, zero at the clearance;
//! - a step whose result would still be inside the clearance is refused: the previous target
//!   stays (held);
//! - so is a closing step from within [`HELD_WITHIN_M`] of the clearance. The scaling alone
//!   would let the arm creep ever closer in ever shorter steps and never reach the clearance,
//!   so a still arm would report "slowed" forever where it is, to the operator, held.
//!
//! The verdict carries the gap, which arm link is nearest, and the direction that opens it,
//! so the program can tell the operator why (in the state, and as a force along it).

use nalgebra::Vector3;
use teleop_kinematics::baxter::{baxter_arm, BaxterLengths, Side};
use teleop_kinematics::capsules::{
    arm_capsules, baxter_body, closest_pair, Capsule, Separation, ARM_CAPSULES,
    BAXTER_LINK_RADII_M, FIRST_FREE_LINK,
};
use teleop_kinematics::dh::DhChain;

use super::JOINTS;

/// How near the clearance a closing step is refused rather than slowed, m: there a step is
/// scaled to under 1 % of its length (of the 5 cm band), and the arm is held for all the
/// operator can tell.
pub const HELD_WITHIN_M: f64 = 0.5e-3;

/// Settings of the guard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClearanceConfig {
    /// The gap the guard keeps, surface to surface, m.
    pub clearance_m: f64,
    /// Width above the clearance over which a closing step is slowed, m.
    pub slow_band_m: f64,
    /// Also keep the arm off the robot's torso and head.
    pub body: bool,
}

impl Default for ClearanceConfig {
    /// 5 cm of clearance, slowing over the 5 cm above it, body included.
    fn default() -> Self {
        Self {
            clearance_m: 0.05,
            slow_band_m: 0.05,
            body: true,
        }
    }
}

/// What the guard did to one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClearanceAction {
    /// The step passed unchanged.
    Free,
    /// The step was shortened (closing within the slow-down band).
    Slowed,
    /// The step was refused: the previous target stays.
    Held,
}

/// The guard's verdict for one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClearanceVerdict {
    /// The target to send.
    pub target_rad: [f64; JOINTS],
    /// What was done.
    pub action: ClearanceAction,
    /// The gap at the target sent, m (to the nearer of the other arm and the body).
    pub gap_m: f64,
    /// Unit direction (base frame) in which this arm's nearest link would open the gap.
    pub away: Vector3<f64>,
}

/// The guard of one arm of a two-armed Baxter.
#[derive(Debug, Clone)]
pub struct ClearanceGuard {
    config: ClearanceConfig,
    own: DhChain<JOINTS>,
    other: DhChain<JOINTS>,
    body: [Capsule; 3],
}

impl ClearanceGuard {
    /// The guard of arm `side` (the other arm is the opposite side), on `lengths`.
    pub fn new(side: Side, lengths: BaxterLengths, config: ClearanceConfig) -> Self {
        let other = match side {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        };
        Self {
            config,
            own: baxter_arm(side, lengths),
            other: baxter_arm(other, lengths),
            body: baxter_body(),
        }
    }

    /// The settings.
    pub fn config(&self) -> &ClearanceConfig {
        &self.config
    }

    /// The nearest obstacle of this arm at `q_rad`: the other arm (at each of `other_rad`)
    /// or, when enabled, the body.
    pub fn separation(&self, q_rad: &[f64; JOINTS], other_rad: &[[f64; JOINTS]]) -> Separation {
        let own = arm_capsules(&self.own, q_rad, &BAXTER_LINK_RADII_M);
        let mut best = Separation {
            gap_m: f64::INFINITY,
            on_first_m: Vector3::zeros(),
            on_second_m: Vector3::zeros(),
        };
        for q_other in other_rad {
            let theirs: [Capsule; ARM_CAPSULES] =
                arm_capsules(&self.other, q_other, &BAXTER_LINK_RADII_M);
            if let Some(s) = closest_pair(&own, &theirs) {
                if s.gap_m < best.gap_m {
                    best = s;
                }
            }
        }
        if self.config.body {
            if let Some(s) = closest_pair(&own[FIRST_FREE_LINK..], &self.body) {
                if s.gap_m < best.gap_m {
                    best = s;
                }
            }
        }
        best
    }

    /// Judges this arm's step `previous_rad → proposed_rad` against the other arm at
    /// `other_now_rad` (its measured joints) and `other_target_rad` (its latest target).
    pub fn check(
        &self,
        previous_rad: &[f64; JOINTS],
        proposed_rad: &[f64; JOINTS],
        other_now_rad: &[f64; JOINTS],
        other_target_rad: &[f64; JOINTS],
    ) -> ClearanceVerdict {
        let others = [*other_now_rad, *other_target_rad];
        let before = self.separation(previous_rad, &others);
        let after = self.separation(proposed_rad, &others);
        let verdict = |target_rad, action, s: &Separation| ClearanceVerdict {
            target_rad,
            action,
            gap_m: s.gap_m,
            away: s.away_from_second(),
        };
        if after.gap_m >= before.gap_m
            || after.gap_m >= self.config.clearance_m + self.config.slow_band_m
        {
            return verdict(*proposed_rad, ClearanceAction::Free, &after);
        }
        let room = if self.config.slow_band_m > 0.0 {
            ((before.gap_m - self.config.clearance_m) / self.config.slow_band_m).clamp(0.0, 1.0)
        } else if before.gap_m > self.config.clearance_m {
            1.0
        } else {
            0.0
        };
        if room <= 0.0 || before.gap_m < self.config.clearance_m + HELD_WITHIN_M {
            return verdict(*previous_rad, ClearanceAction::Held, &before);
        }
        let scaled: [f64; JOINTS] =
            core::array::from_fn(|i| previous_rad[i] + room * (proposed_rad[i] - previous_rad[i]));
        let s = self.separation(&scaled, &others);
        if s.gap_m < self.config.clearance_m {
            verdict(*previous_rad, ClearanceAction::Held, &before)
        } else {
            verdict(scaled, ClearanceAction::Slowed, &s)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::model::NEUTRAL_Q_RAD;
    use teleop_kinematics::baxter::mirror_joints;

    fn guards() -> (ClearanceGuard, ClearanceGuard) {
        let c = ClearanceConfig::default();
        (
            ClearanceGuard::new(Side::Left, BaxterLengths::Urdf, c),
            ClearanceGuard::new(Side::Right, BaxterLengths::Urdf, c),
        )
    }

    /// Both arms swing their shoulders in toward each other (s0 toward the midline, 1 mrad
    /// per tick each, as two operators would drive them at each other). Measured: guarded,
    /// the closest they come is 51.3 mm (clearance 50 mm, each held within 0.5 mm of it from
    /// where the other is going; the bound is the clearance minus 1 cm); the same
    /// drive without the guard crosses them (−120 mm, overlapping).
    #[test]
    fn two_arms_driven_at_each_other_keep_the_clearance() {
        let (left, right) = guards();
        let drive = |guarded: bool| {
            let mut ql = NEUTRAL_Q_RAD;
            let mut qr = mirror_joints(&NEUTRAL_Q_RAD);
            let mut min_gap = f64::INFINITY;
            for _ in 0..1500 {
                let mut pl = ql;
                pl[0] -= 1e-3;
                let mut pr = qr;
                pr[0] += 1e-3;
                let (nl, nr) = if guarded {
                    (
                        left.check(&ql, &pl, &qr, &pr).target_rad,
                        right.check(&qr, &pr, &ql, &pl).target_rad,
                    )
                } else {
                    (pl, pr)
                };
                ql = nl;
                qr = nr;
                min_gap = min_gap.min(left.separation(&ql, &[qr]).gap_m);
            }
            min_gap
        };
        let guarded = drive(true);
        let free = drive(false);
        eprintln!("closest: guarded {guarded:.4} m, unguarded {free:.4} m");
        assert!(free < 0.0, "unguarded, the arms should cross: {free}");
        assert!(guarded >= 0.05 - 0.01, "guarded gap {guarded}");
        // And the guard does not hold them far out: they come to within 1 cm of the
        // clearance.
        assert!(guarded < 0.05 + 0.01, "guarded gap {guarded}");
    }

    /// One arm driven at the other, which stands still: it comes to rest held at the
    /// clearance, and says so, instead of creeping closer in ever shorter "slowed" steps.
    #[test]
    fn an_arm_driven_at_the_clearance_comes_to_rest_held() {
        let (left, _) = guards();
        let qr = mirror_joints(&NEUTRAL_Q_RAD);
        let mut ql = NEUTRAL_Q_RAD;
        let mut last = None;
        for _ in 0..3000 {
            let mut pl = ql;
            pl[0] -= 1e-3;
            let v = left.check(&ql, &pl, &qr, &qr);
            ql = v.target_rad;
            last = Some(v);
        }
        let v = last.unwrap();
        let gap_m = left.separation(&ql, &[qr]).gap_m;
        eprintln!(
            "at rest {:.3} mm from the other arm: {:?}",
            gap_m * 1e3,
            v.action
        );
        // Without the hold near the clearance: 50.084 mm, still "slowed" after 3000 steps.
        assert_eq!(v.action, ClearanceAction::Held);
        assert!((0.05..0.05 + HELD_WITHIN_M).contains(&gap_m), "{gap_m}");
    }

    #[test]
    fn moving_away_is_always_allowed_even_inside_the_clearance() {
        let (left, _) = guards();
        // Both shoulders turned in until the arms are 3 cm apart, inside the clearance.
        let mut ql = NEUTRAL_Q_RAD;
        let mut qr = mirror_joints(&ql);
        while left.separation(&ql, &[qr]).gap_m > 0.03 {
            ql[0] -= 1e-3;
            qr = mirror_joints(&ql);
        }
        let inside = left.separation(&ql, &[qr]).gap_m;
        assert!(inside < 0.05, "{inside}");
        let mut away = ql;
        away[0] += 0.01;
        let v = left.check(&ql, &away, &qr, &qr);
        assert_eq!(v.action, ClearanceAction::Free);
        assert_eq!(v.target_rad, away);
        let mut closer = ql;
        closer[0] -= 0.01;
        let v = left.check(&ql, &closer, &qr, &qr);
        assert_eq!(v.action, ClearanceAction::Held);
        assert_eq!(v.target_rad, ql);
    }

    #[test]
    fn free_motion_far_from_everything_passes_unchanged() {
        let (left, _) = guards();
        let qr = mirror_joints(&NEUTRAL_Q_RAD);
        let mut p = NEUTRAL_Q_RAD;
        p[3] += 0.01;
        let v = left.check(&NEUTRAL_Q_RAD, &p, &qr, &qr);
        assert_eq!(v.action, ClearanceAction::Free);
        assert_eq!(v.target_rad, p);
        assert!(v.gap_m > 0.1);
    }
}
