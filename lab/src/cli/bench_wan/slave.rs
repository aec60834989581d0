//! The slave side of a row: the TLS files QUIC needs, the transport the slave listens on,
//! the `teleop-slave` process itself (fresh per row), and what its log says afterwards (its
//! longest tick, the fault it raised).

use crate::programs::{free_tcp_port, free_udp_port, program, ChildGuard};
use anyhow::Context;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use super::rows::SLAVE_RATE_HZ;

/// The slave's longest control period over its life, ms, from the summary it logs on exit
/// (after byte `from` of its log): a command applied late by a stalled tick shows there.
pub(super) fn slave_tick_max_ms(path: &Path, from: u64) -> Option<f64> {
    let text = std::fs::read(path).ok()?;
    let new = String::from_utf8_lossy(text.get(from as usize..)?).into_owned();
    let line = new.lines().rev().find(|l| l.contains("period_max_us="))?;
    line.split_whitespace()
        .find_map(|w| w.strip_prefix("period_max_us="))?
        .parse::<f64>()
        .ok()
        .map(|us| us * 1e-3)
}

/// The code of the first fault the slave logged after byte `from` of its log.
pub(super) fn fault_in_log(path: &Path, from: u64) -> Option<String> {
    let text = std::fs::read(path).ok()?;
    let new = String::from_utf8_lossy(text.get(from as usize..)?).into_owned();
    let line = new.lines().find(|l| l.contains("fault raised"))?;
    Some(
        line.split_whitespace()
            .find_map(|w| w.strip_prefix("code="))
            .unwrap_or("unknown")
            .to_owned(),
    )
}

/// A zenoh configuration file keeps its own scouting settings, and zenoh's default scouts
/// by multicast: the files below must switch it off, or the peers find each other directly
/// and the traffic bypasses the emulator.
const NO_SCOUTING: &str =
    "scouting: { multicast: { enabled: false }, gossip: { enabled: false } },";

/// The TLS material QUIC needs, made for this run and removed after it.
pub(super) struct QuicFiles {
    dir: PathBuf,
    slave_config: PathBuf,
    pub(super) master_config: PathBuf,
}

impl QuicFiles {
    pub(super) fn make() -> anyhow::Result<QuicFiles> {
        let dir = std::env::temp_dir().join(format!("teleop-bench-wan-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/certs/make-certs.sh");
        let out = Command::new("bash")
            .arg(&script)
            .arg("127.0.0.1")
            .arg(&dir)
            .output()
            .with_context(|| format!("cannot run {}", script.display()))?;
        anyhow::ensure!(
            out.status.success(),
            "make-certs.sh failed (is openssl installed?): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let d = dir.display();
        let slave_config = dir.join("slave.json5");
        std::fs::write(
            &slave_config,
            format!(
                r#"{{ {NO_SCOUTING} transport: {{ link: {{ tls: {{
                     listen_private_key: "{d}/router-key.pem",
                     listen_certificate: "{d}/router.pem" }} }} }} }}"#
            ),
        )?;
        let master_config = dir.join("master.json5");
        std::fs::write(
            &master_config,
            format!(
                r#"{{ {NO_SCOUTING} transport: {{ link: {{ tls: {{
                     root_ca_certificate: "{d}/ca.pem" }} }} }} }}"#
            ),
        )?;
        Ok(QuicFiles {
            dir,
            slave_config,
            master_config,
        })
    }
}

impl Drop for QuicFiles {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A transport of the benchmark: where the slave listens, and how a master reaches it
/// through a proxy at `proxy`.
pub(super) struct Transport {
    pub(super) name: String,
    pub(super) upstream: SocketAddr,
    pub(super) datagrams: bool,
}

impl Transport {
    pub(super) fn endpoint(&self, proxy: SocketAddr) -> String {
        match self.name.as_str() {
            "udp" => format!("udp/{proxy}"),
            "quic" => format!("quic/{proxy}?rel=0"),
            _ => format!("tcp/{proxy}"),
        }
    }
}

/// One `teleop-slave` (kinematic arm, 1 kHz) listening on one transport at a fresh port, its
/// output appended to the run's slave log.
pub(super) struct BenchSlave {
    pub(super) transport: Transport,
    child: ChildGuard,
    /// Where its output starts in the log.
    pub(super) log_start: u64,
}

impl BenchSlave {
    /// The slave of a probe and experiment-A row: the kinematic arm at 1 kHz.
    pub(super) fn start(
        name: &str,
        quic: Option<&QuicFiles>,
        log_path: &Path,
        realtime: bool,
    ) -> anyhow::Result<Self> {
        let rate = SLAVE_RATE_HZ.to_string();
        Self::start_arm(
            name,
            quic,
            log_path,
            realtime,
            &["--arm", "kinematic", "--rate-hz", &rate],
            None,
        )
    }

    /// A slave listening on transport `name`, with its arm arguments and configuration file.
    pub(super) fn start_arm(
        name: &str,
        quic: Option<&QuicFiles>,
        log_path: &Path,
        realtime: bool,
        arm_args: &[&str],
        config: Option<&Path>,
    ) -> anyhow::Result<Self> {
        let (port, listen, datagrams) = match name {
            "udp" => {
                let port = free_udp_port()?;
                (port, format!("udp/127.0.0.1:{port}"), true)
            }
            "quic" => {
                let port = free_udp_port()?;
                (port, format!("quic/127.0.0.1:{port}?rel=0"), true)
            }
            _ => {
                let port = free_tcp_port()?;
                (port, format!("tcp/127.0.0.1:{port}"), false)
            }
        };
        // Every slave also listens on a TCP port of its own: that it accepts a connection
        // tells when it is up, whatever the transport under test.
        let ready_port = free_tcp_port()?;
        let mut cmd = Command::new(program("teleop-slave")?);
        cmd.arg("run")
            .args(arm_args)
            .args(["--listen", &listen])
            .args(["--listen", &format!("tcp/127.0.0.1:{ready_port}")]);
        if name == "quic" {
            let q = quic.context("QUIC certificates were not made")?;
            cmd.arg("--zenoh-config").arg(&q.slave_config);
        }
        if let Some(c) = config {
            cmd.arg("--config").arg(c);
        }
        if realtime {
            cmd.arg("--realtime");
        }
        let log_start = std::fs::metadata(log_path).map_or(0, |m| m.len());
        let log = std::fs::OpenOptions::new()
            .append(true)
            .open(log_path)
            .with_context(|| format!("cannot open {}", log_path.display()))?;
        let child = ChildGuard::spawn(
            "teleop-slave",
            cmd.stdin(Stdio::null())
                .stdout(log.try_clone()?)
                .stderr(log),
        )?;
        let deadline = Instant::now() + Duration::from_secs(20);
        while std::net::TcpStream::connect(("127.0.0.1", ready_port)).is_err() {
            anyhow::ensure!(Instant::now() < deadline, "the slave never listened");
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(BenchSlave {
            transport: Transport {
                name: name.to_owned(),
                upstream: SocketAddr::from(([127, 0, 0, 1], port)),
                datagrams,
            },
            child,
            log_start,
        })
    }

    /// Stops the slave (SIGTERM: it holds, then exits).
    pub(super) fn stop(mut self) {
        let _ = self.child.stop(Duration::from_secs(5));
    }
}
