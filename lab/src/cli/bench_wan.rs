//! `teleop-lab bench wan`: the link over emulated long-distance paths.
//!
//! For each transport and each scenario a fresh real `teleop-slave` (kinematic arm, 1 kHz)
//! listens on UDP, TCP or QUIC (datagrams, `?rel=0`, with TLS certificates made for the run by
//! `deploy/certs/make-certs.sh`), so every row starts from the same arm pose; a user-space
//! proxy (`crate::netem`) adds the scenario's impairment in both directions, and
//! - the master's probe benchmark (`teleop_master::bench`, the same code as `teleop-master
//!   bench`) measures round trips through it. The emulated RTT distribution comes from the
//!   same impairment model, sampled, so "our overhead" is measured minus emulated at each
//!   quantile;
//! - then a real `teleop-master` runs experiment A's simulated operator through the same
//!   proxy, and its summary gives the command age at the slave (when the slave acted on it)
//!   and the state age at each force render, both through its clock-offset estimate, and the
//!   slave's tracking error. "No queue build-up" is checked against one-way delay + jitter +
//!   2 command periods.
//!
//! Experiment A's error on the deterministic harness with the same impairment is reported too
//! (the physics arm, a virtual link, no scheduling noise): it separates what the link does to
//! tracking from what the machine does.

use crate::harness::{self, ArmBackend, LinkScenario, Scenario};
use crate::link_model::{Blackout, Fate, Impairer, Impairment, LossModel};
use crate::netem::{ProxyConfig, TcpProxy, UdpProxy};
use crate::programs::{build_siblings, free_tcp_port, free_udp_port, program, ChildGuard};
use anyhow::Context;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use teleop_kinematics::baxter::Side;
use teleop_master::bench::{run as run_bench, BenchConfig};
use teleop_protocol::link::LinkConfig;

