//! `teleop-lab bench`: link benchmarks.
//!
//! `bench link` runs, in one process and one run, a raw zenoh ping-pong and the protocol's
//! probe path side by side on loopback (see `teleop_protocol::link::bench`) and reports both
//! RTT distributions and their ratio. The target is our p50 within 1.2× of raw zenoh's.

use anyhow::Context as _;
use std::time::Duration;
use teleop_protocol::link::bench::{run_ping_pong, ArmReport, PingPongConfig, PingPongReport};

/// The p50 ratio the probe path must stay within.
pub const TARGET_P50_RATIO: f64 = 1.2;

/// Arguments of `teleop-lab bench`.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Which benchmark.
    #[command(subcommand)]
    pub command: BenchCommand,
}

/// The benchmarks of `teleop-lab bench`.
#[derive(Debug, clap::Subcommand)]
pub enum BenchCommand {
    /// Raw zenoh ping-pong vs the Probe path through our codec and link, side by side on
    /// loopback.
    Link(LinkBenchArgs),
    /// The link over emulated long-distance paths (delay, jitter, loss, blackout) on UDP, QUIC
    /// and TCP: RTT against the emulated RTT, loss, and experiment A's error per scenario.
    Wan(super::bench_wan::WanArgs),
    /// Many sessions through one zenohd (1, 2, 5, 10, 25: real pairs, then generated ones)
    /// against direct peer to peer, and two routers meshed across an emulated WAN against
    /// one: command age at the slave, loss, the router's CPU and memory.
    Fleet(super::bench_fleet::FleetArgs),
}

/// Arguments of `teleop-lab bench link`.
#[derive(Debug, clap::Args)]
pub struct LinkBenchArgs {
    /// Measured round trips per arm.
    #[arg(long, default_value_t = 10_000)]
    pub samples: usize,
    /// Unmeasured round trips per arm first.
    #[arg(long, default_value_t = 1_000)]
    pub warmup: usize,
    /// Alternations between the two arms.
    #[arg(long, default_value_t = 10)]
    pub rounds: usize,
    /// Pause between a pong and the next ping, microseconds (0: back to back; 1000 mimics
    /// the 1 kHz control loop).
    #[arg(long, default_value_t = 0)]
    pub interval_us: u64,
    /// Milliseconds to wait for a pong before counting it lost.
    #[arg(long, default_value_t = 100)]
    pub reply_timeout_ms: u64,
    /// Loopback endpoint to listen on (default: a free port on 127.0.0.1).
    #[arg(long)]
    pub endpoint: Option<String>,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Exit with an error when the p50 ratio exceeds the target.
    #[arg(long)]
    pub check: bool,
}

/// Runs `teleop-lab bench`.
pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    match args.command {
        BenchCommand::Link(link) => run_link(link),
        BenchCommand::Wan(wan) => super::bench_wan::run(wan),
        BenchCommand::Fleet(fleet) => super::bench_fleet::run(fleet),
    }
}

fn run_link(args: LinkBenchArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.samples > 0, "--samples must be at least 1");
    let config = PingPongConfig {
        samples: args.samples,
        warmup: args.warmup,
        rounds: args.rounds,
        interval: Duration::from_micros(args.interval_us),
        reply_timeout: Duration::from_millis(args.reply_timeout_ms),
        endpoint: args.endpoint,
    };
    let report = run_ping_pong(&config).context("link benchmark failed")?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", render(&report));
    }
    if args.check {
        anyhow::ensure!(
            report.p50_ratio <= TARGET_P50_RATIO,
            "probe p50 is {:.2}x raw zenoh p50, above the {TARGET_P50_RATIO}x target",
            report.p50_ratio
        );
    }
    Ok(())
}

fn us(ns: i64) -> f64 {
    ns as f64 / 1e3
}

fn row(arm: &ArmReport) -> String {
    format!(
        "{:<10} {:>4}/{:<4} {:>7} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>6}\n",
        arm.name,
        arm.ping_bytes,
        arm.pong_bytes,
        arm.rtt.count,
        us(arm.rtt.p50_ns),
        us(arm.rtt.p90_ns),
        us(arm.rtt.p99_ns),
        us(arm.rtt.p999_ns),
        us(arm.rtt.max_ns),
        arm.lost,
    )
}

/// The report as a text table (RTT in microseconds).
pub fn render(report: &PingPongReport) -> String {
    let mut out = format!(
        "link ping-pong on {} (interval {} us), RTT in us\n",
        report.endpoint, report.interval_us
    );
    out.push_str(&format!(
        "{:<10} {:>9} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>6}\n",
        "arm", "bytes", "count", "p50", "p90", "p99", "p99.9", "max", "lost"
    ));
    out.push_str(&row(&report.raw));
    out.push_str(&row(&report.probe));
    let verdict = if report.p50_ratio <= TARGET_P50_RATIO {
        "within"
    } else {
        "above"
    };
    out.push_str(&format!(
        "probe arm sealed and verified with session keys (HMAC-SHA-256 tags both ways): \
         {} probes and {} replies failed their tag\n",
        report.probes_unauthenticated, report.replies_unauthenticated
    ));
    out.push_str(&format!(
        "probe/raw: p50 {:.2}x, p99 {:.2}x ({verdict} the {TARGET_P50_RATIO}x p50 target)\n",
        report.p50_ratio, report.p99_ratio
    ));
    out
}
