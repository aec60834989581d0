//! `teleop-lab demo`: the main job. A `teleop-slave` (physics simulator of the Baxter arm) and
//! a `teleop-master` (a simulated operator running the paper's experiment A) as two processes
//! over loopback zenoh, a passive observer recording the session, then a summary and figures.

use crate::figures;
use crate::programs::{build_siblings, ensure_dir, free_tcp_port, program, ChildGuard};
use crate::session_observer::{trace_from_file, Observer};
use anyhow::{bail, Context};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use teleop_protocol::keys::KeySpace;

/// Arguments of `teleop-lab demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// The longest the operator works, s; the session ends earlier when its script does
    /// (experiment-a after 10.5 s), so only a shorter time changes the demo.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Operator script (experiment-a, circle, figure-eight, push-down, hold).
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
}

/// The demo's figures of merit.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DemoSummary {
    /// Seconds the slave was engaged (as seen in its states).
    pub engaged_s: f64,
    /// Largest position error while engaged, m.
    pub max_error_m: f64,
    /// RMS position error while engaged, m.
    pub rms_error_m: f64,
    /// Master's RTT p50, µs.
    pub rtt_p50_us: f64,
    /// Master's RTT p99, µs.
    pub rtt_p99_us: f64,
    /// Haptic loop period deviation p50, µs.
    pub loop_deviation_p50_us: f64,
    /// Haptic loop period deviation p99, µs.
    pub loop_deviation_p99_us: f64,
    /// Largest force written to the stylus, N.
    pub max_force_n: f64,
    /// Figures written.
    pub figures: Vec<PathBuf>,
}

fn json_f64(v: &serde_json::Value, path: &[&str]) -> f64 {
    path.iter()
        .try_fold(v, |v, k| v.get(k))
        .and_then(|v| v.as_f64())
        .unwrap_or(f64::NAN)
}