/// Arguments of `teleop-lab bench wan`.
#[derive(Debug, clap::Args)]
pub struct WanArgs {
    /// Seconds of probing per scenario and transport.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Probes per second.
    #[arg(long, default_value_t = 1000.0)]
    pub rate: f64,
    /// Transports to measure (udp, quic, tcp).
    #[arg(long, value_delimiter = ',', default_value = "udp,quic,tcp")]
    pub transports: Vec<String>,
    /// Write the results as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write the results as a Markdown table here.
    #[arg(long)]
    pub markdown: Option<PathBuf>,
    /// Skip experiment A on the harness per scenario.
    #[arg(long)]
    pub no_tracking: bool,
    /// Skip the real master session per row (no ages, no real tracking error).
    #[arg(long)]
    pub no_session: bool,
    /// Only the scenarios whose name contains one of these (e.g. `50`, `blackout`).
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Run the slave's control loop and the master's haptic loop under SCHED_FIFO (both fall
    /// back to normal priority, with a warning, where it is not permitted).
    #[arg(long)]
    pub realtime: bool,
}

/// Commands per second of the master session (its default).
const COMMAND_RATE_HZ: f64 = 1000.0;

/// The slave's control (and state) rate in the benchmark.
const SLAVE_RATE_HZ: f64 = 1000.0;

/// When the blackout scenario goes dark, s after its proxy starts (session set-up and the
/// probe warm-up come first).
const BLACKOUT_START_S: f64 = 3.0;

/// One emulated path.
#[derive(Debug, Clone)]
pub struct WanScenario {
    /// Short name.
    pub name: &'static str,
    /// Impairment each way.
    pub impairment: Impairment,
}

/// The scenarios of the issue: loopback; 10 ± 1 ms; 50 ± 5 ms with 1 % loss; 150 ± 20 ms
/// with 3 % bursty loss; a 2 s blackout on a 10 ms path.
pub fn scenarios() -> Vec<WanScenario> {
    vec![
        WanScenario {
            name: "loopback",
            impairment: Impairment::perfect(),
        },
        WanScenario {
            name: "10±1 ms",
            impairment: Impairment::delay(0.010, 0.001),
        },
        WanScenario {
            name: "50±5 ms, 1% loss",
            impairment: Impairment {
                loss: LossModel::Random { probability: 0.01 },
                ..Impairment::delay(0.050, 0.005)
            },
        },
        WanScenario {
            name: "150±20 ms, 3% bursty",
            impairment: Impairment {
                loss: LossModel::bursty(0.03, 4.0),
                ..Impairment::delay(0.150, 0.020)
            },
        },
        WanScenario {
            name: "2 s blackout",
            impairment: Impairment {
                // 3 s after the proxy starts, once the session is up and probing.
                blackouts: vec![Blackout {
                    start_s: BLACKOUT_START_S,
                    duration_s: 2.0,
                }],
                ..Impairment::delay(0.010, 0.001)
            },
        },
    ]
}

/// One row of results.
#[derive(Debug, Clone, serde::Serialize)]
pub struct WanRow {
    /// Scenario.
    pub scenario: String,
    /// Transport.
    pub transport: String,
    /// Replies received.
    pub answers: u64,
    /// Loss seen, fraction.
    pub loss_seen: f64,
    /// Loss the model should cause on a round trip, fraction.
    pub loss_configured: f64,
    /// Measured RTT p50 / p99 / p99.9 / max, ms.
    pub rtt_ms: [f64; 4],
    /// The emulated RTT's p50 / p99 / p99.9, ms.
    pub emulated_rtt_ms: [f64; 3],
    /// Measured minus emulated at p50 and p99, ms.
    pub overhead_ms: [f64; 2],
    /// Experiment A on the harness with this impairment: max and RMS error, mm.
    pub tracking_mm: Option<[f64; 2]>,
    /// The real master session through the proxy, if run.
    pub session: Option<SessionRow>,
}

/// What a real master session through the emulated path measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SessionRow {
    /// Age of the command the slave acted on: p50 / p99 / max, ms.
    pub command_age_ms: [f64; 3],
    /// The bound it must stay under: one-way delay + jitter + 2 command periods, ms.
    pub command_age_bound_ms: f64,
    /// The command age the emulator alone gives (loss and bunching, no queue): p50 / p99 /
    /// max, ms.
    pub command_age_emulated_ms: [f64; 3],
    /// Age of the state each force was rendered from: p50 / p99 / max, ms.
    pub state_age_ms: [f64; 3],
    /// The master's clock-offset estimate (each process counts from its own start), ms.
    pub clock_offset_ms: Option<f64>,
    /// The slave's tracking error (its target vs its arm) over engaged ticks: max and RMS, mm.
    pub tracking_mm: [f64; 2],
    /// How long the master saw the slave engaged, s: a slave that holds because commands
    /// arrive later than `cmd_timeout` apart tracks nothing, and this says so.
    pub engaged_s: f64,
    /// States lost, fraction.
    pub state_loss: f64,
    /// The fault the slave raised during the session, if any.
    pub slave_fault: Option<String>,
    /// The slave's longest control period in the row (probes and session), ms.
    pub slave_tick_max_ms: Option<f64>,
}

