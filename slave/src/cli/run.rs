//! `teleop-slave run`: the control thread, the arm backend, the network side, the status
//! line, the graceful stop on SIGINT/SIGTERM (hold, disable, exit 0), and the explicit fault
//! reset on SIGUSR1.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};
use teleop_kinematics::baxter::Side;

use anyhow::{Context, Result};
use clap::Args;
use teleop_protocol::keys::KeySpace;
use teleop_protocol::link::LinkConfig;
use teleop_protocol::{FaultCode, JointInfo, SlaveMode, State};
use teleop_record::foxglove::{ArmPicture, ArmRecording, World};
use teleop_slave::arm::guard::{GuardLimits, TargetGuard};
use teleop_slave::arm::kinematic::KinematicArm;
use teleop_slave::arm::model::{joint_names, ArmModel};
use teleop_slave::arm::ros1::{CommandMode, Ros1Node};
use teleop_slave::arm::sim::SimArm;
use teleop_slave::arm::threaded::ThreadedArm;
use teleop_slave::arm::{Arm, JOINTS};
use teleop_slave::config::{RawConfig, SlaveConfig};
use teleop_slave::control::Controller;
use teleop_slave::fault_store::{FaultStore, Persisted};
use teleop_slave::net::{NetConfig, Network};
use teleop_slave::runtime::recording::SlaveRecording;
use teleop_slave::runtime::{run_control_loop, LoopConfig, Shared};

use super::side::side_parser;
use super::{ArmKind, Failure, EXIT_USAGE};

/// Arguments of `run`.
#[derive(Debug, Args)]
pub(crate) struct RunArgs {
    /// The arm backend.
    #[arg(long, value_enum, default_value_t = ArmKind::Sim)]
    arm: ArmKind,
    /// Which arm of the robot.
    #[arg(long, value_parser = side_parser(), default_value_t = Side::Left)]
    side: Side,
    /// Slave configuration (TOML); defaults when absent.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Zenoh configuration (JSON5) used as the base of the session.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Endpoint to listen on (repeatable), e.g. `tcp/0.0.0.0:7447`.
    #[arg(long)]
    listen: Vec<String>,
    /// Endpoint to connect to (repeatable), e.g. `tcp/10.0.0.2:7447`.
    #[arg(long)]
    connect: Vec<String>,
    /// Override the control rate, Hz.
    #[arg(long)]
    rate_hz: Option<f64>,
    /// Run the control thread under SCHED_FIFO (overrides `[control] realtime`; needs
    /// CAP_SYS_NICE or an rtprio limit, and says so when refused).
    #[arg(long)]
    realtime: bool,
    /// Stop by itself after this many seconds (as on SIGTERM).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Zenoh link lease, milliseconds (how fast a crashed master is noticed).
    #[arg(long)]
    lease_ms: Option<u64>,
    /// Record the session to this MCAP file: commands received and applied, states sent,
    /// control ticks and targets, counters (overrides `[record] path`).
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// State directory (created when missing): a fault the slave stopped in is kept here,
    /// and a slave started on it starts in Fault until reset (SIGUSR1). Defaults to
    /// `$STATE_DIRECTORY` (systemd's `StateDirectory=`); without either, faults are not kept
    /// across restarts.
    #[arg(long, value_name = "DIR")]
    state_dir: Option<PathBuf>,
    /// `--arm ros1`: enable the robot's motors (`/robot/set_super_enable`) if they are off.
    /// Without it the slave refuses to start on a disabled robot. A stopped robot (e-stop) is
    /// never reset from here: reset it with the SDK's tools first.
    #[arg(long)]
    enable_robot: bool,
    /// `--arm ros1`: send RAW_POSITION_MODE commands, bypassing the robot's safety filters
    /// (collision avoidance, speed ratio). Position mode otherwise.
    #[arg(long)]
    raw_position_mode: bool,
    /// `--arm ros1`: disable the motors on exit (after holding), whatever the config says.
    #[arg(long)]
    disable_robot_on_exit: bool,
    /// Accept settings outside the safe ranges (see `check-config`), for experiments.
    #[arg(long)]
    allow_risky_settings: bool,
}

pub(crate) fn run(args: RunArgs) -> Result<(), Failure> {
    let side = args.side;
    let config = load_config(&args, side).map_err(|e| Failure::new(EXIT_USAGE, e))?;
    Ok(run_with(args, side, config)?)
}

