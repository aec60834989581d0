//! `run`: the master program proper.
//!
//! Threads: the network side (tokio + zenoh) on its own thread; the haptic thread (our 1 kHz
//! loop for polled devices, or the device's scheduler); the main thread draws the status
//! line, logs events and decides when to stop (Ctrl-C, `--seconds`, end of the script).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{anyhow, Context};
use clap::Args;
use teleop_master::alignment::ForceAlignment;
use teleop_master::control::Controller;
use teleop_master::device::openhaptics::OpenHapticsDevice;
use teleop_master::device::recording::Recording;
use teleop_master::device::replay::ReplayDevice;
use teleop_master::device::sim::script::Script;
use teleop_master::device::sim::SimDevice;
use teleop_master::device::{DeviceError, HapticDevice};
use teleop_master::haptic_loop;
use teleop_master::net::{self, NetConfig, NetError, NetStats, PairingIo, Requests};
use teleop_master::pairing::{parse_line, PairingEvent, Target, TimedRequest};
use teleop_master::recording::{
    MasterChannels, MasterRecording, RecordingReport, SessionInfo, TickRecorder,
};
use teleop_master::servo::HapticServo;
use teleop_master::shared::Shared;
use teleop_master::status::StatusReporter;
use teleop_protocol::common::ControlMode;
use teleop_protocol::link::{HandshakeError, LinkError};
use teleop_protocol::stats::atomic::LoopSummary;
use teleop_protocol::stats::{serialize_us, HistogramSummary};
use teleop_protocol::time::monotonic_ns;

use super::{load_config, Failure, LinkArgs};

/// Arguments of `run`.
#[derive(Debug, Args)]
pub(crate) struct RunArgs {
    #[command(flatten)]
    link: LinkArgs,
    /// Configuration file (TOML; see --show-default-config).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Device backend: sim (simulated operator), replay (a recording), openhaptics (a real
    /// Omni through libHD.so).
    #[arg(long, default_value = "sim", value_parser = ["sim", "replay", "openhaptics"])]
    device: String,
    /// Path of libHD.so for --device openhaptics (overrides `[device.openhaptics] library`).
    #[arg(long, value_name = "PATH")]
    hd_library: Option<PathBuf>,
    /// Script of the simulated operator: experiment-a, circle, figure-eight, push-down, contact, hold.
    #[arg(long, default_value = "experiment-a")]
    script: String,
    /// Recording (CSV): followed by the simulated hand (--device sim) or played back
    /// verbatim (--device replay). With --device sim it replaces --script.
    #[arg(long, value_name = "FILE")]
    recording: Option<PathBuf>,
    /// Clutch held between two script times, `FROM:TO` in seconds (sim; repeatable).
    #[arg(long, value_name = "FROM:TO")]
    clutch: Vec<String>,
    /// Control mode (overrides the config).
    #[arg(long, value_parser = ["task-space", "joint-space"])]
    mode: Option<String>,
    /// Stop after this many seconds (default: at the end of the script or recording).
    #[arg(long)]
    seconds: Option<f64>,
    /// Give up if the slave has not answered the handshake within this many seconds.
    #[arg(long, default_value_t = 30.0)]
    connect_timeout: f64,
    /// Write an end-of-run summary as JSON.
    #[arg(long, value_name = "FILE")]
    summary_json: Option<PathBuf>,
    /// Accept settings outside the safe ranges (see `check-config`), for experiments.
    #[arg(long)]
    allow_risky_settings: bool,
    /// Record the session to this MCAP file: commands, states, forces, device samples,
    /// engagement and link statistics (overrides `[record] path`).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// No status line, even on a terminal.
    #[arg(long)]
    quiet: bool,
    /// Run the haptic loop under SCHED_FIFO (overrides `[loop] realtime`; needs
    /// CAP_SYS_NICE or an rtprio limit, and says so when refused).
    #[arg(long)]
    realtime: bool,
}

