//! `teleop-lab view --foxglove HOST:PORT`: join a session as a passive zenoh peer and serve it
//! live to Foxglove (the arm's frames and links, the commanded pose as a ghost, the force as
//! an arrow, the plots and the log; see [`crate::live_view`]).
//!
//! It takes the programs' zenoh options (`--zenoh-config`, `--connect`, `--listen`), so the
//! same configuration file that connects the master to a remote slave connects the view:
//! zenoh peers do not relay between other peers, so the view must reach the slave (for the
//! states) and the master (for the commands) directly, or through a router.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{ensure, Context};
use teleop_kinematics::baxter::{BaxterLengths, Side};
use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::{Link, LinkConfig};
use teleop_slave::arm::sim::scene::Scene;

use crate::cli::side::side_parser;
use crate::live_view::{
    self, FoxgloveServer, Publisher, SessionTap, ViewModel, ViewSettings, ViewThread,
};

/// Arguments of `teleop-lab view`.
#[derive(Debug, clap::Args)]
pub struct ViewArgs {
    /// Serve the Foxglove WebSocket protocol on HOST:PORT (open Foxglove on ws://HOST:PORT).
    #[arg(long, value_name = "HOST:PORT", default_value = "127.0.0.1:8765")]
    pub foxglove: String,
    /// The zenoh options.
    #[command(flatten)]
    pub link: ViewLinkArgs,
    /// The arm shown.
    #[command(flatten)]
    pub arm: ViewArmArgs,
    /// Updates per second sent to the viewers (the newest state each time), Hz.
    #[arg(long, default_value_t = 60.0)]
    pub rate_hz: f64,
    /// Stop after this long, s (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
}

/// The zenoh options, as the programs take them.
#[derive(Debug, Clone, clap::Args)]
pub struct ViewLinkArgs {
    /// Zenoh JSON5 configuration file (the flags below override it).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoint to connect to (the slave's; the master's too, or a router); repeatable.
    /// Default without a zenoh config: tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on (give it to the master as a `--connect`); repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Zenoh mode: peer or client.
    #[arg(long, value_parser = ["peer", "client"])]
    pub zenoh_mode: Option<String>,
}

impl ViewLinkArgs {
    /// The link configuration.
    pub fn link_config(&self) -> LinkConfig {
        LinkConfig::from_options(
            self.zenoh_config.clone(),
            self.zenoh_mode.as_deref(),
            self.connect.clone(),
            self.listen.clone(),
            teleop_protocol::Role::Master,
        )
    }
}

/// Which arm is shown, and how.
#[derive(Debug, Clone, clap::Args)]
pub struct ViewArmArgs {
    /// Robot name of the key space.
    #[arg(long, default_value = "baxter")]
    pub robot: String,
    /// Which arm.
    #[arg(long, value_parser = side_parser(), default_value = "left")]
    pub side: Side,
    /// DH lengths of the slave's model: urdf (the slave's default) or paper.
    #[arg(long, default_value = "urdf", value_parser = ["urdf", "paper"])]
    pub lengths: String,
    /// The simulator's scene file (TOML) to draw; default: its default table and floor.
    #[arg(long, value_name = "FILE")]
    pub scene: Option<PathBuf>,
}

impl ViewArmArgs {
    /// The view's settings (the force model is the master's default).
    pub fn settings(&self) -> ViewSettings {
        ViewSettings {
            side: self.side,
            lengths: if self.lengths == "paper" {
                BaxterLengths::Paper
            } else {
                BaxterLengths::Urdf
            },
            ..ViewSettings::default()
        }
    }

    /// The scene drawn.
    pub fn scene(&self) -> anyhow::Result<Scene> {
        match &self.scene {
            None => Ok(Scene::default()),
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("cannot read the scene {}", p.display()))?;
                Scene::from_toml(&text).with_context(|| format!("scene {}", p.display()))
            }
        }
    }

    /// The key space.
    pub fn keys(&self) -> anyhow::Result<KeySpace> {
        Ok(KeySpace::new(&self.robot, self.side.as_str())?)
    }
}

/// Checks an update rate.
pub fn check_rate_hz(rate_hz: f64) -> anyhow::Result<()> {
    ensure!(
        rate_hz.is_finite() && (1.0..=500.0).contains(&rate_hz),
        "--rate-hz must be in [1, 500], not {rate_hz}"
    );
    Ok(())
}

/// Runs `teleop-lab view`.
pub fn run(args: ViewArgs) -> anyhow::Result<()> {
    check_rate_hz(args.rate_hz)?;
    if let Some(s) = args.seconds {
        ensure!(s.is_finite() && s > 0.0, "--seconds must be positive");
    }
    let addr = live_view::server::parse_address(&args.foxglove)?;
    let keys = args.arm.keys()?;
    let scene = args.arm.scene()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(async {
        let server = FoxgloveServer::start(addr, "teleop-lab view").await?;
        let link = Link::open(&args.link.link_config())
            .await
            .context("view: cannot open the zenoh session")?;
        let tap = SessionTap::declare(link.session(), &keys).await?;
        let publisher = Publisher::new(ViewModel::new(args.arm.settings()), scene.world());
        let thread = ViewThread::spawn(
            tap.queues(),
            publisher,
            vec![Box::new(server.sink(live_view::unix_offset_ns()))],
            args.rate_hz,
        )
        .context("cannot start the view thread")?;
        eprintln!(
            "view: {} served on ws://{} (open it in Foxglove with deploy/foxglove/teleop-layout.json)",
            keys.prefix(),
            server.local_addr()
        );
        super::until_stopped(args.seconds.map(Duration::from_secs_f64)).await?;
        let totals = thread.finish();
        tap.undeclare().await;
        let _ = link.close().await;
        server.stop().await;
        eprintln!(
            "view: {} states and {} commands seen, {} updates sent, {} samples dropped",
            totals.states, totals.commands, totals.updates, totals.dropped
        );
        anyhow::Ok(())
    })
}
