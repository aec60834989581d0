//! `teleop-lab experiment NAME`: run one of the paper's experiments and write its recording,
//! metrics JSON and figures (`teleop-lab figures FILE` draws them again from the recording).

use crate::experiments::campaign::{describe_campaign, run_campaign};
use crate::experiments::deadband::{describe_deadband, run_deadband, CONTACT_TASK_S};
use crate::experiments::delay_sweep::{
    describe_delay_sweep, run_delay_sweep, sweep_links, sweep_variants, CONTACT_RUN_S,
};
use crate::experiments::{
    describe, describe_stability, run_on_harness, run_stability, EXPERIMENTS,
};
use std::path::PathBuf;

/// Arguments of `teleop-lab experiment`.
#[derive(Debug, clap::Args)]
pub struct ExperimentArgs {
    /// The experiment, one of:
    ///   a                 the paper's experiment A: free space, CLIK
    ///   a-joint           experiment A with the direct joint-angle mapping
    ///   a-no-feedforward  experiment A with the paper's CLIK law alone (no velocity feedforward)
    ///   b                 the paper's experiment B: haptic feedback while the stylus moves
    ///                     (down 40 mm, hold, back up); the force against the tracking error
    ///   stability         hold still after a move at 0–200 ms RTT: plain eq. 10 against ours
    ///   delay-sweep       free motion and contact from 0 to 1000 ms RTT and on an
    ///                     Analog-1-like trace: the one-port and two-port schemes against
    ///                     the default contact model, with and without the deadband
    ///   campaign          --runs N short runs of the default over random links (0-1.5 s
    ///                     RTT, jitter, bursty loss, blackouts) and tasks: passivity
    ///                     violations, unsafe events, at rest at the end
    ///   deadband          A, B and the contact task with the perceptual deadband off and on:
    ///                     packets per second, tracking and force errors
    ///   zwidth            the stiffest wall that stays stable, per rendered damping, at
    ///                     0–500 ms RTT
    /// a, a-joint and b also run as real processes (--real); the others on the harness only.
    #[arg(verbatim_doc_comment)]
    pub name: String,
    /// Output folder (default `out/experiment-NAME`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run as real processes over loopback zenoh instead of on the deterministic harness.
    #[arg(long)]
    pub real: bool,
    /// With --real: the longest the operator works, s; the session ends earlier when its
    /// script does (experiment A's after 10.5 s, B's after 8.5 s).
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// campaign: the number of runs.
    #[arg(long, default_value_t = 100)]
    pub runs: usize,
    /// campaign: the first run's seed (run i has seed + i; `--runs 1 --seed S` replays one).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write the report as JSON to FILE (`-`, or no FILE: print it).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-")]
    pub json: Option<PathBuf>,
}

/// Writes `report` as JSON where `--json` says (a file, or stdout for `-`); `false` when no
/// JSON was asked for.
fn write_json(json: &Option<PathBuf>, report: &impl serde::Serialize) -> anyhow::Result<bool> {
    let Some(path) = json else {
        return Ok(false);
    };
    let text = serde_json::to_string_pretty(report)?;
    if path.as_os_str() == "-" {
        println!("{text}");
    } else {
        std::fs::write(path, text + "\n")
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(path.as_os_str() == "-")
}

/// Runs `teleop-lab experiment`.
pub fn run(args: ExperimentArgs) -> anyhow::Result<()> {
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("out/experiment-{}", args.name)));
    if args.name == "campaign" {
        anyhow::ensure!(
            !args.real,
            "experiment `campaign` runs on the deterministic harness only"
        );
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let report = run_campaign(args.runs, args.seed, threads)?;
        if !write_json(&args.json, &report)? {
            print!("{}", describe_campaign(&report));
        }
        return Ok(());
    }
    if args.name == "delay-sweep" {
        anyhow::ensure!(
            !args.real,
            "experiment `delay-sweep` runs on the deterministic harness only"
        );
        let report = run_delay_sweep(&sweep_links(), &sweep_variants(), CONTACT_RUN_S)?;
        if !write_json(&args.json, &report)? {
            print!("{}", describe_delay_sweep(&report));
        }
        return Ok(());
    }
    if args.name == "deadband" {
        anyhow::ensure!(
            !args.real,
            "experiment `deadband` runs on the deterministic harness only"
        );
        let report = run_deadband(
            teleop_protocol::deadband::DeadbandConfig::on(),
            CONTACT_TASK_S,
        )?;
        if !write_json(&args.json, &report)? {
            print!("{}", describe_deadband(&report));
        }
        return Ok(());
    }
    if args.name == "zwidth" {
        anyhow::ensure!(
            !args.real,
            "experiment `zwidth` runs on the deterministic harness only"
        );
        let report = crate::experiments::zwidth::run_zwidth(Some(&out))?;
        if !write_json(&args.json, &report)? {
            print!("{}", crate::experiments::zwidth::describe_zwidth(&report));
        }
        return Ok(());
    }
    if args.name == "stability" {
        anyhow::ensure!(
            !args.real,
            "experiment `stability` runs on the deterministic harness only"
        );
        let report = run_stability(&out)?;
        if !write_json(&args.json, &report)? {
            print!("{}", describe_stability(&report));
            for f in &report.files {
                println!("  wrote {}", f.display());
            }
        }
        return Ok(());
    }
    if args.real {
        let (script, mode) = match args.name.as_str() {
            "a" => ("experiment-a", "task-space"),
            "a-joint" => ("experiment-a", "joint-space"),
            "b" => ("push-down", "task-space"),
            "a-no-feedforward" => anyhow::bail!(
                "experiment `a-no-feedforward` runs on the deterministic harness only"
            ),
            other => anyhow::bail!(
                "unknown experiment `{other}`; known: {}",
                EXPERIMENTS.join(", ")
            ),
        };
        return super::demo::run(super::demo::DemoArgs {
            seconds: args.seconds,
            script: script.into(),
            mode: mode.into(),
            out,
            port: None,
            view: false,
            foxglove: String::new(),
            view_wait_s: 0.0,
            export: None,
            bimanual: false,
        });
    }
    let report = run_on_harness(&args.name, &out)?;
    if !write_json(&args.json, &report)? {
        print!("{}", describe(&report));
        for f in &report.files {
            println!("  wrote {}", f.display());
        }
    }
    Ok(())
}
