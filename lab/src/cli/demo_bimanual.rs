//! `teleop-lab demo --bimanual`: both arms of one Baxter at once, as the robot runs them.
//!
//! Why a demo of its own: two arms are two slave processes (one per arm, each with its own
//! session, master and watchdog) that keep clear of each other through `[clearance]`
//! (ARCHITECTURE.md, "Two arms, one robot"); what a user should see is both arms following
//! their operators with the guard on. Two `teleop-slave`s (physics simulator, `--side left`
//! and `--side right`, each naming the other as its sibling) and two `teleop-master`s: the
//! left one runs experiment A, the right one experiment A mirrored (the stylus's x reversed
//! about the script's centre, written as a pose recording the simulated hand follows). One
//! passive observer per arm records its session; the summary gives each arm's error and each
//! master's loop periods, as the one-arm demo does. With `--view`, one Foxglove server serves
//! both observers' views (`FoxgloveServer::start_arms`): each arm's channels under `/left`
//! and `/right`, both arms' frames under the one base frame, so one 3-D panel shows both.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use teleop_master::device::sim::script::Script;
use teleop_protocol::keys::KeySpace;

use super::demo_args::{DemoArgs, PREFIX};
use crate::live_view::FoxgloveServer;
use crate::programs::{build_siblings, ensure_dir, free_tcp_port, program, ChildGuard};
use crate::session_observer::{trace_from_file, Observer};

/// The arms, in the order they start.
const ARMS: [&str; 2] = ["left", "right"];

/// Experiment A mirrored for the right hand: the script sampled every 10 ms, its x (the
/// operator's right) reversed about the script's centre; positions only (the demo runs the
/// position task, which does not follow the stylus's turn).
fn mirrored_experiment_a_csv() -> anyhow::Result<String> {
    let script = Script::named("experiment-a")?;
    let cx = script.center_m.x;
    let mut csv = String::from("t_s,x_m,y_m,z_m\n");
    let mut hint = 0;
    let n = (script.duration_s() / 0.01).ceil() as usize;
    for i in 0..=n {
        let t = i as f64 * 0.01;
        let p = script.target_at(t, &mut hint).position_m;
        csv.push_str(&format!(
            "{t:.3},{:.6},{:.6},{:.6}\n",
            2.0 * cx - p.x,
            p.y,
            p.z
        ));
    }
    Ok(csv)
}

/// One arm's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ArmSummary {
    /// `left` or `right`.
    pub arm: String,
    /// Seconds the slave was engaged (its states).
    pub engaged_s: f64,
    /// Largest position error while engaged, m.
    pub max_error_m: f64,
    /// RMS position error while engaged, m.
    pub rms_error_m: f64,
    /// The master's round trip p50 and p99, µs.
    pub rtt_p50_us: f64,
    /// See `rtt_p50_us`.
    pub rtt_p99_us: f64,
    /// The master's haptic loop period deviation p50 and p99, µs.
    pub loop_deviation_p50_us: f64,
    /// See `loop_deviation_p50_us`.
    pub loop_deviation_p99_us: f64,
}

fn json_f64(v: &serde_json::Value, path: &[&str]) -> f64 {
    path.iter()
        .try_fold(v, |v, k| v.get(k))
        .and_then(|v| v.as_f64())
        .unwrap_or(f64::NAN)
}