/// The slave's longest control period over its life, ms, from the summary it logs on exit
/// (after byte `from` of its log): a command applied late by a stalled tick shows there.
fn slave_tick_max_ms(path: &Path, from: u64) -> Option<f64> {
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
fn fault_in_log(path: &Path, from: u64) -> Option<String> {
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

/// The round trip the emulator alone should give the probes: the same impairment model,
/// sampled without loss, with the traffic the real run carries. Jitter without reordering
/// makes a packet wait for the one ahead of it, so the extra packets on a path delay the
/// probes too: forward, the probes (1 ms apart); backward, each reply leaves when its probe
/// arrives, interleaved with the slave's states (`slave_rate_hz`, about 150 bytes).
fn emulated_rtt_ms(imp: &Impairment, slave_rate_hz: f64) -> anyhow::Result<[f64; 3]> {
    const PROBES: u64 = 20_000;
    let no_loss = Impairment {
        loss: LossModel::None,
        blackouts: Vec::new(),
        ..imp.clone()
    };
    let mut fwd = Impairer::new(no_loss.clone(), 11, 0)?;
    let mut back = Impairer::new(no_loss, 12, 0)?;
    // Forward arrivals, in order (FIFO, or sorted when jitter may reorder).
    let mut arrivals: Vec<(u64, u64)> = (0..PROBES)
        .filter_map(|i| {
            let t = i * 1_000_000;
            match fwd.decide(t, 30) {
                Fate::Deliver { at_ns, .. } => Some((at_ns, t)),
                _ => None,
            }
        })
        .collect();
    arrivals.sort_unstable();
    let state_period_ns = (1e9 / slave_rate_hz.max(1.0)) as u64;
    let mut next_state_ns = 0u64;
    let mut rtts = Vec::with_capacity(arrivals.len());
    for (arrive_ns, sent_ns) in arrivals {
        while next_state_ns < arrive_ns {
            let _ = back.decide(next_state_ns, 150);
            next_state_ns += state_period_ns;
        }
        if let Fate::Deliver { at_ns, .. } = back.decide(arrive_ns, 30) {
            rtts.push((at_ns - sent_ns) as f64 * 1e-6);
        }
    }
    rtts.sort_by(f64::total_cmp);
    let q = |p: f64| rtts[((rtts.len() - 1) as f64 * p).round() as usize];
    Ok([q(0.5), q(0.99), q(0.999)])
}

/// The command age the emulator alone gives: commands at `command_rate_hz` through the
/// forward impairment (loss included, blackouts not: the slave holds through those and the
/// age is not counted), read by a slave ticking at `slave_rate_hz`, which acts on the newest
/// command that has arrived. p50 / p99 / max, ms. A lost command leaves the previous one in
/// force a period longer, and jitter without reordering bunches arrivals behind a late one;
/// both age commands without any queue, which is why the measured age is compared with this
/// as well as with the simple bound.
fn emulated_command_age_ms(
    imp: &Impairment,
    command_rate_hz: f64,
    slave_rate_hz: f64,
) -> anyhow::Result<[f64; 3]> {
    const SECONDS: u64 = 20;
    let no_blackout = Impairment {
        blackouts: Vec::new(),
        ..imp.clone()
    };
    let mut fwd = Impairer::new(no_blackout, 21, 0)?;
    let cmd_period_ns = (1e9 / command_rate_hz.max(1.0)) as u64;
    // The two programs' clocks are independent: the slave's ticks drift through every phase
    // of the master's (here by 1e-4 of a period per tick, twice over the run).
    let nominal_tick_ns = (1e9 / slave_rate_hz.max(1.0)) as u64;
    let tick_ns = nominal_tick_ns + nominal_tick_ns / 10_000;
    let mut arrivals: Vec<(u64, u64)> = (0..SECONDS * 1_000_000_000 / cmd_period_ns)
        .filter_map(|i| {
            let t = i * cmd_period_ns;
            match fwd.decide(t, 120) {
                Fate::Deliver { at_ns, .. } => Some((at_ns, t)),
                _ => None,
            }
        })
        .collect();
    arrivals.sort_unstable();
    let mut ages = Vec::new();
    let mut next = 0;
    let mut newest_sent: Option<u64> = None;
    let mut tick = tick_ns * 37 / 100 + 1_000_000_000;
    while tick < SECONDS * 1_000_000_000 {
        while next < arrivals.len() && arrivals[next].0 <= tick {
            newest_sent = newest_sent.max(Some(arrivals[next].1));
            next += 1;
        }
        if let Some(sent) = newest_sent {
            ages.push((tick - sent) as f64 * 1e-6);
        }
        tick += tick_ns;
    }
    anyhow::ensure!(!ages.is_empty(), "no command arrived in the emulated run");
    ages.sort_by(f64::total_cmp);
    let q = |p: f64| ages[((ages.len() - 1) as f64 * p).round() as usize];
    Ok([q(0.5), q(0.99), q(1.0)])
}

fn tracking(imp: &Impairment) -> anyhow::Result<[f64; 2]> {
    let r = harness::run(&Scenario {
        arm: ArmBackend::Physics,
        link: LinkScenario::symmetric(imp.clone()),
        ..Scenario::default()
    })?;
    Ok([r.metrics.max_error_m * 1e3, r.metrics.rms_error_m * 1e3])
}

/// A zenoh configuration file keeps its own scouting settings, and zenoh's default scouts
/// by multicast: the files below must switch it off, or the peers find each other directly
/// and the traffic bypasses the emulator.
const NO_SCOUTING: &str =
    "scouting: { multicast: { enabled: false }, gossip: { enabled: false } },";

/// The TLS material QUIC needs, made for this run and removed after it.
struct QuicFiles {
    dir: PathBuf,
    slave_config: PathBuf,
    master_config: PathBuf,
}

impl QuicFiles {
    fn make() -> anyhow::Result<QuicFiles> {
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
struct Transport {
    name: String,
    upstream: SocketAddr,
    datagrams: bool,
}

impl Transport {
    fn endpoint(&self, proxy: SocketAddr) -> String {
        match self.name.as_str() {
            "udp" => format!("udp/{proxy}"),
            "quic" => format!("quic/{proxy}?rel=0"),
            _ => format!("tcp/{proxy}"),
        }
    }
}

/// Runs `teleop-lab bench wan`.
pub fn run(args: WanArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.seconds.is_finite() && args.seconds >= 1.0,
        "--seconds must be ≥ 1"
    );
    for t in &args.transports {
        anyhow::ensure!(
            matches!(t.as_str(), "udp" | "quic" | "tcp"),
            "unknown transport `{t}` (udp, quic, tcp)"
        );
    }
    build_siblings(&["teleop-slave", "teleop-master"], !cfg!(debug_assertions))?;
    let quic = if args.transports.iter().any(|t| t == "quic") {
        Some(QuicFiles::make()?)
    } else {
        None
    };
    let slave_log_path =
        std::env::temp_dir().join(format!("teleop-bench-wan-slave-{}.log", std::process::id()));
    std::fs::File::create(&slave_log_path)
        .with_context(|| format!("cannot create {}", slave_log_path.display()))?;
    eprintln!("slave log: {}", slave_log_path.display());
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let chosen: Vec<WanScenario> = scenarios()
        .into_iter()
        .filter(|sc| args.only.is_empty() || args.only.iter().any(|o| sc.name.contains(o.as_str())))
        .collect();
    anyhow::ensure!(
        !chosen.is_empty(),
        "--only {:?} matches no scenario ({})",
        args.only,
        scenarios()
            .iter()
            .map(|s| s.name)
            .collect::<Vec<_>>()
            .join(", ")
    );
    let mut rows = Vec::new();
    for sc in chosen {
        let tracking_mm = if args.no_tracking {
            None
        } else {
            Some(tracking(&sc.impairment)?)
        };
        let emulated = emulated_rtt_ms(&sc.impairment, SLAVE_RATE_HZ)?;
        let one_way_loss = sc.impairment.loss.mean_loss();
        for transport_name in &args.transports {
            // A fresh slave per row: the arm starts from the same pose in every row (experiment
            // A does not return to its start, so sessions in a row would walk the arm toward
            // the edge of its workspace), and a fault in one row cannot leak into the next.
            let slave = BenchSlave::start(
                transport_name,
                quic.as_ref(),
                &slave_log_path,
                args.realtime,
            )?;
            let transport = &slave.transport;
            let zenoh_config = match transport.name.as_str() {
                "quic" => quic.as_ref().map(|q| q.master_config.clone()),
                _ => None,
            };
            let measure_s = if sc.impairment.blackouts.is_empty() {
                args.seconds
            } else {
                // The blackout must fall inside the measured window.
                args.seconds.max(BLACKOUT_START_S + 4.0)
            };
            let proxy = start_proxy(transport, &sc.impairment, measure_s + 30.0)?;
            let bench = BenchConfig {
                link: LinkConfig {
                    config_file: zenoh_config.clone(),
                    connect: vec![transport.endpoint(proxy.addr)],
                    ..LinkConfig::default()
                },
                robot: "baxter".into(),
                arm: Side::Left,
                rate_hz: args.rate,
                duration: Duration::from_secs_f64(measure_s),
                answer_timeout: Duration::from_secs(10),
            };
            let report = runtime
                .block_on(run_bench(&bench))
                .with_context(|| format!("{} over {}", sc.name, transport.name))?;
            drop(proxy);
            let session = if args.no_session {
                None
            } else {
                // A fresh proxy, so the blackout falls inside the session too.
                let proxy = start_proxy(transport, &sc.impairment, 60.0)?;
                let log_start = std::fs::metadata(&slave_log_path).map_or(0, |m| m.len());
                match master_session(
                    &transport.endpoint(proxy.addr),
                    zenoh_config.as_deref(),
                    &sc,
                    args.realtime,
                ) {
                    Ok(mut row) => {
                        row.slave_fault = fault_in_log(&slave_log_path, log_start);
                        Some(row)
                    }
                    // A path too bad for a session is a result, not the end of the run.
                    Err(e) => {
                        eprintln!("master session, {} over {}: {e:#}", sc.name, transport.name);
                        None
                    }
                }
            };
            let l = &report.link;
            let ms = |ns: i64| ns as f64 * 1e-6;
            let rtt = [
                ms(l.rtt.p50_ns),
                ms(l.rtt.p99_ns),
                ms(l.rtt.p999_ns),
                ms(l.rtt.max_ns),
            ];
            let mut row = WanRow {
                scenario: sc.name.into(),
                transport: transport.name.clone(),
                answers: l.answers,
                loss_seen: l.loss_ratio,
                loss_configured: 1.0 - (1.0 - one_way_loss).powi(2),
                rtt_ms: rtt,
                emulated_rtt_ms: emulated,
                overhead_ms: [rtt[0] - emulated[0], rtt[1] - emulated[1]],
                tracking_mm,
                session,
            };
            let log_start = slave.log_start;
            slave.stop();
            if let Some(x) = row.session.as_mut() {
                x.slave_tick_max_ms = slave_tick_max_ms(&slave_log_path, log_start);
            }
            eprintln!("{}", row_line(&row));
            rows.push(row);
        }
    }
    let md = markdown(&rows, &args);
    println!("{md}");
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_vec_pretty(&rows)?)?;
    }
    if let Some(p) = &args.markdown {
        std::fs::write(p, &md)?;
    }
    Ok(())
}

/// One `teleop-slave` (kinematic arm, 1 kHz) listening on one transport at a fresh port, its
/// output appended to the run's slave log.
struct BenchSlave {
    transport: Transport,
    child: ChildGuard,
    /// Where its output starts in the log.
    log_start: u64,
}

impl BenchSlave {
    fn start(
        name: &str,
        quic: Option<&QuicFiles>,
        log_path: &Path,
        realtime: bool,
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
        cmd.args(["run", "--arm", "kinematic", "--rate-hz"])
            .arg(SLAVE_RATE_HZ.to_string())
            .args(["--listen", &listen])
            .args(["--listen", &format!("tcp/127.0.0.1:{ready_port}")]);
        if name == "quic" {
            let q = quic.context("QUIC certificates were not made")?;
            cmd.arg("--zenoh-config").arg(&q.slave_config);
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
    fn stop(mut self) {
        let _ = self.child.stop(Duration::from_secs(5));
    }
}

/// A running proxy of either kind.
struct RunningProxy {
    addr: SocketAddr,
    _udp: Option<UdpProxy>,
    _tcp: Option<TcpProxy>,
}

fn start_proxy(
    transport: &Transport,
    impairment: &Impairment,
    max_s: f64,
) -> anyhow::Result<RunningProxy> {
    let cfg = ProxyConfig {
        listen: "127.0.0.1:0".parse()?,
        upstream: transport.upstream,
        forward: impairment.clone(),
        backward: impairment.clone(),
        seed: 3,
        max_duration: Duration::from_secs_f64(max_s),
        tcp_retransmit_s: 0.2,
    };
    Ok(if transport.datagrams {
        let p = UdpProxy::start(cfg)?;
        RunningProxy {
            addr: p.local_addr(),
            _udp: Some(p),
            _tcp: None,
        }
    } else {
        let p = TcpProxy::start(cfg)?;
        RunningProxy {
            addr: p.local_addr(),
            _udp: None,
            _tcp: Some(p),
        }
    })
}

/// Runs a real `teleop-master` with experiment A's operator through `endpoint` and reads its
/// summary.
fn master_session(
    endpoint: &str,
    zenoh_config: Option<&Path>,
    sc: &WanScenario,
    realtime: bool,
) -> anyhow::Result<SessionRow> {
    let summary_path = std::env::temp_dir().join(format!(
        "teleop-bench-wan-summary-{}.json",
        std::process::id()
    ));
    let _ = std::fs::remove_file(&summary_path);
    let mut cmd = Command::new(program("teleop-master")?);
    cmd.args([
        "run",
        "--device",
        "sim",
        "--script",
        "experiment-a",
        "--quiet",
    ])
    .args(["--connect", endpoint])
    .arg("--summary-json")
    .arg(&summary_path);
    if let Some(c) = zenoh_config {
        cmd.arg("--zenoh-config").arg(c);
    }
    if realtime {
        cmd.arg("--realtime");
    }
    let mut master = ChildGuard::spawn(
        "teleop-master",
        cmd.stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped()),
    )?;
    let status = master
        .wait_timeout(Duration::from_secs(90))?
        .context("the master did not finish experiment A within 90 s")?;
    let mut stderr = String::new();
    if let Some(mut e) = master.child_mut().stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut stderr);
    }
    // A blackout may end the session with an error (the slave was lost); the summary is still
    // written and is what we report.
    let text = std::fs::read_to_string(&summary_path).with_context(|| {
        format!("the master wrote no summary (exit {status}); its stderr:\n{stderr}")
    })?;
    let _ = std::fs::remove_file(&summary_path);
    let v: serde_json::Value = serde_json::from_str(&text)?;
    let hist = |key: &str| -> anyhow::Result<[f64; 3]> {
        let h = &v[key];
        let f = |k: &str| {
            h[k].as_f64()
                .with_context(|| format!("summary field {key}.{k} missing"))
        };
        Ok([
            f("p50_us")? * 1e-3,
            f("p99_us")? * 1e-3,
            f("max_us")? * 1e-3,
        ])
    };
    let sent = v["states_received"].as_f64().unwrap_or(0.0);
    let lost = v["states_lost"].as_f64().unwrap_or(0.0);
    let imp = &sc.impairment;
    Ok(SessionRow {
        command_age_ms: hist("command_age")?,
        command_age_bound_ms: (imp.delay_s + imp.jitter_s) * 1e3 + 2e3 / COMMAND_RATE_HZ,
        command_age_emulated_ms: emulated_command_age_ms(imp, COMMAND_RATE_HZ, SLAVE_RATE_HZ)?,
        state_age_ms: hist("state_age")?,
        clock_offset_ms: v["clock_offset_ns"].as_f64().map(|ns| ns * 1e-6),
        tracking_mm: [
            v["totals"]["max_tracking_error_m"]
                .as_f64()
                .unwrap_or(f64::NAN)
                * 1e3,
            v["totals"]["rms_tracking_error_m"]
                .as_f64()
                .unwrap_or(f64::NAN)
                * 1e3,
        ],
        engaged_s: v["totals"]["engaged_ticks"]
            .as_f64()
            .context("summary field totals.engaged_ticks missing")?
            * v["loop_timing"]["nominal_period_us"]
                .as_f64()
                .context("summary field loop_timing.nominal_period_us missing")?
            * 1e-6,
        state_loss: if sent + lost > 0.0 {
            lost / (sent + lost)
        } else {
            0.0
        },
        slave_fault: None,
        slave_tick_max_ms: None,
    })
}

