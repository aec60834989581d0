//! The real sessions of a fleet row: a `teleop-slave` (kinematic arm) and a `teleop-master`
//! (experiment A's simulated operator) per arm, wired through a router or straight to each
//! other, and what the master's summary says about the commands' age at the slave.
//!
//! The master's summary measures the age of each command the slave acted on through its
//! clock-offset estimate (ARCHITECTURE.md, "From the Omni to the Baxter and back"), the same
//! figure `bench wan` reports, so a row through the router and the direct row differ only by
//! the router.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::Context as _;

use crate::programs::{program, ChildGuard};

/// How a pair is wired.
pub(super) enum Wiring {
    /// Both clients of routers: the slave's file and the master's.
    Routed { slave: PathBuf, master: PathBuf },
    /// The slave listens on this endpoint and the master connects to it (peer to peer).
    Direct { endpoint: String },
}

/// A running pair.
pub(super) struct Pair {
    robot: String,
    arm: String,
    slave: ChildGuard,
    master: ChildGuard,
    summary: PathBuf,
}

/// What one real session measured.
#[derive(Debug, Clone)]
pub(super) struct PairResult {
    pub(super) robot: String,
    pub(super) arm: String,
    pub(super) command_age_p50_ms: f64,
    pub(super) command_age_p99_ms: f64,
    pub(super) commands_sent: u64,
    pub(super) states_received: u64,
    pub(super) states_lost: u64,
}

impl Pair {
    /// Starts the slave of `robot`/`arm`, then its master for `seconds`.
    pub(super) fn start(
        dir: &Path,
        robot: &str,
        arm: &str,
        wiring: &Wiring,
        seconds: f64,
    ) -> anyhow::Result<Pair> {
        let name = format!("{robot}-{arm}");
        let slave_toml = dir.join(format!("slave-{name}.toml"));
        std::fs::write(
            &slave_toml,
            format!("[network]\nrobot = \"{robot}\"\nstatus_interval_s = 0.0\n"),
        )?;
        let mut cmd = Command::new(program("teleop-slave")?);
        cmd.args(["run", "--arm", "kinematic", "--side", arm, "--config"])
            .arg(&slave_toml);
        match wiring {
            Wiring::Routed { slave, .. } => {
                cmd.arg("--zenoh-config").arg(slave);
            }
            Wiring::Direct { endpoint } => {
                cmd.args(["--listen", endpoint]);
            }
        }
        let slave_log = std::fs::File::create(dir.join(format!("slave-{name}.log")))?;
        let slave = ChildGuard::spawn(
            "teleop-slave",
            cmd.stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(slave_log),
        )?;
        if let Wiring::Direct { endpoint } = wiring {
            let port: u16 = endpoint
                .rsplit(':')
                .next()
                .and_then(|p| p.parse().ok())
                .context("no port in the direct endpoint")?;
            let deadline = std::time::Instant::now() + Duration::from_secs(20);
            while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
                anyhow::ensure!(
                    std::time::Instant::now() < deadline,
                    "the slave never listened on {endpoint}"
                );
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        let master_toml = dir.join(format!("master-{name}.toml"));
        std::fs::write(
            &master_toml,
            format!("[link]\nrobot = \"{robot}\"\narm = \"{arm}\"\n"),
        )?;
        let summary = dir.join(format!("summary-{name}.json"));
        let _ = std::fs::remove_file(&summary);
        let mut cmd = Command::new(program("teleop-master")?);
        cmd.args([
            "run",
            "--device",
            "sim",
            "--script",
            "experiment-a",
            "--quiet",
            "--config",
        ])
        .arg(&master_toml)
        .args(["--seconds", &format!("{seconds}")])
        .arg("--summary-json")
        .arg(&summary);
        match wiring {
            Wiring::Routed { master, .. } => {
                cmd.arg("--zenoh-config").arg(master);
            }
            Wiring::Direct { endpoint } => {
                cmd.args(["--connect", endpoint]);
            }
        }
        let master_log = std::fs::File::create(dir.join(format!("master-{name}.log")))?;
        let master = ChildGuard::spawn(
            "teleop-master",
            cmd.stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(master_log),
        )?;
        Ok(Pair {
            robot: robot.to_owned(),
            arm: arm.to_owned(),
            slave,
            master,
            summary,
        })
    }

    /// Waits for the master to end, stops the slave, reads the summary.
    pub(super) fn finish(mut self, dir: &Path, timeout: Duration) -> anyhow::Result<PairResult> {
        let status = self
            .master
            .wait_timeout(timeout)?
            .context("the master did not end in time")?;
        let _ = self.slave.stop(Duration::from_secs(5));
        let name = format!("{}-{}", self.robot, self.arm);
        let text = std::fs::read_to_string(&self.summary).with_context(|| {
            format!(
                "the master of {name} wrote no summary (exit {status}); its log:\n{}",
                std::fs::read_to_string(dir.join(format!("master-{name}.log"))).unwrap_or_default()
            )
        })?;
        let v: serde_json::Value = serde_json::from_str(&text)?;
        let us = |k: &str| -> anyhow::Result<f64> {
            v["command_age"][k]
                .as_f64()
                .with_context(|| format!("summary field command_age.{k} missing"))
        };
        let n = |k: &str| -> anyhow::Result<u64> {
            v[k].as_u64()
                .with_context(|| format!("summary field {k} missing"))
        };
        Ok(PairResult {
            robot: self.robot.clone(),
            arm: self.arm.clone(),
            command_age_p50_ms: us("p50_us")? * 1e-3,
            command_age_p99_ms: us("p99_us")? * 1e-3,
            commands_sent: n("commands_sent")?,
            states_received: n("states_received")?,
            states_lost: n("states_lost")?,
        })
    }
}
