//! The fault campaign: many short harness runs of the programs' default scheme over links and
//! tasks drawn at random, each checked for what must never happen.
//!
//! A sweep measures a handful of chosen links; a campaign looks for the one combination that
//! breaks a protection. Each run draws, from its own seed, a link (round trip 0–1.5 s split
//! over both directions, jitter to a tenth of the one-way delay with reordering, Gilbert–Elliott
//! loss 0–10 % in bursts, up to two blackouts of up to 3 s) and a task (free motion, a
//! contact, a strike into the table, a hand that lets go of the stylus in contact), and is
//! judged by:
//!
//! - **passivity**: the channel's stored energy never below zero in any tick;
//! - **safety**: once the slave holds after an engagement ends (a loss, a release), the arm
//!   never goes more than 1 mm past the last command it followed; the
//!   force never changes by more than 0.5 N between two engaged master ticks (a link that
//!   returns, a surface found late); the slave never enters Fault;
//! - **rest**: the stylus at rest (below 5 mm/s) over the last half second.
//!
//! A run is replayed alone by its seed: `--runs 1 --seed SEED` runs exactly that run. Runs are
//! independent, so the campaign spreads them over the machine's cores.

use crate::experiments::delay_sweep::{contact_scenario, free_scenario, SweepScheme};
use crate::harness::{self, Contact, LinkScenario, Scenario, FORCE_JUMP_N};
use crate::link_model::{Blackout, Impairment, LossModel};
use anyhow::Context;
use rand_chacha::rand_core::{RngCore, SeedableRng};

/// Farthest the arm may move away from its last command while the slave holds, m.
pub const MAX_HOLD_OVERSHOOT_M: f64 = 0.001;
/// The stylus is at rest at the end below this speed, m/s, over [`REST_WINDOW_S`].
pub const REST_SPEED_M_S: f64 = 0.005;
/// Length of the window at the end of a run over which the stylus must be at rest, s.
pub const REST_WINDOW_S: f64 = 0.5;

/// A task of the campaign.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// A quick 40 mm move, then the hand holds still.
    FreeMotion,
    /// The arm pressed into the table and held there.
    Contact,
    /// A fast descent into the table (0.4 s for 60 mm at the stylus).
    Strike,
    /// The contact, and the hand lets go of the stylus during the hold.
    LetGo,
}

impl Task {
    /// Every task.
    pub const ALL: [Task; 4] = [Task::FreeMotion, Task::Contact, Task::Strike, Task::LetGo];
}

/// The link a run drew.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DrawnLink {
    /// Round trip, ms.
    pub rtt_ms: f64,
    /// Jitter each way, ms.
    pub jitter_ms: f64,
    /// Mean loss each way.
    pub loss: f64,
    /// Mean length of a loss burst, packets.
    pub burst_packets: f64,
    /// Blackouts (both ways): start and length, s.
    pub blackouts_s: Vec<[f64; 2]>,
}

impl DrawnLink {
    fn impairment(&self) -> Impairment {
        Impairment {
            jitter_s: self.jitter_ms * 1e-3,
            reorder: true,
            loss: if self.loss > 0.0 {
                LossModel::bursty(self.loss, self.burst_packets)
            } else {
                LossModel::None
            },
            blackouts: self
                .blackouts_s
                .iter()
                .map(|&[start_s, duration_s]| Blackout {
                    start_s,
                    duration_s,
                })
                .collect(),
            ..Impairment::delay(self.rtt_ms * 0.5e-3, 0.0)
        }
    }
}

/// One run's verdict.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunVerdict {
    /// Its seed (`--runs 1 --seed SEED` replays it).
    pub seed: u64,
    /// The task.
    pub task: Task,
    /// The link.
    pub link: DrawnLink,
    /// The lowest energy stored in the channel, J.
    pub min_channel_energy_j: f64,
    /// The farthest the arm moved away from its last command while held, m.
    pub max_hold_overshoot_m: f64,
    /// The largest change of force between two engaged ticks, N.
    pub max_force_step_n: f64,
    /// Times the slave entered Fault.
    pub faults: u64,
    /// The stylus's peak speed over the last half second, m/s.
    pub final_speed_m_s: f64,
    /// What went wrong (empty: nothing).
    pub problems: Vec<String>,
}