fn row_line(r: &WanRow) -> String {
    let session = r
        .session
        .as_ref()
        .map_or("no session | — | — | — | — | —".into(), |x| {
            format!(
                "{:.1} / {:.1} / {:.1} | {:.1} / {:.1} / {:.1} (≤ {:.1}) | {} | {:.1} / {:.1} | {:.1} | {:.1} / {:.1}",
                x.command_age_ms[0],
                x.command_age_ms[1],
                x.command_age_ms[2],
                x.command_age_emulated_ms[0],
                x.command_age_emulated_ms[1],
                x.command_age_emulated_ms[2],
                x.command_age_bound_ms,
                x.slave_tick_max_ms
                    .map_or("—".into(), |t| format!("{t:.1}")),
                x.state_age_ms[0],
                x.state_age_ms[1],
                x.engaged_s,
                x.tracking_mm[0],
                x.tracking_mm[1],
            ) + &x
                .slave_fault
                .as_ref()
                .map_or(String::new(), |f| format!(", slave fault {f}"))
        });
    format!(
        "| {} | {} | {:.2} / {:.2} / {:.2} / {:.1} | {:.2} / {:.2} | {:+.2} / {:+.2} | {:.2} % / {:.2} % | {} | {} |",
        r.scenario,
        r.transport,
        r.rtt_ms[0],
        r.rtt_ms[1],
        r.rtt_ms[2],
        r.rtt_ms[3],
        r.emulated_rtt_ms[0],
        r.emulated_rtt_ms[1],
        r.overhead_ms[0],
        r.overhead_ms[1],
        r.loss_seen * 100.0,
        r.loss_configured * 100.0,
        r.tracking_mm
            .map_or("—".into(), |t| format!("{:.1} / {:.1}", t[0], t[1])),
        session,
    )
}

