//! What `bench wan` measures over: its rates, the emulated paths, and the rows of results it
//! prints and writes as JSON. A leaf: the runner, the references and the report all read
//! these, and it reads none of them.

use crate::link_model::{Blackout, Impairment, LossModel};

/// Commands per second of the master session (its default).
pub(super) const COMMAND_RATE_HZ: f64 = 1000.0;

/// The slave's control (and state) rate in the benchmark.
pub(super) const SLAVE_RATE_HZ: f64 = 1000.0;

/// When the blackout scenario goes dark, s after its proxy starts (session set-up and the
/// probe warm-up come first).
pub(super) const BLACKOUT_START_S: f64 = 3.0;

/// One emulated path.
#[derive(Debug, Clone)]
pub struct WanScenario {
    /// Short name.
    pub name: &'static str,
    /// Impairment each way.
    pub impairment: Impairment,
    /// Also run the contact task over UDP (`super::contact`), through this impairment.
    pub contact: Option<Impairment>,
}

/// The scenarios: loopback; 10 ± 1 ms; 50 ± 5 ms with 1 % loss; 150 ± 20 ms with 3 % bursty
/// loss; a 2 s blackout on a 10 ms path; 500 ± 50 ms (one second of round trip) with 1 %
/// loss; and a trace like DLR's Analog-1 from the ISS (about 800 ms of round trip, jitter,
/// 5 % bursty loss, a 1 s and a 3 s dropout). The last two also run the contact task (the
/// Analog-like one with its dropouts during the press).
pub fn scenarios() -> Vec<WanScenario> {
    vec![
        WanScenario {
            name: "loopback",
            impairment: Impairment::perfect(),
            contact: None,
        },
        WanScenario {
            name: "10±1 ms",
            impairment: Impairment::delay(0.010, 0.001),
            contact: None,
        },
        WanScenario {
            name: "50±5 ms, 1% loss",
            impairment: Impairment {
                loss: LossModel::Random { probability: 0.01 },
                ..Impairment::delay(0.050, 0.005)
            },
            contact: None,
        },
        WanScenario {
            name: "150±20 ms, 3% bursty",
            impairment: Impairment {
                loss: LossModel::bursty(0.03, 4.0),
                ..Impairment::delay(0.150, 0.020)
            },
            contact: None,
        },
        WanScenario {
            name: "2 s blackout",
            impairment: Impairment {
                // 3 s after the proxy starts, once the session is up and probing.
                blackouts: vec![Blackout {
                    start_s: BLACKOUT_START_S,
                    duration_s: 2.0,
                }],
                ..Impairment::delay(0.010, 0.001)
            },
            contact: None,
        },
        WanScenario {
            name: "500±50 ms, 1% loss",
            impairment: Impairment {
                loss: LossModel::Random { probability: 0.01 },
                ..Impairment::delay(0.500, 0.050)
            },
            contact: Some(Impairment {
                loss: LossModel::Random { probability: 0.01 },
                ..Impairment::delay(0.500, 0.050)
            }),
        },
        WanScenario {
            name: "Analog-1-like",
            impairment: Impairment::analog_1_like(BLACKOUT_START_S),
            // The dropouts during the press (8 s and 12 s in, the table reached at about
            // 5 s), as in the delay sweep: one during the descent holds the arm above the
            // table, and the press resumes from there with the stylus already at the bottom
            // of its script, so the arm never reaches the table.
            contact: Some(Impairment::analog_1_like(8.0)),
        },
    ]
}

/// One row of results.
#[derive(Debug, Clone, serde::Serialize)]
pub struct WanRow {
    /// Scenario.
    pub scenario: String,
    /// Transport.
    pub transport: String,
    /// Replies received.
    pub answers: u64,
    /// Loss seen, fraction.
    pub loss_seen: f64,
    /// Loss the model should cause on a round trip, fraction.
    pub loss_configured: f64,
    /// Measured RTT p50 / p99 / p99.9 / max, ms.
    pub rtt_ms: [f64; 4],
    /// The emulated RTT's p50 / p99 / p99.9, ms.
    pub emulated_rtt_ms: [f64; 3],
    /// Measured minus emulated at p50 and p99, ms.
    pub overhead_ms: [f64; 2],
    /// Experiment A on the harness with this impairment: max and RMS error, mm.
    pub tracking_mm: Option<[f64; 2]>,
    /// The real master session through the proxy, if run.
    pub session: Option<SessionRow>,
    /// The contact task on the real programs (UDP, the scenarios that ask for it).
    pub contact: Option<ContactRow>,
}

/// What a real master session through the emulated path measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SessionRow {
    /// Age of the command the slave acted on: p50 / p99 / max, ms.
    pub command_age_ms: [f64; 3],
    /// The bound it must stay under: one-way delay + jitter + 2 command periods, ms.
    pub command_age_bound_ms: f64,
    /// The command age the emulator alone gives (loss and bunching, no queue): p50 / p99 /
    /// max, ms.
    pub command_age_emulated_ms: [f64; 3],
    /// Age of the state each force was rendered from: p50 / p99 / max, ms.
    pub state_age_ms: [f64; 3],
    /// The master's clock-offset estimate (each process counts from its own start), ms.
    pub clock_offset_ms: Option<f64>,
    /// The slave's tracking error (its target vs its arm) over engaged ticks: max and RMS, mm.
    pub tracking_mm: [f64; 2],
    /// How long the master saw the slave engaged, s: a slave that holds because commands
    /// arrive later than `cmd_timeout` apart tracks nothing, and this says so.
    pub engaged_s: f64,
    /// States lost, fraction.
    pub state_loss: f64,
    /// Commands the master sent per second of its run (master to slave).
    pub packets_per_s_m2s: f64,
    /// States the master received per second of its run (slave to master).
    pub packets_per_s_s2m: f64,
    /// The fault the slave raised during the session, if any.
    pub slave_fault: Option<String>,
    /// The slave's longest control period in the row (probes and session), ms.
    pub slave_tick_max_ms: Option<f64>,
}

/// What a contact row measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ContactRow {
    /// Both senders gated their messages with the perceptual deadband.
    pub deadband: bool,
    /// Mean force the master rendered while its contact model held a surface, N.
    pub force_mean_n: f64,
    /// Seconds of ticks with a surface held.
    pub contact_s: f64,
    /// The same task and path on the deterministic harness, N (same measure), with the
    /// link's seed 1 (the delay sweep's).
    pub harness_force_mean_n: f64,
    /// The same on the harness with the link's seeds 1 to `contact::HARNESS_SEEDS` (8), N. On a lossy
    /// path the press's outcome depends on where the losses fall (a hold during the descent
    /// or not), and the real run draws its own: this is the spread it is judged against.
    pub harness_seed_forces_n: Vec<f64>,
    /// The real force over the harness seed's force nearest to it.
    pub real_over_nearest_harness: f64,
    /// Seconds of harness ticks with a surface held.
    pub harness_contact_s: f64,
    /// Lowest channel energy by both programs' sums while both were engaged, J.
    pub min_channel_energy_j: Option<f64>,
    /// Commands the master sent per second (master to slave).
    pub packets_per_s_m2s: f64,
    /// States the master received per second (slave to master).
    pub packets_per_s_s2m: f64,
    /// Seconds the master rendered from a usable state of an engaged slave.
    pub engaged_s: f64,
    /// How long the master ran, s.
    pub run_s: f64,
    /// The fault the slave raised, if any.
    pub slave_fault: Option<String>,
}
