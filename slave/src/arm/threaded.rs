//! A simulated arm on a thread of its own, beside the control loop, as a real robot is.
//!
//! Why: a simulator behind [`Arm`] integrates its physics inside [`Arm::advance`], and the
//! control loop calls that inside its tick, so the tick paid for the physics: 75 µs a tick
//! stepped inline, 3.3 µs with the simulator on this thread, 1.1 µs against an arm that costs
//! nothing (`cargo bench -p teleop-slave --bench tick`, one run), and up to
//! `max_catch_up_steps` steps after a stall. A real Baxter runs its joint controllers beside
//! ours and only exchanges targets and states with it (the ROS 1 backend's latest-value
//! slots); [`ThreadedArm`] gives a simulator the same shape. Its thread advances the
//! simulator on the monotonic clock every `step_ns`, applies the newest wishes of the
//! control loop (enabled or not, the targets, resets) and publishes the arm's state and
//! status; the control thread's side only loads and stores mailboxes
//! ([`teleop_protocol::mailbox::Mailbox`]: lock-free, no allocation), so its tick costs what
//! a tick against a real robot costs.
//!
//! The wishes travel as one value, so an enable and the first targets after it are never
//! seen out of order: a target sent before an enable is never applied after it (the arm
//! holds where it is when its motors come on, as [`Arm::enable`] says).
//!
//! The lab's harness does not use this: it steps the simulator inline on its virtual clock,
//! for its determinism.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use teleop_protocol::mailbox::Mailbox;
use teleop_protocol::time::{monotonic_ns, sleep_until};

use super::{Arm, ArmError, ArmFault, ArmState, ArmStatus, JOINTS};

/// What the control loop last asked of the arm, as one value.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Wishes {
    enabled: bool,
    /// The newest targets, numbered; `None` since the last enable.
    targets: Option<(u64, [f64; JOINTS])>,
    /// Resets asked for so far.
    resets: u64,
}

/// What the two sides share.
struct Link {
    wishes: Mailbox<Wishes>,
    state: Mailbox<ArmState>,
    status: Mailbox<ArmStatus>,
    stop: AtomicBool,
    /// Set by the thread when it ends, also by a panic of the simulator.
    ended: AtomicBool,
    /// Steps the thread has run (a test reads that it runs).
    steps: AtomicU64,
}

/// Marks the thread ended when it returns or unwinds.
struct EndGuard(Arc<Link>);

impl Drop for EndGuard {
    fn drop(&mut self) {
        self.0.ended.store(true, Ordering::Release);
    }
}

/// An arm whose simulator runs on its own thread (see the module doc).
pub struct ThreadedArm {
    link: Arc<Link>,
    thread: Option<JoinHandle<()>>,
    names: [&'static str; JOINTS],
    wishes: Wishes,
    next_target: u64,
    /// The monotonic clock minus the caller's clock, as of the last [`Arm::advance`].
    clock_offset_ns: u64,
}

/// Why a [`ThreadedArm`] could not start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ThreadedArmError {
    /// A step of 0 ns would spin.
    #[error("the simulator's thread needs a step above 0 ns")]
    ZeroStep,
    /// The operating system refused the thread.
    #[error("cannot start the simulator's thread: {0}")]
    Spawn(#[from] std::io::Error),
}

impl std::fmt::Debug for ThreadedArm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ThreadedArm")
            .field("enabled", &self.wishes.enabled)
            .field("steps", &self.steps())
            .field("ended", &self.ended())
            .finish_non_exhaustive()
    }
}

impl ThreadedArm {
    /// Moves `arm` onto a thread named `name` that advances it every `step_ns` on the
    /// monotonic clock.
    pub fn spawn<A: Arm + 'static>(
        arm: A,
        step_ns: u64,
        name: &str,
    ) -> Result<Self, ThreadedArmError> {
        if step_ns == 0 {
            return Err(ThreadedArmError::ZeroStep);
        }
        let names = arm.joint_names();
        let status = arm.status();
        let wishes = Wishes {
            enabled: status.enabled,
            targets: None,
            resets: 0,
        };
        let link = Arc::new(Link {
            wishes: Mailbox::default(),
            state: Mailbox::default(),
            status: Mailbox::default(),
            stop: AtomicBool::new(false),
            ended: AtomicBool::new(false),
            steps: AtomicU64::new(0),
        });
        link.wishes.store(wishes);
        if let Some(s) = arm.state() {
            link.state.store(s);
        }
        link.status.store(status);
        let theirs = Arc::clone(&link);
        let thread = std::thread::Builder::new()
            .name(name.to_owned())
            .spawn(move || run(arm, &theirs, step_ns))?;
        Ok(Self {
            link,
            thread: Some(thread),
            names,
            wishes,
            next_target: 0,
            clock_offset_ns: 0,
        })
    }

    /// Steps the simulator's thread has run.
    pub fn steps(&self) -> u64 {
        self.link.steps.load(Ordering::Relaxed)
    }

    fn ended(&self) -> bool {
        self.link.ended.load(Ordering::Acquire)
    }

    fn wish(&mut self, change: impl FnOnce(&mut Wishes)) {
        change(&mut self.wishes);
        self.link.wishes.store(self.wishes);
    }
}

