//! `teleop-lab baxter-emulator`: a Baxter on a real rosmaster, backed by the slave's physics
//! simulator (see `teleop_lab::baxter_emulator`), for tests and for trying the ROS 1
//! backend (`teleop-slave run --arm ros1`) without a robot.

use std::path::PathBuf;
use std::time::Duration;
use teleop_kinematics::baxter::Side;

use anyhow::Context;

use crate::baxter_emulator::{Emulator, EmulatorConfig};

/// Arguments of `teleop-lab baxter-emulator`.
#[derive(Debug, clap::Args)]
pub struct BaxterEmulatorArgs {
    /// The rosmaster, e.g. `http://localhost:11311` (default: `ROS_MASTER_URI`).
    #[arg(long, env = "ROS_MASTER_URI", default_value = "http://localhost:11311")]
    pub master_uri: String,
    /// Node name.
    #[arg(long, default_value = "baxter_emulator")]
    pub node_name: String,
    /// Which arms are simulated (the other is published at the neutral pose).
    #[arg(long, default_value = "both", value_parser = ["left", "right", "both"])]
    pub arms: String,
    /// Initial `/robot/joint_states` rate, Hz (the robot's default is 100; programs may
    /// change it on `/robot/joint_state_publish_rate`).
    #[arg(long, default_value_t = 100)]
    pub joint_state_rate_hz: u16,
    /// Start with the motors enabled (a robot boots disabled).
    #[arg(long)]
    pub start_enabled: bool,
    /// Stop by itself after this many seconds (else on SIGINT / SIGTERM).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Write the summary (counters per limb, settings in force, final angles) here as JSON.
    #[arg(long)]
    pub summary_json: Option<PathBuf>,
}

/// Runs the emulator until a signal or `--duration-s`.
pub fn run(args: BaxterEmulatorArgs) -> anyhow::Result<()> {
    let sides = match args.arms.as_str() {
        "left" => vec![Side::Left],
        "right" => vec![Side::Right],
        _ => vec![Side::Left, Side::Right],
    };
    if let Some(d) = args.duration_s {
        anyhow::ensure!(
            d.is_finite() && d > 0.0,
            "--duration-s must be positive, got {d}"
        );
    }
    let config = EmulatorConfig {
        master_uri: args.master_uri.clone(),
        node_name: args.node_name.clone(),
        sides,
        joint_state_rate_hz: args.joint_state_rate_hz,
        start_enabled: args.start_enabled,
        ..EmulatorConfig::default()
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let emulator = Emulator::start(&config, runtime.handle())?;
    runtime.block_on(async {
        super::until_stopped(args.duration_s.map(Duration::from_secs_f64)).await?;
        anyhow::Ok(())
    })?;
    let summary = emulator.stop()?;
    for l in &summary.limbs {
        eprintln!(
            "baxter-emulator: {} arm: {} commands ({} position, {} raw), {} refused, {} timeouts, \
             timeout {:.3} s, speed ratio {:.2}",
            l.side,
            l.stats.commands,
            l.stats.position_mode_commands,
            l.stats.raw_position_mode_commands,
            l.stats.rejected,
            l.stats.timeouts,
            l.command_timeout_s,
            l.speed_ratio
        );
    }
    if let Some(path) = &args.summary_json {
        std::fs::write(path, serde_json::to_vec_pretty(&summary)?)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}
