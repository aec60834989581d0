//! The supervisor task: it asks the rosmaster (its XML-RPC API) whether it still answers, and
//! logs every change of the link's health and of the robot's state. The control thread acts
//! on the same data but never logs.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use roslibrust::ros1::MasterClient;
use teleop_protocol::time::monotonic_ns;

use crate::arm::ros1::bridge::{Bridge, Health};
use crate::arm::ros1::robot::RobotState;

/// The supervisor's period for health checks and their logs.
const SUPERVISE_PERIOD: Duration = Duration::from_millis(20);

/// What the supervisor watches, and how often it asks the rosmaster.
pub(super) struct Supervisor {
    pub(super) bridge: Arc<Bridge>,
    pub(super) master: MasterClient,
    pub(super) master_uri: String,
    pub(super) check_every: Duration,
    pub(super) limb: &'static str,
    pub(super) state_timeout_ns: u64,
}

/// Watches the rosmaster and logs every change of the link's health and of the robot's
/// state: the control thread acts on the same data but never logs.
pub(super) async fn supervise(s: Supervisor) {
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