/// Runs the two-arm demo.
pub fn run(args: &DemoArgs) -> anyhow::Result<()> {
    build_siblings(&["teleop-master", "teleop-slave"], !cfg!(debug_assertions))?;
    let master_exe = program("teleop-master")?;
    let slave_exe = program("teleop-slave")?;
    let out = ensure_dir(&args.out)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("tokio runtime")?;

    // The slaves: each listens on its own port; the right one also connects to the left
    // one, so that each reads the other's states.
    let endpoints: Vec<String> = ARMS
        .iter()
        .map(|_| Ok(format!("tcp/127.0.0.1:{}", free_tcp_port()?)))
        .collect::<anyhow::Result<_>>()?;
    // One identity for the robot, held by both slaves: the states they tell each other for
    // the guard are tagged with the key both derive from it.
    let robot_key = out.join("robot.key");
    if !robot_key.exists() {
        teleop_protocol::auth::files::write_identity(
            &robot_key,
            &teleop_protocol::auth::Identity::generate(),
            "the demo's robot",
        )?;
    }
    let mut slaves = Vec::new();
    for (i, arm) in ARMS.iter().enumerate() {
        let sibling = ARMS[1 - i];
        let config = out.join(format!("slave-{arm}.toml"));
        std::fs::write(
            &config,
            format!(
                "[clearance]\nsibling_arm = \"{sibling}\"\nclearance_m = 0.05\n\
                 [auth]\nidentity_key_file = {:?}\n",
                robot_key.display().to_string()
            ),
        )?;
        let mut cmd = Command::new(&slave_exe);
        cmd.args([
            "run",
            "--arm",
            "sim",
            "--side",
            arm,
            "--listen",
            &endpoints[i],
        ])
        .arg("--config")
        .arg(&config)
        .stdin(Stdio::null());
        if i == 1 {
            cmd.args(["--connect", &endpoints[0]]);
        }
        let label = format!("{arm:<6}");
        slaves.push(ChildGuard::spawn_labelled(
            "teleop-slave",
            &label,
            &mut cmd,
        )?);
        wait_listening(&endpoints[i])?;
    }
    println!(
        "{PREFIX}two slaves (left, right) listen on {} and {}; output in {}",
        endpoints[0],
        endpoints[1],
        out.display()
    );

    // With --view: one Foxglove server for both arms, each arm's channels under its name.
    let server = if args.view {
        let addr = crate::live_view::server::parse_address(&args.foxglove)?;
        let prefixes: Vec<String> = ARMS.iter().map(|a| format!("/{a}")).collect();
        let prefixes: Vec<&str> = prefixes.iter().map(String::as_str).collect();
        Some(runtime.block_on(FoxgloveServer::start_arms(
            addr,
            "teleop-lab demo --bimanual",
            &prefixes,
        ))?)
    } else {
        None
    };

    // One observer per arm, a direct peer of its slave.
    let mut observers = Vec::new();
    let mut observer_endpoints = Vec::new();
    for (i, arm) in ARMS.iter().enumerate() {
        let listen = format!("tcp/127.0.0.1:{}", free_tcp_port()?);
        let keys = KeySpace::new("baxter", arm)?;
        let recording = out.join(format!("session-{arm}.mcap"));
        let live = server
            .as_ref()
            .map(|s| s.sink_of(i, crate::live_view::unix_offset_ns()));
        observers.push(runtime.block_on(Observer::start_sharing(
            &endpoints[i],
            &listen,
            &keys,
            &recording,
            live,
        ))?);
        observer_endpoints.push(listen);
    }
    if let Some(s) = &server {
        println!(
            "{PREFIX}live view of both arms on ws://{}: open Foxglove (or Lichtblick) on it; \
             each arm's channels are under /left and /right, both arms' frames in one 3-D \
             panel; the operators start when a viewer connects (at most {:.0} s)",
            s.local_addr(),
            args.view_wait_s
        );
        let until = Instant::now() + Duration::from_secs_f64(args.view_wait_s);
        while s.client_count() == 0 && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(50));
        }
        // A viewer subscribes right after it connects; give it a moment to see the start.
        if s.client_count() > 0 {
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    let mirrored = out.join("experiment-a-mirrored.csv");
    std::fs::write(&mirrored, mirrored_experiment_a_csv()?)?;
    let started = Instant::now();
    let mut masters = Vec::new();
    for (i, arm) in ARMS.iter().enumerate() {
        let config = out.join(format!("master-{arm}.toml"));
        std::fs::write(&config, format!("[link]\narm = \"{arm}\"\n"))?;
        let mut cmd = Command::new(&master_exe);
        cmd.args(["run", "--device", "sim", "--mode", &args.mode])
            .arg("--config")
            .arg(&config)
            .args([
                "--connect",
                &endpoints[i],
                "--connect",
                &observer_endpoints[i],
            ])
            .arg("--seconds")
            .arg(args.seconds.to_string())
            .arg("--summary-json")
            .arg(out.join(format!("master-summary-{arm}.json")))
            .stdin(Stdio::null());
        if i == 0 {
            cmd.args(["--script", &args.script]);
        } else {
            cmd.arg("--recording").arg(&mirrored);
        }
        let label = format!("m.{arm:<4}");
        masters.push(ChildGuard::spawn_labelled(
            "teleop-master",
            &label,
            &mut cmd,
        )?);
    }
    let limit = Duration::from_secs_f64(args.seconds + 40.0);
    for (m, arm) in masters.iter_mut().zip(ARMS) {
        let status = m
            .wait_timeout(limit)?
            .with_context(|| format!("the {arm} master did not finish within {limit:?}"))?;
        if !status.success() {
            bail!("the {arm} master exited with {status}");
        }
    }
    let run_s = started.elapsed().as_secs_f64();
    for (s, arm) in slaves.iter_mut().zip(ARMS) {
        let status = s.stop(Duration::from_secs(5))?;
        if !status.success() {
            bail!("the {arm} slave exited with {status} after SIGINT");
        }
    }
    let mut summaries = Vec::new();
    for (o, arm) in observers.into_iter().zip(ARMS) {
        runtime.block_on(o.finish())?;
        summaries.push(arm_summary(&out, arm)?);
    }
    if let Some(s) = server {
        runtime.block_on(s.stop());
    }
    std::fs::write(
        out.join("demo-bimanual-summary.json"),
        serde_json::to_vec_pretty(&summaries)?,
    )?;
    println!("{PREFIX}both arms, {run_s:.1} s wall, clearance 50 mm between them");
    for s in &summaries {
        println!(
            "{PREFIX}  {:<5}  {:.1} s engaged   position error max {:6.2} mm  RMS {:6.2} mm   \
             round trip p50 {:5.0} µs  p99 {:5.0} µs   haptic loop period deviation p50 {:.1} µs, p99 {:.1} µs",
            s.arm,
            s.engaged_s,
            s.max_error_m * 1e3,
            s.rms_error_m * 1e3,
            s.rtt_p50_us,
            s.rtt_p99_us,
            s.loop_deviation_p50_us,
            s.loop_deviation_p99_us
        );
    }
    println!(
        "{PREFIX}  summary {}",
        out.join("demo-bimanual-summary.json").display()
    );
    Ok(())
}

