//! The real-time shell: a dedicated thread that runs the slave's control tick ([`tick`]) at a
//! fixed rate against an [`Arm`], through the lock-free block it shares with the network side
//! ([`crate::shared`]).
//!
//! Why the shell is thin: everything between the command mailbox and the complete `State` is
//! the tick, which the lab's harness runs too; the shell keeps the timing (a precise sleep to
//! the next deadline, the achieved period into the protocol's histogram of atomic buckets,
//! `teleop_protocol::stats::atomic`, the one the master's haptic loop records into), hands
//! each tick's output on (the state into the mailbox, the publisher thread woken with
//! `unpark`, a futex: no lock, no allocation; events into a bounded lock-free queue that the
//! network side drains and logs) and the stop: hold, wait for the arm to come to rest,
//! disable. Nothing in the loop allocates, locks, logs or touches the network. When a
//! recording runs ([`recording`]), each tick's state, period, targets and the command it
//! applied go into the recorder's bounded lock-free queues.

pub mod recording;
pub mod tick;

pub use crate::shared::Shared;

use std::sync::atomic::Ordering;
use std::thread::Thread;

use teleop_protocol::time::{monotonic_ns, sleep_until};
use teleop_protocol::SlaveMode;
use teleop_record::messages::{CommandRecord, SlaveTickRecord, StateRecord};

use crate::arm::Arm;
use crate::control::Controller;
use tick::{network_counters, SlaveTick, TickInput, TickOutput};

/// Settings of the control thread. The timing is in the master's haptic loop's unit, a
/// period of integer nanoseconds: the loop adds it to its deadline each tick on the
/// monotonic clock in nanoseconds, exactly, with no rounding to repeat. The files of both
/// programs write a rate (`rate_hz`, what a person reads); it becomes the period once,
/// before the loop starts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    /// Tick period, ns (500 Hz: 2 000 000).
    pub period_ns: u64,
    /// On stop: longest wait for the arm to come to rest before disabling, seconds.
    pub stop_timeout_s: f64,
    /// Joint speed below which the arm counts as at rest, rad/s.
    pub rest_speed_rad_s: f64,
    /// The final part of each wait is spent spinning for precision, ns.
    pub spin_ns: u64,
    /// Ask for `SCHED_FIFO` ([`teleop_protocol::rt`]).
    pub realtime: bool,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            period_ns: 2_000_000,
            stop_timeout_s: 2.0,
            rest_speed_rad_s: 0.02,
            spin_ns: 150_000,
            realtime: false,
        }
    }
}

/// Pushes one tick into the recording's queues (never blocks; a full queue counts a drop).
fn record_tick(
    taps: &recording::SlaveTaps,
    out: &TickOutput,
    controller: &Controller,
    now_ns: u64,
    period_ns: u64,
) {
    let state = &out.state;
    taps.states
        .record(state.slave_sent_ns, StateRecord::from(state));
    if let Some(c) = out.command.filter(|c| c.command.seq == state.echo_seq) {
        taps.commands_applied
            .record(now_ns, CommandRecord::from(&c.command));
    }
    taps.ticks.record(
        now_ns,
        SlaveTickRecord {
            period_ns,
            new_command: out.command.is_some(),
            echo_seq: state.echo_seq,
            has_target: out.targets_rad.is_some(),
            target_rad: out.targets_rad.unwrap_or_else(|| controller.target_rad()),
        },
    );
}

/// How the loop ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopReport {
    /// Ticks run.
    pub ticks: u64,
    /// The mode when the stop began.
    pub mode_at_stop: SlaveMode,
    /// Whether the arm was at rest when it was disabled (false: the stop timeout hit).
    pub came_to_rest: bool,
}

/// Runs the control loop until `shared.stop` is set and the arm has come to rest (or the
/// stop timeout passed), then disables the arm and publishes a last state.
///
/// `publisher` is woken after every state is stored.
pub fn run_control_loop<A: Arm>(
    mut arm: A,
    controller: Controller,
    shared: &Shared,
    config: LoopConfig,
    publisher: Option<Thread>,
) -> LoopReport {
    let period_ns = config.period_ns;
    let spin_ns = config.spin_ns;
    if !teleop_protocol::rt::tighten_timer_slack() {
        tracing::debug!("timer slack unchanged");
    }
    if config.realtime {
        if teleop_protocol::rt::try_realtime_priority() {
            tracing::info!(
                priority = teleop_protocol::rt::LOOP_PRIORITY,
                "control loop under SCHED_FIFO"
            );
        } else {
            tracing::warn!("SCHED_FIFO not permitted; the control loop runs at normal priority");
        }
    }
    if arm.enable().is_err() {
        shared.arm_errors.fetch_add(1, Ordering::Relaxed);
    }
    let mut tick = SlaveTick::new(controller);
    let t0 = monotonic_ns();
    let mut next = t0 + period_ns;
    let mut last_wake = t0;
    let mut stop_since: Option<u64> = None;
    let mut mode_at_stop = SlaveMode::Disabled;
    let mut ticks = 0u64;
    let stop_timeout_ns = (config.stop_timeout_s * 1e9) as u64;
    let came_to_rest = loop {
        sleep_until(next, spin_ns, monotonic_ns);
        let now = monotonic_ns();
        // Deadlines stay on the nominal grid; the measured period only feeds the histogram.
        let measured_ns = now - last_wake;
        shared.periods.record(measured_ns);
        last_wake = now;
        next += period_ns;
        if now > next {
            // Missed ticks are skipped, not run in a burst.
            next = now + period_ns;
        }
        let input = TickInput::read(shared, now, now - t0);
        let stop = input.stop_requested;
        let out = tick.tick(&input, &shared.commands, &mut arm, monotonic_ns);
        if out.arm_refused {
            shared.arm_errors.fetch_add(1, Ordering::Relaxed);
        }
        shared.states.store(out.state);
        if let Some(taps) = shared.taps.get() {
            record_tick(taps, &out, tick.controller(), now, measured_ns);
        }
        if let Some(p) = &publisher {
            p.unpark();
        }
        for e in out.events.iter() {
            shared.events.push((now, *e));
        }
        ticks += 1;
        shared.ticks.store(ticks, Ordering::Relaxed);

        if stop {
            let since = *stop_since.get_or_insert_with(|| {
                mode_at_stop = out.state.mode;
                now
            });
            let at_rest = arm
                .state()
                .is_none_or(|s| s.qd_rad_s.iter().all(|v| v.abs() < config.rest_speed_rad_s));
            let held = out.state.mode != SlaveMode::Engaged;
            if (held && at_rest && now - since > 5 * period_ns) || now - since > stop_timeout_ns {
                break held && at_rest;
            }
        }
    };
    if arm.disable().is_err() {
        shared.arm_errors.fetch_add(1, Ordering::Relaxed);
    }
    // One more step so that the last state says Disabled; it carries the counters too: it is
    // what the final status line reports.
    let now = monotonic_ns();
    let out = tick.last_tick(
        now,
        now - t0,
        network_counters(shared),
        &mut arm,
        monotonic_ns,
    );
    shared.states.store(out.state);
    for e in out.events.iter() {
        shared.events.push((now, *e));
    }
    shared.finished.store(true, Ordering::Release);
    if let Some(p) = &publisher {
        p.unpark();
    }
    LoopReport {
        ticks,
        mode_at_stop,
        came_to_rest,
    }
}