fn load_config(args: &RunArgs, side: Side) -> Result<SlaveConfig> {
    // Robot-only flags on another backend are a mistake the user should hear about, not a
    // setting silently dropped.
    if args.arm != ArmKind::Ros1 {
        for (set, flag) in [
            (args.enable_robot, "--enable-robot"),
            (args.raw_position_mode, "--raw-position-mode"),
            (args.disable_robot_on_exit, "--disable-robot-on-exit"),
        ] {
            anyhow::ensure!(!set, "{flag} is for --arm ros1 (a real robot)");
        }
    }
    let raw = match &args.config {
        Some(path) => {
            RawConfig::from_file(path).with_context(|| format!("config {}", path.display()))?
        }
        None => RawConfig::default(),
    };
    let mut cfg = raw.validate(side).context("invalid configuration")?;
    if let Some(r) = args.rate_hz {
        anyhow::ensure!(
            r.is_finite() && r > 0.0 && r <= 2000.0,
            "--rate-hz must be in (0, 2000], got {r}"
        );
        cfg.rate_hz = r;
        cfg.control.max_dt_s = 5.0 / r;
    }
    cfg.realtime |= args.realtime;
    teleop_slave::config::refuse_risky(
        &teleop_slave::config::risky_settings(&cfg),
        args.allow_risky_settings,
    )?;
    Ok(cfg)
}

fn build_arm(
    args: &RunArgs,
    cfg: &SlaveConfig,
    runtime: &tokio::runtime::Handle,
) -> Result<(Box<dyn Arm>, Option<Ros1Node>)> {
    let model = ArmModel::baxter();
    let limits = GuardLimits {
        lower_rad: std::array::from_fn(|i| model.joints[i].lower_rad),
        upper_rad: std::array::from_fn(|i| model.joints[i].upper_rad),
        margin_rad: cfg.control.joint_limit_margin_rad * 0.5,
        max_velocity_rad_s: std::array::from_fn(|i| {
            // The guard is the last boundary: it allows what the controller may send plus
            // headroom, so it only acts when an upstream stage misbehaves.
            model.joints[i].max_velocity_rad_s * cfg.control.speed_ratio * 1.2
        }),
    };
    Ok(match args.arm {
        ArmKind::Sim => {
            let sim = SimArm::new(&model, cfg.sim.clone())
                .context("cannot build the physics simulation")?;
            if !cfg.sim_own_thread {
                return Ok((Box::new(TargetGuard::new(sim, limits)), None));
            }
            // The physics runs beside the control loop, as a real arm's controllers do, so
            // the control tick does not pay for it.
            let step_ns = sim.dt_ns();
            let arm = ThreadedArm::spawn(sim, step_ns, "slave-sim")
                .context("cannot start the physics simulation")?;
            (Box::new(TargetGuard::new(arm, limits)), None)
        }
        ArmKind::Kinematic => (
            Box::new(TargetGuard::new(
                KinematicArm::new(model, cfg.kinematic.clone())
                    .context("cannot build the kinematic arm")?,
                limits,
            )),
            None,
        ),
        ArmKind::Ros1 => {
            let mut ros = cfg.ros1.clone();
            ros.enable_robot = args.enable_robot;
            ros.disable_on_exit |= args.disable_robot_on_exit;
            if args.raw_position_mode {
                ros.mode = CommandMode::RawPosition;
            }
            let (arm, node) =
                Ros1Node::connect(&ros, runtime).context("cannot start the ROS 1 arm")?;
            (Box::new(TargetGuard::new(arm, limits)), Some(node))
        }
    })
}

fn joint_infos(side: Side) -> Vec<JointInfo> {
    let model = ArmModel::baxter();
    let names = joint_names(side);
    (0..JOINTS)
        .map(|i| JointInfo {
            name: names[i].to_owned(),
            lower_rad: model.joints[i].lower_rad,
            upper_rad: model.joints[i].upper_rad,
            max_velocity_rad_s: model.joints[i].max_velocity_rad_s,
        })
        .collect()
}

fn open_state_dir(args: &RunArgs) -> Result<Option<FaultStore>> {
    let dir = args
        .state_dir
        .clone()
        .or_else(|| std::env::var_os("STATE_DIRECTORY").map(PathBuf::from));
    let Some(dir) = dir else {
        tracing::info!("no --state-dir: a fault is not kept across restarts");
        return Ok(None);
    };
    let store = FaultStore::open(&dir)
        .with_context(|| format!("state directory {} is not usable", dir.display()))?;
    Ok(Some(store))
}

/// Keeps the fault file in step with the controller's mode: written when the slave is in
/// Fault, removed once it has left it (a reset).
fn persist_fault(store: &FaultStore, kept: &mut Option<FaultCode>, s: &State) {
    let now = (s.mode == SlaveMode::Fault).then_some(s.fault);
    if now == *kept {
        return;
    }
    let result = match now {
        Some(code) => store.save(code),
        None => store.clear(),
    };
    match result {
        Ok(()) => *kept = now,
        Err(e) => {
            tracing::error!(path = %store.path().display(), error = %e, "cannot update the fault file")
        }
    }
}

