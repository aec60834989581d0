//! `teleop-lab bench wan`: the link over emulated long-distance paths.
//!
//! One real `teleop-slave` listens on UDP and TCP; for each transport and each scenario a
//! user-space proxy (`crate::netem`) adds the scenario's impairment in both directions, and the
//! master's probe benchmark (`teleop_master::bench`, the same code as `teleop-master bench`)
//! measures round trips through it. The emulated RTT distribution comes from the same
//! impairment model, sampled, so "our overhead" is measured minus emulated at each quantile.
//! Experiment A's tracking error under each scenario comes from the deterministic harness
//! with the same impairment.

use crate::harness::{self, ArmBackend, LinkScenario, Scenario};
use crate::link_model::{Blackout, Fate, Impairer, Impairment, LossModel};
use crate::netem::{ProxyConfig, TcpProxy, UdpProxy};
use crate::procs::{build_siblings, free_tcp_port, free_udp_port, program, ChildGuard};
use anyhow::Context;
use std::net::SocketAddr;
use std::path::PathBuf;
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
    /// Transports to measure (udp, tcp).
    #[arg(long, value_delimiter = ',', default_value = "udp,tcp")]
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
}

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
}

fn emulated_rtt_ms(imp: &Impairment) -> anyhow::Result<[f64; 3]> {
    let no_loss = Impairment {
        loss: LossModel::None,
        blackouts: Vec::new(),
        ..imp.clone()
    };
    let mut fwd = Impairer::new(no_loss.clone(), 11, 0)?;
    let mut back = Impairer::new(no_loss, 12, 0)?;
    let mut rtts: Vec<f64> = (0..20_000u64)
        .filter_map(|i| {
            // Probes 1 ms apart, as the benchmark sends them.
            let t = i * 1_000_000;
            match (fwd.decide(t, 30), back.decide(t, 30)) {
                (Fate::Deliver { at_ns: a, .. }, Fate::Deliver { at_ns: b, .. }) => {
                    Some(((a - t) + (b - t)) as f64 * 1e-6)
                }
                _ => None,
            }
        })
        .collect();
    rtts.sort_by(f64::total_cmp);
    let q = |p: f64| rtts[((rtts.len() - 1) as f64 * p).round() as usize];
    Ok([q(0.5), q(0.99), q(0.999)])
}

fn tracking(imp: &Impairment) -> anyhow::Result<[f64; 2]> {
    let r = harness::run(&Scenario {
        arm: ArmBackend::Physics,
        link: LinkScenario::symmetric(imp.clone()),
        ..Scenario::default()
    })?;
    Ok([r.metrics.max_error_m * 1e3, r.metrics.rms_error_m * 1e3])
}

/// Runs `teleop-lab bench wan`.
pub fn run(args: WanArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.seconds.is_finite() && args.seconds >= 1.0,
        "--seconds must be ≥ 1"
    );
    build_siblings(&["teleop-slave"], !cfg!(debug_assertions))?;
    let udp_port = free_udp_port()?;
    let tcp_port = free_tcp_port()?;
    let mut slave = ChildGuard::spawn(
        "teleop-slave",
        Command::new(program("teleop-slave")?)
            .args(["run", "--arm", "kinematic", "--rate-hz", "1000"])
            .args(["--listen", &format!("udp/127.0.0.1:{udp_port}")])
            .args(["--listen", &format!("tcp/127.0.0.1:{tcp_port}")])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    )?;
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", tcp_port)).is_err() {
        anyhow::ensure!(Instant::now() < deadline, "the slave never listened");
        std::thread::sleep(Duration::from_millis(20));
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let mut rows = Vec::new();
    for sc in scenarios() {
        let tracking_mm = if args.no_tracking {
            None
        } else {
            Some(tracking(&sc.impairment)?)
        };
        let emulated = emulated_rtt_ms(&sc.impairment)?;
        let one_way_loss = sc.impairment.loss.mean_loss();
        for transport in &args.transports {
            let upstream: SocketAddr = match transport.as_str() {
                "udp" => format!("127.0.0.1:{udp_port}"),
                "tcp" => format!("127.0.0.1:{tcp_port}"),
                other => anyhow::bail!("unknown transport `{other}` (udp, tcp)"),
            }
            .parse()?;
            let cfg = ProxyConfig {
                listen: "127.0.0.1:0".parse()?,
                upstream,
                forward: sc.impairment.clone(),
                backward: sc.impairment.clone(),
                seed: 3,
                max_duration: Duration::from_secs_f64(args.seconds + 30.0),
                tcp_retransmit_s: 0.2,
            };
            // Keep the proxy alive for the measurement.
            let (endpoint, _udp, _tcp) = match transport.as_str() {
                "udp" => {
                    let p = UdpProxy::start(cfg)?;
                    (format!("udp/{}", p.local_addr()), Some(p), None)
                }
                _ => {
                    let p = TcpProxy::start(cfg)?;
                    (format!("tcp/{}", p.local_addr()), None, Some(p))
                }
            };
            let bench = BenchConfig {
                link: LinkConfig {
                    connect: vec![endpoint],
                    ..LinkConfig::default()
                },
                robot: "baxter".into(),
                arm: Side::Left,
                rate_hz: args.rate,
                // The blackout must fall inside the measured window.
                duration: Duration::from_secs_f64(if sc.impairment.blackouts.is_empty() {
                    args.seconds
                } else {
                    args.seconds.max(BLACKOUT_START_S + 4.0)
                }),
                answer_timeout: Duration::from_secs(10),
            };
            let report = runtime
                .block_on(run_bench(&bench))
                .with_context(|| format!("{} over {transport}", sc.name))?;
            let l = &report.link;
            let ms = |ns: i64| ns as f64 * 1e-6;
            let rtt = [
                ms(l.rtt.p50_ns),
                ms(l.rtt.p99_ns),
                ms(l.rtt.p999_ns),
                ms(l.rtt.max_ns),
            ];
            let row = WanRow {
                scenario: sc.name.into(),
                transport: transport.clone(),
                answers: l.answers,
                loss_seen: l.loss_ratio,
                loss_configured: 1.0 - (1.0 - one_way_loss).powi(2),
                rtt_ms: rtt,
                emulated_rtt_ms: emulated,
                overhead_ms: [rtt[0] - emulated[0], rtt[1] - emulated[1]],
                tracking_mm,
            };
            eprintln!("{}", row_line(&row));
            rows.push(row);
        }
    }
    let _ = slave.stop(Duration::from_secs(5));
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

fn row_line(r: &WanRow) -> String {
    format!(
        "| {} | {} | {:.2} / {:.2} / {:.2} / {:.1} | {:.2} / {:.2} | {:+.2} / {:+.2} | {:.2} % / {:.2} % | {} |",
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
    )
}

fn markdown(rows: &[WanRow], args: &WanArgs) -> String {
    let mut s = format!(
        "Probes at {} Hz for {} s per row, through the user-space emulator (both directions impaired).\n\n\
         | scenario | transport | RTT p50 / p99 / p99.9 / max (ms) | emulated p50 / p99 (ms) | overhead p50 / p99 (ms) | loss seen / configured | exp. A max / RMS (mm) |\n\
         |---|---|---|---|---|---|---|\n",
        args.rate, args.seconds
    );
    for r in rows {
        s.push_str(&row_line(r));
        s.push('\n');
    }
    s
}
