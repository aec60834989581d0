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
//! tracking from what the machine does. The 500 ms and Analog-1-like scenarios also run the
//! contact task over UDP on the real programs (`contact`).
//!
//! The parts: `rows` (scenarios and result rows), `expected` (the emulated references),
//! `slave` and `session` (the two programs of a row), `contact` (the contact rows), `report`
//! (the Markdown table); this module runs them.

mod contact;
mod expected;
mod report;
mod rows;
mod session;
mod slave;

pub use rows::{scenarios, ContactRow, SessionRow, WanRow, WanScenario};

use crate::programs::build_siblings;
use anyhow::Context;
use std::path::PathBuf;
use std::time::Duration;
use teleop_kinematics::baxter::Side;
use teleop_master::bench::{run as run_bench, BenchConfig};
use teleop_protocol::link::LinkConfig;

use expected::{emulated_rtt_ms, tracking};
use report::{markdown, row_line};
use rows::{BLACKOUT_START_S, SLAVE_RATE_HZ};
use session::{master_session, start_proxy};
use slave::{fault_in_log, slave_tick_max_ms, BenchSlave, QuicFiles};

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
    /// Skip the contact task on the real programs (the 500 ms and Analog-1-like UDP rows).
    #[arg(long)]
    pub no_contact: bool,
    /// Only the scenarios whose name contains one of these (e.g. `50`, `blackout`).
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Run the slave's control loop and the master's haptic loop under SCHED_FIFO (both fall
    /// back to normal priority, with a warning, where it is not permitted).
    #[arg(long)]
    pub realtime: bool,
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
                auth: Default::default(),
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
                contact: None,
            };
            let log_start = slave.log_start;
            slave.stop();
            if let Some(x) = row.session.as_mut() {
                x.slave_tick_max_ms = slave_tick_max_ms(&slave_log_path, log_start);
            }
            if let (Some(path), "udp", false) =
                (&sc.contact, transport_name.as_str(), args.no_contact)
            {
                match contact::contact_row(path, &slave_log_path, args.realtime) {
                    Ok(c) => row.contact = Some(c),
                    Err(e) => eprintln!("contact task, {} over udp: {e:#}", sc.name),
                }
            }
            eprintln!("{}", row_line(&row));
            rows.push(row);
        }
    }
    let mut md = markdown(&rows, args.rate, args.seconds);
    let contacts: Vec<(String, ContactRow)> = rows
        .iter()
        .filter_map(|r| r.contact.clone().map(|c| (r.scenario.clone(), c)))
        .collect();
    if !contacts.is_empty() {
        md.push('\n');
        md.push_str(&contact::markdown(&contacts));
    }
    println!("{md}");
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_vec_pretty(&rows)?)?;
    }
    if let Some(p) = &args.markdown {
        std::fs::write(p, &md)?;
    }
    Ok(())
}