#[derive(Debug, serde::Serialize)]
struct RunSummary {
    seconds: f64,
    loop_timing: LoopSummary,
    commands_sent: u64,
    /// Commands the perceptual deadband kept off the wire (`[deadband]`; 0 when off).
    commands_held: u64,
    states_received: u64,
    states_lost: u64,
    /// States of another session (or of none): never rendered from.
    states_foreign: u64,
    /// States of our session whose tag did not verify: never rendered from.
    states_unauthenticated: u64,
    /// Authentic states not newer than one already seen (reordered or replayed).
    states_stale: u64,
    /// Sessions that ended under this master and were handshaken again.
    sessions_lost: u64,
    /// Handshakes accepted (1 for a session that lasted the whole run).
    handshakes: u64,
    /// Moving the device to another arm at run time (`[[link.targets]]`).
    pairing: PairingSummary,
    #[serde(serialize_with = "serialize_us")]
    rtt: HistogramSummary,
    #[serde(serialize_with = "serialize_us")]
    network_rtt: HistogramSummary,
    /// Age of the command the slave acted on, per state (through the clock offset).
    #[serde(serialize_with = "serialize_us")]
    command_age: HistogramSummary,
    /// Age of the state each force was rendered from (through the clock offset).
    #[serde(serialize_with = "serialize_us")]
    state_age: HistogramSummary,
    /// Slave clock minus master clock, ns (NTP minimum-delay estimate).
    clock_offset_ns: Option<i64>,
    totals: teleop_master::shared::TotalsSummary,
    final_engage_epoch: u32,
    recording: Option<RecordingReport>,
}

/// The run's switches between targets (`teleop_master::pairing`).
#[derive(Debug, serde::Serialize)]
struct PairingSummary {
    /// Switches begun on the operator's request.
    switches: u64,
    /// Of those, accepted by the new arm.
    ready: u64,
    /// Requests refused because the operator was engaged.
    refused_engaged: u64,
    /// Switches that found the new arm busy (left unpaired).
    busy: u64,
    /// Switches whose handshake failed (left unpaired).
    failed: u64,
    /// Request → the new session's accepted Welcome.
    #[serde(serialize_with = "serialize_us")]
    ready_time: HistogramSummary,
}

/// Reads pairing requests from standard input on a thread of its own (`select
/// <robot>/<arm>`, `next`, `release`, one a line), each stamped when read; a line that is
/// not one is answered `pairing invalid` at once. The channel closes at the end of input.
fn read_requests(targets: Vec<Target>) -> tokio::sync::mpsc::UnboundedReceiver<TimedRequest> {
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    let spawned = std::thread::Builder::new()
        .name("stdin-requests".into())
        .spawn(move || {
            use std::io::BufRead;
            for line in std::io::stdin().lock().lines() {
                let Ok(line) = line else { break };
                match parse_line(&line, &targets) {
                    Ok(Some(request)) => {
                        let at_ns = monotonic_ns();
                        if tx.send(TimedRequest { request, at_ns }).is_err() {
                            break;
                        }
                    }
                    Ok(None) => {}
                    Err(reason) => {
                        tracing::warn!("standard input: {reason}");
                        println!("{}", PairingEvent::Invalid { reason });
                    }
                }
            }
        });
    if let Err(e) = spawned {
        tracing::warn!(error = %e, "cannot read requests from standard input");
    }
    rx
}

fn parse_clutch(s: &str) -> Result<(f64, f64), Failure> {
    let bad = || {
        Failure::new(
            2,
            anyhow!("--clutch `{s}`: expected FROM:TO in seconds, FROM < TO"),
        )
    };
    let (a, b) = s.split_once(':').ok_or_else(bad)?;
    let (a, b): (f64, f64) = (
        a.trim().parse().map_err(|_| bad())?,
        b.trim().parse().map_err(|_| bad())?,
    );
    if a.is_finite() && b.is_finite() && a >= 0.0 && a < b {
        Ok((a, b))
    } else {
        Err(bad())
    }
}

