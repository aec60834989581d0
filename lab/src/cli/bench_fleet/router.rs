//! The routers of the benchmark: zenohd on loopback TCP (no TLS, no access control: what is
//! measured is the routing, not the handshake), alone or meshed with another across the
//! user-space emulator, and what `/proc` says each one costs.
//!
//! CPU is read from `/proc/<pid>/stat` (user + system time in clock ticks) at the start and
//! the end of the measured window, so it is the router's own work over that window in
//! percent of one core; memory is `VmRSS` and `VmHWM` from `/proc/<pid>/status` at its end.
//! The whole machine's busy share over the same window (`/proc/stat`) says whether the run
//! was limited by the router or by the 2 cores everything shares.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context as _;

use crate::programs::{free_tcp_port, ChildGuard};

/// A running zenohd.
pub(super) struct Router {
    child: ChildGuard,
    /// Its listening endpoint, `tcp/127.0.0.1:<port>`.
    pub(super) endpoint: String,
    pub(super) port: u16,
    config: PathBuf,
}

impl Router {
    /// zenohd listening on a free loopback port, connecting to `connect` (another router,
    /// for the mesh).
    pub(super) fn start(
        zenohd: &Path,
        dir: &Path,
        name: &str,
        connect: &[String],
    ) -> anyhow::Result<Router> {
        let port = free_tcp_port()?;
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let connect: Vec<String> = connect.iter().map(|c| format!("{c:?}")).collect();
        let text = format!(
            "{{ mode: \"router\", listen: {{ endpoints: [\"{endpoint}\"] }},\n  \
             connect: {{ endpoints: [{}] }},\n  \
             scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},\n  \
             adminspace: {{ permissions: {{ read: false, write: false }} }} }}\n",
            connect.join(", ")
        );
        let config = dir.join(format!("{name}.json5"));
        std::fs::write(&config, text)?;
        let log = std::fs::File::create(dir.join(format!("{name}.log")))?;
        let child = ChildGuard::spawn(
            "zenohd",
            Command::new(zenohd)
                .arg("--config")
                .arg(&config)
                .stdin(Stdio::null())
                .stdout(log.try_clone()?)
                .stderr(log),
        )
        .with_context(|| format!("cannot start {}", zenohd.display()))?;
        let deadline = Instant::now() + Duration::from_secs(20);
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            anyhow::ensure!(
                Instant::now() < deadline,
                "zenohd never listened on {endpoint}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(Router {
            child,
            endpoint,
            port,
            config,
        })
    }

    /// The process id, for `/proc`.
    pub(super) fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Stops it (SIGINT, then SIGKILL).
    pub(super) fn stop(mut self) {
        let _ = self.child.stop(Duration::from_secs(5));
        let _ = std::fs::remove_file(&self.config);
    }
}

/// A client configuration file for a program: client mode on `endpoint`, no scouting, no
/// listener.
pub(super) fn client_config(dir: &Path, name: &str, endpoint: &str) -> anyhow::Result<PathBuf> {
    let path = dir.join(format!("{name}.json5"));
    std::fs::write(
        &path,
        format!(
            "{{ mode: \"client\", connect: {{ endpoints: [\"{endpoint}\"] }}, listen: {{ endpoints: [] }},\n  \
             scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}\n"
        ),
    )?;
    Ok(path)
}

/// User + system CPU time of `pid`, seconds.
pub(super) fn cpu_time_s(pid: u32) -> anyhow::Result<f64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    // The command name (field 2) is in parentheses and may hold spaces: count after it.
    let rest = text
        .rsplit_once(')')
        .context("malformed /proc/<pid>/stat")?
        .1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // After the name: state is field 3, so utime (14) and stime (15) are at 11 and 12.
    let ticks = |i: usize| -> anyhow::Result<f64> {
        Ok(fields
            .get(i)
            .context("short /proc/<pid>/stat")?
            .parse::<f64>()?)
    };
    Ok((ticks(11)? + ticks(12)?) / clock_ticks_per_s())
}

fn clock_ticks_per_s() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 {
        t as f64
    } else {
        100.0
    }
}

/// `VmRSS` and `VmHWM` of `pid`, MiB.
pub(super) fn memory_mib(pid: u32) -> anyhow::Result<(f64, f64)> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let kib = |key: &str| -> anyhow::Result<f64> {
        let line = text
            .lines()
            .find(|l| l.starts_with(key))
            .with_context(|| format!("no {key} in /proc/<pid>/status"))?;
        Ok(line
            .split_whitespace()
            .nth(1)
            .context("malformed /proc/<pid>/status")?
            .parse::<f64>()?)
    };
    Ok((kib("VmRSS:")? / 1024.0, kib("VmHWM:")? / 1024.0))
}

/// The machine's busy and total jiffies (`/proc/stat`'s first line).
pub(super) fn machine_jiffies() -> anyhow::Result<(f64, f64)> {
    let text = std::fs::read_to_string("/proc/stat")?;
    let line = text.lines().next().context("empty /proc/stat")?;
    let v: Vec<f64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    anyhow::ensure!(v.len() >= 5, "malformed /proc/stat");
    let total: f64 = v.iter().take(8).sum();
    // idle and iowait are not busy.
    let idle = v[3] + v.get(4).copied().unwrap_or(0.0);
    Ok((total - idle, total))
}

/// What a window cost: the routers' CPU and memory and the machine's busy share.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RouterCost {
    /// CPU of each router over the window, percent of one core.
    pub cpu_percent: Vec<f64>,
    /// Resident memory of each router at the window's end, MiB.
    pub rss_mib: Vec<f64>,
    /// Peak resident memory of each router, MiB.
    pub peak_rss_mib: Vec<f64>,
    /// The whole machine's busy share over the window, percent of all its cores.
    pub machine_busy_percent: f64,
}

/// A window being measured.
pub(super) struct Window {
    start: Instant,
    cpu_s: Vec<f64>,
    jiffies: (f64, f64),
}

impl Window {
    pub(super) fn open(pids: &[u32]) -> anyhow::Result<Window> {
        Ok(Window {
            start: Instant::now(),
            cpu_s: pids
                .iter()
                .map(|&p| cpu_time_s(p))
                .collect::<anyhow::Result<_>>()?,
            jiffies: machine_jiffies()?,
        })
    }

    pub(super) fn close(self, pids: &[u32]) -> anyhow::Result<RouterCost> {
        let wall_s = self.start.elapsed().as_secs_f64().max(1e-3);
        let mut cost = RouterCost {
            cpu_percent: Vec::new(),
            rss_mib: Vec::new(),
            peak_rss_mib: Vec::new(),
            machine_busy_percent: 0.0,
        };
        for (&pid, before) in pids.iter().zip(&self.cpu_s) {
            cost.cpu_percent
                .push((cpu_time_s(pid)? - before) / wall_s * 100.0);
            let (rss, peak) = memory_mib(pid)?;
            cost.rss_mib.push(rss);
            cost.peak_rss_mib.push(peak);
        }
        let (busy, total) = machine_jiffies()?;
        let (db, dt) = (busy - self.jiffies.0, total - self.jiffies.1);
        cost.machine_busy_percent = if dt > 0.0 { db / dt * 100.0 } else { 0.0 };
        Ok(cost)
    }
}
