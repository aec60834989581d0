//! What the slave's clearance guard did, as the operator is told it (since version 6).
//!
//! On a two-armed robot each arm's slave keeps its arm off the other arm and the robot's
//! body: within a slow-down band above the clearance it shortens the steps that close the
//! gap, at the clearance it refuses them. An arm held that way no longer follows the hand, and
//! without a reason the operator feels only a wall where there is nothing to touch. Every
//! [`crate::State`] therefore carries a [`ClearanceReport`]: the guard's status (the reason),
//! the gap, how far into the band the arm is, and the direction that opens the gap, in the
//! frame of the commands, so that the master can push the stylus that way.
//!
//! Why a closeness fraction rather than the band's width: the master renders the cue from it
//! (zero at the band's outer edge, full at the clearance) without knowing the slave's
//! settings, and a slave can change its clearance without the master following.

use crate::codec::{check_f64, check_symmetric, DecodeError, EncodeError, Reader, Writer};
use serde::{Deserialize, Serialize};

/// The largest gap a report carries, m: beyond it the value is clamped (an arm's reach is
/// about 1.2 m, so no two links of one robot are further apart).
pub const MAX_GAP_M: f64 = 10.0;

/// How far from unit length a non-zero `away` may be (its `f32` rounding is far below).
pub const AWAY_NORM_TOLERANCE: f64 = 1e-3;

/// What the clearance guard did at the state's tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[repr(u8)]
pub enum ClearanceCode {
    /// No guard configured on this arm.
    #[default]
    Off = 0,
    /// The arm moves freely (outside the slow-down band, or moving away).
    Free = 1,
    /// Closing within the slow-down band: the steps are shortened.
    Slowed = 2,
    /// At the clearance: steps that close the gap are refused.
    Held = 3,
    /// The other arm's state is too old: steps toward where it was last seen are refused.
    SiblingStale = 4,
    /// No state of the other arm yet: every step is refused.
    SiblingUnknown = 5,
}

impl ClearanceCode {
    /// Every code, in tag order.
    pub const ALL: [ClearanceCode; 6] = [
        ClearanceCode::Off,
        ClearanceCode::Free,
        ClearanceCode::Slowed,
        ClearanceCode::Held,
        ClearanceCode::SiblingStale,
        ClearanceCode::SiblingUnknown,
    ];

    /// Whether the guard refuses the arm's steps toward the obstacle.
    pub fn holds(self) -> bool {
        matches!(
            self,
            ClearanceCode::Held | ClearanceCode::SiblingStale | ClearanceCode::SiblingUnknown
        )
    }

    /// A short name for logs and status lines.
    pub fn name(self) -> &'static str {
        match self {
            ClearanceCode::Off => "off",
            ClearanceCode::Free => "free",
            ClearanceCode::Slowed => "slowed near the other arm or the body",
            ClearanceCode::Held => "held at the clearance",
            ClearanceCode::SiblingStale => "held: the other arm's state is stale",
            ClearanceCode::SiblingUnknown => "held: no state of the other arm yet",
        }
    }
}

/// The clearance guard's report in a [`crate::State`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ClearanceReport {
    /// What the guard did.
    pub code: ClearanceCode,
    /// The gap between this arm and the nearest of the other arm and the body, surface to
    /// surface, m, at most [`MAX_GAP_M`]; 0 when unknown (`Off`, `SiblingUnknown`).
    pub gap_m: f32,
    /// How far into the slow-down band the arm is: 0 at its outer edge or beyond, 1 at the
    /// clearance or closer.
    pub closeness: f32,
    /// Unit direction, in the frame of the commands, in which the arm's nearest link opens
    /// the gap; zero when not known.
    pub away: [f32; 3],
}

impl ClearanceReport {
    /// No guard.
    pub const OFF: ClearanceReport = ClearanceReport {
        code: ClearanceCode::Off,
        gap_m: 0.0,
        closeness: 0.0,
        away: [0.0; 3],
    };