/// Runs the demo.
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 3600.0,
        "--seconds must be in (0, 3600]"
    );
    anyhow::ensure!(
        args.view_wait_s.is_finite() && args.view_wait_s >= 0.0,
        "--view-wait-s must be a number of seconds"
    );
    let foxglove = if args.view {
        Some(crate::live_view::server::parse_address(&args.foxglove)?)
    } else {
        None
    };
    build_siblings(&["teleop-master", "teleop-slave"], !cfg!(debug_assertions))?;
    let master_exe = program("teleop-master")?;
    let slave_exe = program("teleop-slave")?;
    let out = ensure_dir(&args.out)?;
    let port = match args.port {
        Some(p) => p,
        None => free_tcp_port()?,
    };
    let endpoint = format!("tcp/127.0.0.1:{port}");
    eprintln!(
        "demo: slave listens on {endpoint}; output in {}",
        out.display()
    );

    let mut slave = ChildGuard::spawn(
        "teleop-slave",
        Command::new(&slave_exe)
            .args([
                "run", "--arm", "sim", "--side", "left", "--listen", &endpoint,
            ])
            .stdin(Stdio::null()),
    )?;
    wait_for_port(port, Duration::from_secs(20)).context("the slave did not start listening")?;

    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("tokio runtime")?;
    let keys = KeySpace::new("baxter", "left")?;
    let recording = out.join("session.mcap");
    let observer_endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port()?);
    let observer = runtime.block_on(Observer::start(
        &endpoint,
        &observer_endpoint,
        &keys,
        &recording,
        foxglove,
    ))?;
    if let Some(addr) = observer.foxglove_addr() {
        eprintln!(
            "demo: live view on ws://{addr}: open Foxglove (or Lichtblick) on it with the layout \
             deploy/foxglove/teleop-layout.json; the operator starts when a viewer connects \
             (at most {:.0} s)",
            args.view_wait_s
        );
        let deadline = Instant::now() + Duration::from_secs_f64(args.view_wait_s);
        while observer.viewers() == 0 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(100));
        }
        // A viewer subscribes right after it connects; give it a moment to see the start.
        if observer.viewers() > 0 {
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    let master_summary = out.join("master-summary.json");
    let started = Instant::now();
    let mut master = ChildGuard::spawn(
        "teleop-master",
        Command::new(&master_exe)
            .args(["run", "--device", "sim", "--script", &args.script])
            .args(["--mode", &args.mode, "--connect", &endpoint])
            .args(["--connect", &observer_endpoint])
            .arg("--seconds")
            .arg(args.seconds.to_string())
            .arg("--summary-json")
            .arg(&master_summary)
            .stdin(Stdio::null()),
    )?;
    let limit = Duration::from_secs_f64(args.seconds + 40.0);
    let status = master
        .wait_timeout(limit)?
        .with_context(|| format!("the master did not finish within {limit:?}"))?;
    let run_s = started.elapsed().as_secs_f64();
    let slave_status = slave.stop(Duration::from_secs(5));
    let rec_summary = runtime.block_on(observer.finish())?;
    if !status.success() {
        bail!("teleop-master exited with {status}");
    }
    let slave_status = slave_status?;
    if !slave_status.success() {
        bail!("teleop-slave exited with {slave_status} after SIGINT");
    }

    let (_, trace) = trace_from_file(&recording, 50.0, 3.3)?;
    if trace.is_empty() {
        bail!(
            "the slave never reported Engaged (recorded {:?}); see the programs' output above",
            rec_summary.messages
        );
    }
    let errors: Vec<f64> = trace.iter().map(|s| s.error_m()).collect();
    let max_error_m = errors.iter().cloned().fold(0.0, f64::max);
    let rms_error_m = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    let engaged_s = trace.last().map_or(0.0, |l| l.t_s) - trace[0].t_s;
    let ms: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&master_summary)
            .with_context(|| format!("reading {}", master_summary.display()))?,
    )
    .context("the master's summary is not JSON")?;
    let figs = figures::trace_figures(&out, &trace)?;
    let summary = DemoSummary {
        engaged_s,
        max_error_m,
        rms_error_m,
        rtt_p50_us: json_f64(&ms, &["rtt", "p50_us"]),
        rtt_p99_us: json_f64(&ms, &["rtt", "p99_us"]),
        loop_deviation_p50_us: json_f64(&ms, &["loop_timing", "period_deviation", "p50_us"]),
        loop_deviation_p99_us: json_f64(&ms, &["loop_timing", "period_deviation", "p99_us"]),
        max_force_n: json_f64(&ms, &["totals", "max_force_n"]),
        figures: figs,
    };
    std::fs::write(
        out.join("demo-summary.json"),
        serde_json::to_vec_pretty(&summary)?,
    )?;
    println!();
    println!(
        "demo: {:.1} s of teleoperation ({run_s:.1} s wall), {} states and {} commands recorded",
        summary.engaged_s,
        rec_summary
            .messages
            .get(teleop_record::messages::TOPIC_STATE)
            .unwrap_or(&0),
        rec_summary
            .messages
            .get(teleop_record::messages::TOPIC_COMMAND)
            .unwrap_or(&0),
    );
    println!(
        "  position error   max {:6.2} mm   RMS {:6.2} mm   (paper: max ≤ 100 mm)",
        summary.max_error_m * 1e3,
        summary.rms_error_m * 1e3
    );
    println!(
        "  round trip       p50 {:6.0} µs   p99 {:6.0} µs",
        summary.rtt_p50_us, summary.rtt_p99_us
    );
    println!(
        "  haptic loop      period deviation p50 {:.1} µs, p99 {:.1} µs",
        summary.loop_deviation_p50_us, summary.loop_deviation_p99_us
    );
    println!("  force            max {:.2} N", summary.max_force_n);
    println!("  recording        {}", recording.display());
    for f in &summary.figures {
        println!("  figure           {}", f.display());
    }
    Ok(())
}

fn wait_for_port(port: u16, timeout: Duration) -> anyhow::Result<()> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    bail!("nothing listens on 127.0.0.1:{port} after {timeout:?}")
}
