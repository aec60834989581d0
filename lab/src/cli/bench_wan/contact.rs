//! The contact rows of `bench wan`: force feedback across a long path, on the real programs.
//!
//! The delay sweep measures the shipped force feedback on the deterministic harness; here the
//! same task runs on a real `teleop-slave` (the physics arm, its table) and a real
//! `teleop-master` (the simulated operator's `contact` script: 60 mm down, 20 s pressed into
//! the table, back up) through the user-space emulator, with the programs' defaults and the
//! perceptual deadband on in both. What the operator felt and what the channel stored come
//! from the programs' own sums (the master's `--summary-json`: the mean force while its
//! contact model held a surface, the lowest channel energy by its port's and the slave's
//! reported books), so the row checks the programs, and the harness's figure for the same
//! task and path stands beside it.

use crate::experiments::delay_sweep::{contact_scenario, SweepScheme};
use crate::harness::{self, HandScenario, LinkScenario};
use crate::link_model::Impairment;
use crate::programs::{program, ChildGuard};
use anyhow::Context;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use super::rows::ContactRow;
use super::session::start_proxy;
use super::slave::{fault_in_log, BenchSlave};

/// The contact script's length, s (2 s still, 2 s down, 20 s pressed, 2 s up, 2 s still).
const CONTACT_SCRIPT_S: f64 = 28.0;

/// Both programs' deadband, on (the rest of their files: defaults).
const DEADBAND_ON: &str = "[deadband]\nenabled = true\n";

/// The harness runs the row's task with the link's seeds 1 to this. On the Analog-1-like
/// path 2 of the first 24 seeds found the table before the hand stopped (no hold during the
/// descent) and felt 1.69–1.78 N; the others 0.90–0.95 N.
const HARNESS_SEEDS: u64 = 8;

/// Runs one contact row over UDP through `impairment`.
pub(super) fn contact_row(
    impairment: &Impairment,
    log_path: &Path,
    realtime: bool,
) -> anyhow::Result<ContactRow> {
    let dir = std::env::temp_dir().join(format!("teleop-bench-wan-contact-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let config = dir.join("deadband.toml");
    std::fs::write(&config, DEADBAND_ON)?;
    let summary_path = dir.join("summary.json");
    let _ = std::fs::remove_file(&summary_path);

    let slave = BenchSlave::start_arm(
        "udp",
        None,
        log_path,
        realtime,
        &["--arm", "sim"],
        Some(&config),
    )?;
    let proxy = start_proxy(&slave.transport, impairment, CONTACT_SCRIPT_S + 60.0)?;
    let endpoint = slave.transport.endpoint(proxy.addr);
    let mut cmd = Command::new(program("teleop-master")?);
    cmd.args(["run", "--device", "sim", "--script", "contact", "--quiet"])
        .args(["--connect", &endpoint])
        .arg("--config")
        .arg(&config)
        .arg("--summary-json")
        .arg(&summary_path);
    if realtime {
        cmd.arg("--realtime");
    }
    let mut master = ChildGuard::spawn(
        "teleop-master",
        cmd.stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )?;
    let status = master
        .wait_timeout(Duration::from_secs_f64(CONTACT_SCRIPT_S + 60.0))?
        .context("the master did not finish the contact script in time")?;
    let mut stderr = String::new();
    if let Some(mut e) = master.child_mut().stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut stderr);
    }
    drop(proxy);
    let log_start = slave.log_start;
    slave.stop();
    let text = std::fs::read_to_string(&summary_path).with_context(|| {
        format!("the master wrote no summary (exit {status}); its stderr:\n{stderr}")
    })?;
    let _ = std::fs::remove_dir_all(&dir);
    let v: serde_json::Value = serde_json::from_str(&text)?;
    let field = |path: &[&str]| -> anyhow::Result<f64> {
        path.iter()
            .fold(&v, |v, k| &v[*k])
            .as_f64()
            .with_context(|| format!("summary field {} missing", path.join(".")))
    };
    let run_s = field(&["seconds"])?;
    let mut harness_seed_forces_n = Vec::new();
    let mut harness_contact_s = 0.0;
    for seed in 1..=HARNESS_SEEDS {
        let (force_n, contact_s) = harness_contact(impairment, seed)?;
        if seed == 1 {
            harness_contact_s = contact_s;
        }
        harness_seed_forces_n.push(force_n);
    }
    let force_mean_n = field(&["totals", "contact_force_mean_n"])?;
    let nearest_n = harness_seed_forces_n
        .iter()
        .copied()
        .min_by(|a, b| {
            (a - force_mean_n)
                .abs()
                .total_cmp(&(b - force_mean_n).abs())
        })
        .unwrap_or(f64::NAN);
    let period_s = field(&["loop_timing", "nominal_period_us"])? * 1e-6;
    Ok(ContactRow {
        deadband: true,
        force_mean_n,
        contact_s: field(&["totals", "contact_ticks"])? * period_s,
        harness_force_mean_n: harness_seed_forces_n[0],
        real_over_nearest_harness: force_mean_n / nearest_n,
        harness_seed_forces_n,
        harness_contact_s,
        min_channel_energy_j: v["totals"]["min_channel_energy_j"].as_f64(),
        packets_per_s_m2s: field(&["commands_sent"])? / run_s,
        packets_per_s_s2m: field(&["states_received"])? / run_s,
        engaged_s: field(&["totals", "engaged_ticks"])? * period_s,
        run_s,
        slave_fault: fault_in_log(log_path, log_start),
    })
}