fn build_device(
    args: &RunArgs,
    cfg: &teleop_master::config::MasterConfig,
) -> Result<Box<dyn HapticDevice>, Failure> {
    let recording = match &args.recording {
        Some(p) => Some(Recording::load(p).map_err(|e| Failure::new(2, anyhow!(e)))?),
        None => None,
    };
    if args.hd_library.is_some() && args.device != "openhaptics" {
        return Err(Failure::new(
            2,
            anyhow!("--hd-library is for --device openhaptics"),
        ));
    }
    match args.device.as_str() {
        "openhaptics" => {
            let mut oh = cfg.openhaptics.clone();
            if let Some(p) = &args.hd_library {
                oh.library = Some(p.clone());
            }
            let dev = OpenHapticsDevice::open(&oh, monotonic_ns)
                .map_err(|e| Failure::new(3, anyhow!(e).context("--device openhaptics")))?;
            Ok(Box::new(dev))
        }
        "replay" => {
            let rec = recording.ok_or_else(|| {
                Failure::new(2, anyhow!("--device replay needs --recording FILE"))
            })?;
            Ok(Box::new(ReplayDevice::new(rec, cfg.control.calibration)))
        }
        _ => {
            let mut script = match recording {
                Some(rec) => Script::replay(rec, &cfg.control.calibration),
                None => Script::named(&args.script).map_err(|e| Failure::new(2, e))?,
            };
            for c in &args.clutch {
                let (a, b) = parse_clutch(c)?;
                script.buttons = script.buttons.clone().with_clutch(a, b);
            }
            let dev = SimDevice::new(script, cfg.sim).map_err(|e| Failure::new(3, e))?;
            Ok(Box::new(dev))
        }
    }
}

fn net_failure(e: NetError) -> Failure {
    let code = match &e {
        NetError::ArmMismatch { .. } => 4,
        NetError::NoSlave { .. } => 5,
        NetError::Link(LinkError::TlsFile(_)) => 3,
        NetError::Handshake(
            HandshakeError::VersionMismatch { .. }
            | HandshakeError::Rejected { .. }
            | HandshakeError::WrongPeer { .. },
        ) => 4,
        _ => 1,
    };
    Failure::new(code, anyhow!(e).context("network side"))
}

pub(crate) fn run(args: RunArgs) -> Result<(), Failure> {
    let cfg = configure(&args)?;
    let device = build_device(&args, &cfg)?;
    let controller = build_controller(&args, &cfg, device.as_ref())?;
    let stop = stop_on_signals()?;
    let shared = Arc::new(Shared::new(cfg.haptic_loop.period_ns));
    // A simulated operator's script starts when the slave is there.
    let Some(net) = Network::start(&args, &cfg, &shared, &stop)?.wait_for_handshake(
        &shared,
        &stop,
        args.connect_timeout,
    )?
    else {
        return Ok(());
    };
    let (recording, channels) = start_recording(&args, &cfg, &controller, &net.stats)?;
    let around = Around {
        args: &args,
        shared: &shared,
        net: &net,
        stop: &stop,
    };
    let session = run_session(&around, &cfg, device, controller, channels)?;
    say_goodbye(&shared);
    let net_stats = Arc::clone(&net.stats);
    let net_result = net.stop();
    let recording = recording.map(|r| r.finish_report());
    if let Some(r) = &recording {
        println!("{r}");
    }
    let summary = summarize(session.ended, &shared, &net_stats, recording);
    print_summary(&summary);
    if let Some(path) = &args.summary_json {
        let json = serde_json::to_string_pretty(&summary).context("cannot encode the summary")?;
        std::fs::write(path, json).with_context(|| format!("cannot write {}", path.display()))?;
    }
    session
        .haptic_result
        .map_err(|e| Failure::new(1, anyhow!(e).context("haptic device")))?;
    match net_result {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(net_failure(e)),
        Err(_) => Err(Failure::new(1, anyhow!("network thread panicked"))),
    }
}

/// The configuration file with the command line's overrides, checked.
fn configure(args: &RunArgs) -> Result<teleop_master::config::MasterConfig, Failure> {
    let mut cfg = load_config(args.config.as_ref())?;
    cfg.haptic_loop.realtime |= args.realtime;
    if let Some(m) = &args.mode {
        cfg.control.mode = if m == "joint-space" {
            ControlMode::JointSpace
        } else {
            ControlMode::TaskSpace
        };
    }
    if let Some(s) = args.seconds {
        if !(s.is_finite() && s > 0.0) {
            return Err(Failure::new(2, anyhow!("--seconds {s} must be positive")));
        }
    }
    teleop_master::config::refuse_risky(
        &teleop_master::config::risky_settings(&cfg),
        args.allow_risky_settings,
    )
    .map_err(|e| Failure::new(2, e))?;
    Ok(cfg)
}

