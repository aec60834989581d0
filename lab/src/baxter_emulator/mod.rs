//! A Baxter emulator on a real rosmaster, for tests and for people without a robot: the
//! topics of the robot's ROS 1 SDK, backed by the slave's physics simulator.
//!
//! | topic | direction | what the emulator does |
//! |---|---|---|
//! | `/robot/limb/<side>/joint_command` | in | POSITION_MODE (speed-ratio filter) or RAW_POSITION_MODE, by joint name ([`limb`]) |
//! | `/robot/limb/<side>/joint_command_timeout` | in | no command for this long → hold the current angles |
//! | `/robot/limb/<side>/set_speed_ratio` | in | POSITION_MODE speed limit |
//! | `/robot/set_super_enable`, `/robot/set_super_reset`, `/robot/set_super_stop` | in | motors on/off, clear a stop, assert a stop |
//! | `/robot/joint_state_publish_rate` | in | joint state rate |
//! | `/robot/joint_states` | out | every joint of the robot (head, torso, both arms), sorted by name |
//! | `/robot/limb/<side>/endpoint_state` | out | the hand's pose from the simulator (twist and wrench zero) |
//! | `/robot/state` | out | ready / enabled / stopped / error / e-stop |
//!
//! One physics thread owns the limbs and the robot's state machine and runs them at 1 kHz
//! real time; the ROS side (tokio tasks) only parses messages into a channel and publishes
//! the latest states from lock-free mailboxes. Unlike a real robot, disabled arms fall freely
//! under gravity (the simulator's motors go limp) rather than settling on their brakes.

pub mod limb;

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};
use teleop_kinematics::baxter::Side;

use anyhow::{bail, Context};
use roslibrust::ros1::{NodeHandle, Publisher, Subscriber};
use teleop_protocol::mailbox::Mailbox;
use teleop_slave::arm::model::{joint_names, ArmModel, NEUTRAL_Q_RAD};
use teleop_slave::arm::ros1::msgs::baxter_core_msgs::{AssemblyState, EndpointState, JointCommand};
use teleop_slave::arm::ros1::msgs::geometry_msgs::{Point, Pose, Quaternion};
use teleop_slave::arm::ros1::msgs::sensor_msgs::JointState;
use teleop_slave::arm::ros1::msgs::std_msgs::{Bool, Empty, Float64, Header, UInt16};
use teleop_slave::arm::ros1::robot::{estop_button, estop_source, RobotState};
use teleop_slave::arm::sim::SimConfig;
use teleop_slave::arm::{ArmState, JOINTS};
use tokio::runtime::Handle;
use tokio::task::JoinHandle;

use limb::{parse_command, EmulatedLimb, LimbCommand, LimbSettings, LimbStats};

/// Settings of the emulator.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    /// The rosmaster, e.g. `http://localhost:11311`.
    pub master_uri: String,
    /// Node name.
    pub node_name: String,
    /// The arms that are simulated (the others are published at the neutral pose).
    pub sides: Vec<Side>,
    /// Initial `/robot/joint_states` rate, Hz (the robot's default is 100).
    pub joint_state_rate_hz: u16,
    /// `endpoint_state` rate, Hz.
    pub endpoint_rate_hz: f64,
    /// `/robot/state` rate, Hz.
    pub robot_state_rate_hz: f64,
    /// Motors on at start (a robot boots disabled).
    pub start_enabled: bool,
    /// The physics simulator of each arm (its `side` is set per arm).
    pub sim: SimConfig,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            master_uri: "http://localhost:11311".into(),
            node_name: "baxter_emulator".into(),
            sides: vec![Side::Left, Side::Right],
            joint_state_rate_hz: 100,
            endpoint_rate_hz: 100.0,
            robot_state_rate_hz: 50.0,
            start_enabled: false,
            sim: SimConfig::default(),
        }
    }
}

