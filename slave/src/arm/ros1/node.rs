//! The ROS side of the backend: joining the graph, the startup checks, the subscriber tasks,
//! the supervisor that watches the rosmaster and logs every change of health, and the command
//! thread that publishes the control thread's targets.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use roslibrust::ros1::{MasterClient, NodeHandle, Publisher, Subscriber};
use teleop_protocol::time::monotonic_ns;
use tokio::runtime::Handle;
use tokio::task::JoinHandle;

use super::bridge::{Bridge, Health, JointSample};
use super::config::{CommandMode, Ros1Config};
use super::joints::JointPicker;
use super::msgs::baxter_core_msgs::{AssemblyState, EndpointState, JointCommand};
use super::msgs::sensor_msgs::JointState;
use super::msgs::std_msgs::{Bool, Empty, Float64, UInt16};
use super::robot::RobotState;
use super::Ros1Arm;
use crate::arm::sim::joint_names;

/// How often an enable request is repeated until the robot reports enabled.
const ENABLE_REPEAT: Duration = Duration::from_millis(100);
/// The command thread's idle wake-up (it is normally woken by each new target).
const SENDER_IDLE: Duration = Duration::from_millis(20);
/// The supervisor's period for health checks and their logs.
const SUPERVISE_PERIOD: Duration = Duration::from_millis(20);
/// How long a disable on exit is repeated until the robot reports disabled.
const DISABLE_WAIT: Duration = Duration::from_secs(1);

/// Errors of connecting to the robot.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Ros1Error {
    /// The rosmaster cannot be reached.
    #[error(
        "cannot reach the rosmaster at {uri}: {reason} (is roscore running there? \
         set ROS_MASTER_URI or [ros1].master_uri; on a robot network also ROS_IP or ROS_HOSTNAME)"
    )]
    Master {
        /// The URI tried.
        uri: String,
        /// What failed.
        reason: String,
    },
    /// A publisher or subscriber could not be registered.
    #[error("cannot {action} {topic}: {reason}")]
    Topic {
        /// `advertise` or `subscribe to`.
        action: &'static str,
        /// The topic.
        topic: String,
        /// What failed.
        reason: String,
    },
    /// Nothing arrived on a topic the robot always publishes.
    #[error("nothing usable on {topic} within {waited_s} s: {hint}")]
    NoData {
        /// The topic.
        topic: String,
        /// How long it waited.
        waited_s: f64,
        /// What to check.
        hint: String,
    },
    /// The robot reports a stop, an e-stop or an error.
    #[error("{problem}")]
    RobotFault {
        /// What the robot says, and what to do.
        problem: String,
    },
    /// The motors are off and enabling was not allowed.
    #[error(
        "the robot's motors are disabled: enable them (`rosrun baxter_tools enable_robot.py -e`) \
         or run with --enable-robot"
    )]
    Disabled,
    /// Enabling was requested but the robot did not enable.
    #[error("the robot did not enable within {waited_s} s after /robot/set_super_enable")]
    EnableTimeout {
        /// How long it waited.
        waited_s: f64,
    },
    /// The command thread could not be started.
    #[error("cannot start the ROS command thread: {reason}")]
    Thread {
        /// The OS error.
        reason: String,
    },
}

/// Counters of the ROS side, for the status line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ros1Stats {
    /// Joint commands published.
    pub commands_sent: u64,
    /// Joint state messages without this arm's joints (or with bad values).
    pub joint_state_rejects: u64,
    /// Messages that did not decode.
    pub decode_errors: u64,
    /// The link's health now.
    pub health: Health,
    /// The robot's state as last reported.
    pub robot: RobotState,
}

/// The ROS side of the backend: owns the node, its tasks and the command thread.
pub struct Ros1Node {
    bridge: Arc<Bridge>,
    master_uri: String,
    node: Option<NodeHandle>,
    tasks: Vec<JoinHandle<()>>,
    sender: Option<std::thread::JoinHandle<()>>,
    // Latched settings stay advertised while the node lives, so a robot (or tool) that
    // subscribes later still gets them.
    _latched: (
        Publisher<Float64>,
        Publisher<Float64>,
        Option<Publisher<UInt16>>,
    ),
}

