//! The command thread: it publishes the control thread's newest joint targets as one
//! `JointCommand` each (woken by each new target, so commands go out at the control rate),
//! and the enable, reset and disable requests, on the robot's topics.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use roslibrust::ros1::Publisher;
use teleop_protocol::throttle::LogThrottle;
use teleop_protocol::throttled;
use teleop_protocol::time::monotonic_ns;
use tokio::runtime::Handle;

use super::topics::{ENABLE, RESET};
use crate::arm::ros1::bridge::Bridge;
use crate::arm::ros1::msgs::baxter_core_msgs::JointCommand;
use crate::arm::ros1::msgs::std_msgs::{Bool, Empty};

/// How often an enable request is repeated until the robot reports enabled.
const ENABLE_REPEAT: Duration = Duration::from_millis(100);
/// The command thread's idle wake-up (it is normally woken by each new target).
const SENDER_IDLE: Duration = Duration::from_millis(20);
/// How long a disable on exit is repeated until the robot reports disabled.
const DISABLE_WAIT: Duration = Duration::from_secs(1);

/// Publishes the control thread's targets, and the enable / reset / disable requests.
pub(super) struct CommandSender {
    pub(super) bridge: Arc<Bridge>,
    pub(super) runtime: Handle,
    pub(super) command: Publisher<JointCommand>,
    pub(super) enable: Publisher<Bool>,
    pub(super) reset: Publisher<Empty>,
    pub(super) message: JointCommand,
    pub(super) command_topic: String,
    pub(super) enable_timeout: Duration,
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

    /// Runs the thread until the bridge says stop.
    pub(super) fn run(mut self) {
        let b = Arc::clone(&self.bridge);
        let mut seen = 0u64;
        let mut enabling: Option<(Instant, Instant)> = None; // (deadline, last publish)
        let send_log = LogThrottle::per_second();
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
                            throttled!(
                                send_log,
                                error,
                                "cannot publish on {}: {e}",
                                self.command_topic
                            );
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
