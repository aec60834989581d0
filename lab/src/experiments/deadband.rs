//! The deadband experiment: how many messages the perceptual deadband keeps off the wire,
//! and what that costs, on the paper's two experiments and the contact task.
//!
//! Each task runs twice on the deterministic harness, with the deadband off (every command
//! at 1 kHz, every state at 500 Hz) and on (Weber fraction 10 %, the defaults of
//! [`DeadbandConfig`]), on an undelayed link, with the programs' default rendering. Per task
//! the JSON has the packets per second each way and their reduction (`packet_reduction`,
//! `1 − on/off`), the tracking error (RMS, target against arm) of both runs and its ratio,
//! and for the contact task the RMS difference of the force felt during the hold against the
//! deadband-off run, relative to that run's mean hold force.

use super::delay_sweep::{contact_scenario, hold_forces, rms_difference, SweepScheme};
use crate::harness::{self, LinkScenario, RunResult, Scenario};
use anyhow::Context;
use teleop_protocol::deadband::DeadbandConfig;

/// Length of the contact task, s (the hold is inside it).
pub const CONTACT_TASK_S: f64 = 30.0;

/// One task, deadband off and on.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DeadbandRow {
    /// The task.
    pub task: &'static str,
    /// Commands per second, off and on.
    pub packets_per_s_m2s: [f64; 2],
    /// States per second, off and on.
    pub packets_per_s_s2m: [f64; 2],
    /// `1 − on/off`, master → slave and slave → master.
    pub packet_reduction: [f64; 2],
    /// RMS tracking error (target against arm), off and on, m.
    pub rms_error_m: [f64; 2],
    /// `on / off` of the RMS tracking error.
    pub error_ratio: f64,
    /// Contact task: the RMS difference of the force felt during the hold (on against off),
    /// relative to the off run's mean hold force; absent for the other tasks.
    pub contact_force_error: Option<f64>,
    /// Contact task: the mean force felt during the hold, off and on, N.
    pub contact_force_mean_n: Option<[f64; 2]>,
}

/// The experiment's results.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DeadbandReport {
    /// The deadband's settings.
    pub deadband: DeadbandConfig,
    /// One row per task.
    pub rows: Vec<DeadbandRow>,
}

fn mean(x: &[f64]) -> f64 {
    x.iter().sum::<f64>() / x.len().max(1) as f64
}

/// The tasks: experiment A, experiment B and the contact task.
pub fn tasks(contact_s: f64) -> anyhow::Result<Vec<(&'static str, Scenario)>> {
    Ok(vec![
        ("a", super::scenario("a")?),
        ("b", super::scenario("b")?),
        (
            "contact",
            contact_scenario(SweepScheme::OnePort, &LinkScenario::default(), contact_s),
        ),
    ])
}

/// Runs every task with the deadband off and with `deadband`.
pub fn run_deadband(deadband: DeadbandConfig, contact_s: f64) -> anyhow::Result<DeadbandReport> {
    let mut rows = Vec::new();
    for (task, base) in tasks(contact_s)? {
        let off = harness::run(&Scenario {
            deadband: DeadbandConfig::default(),
            ..base.clone()
        })
        .with_context(|| format!("task {task}, deadband off"))?;
        let on = harness::run(&Scenario {
            deadband,
            ..base.clone()
        })
        .with_context(|| format!("task {task}, deadband on"))?;
        let rate = |r: &RunResult| {
            (
                r.metrics.commands_sent as f64 / base.duration_s,
                r.metrics.states_sent as f64 / base.duration_s,
            )
        };
        let ((m_off, s_off), (m_on, s_on)) = (rate(&off), rate(&on));
        let (contact_force_error, contact_force_mean_n) = if task == "contact" {
            let (f_off, f_on) = (
                hold_forces(&off, &base.contact),
                hold_forces(&on, &base.contact),
            );
            let rms = rms_difference(&f_off, &f_on);
            let reference = mean(&f_off);
            (
                Some(if reference > 0.0 {
                    rms / reference
                } else {
                    rms
                }),
                Some([reference, mean(&f_on)]),
            )
        } else {
            (None, None)
        };
        let (e_off, e_on) = (off.metrics.rms_error_m, on.metrics.rms_error_m);
        rows.push(DeadbandRow {
            task,
            packets_per_s_m2s: [m_off, m_on],
            packets_per_s_s2m: [s_off, s_on],
            packet_reduction: [1.0 - m_on / m_off, 1.0 - s_on / s_off],
            rms_error_m: [e_off, e_on],
            error_ratio: if e_off > 0.0 { e_on / e_off } else { 1.0 },
            contact_force_error,
            contact_force_mean_n,
        });
    }
    Ok(DeadbandReport { deadband, rows })
}

/// A Markdown table of the experiment.
pub fn describe_deadband(r: &DeadbandReport) -> String {
    let mut out = String::from(
        "| task | pkt/s m→s (off → on) | pkt/s s→m (off → on) | reduction m→s / s→m | RMS error off → on (mm) | contact force error |\n|---|---|---|---|---|---|\n",
    );
    for row in &r.rows {
        out.push_str(&format!(
            "| {} | {:.0} → {:.0} | {:.0} → {:.0} | {:.1} % / {:.1} % | {:.2} → {:.2} (×{:.2}) | {} |\n",
            row.task,
            row.packets_per_s_m2s[0],
            row.packets_per_s_m2s[1],
            row.packets_per_s_s2m[0],
            row.packets_per_s_s2m[1],
            row.packet_reduction[0] * 100.0,
            row.packet_reduction[1] * 100.0,
            row.rms_error_m[0] * 1e3,
            row.rms_error_m[1] * 1e3,
            row.error_ratio,
            row.contact_force_error
                .map_or_else(|| "–".to_string(), |e| format!("{:.1} %", e * 100.0)),
        ));
    }
    out
}