/// One limb's part of the summary.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LimbSummary {
    /// `left` or `right`.
    pub side: String,
    /// Counters.
    pub stats: LimbStats,
    /// The command timeout in force at the end, seconds.
    pub command_timeout_s: f64,
    /// The speed ratio in force at the end.
    pub speed_ratio: f64,
    /// Joint angles at the end, rad.
    pub final_q_rad: [f64; JOINTS],
}

/// What the emulator did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EmulatorSummary {
    /// Seconds it ran.
    pub duration_s: f64,
    /// `/robot/joint_states` messages published.
    pub joint_states_published: u64,
    /// The joint state rate in force at the end, Hz.
    pub joint_state_rate_hz: u32,
    /// Enable requests carried out.
    pub enables: u64,
    /// Disable requests carried out.
    pub disables: u64,
    /// Enable requests refused (stopped or in error).
    pub refused_enables: u64,
    /// Resets.
    pub resets: u64,
    /// Stops.
    pub stops: u64,
    /// Messages with a bad value on a settings topic.
    pub rejected_settings: u64,
    /// The robot's state at the end.
    pub enabled_at_end: bool,
    /// Per simulated limb.
    pub limbs: Vec<LimbSummary>,
}

/// What the ROS side hands to the physics thread.
#[derive(Debug, Clone, Copy)]
enum Input {
    Command(usize, LimbCommand),
    Rejected(usize),
    Timeout(usize, f64),
    SpeedRatio(usize, f64),
    Enable(bool),
    Reset,
    Stop,
}

#[derive(Debug)]
struct Outputs {
    arms: Vec<Mailbox<ArmState>>,
    robot: Mailbox<RobotState>,
    joint_state_rate_hz: AtomicU32,
    joint_states_published: AtomicU64,
    rejected_settings: AtomicU64,
    stop: AtomicBool,
}

/// A running emulator.
#[derive(Debug)]
pub struct Emulator {
    outputs: Arc<Outputs>,
    physics: Option<std::thread::JoinHandle<EmulatorSummary>>,
    tasks: Vec<JoinHandle<()>>,
    node: Option<NodeHandleBox>,
}

/// Keeps the node alive (roslibrust's handle has no `Debug`).
struct NodeHandleBox(#[allow(dead_code)] NodeHandle);

impl std::fmt::Debug for NodeHandleBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("NodeHandle")
    }
}

/// Every joint of the robot in the order the robot publishes them (sorted by name).
pub fn all_joint_names() -> Vec<String> {
    let mut v: Vec<String> = ["head_nod", "head_pan", "torso_t0"]
        .iter()
        .map(|s| (*s).to_owned())
        .chain(joint_names(Side::Left).iter().map(|s| (*s).to_owned()))
        .chain(joint_names(Side::Right).iter().map(|s| (*s).to_owned()))
        .collect();
    v.sort();
    v
}

fn now_stamp(seq: u32) -> Header {
    Header {
        seq,
        stamp: std::time::SystemTime::now().try_into().unwrap_or_default(),
        frame_id: String::new(),
    }
}