/// The controller, within what `device` renders.
fn build_controller(
    args: &RunArgs,
    cfg: &teleop_master::config::MasterConfig,
    device: &dyn HapticDevice,
) -> Result<Controller, Failure> {
    let mut controller =
        Controller::new(cfg.control, device.info().max_force_n).map_err(|e| Failure::new(3, e))?;
    if let Some(b) = device.info().max_damping_n_s_per_m {
        // The passivity controller never injects more than the device renders stably.
        controller.limit_max_damping(b);
    }
    tracing::info!(
        device = device.info().name,
        script = %args.script,
        mode = teleop_master::control::mode_name(cfg.control.mode),
        max_force_n = controller.max_force_n(),
        "starting"
    );
    Ok(controller)
}

/// A flag SIGINT and SIGTERM set.
fn stop_on_signals() -> Result<Arc<AtomicBool>, Failure> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("cannot install the signal handler")?;
    }
    Ok(stop)
}

/// The network side on its own thread (tokio + zenoh), and what the main thread keeps of it.
struct Network {
    thread: std::thread::JoinHandle<Result<(), NetError>>,
    stats: Arc<NetStats>,
    stop: Arc<AtomicBool>,
}

impl Network {
    fn start(
        args: &RunArgs,
        cfg: &teleop_master::config::MasterConfig,
        shared: &Arc<Shared>,
        signalled: &Arc<AtomicBool>,
    ) -> Result<Network, Failure> {
        let stats = Arc::new(NetStats::default());
        let stop = Arc::new(AtomicBool::new(false));
        let net_cfg = NetConfig {
            link: args.link.link_config(),
            targets: cfg.targets.clone(),
            start_target: cfg.start_target,
            command_rate_hz: cfg.command_rate_hz,
            deadband: cfg.deadband,
            handshake_timeout: cfg.handshake_timeout,
            connect_timeout: Duration::try_from_secs_f64(args.connect_timeout).ok(),
            auth: cfg.auth.clone(),
        };
        let (t_shared, t_stats, t_stop) =
            (Arc::clone(shared), Arc::clone(&stats), Arc::clone(&stop));
        let t_signalled = Arc::clone(signalled);
        let io = PairingIo {
            requests: Requests::new(Arc::clone(shared), Some(read_requests(cfg.targets.clone()))),
            report: Box::new(|e: &PairingEvent| println!("{e}")),
        };
        let thread = std::thread::Builder::new()
            .name("network".into())
            .spawn(move || -> Result<(), NetError> {
                let rt = tokio::runtime::Builder::new_multi_thread()
                    .worker_threads(2)
                    .enable_all()
                    .build()
                    .map_err(|e| NetError::Keys(format!("cannot start tokio: {e}")))?;
                rt.block_on(net::run(
                    net_cfg,
                    t_shared,
                    t_stats,
                    t_stop,
                    t_signalled,
                    io,
                ))
            })
            .context("cannot start the network thread")?;
        Ok(Network {
            thread,
            stats,
            stop,
        })
    }

    /// Waits for the handshake: the network side when it is done, `None` when `stop` was set
    /// first (a clean exit); an error when the network side ended or no slave answered.
    fn wait_for_handshake(
        self,
        shared: &Arc<Shared>,
        stop: &AtomicBool,
        connect_timeout_s: f64,
    ) -> Result<Option<Network>, Failure> {
        // The network side gives up at the timeout itself, with a diagnosis; this is the
        // backstop should it not (a second later: its diagnosis and close take less).
        let deadline = monotonic_ns() + ((connect_timeout_s + 1.0) * 1e9) as u64;
        while !shared.peer_ready.load(Ordering::Acquire) {
            if self.thread.is_finished() {
                let r = self
                    .thread
                    .join()
                    .map_err(|_| Failure::new(1, anyhow!("network thread panicked")))?;
                return Err(match r {
                    Err(e) => net_failure(e),
                    Ok(()) => Failure::new(1, anyhow!("network side ended before the handshake")),
                });
            }
            if stop.load(Ordering::Relaxed) {
                let _ = self.stop();
                return Ok(None);
            }
            if monotonic_ns() > deadline {
                let _ = self.stop();
                return Err(Failure::new(
                    5,
                    anyhow!("no slave answered the handshake within {connect_timeout_s} s"),
                ));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(Some(self))
    }

    /// Stops the network side and returns how it ended.
    fn stop(self) -> std::thread::Result<Result<(), NetError>> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join()
    }
}

/// The recording `--record` or `[record] path` asks for, started, and the channels the
/// servo's recorder writes into.
fn start_recording(
    args: &RunArgs,
    cfg: &teleop_master::config::MasterConfig,
    controller: &Controller,
    net_stats: &Arc<NetStats>,
) -> Result<(Option<MasterRecording>, Option<MasterChannels>), Failure> {
    let Some(path) = args.record.as_ref().or(cfg.record.path.as_ref()) else {
        return Ok((None, None));
    };
    let info = SessionInfo::for_run(&args.device, &args.script, cfg, controller.max_force_n());
    let (recording, channels) = MasterRecording::start(path, &info, Arc::clone(net_stats))
        .map_err(|e| Failure::new(2, anyhow!(e).context("--record")))?;
    Ok((Some(recording), Some(channels)))
}

/// How the haptic part of a session ended.
struct SessionEnd {
    /// When the haptic thread started, ns.
    start_ns: u64,
    /// The controller's engage epoch at the end (0 when the device failed).
    final_epoch: u32,
    /// The force-error alignment, measured off the haptic thread.
    alignment: ForceAlignment,
}

/// What [`run_session`] returns: how it ended, and the haptic thread's result.
struct Session {
    ended: SessionEnd,
    haptic_result: Result<(), DeviceError>,
}

/// What a session runs among: the command line, the servo's shared state, the network side
/// and the stop flag.
struct Around<'a> {
    args: &'a RunArgs,
    shared: &'a Arc<Shared>,
    net: &'a Network,
    stop: &'a AtomicBool,
}

