//! `teleop-lab export lerobot RECORDING... --out DIR`: session recordings as a LeRobot v3.0
//! dataset (see [`crate::export`] for what it holds and why).

use std::path::PathBuf;

use crate::export::{export, EpisodeRule, ExportOptions};

/// Arguments of `teleop-lab export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// The dataset format.
    #[command(subcommand)]
    pub format: ExportFormat,
}

/// The formats `teleop-lab export` writes.
#[derive(Debug, clap::Subcommand)]
pub enum ExportFormat {
    /// A LeRobot v3.0 dataset (Parquet frames, the 1 kHz haptic channels as windows per frame).
    Lerobot(LerobotArgs),
}

/// Arguments of `teleop-lab export lerobot`.
#[derive(Debug, clap::Args)]
pub struct LerobotArgs {
    /// Recordings (MCAP) of one session: a master's, a slave's, the demo's, or several of
    /// them merged (with --episodes recording, of any sessions).
    #[arg(required = true)]
    pub recordings: Vec<PathBuf>,
    /// The dataset's folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Frames per second (a divisor of 1000).
    #[arg(long, default_value_t = 50)]
    pub fps: u32,
    /// The task every frame is labelled with.
    #[arg(long, default_value = "teleoperate the arm")]
    pub task: String,
    /// Episodes: each engagement (press to release) or each recording.
    #[arg(long, value_enum, default_value_t = EpisodeRule::Engagement)]
    pub episodes: EpisodeRule,
    /// Replace the output folder if it exists.
    #[arg(long)]
    pub force: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `teleop-lab export`.
pub fn run(args: ExportArgs) -> anyhow::Result<()> {
    let ExportFormat::Lerobot(a) = args.format;
    let started = std::time::Instant::now();
    let summary = export(&ExportOptions {
        recordings: a.recordings,
        out: a.out,
        fps: a.fps,
        task: a.task,
        episodes: a.episodes,
        force: a.force,
    })?;
    let took_s = started.elapsed().as_secs_f64();
    for t in &summary.truncated {
        eprintln!(
            "export | {} ends without its footer (a killed program): exported up to its last complete chunk",
            t.display()
        );
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
        return Ok(());
    }
    println!(
        "export | {}: {} episodes, {} frames at {} fps ({:.1} s), {} 1 kHz samples in windows ({} slots masked), {:.1} MB, robot {}, in {took_s:.2} s",
        summary.out.display(),
        summary.episodes,
        summary.frames,
        summary.fps,
        summary.frames as f64 / f64::from(summary.fps),
        summary.samples_1khz,
        summary.masked_slots,
        summary.bytes as f64 / 1e6,
        summary.robot_type,
    );
    println!("export | features: {}", summary.features.join(", "));
    Ok(())
}
