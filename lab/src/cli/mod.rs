//! `teleop-lab` subcommands, one module each. The binary in `src/bin/teleop-lab.rs` only
//! parses arguments and dispatches here, so tests can call the same code.

pub mod baxter_emulator;
pub mod bench;
pub mod bench_fleet;
pub mod bench_wan;
pub mod demo;
pub mod demo_args;
pub mod demo_bimanual;
pub mod deploy_policy;
pub mod experiment;
pub mod export;
pub mod figures;
pub mod kin;
pub mod netem;
pub mod replay;
pub mod side;
pub mod view;

use clap::{Parser, Subcommand};

/// Lab tooling of the teleoperation system: the demo, the paper's experiments and the
/// force-feedback studies, benchmarks, kinematics inspection, the live view, a link emulator.
#[derive(Debug, Parser)]
#[command(name = "teleop-lab", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands of `teleop-lab`.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// The main job: simulated operator and Baxter as two processes over loopback zenoh.
    Demo(demo::DemoArgs),
    /// Generate deployment files: `deploy policy FILE --out DIR` writes the router's access
    /// control, each arm's slave configuration and the certificates to issue from one policy.
    Deploy(deploy_policy::DeployArgs),
    /// Run one of the paper's experiments or studies (a, a-joint, a-no-feedforward, b,
    /// stability, delay-sweep, deadband, zwidth) and write its report, recording and figures.
    Experiment(experiment::ExperimentArgs),
    /// Export session recordings as a dataset: `export lerobot` (LeRobot v3.0, the 1 kHz
    /// haptic channels as windows per frame).
    Export(export::ExportArgs),
    /// Draw the figures of a session recording (MCAP): the observer's, a program's, the harness's.
    Figures(figures::FiguresArgs),
    /// Summarise a session recording; re-render its figures; export its stylus trajectory.
    Replay(replay::ReplayArgs),
    /// Look inside the kinematics: FK, IK, workspaces, mapping fit, IK benchmark.
    Kin(kin::KinArgs),
    /// Benchmarks of the link: `bench link` (raw zenoh against our link, on loopback) and
    /// `bench wan` (the real programs over emulated long-distance paths).
    Bench(bench::BenchArgs),
    /// A Baxter on a real rosmaster (the robot's ROS 1 SDK topics), backed by the physics
    /// simulator: for `teleop-slave run --arm ros1` without a robot.
    BaxterEmulator(baxter_emulator::BaxterEmulatorArgs),
    /// Serve a session live to Foxglove (WebSocket): the arm, the commanded pose, the force,
    /// the plots and the log.
    View(view::ViewArgs),
    /// User-space link emulator (delay, jitter, loss, blackouts) for zenoh over UDP or TCP.
    Netem(netem::NetemArgs),
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Demo(args) => demo::run(args),
        Command::Deploy(args) => deploy_policy::run(args),
        Command::Experiment(args) => experiment::run(args),
        Command::Export(args) => export::run(args),
        Command::Figures(args) => figures::run(args),
        Command::Replay(args) => replay::run(args),
        Command::Kin(args) => kin::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Netem(args) => netem::run(args),
        Command::View(args) => view::run(args),
        Command::BaxterEmulator(args) => baxter_emulator::run(args),
    }
}

/// Waits for Ctrl-C, SIGTERM or, when given, `limit` to pass: how the lab's long-running
/// commands (the view, the Baxter emulator) end.
pub(crate) async fn until_stopped(limit: Option<std::time::Duration>) -> anyhow::Result<()> {
    use anyhow::Context as _;
    let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
        .context("cannot watch SIGTERM")?;
    tokio::select! {
        r = tokio::signal::ctrl_c() => r.context("cannot watch SIGINT")?,
        _ = term.recv() => {}
        _ = async {
            match limit {
                Some(d) => tokio::time::sleep(d).await,
                None => std::future::pending().await,
            }
        } => {}
    }
    Ok(())
}