impl std::fmt::Debug for Ros1Node {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ros1Node")
            .field("master_uri", &self.master_uri)
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

fn topic_err(action: &'static str, topic: &str, e: impl std::fmt::Display) -> Ros1Error {
    Ros1Error::Topic {
        action,
        topic: topic.to_owned(),
        reason: e.to_string(),
    }
}

async fn advertise<T: roslibrust::RosMessageType>(
    nh: &NodeHandle,
    topic: &str,
    queue: usize,
    latched: bool,
) -> Result<Publisher<T>, Ros1Error> {
    nh.advertise::<T>(topic, queue, latched)
        .await
        .map_err(|e| topic_err("advertise", topic, e))
}

async fn subscribe<T: roslibrust::RosMessageType>(
    nh: &NodeHandle,
    topic: &str,
    queue: usize,
) -> Result<Subscriber<T>, Ros1Error> {
    nh.subscribe::<T>(topic, queue)
        .await
        .map_err(|e| topic_err("subscribe to", topic, e))
}

/// Topic names of one limb.
#[derive(Debug, Clone)]
struct Topics {
    command: String,
    timeout: String,
    speed_ratio: String,
    endpoint: String,
}

impl Topics {
    fn new(limb: &str) -> Self {
        let base = format!("/robot/limb/{limb}");
        Self {
            command: format!("{base}/joint_command"),
            timeout: format!("{base}/joint_command_timeout"),
            speed_ratio: format!("{base}/set_speed_ratio"),
            endpoint: format!("{base}/endpoint_state"),
        }
    }
}

const JOINT_STATES: &str = "/robot/joint_states";
const ROBOT_STATE: &str = "/robot/state";
const ENABLE: &str = "/robot/set_super_enable";
const RESET: &str = "/robot/set_super_reset";
const STATE_RATE: &str = "/robot/joint_state_publish_rate";

impl Ros1Node {
    /// Joins the ROS graph and checks the robot (see the module docs). Blocks the calling
    /// thread (not a runtime thread) until the robot is ready or `startup_timeout_s` passed.
    pub fn connect(
        config: &Ros1Config,
        runtime: &Handle,
    ) -> Result<(Ros1Arm, Ros1Node), Ros1Error> {
        let bridge = Arc::new(Bridge::new(config.state_timeout_ns));
        let uri = config.resolved_master_uri();
        let startup = Duration::from_secs_f64(config.startup_timeout_s);
        let topics = Topics::new(config.limb());
        if config.mode == CommandMode::RawPosition {
            tracing::warn!(
                "RAW_POSITION_MODE: joint targets bypass the robot's safety filters (collision \
                 avoidance and the speed ratio); only the controller's own limits remain"
            );
        }

        let setup = runtime.block_on(async {
            let nh = tokio::time::timeout(startup, NodeHandle::new(&uri, &config.node_name))
                .await
                .map_err(|_| Ros1Error::Master {
                    uri: uri.clone(),
                    reason: format!("no answer within {} s", config.startup_timeout_s),
                })?
                .map_err(|e| Ros1Error::Master {
                    uri: uri.clone(),
                    reason: e.to_string(),
                })?;
            let client_uri = nh.get_client_uri().await.map_err(|e| Ros1Error::Master {
                uri: uri.clone(),
                reason: e.to_string(),
            })?;
            let master =
                MasterClient::new(uri.clone(), client_uri, format!("/{}", config.node_name))
                    .await
                    .map_err(|e| Ros1Error::Master {
                        uri: uri.clone(),
                        reason: e.to_string(),
                    })?;

            // Settings first (latched), so they are in place before the first command.
            let timeout = advertise::<Float64>(&nh, &topics.timeout, 1, true).await?;
            let speed = advertise::<Float64>(&nh, &topics.speed_ratio, 1, true).await?;
            let rate = if config.joint_state_rate_hz > 0 {
                Some(advertise::<UInt16>(&nh, STATE_RATE, 1, true).await?)
            } else {
                None
            };
            timeout
                .publish(&Float64 {
                    data: config.joint_command_timeout_s,
                })
                .await
                .map_err(|e| topic_err("publish on", &topics.timeout, e))?;
            speed
                .publish(&Float64 {
                    data: config.speed_ratio,
                })
                .await
                .map_err(|e| topic_err("publish on", &topics.speed_ratio, e))?;
            if let Some(rate) = &rate {
                rate.publish(&UInt16 {
                    data: config.joint_state_rate_hz,
                })
                .await
                .map_err(|e| topic_err("publish on", STATE_RATE, e))?;
            }
            let command = advertise::<JointCommand>(&nh, &topics.command, 1, false).await?;
            let enable = advertise::<Bool>(&nh, ENABLE, 10, false).await?;
            let reset = advertise::<Empty>(&nh, RESET, 10, false).await?;

            let joint_states = subscribe::<JointState>(&nh, JOINT_STATES, 4).await?;
            let endpoint = subscribe::<EndpointState>(&nh, &topics.endpoint, 4).await?;
            let robot = subscribe::<AssemblyState>(&nh, ROBOT_STATE, 4).await?;
            let tasks = vec![
                tokio::spawn(joint_states_task(
                    joint_states,
                    Arc::clone(&bridge),
                    JointPicker::new(joint_names(config.side)),
                )),
                tokio::spawn(endpoint_task(endpoint, Arc::clone(&bridge))),
                tokio::spawn(robot_state_task(robot, Arc::clone(&bridge))),
                tokio::spawn(supervise(Supervisor {
                    bridge: Arc::clone(&bridge),
                    master,
                    master_uri: uri.clone(),
                    check_every: Duration::from_secs_f64(config.master_check_interval_s),
                    limb: config.limb(),
                    state_timeout_ns: config.state_timeout_ns,
                })),
            ];
            Ok::<_, Ros1Error>((nh, (timeout, speed, rate), command, enable, reset, tasks))
        })?;
        let (nh, latched, command, enable, reset, tasks) = setup;

        let mut node = Ros1Node {
            bridge: Arc::clone(&bridge),
            master_uri: uri.clone(),
            node: Some(nh),
            tasks,
            sender: None,
            _latched: latched,
        };
        let names = joint_names(config.side);
        let sender = CommandSender {
            bridge: Arc::clone(&bridge),
            runtime: runtime.clone(),
            command,
            enable,
            reset,
            message: JointCommand {
                mode: config.mode.ros_mode(),
                command: vec![0.0; names.len()],
                names: names.iter().map(|n| (*n).to_owned()).collect(),
            },
            command_topic: topics.command.clone(),
            enable_timeout: startup,
        };
        let handle = std::thread::Builder::new()
            .name("ros1-command".into())
            .spawn(move || sender.run())
            .map_err(|e| Ros1Error::Thread {
                reason: e.to_string(),
            })?;
        let arm = Ros1Arm::new(Arc::clone(&bridge), config, handle.thread().clone());
        node.sender = Some(handle);

        node.wait_for_robot(config, startup)?;
        tracing::info!(
            master_uri = %uri,
            limb = config.limb(),
            mode = ?config.mode,
            joint_command_timeout_s = config.joint_command_timeout_s,
            speed_ratio = config.speed_ratio,
            "connected to the robot over ROS 1"
        );
        Ok((arm, node))
    }

