//! `teleop-lab netem`: run the user-space link emulator between a zenoh endpoint and its peer,
//! or measure what the emulator itself adds.

use crate::link_model::{Blackout, Impairment, LossModel};
use crate::netem::{selftest, ProxyConfig, TcpProxy, UdpProxy};
use anyhow::Context;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

/// Arguments of `teleop-lab netem`.
#[derive(Debug, clap::Args)]
pub struct NetemArgs {
    /// What to run.
    #[command(subcommand)]
    pub command: NetemCommand,
}

/// `teleop-lab netem` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum NetemCommand {
    /// Proxy one endpoint with impairments, until `--seconds` have passed.
    Run(RunArgs),
    /// Measure the emulator's own added latency (zero impairment), UDP ping-pong side by side.
    Selftest {
        /// Pings per path.
        #[arg(long, default_value_t = 5000)]
        samples: usize,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
}

/// The transport to proxy.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Proto {
    /// Datagrams (zenoh `udp/…`, and QUIC, which runs over UDP).
    Udp,
    /// A byte stream (zenoh `tcp/…`, `tls/…`).
    Tcp,
}

/// Impairments given on the command line, the same in both directions unless noted.
#[derive(Debug, Clone, clap::Args)]
pub struct ImpairmentArgs {
    /// One-way delay, ms.
    #[arg(long, default_value_t = 0.0)]
    pub delay_ms: f64,
    /// Uniform jitter (±), ms.
    #[arg(long, default_value_t = 0.0)]
    pub jitter_ms: f64,
    /// Let jitter reorder packets.
    #[arg(long)]
    pub reorder: bool,
    /// Loss probability (0–1).
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// Make loss bursty (Gilbert–Elliott) with this mean burst length, packets.
    #[arg(long)]
    pub burst: Option<f64>,
    /// Bandwidth cap, kbit/s.
    #[arg(long)]
    pub bandwidth_kbps: Option<f64>,
    /// Blackout windows `START_S:DURATION_S`, repeatable.
    #[arg(long, value_parser = parse_blackout)]
    pub blackout: Vec<Blackout>,
}

fn parse_blackout(s: &str) -> Result<Blackout, String> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| format!("blackout `{s}`: expected START_S:DURATION_S"))?;
    let start_s = a
        .parse()
        .map_err(|e| format!("blackout start `{a}`: {e}"))?;
    let duration_s = b
        .parse()
        .map_err(|e| format!("blackout duration `{b}`: {e}"))?;
    Ok(Blackout {
        start_s,
        duration_s,
    })
}

impl ImpairmentArgs {
    /// The impairment these flags describe.
    pub fn impairment(&self) -> Impairment {
        let loss = match (self.loss, self.burst) {
            (p, _) if p <= 0.0 => LossModel::None,
            (p, Some(burst)) => LossModel::bursty(p, burst),
            (p, None) => LossModel::Random { probability: p },
        };
        Impairment {
            delay_s: self.delay_ms * 1e-3,
            jitter_s: self.jitter_ms * 1e-3,
            reorder: self.reorder,
            loss,
            duplicate_probability: 0.0,
            bandwidth_bps: self.bandwidth_kbps.map(|k| k * 1e3),
            blackouts: self.blackout.clone(),
        }
    }
}

/// Arguments of `teleop-lab netem run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Transport.
    #[arg(long, value_enum)]
    pub proto: Proto,
    /// Where to listen (loopback), e.g. 127.0.0.1:7448.
    #[arg(long)]
    pub listen: SocketAddr,
    /// Where to forward (loopback), e.g. 127.0.0.1:7447.
    #[arg(long)]
    pub upstream: SocketAddr,
    /// Impairments.
    #[command(flatten)]
    pub impairment: ImpairmentArgs,
    /// Seed of the random decisions.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Stop after this many seconds.
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// TCP: the delay of a lost segment's retransmission, ms.
    #[arg(long, default_value_t = 200.0)]
    pub retransmit_ms: f64,
}

/// Runs `teleop-lab netem`.
pub fn run(args: NetemArgs) -> anyhow::Result<()> {
    match args.command {
        NetemCommand::Selftest { samples, json } => {
            let r = selftest::run(samples)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!("netem selftest, {} UDP pings per path, µs", r.samples);
                println!("  path      p50      p99");
                println!("  direct  {:7.1}  {:7.1}", r.direct_p50_us, r.direct_p99_us);
                println!(
                    "  proxied {:7.1}  {:7.1}",
                    r.proxied_p50_us, r.proxied_p99_us
                );
                println!(
                    "  added to one direction at p99: {:.1} µs (target < 50 µs)",
                    r.added_one_way_p99_us
                );
            }
            Ok(())
        }
        NetemCommand::Run(a) => {
            anyhow::ensure!(
                a.seconds.is_finite() && a.seconds > 0.0,
                "--seconds must be > 0"
            );
            let imp = a.impairment.impairment();
            let cfg = ProxyConfig {
                listen: a.listen,
                upstream: a.upstream,
                forward: imp.clone(),
                backward: imp,
                seed: a.seed,
                max_duration: Duration::from_secs_f64(a.seconds),
                tcp_retransmit_s: a.retransmit_ms * 1e-3,
            };
            let started = Instant::now();
            let counters = match a.proto {
                Proto::Udp => {
                    let p = UdpProxy::start(cfg).context("starting the UDP proxy")?;
                    eprintln!("netem: udp {} -> {}", p.local_addr(), a.upstream);
                    std::thread::sleep(Duration::from_secs_f64(a.seconds));
                    p.counters().clone()
                }
                Proto::Tcp => {
                    let p = TcpProxy::start(cfg).context("starting the TCP proxy")?;
                    eprintln!("netem: tcp {} -> {}", p.local_addr(), a.upstream);
                    std::thread::sleep(Duration::from_secs_f64(a.seconds));
                    p.counters().clone()
                }
            };
            let out = serde_json::json!({
                "seconds": started.elapsed().as_secs_f64(),
                "forward": counters.forward.snapshot(),
                "backward": counters.backward.snapshot(),
            });
            println!("{}", serde_json::to_string_pretty(&out)?);
            Ok(())
        }
    }
}
