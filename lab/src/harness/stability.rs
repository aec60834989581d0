//! Delay stability of the force feedback, measured on a `move-hold` run: after a quick move
//! the operator's hand holds still; a passive master lets the stylus come to rest, an active
//! one (the delayed spring of plain eq. 10) keeps it oscillating or drifting. The same run
//! gives the price of passivity: the drag the operator felt while moving freely.

use super::{DesiredName, HandScenario, LinkScenario, MoveHold, RunResult, Scenario, StylusSample};
use crate::link_model::Impairment;
use nalgebra::Vector3;

/// What to measure, and the thresholds that decide.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldCriteria {
    /// The stylus is at rest below this speed, m/s.
    pub rest_speed_m_s: f64,
    /// Length of the window at the end of the hold over which the residual motion is
    /// measured, s.
    pub final_window_s: f64,
    /// Drag is averaged over the move's samples faster than this fraction of its peak speed.
    pub drag_speed_fraction: f64,
}

impl Default for HoldCriteria {
    /// At rest below 5 mm/s; residual motion over the last second; drag above half the peak
    /// speed.
    fn default() -> Self {
        Self {
            rest_speed_m_s: 0.005,
            final_window_s: 1.0,
            drag_speed_fraction: 0.5,
        }
    }
}

/// How the stylus behaved once the hand held still.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct HoldReport {
    /// When the hand stopped, s (run time).
    pub hold_start_s: f64,
    /// Time from the hand stopping until the stylus speed stays below the rest speed for
    /// the rest of the run, s (`None`: still moving at the end).
    pub settling_time_s: Option<f64>,
    /// The rest speed used, m/s.
    pub rest_speed_m_s: f64,
    /// Largest stylus speed in the final window, m/s.
    pub final_peak_speed_m_s: f64,
    /// Largest distance of the stylus from its mean position in the final window, m
    /// (oscillation amplitude or drift).
    pub final_excursion_m: f64,
    /// Largest stylus speed during the hold, m/s.
    pub hold_peak_speed_m_s: f64,
    /// Largest force on the stylus in the final window, N.
    pub final_peak_force_n: f64,
    /// The observer's energy at the end, J.
    pub final_observed_energy_j: f64,
    /// The lowest observer energy during the hold, J.
    pub min_observed_energy_j: f64,
    /// The exact port energy at the end, J.
    pub final_port_energy_j: f64,
    /// The lowest exact port energy during the hold, J.
    pub min_port_energy_j: f64,
    /// Largest damping the passivity controller injected during the run, N·s/m.
    pub max_injected_damping_n_s_per_m: f64,
    /// Fraction of engaged ticks in which it injected damping.
    pub passivity_active_fraction: f64,
}

/// The drag felt while moving the stylus in free space.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct DragReport {
    /// Peak stylus speed during the move, m/s.
    pub peak_speed_m_s: f64,
    /// Mean force component against the motion, over the fast part of the move, N.
    pub mean_drag_n: f64,
    /// Largest force component against the motion during the move, N.
    pub peak_drag_n: f64,
    /// Equivalent viscous drag over the fast part, `Σ −f·v / Σ |v|²`, N·s/m.
    pub drag_n_s_per_m: f64,
}

fn in_window(s: &StylusSample, t0: f64, t1: f64) -> bool {
    s.t_s >= t0 - 1e-9 && s.t_s <= t1 + 1e-9
}

/// Analyses the hold phase of a `move-hold` run.
pub fn hold_report(r: &RunResult, mh: &MoveHold, c: &HoldCriteria) -> HoldReport {
    let hold_start = mh.hold_start_s();
    let end = r.stylus.last().map_or(hold_start, |s| s.t_s);
    let hold: Vec<&StylusSample> = r
        .stylus
        .iter()
        .filter(|s| in_window(s, hold_start, end))
        .collect();
    let last_moving = hold
        .iter()
        .rev()
        .find(|s| s.speed_m_s >= c.rest_speed_m_s)
        .map(|s| s.t_s);
    let settling_time_s = match last_moving {
        None => Some(0.0),
        Some(t) if t < end - 1e-9 => Some(t + 1e-3 - hold_start),
        Some(_) => None,
    };
    let window: Vec<&StylusSample> = hold
        .iter()
        .copied()
        .filter(|s| s.t_s >= end - c.final_window_s)
        .collect();
    let n = window.len().max(1) as f64;
    let mean = window
        .iter()
        .fold(Vector3::zeros(), |a, s| a + Vector3::from(s.position_m))
        / n;
    let engaged = r.stylus.iter().filter(|s| s.engaged).count().max(1);
    let last = r.stylus.last().copied().unwrap_or_default();
    HoldReport {
        hold_start_s: hold_start,
        settling_time_s,
        rest_speed_m_s: c.rest_speed_m_s,
        final_peak_speed_m_s: max_of(&window, |s| s.speed_m_s),
        final_excursion_m: max_of(&window, |s| (Vector3::from(s.position_m) - mean).norm()),
        hold_peak_speed_m_s: max_of(&hold, |s| s.speed_m_s),
        final_peak_force_n: max_of(&window, |s| s.force_n),
        final_observed_energy_j: last.observed_energy_j,
        min_observed_energy_j: min_of(&hold, |s| s.observed_energy_j),
        final_port_energy_j: last.port_energy_j,
        min_port_energy_j: min_of(&hold, |s| s.port_energy_j),
        max_injected_damping_n_s_per_m: r
            .stylus
            .iter()
            .map(|s| s.injected_damping_n_s_per_m)
            .fold(0.0, f64::max),
        passivity_active_fraction: r
            .stylus
            .iter()
            .filter(|s| s.engaged && s.passivity_active)
            .count() as f64
            / engaged as f64,
    }
}

