//! The clearance stage of the step: the last change of every target, so that this arm never
//! closes on the robot's other arm (or its own torso and head) below the clearance.
//!
//! Why in the controller and after the limits: the controller's own target must be the one
//! the arm is sent, or CLIK and the tracking monitor would run on a target the arm never
//! got (the monitor would fault an arm the guard holds, and a released guard would let the
//! arm jump to where CLIK had gone meanwhile). Run last, the stage sees each step exactly as
//! it would reach the arm and can only shorten or refuse it.
//!
//! The other arm comes from its own slave process ([`SiblingView`], read by the tick from
//! the sibling's published states). Its view can be missing or old, and the stage never
//! guesses in the arm's favour: with no view yet every step is refused (the arm holds where
//! it is); with a view older than `sibling_max_age_ns` only steps that do not shrink the gap
//! to the arm's last known position pass. The stage never moves this arm to keep the other
//! one out: it only holds or slows its own steps, and moving away always passes.

use teleop_kinematics::baxter::BaxterLengths;
use teleop_protocol::{ClearanceCode, ClearanceReport};

use crate::arm::clearance::{ClearanceAction, ClearanceConfig, ClearanceGuard};
use crate::arm::JOINTS;
use teleop_kinematics::baxter::Side;

/// How far ahead of the sibling's measured joints its target is taken to be, s: its
/// velocity times this stands in for the target its states do not carry (the servo lag of
/// the simulated and the real arm is below it).
pub const SIBLING_LEAD_S: f64 = 0.05;

/// The fastest the sibling's links are taken to move while its state is stale, m/s: Baxter's
/// joint speed limits move its hand at about 1.5 m/s at full reach; 2 m/s covers its
/// elbow and hand with room to spare.
pub const SIBLING_MAX_SPEED_M_S: f64 = 2.0;

/// The settings of the stage (`[clearance]` in the slave's file).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeepClearConfig {
    /// The guard's clearance, slow-down band and body check.
    pub guard: ClearanceConfig,
    /// A sibling view older than this is stale, ns.
    pub sibling_max_age_ns: u64,
}

/// The other arm as this slave last heard of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SiblingView {
    /// Its measured joints, rad.
    pub q_rad: [f64; JOINTS],
    /// Its measured joint velocities, rad/s.
    pub qd_rad_s: [f64; JOINTS],
    /// How old the view is at this step, ns.
    pub age_ns: u64,
}

/// What the stage did at the last step: the reason the operator is told.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ClearanceStatus {
    /// No stage configured.
    #[default]
    Off,
    /// The step passed.
    Free,
    /// Closing within the slow-down band: shortened.
    Slowed,
    /// Closing at the clearance: refused.
    Held,
    /// The sibling's view is stale and a step toward its last position, which it may have
    /// closed meanwhile, was refused.
    SiblingStale,
    /// No view of the sibling yet: every step refused.
    SiblingUnknown,
}

impl ClearanceStatus {
    /// The status as the states carry it.
    pub fn code(self) -> ClearanceCode {
        match self {
            ClearanceStatus::Off => ClearanceCode::Off,
            ClearanceStatus::Free => ClearanceCode::Free,
            ClearanceStatus::Slowed => ClearanceCode::Slowed,
            ClearanceStatus::Held => ClearanceCode::Held,
            ClearanceStatus::SiblingStale => ClearanceCode::SiblingStale,
            ClearanceStatus::SiblingUnknown => ClearanceCode::SiblingUnknown,
        }
    }
}

/// The stage: the guard and what it last did.
#[derive(Debug, Clone)]
pub struct KeepClear {
    guard: ClearanceGuard,
    max_age_ns: u64,
    last_known: Option<[f64; JOINTS]>,
    status: ClearanceStatus,
    gap_m: f64,
    /// The base-frame direction that opens the gap at the last step (zero when unknown).
    away: [f64; 3],
}

impl KeepClear {
    /// The stage of arm `side`.
    pub fn new(side: Side, lengths: BaxterLengths, config: KeepClearConfig) -> Self {
        Self {
            guard: ClearanceGuard::new(side, lengths, config.guard),
            max_age_ns: config.sibling_max_age_ns,
            last_known: None,
            status: ClearanceStatus::Free,
            gap_m: f64::INFINITY,
            away: [0.0; 3],
        }
    }

    /// What the last step did.
    pub fn status(&self) -> ClearanceStatus {
        self.status
    }

    /// The gap at the last target, m (infinite when unknown).
    pub fn gap_m(&self) -> f64 {
        self.gap_m
    }

