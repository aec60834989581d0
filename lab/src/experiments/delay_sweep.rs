//! The delay sweep: force feedback from a zero round trip to a second and an Analog-1-like
//! trace, for three schemes side by side: the one-port scheme (the master's observer with the
//! RTT-scheduled damping, eq. 10 against the current target), the two-port scheme with the
//! same eq. 10 (pools and grants at both ports), and the programs' default, the two-port
//! scheme with the master's contact model (`model`); the default also runs with the
//! perceptual deadband on both directions.
//!
//! Each row runs two scenarios on the deterministic harness with the barely holding hand of
//! the stability experiment (the worst case for a renderer):
//!
//! - **free motion** (`move-hold`): a quick 40 mm move, then the hand holds still; the
//!   stylus must come to rest (`at_rest_after_s`), and the drag felt during the move is the
//!   price of the scheme (`drag_n`);
//! - **contact** (`contact`): the stylus presses the arm into the table for 20 s, comes back
//!   up and rests until 60 s; the force felt during the hold is compared with the same
//!   scheme's undelayed run (`contact_force_rms_error_n`), and what the slave's controller
//!   still holds back at 60 s is the drift (`drift_mm`).
//!
//! Over both, the energy stored in the channel (the master port's exact net input from the
//! hand model plus the slave port's own sums) must never go below zero
//! (`min_channel_energy_j`).

use crate::harness::stability::{drag_report, hold_report, hold_scenario, HoldCriteria, Rendering};
use crate::harness::{
    self, Contact, DesiredName, HandScenario, LinkScenario, RunResult, Scenario, SchemeName,
};
use crate::link_model::Impairment;
use anyhow::Context;

/// Round trips of the sweep, ms (split evenly over both directions).
pub const SWEEP_RTTS_MS: [f64; 5] = [0.0, 50.0, 200.0, 500.0, 1000.0];

/// A scheme of the sweep: the passivity controller and the force it renders.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SweepScheme {
    /// The one-port observer with the RTT-scheduled damping, eq. 10 (`current`).
    OnePort,
    /// Pools and grants at both ports, eq. 10 (`current`).
    TwoPort,
    /// Pools and grants at both ports, the master's contact model: the programs' default.
    Model,
}

impl SweepScheme {
    /// Every scheme, in the order of the rows.
    pub const ALL: [SweepScheme; 3] = [
        SweepScheme::OnePort,
        SweepScheme::TwoPort,
        SweepScheme::Model,
    ];

    /// The name in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            SweepScheme::OnePort => "one-port",
            SweepScheme::TwoPort => "two-port",
            SweepScheme::Model => "model",
        }
    }

    fn passivity(self) -> SchemeName {
        match self {
            SweepScheme::OnePort => SchemeName::OnePort,
            SweepScheme::TwoPort | SweepScheme::Model => SchemeName::TwoPort,
        }
    }
}

/// Commands per second without a deadband (the master's command rate), for
/// `packet_reduction`.
const FULL_COMMAND_RATE_HZ: f64 = 1000.0;
/// States per second without a deadband (the slave's control rate).
const FULL_STATE_RATE_HZ: f64 = 500.0;

/// Length of the contact run, s (the drift is read at its end).
pub const CONTACT_RUN_S: f64 = 60.0;

/// Length of the firm hand's contact run, s: the contact script's own (20 s pressed).
const FIRM_HAND_RUN_S: f64 = 28.0;

/// When the Analog-1-like trace's first dropout starts in each run, s: during the hold of
/// the free-motion run (the hand stopped at 2.4 s), and during the contact hold.
const ANALOG_DROPOUT_FREE_S: f64 = 4.0;
const ANALOG_DROPOUT_CONTACT_S: f64 = 8.0;

/// A link of the sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepLink {
    /// Name in reports.
    pub name: String,
    /// Nominal round trip, ms.
    pub rtt_ms: f64,
    /// The link of the free-motion run and of the contact run.
    pub free: LinkScenario,
    /// See `free`.
    pub contact: LinkScenario,
}

/// The links of the sweep: the fixed round trips, then the Analog-1-like trace.
pub fn sweep_links() -> Vec<SweepLink> {
    let mut links: Vec<SweepLink> = SWEEP_RTTS_MS
        .iter()
        .map(|&rtt_ms| {
            let link = LinkScenario::symmetric(Impairment::delay(rtt_ms * 0.5e-3, 0.0));
            SweepLink {
                name: format!("{rtt_ms:.0} ms"),
                rtt_ms,
                free: link.clone(),
                contact: link,
            }
        })
        .collect();
    links.push(SweepLink {
        name: "Analog-1-like".into(),
        rtt_ms: 800.0,
        free: LinkScenario::symmetric(Impairment::analog_1_like(ANALOG_DROPOUT_FREE_S)),
        contact: LinkScenario::symmetric(Impairment::analog_1_like(ANALOG_DROPOUT_CONTACT_S)),
    });
    links
}