impl Emulator {
    /// Joins the graph at `config.master_uri`, starts the physics thread and the topics.
    pub fn start(config: &EmulatorConfig, runtime: &Handle) -> anyhow::Result<Emulator> {
        if config.sides.is_empty() {
            bail!("the emulator needs at least one simulated arm");
        }
        if !(1..=1000).contains(&config.joint_state_rate_hz) {
            bail!(
                "joint state rate {} Hz is outside [1, 1000]",
                config.joint_state_rate_hz
            );
        }
        for (name, r) in [
            ("endpoint", config.endpoint_rate_hz),
            ("robot state", config.robot_state_rate_hz),
        ] {
            if !(r.is_finite() && r > 0.0 && r <= 1000.0) {
                bail!("{name} rate {r} Hz is outside (0, 1000]");
            }
        }
        let model = ArmModel::baxter();
        let mut limbs = Vec::new();
        for side in &config.sides {
            let sim = SimConfig {
                side: *side,
                start_enabled: config.start_enabled,
                ..config.sim.clone()
            };
            limbs.push(
                EmulatedLimb::new(&model, sim)
                    .with_context(|| format!("cannot simulate the {} arm", side.as_str()))?,
            );
        }
        let outputs = Arc::new(Outputs {
            arms: limbs.iter().map(|_| Mailbox::new()).collect(),
            robot: Mailbox::new(),
            joint_state_rate_hz: AtomicU32::new(u32::from(config.joint_state_rate_hz)),
            joint_states_published: AtomicU64::new(0),
            rejected_settings: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        let robot = RobotState {
            ready: config.start_enabled,
            enabled: config.start_enabled,
            ..RobotState::default()
        };
        outputs.robot.store(robot);
        for (l, m) in limbs.iter().zip(&outputs.arms) {
            m.store(l.state());
        }

        let (tx, rx) = mpsc::channel::<Input>();
        let (nh, tasks) = runtime.block_on(start_ros(config, &outputs, tx))?;

        let physics_outputs = Arc::clone(&outputs);
        let physics = std::thread::Builder::new()
            .name("emulator-physics".into())
            .spawn(move || physics_loop(limbs, robot, rx, &physics_outputs))
            .context("cannot start the physics thread")?;
        tracing::info!(
            master_uri = %config.master_uri,
            arms = ?config.sides,
            enabled = config.start_enabled,
            "Baxter emulator running"
        );
        Ok(Emulator {
            outputs,
            physics: Some(physics),
            tasks,
            node: Some(NodeHandleBox(nh)),
        })
    }

    /// The robot's state now.
    pub fn robot_state(&self) -> RobotState {
        self.outputs.robot.load().unwrap_or_default()
    }

    /// Stops the physics and the topics and returns the summary. Call it outside the runtime.
    pub fn stop(mut self) -> anyhow::Result<EmulatorSummary> {
        self.outputs.stop.store(true, Ordering::Release);
        let summary = self
            .physics
            .take()
            .context("already stopped")?
            .join()
            .map_err(|_| anyhow::anyhow!("the physics thread panicked"))?;
        for t in self.tasks.drain(..) {
            t.abort();
        }
        drop(self.node.take());
        Ok(summary)
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.outputs.stop.store(true, Ordering::Release);
        for t in &self.tasks {
            t.abort();
        }
    }
}

async fn advertise<T: roslibrust::RosMessageType>(
    nh: &NodeHandle,
    topic: &str,
) -> anyhow::Result<Publisher<T>> {
    nh.advertise::<T>(topic, 4, false)
        .await
        .with_context(|| format!("cannot advertise {topic}"))
}

async fn subscribe<T: roslibrust::RosMessageType>(
    nh: &NodeHandle,
    topic: &str,
) -> anyhow::Result<Subscriber<T>> {
    nh.subscribe::<T>(topic, 16)
        .await
        .with_context(|| format!("cannot subscribe to {topic}"))
}

/// Forwards every decoded message of `sub` through `f`; undecodable ones are logged.
fn forward<T, F>(mut sub: Subscriber<T>, topic: String, mut f: F) -> JoinHandle<()>
where
    T: roslibrust::RosMessageType,
    F: FnMut(T) + Send + 'static,
{
    tokio::spawn(async move {
        while let Some(m) = sub.next().await {
            match m {
                Ok(m) => f(m),
                Err(e) => tracing::debug!("{topic}: {e}"),
            }
        }
    })
}

async fn start_ros(
    config: &EmulatorConfig,
    outputs: &Arc<Outputs>,
    tx: mpsc::Sender<Input>,
) -> anyhow::Result<(NodeHandle, Vec<JoinHandle<()>>)> {
    let nh = tokio::time::timeout(
        Duration::from_secs(10),
        NodeHandle::new(&config.master_uri, &config.node_name),
    )
    .await
    .map_err(|_| anyhow::anyhow!("the rosmaster at {} did not answer", config.master_uri))?
    .with_context(|| format!("cannot join the rosmaster at {}", config.master_uri))?;
    let mut tasks = Vec::new();

    for (i, side) in config.sides.iter().enumerate() {
        let limb = side.as_str();
        let names = joint_names(*side);
        let topic = format!("/robot/limb/{limb}/joint_command");
        let sub = subscribe::<JointCommand>(&nh, &topic).await?;
        let t = tx.clone();
        let mut rejected = 0u64;
        tasks.push(forward(sub, topic, move |m: JointCommand| {
            let input = match parse_command(&names, m.mode, &m.names, &m.command) {
                Ok(c) => Input::Command(i, c),
                Err(e) => {
                    rejected += 1;
                    if rejected == 1 || rejected.is_multiple_of(1000) {
                        tracing::warn!(limb, count = rejected, "joint command refused: {e}");
                    }
                    Input::Rejected(i)
                }
            };
            let _ = t.send(input);
        }));

        let topic = format!("/robot/limb/{limb}/joint_command_timeout");
        let sub = subscribe::<Float64>(&nh, &topic).await?;
        let (t, o) = (tx.clone(), Arc::clone(outputs));
        tasks.push(forward(sub, topic, move |m: Float64| {
            if m.data.is_finite() && m.data > 0.0 {
                tracing::info!(limb, timeout_s = m.data, "joint command timeout set");
                let _ = t.send(Input::Timeout(i, m.data));
            } else {
                o.rejected_settings.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(limb, value = m.data, "joint command timeout refused");
            }
        }));

        let topic = format!("/robot/limb/{limb}/set_speed_ratio");
        let sub = subscribe::<Float64>(&nh, &topic).await?;
        let (t, o) = (tx.clone(), Arc::clone(outputs));
        tasks.push(forward(sub, topic, move |m: Float64| {
            if (0.0..=1.0).contains(&m.data) {
                tracing::info!(limb, speed_ratio = m.data, "speed ratio set");
                let _ = t.send(Input::SpeedRatio(i, m.data));
            } else {
                o.rejected_settings.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(
                    limb,
                    value = m.data,
                    "speed ratio refused (must be in [0, 1])"
                );
            }
        }));

        let topic = format!("/robot/limb/{limb}/endpoint_state");
        let publisher = advertise::<EndpointState>(&nh, &topic).await?;
        let o = Arc::clone(outputs);
        let period = Duration::from_secs_f64(1.0 / config.endpoint_rate_hz);
        tasks.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(period);
            let mut seq = 0u32;
            loop {
                tick.tick().await;
                let Some(pose) = o.arms[i].load().and_then(|s| s.ee_pose) else {
                    continue;
                };
                seq = seq.wrapping_add(1);
                let t = pose.translation.vector;
                let r = pose.rotation;
                let msg = EndpointState {
                    header: now_stamp(seq),
                    pose: Pose {
                        position: Point {
                            x: t.x,
                            y: t.y,
                            z: t.z,
                        },
                        orientation: Quaternion {
                            x: r.i,
                            y: r.j,
                            z: r.k,
                            w: r.w,
                        },
                    },
                    ..EndpointState::default()
                };
                let _ = publisher.publish(&msg).await;
            }
        }));
    }

    let sub = subscribe::<Bool>(&nh, "/robot/set_super_enable").await?;
    let t = tx.clone();
    tasks.push(forward(
        sub,
        "/robot/set_super_enable".into(),
        move |m: Bool| {
            let _ = t.send(Input::Enable(m.data));
        },
    ));
    let sub = subscribe::<Empty>(&nh, "/robot/set_super_reset").await?;
    let t = tx.clone();
    tasks.push(forward(
        sub,
        "/robot/set_super_reset".into(),
        move |_: Empty| {
            let _ = t.send(Input::Reset);
        },
    ));
    let sub = subscribe::<Empty>(&nh, "/robot/set_super_stop").await?;
    let t = tx;
    tasks.push(forward(
        sub,
        "/robot/set_super_stop".into(),
        move |_: Empty| {
            let _ = t.send(Input::Stop);
        },
    ));
    let sub = subscribe::<UInt16>(&nh, "/robot/joint_state_publish_rate").await?;
    let o = Arc::clone(outputs);
    tasks.push(forward(
        sub,
        "/robot/joint_state_publish_rate".into(),
        move |m: UInt16| {
            if (1..=1000).contains(&m.data) {
                tracing::info!(rate_hz = m.data, "joint state rate set");
                o.joint_state_rate_hz
                    .store(u32::from(m.data), Ordering::Relaxed);
            } else {
                o.rejected_settings.fetch_add(1, Ordering::Relaxed);
                tracing::warn!(value = m.data, "joint state rate refused (1 … 1000 Hz)");
            }
        },
    ));

    let publisher = advertise::<JointState>(&nh, "/robot/joint_states").await?;
    let o = Arc::clone(outputs);
    let sides = config.sides.clone();
    tasks.push(tokio::spawn(async move {
        let names = all_joint_names();
        let mut msg = JointState {
            name: names.clone(),
            position: vec![0.0; names.len()],
            velocity: vec![0.0; names.len()],
            effort: vec![0.0; names.len()],
            ..JointState::default()
        };
        // Where each arm's joints go in the message; arms that are not simulated stay at
        // the neutral pose.
        let slots = |side: Side| -> [usize; JOINTS] {
            let n = joint_names(side);
            std::array::from_fn(|j| names.iter().position(|x| x == n[j]).unwrap_or(0))
        };
        for side in [Side::Left, Side::Right] {
            for (j, s) in slots(side).iter().enumerate() {
                msg.position[*s] = NEUTRAL_Q_RAD[j];
            }
        }
        let arm_slots: Vec<[usize; JOINTS]> = sides.iter().map(|s| slots(*s)).collect();
        let mut seq = 0u32;
        let mut next = tokio::time::Instant::now();
        loop {
            let rate = o.joint_state_rate_hz.load(Ordering::Relaxed).max(1);
            next += Duration::from_secs_f64(1.0 / f64::from(rate));
            let now = tokio::time::Instant::now();
            if next < now {
                next = now;
            }
            tokio::time::sleep_until(next).await;
            for (i, slots) in arm_slots.iter().enumerate() {
                if let Some(s) = o.arms[i].load() {
                    for (j, slot) in slots.iter().enumerate() {
                        msg.position[*slot] = s.q_rad[j];
                        msg.velocity[*slot] = s.qd_rad_s[j];
                    }
                }
            }
            seq = seq.wrapping_add(1);
            msg.header = now_stamp(seq);
            if publisher.publish(&msg).await.is_ok() {
                o.joint_states_published.fetch_add(1, Ordering::Relaxed);
            }
        }
    }));

    let publisher = advertise::<AssemblyState>(&nh, "/robot/state").await?;
    let o = Arc::clone(outputs);
    let period = Duration::from_secs_f64(1.0 / config.robot_state_rate_hz);
    tasks.push(tokio::spawn(async move {
        let mut tick = tokio::time::interval(period);
        loop {
            tick.tick().await;
            let s = o.robot.load().unwrap_or_default();
            let _ = publisher.publish(&AssemblyState::from(s)).await;
        }
    }));
    Ok((nh, tasks))
}