/// The slave at `endpoint` accepts connections (within 20 s).
fn wait_listening(endpoint: &str) -> anyhow::Result<()> {
    let port: u16 = endpoint
        .rsplit(':')
        .next()
        .and_then(|p| p.parse().ok())
        .context("no port in the endpoint")?;
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        if Instant::now() > deadline {
            bail!("the slave never listened on {endpoint}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

/// One arm's figures, from its observer's recording and its master's summary.
fn arm_summary(out: &Path, arm: &str) -> anyhow::Result<ArmSummary> {
    let recording: PathBuf = out.join(format!("session-{arm}.mcap"));
    let (_, trace) = trace_from_file(&recording, 50.0, 3.3)?;
    if trace.is_empty() {
        bail!("the {arm} slave never reported Engaged; see the programs' output above");
    }
    let errors: Vec<f64> = trace.iter().map(|s| s.error_m()).collect();
    let ms: serde_json::Value = serde_json::from_slice(
        &std::fs::read(out.join(format!("master-summary-{arm}.json")))
            .with_context(|| format!("the {arm} master's summary"))?,
    )?;
    Ok(ArmSummary {
        arm: arm.to_owned(),
        engaged_s: trace.last().map_or(0.0, |l| l.t_s) - trace[0].t_s,
        max_error_m: errors.iter().cloned().fold(0.0, f64::max),
        rms_error_m: (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt(),
        rtt_p50_us: json_f64(&ms, &["rtt", "p50_us"]),
        rtt_p99_us: json_f64(&ms, &["rtt", "p99_us"]),
        loop_deviation_p50_us: json_f64(&ms, &["loop_timing", "period_deviation", "p50_us"]),
        loop_deviation_p99_us: json_f64(&ms, &["loop_timing", "period_deviation", "p99_us"]),
    })
}
