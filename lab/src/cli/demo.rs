//! `teleop-lab demo`: the main job. A `teleop-slave` (physics simulator of the Baxter arm) and
//! a `teleop-master` (a simulated operator running the paper's experiment A) as two processes
//! over loopback zenoh, a passive observer recording the session, then a summary and figures.
//!
//! The demo supervises its two children, because a new user reads its output first and
//! must not be sent the wrong way:
//! - **A child that dies stops the demo at once**, naming it with its exit status and its
//!   last lines of stderr (a slave whose port is taken used to die unseen while the demo went
//!   on and, half a minute later, blamed the master).
//! - **SIGINT and SIGTERM stop both children**, then the demo says `interrupted after X s`
//!   and reports what was recorded until then (summary and figures), and exits 128 + the
//!   signal. No child outlives the demo, also when it is killed (see
//!   [`ChildGuard::spawn_labelled`]).
//! - **Every line names its program** (`slave  |`, `master |`, `demo   |`): the two logs
//!   interleave and read alike.

use crate::figures;
use crate::programs::{build_siblings, ensure_dir, free_tcp_port, listens_on, program, ChildGuard};
use crate::session_observer::{trace_from_file, Observer};
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use teleop_protocol::keys::KeySpace;

pub use super::demo_args::{DemoArgs, PREFIX};

/// Prints one of the demo's own lines on stdout.
macro_rules! say {
    ($($arg:tt)*) => {
        println!("{PREFIX}{}", format_args!($($arg)*))
    };
}

/// Prints one of the demo's own lines on stderr.
macro_rules! note {
    ($($arg:tt)*) => {
        eprintln!("{PREFIX}{}", format_args!($($arg)*))
    };
}

/// The demo was stopped by a signal (after reporting what it recorded); the program exits
/// 128 + the signal, as a shell expects of a process a signal ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("interrupted by signal {signal}")]
pub struct Interrupted {
    /// SIGINT or SIGTERM.
    pub signal: i32,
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
    /// Largest force written to the stylus while the slave was engaged, N (from the master's
    /// recording, as Fig. 9's longest arrow).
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

/// The signal that asked the demo to stop, if any (0: none).
#[derive(Debug, Clone)]
struct StopSignal(Arc<AtomicUsize>);

impl StopSignal {
    /// SIGINT and SIGTERM set it (a terminal's Ctrl-C also reaches the children, which stop
    /// by themselves; a SIGTERM reaches the demo only).
    fn install() -> anyhow::Result<StopSignal> {
        let flag = Arc::new(AtomicUsize::new(0));
        for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
            signal_hook::flag::register_usize(sig, Arc::clone(&flag), sig as usize)
                .context("cannot install the signal handlers")?;
        }
        Ok(StopSignal(flag))
    }

    fn get(&self) -> Option<i32> {
        match self.0.load(Ordering::Relaxed) {
            0 => None,
            s => Some(s as i32),
        }
    }
}

/// How a wait on the children ended.
enum Waited {
    /// What was waited for happened.
    Done,
    /// A child exited first.
    Died(ExitStatus),
    /// A signal asked the demo to stop.
    Interrupted(i32),
}

/// The error of a child that exited when it should not have: its name, status and last
/// lines of stderr.
fn died(child: &mut ChildGuard, status: ExitStatus, when: &str) -> anyhow::Error {
    let lines = child.last_stderr();
    let said = if lines.is_empty() {
        " (it wrote nothing to stderr)".to_owned()
    } else {
        format!("; its last lines:\n  {}", lines.join("\n  "))
    };
    anyhow::anyhow!("{} exited {when} ({status}){said}", child.name())
}