fn run_with(args: RunArgs, side: Side, cfg: SlaveConfig) -> Result<()> {
    let shared = Arc::new(Shared::new());
    shared
        .sessions
        .set_cmd_timeout_ns(cfg.control.cmd_timeout_ns);
    let fault_store = open_state_dir(&args)?;
    let persisted = fault_store
        .as_ref()
        .map_or(Persisted::Clear, FaultStore::load);
    install_signals(&shared)?;
    let recording = start_recording(&args, side, &cfg, &shared)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let network = start_network(&args, side, &cfg, &shared, &runtime)?;

    let (arm, ros1) = build_arm(&args, &cfg, runtime.handle())?;
    let (controller, mut kept_fault) = controller_for(&cfg, persisted);
    let loop_config = LoopConfig {
        period_ns: (1e9 / cfg.rate_hz).round() as u64,
        realtime: cfg.realtime,
        ..LoopConfig::default()
    };
    let publisher = network.publisher();
    let thread_shared = Arc::clone(&shared);
    let control = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || run_control_loop(arm, controller, &thread_shared, loop_config, publisher))
        .context("cannot start the control thread")?;

    supervise(
        &args,
        &cfg,
        &shared,
        &network,
        &fault_store,
        &mut kept_fault,
    );
    let report = control
        .join()
        .map_err(|_| anyhow::anyhow!("the control thread panicked"))?;
    status_line(&shared, &network);
    finish_recording(recording);
    if let Some(node) = ros1 {
        let s = node.close();
        tracing::info!(
            commands_sent = s.commands_sent,
            joint_state_rejects = s.joint_state_rejects,
            decode_errors = s.decode_errors,
            robot_enabled = s.robot.enabled,
            "left the ROS graph"
        );
    }
    let periods = shared.periods.summary().us();
    tracing::info!(
        ticks = report.ticks,
        mode_at_stop = ?report.mode_at_stop,
        came_to_rest = report.came_to_rest,
        period_p50_us = %format_args!("{:.0}", periods.p50_us),
        period_p99_us = %format_args!("{:.0}", periods.p99_us),
        period_max_us = %format_args!("{:.0}", periods.max_us),
        sibling_refused = shared.sibling_refused.load(Ordering::Relaxed),
        "stopped: arm held, then disabled"
    );
    runtime
        .block_on(network.close())
        .context("the zenoh session did not close cleanly")?;
    Ok(())
}

/// SIGINT and SIGTERM stop (hold, then disable); SIGUSR1 is the operator's explicit fault
/// reset (`kill -USR1 <pid>`, or `systemctl kill -s USR1 teleop-slave`): a Fault (e.g. a
/// sustained tracking error) only ever leaves to Holding through it, and engaging again
/// still needs a new operator action.
fn install_signals(shared: &Arc<Shared>) -> Result<()> {
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, Arc::clone(&shared.reset))
        .context("cannot install the fault-reset signal handler")?;
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&shared.stop))
            .context("cannot install the signal handlers")?;
    }
    Ok(())
}

/// The session recording, when `--record` or `[record] path` asks for one.
fn start_recording(
    args: &RunArgs,
    side: Side,
    cfg: &SlaveConfig,
    shared: &Arc<Shared>,
) -> Result<Option<SlaveRecording>> {
    let Some(path) = args.record.as_ref().or(cfg.record.path.as_ref()) else {
        return Ok(None);
    };
    let recording = SlaveRecording::start(
        path,
        &[
            ("arm".into(), format!("{:?}", args.arm).to_lowercase()),
            ("side".into(), side.as_str().to_owned()),
            ("rate_hz".into(), cfg.rate_hz.to_string()),
        ],
        shared,
        cfg.record.stats_interval,
        recorded_arm(args, side, cfg),
    )
    .context("--record")?;
    Ok(Some(recording))
}

/// How the recording draws the arm: the controller's model, in the simulator's scene when the
/// arm is simulated (a kinematic or real arm's surroundings are not known here). No force
/// arrow: the force law's `K_f` is the master's.
fn recorded_arm(args: &RunArgs, side: Side, cfg: &SlaveConfig) -> ArmRecording {
    let world = match args.arm {
        ArmKind::Sim => cfg.sim.scene.world(),
        ArmKind::Kinematic | ArmKind::Ros1 => World::default(),
    };
    ArmRecording::new(ArmPicture::new(side, cfg.control.lengths, None), world)
}

fn finish_recording(recording: Option<SlaveRecording>) {
    let Some(r) = recording else { return };
    let path = r.path().display().to_string();
    match r.finish() {
        Ok(s) => tracing::info!(
            path,
            messages = s.messages.values().sum::<u64>(),
            dropped = s.dropped.values().sum::<u64>(),
            "recording finished"
        ),
        Err(e) => tracing::error!(path, error = %e, "recording did not finish"),
    }
}