/// The robot's state machine and the limbs, at 1 kHz real time.
fn physics_loop(
    mut limbs: Vec<EmulatedLimb>,
    mut robot: RobotState,
    rx: mpsc::Receiver<Input>,
    outputs: &Outputs,
) -> EmulatorSummary {
    let mut settings = vec![LimbSettings::default(); limbs.len()];
    let mut summary = EmulatorSummary {
        duration_s: 0.0,
        joint_states_published: 0,
        joint_state_rate_hz: 0,
        enables: 0,
        disables: 0,
        refused_enables: 0,
        resets: 0,
        stops: 0,
        rejected_settings: 0,
        enabled_at_end: false,
        limbs: Vec::new(),
    };
    let mut timeouts: Vec<u64> = vec![0; limbs.len()];
    let t0 = Instant::now();
    let period = Duration::from_millis(1);
    let mut next = t0;
    while !outputs.stop.load(Ordering::Acquire) {
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > Duration::from_millis(20) {
            next = now;
        }
        let now_ns = u64::try_from(t0.elapsed().as_nanos()).unwrap_or(u64::MAX);
        while let Ok(input) = rx.try_recv() {
            apply(
                input,
                &mut robot,
                &mut limbs,
                &mut settings,
                &mut summary,
                now_ns,
            );
        }
        for (i, limb) in limbs.iter_mut().enumerate() {
            limb.step_to(now_ns, &settings[i]);
            let s = limb.stats();
            if s.timeouts != timeouts[i] {
                timeouts[i] = s.timeouts;
                tracing::info!(
                    limb = limb.side().as_str(),
                    gap_ms = s.last_timeout_gap_ms,
                    "no joint command within the timeout: left the mode, holding"
                );
            }
            outputs.arms[i].store(limb.state());
        }
        outputs.robot.store(robot);
    }
    summary.duration_s = t0.elapsed().as_secs_f64();
    summary.joint_states_published = outputs.joint_states_published.load(Ordering::Relaxed);
    summary.rejected_settings = outputs.rejected_settings.load(Ordering::Relaxed);
    summary.joint_state_rate_hz = outputs.joint_state_rate_hz.load(Ordering::Relaxed);
    summary.enabled_at_end = robot.enabled;
    summary.limbs = limbs
        .iter()
        .zip(&settings)
        .map(|(l, s)| LimbSummary {
            side: l.side().as_str().into(),
            stats: l.stats(),
            command_timeout_s: s.command_timeout_ns as f64 * 1e-9,
            speed_ratio: s.speed_ratio,
            final_q_rad: l.state().q_rad,
        })
        .collect();
    summary
}