/// The simulator's thread: apply the wishes, advance, publish, sleep to the next step.
fn run<A: Arm>(mut arm: A, link: &Arc<Link>, step_ns: u64) {
    let _end = EndGuard(Arc::clone(link));
    teleop_protocol::rt::tighten_timer_slack();
    let mut enabled = arm.status().enabled;
    let mut applied_target = None;
    let mut applied_resets = 0;
    let mut next = monotonic_ns();
    while !link.stop.load(Ordering::Acquire) {
        if let Some(w) = link.wishes.load() {
            if w.resets != applied_resets {
                applied_resets = w.resets;
                // A simulator's reset cannot fail in a way the loop could act on; its status
                // says whether a fault remains.
                let _ = arm.reset();
            }
            if w.enabled != enabled {
                enabled = w.enabled;
                applied_target = None;
                let _ = if enabled { arm.enable() } else { arm.disable() };
            }
            if let Some((n, q)) = w.targets.filter(|_| enabled) {
                if applied_target != Some(n) {
                    applied_target = Some(n);
                    let _ = arm.command_positions(&q);
                }
            }
        }
        arm.advance(monotonic_ns());
        if let Some(s) = arm.state() {
            link.state.store(s);
        }
        link.status.store(arm.status());
        link.steps.fetch_add(1, Ordering::Relaxed);
        next += step_ns;
        let now = monotonic_ns();
        if now > next {
            // Behind: the simulator has caught up in `advance`; the next step is a step away.
            next = now + step_ns;
        }
        sleep_until(next, 0, monotonic_ns);
    }
}

impl Drop for ThreadedArm {
    fn drop(&mut self) {
        self.link.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            // A panic of the simulator has already been reported by the thread itself.
            let _ = t.join();
        }
    }
}

impl Arm for ThreadedArm {
    fn joint_names(&self) -> [&'static str; JOINTS] {
        self.names
    }

    fn advance(&mut self, now_ns: u64) {
        // The simulator's time passes on its own thread; only remember how the caller's clock
        // relates to the monotonic clock its states are stamped with.
        self.clock_offset_ns = monotonic_ns().saturating_sub(now_ns);
    }

    fn state(&self) -> Option<ArmState> {
        self.link.state.load().map(|s| ArmState {
            stamp_ns: s.stamp_ns.saturating_sub(self.clock_offset_ns),
            ..s
        })
    }

    fn status(&self) -> ArmStatus {
        let reported = self.link.status.load().unwrap_or_default();
        ArmStatus {
            enabled: self.wishes.enabled,
            fault: if self.ended() {
                Some(ArmFault::Hardware)
            } else {
                reported.fault
            },
            stale: reported.stale,
        }
    }

    fn command_positions(&mut self, q_target_rad: &[f64; JOINTS]) -> Result<(), ArmError> {
        if self.ended() {
            return Err(ArmError::Faulted {
                fault: ArmFault::Hardware,
            });
        }
        if !self.wishes.enabled {
            return Err(ArmError::Disabled);
        }
        self.next_target += 1;
        let n = self.next_target;
        self.wish(|w| w.targets = Some((n, *q_target_rad)));
        Ok(())
    }

    fn enable(&mut self) -> Result<(), ArmError> {
        if self.ended() {
            return Err(ArmError::Faulted {
                fault: ArmFault::Hardware,
            });
        }
        if !self.wishes.enabled {
            self.wish(|w| {
                w.enabled = true;
                w.targets = None;
            });
        }
        Ok(())
    }

    fn disable(&mut self) -> Result<(), ArmError> {
        // The targets stay, unapplied while disabled; an enable forgets them.
        self.wish(|w| w.enabled = false);
        Ok(())
    }