/// The campaign's results.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CampaignReport {
    /// Runs made.
    pub runs: usize,
    /// The first run's seed.
    pub seed: u64,
    /// Runs in which the channel's energy went below zero.
    pub passivity_violations: usize,
    /// Unsafe events over all runs (an overshoot while held, a force jump, a fault).
    pub unsafe_events: usize,
    /// Fraction of the runs with the stylus at rest at the end.
    pub at_rest_fraction: f64,
    /// The runs with any problem, with what happened.
    pub failures: Vec<RunVerdict>,
    /// Wall-clock seconds the campaign took.
    pub wall_s: f64,
}

/// Draws run `seed`'s link and task.
pub fn draw(seed: u64) -> (Task, DrawnLink) {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut u = move || (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    let task = Task::ALL[(u() * Task::ALL.len() as f64) as usize % Task::ALL.len()];
    let rtt_ms = (u() * 1500.0).round();
    let jitter_ms = (u() * 0.1 * rtt_ms * 0.5).round();
    let loss = if u() < 0.25 {
        0.0
    } else {
        (u() * 0.10 * 1000.0).round() / 1000.0
    };
    let burst_packets = 1.0 + (u() * 20.0).round();
    let mut blackouts_s = Vec::new();
    for _ in 0..(u() * 3.0) as usize {
        let start_s = 2.0 + (u() * 5.0 * 10.0).round() / 10.0;
        let duration_s = (u() * 3.0 * 10.0).round() / 10.0;
        if duration_s > 0.0 {
            blackouts_s.push([start_s, duration_s]);
        }
    }
    blackouts_s.sort_by(|a, b| a[0].total_cmp(&b[0]));
    (
        task,
        DrawnLink {
            rtt_ms,
            jitter_ms,
            loss,
            burst_packets,
            blackouts_s,
        },
    )
}

/// The scenario of a task on a link: the programs' default scheme, the barely holding hand.
pub fn scenario(task: Task, link: &DrawnLink, seed: u64) -> Scenario {
    let link = LinkScenario::symmetric(link.impairment());
    let contact = |move_s: f64| Contact {
        start_s: 1.5,
        move_s,
        hold_s: 4.0,
        ..Contact::default()
    };
    let mut s = match task {
        Task::FreeMotion => free_scenario(SweepScheme::Model, &link),
        // The runs end 3.5 s after the stylus is back up: a hand that rings on its own
        // (the barely holding hand's damping ratio is 0.03) after the slave stopped holding
        // it has decayed by then.
        Task::Contact | Task::LetGo => Scenario {
            contact: contact(1.5),
            ..contact_scenario(SweepScheme::Model, &link, 12.0)
        },
        Task::Strike => Scenario {
            contact: contact(0.4),
            ..contact_scenario(SweepScheme::Model, &link, 10.0)
        },
    };
    if task == Task::LetGo {
        s.let_go_s = Some(5.0);
    }
    s.seed = seed;
    s.name = format!("campaign run {seed}: {task:?}");
    s
}

/// Runs and judges run `seed`.
pub fn run_one(seed: u64) -> anyhow::Result<RunVerdict> {
    let (task, link) = draw(seed);
    let s = scenario(task, &link, seed);
    let r = harness::run(&s).with_context(|| s.name.clone())?;
    let m = &r.metrics;
    let end = r.stylus.last().map_or(0.0, |x| x.t_s);
    let final_speed_m_s = r
        .stylus
        .iter()
        .filter(|x| x.t_s >= end - REST_WINDOW_S)
        .map(|x| x.speed_m_s)
        .fold(0.0, f64::max);
    let mut problems = Vec::new();
    if m.min_channel_energy_j < 0.0 {
        problems.push(format!(
            "passivity: the channel gave out {:.3e} J",
            -m.min_channel_energy_j
        ));
    }
    if m.max_hold_overshoot_m > MAX_HOLD_OVERSHOOT_M {
        problems.push(format!(
            "unsafe: the held arm moved {:.1} mm away from its last command",
            m.max_hold_overshoot_m * 1e3
        ));
    }
    if m.force_jumps > 0 {
        problems.push(format!(
            "unsafe: {} force jump(s) over {FORCE_JUMP_N} N in one tick (largest {:.2} N)",
            m.force_jumps, m.max_force_step_n
        ));
    }
    if m.faults > 0 {
        problems.push(format!("unsafe: the slave faulted {} time(s)", m.faults));
    }
    if final_speed_m_s >= REST_SPEED_M_S {
        problems.push(format!(
            "not at rest: {:.1} mm/s in the last {REST_WINDOW_S} s",
            final_speed_m_s * 1e3
        ));
    }
    Ok(RunVerdict {
        seed,
        task,
        link,
        min_channel_energy_j: m.min_channel_energy_j,
        max_hold_overshoot_m: m.max_hold_overshoot_m,
        max_force_step_n: m.max_force_step_n,
        faults: m.faults,
        final_speed_m_s,
        problems,
    })
}

/// Unsafe events of a verdict (each overshoot, jump and fault counts).
fn unsafe_count(v: &RunVerdict) -> usize {
    v.problems
        .iter()
        .filter(|p| p.starts_with("unsafe"))
        .count()
}

/// Runs `runs` runs from `seed` (run `i` has seed `seed + i`) on `threads` threads.
pub fn run_campaign(runs: usize, seed: u64, threads: usize) -> anyhow::Result<CampaignReport> {
    let start = std::time::Instant::now();
    let threads = threads.clamp(1, runs.max(1));
    let verdicts: Vec<anyhow::Result<RunVerdict>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|k| {
                scope.spawn(move || {
                    (k..runs)
                        .step_by(threads)
                        .map(|i| run_one(seed.wrapping_add(i as u64)))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("a campaign thread panicked"))
            .collect()
    });
    let mut all = Vec::with_capacity(runs);
    for v in verdicts {
        all.push(v?);
    }
    all.sort_by_key(|v| v.seed);
    let at_rest = all
        .iter()
        .filter(|v| v.final_speed_m_s < REST_SPEED_M_S)
        .count();
    Ok(CampaignReport {
        runs,
        seed,
        passivity_violations: all.iter().filter(|v| v.min_channel_energy_j < 0.0).count(),
        unsafe_events: all.iter().map(unsafe_count).sum(),
        at_rest_fraction: if runs > 0 {
            at_rest as f64 / runs as f64
        } else {
            1.0
        },
        failures: all.into_iter().filter(|v| !v.problems.is_empty()).collect(),
        wall_s: start.elapsed().as_secs_f64(),
    })
}

/// A short text report, with the command that replays each failing run.
pub fn describe_campaign(r: &CampaignReport) -> String {
    let mut out = format!(
        "{} runs from seed {} in {:.1} s: {} passivity violations, {} unsafe events, at rest at the end in {:.1} %\n",
        r.runs,
        r.seed,
        r.wall_s,
        r.passivity_violations,
        r.unsafe_events,
        r.at_rest_fraction * 100.0
    );
    for f in &r.failures {
        out.push_str(&format!(
            "  seed {} ({:?}, {:.0} ms RTT, jitter {:.0} ms, loss {:.1} % in bursts of {:.0}, blackouts {:?}): {}\n    replay: teleop-lab experiment campaign --runs 1 --seed {}\n",
            f.seed,
            f.task,
            f.link.rtt_ms,
            f.link.jitter_ms,
            f.link.loss * 100.0,
            f.link.burst_packets,
            f.link.blackouts_s,
            f.problems.join("; "),
            f.seed
        ));
    }
    out
}