/// The same task on the harness with the link's `seed`: the programs' defaults, the
/// master's default hand, both deadbands on: the mean force over master ticks with a surface
/// held (N), and how long one was held (s).
fn harness_contact(impairment: &Impairment, seed: u64) -> anyhow::Result<(f64, f64)> {
    let mut scenario = contact_scenario(
        SweepScheme::Model,
        &LinkScenario::symmetric(impairment.clone()),
        CONTACT_SCRIPT_S,
    );
    scenario.hand = HandScenario::default();
    scenario.deadband.enabled = true;
    scenario.seed = seed;
    let run = harness::run(&scenario).context("the contact task on the harness")?;
    let forces: Vec<f64> = run
        .stylus
        .iter()
        .filter(|s| s.engaged && s.in_contact)
        .map(|s| s.force_n)
        .collect();
    anyhow::ensure!(
        !forces.is_empty(),
        "no contact on the harness: the path never let the surface be found"
    );
    let period_s = run.stylus.get(1).map_or(1e-3, |s| s.t_s) - run.stylus[0].t_s;
    Ok((
        forces.iter().sum::<f64>() / forces.len() as f64,
        forces.len() as f64 * period_s,
    ))
}

/// The contact rows as a Markdown table.
pub(super) fn markdown(rows: &[(String, ContactRow)]) -> String {
    let mut s = format!(
        "Contact rows: the real programs, defaults and the deadband on, the physics arm pressed \
         into its table for 20 s through UDP and the emulator; force = mean while the master's \
         contact model held a surface, channel energy from both programs' own sums.\n\n\
         The harness runs the same task and path with the link's seeds 1 to {seeds}: its \
         figure for seed 1, the spread over all, and the real force over the seed's nearest \
         to it.\n\n\
         | scenario | force felt (N) | harness (N) | harness over {seeds} seeds (N) | real / nearest harness | held real / harness (s) | channel energy min (mJ) | packets/s m→s / s→m | engaged (s) of run (s) | slave fault |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
        seeds = HARNESS_SEEDS,
    );
    for (name, r) in rows {
        let lo = r
            .harness_seed_forces_n
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let hi = r
            .harness_seed_forces_n
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        s.push_str(&format!(
            "| {} | {:.2} | {:.2} | {:.2}–{:.2} | {:.2} | {:.1} / {:.1} | {} | {:.0} / {:.0} | {:.1} of {:.1} | {} |\n",
            name,
            r.force_mean_n,
            r.harness_force_mean_n,
            lo,
            hi,
            r.real_over_nearest_harness,
            r.contact_s,
            r.harness_contact_s,
            r.min_channel_energy_j
                .map_or("—".into(), |e| format!("{:.3}", e * 1e3)),
            r.packets_per_s_m2s,
            r.packets_per_s_s2m,
            r.engaged_s,
            r.run_s,
            r.slave_fault.as_deref().unwrap_or("none"),
        ));
    }
    s
}