    /// Waits for the first robot state and joint state, then checks faults and enables
    /// (only when allowed).
    fn wait_for_robot(&self, config: &Ros1Config, startup: Duration) -> Result<(), Ros1Error> {
        let t0 = Instant::now();
        let waited = |t0: Instant| t0.elapsed().as_secs_f64();
        while self.bridge.robot.load().is_none() {
            if t0.elapsed() > startup {
                return Err(Ros1Error::NoData {
                    topic: ROBOT_STATE.into(),
                    waited_s: waited(t0),
                    hint: format!(
                        "is the robot (or `teleop-lab baxter-emulator`) running on the rosmaster \
                         at {}?",
                        self.master_uri
                    ),
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        while self.bridge.joints.load().is_none() {
            if t0.elapsed() > startup {
                let rejects = self.bridge.joint_state_rejects.load(Ordering::Relaxed);
                return Err(Ros1Error::NoData {
                    topic: JOINT_STATES.into(),
                    waited_s: waited(t0),
                    hint: if rejects > 0 {
                        format!(
                            "{rejects} messages arrived but none named all of {:?}",
                            joint_names(config.side)
                        )
                    } else {
                        "no message arrived at all".into()
                    },
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let robot = self.bridge.robot_state();
        if let Some(problem) = robot.describe_problem() {
            return Err(Ros1Error::RobotFault { problem });
        }
        if !robot.enabled {
            if !config.enable_robot {
                return Err(Ros1Error::Disabled);
            }
            tracing::warn!("enabling the robot's motors (--enable-robot)");
            self.bridge.enable_requested.store(true, Ordering::Release);
            if let Some(s) = &self.sender {
                s.thread().unpark();
            }
            let t1 = Instant::now();
            while !self.bridge.robot_state().enabled {
                if let Some(problem) = self.bridge.robot_state().describe_problem() {
                    return Err(Ros1Error::RobotFault { problem });
                }
                if t1.elapsed() > startup {
                    return Err(Ros1Error::EnableTimeout {
                        waited_s: waited(t1),
                    });
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
        Ok(())
    }

    /// The rosmaster in use.
    pub fn master_uri(&self) -> &str {
        &self.master_uri
    }

    /// Counters and health now.
    pub fn stats(&self) -> Ros1Stats {
        Ros1Stats {
            commands_sent: self.bridge.commands_sent.load(Ordering::Relaxed),
            joint_state_rejects: self.bridge.joint_state_rejects.load(Ordering::Relaxed),
            decode_errors: self.bridge.decode_errors.load(Ordering::Relaxed),
            health: self.bridge.health(monotonic_ns()),
            robot: self.bridge.robot_state(),
        }
    }

    /// Ends the ROS side after the control loop: the command thread finishes (publishing the
    /// disable when one was requested), the tasks stop, the node leaves the graph. Call it
    /// from outside the runtime.
    pub fn close(mut self) -> Ros1Stats {
        self.bridge.commanding.store(false, Ordering::Release);
        self.bridge.stop.store(true, Ordering::Release);
        if let Some(s) = self.sender.take() {
            s.thread().unpark();
            if s.join().is_err() {
                tracing::error!("the ROS command thread panicked");
            }
        }
        for t in self.tasks.drain(..) {
            t.abort();
        }
        let stats = self.stats();
        drop(self.node.take());
        stats
    }
}

impl Drop for Ros1Node {
    fn drop(&mut self) {
        self.bridge.stop.store(true, Ordering::Release);
        if let Some(s) = &self.sender {
            s.thread().unpark();
        }
        for t in &self.tasks {
            t.abort();
        }
    }
}

/// Publishes the control thread's targets, and the enable / reset / disable requests.
struct CommandSender {
    bridge: Arc<Bridge>,
    runtime: Handle,
    command: Publisher<JointCommand>,
    enable: Publisher<Bool>,
    reset: Publisher<Empty>,
    message: JointCommand,
    command_topic: String,
    enable_timeout: Duration,
}

impl CommandSender {
    fn publish_enable(&self, on: bool) {
        if let Err(e) = self
            .runtime
            .block_on(self.enable.publish(&Bool { data: on }))
        {
            tracing::error!("cannot publish on {ENABLE}: {e}");
        }
    }

    fn run(mut self) {
        let b = Arc::clone(&self.bridge);
        let mut seen = 0u64;
        let mut enabling: Option<(Instant, Instant)> = None; // (deadline, last publish)
        let mut send_errors = 0u64;
        loop {
            std::thread::park_timeout(SENDER_IDLE);
            let stop = b.stop.load(Ordering::Acquire);

            if b.enable_requested.swap(false, Ordering::AcqRel) {
                let now = Instant::now();
                enabling = Some((now + self.enable_timeout, now - ENABLE_REPEAT));
            }
            if let Some((deadline, last)) = enabling {
                let now = Instant::now();
                if b.robot_state().enabled {
                    tracing::info!("the robot reports its motors enabled");
                    enabling = None;
                } else if now > deadline || stop {
                    tracing::error!(
                        "the robot did not enable after {ENABLE}; check its state (e-stop?)"
                    );
                    enabling = None;
                } else if now.duration_since(last) >= ENABLE_REPEAT {
                    self.publish_enable(true);
                    enabling = Some((deadline, now));
                }
            }
            if b.reset_requested.swap(false, Ordering::AcqRel) {
                tracing::warn!("resetting the robot ({RESET})");
                if let Err(e) = self.runtime.block_on(self.reset.publish(&Empty {})) {
                    tracing::error!("cannot publish on {RESET}: {e}");
                }
            }
            if let Some((version, q)) = b.targets.load_newer(seen) {
                seen = version;
                if b.may_command(monotonic_ns()) {
                    self.message.command.copy_from_slice(&q);
                    match self.runtime.block_on(self.command.publish(&self.message)) {
                        Ok(()) => {
                            b.commands_sent.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(e) => {
                            send_errors += 1;
                            if rate_limited(send_errors) {
                                tracing::error!(
                                    count = send_errors,
                                    "cannot publish on {}: {e}",
                                    self.command_topic
                                );
                            }
                        }
                    }
                }
            }
            if b.disable_requested.swap(false, Ordering::AcqRel) {
                tracing::info!("disabling the robot's motors (configured: disable_on_exit)");
                let t0 = Instant::now();
                while t0.elapsed() < DISABLE_WAIT {
                    self.publish_enable(false);
                    std::thread::sleep(ENABLE_REPEAT);
                    if !b.robot_state().enabled {
                        break;
                    }
                }
                if b.robot_state().enabled {
                    tracing::error!("the robot still reports its motors enabled after {ENABLE}");
                }
            }
            if stop {
                return;
            }
        }
    }
}

fn rate_limited(count: u64) -> bool {
    count == 1 || count.is_multiple_of(1000)
}

async fn joint_states_task(
    mut sub: Subscriber<JointState>,
    bridge: Arc<Bridge>,
    mut picker: JointPicker,
) {
    while let Some(received) = sub.next().await {
        match received {
            Ok(m) => match picker.pick(&m.name, &m.position, &m.velocity) {
                Ok(p) => bridge.joints.store(JointSample {
                    recv_ns: monotonic_ns(),
                    q_rad: p.q_rad,
                    qd_rad_s: p.qd_rad_s,
                }),
                Err(e) => {
                    let n = bridge.joint_state_rejects.fetch_add(1, Ordering::Relaxed) + 1;
                    if rate_limited(n) {
                        tracing::warn!(count = n, "ignoring a joint state message: {e}");
                    }
                }
            },
            Err(e) => decode_error(&bridge, JOINT_STATES, &e),
        }
    }
}

/// Counts and logs a subscriber error. Messages skipped because this task fell behind
/// (roslibrust's `Lagged`, whose error type is not exported) are no error: the newest message
/// is the one that matters.
fn decode_error(bridge: &Bridge, topic: &str, e: &(impl std::fmt::Debug + std::fmt::Display)) {
    if format!("{e:?}").starts_with("Lagged") {
        return;
    }
    let n = bridge.decode_errors.fetch_add(1, Ordering::Relaxed) + 1;
    if rate_limited(n) {
        tracing::warn!(count = n, "undecodable message on {topic}: {e}");
    }
}

/// The end-point pose as an isometry, when its values are usable.
pub(crate) fn endpoint_pose(m: &EndpointState) -> Option<Isometry3<f64>> {
    let p = &m.pose.position;
    let o = &m.pose.orientation;
    let q = Quaternion::new(o.w, o.x, o.y, o.z);
    let finite = [p.x, p.y, p.z, o.w, o.x, o.y, o.z]
        .iter()
        .all(|v| v.is_finite());
    if !finite || (q.norm() - 1.0).abs() > 0.1 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(p.x, p.y, p.z),
        UnitQuaternion::from_quaternion(q),
    ))
}

async fn endpoint_task(mut sub: Subscriber<EndpointState>, bridge: Arc<Bridge>) {
    while let Some(received) = sub.next().await {
        match received {
            Ok(m) => {
                if let Some(pose) = endpoint_pose(&m) {
                    bridge.endpoint.store(pose);
                }
            }
            Err(e) => decode_error(&bridge, "endpoint_state", &e),
        }
    }
}

async fn robot_state_task(mut sub: Subscriber<AssemblyState>, bridge: Arc<Bridge>) {
    while let Some(received) = sub.next().await {
        match received {
            Ok(m) => bridge.robot.store(RobotState::from(&m)),
            Err(e) => decode_error(&bridge, ROBOT_STATE, &e),
        }
    }
}

struct Supervisor {
    bridge: Arc<Bridge>,
    master: MasterClient,
    master_uri: String,
    check_every: Duration,
    limb: &'static str,
    state_timeout_ns: u64,
}

/// Watches the rosmaster and logs every change of the link's health and of the robot's
/// state: the control thread acts on the same data but never logs.
async fn supervise(s: Supervisor) {
    let mut tick = tokio::time::interval(SUPERVISE_PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut next_check = Instant::now();
    let mut last_health = Health::Ok;
    let mut last_robot: Option<RobotState> = None;
    loop {
        tick.tick().await;
        if Instant::now() >= next_check {
            next_check = Instant::now() + s.check_every;
            let wait = s.check_every.max(Duration::from_millis(500));
            let ok = matches!(
                tokio::time::timeout(wait, s.master.get_uri()).await,
                Ok(Ok(_))
            );
            s.bridge.master_ok.store(ok, Ordering::Release);
        }
        let health = s.bridge.health(monotonic_ns());
        let changed = std::mem::discriminant(&health) != std::mem::discriminant(&last_health);
        if changed {
            match health {
                Health::Ok => tracing::info!("link to the robot healthy again: commands resume"),
                Health::MasterLost => tracing::error!(
                    "lost the rosmaster at {}: commands stopped, the robot holds its joints",
                    s.master_uri
                ),
                Health::Stale { age_ns } => tracing::error!(
                    age_ms = age_ns as f64 * 1e-6,
                    limit_ms = s.state_timeout_ns as f64 * 1e-6,
                    "joint states of the {} arm are stale: commands stopped, the robot holds \
                     its joints",
                    s.limb
                ),
                Health::NoState => {
                    tracing::warn!("no joint state of the {} arm yet", s.limb)
                }
            }
            last_health = health;
        }
        if let Some(robot) = s.bridge.robot.load() {
            if last_robot != Some(robot) {
                let before = last_robot.unwrap_or(robot);
                match robot.describe_problem() {
                    Some(problem)
                        if before.describe_problem().is_none() || last_robot.is_none() =>
                    {
                        tracing::error!("{problem}")
                    }
                    None if before.describe_problem().is_some() => {
                        tracing::info!("the robot reports no fault any more")
                    }
                    _ => {}
                }
                if before.enabled != robot.enabled {
                    if robot.enabled {
                        tracing::info!("the robot's motors are enabled");
                    } else {
                        tracing::warn!("the robot's motors are disabled");
                    }
                }
                last_robot = Some(robot);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::ros1::msgs::geometry_msgs::{Point, Pose, Quaternion as RosQuaternion};
    use roslibrust::RosMessageType;

    #[test]
    fn md5sums_are_the_robots() {
        assert_eq!(
            JointCommand::DESCRIPTION.md5sum,
            "19bfec8434dd568ab3c633d187c36f2e"
        );
        assert_eq!(
            AssemblyState::DESCRIPTION.md5sum,
            "356d9dd237ce73b2667da9235f541933"
        );
        assert_eq!(
            JointState::DESCRIPTION.md5sum,
            "3066dcd76a6cfaef579bd0f34173e9fd"
        );
        assert_eq!(
            EndpointState::DESCRIPTION.md5sum,
            "44bea01d596ff699fa1447bec34167ac"
        );
        assert_eq!(
            Float64::DESCRIPTION.md5sum,
            "fdb28210bfa9d7c91146260178d9a584"
        );
        assert_eq!(Bool::DESCRIPTION.md5sum, "8b94c1b53db61fb6aed406028ad6332a");
        assert_eq!(
            Empty::DESCRIPTION.md5sum,
            "d41d8cd98f00b204e9800998ecf8427e"
        );
        assert_eq!(
            UInt16::DESCRIPTION.md5sum,
            "1df79edf208b629fe6b81923a544552d"
        );
        assert_eq!(
            JointCommand::DESCRIPTION.ros_type_name,
            "baxter_core_msgs/JointCommand"
        );
        assert_eq!(
            JointCommand::POSITION_MODE,
            CommandMode::Position.ros_mode()
        );
        assert_eq!(
            JointCommand::RAW_POSITION_MODE,
            CommandMode::RawPosition.ros_mode()
        );
    }

    #[test]
    fn topics_of_a_limb() {
        let t = Topics::new("left");
        assert_eq!(t.command, "/robot/limb/left/joint_command");
        assert_eq!(t.timeout, "/robot/limb/left/joint_command_timeout");
        assert_eq!(t.speed_ratio, "/robot/limb/left/set_speed_ratio");
        assert_eq!(t.endpoint, "/robot/limb/left/endpoint_state");
    }

    #[test]
    fn endpoint_pose_checks_its_values() {
        let mut m = EndpointState {
            pose: Pose {
                position: Point {
                    x: 0.5,
                    y: 0.2,
                    z: 0.1,
                },
                orientation: RosQuaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                },
            },
            ..EndpointState::default()
        };
        let p = endpoint_pose(&m).unwrap();
        assert_eq!(p.translation.vector.x, 0.5);
        m.pose.orientation.w = 0.0;
        assert!(
            endpoint_pose(&m).is_none(),
            "a zero quaternion is no rotation"
        );
        m.pose.orientation.w = 1.0;
        m.pose.position.z = f64::NAN;
        assert!(endpoint_pose(&m).is_none());
    }
}