    /// What the last step did, as the states carry it: the status, the gap, how far into
    /// the slow-down band the arm is (0 at its outer edge, 1 at the clearance) and the
    /// direction that opens the gap. The slave's base frame is the commands' frame up to the
    /// engage offset, a translation, so the direction needs no rotation.
    pub fn report(&self) -> ClearanceReport {
        let config = self.guard.config();
        let closeness = if !self.gap_m.is_finite() {
            0.0
        } else if config.slow_band_m > 0.0 {
            (config.clearance_m + config.slow_band_m - self.gap_m) / config.slow_band_m
        } else if self.gap_m <= config.clearance_m {
            1.0
        } else {
            0.0
        };
        ClearanceReport::new(self.status.code(), self.gap_m, closeness, self.away)
    }

    /// The step `previous_rad → proposed_rad` as it may go to the arm.
    pub fn apply(
        &mut self,
        previous_rad: &[f64; JOINTS],
        proposed_rad: &[f64; JOINTS],
        sibling: Option<&SiblingView>,
    ) -> [f64; JOINTS] {
        let fresh = sibling.filter(|s| s.age_ns <= self.max_age_ns);
        if let Some(s) = sibling {
            self.last_known = Some(s.q_rad);
        }
        if let Some(s) = fresh {
            let lead: [f64; JOINTS] =
                core::array::from_fn(|i| s.q_rad[i] + SIBLING_LEAD_S * s.qd_rad_s[i]);
            let v = self
                .guard
                .check(previous_rad, proposed_rad, &s.q_rad, &lead);
            self.status = match v.action {
                ClearanceAction::Free => ClearanceStatus::Free,
                ClearanceAction::Slowed => ClearanceStatus::Slowed,
                ClearanceAction::Held => ClearanceStatus::Held,
            };
            self.gap_m = v.gap_m;
            self.away = v.away.into();
            return v.target_rad;
        }
        let Some(known) = self.last_known else {
            self.status = ClearanceStatus::SiblingUnknown;
            self.gap_m = f64::INFINITY;
            self.away = [0.0; 3];
            return *previous_rad;
        };
        // Stale: the sibling may have come closer since it was last seen, by at most its
        // top speed times the view's age. A step that keeps the gap to where it was seen
        // beyond the clearance, the slow-down band and that distance passes; otherwise only
        // a step that does not shrink the gap does.
        let others = [known];
        let before_sep = self.guard.separation(previous_rad, &others);
        let after_sep = self.guard.separation(proposed_rad, &others);
        let (before, after) = (before_sep.gap_m, after_sep.gap_m);
        let age_s = sibling.map_or(f64::INFINITY, |s| s.age_ns as f64 * 1e-9);
        let config = self.guard.config();
        let far_m = config.clearance_m + config.slow_band_m + SIBLING_MAX_SPEED_M_S * age_s;
        if after >= before || after >= far_m {
            self.status = ClearanceStatus::Free;
            self.gap_m = after;
            self.away = after_sep.away_from_second().into();
            *proposed_rad
        } else {
            self.status = ClearanceStatus::SiblingStale;
            self.gap_m = before;
            self.away = before_sep.away_from_second().into();
            *previous_rad
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::model::NEUTRAL_Q_RAD;
    use teleop_kinematics::baxter::mirror_joints;

    fn stage() -> KeepClear {
        KeepClear::new(
            Side::Left,
            BaxterLengths::Urdf,
            KeepClearConfig {
                guard: ClearanceConfig::default(),
                sibling_max_age_ns: 100_000_000,
            },
        )
    }

    fn view(q_rad: [f64; JOINTS], age_ns: u64) -> SiblingView {
        SiblingView {
            q_rad,
            qd_rad_s: [0.0; JOINTS],
            age_ns,
        }
    }

    #[test]
    fn no_view_of_the_sibling_holds_every_step() {
        let mut s = stage();
        let mut p = NEUTRAL_Q_RAD;
        p[3] += 0.01;
        assert_eq!(s.apply(&NEUTRAL_Q_RAD, &p, None), NEUTRAL_Q_RAD);
        assert_eq!(s.status(), ClearanceStatus::SiblingUnknown);
    }

    #[test]
    fn a_stale_view_refuses_steps_toward_the_sibling_and_passes_steps_away() {
        let mut s = stage();
        let other = mirror_joints(&NEUTRAL_Q_RAD);
        // Fresh once, then 200 ms old (the bound is 100 ms).
        let _ = s.apply(&NEUTRAL_Q_RAD, &NEUTRAL_Q_RAD, Some(&view(other, 0)));
        let stale = view(other, 200_000_000);
        let mut toward = NEUTRAL_Q_RAD;
        toward[0] -= 0.01; // s0 toward the midline
        assert_eq!(
            s.apply(&NEUTRAL_Q_RAD, &toward, Some(&stale)),
            NEUTRAL_Q_RAD
        );
        assert_eq!(s.status(), ClearanceStatus::SiblingStale);
        let mut away = NEUTRAL_Q_RAD;
        away[0] += 0.01;
        assert_eq!(s.apply(&NEUTRAL_Q_RAD, &away, Some(&stale)), away);
        // And with no view at all after one was seen, the last one stands.
        assert_eq!(s.apply(&NEUTRAL_Q_RAD, &toward, None), NEUTRAL_Q_RAD);
    }

    #[test]
    fn a_briefly_stale_view_far_away_still_passes_steps_toward_it() {
        let mut s = stage();
        let other = mirror_joints(&NEUTRAL_Q_RAD);
        // 120 ms old: the sibling can have come 0.24 m closer; the arms are 0.36 m apart
        // (above 0.05 + 0.05 + 0.24 m).
        let late = view(other, 120_000_000);
        let mut toward = NEUTRAL_Q_RAD;
        toward[0] -= 0.01;
        assert_eq!(s.apply(&NEUTRAL_Q_RAD, &toward, Some(&late)), toward);
        assert_eq!(s.status(), ClearanceStatus::Free);
    }

    #[test]
    fn a_fresh_view_far_away_passes_the_step() {
        let mut s = stage();
        let mut p = NEUTRAL_Q_RAD;
        p[3] += 0.01;
        let other = mirror_joints(&NEUTRAL_Q_RAD);
        assert_eq!(
            s.apply(&NEUTRAL_Q_RAD, &p, Some(&view(other, 1_000_000))),
            p
        );
        assert_eq!(s.status(), ClearanceStatus::Free);
        assert!(s.gap_m() > 0.1, "{}", s.gap_m());
    }

    #[test]
    fn the_report_says_held_how_close_and_which_way_opens_the_gap() {
        // Against the other arm alone (the body is checked the same way).
        let mut s = KeepClear::new(
            Side::Left,
            BaxterLengths::Urdf,
            KeepClearConfig {
                guard: ClearanceConfig {
                    body: false,
                    ..ClearanceConfig::default()
                },
                sibling_max_age_ns: 100_000_000,
            },
        );
        let other = mirror_joints(&NEUTRAL_Q_RAD);
        let mut q = NEUTRAL_Q_RAD;
        // The left shoulder swings in toward the still right arm: the guard slows it ever
        // more as the gap nears the clearance.
        for _ in 0..3000 {
            let mut toward = q;
            toward[0] -= 1e-3;
            q = s.apply(&q, &toward, Some(&view(other, 0)));
        }
        let r = s.report();
        assert!(
            matches!(r.code, ClearanceCode::Slowed | ClearanceCode::Held),
            "{r:?}"
        );
        assert!(r.closeness > 0.8, "{r:?}");
        assert!((f64::from(r.gap_m) - 0.05).abs() < 0.01, "{r:?}");
        // The direction opens the gap: the left arm's links moved 1 cm along it (rigidly)
        // are 1 cm further from the right arm's; 1 cm against it, 1 cm closer.
        use teleop_kinematics::baxter::baxter_arm;
        use teleop_kinematics::capsules::{arm_capsules, closest_pair, BAXTER_LINK_RADII_M};
        let capsules = |side, q: &[f64; JOINTS]| {
            arm_capsules(
                &baxter_arm(side, BaxterLengths::Urdf),
                q,
                &BAXTER_LINK_RADII_M,
            )
        };
        let (mine, theirs) = (capsules(Side::Left, &q), capsules(Side::Right, &other));
        let away = nalgebra::Vector3::from(r.away_f64());
        let gap_moved = |d_m: f64| {
            let moved = mine.map(|mut c| {
                c.a_m += away * d_m;
                c.b_m += away * d_m;
                c
            });
            closest_pair(&moved, &theirs).unwrap().gap_m
        };
        let gap_m = closest_pair(&mine, &theirs).unwrap().gap_m;
        assert!((gap_moved(0.01) - gap_m - 0.01).abs() < 1e-3, "{r:?}");
        assert!((gap_m - gap_moved(-0.01) - 0.01).abs() < 1e-3, "{r:?}");
        let free = stage().report();
        assert_eq!((free.code, free.closeness), (ClearanceCode::Free, 0.0));
    }
}
