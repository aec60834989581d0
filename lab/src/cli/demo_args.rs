//! What `teleop-lab demo` is asked (its command line) and how its own lines start.
//!
//! Why a module of its own: the one-arm demo ([`super::demo`]) reads the arguments and hands
//! `--bimanual` runs to the two-arm demo ([`super::demo_bimanual`]), which reads the same
//! arguments and prints with the same prefix; standing below both, they are each one's
//! without either reading the other's module for them.

use std::path::PathBuf;

/// What each of the demo's own lines starts with (the children's: `slave  | `, `master | `).
pub const PREFIX: &str = "demo   | ";

/// Arguments of `teleop-lab demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// The longest the operator works, s; the session ends earlier when its script does
    /// (experiment-a after 10.5 s), so only a shorter time changes the demo.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Operator script (experiment-a, circle, figure-eight, push-down, contact, hold).
    #[arg(long, default_value = "experiment-a")]
    pub script: String,
    /// Control mode: task-space (CLIK) or joint-space (direct angles).
    #[arg(long, default_value = "task-space", value_parser = ["task-space", "joint-space"])]
    pub mode: String,
    /// Folder for the recording, summaries and figures.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Loopback port for the slave (default: a free one).
    #[arg(long)]
    pub port: Option<u16>,
    /// Serve the session live to Foxglove while it runs (on --foxglove), and wait for a viewer
    /// before the operator starts (at most --view-wait-s).
    #[arg(long)]
    pub view: bool,
    /// Where --view serves the Foxglove WebSocket protocol.
    #[arg(long, value_name = "HOST:PORT", default_value = "127.0.0.1:8765")]
    pub foxglove: String,
    /// With --view: longest wait for a viewer to connect before the operator starts, s.
    #[arg(long, default_value_t = 60.0)]
    pub view_wait_s: f64,
    /// Also export the session as a LeRobot v3.0 dataset into this folder (replacing it),
    /// from the master's recording (`master.mcap` in --out): see docs/lerobot.md.
    #[arg(long, value_name = "DIR")]
    pub export: Option<PathBuf>,
    /// Both arms at once: two slaves keeping clear of each other and two operators (the
    /// right one experiment A mirrored); see docs/fleet.md.
    #[arg(long)]
    pub bimanual: bool,
}