/// Waits until `done()` or `limit`, each 10 ms checking that `child` (the slave, which
/// must outlast everything the demo waits for) runs and that no signal came.
fn supervise(
    child: &mut ChildGuard,
    stop: &StopSignal,
    limit: Duration,
    mut done: impl FnMut() -> bool,
) -> anyhow::Result<Waited> {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(sig) = stop.get() {
            return Ok(Waited::Interrupted(sig));
        }
        if done() {
            return Ok(Waited::Done);
        }
        if let Some(status) = child.wait_timeout(Duration::ZERO)? {
            return Ok(Waited::Died(status));
        }
        if Instant::now() >= deadline {
            bail!("still waiting after {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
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
    if args.bimanual {
        anyhow::ensure!(
            args.export.is_none() && args.port.is_none(),
            "--bimanual runs without --export and --port"
        );
        return super::demo_bimanual::run(&args);
    }
    let stop = StopSignal::install()?;
    build_siblings(&["teleop-master", "teleop-slave"], !cfg!(debug_assertions))?;
    let master_exe = program("teleop-master")?;
    let slave_exe = program("teleop-slave")?;
    let out = ensure_dir(&args.out)?;
    let port = match args.port {
        Some(p) => p,
        None => free_tcp_port()?,
    };
    let endpoint = format!("tcp/127.0.0.1:{port}");
    note!("slave listens on {endpoint}; output in {}", out.display());

    let began = Instant::now();
    let mut slave = ChildGuard::spawn_labelled(
        "teleop-slave",
        "slave ",
        Command::new(&slave_exe)
            .args([
                "run", "--arm", "sim", "--side", "left", "--listen", &endpoint,
            ])
            .stdin(Stdio::null()),
    )?;
    // Its own socket: another program on the port is not the slave.
    let slave_pid = slave.id();
    match supervise(&mut slave, &stop, Duration::from_secs(20), || {
        listens_on(slave_pid, port)
    })
    .with_context(|| format!("the slave did not listen on {endpoint}"))?
    {
        Waited::Done => {}
        Waited::Died(status) => {
            return Err(died(
                &mut slave,
                status,
                &format!("before it listened on {endpoint}"),
            ))
        }
        Waited::Interrupted(signal) => {
            let _ = slave.stop(Duration::from_secs(5));
            note!(
                "interrupted after {:.1} s, before the session began",
                began.elapsed().as_secs_f64()
            );
            return Err(Interrupted { signal }.into());
        }
    }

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
        note!(
            "live view on ws://{addr}: open Foxglove (or Lichtblick) on it with the layout \
             deploy/foxglove/teleop-layout.json; the operator starts when a viewer connects \
             (at most {:.0} s)",
            args.view_wait_s
        );
        let wait = Duration::from_secs_f64(args.view_wait_s);
        let viewer_or_timeout = Instant::now() + wait;
        match supervise(&mut slave, &stop, wait + Duration::from_secs(1), || {
            observer.viewers() > 0 || Instant::now() >= viewer_or_timeout
        })? {
            Waited::Done => {}
            Waited::Died(status) => {
                let _ = runtime.block_on(observer.finish());
                return Err(died(
                    &mut slave,
                    status,
                    "while the demo waited for a viewer",
                ));
            }
            Waited::Interrupted(signal) => {
                let _ = slave.stop(Duration::from_secs(5));
                let _ = runtime.block_on(observer.finish());
                note!(
                    "interrupted after {:.1} s, before the session began",
                    began.elapsed().as_secs_f64()
                );
                return Err(Interrupted { signal }.into());
            }
        }
        // A viewer subscribes right after it connects; give it a moment to see the start.
        if observer.viewers() > 0 {
            std::thread::sleep(Duration::from_millis(500));
        }
    }

    let master_summary = out.join("master-summary.json");
    // The master's own recording: the 1 kHz channels (device, force) that a dataset's
    // haptic windows are made of, which the observer cannot overhear.
    let master_recording = out.join("master.mcap");
    let started = Instant::now();
    let mut master = ChildGuard::spawn_labelled(
        "teleop-master",
        "master",
        Command::new(&master_exe)
            .args(["run", "--device", "sim", "--script", &args.script])
            .args(["--mode", &args.mode, "--connect", &endpoint])
            .args(["--connect", &observer_endpoint])
            .arg("--seconds")
            .arg(args.seconds.to_string())
            .arg("--summary-json")
            .arg(&master_summary)
            .arg("--record")
            .arg(&master_recording)
            .stdin(Stdio::null()),
    )?;
    let limit = Duration::from_secs_f64(args.seconds + 40.0);
    // The master ending is the session's end; the slave ending first is a failure.
    let waited = supervise(&mut slave, &stop, limit, || !master.running())
        .with_context(|| format!("the master did not finish within {limit:?}"))?;
    let run_s = started.elapsed().as_secs_f64();
    let interrupted = match waited {
        Waited::Done => None,
        Waited::Died(status) => {
            let _ = master.stop(Duration::from_secs(5));
            let _ = runtime.block_on(observer.finish());
            return Err(died(&mut slave, status, "while the master ran"));
        }
        Waited::Interrupted(signal) => {
            let master_status = master.stop(Duration::from_secs(5));
            let slave_status = slave.stop(Duration::from_secs(5));
            for (name, s) in [
                ("teleop-master", master_status),
                ("teleop-slave", slave_status),
            ] {
                if let Err(e) = s {
                    note!("{name}: {e:#}");
                }
            }
            note!("interrupted after {:.1} s", began.elapsed().as_secs_f64());
            Some(signal)
        }
    };
    if interrupted.is_none() {
        let status = master
            .wait_timeout(Duration::ZERO)?
            .context("the master's status")?;
        let slave_status = slave.stop(Duration::from_secs(5));
        if !status.success() {
            let _ = runtime.block_on(observer.finish());
            return Err(died(&mut master, status, "with an error"));
        }
        let slave_status = slave_status?;
        if !slave_status.success() {
            let _ = runtime.block_on(observer.finish());
            return Err(died(&mut slave, slave_status, "with an error after SIGINT"));
        }
    }
    let rec_summary = runtime.block_on(observer.finish())?;
    let report = report(
        &out,
        &recording,
        &master_recording,
        &master_summary,
        &rec_summary,
        run_s,
    )
    .and_then(|()| dataset(&master_recording, args.export.as_deref()));
    match (interrupted, report) {
        (Some(signal), Err(e)) => {
            note!("nothing to report: {e:#}");
            Err(Interrupted { signal }.into())
        }
        (Some(signal), Ok(())) => Err(Interrupted { signal }.into()),
        (None, r) => r,
    }
}

/// The dataset line of the summary: the export done (`--export DIR`), or the command that
/// makes it.
fn dataset(master_recording: &Path, export: Option<&Path>) -> anyhow::Result<()> {
    let Some(dir) = export else {
        say!(
            "  dataset          cargo lab export lerobot {} --out DIR   (LeRobot v3.0; or cargo demo --export DIR)",
            master_recording.display()
        );
        return Ok(());
    };
    let summary = crate::export::export(&crate::export::ExportOptions {
        recordings: vec![master_recording.to_owned()],
        out: dir.to_owned(),
        fps: 50,
        task: "teleoperate the arm".into(),
        episodes: crate::export::EpisodeRule::Engagement,
        force: true,
    })
    .context("the LeRobot export")?;
    say!(
        "  dataset          {} (LeRobot v3.0: {} episode(s), {} frames at {} fps, {} samples at 1 kHz)",
        dir.display(),
        summary.episodes,
        summary.frames,
        summary.fps,
        summary.samples_1khz
    );
    Ok(())
}

/// The summary and figures of what `recording` holds, printed and written to `out`.
fn report(
    out: &Path,
    recording: &Path,
    master_recording: &Path,
    master_summary: &Path,
    rec_summary: &teleop_record::RecordingSummary,
    run_s: f64,
) -> anyhow::Result<()> {
    let (_, trace) = trace_from_file(recording, 50.0, 3.3)?;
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
    // An interrupted master may not have written its summary: its figures are then unknown.
    let ms: serde_json::Value = match std::fs::read(master_summary) {
        Ok(bytes) => serde_json::from_slice(&bytes).context("the master's summary is not JSON")?,
        Err(_) => serde_json::Value::Null,
    };
    // The figures and the summary's largest force from the same data: the master's recording,
    // with the forces it rendered (the observer overhears only the error, and `K_f · e` is
    // not what the operator felt); from the observer's, the spring recomputed, when the
    // master's is missing or holds no engaged state.
    let from_master = teleop_record::read_recording(master_recording)
        .ok()
        .filter(|r| super::figures::force_source(r) == figures::ForceSource::Rendered)
        .and_then(|r| {
            let t = super::figures::trace(&r, None, None).ok()?;
            (!t.is_empty()).then_some((r, t))
        });
    let (figs, max_force_n) = match from_master {
        Some((rec, master_trace)) => (
            super::figures::draw(&rec, out, None, None)?,
            figures::max_force_n(&master_trace),
        ),
        None => (
            figures::trace_figures_of(out, &trace, figures::ForceSource::Spring)?,
            json_f64(&ms, &["totals", "max_force_n"]),
        ),
    };
    let summary = DemoSummary {
        engaged_s,
        max_error_m,
        rms_error_m,
        rtt_p50_us: json_f64(&ms, &["rtt", "p50_us"]),
        rtt_p99_us: json_f64(&ms, &["rtt", "p99_us"]),
        loop_deviation_p50_us: json_f64(&ms, &["loop_timing", "period_deviation", "p50_us"]),
        loop_deviation_p99_us: json_f64(&ms, &["loop_timing", "period_deviation", "p99_us"]),
        max_force_n,
        figures: figs,
    };
    std::fs::write(
        out.join("demo-summary.json"),
        serde_json::to_vec_pretty(&summary)?,
    )?;
    say!(
        "{:.1} s of teleoperation ({run_s:.1} s wall), {} states and {} commands recorded",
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
    say!(
        "  position error   max {:6.2} mm   RMS {:6.2} mm   (paper: max ≤ 100 mm)",
        summary.max_error_m * 1e3,
        summary.rms_error_m * 1e3
    );
    say!(
        "  round trip       p50 {:6.0} µs   p99 {:6.0} µs",
        summary.rtt_p50_us,
        summary.rtt_p99_us
    );
    say!(
        "  haptic loop      period deviation p50 {:.1} µs, p99 {:.1} µs",
        summary.loop_deviation_p50_us,
        summary.loop_deviation_p99_us
    );
    say!("  force            max {:.2} N", summary.max_force_n);
    say!("  recording        {}", recording.display());
    for f in &summary.figures {
        say!("  figure           {}", f.display());
    }
    Ok(())
}