/// The zenoh side: the link from the flags (or the slave's default endpoint), the keys of
/// this robot and arm, the handshake, the subscribers and the state publisher.
fn start_network(
    args: &RunArgs,
    side: Side,
    cfg: &SlaveConfig,
    shared: &Arc<Shared>,
    runtime: &tokio::runtime::Runtime,
) -> Result<Network> {
    let keys = KeySpace::new(&cfg.robot, side.as_str())
        .context("robot or arm name not usable in a key")?;
    let mut link = LinkConfig {
        config_file: args.zenoh_config.clone(),
        connect: args.connect.clone(),
        listen: args.listen.clone(),
        lease_ms: args.lease_ms,
        ..LinkConfig::default()
    };
    if link.config_file.is_none() && link.connect.is_empty() && link.listen.is_empty() {
        link = LinkConfig {
            lease_ms: args.lease_ms,
            ..LinkConfig::for_role(teleop_protocol::Role::Slave)
        };
    }
    let net_config = NetConfig {
        link,
        keys: keys.clone(),
        joints: joint_infos(side),
        deadband: cfg.deadband,
        identity: cfg.identity.clone(),
        authorized_operators: cfg.authorized_operators.clone(),
        sibling_arm: cfg.sibling_arm.clone(),
    };
    let network = runtime
        .block_on(Network::start(net_config, Arc::clone(shared)))
        .context("cannot start the network side")?;
    tracing::info!(
        key_prefix = keys.prefix(),
        arm = ?args.arm,
        rate_hz = cfg.rate_hz,
        "slave running"
    );
    Ok(network)
}

/// The controller, in Fault if the slave stopped in one last time (and the fault kept).
fn controller_for(cfg: &SlaveConfig, persisted: Persisted) -> (Controller, Option<FaultCode>) {
    match persisted {
        Persisted::Clear => (Controller::new(cfg.control), None),
        Persisted::Fault(code) => {
            tracing::error!(
                ?code,
                "the slave stopped in a fault last time: starting in Fault until reset (SIGUSR1)"
            );
            (Controller::new_in_fault(cfg.control, code), Some(code))
        }
    }
}

/// The main thread while the control thread runs: the decode-error count for the state,
/// the fault kept in the state directory, `--duration-s`, the status line.
fn supervise(
    args: &RunArgs,
    cfg: &SlaveConfig,
    shared: &Shared,
    network: &Network,
    fault_store: &Option<FaultStore>,
    kept_fault: &mut Option<FaultCode>,
) {
    let started = Instant::now();
    let mut last_status = Instant::now();
    let status_every = Duration::from_secs_f64(cfg.status_interval_s.max(0.0));
    while !shared.finished.load(Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(10));
        shared
            .decode_errors
            .store(network.decode_errors(), Ordering::Relaxed);
        if let (Some(store), Some(s)) = (fault_store, shared.states.load()) {
            // The last state says Disabled after the stop; a fault before it stays recorded.
            if s.mode != SlaveMode::Disabled || kept_fault.is_none() {
                persist_fault(store, kept_fault, &s);
            }
        }
        if let Some(d) = args.duration_s {
            if started.elapsed().as_secs_f64() >= d {
                shared.stop.store(true, Ordering::Release);
            }
        }
        if !status_every.is_zero() && last_status.elapsed() >= status_every {
            last_status = Instant::now();
            status_line(shared, network);
        }
    }
}

fn status_line(shared: &Shared, network: &Network) {
    let p = shared.periods.summary().us();
    let s = shared.states.load();
    let (mode, fault, err_mm, c) = match s {
        Some(s) => (
            s.mode,
            s.fault,
            f64::from(s.tracking_error_m) * 1e3,
            s.counters,
        ),
        None => Default::default(),
    };
    tracing::info!(
        ?mode,
        ?fault,
        ticks = shared.ticks.load(Ordering::Relaxed),
        // Microseconds of a 2 ms period and hundredths of a millimetre are what these say;
        // more digits are the float's, not the measurement's.
        period_p50_us = %format_args!("{:.0}", p.p50_us),
        period_p99_us = %format_args!("{:.0}", p.p99_us),
        period_max_us = %format_args!("{:.0}", p.max_us),
        master = network.master_alive(),
        handshakes = network.handshakes(),
        commands = network.commands_received(),
        busy_hellos = network.busy_hellos(),
        malformed_probes = network.malformed_probes(),
        master_tokens_lost = network.master_tokens_lost(),
        invalid = c.invalid,
        foreign = c.foreign,
        unauthenticated = c.unauthenticated,
        unauthorized_hellos = shared.sessions.unauthorized(),
        reordered = c.reordered,
        stale = c.stale,
        tracking_error_mm = %format_args!("{err_mm:.2}"),
        "status"
    );
}
