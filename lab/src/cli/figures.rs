//! `teleop-lab figures FILE`: the figures of any session recording — the observer's (demo,
//! real-process experiments), the harness's, or the programs' own (`teleop-master run
//! --record`, `teleop-slave run --record`).
//!
//! Every recording has the slave's states (`/teleop/state`), which give the target and the
//! actual end-effector positions. What else is drawn depends on who recorded:
//! - the master's recording has the forces it rendered (`/teleop/force`): the force curve is
//!   the one the operator felt (the largest since the previous state, so that the figures'
//!   largest force is the recording's), not one recomputed from the error; its states are stamped on
//!   the master's clock at arrival, so it also gives the round trip of every echoed command
//!   (the RTT histogram); its `K_f` and force limit come from its metadata;
//! - the slave's and the observer's recordings give the force recomputed by eq. 10 with
//!   `--k-f` and `--max-force`.

use crate::figures::{rtt_histogram, trace_figures_of, ForceSource, TraceSample};
use crate::session_observer::trace_from_recording;
use std::path::{Path, PathBuf};
use teleop_record::messages::{ForceRecord, StateRecordOwned, TOPIC_FORCE, TOPIC_STATE};
use teleop_record::{read_recording, Recording};

/// Default `K_f` when neither the command line nor the recording gives one, N/m.
pub const DEFAULT_K_F_N_PER_M: f64 = 50.0;
/// Default force clamp, N.
pub const DEFAULT_MAX_FORCE_N: f64 = 3.3;

/// Arguments of `teleop-lab figures`.
#[derive(Debug, clap::Args)]
pub struct FiguresArgs {
    /// A session recording (MCAP) from the demo, an experiment or a program.
    pub recording: PathBuf,
    /// Output folder (default: next to the recording).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// `K_f` used to draw the force arrows, N/m (default: the recording's, else 50).
    #[arg(long)]
    pub k_f: Option<f64>,
    /// Force clamp used to draw them, N (default: the recording's, else 3.3).
    #[arg(long)]
    pub max_force: Option<f64>,
}

/// Who wrote a recording, from its metadata.
pub fn recorder(rec: &Recording) -> &str {
    rec.metadata
        .get("recorder")
        .map_or("unknown", |s| s.as_str())
}

fn metadata_f64(rec: &Recording, key: &str) -> Option<f64> {
    rec.metadata
        .get(key)
        .and_then(|v| v.parse().ok())
        .filter(|v: &f64| v.is_finite() && *v > 0.0)
}

/// The trace of a recording: engaged states, with the rendered force norm when the recording
/// has the master's forces.
pub fn trace(
    rec: &Recording,
    k_f: Option<f64>,
    max_force: Option<f64>,
) -> anyhow::Result<Vec<TraceSample>> {
    let k_f = k_f
        .or_else(|| metadata_f64(rec, "k_f_n_per_m"))
        .unwrap_or(DEFAULT_K_F_N_PER_M);
    let max_force = max_force
        .or_else(|| metadata_f64(rec, "max_force_n"))
        .unwrap_or(DEFAULT_MAX_FORCE_N);
    let mut trace = trace_from_recording(rec, k_f, max_force)?;
    let forces: Vec<(u64, ForceRecord)> = rec.topic(TOPIC_FORCE)?;
    if !forces.is_empty() {
        // The states' times, in the same order as the trace (engaged ones).
        let states: Vec<(u64, StateRecordOwned)> = rec.topic(TOPIC_STATE)?;
        let engaged = states
            .iter()
            .enumerate()
            .filter(|(_, (_, s))| s.mode == "engaged");
        for (sample, (k, (t, _))) in trace.iter_mut().zip(engaged) {
            // The largest force rendered since the previous state (of any mode) arrived, or
            // the last one before this state when none was: at the states' 1 kHz it is the
            // force curve, and no peak falls between two samples, so the figures' largest
            // force is the recording's (the summaries').
            let from = if k > 0 { states[k - 1].0 } else { 0 };
            let i0 = forces.partition_point(|(tf, _)| *tf <= from);
            let i1 = forces.partition_point(|(tf, _)| tf <= t);
            sample.device_force_n = if i1 > i0 {
                forces[i0..i1]
                    .iter()
                    .map(|(_, f)| f.norm_n)
                    .fold(0.0, f64::max)
            } else if i1 > 0 {
                forces[i1 - 1].1.norm_n
            } else {
                0.0
            };
        }
    }
    Ok(trace)
}

/// Where the forces of a recording's trace come from: the master's rendered forces when it
/// holds them, else eq. 10's spring recomputed from the error.
pub fn force_source(rec: &Recording) -> ForceSource {
    if rec.schemas.contains_key(TOPIC_FORCE) {
        ForceSource::Rendered
    } else {
        ForceSource::Spring
    }
}

/// Round trips of the commands echoed by the states of a master's recording, µs (empty for
/// recordings whose states are not stamped on the master's clock).
pub fn rtt_us(rec: &Recording) -> anyhow::Result<Vec<f64>> {
    if recorder(rec) != "teleop-master" {
        return Ok(Vec::new());
    }
    let states: Vec<(u64, StateRecordOwned)> = rec.topic(TOPIC_STATE)?;
    Ok(states
        .iter()
        .filter(|(t, s)| s.echo_sent_ns > 0 && s.echo_sent_ns <= *t)
        .map(|(t, s)| (t - s.echo_sent_ns) as f64 * 1e-3)
        .collect())
}

/// Draws the figures of `rec` into `out`; returns the files written.
pub fn draw(
    rec: &Recording,
    out: &Path,
    k_f: Option<f64>,
    max_force: Option<f64>,
) -> anyhow::Result<Vec<PathBuf>> {
    let trace = trace(rec, k_f, max_force)?;
    anyhow::ensure!(
        !trace.is_empty(),
        "the recording holds no engaged slave state to draw"
    );
    std::fs::create_dir_all(out)?;
    let mut files = trace_figures_of(out, &trace, force_source(rec))?;
    let rtt = rtt_us(rec)?;
    if !rtt.is_empty() {
        let path = out.join("rtt-histogram.svg");
        rtt_histogram(&path, &rtt)?;
        files.push(path);
    }
    Ok(files)
}

/// Runs `teleop-lab figures`.
pub fn run(args: FiguresArgs) -> anyhow::Result<()> {
    let rec = read_recording(&args.recording)?;
    if rec.truncated {
        eprintln!(
            "figures: {} ends early (its recorder stopped abruptly); drawing what it holds",
            args.recording.display()
        );
    }
    let out = args.out.clone().unwrap_or_else(|| {
        args.recording
            .parent()
            .map(|p| p.to_path_buf())
            .unwrap_or_default()
    });
    let files = draw(&rec, &out, args.k_f, args.max_force)
        .map_err(|e| e.context(format!("{}", args.recording.display())))?;
    for f in files {
        println!("wrote {}", f.display());
    }
    Ok(())
}