fn max_of(set: &[&StylusSample], f: impl Fn(&StylusSample) -> f64) -> f64 {
    set.iter().map(|s| f(s)).fold(0.0, f64::max)
}

fn min_of(set: &[&StylusSample], f: impl Fn(&StylusSample) -> f64) -> f64 {
    let m = set.iter().map(|s| f(s)).fold(f64::INFINITY, f64::min);
    if m.is_finite() {
        m
    } else {
        0.0
    }
}

/// The drag felt during the move of a `move-hold` run.
pub fn drag_report(r: &RunResult, mh: &MoveHold, c: &HoldCriteria) -> DragReport {
    let moving: Vec<&StylusSample> = r
        .stylus
        .iter()
        .filter(|s| in_window(s, mh.start_s, mh.hold_start_s()))
        .collect();
    let peak_speed = moving.iter().map(|s| s.speed_m_s).fold(0.0, f64::max);
    let against = |s: &StylusSample| {
        let v = Vector3::from(s.velocity_m_s);
        let f = Vector3::from(s.force_vec_n);
        if v.norm() > 0.0 {
            -f.dot(&v) / v.norm()
        } else {
            0.0
        }
    };
    let fast: Vec<&StylusSample> = moving
        .iter()
        .copied()
        .filter(|s| s.speed_m_s >= c.drag_speed_fraction * peak_speed && peak_speed > 0.0)
        .collect();
    let (mut work, mut v_sq, mut sum) = (0.0, 0.0, 0.0);
    for s in &fast {
        let v = Vector3::from(s.velocity_m_s);
        work += -Vector3::from(s.force_vec_n).dot(&v);
        v_sq += v.norm_squared();
        sum += against(s);
    }
    DragReport {
        peak_speed_m_s: peak_speed,
        mean_drag_n: if fast.is_empty() {
            0.0
        } else {
            sum / fast.len() as f64
        },
        peak_drag_n: moving.iter().map(|s| against(s)).fold(0.0, f64::max),
        drag_n_s_per_m: if v_sq > 0.0 { work / v_sq } else { 0.0 },
    }
}

/// How the master renders force in a stability run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Rendering {
    /// Plain eq. 10: no scheduled damping, no passivity controller (it still observes).
    Plain,
    /// Ours: damping scheduled from the measured RTT and the passivity controller.
    Passive,
    /// Only the RTT-scheduled damping.
    ScheduleOnly,
    /// Only the passivity controller.
    ObserverOnly,
}

impl Rendering {
    /// Every rendering, plain first.
    pub const ALL: [Rendering; 4] = [
        Rendering::Plain,
        Rendering::Passive,
        Rendering::ScheduleOnly,
        Rendering::ObserverOnly,
    ];

    /// Short name.
    pub fn as_str(self) -> &'static str {
        match self {
            Rendering::Plain => "plain eq. 10",
            Rendering::Passive => "ours (RTT damping + observer)",
            Rendering::ScheduleOnly => "RTT damping only",
            Rendering::ObserverOnly => "observer only",
        }
    }

    fn switches(self) -> (bool, bool) {
        match self {
            Rendering::Plain => (false, false),
            Rendering::Passive => (true, true),
            Rendering::ScheduleOnly => (true, false),
            Rendering::ObserverOnly => (false, true),
        }
    }
}

/// The stability scenario: the `move-hold` script with a barely holding hand, the
/// delay-sensitive `current` variant of eq. 10 (the spring to the slave, whose delay the
/// passivity bound `B ≥ 0.2172·K·τ` is about), the physics arm, and `rtt_s` split evenly
/// over both directions. The master never suspends the `echoed` variant here
/// (`echoed_max_rtt_ms = 0`), so that a run with it shows the variant itself.
pub fn hold_scenario(rtt_s: f64, rendering: Rendering) -> Scenario {
    let (damping_schedule, passivity_observer) = rendering.switches();
    let move_hold = MoveHold::default();
    Scenario {
        name: format!(
            "move and hold, {:.0} ms RTT, {}",
            rtt_s * 1e3,
            rendering.as_str()
        ),
        duration_s: move_hold.end_s(),
        script: "move-hold".into(),
        desired: DesiredName::Current,
        echoed_max_rtt_ms: 0.0,
        damping_schedule,
        passivity_observer,
        hand: HandScenario::barely_holding(),
        move_hold,
        link: LinkScenario::symmetric(Impairment::delay(rtt_s / 2.0, 0.0)),
        ..Scenario::default()
    }
}