/// Runs the haptic thread with its observers, the status line and the stop conditions
/// (signal, `--seconds`, end of the script, network side gone) until one of them ends it.
fn run_session(
    around: &Around<'_>,
    cfg: &teleop_master::config::MasterConfig,
    device: Box<dyn HapticDevice>,
    controller: Controller,
    channels: Option<MasterChannels>,
) -> Result<Session, Failure> {
    let Around {
        args,
        shared,
        net,
        stop,
    } = *around;
    let haptic_stop = Arc::new(AtomicBool::new(false));
    let (mut alignment, probe) = ForceAlignment::new(cfg.control.mapping);
    let observer = (probe, channels.map(TickRecorder::new));
    let servo = HapticServo::observed(controller, Arc::clone(shared), monotonic_ns, observer);
    let haptic = haptic_loop::spawn(
        device,
        servo,
        cfg.haptic_loop,
        Arc::clone(&haptic_stop),
        monotonic_ns,
    )
    .context("cannot start the haptic thread")?;
    let start_ns = monotonic_ns();
    let mut status = StatusReporter::new(Arc::clone(shared), Arc::clone(&net.stats), args.quiet)
        .with_targets(cfg.targets.iter().map(|t| t.to_string()).collect());
    loop {
        std::thread::sleep(Duration::from_millis(250));
        if stop.load(Ordering::Relaxed) {
            status.stopping();
        }
        status.poll(monotonic_ns());
        alignment.drain();
        let elapsed_s = (monotonic_ns() - start_ns) as f64 * 1e-9;
        if stop.load(Ordering::Relaxed)
            || args.seconds.is_some_and(|s| elapsed_s >= s)
            || haptic.is_finished()
        {
            break;
        }
        if net.thread.is_finished() {
            break;
        }
    }
    status.finish();
    haptic_stop.store(true, Ordering::Relaxed);
    let haptic_result = haptic
        .join()
        .map_err(|_| Failure::new(1, anyhow!("haptic thread panicked")))?;
    let final_epoch = match &haptic_result {
        Ok((_, servo)) => servo.controller().engage_epoch(),
        Err(_) => 0,
    };
    Ok(Session {
        ended: SessionEnd {
            start_ns,
            final_epoch,
            alignment,
        },
        haptic_result: haptic_result.map(|_| ()),
    })
}