fn markdown(rows: &[WanRow], args: &WanArgs) -> String {
    let mut s = format!(
        "Probes at {} Hz for {} s per row, through the user-space emulator (both directions impaired); \
         then a real master runs experiment A through the same path (ages through its clock-offset \
         estimate; the emulated command age is the impairment model's own, with loss and bunching \
         and no queue; the bound is one-way delay + jitter + 2 command periods).\n\n\
         | scenario | transport | RTT p50 / p99 / p99.9 / max (ms) | emulated p50 / p99 (ms) | overhead p50 / p99 (ms) | loss seen / configured | harness exp. A max / RMS (mm) | command age at slave p50 / p99 / max (ms) | emulated p50 / p99 / max (bound) (ms) | slave's longest tick (ms) | state age at render p50 / p99 (ms) | real exp. A engaged (s) | real exp. A slave tracking max / RMS (mm) |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
        args.rate, args.seconds
    );
    for r in rows {
        s.push_str(&row_line(r));
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_emulated_command_age_is_the_delay_plus_the_tick_wait_and_loss_adds_periods() {
        // A plain 10 ms delay: every age is within one tick above it, the wait for the tick
        // spread over the whole period.
        let plain =
            emulated_command_age_ms(&Impairment::delay(0.010, 0.0), 1000.0, 1000.0).unwrap();
        assert!((plain[0] - 10.5).abs() < 0.1, "{plain:?}");
        assert!(plain[1] > 10.95 && plain[2] < 11.0 + 1e-9, "{plain:?}");
        // Jitter without reordering bunches arrivals: the age reaches delay + jitter + a
        // period or so, never more than the bound plus a period.
        let jitter =
            emulated_command_age_ms(&Impairment::delay(0.010, 0.001), 1000.0, 1000.0).unwrap();
        assert!(
            jitter[2] > plain[2] && jitter[2] <= 13.0 + 1e-9,
            "{jitter:?}"
        );
        // 10 % loss: runs of lost commands push the tail past the bound, with no queue.
        let lossy = emulated_command_age_ms(
            &Impairment {
                loss: LossModel::Random { probability: 0.1 },
                ..Impairment::delay(0.010, 0.0)
            },
            1000.0,
            1000.0,
        )
        .unwrap();
        assert!(lossy[2] > 12.0, "{lossy:?}");
        assert!((lossy[0] - plain[0]).abs() < 1.0, "{lossy:?} vs {plain:?}");
    }
}