    /// A report from the guard's values: the gap clamped to `[0, MAX_GAP_M]` (a non-finite
    /// gap reads 0, unknown), the closeness to `[0, 1]`, and `away` kept only when it is a
    /// finite non-zero vector (normalised), zero otherwise.
    pub fn new(code: ClearanceCode, gap_m: f64, closeness: f64, away: [f64; 3]) -> Self {
        let gap_m = if gap_m.is_finite() {
            gap_m.clamp(0.0, MAX_GAP_M)
        } else {
            0.0
        };
        let closeness = if closeness.is_finite() {
            closeness.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let norm = (away[0] * away[0] + away[1] * away[1] + away[2] * away[2]).sqrt();
        let away = if norm.is_finite() && norm > 1e-9 {
            away.map(|x| (x / norm) as f32)
        } else {
            [0.0; 3]
        };
        ClearanceReport {
            code,
            gap_m: gap_m as f32,
            closeness: closeness as f32,
            away,
        }
    }

    /// `away` widened.
    pub fn away_f64(&self) -> [f64; 3] {
        self.away.map(f64::from)
    }
}

fn check(c: &ClearanceReport) -> Result<(), crate::codec::ValueError> {
    check_f64(
        "State.clearance.gap_m",
        None,
        f64::from(c.gap_m),
        0.0,
        MAX_GAP_M,
    )?;
    check_f64(
        "State.clearance.closeness",
        None,
        f64::from(c.closeness),
        0.0,
        1.0,
    )?;
    check_symmetric("State.clearance.away", &c.away, 1.0 + AWAY_NORM_TOLERANCE)?;
    let a = c.away.map(f64::from);
    let norm = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    if norm != 0.0 {
        check_f64(
            "State.clearance.away",
            None,
            norm,
            1.0 - AWAY_NORM_TOLERANCE,
            1.0 + AWAY_NORM_TOLERANCE,
        )?;
    }
    Ok(())
}

/// Writes the report: `code` tag, `gap_m`, `closeness` f32, `away` 3×f32.
pub(crate) fn write_clearance(w: &mut Writer<'_>, c: &ClearanceReport) -> Result<(), EncodeError> {
    check(c)?;
    w.varint("State.clearance.code", c.code as u64)?;
    w.f32("State.clearance.gap_m", c.gap_m)?;
    w.f32("State.clearance.closeness", c.closeness)?;
    w.f32s("State.clearance.away", &c.away)
}

/// Reads the report and checks it as [`write_clearance`] does.
pub(crate) fn read_clearance(r: &mut Reader<'_>) -> Result<ClearanceReport, DecodeError> {
    let tag = r.tag("State.clearance.code")?;
    let code = usize::try_from(tag)
        .ok()
        .and_then(|i| ClearanceCode::ALL.get(i).copied())
        .ok_or(DecodeError::UnknownTag {
            field: "State.clearance.code",
            tag,
        })?;
    let c = ClearanceReport {
        code,
        gap_m: r.f32("State.clearance.gap_m", None)?,
        closeness: r.f32("State.clearance.closeness", None)?,
        away: r.f32s::<3>("State.clearance.away")?,
    };
    check(&c)?;
    Ok(c)
}

/// Bytes the report takes at most: a one-byte tag and five `f32`.
pub(crate) const CLEARANCE_MAX_LEN: usize = 1 + 5 * 4;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_is_clamped_and_its_direction_normalised() {
        let r = ClearanceReport::new(ClearanceCode::Held, 25.0, 1.7, [0.0, 3.0, 4.0]);
        assert_eq!((r.gap_m, r.closeness), (MAX_GAP_M as f32, 1.0));
        assert_eq!(r.away, [0.0, 0.6, 0.8]);
        let unknown = ClearanceReport::new(
            ClearanceCode::SiblingUnknown,
            f64::INFINITY,
            f64::NAN,
            [f64::NAN, 0.0, 0.0],
        );
        assert_eq!((unknown.gap_m, unknown.closeness), (0.0, 0.0));
        assert_eq!(unknown.away, [0.0; 3]);
        assert!(check(&r).is_ok() && check(&unknown).is_ok());
    }

    #[test]
    fn a_direction_that_is_not_unit_is_refused_by_name() {
        let r = ClearanceReport {
            away: [0.5, 0.0, 0.0],
            ..ClearanceReport::new(ClearanceCode::Slowed, 0.08, 0.4, [1.0, 0.0, 0.0])
        };
        let e = check(&r).unwrap_err();
        assert!(format!("{e}").contains("State.clearance.away"), "{e}");
    }

    #[test]
    fn the_codes_that_hold_are_the_refusing_ones() {
        let holding: Vec<_> = ClearanceCode::ALL
            .iter()
            .filter(|c| c.holds())
            .copied()
            .collect();
        assert_eq!(
            holding,
            [
                ClearanceCode::Held,
                ClearanceCode::SiblingStale,
                ClearanceCode::SiblingUnknown
            ]
        );
    }
}