/// One link and scheme.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SweepRow {
    /// The link's name.
    pub link: String,
    /// Nominal round trip, ms.
    pub rtt_ms: f64,
    /// `one-port`, `two-port` or `model` (the programs' default).
    pub scheme: &'static str,
    /// Whether both senders gated their messages with the perceptual deadband.
    pub deadband: bool,
    /// Fraction of the messages the deadband kept off the wire, master → slave and slave →
    /// master, against 1 kHz commands and 500 Hz states.
    pub packet_reduction: [f64; 2],
    /// The lowest energy stored in the channel over both runs while both ends were engaged,
    /// J (a passive channel never goes below 0).
    pub min_channel_energy_j: f64,
    /// Time from the hand stopping until the stylus stays at rest (below 5 mm/s), s; `None`:
    /// still moving at the end of the run.
    pub at_rest_after_s: Option<f64>,
    /// Peak stylus speed in the last second of the free-motion run, m/s.
    pub residual_speed_m_s: f64,
    /// Mean force against the motion during the fast part of the move, N.
    pub drag_n: f64,
    /// What the slave's passivity controller still held back from the command at the end
    /// of the 60 s contact run, mm.
    pub drift_mm: f64,
    /// Mean force felt during the contact hold, N.
    pub contact_force_mean_n: f64,
    /// The same with the firm hand of the programs' simulated operator (0.3 kg, 300 N/m,
    /// 12 N·s/m) in a 28 s contact run, N. The barely holding hand of the other runs is a
    /// soft spring in series with the rendered one, so its force hardly depends on the
    /// rendering; a firm hand feels what the rendering gives.
    pub contact_force_firm_hand_n: f64,
    /// RMS difference of the force felt during the contact hold from the same scheme's
    /// undelayed run, N.
    pub contact_force_rms_error_n: f64,
    /// Commands per second, master → slave (both runs).
    pub packets_per_s_m2s: f64,
    /// States per second, slave → master (both runs).
    pub packets_per_s_s2m: f64,
    /// Seconds the slave was engaged in the free-motion and the contact runs (a dropout
    /// longer than the slave's command timeout disengages it, by design).
    pub slave_engaged_s: [f64; 2],
    /// Slave ticks in which its passivity controller cut the target's motion.
    pub slave_passivity_steps: u64,
}

/// The sweep's results.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DelaySweep {
    /// Every row, link by link, one-port then two-port.
    pub rows: Vec<SweepRow>,
}

/// A scheme's free-motion scenario on `link`.
pub fn free_scenario(scheme: SweepScheme, link: &LinkScenario) -> Scenario {
    let base = hold_scenario(0.0, Rendering::Passive);
    Scenario {
        name: format!("{}, free motion", scheme.as_str()),
        passivity_scheme: scheme.passivity(),
        desired: match scheme {
            SweepScheme::Model => DesiredName::Model,
            SweepScheme::OnePort | SweepScheme::TwoPort => DesiredName::Current,
        },
        // The two-port scheme needs no damping scheduled from the round trip.
        damping_schedule: scheme == SweepScheme::OnePort,
        link: link.clone(),
        ..base
    }
}

/// A scheme's contact scenario on `link`, `duration_s` long.
pub fn contact_scenario(scheme: SweepScheme, link: &LinkScenario, duration_s: f64) -> Scenario {
    Scenario {
        name: format!("{}, contact", scheme.as_str()),
        script: "contact".into(),
        duration_s,
        contact: Contact::default(),
        ..free_scenario(scheme, link)
    }
}

/// The force felt during the contact hold, one sample per master tick, N.
pub fn hold_forces(r: &RunResult, contact: &Contact) -> Vec<f64> {
    let (t0, t1) = contact.hold_window_s();
    r.stylus
        .iter()
        .filter(|s| s.t_s >= t0 && s.t_s <= t1)
        .map(|s| s.force_n)
        .collect()
}

/// The RMS difference of two series over their common length (0 when either is empty).
pub fn rms_difference(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    if n == 0 {
        return 0.0;
    }
    (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / n as f64).sqrt()
}

/// The deadband of the sweep's deadband rows: the programs' `[deadband]` tables, on.
fn deadband_on() -> teleop_protocol::deadband::DeadbandConfig {
    teleop_protocol::deadband::DeadbandConfig {
        enabled: true,
        ..teleop_protocol::deadband::DeadbandConfig::default()
    }
}

/// The schemes and deadbands of the sweep's rows: every scheme without the deadband, and the
/// default scheme with it.
pub fn sweep_variants() -> Vec<(SweepScheme, bool)> {
    let mut v: Vec<_> = SweepScheme::ALL.iter().map(|&s| (s, false)).collect();
    v.push((SweepScheme::Model, true));
    v
}

