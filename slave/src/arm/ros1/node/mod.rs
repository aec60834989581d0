//! The ROS side of the backend: joining the graph, the startup checks, and the owner of
//! the parts that run while the arm is driven. One module each: `topics` (the robot's topic
//! names and their registration), `sender` (the command thread, the publisher of joint
//! targets), `subscribers` (joint states, end point, robot state), `supervisor` (the
//! rosmaster watch and the health logs), and `error`, a leaf they all share.

mod error;
mod sender;
mod subscribers;
mod supervisor;
mod topics;

pub use error::Ros1Error;

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use roslibrust::ros1::{MasterClient, NodeHandle, Publisher};
use teleop_protocol::time::monotonic_ns;
use tokio::runtime::Handle;
use tokio::task::JoinHandle;

use self::error::topic_err;
use self::sender::CommandSender;
use self::subscribers::{endpoint_task, joint_states_task, robot_state_task};
use self::supervisor::{supervise, Supervisor};
use self::topics::{
    advertise, subscribe, Topics, ENABLE, JOINT_STATES, RESET, ROBOT_STATE, STATE_RATE,
};
use super::bridge::{Bridge, Health};
use super::config::{CommandMode, Ros1Config};
use super::joints::JointPicker;
use super::msgs::baxter_core_msgs::{AssemblyState, EndpointState, JointCommand};
use super::msgs::sensor_msgs::JointState;
use super::msgs::std_msgs::{Bool, Empty, Float64, UInt16};
use super::robot::RobotState;
use super::Ros1Arm;
use crate::arm::model::joint_names;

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