fn apply(
    input: Input,
    robot: &mut RobotState,
    limbs: &mut [EmulatedLimb],
    settings: &mut [LimbSettings],
    summary: &mut EmulatorSummary,
    now_ns: u64,
) {
    match input {
        Input::Command(i, c) => limbs[i].on_command(&c, now_ns),
        Input::Rejected(i) => limbs[i].on_rejected(),
        Input::Timeout(i, s) => settings[i].command_timeout_ns = (s * 1e9).round() as u64,
        Input::SpeedRatio(i, r) => settings[i].speed_ratio = r,
        Input::Enable(true) => {
            if robot.stopped || robot.error {
                summary.refused_enables += 1;
                tracing::warn!("enable refused: the robot is stopped or in error (reset first)");
            } else if !robot.enabled {
                summary.enables += 1;
                robot.enabled = true;
                robot.ready = true;
                limbs.iter_mut().for_each(|l| l.set_enabled(true));
                tracing::info!("motors enabled");
            }
        }
        Input::Enable(false) => {
            if robot.enabled {
                summary.disables += 1;
                tracing::info!("motors disabled");
            }
            robot.enabled = false;
            robot.ready = false;
            limbs.iter_mut().for_each(|l| l.set_enabled(false));
        }
        Input::Stop => {
            summary.stops += 1;
            *robot = RobotState {
                ready: false,
                enabled: false,
                stopped: true,
                error: false,
                estop_button: estop_button::UNKNOWN,
                estop_source: estop_source::UNKNOWN,
            };
            limbs.iter_mut().for_each(|l| l.set_enabled(false));
            tracing::warn!("stop asserted (/robot/set_super_stop): motors off");
        }
        Input::Reset => {
            summary.resets += 1;
            *robot = RobotState::default();
            limbs.iter_mut().for_each(|l| l.set_enabled(false));
            tracing::info!("reset: stop and errors cleared, motors off");
        }
    }
}