    fn reset(&mut self) -> Result<(), ArmError> {
        self.wish(|w| w.resets += 1);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::model::ArmModel;
    use crate::arm::sim::{SimArm, SimConfig};
    use std::time::{Duration, Instant};

    fn physics_arm() -> ThreadedArm {
        let sim = SimArm::new(&ArmModel::baxter(), SimConfig::default()).unwrap();
        ThreadedArm::spawn(sim, 1_000_000, "test-sim").unwrap()
    }

    /// Waits (up to 10 s) until `done` holds, polling the arm as a control loop would.
    fn wait_for(arm: &mut ThreadedArm, mut done: impl FnMut(&ThreadedArm) -> bool) -> bool {
        let until = Instant::now() + Duration::from_secs(10);
        while Instant::now() < until {
            arm.advance(monotonic_ns());
            if done(arm) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        false
    }

    #[test]
    fn the_arm_follows_targets_while_the_caller_only_reads_and_writes() {
        let mut arm = physics_arm();
        let start = arm.state().unwrap().q_rad;
        let mut target = start;
        target[0] += 0.2;
        arm.command_positions(&target).unwrap();
        // The thread runs the physics: the caller never advances the simulator, yet the
        // shoulder gets within 5 mrad of its target (the PD gains settle in 0.5 s).
        assert!(
            wait_for(&mut arm, |a| (a.state().unwrap().q_rad[0] - target[0])
                .abs()
                < 5e-3),
            "the arm did not reach its target: {:?}",
            arm.state()
        );
        assert!(arm.steps() > 100, "{} steps", arm.steps());
    }

    #[test]
    fn targets_sent_before_an_enable_are_not_applied_after_it() {
        let mut arm = physics_arm();
        let held = arm.state().unwrap().q_rad;
        let mut far = held;
        far[0] += 0.3;
        // Targets, then off and on again at once: the thread sees the last wishes, and an
        // arm whose motors come on holds where it is.
        arm.command_positions(&far).unwrap();
        arm.disable().unwrap();
        assert_eq!(arm.command_positions(&far), Err(ArmError::Disabled));
        arm.enable().unwrap();
        let steps = arm.steps();
        assert!(wait_for(&mut arm, |a| a.steps() > steps + 300));
        let now = arm.state().unwrap().q_rad;
        // Followed, the shoulder would have gone 0.3 rad in those 0.3 s; held, it stays
        // within the few mrad the hold's PD allows (measured: under 1 mrad).
        assert!(
            (now[0] - held[0]).abs() < 0.02,
            "the shoulder went from {} to {} towards a target sent before the enable",
            held[0],
            now[0]
        );
    }

    #[test]
    fn states_are_stamped_on_the_callers_clock() {
        let mut arm = physics_arm();
        let origin = monotonic_ns();
        assert!(wait_for(&mut arm, |_| monotonic_ns() > origin + 20_000_000));
        // The caller's clock starts now at 0: the newest state is at most a few steps old.
        arm.advance(0);
        let stamp = arm.state().unwrap().stamp_ns;
        assert!(
            stamp < 50_000_000,
            "stamp {stamp} ns on a clock that just began"
        );
    }

    #[test]
    fn a_simulator_that_dies_is_a_hardware_fault() {
        struct Breaks;
        impl Arm for Breaks {
            fn joint_names(&self) -> [&'static str; JOINTS] {
                ["j"; JOINTS]
            }
            fn advance(&mut self, _: u64) {
                panic!("the simulator broke (this panic is the test's)");
            }
            fn state(&self) -> Option<ArmState> {
                None
            }
            fn status(&self) -> ArmStatus {
                ArmStatus {
                    enabled: true,
                    ..ArmStatus::default()
                }
            }
            fn command_positions(&mut self, _: &[f64; JOINTS]) -> Result<(), ArmError> {
                Ok(())
            }
            fn enable(&mut self) -> Result<(), ArmError> {
                Ok(())
            }
            fn disable(&mut self) -> Result<(), ArmError> {
                Ok(())
            }
            fn reset(&mut self) -> Result<(), ArmError> {
                Ok(())
            }
        }
        let mut arm = ThreadedArm::spawn(Breaks, 1_000_000, "test-breaks").unwrap();
        assert!(wait_for(&mut arm, |a| a.status().fault.is_some()));
        assert_eq!(arm.status().fault, Some(ArmFault::Hardware));
        assert_eq!(
            arm.command_positions(&[0.0; JOINTS]),
            Err(ArmError::Faulted {
                fault: ArmFault::Hardware
            })
        );
    }

    #[test]
    fn a_zero_step_is_refused() {
        let sim = SimArm::new(&ArmModel::baxter(), SimConfig::default()).unwrap();
        assert!(matches!(
            ThreadedArm::spawn(sim, 0, "test-zero"),
            Err(ThreadedArmError::ZeroStep)
        ));
    }
}
