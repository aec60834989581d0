//! The real-time shell: runs the servo at the device's rate.
//!
//! Polled devices get a dedicated thread that wakes every period with a precise sleep
//! (sleep until shortly before the deadline, then spin), reads the device, runs the servo
//! and writes the force. Self-clocked devices (OpenHaptics) get the same servo handed to
//! their scheduler through [`HapticDevice::run_scheduler`]. Either way the controller is the
//! same. The thread asks for a 1 ns timer slack and, if allowed, `SCHED_FIFO`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use teleop_protocol::time::sleep_until;

use crate::device::{DeviceError, ForceCommand, HapticDevice, ServoCallback, ServoTiming};

/// Timing of the polled loop, in the unit the slave's control loop uses too
/// (`teleop_slave::runtime::LoopConfig`): a period of integer nanoseconds, added to the
/// deadline each tick exactly; the file's `loop.rate_hz` becomes it once, at validation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    /// Period, ns (1 kHz: 1 000 000).
    pub period_ns: u64,
    /// How long before a deadline sleeping stops and spinning starts, ns.
    pub spin_ns: u64,
    /// Try to run the thread with real-time priority (`SCHED_FIFO`); failure is reported and
    /// the loop runs anyway.
    pub realtime: bool,
    /// End the loop when the device says it has finished (a script or recording ended).
    pub stop_at_end: bool,
}

impl Default for LoopConfig {
    fn default() -> Self {
        LoopConfig {
            period_ns: 1_000_000,
            spin_ns: 150_000,
            realtime: false,
            stop_at_end: true,
        }
    }
}

pub use teleop_protocol::rt::{tighten_timer_slack, try_realtime_priority};

/// Why the loop ended.
#[derive(Debug)]
pub enum LoopEnd {
    /// `stop` was set.
    Stopped,
    /// The device finished (its script or recording ended).
    Finished,
}

/// Runs a polled device at `cfg.period_ns` until `stop` is set (or the device finishes, with
/// `cfg.stop_at_end`). A missed deadline is not caught up: the next deadline is one period
/// after now.
pub fn run_polled<D: HapticDevice + ?Sized>(
    device: &mut D,
    servo: &mut dyn ServoCallback,
    cfg: &LoopConfig,
    stop: &AtomicBool,
    clock: fn() -> u64,
) -> Result<LoopEnd, DeviceError> {
    let mut deadline = clock();
    let end = loop {
        if stop.load(Ordering::Relaxed) {
            break LoopEnd::Stopped;
        }
        if cfg.stop_at_end && device.finished() {
            break LoopEnd::Finished;
        }
        let now = clock();
        let sample = match device.read(now) {
            Ok(s) => s,
            Err(e) => {
                device.release();
                return Err(e);
            }
        };
        let force = servo.servo(&sample, now);
        if let Err(e) = device.write_force(&force, now) {
            device.release();
            return Err(e);
        }
        deadline += cfg.period_ns;
        let after = clock();
        if after >= deadline {
            deadline = after + cfg.period_ns;
        }
        sleep_until(deadline, cfg.spin_ns, clock);
    };
    device.release();
    Ok(end)
}

/// Runs `device` with `servo` on the current thread, polled or self-clocked, until `stop`.
pub fn run_device<D: HapticDevice + ?Sized>(
    device: &mut D,
    servo: &mut dyn ServoCallback,
    cfg: &LoopConfig,
    stop: &AtomicBool,
    clock: fn() -> u64,
) -> Result<LoopEnd, DeviceError> {
    if !tighten_timer_slack() {
        tracing::debug!("timer slack unchanged");
    }
    if cfg.realtime && !try_realtime_priority() {
        tracing::warn!("SCHED_FIFO not permitted; the haptic loop runs at normal priority");
    }
    match device.timing() {
        ServoTiming::Polled => run_polled(device, servo, cfg, stop, clock),
        ServoTiming::SelfClocked => {
            let r = device.run_scheduler(servo, stop);
            let _ = device.write_force(&ForceCommand::ZERO, clock());
            r.map(|()| LoopEnd::Stopped)
        }
    }
}

/// Spawns the haptic thread for a boxed device; the thread returns the device when it ends.
pub fn spawn<S>(
    mut device: Box<dyn HapticDevice>,
    mut servo: S,
    cfg: LoopConfig,
    stop: Arc<AtomicBool>,
    clock: fn() -> u64,
) -> std::io::Result<std::thread::JoinHandle<Result<(LoopEnd, S), DeviceError>>>
where
    S: ServoCallback + 'static,
{
    std::thread::Builder::new()
        .name("haptic".into())
        .spawn(move || {
            let end = run_device(device.as_mut(), &mut servo, &cfg, &stop, clock)?;
            Ok((end, servo))
        })
}