/// Runs the sweep over `links` for `variants`, with contact runs `contact_s` long (the
/// sweep's own is [`CONTACT_RUN_S`]; tests use shorter ones).
pub fn run_delay_sweep(
    links: &[SweepLink],
    variants: &[(SweepScheme, bool)],
    contact_s: f64,
) -> anyhow::Result<DelaySweep> {
    let criteria = HoldCriteria::default();
    let contact = Contact::default();
    let mut rows = Vec::new();
    for &(scheme, deadband) in variants {
        let gate = |mut s: Scenario| {
            if deadband {
                s.deadband = deadband_on();
            }
            s
        };
        // Every row is compared with the same scheme's undelayed run without the deadband.
        let undelayed = harness::run(&contact_scenario(
            scheme,
            &LinkScenario::default(),
            contact_s,
        ))
        .context("the undelayed contact run")?;
        let reference = hold_forces(&undelayed, &contact);
        for link in links {
            let free = gate(free_scenario(scheme, &link.free));
            let free_run =
                harness::run(&free).with_context(|| format!("{}, {}", link.name, free.name))?;
            let contact_run =
                harness::run(&gate(contact_scenario(scheme, &link.contact, contact_s)))
                    .with_context(|| format!("{}, contact", link.name))?;
            let mut firm = gate(contact_scenario(scheme, &link.contact, FIRM_HAND_RUN_S));
            firm.hand = HandScenario::default();
            let firm_run = harness::run(&firm)
                .with_context(|| format!("{}, contact, firm hand", link.name))?;
            let firm_forces = hold_forces(&firm_run, &contact);
            let hold = hold_report(&free_run, &free.move_hold, &criteria);
            let drag = drag_report(&free_run, &free.move_hold, &criteria);
            let forces = hold_forces(&contact_run, &contact);
            let seconds = free.duration_s + contact_s;
            let (fm, cm) = (&free_run.metrics, &contact_run.metrics);
            let m2s = (fm.commands_sent + cm.commands_sent) as f64 / seconds;
            let s2m = (fm.states_sent + cm.states_sent) as f64 / seconds;
            rows.push(SweepRow {
                link: link.name.clone(),
                rtt_ms: link.rtt_ms,
                scheme: scheme.as_str(),
                deadband,
                packet_reduction: [
                    1.0 - m2s / FULL_COMMAND_RATE_HZ,
                    1.0 - s2m / FULL_STATE_RATE_HZ,
                ],
                min_channel_energy_j: fm.min_channel_energy_j.min(cm.min_channel_energy_j),
                at_rest_after_s: hold.settling_time_s,
                residual_speed_m_s: hold.final_peak_speed_m_s,
                drag_n: drag.mean_drag_n,
                drift_mm: cm.final_drift_m * 1e3,
                contact_force_mean_n: forces.iter().sum::<f64>() / forces.len().max(1) as f64,
                contact_force_rms_error_n: rms_difference(&forces, &reference),
                contact_force_firm_hand_n: firm_forces.iter().sum::<f64>()
                    / firm_forces.len().max(1) as f64,
                packets_per_s_m2s: m2s,
                packets_per_s_s2m: s2m,
                slave_engaged_s: [fm.engaged_s, cm.engaged_s],
                slave_passivity_steps: fm.slave_passivity_steps + cm.slave_passivity_steps,
            });
        }
    }
    // Link by link, the schemes next to each other.
    rows.sort_by(|a, b| {
        let link = |r: &SweepRow| links.iter().position(|l| l.name == r.link);
        link(a).cmp(&link(b))
    });
    Ok(DelaySweep { rows })
}

/// A Markdown table of the sweep.
pub fn describe_delay_sweep(s: &DelaySweep) -> String {
    let mut out = String::from(
        "| link | scheme | deadband | min channel energy (mJ) | at rest after (s) | drag (N) | contact force (N) | firm hand (N) | contact error RMS (N) | drift at 60 s (mm) | pkt/s m→s | pkt/s s→m |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in &s.rows {
        out.push_str(&format!(
            "| {} | {} | {} | {:.3} | {} | {:.2} | {:.2} | {:.2} | {:.3} | {:.1} | {:.0} | {:.0} |\n",
            r.link,
            r.scheme,
            if r.deadband { "on" } else { "off" },
            r.min_channel_energy_j * 1e3,
            r.at_rest_after_s.map_or_else(
                || format!("never ({:.0} mm/s)", r.residual_speed_m_s * 1e3),
                |t| format!("{t:.2}")
            ),
            r.drag_n,
            r.contact_force_mean_n,
            r.contact_force_firm_hand_n,
            r.contact_force_rms_error_n,
            r.drift_mm,
            r.packets_per_s_m2s,
            r.packets_per_s_s2m,
        ));
    }
    out
}