/// Tells the slave the operator has gone (instead of letting its watchdog find out).
fn say_goodbye(shared: &Arc<Shared>) {
    if let Some(mut last) = shared.command.load() {
        last.seq += 1;
        last.sent_ns = monotonic_ns();
        last.buttons.operator_present = false;
        last.buttons.clutch = false;
        shared.command.store(last);
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The end-of-run summary.
fn summarize(
    ended: SessionEnd,
    shared: &Arc<Shared>,
    net_stats: &NetStats,
    recording: Option<RecordingReport>,
) -> RunSummary {
    let mut alignment = ended.alignment;
    if alignment.dropped() > 0 {
        tracing::warn!(
            dropped = alignment.dropped(),
            "the force-alignment queue overflowed; its angle misses those ticks"
        );
    }
    RunSummary {
        seconds: (monotonic_ns() - ended.start_ns) as f64 * 1e-9,
        loop_timing: shared.loop_stats.summary(),
        commands_sent: net_stats.commands_sent.load(Ordering::Relaxed),
        commands_held: net_stats.commands_held.load(Ordering::Relaxed),
        states_received: net_stats.states.arrivals(),
        states_lost: net_stats.states.lost(),
        states_foreign: net_stats.states_foreign.load(Ordering::Relaxed),
        states_unauthenticated: net_stats.states_unauthenticated.load(Ordering::Relaxed),
        states_stale: net_stats.states_stale.load(Ordering::Relaxed),
        sessions_lost: net_stats.sessions_lost.load(Ordering::Relaxed),
        handshakes: net_stats.handshakes.load(Ordering::Relaxed),
        pairing: PairingSummary {
            switches: net_stats.switches.load(Ordering::Relaxed),
            ready: net_stats.switches_ready.load(Ordering::Relaxed),
            refused_engaged: net_stats.switches_refused.load(Ordering::Relaxed),
            busy: net_stats.switches_busy.load(Ordering::Relaxed),
            failed: net_stats.switches_failed.load(Ordering::Relaxed),
            ready_time: net_stats.ready_time.summary(),
        },
        rtt: net_stats.rtt.summary(),
        network_rtt: net_stats.network_rtt.summary(),
        command_age: net_stats.command_age.summary(),
        state_age: shared.state_age.summary(),
        clock_offset_ns: shared.clock_offset.offset_ns(),
        totals: shared.totals.summary(alignment.summary()),
        final_engage_epoch: ended.final_epoch,
        recording,
    }
}

/// The summary's lines on stdout.
fn print_summary(summary: &RunSummary) {
    let l = &summary.loop_timing;
    println!(
        "ran {:.1} s: {} ticks, period deviation p50 {:.0} µs p99 {:.0} µs max {:.0} µs, tick compute p50 {:.1} µs p99 {:.1} µs\n\
         link: {} commands sent, {} states received ({} lost), rtt p50 {:.3} ms p99 {:.3} ms\n\
         ages: command at the slave p50 {:.3} ms p99 {:.3} ms, state at render p50 {:.3} ms p99 {:.3} ms\n\
         slave tracking error max {:.1} mm rms {:.1} mm, max force {:.2} N, engage epochs {}\n\
         authentication: {} states unauthenticated, {} foreign, {} stale, {} sessions lost",
        summary.seconds,
        l.ticks,
        l.period_deviation.us().p50_us,
        l.period_deviation.us().p99_us,
        l.period_deviation.us().max_us,
        l.compute.us().p50_us,
        l.compute.us().p99_us,
        summary.commands_sent,
        summary.states_received,
        summary.states_lost,
        summary.rtt.us().p50_us / 1e3,
        summary.rtt.us().p99_us / 1e3,
        summary.command_age.us().p50_us / 1e3,
        summary.command_age.us().p99_us / 1e3,
        summary.state_age.us().p50_us / 1e3,
        summary.state_age.us().p99_us / 1e3,
        summary.totals.max_tracking_error_m * 1e3,
        summary.totals.rms_tracking_error_m * 1e3,
        summary.totals.max_force_n,
        summary.final_engage_epoch,
        summary.states_unauthenticated,
        summary.states_foreign,
        summary.states_stale,
        summary.sessions_lost,
    );
    let p = &summary.pairing;
    if p.switches + p.refused_engaged > 0 {
        println!(
            "pairing: {} switches, {} ready (request → accepted welcome p50 {:.1} ms max {:.1} ms), {} refused while engaged, {} busy, {} failed",
            p.switches,
            p.ready,
            p.ready_time.us().p50_us / 1e3,
            p.ready_time.us().max_us / 1e3,
            p.refused_engaged,
            p.busy,
            p.failed,
        );
    }
    let t = &summary.totals;
    if t.contact_ticks > 0 {
        println!(
            "contact: mean force {:.2} N over {:.1} s of ticks",
            t.contact_force_mean_n,
            t.contact_ticks as f64 * l.nominal_period_us * 1e-6
        );
    }
    if let Some(e) = t.min_channel_energy_j {
        println!(
            "channel energy (both programs' sums) never below {:.3} mJ",
            e * 1e3
        );
    }
}
