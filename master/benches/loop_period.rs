//! Achieved period of the polled 1 kHz haptic loop (target: p99 deviation from 1 ms
//! ≤ 50 µs on an idle machine).
//!
//! Criterion's custom timing reports the mean deviation of one period from 1 ms (each
//! "iteration" is one period; the returned time is |period − 1 ms|). The percentiles
//! (p50/p99/max of the deviation, and the tick compute time) come from the loop's own
//! statistics after a run of the real loop — simulated operator, controller and servo —
//! and are printed at the end.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use teleop_master::control::{ControlConfig, Controller};
use teleop_master::device::sim::SimDevice;
use teleop_master::device::HapticDevice;
use teleop_master::haptic_loop::{run_polled, tighten_timer_slack, LoopConfig};
use teleop_master::servo::HapticServo;
use teleop_master::shared::Shared;
use teleop_protocol::time::{monotonic_ns, sleep_until};

const PERIOD_NS: u64 = 1_000_000;

fn bench(c: &mut Criterion) {
    tighten_timer_slack();
    let cfg = LoopConfig::default();
    let mut group = c.benchmark_group("loop_period");
    group
        .sample_size(20)
        .measurement_time(Duration::from_secs(4));
    group.bench_function("precise_sleep_deviation_from_1ms", |b| {
        b.iter_custom(|iters| {
            let mut deviation = Duration::ZERO;
            let mut deadline = monotonic_ns();
            let mut last = deadline;
            for _ in 0..iters {
                deadline += PERIOD_NS;
                sleep_until(deadline, cfg.spin_ns, monotonic_ns);
                let now = monotonic_ns();
                deviation += Duration::from_nanos((now - last).abs_diff(PERIOD_NS));
                last = now;
            }
            deviation
        })
    });
    group.finish();

    // The real loop for 5 s, once at normal priority and once with `SCHED_FIFO` (what
    // `realtime = true` in the master's config asks for; it needs CAP_SYS_NICE or root).
    real_loop(&cfg, false);
    real_loop(&cfg, true);
}

/// Runs the real polled loop — simulated operator, controller, servo, statistics — for 5 s
/// and prints its period and compute percentiles.
fn real_loop(cfg: &LoopConfig, realtime: bool) {
    let mut device = SimDevice::named("circle").unwrap();
    let controller = Controller::new(ControlConfig::default(), device.info().max_force_n).unwrap();
    let shared = Arc::new(Shared::new(PERIOD_NS));
    let stats = Arc::clone(&shared);
    let mut servo = HapticServo::new(controller, shared, monotonic_ns);
    let stop = AtomicBool::new(false);
    let loop_cfg = LoopConfig {
        stop_at_end: false,
        realtime,
        ..*cfg
    };
    std::thread::scope(|s| {
        s.spawn(|| {
            std::thread::sleep(Duration::from_secs(5));
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        });
        // The loop runs on its own thread so that SCHED_FIFO stays with it.
        s.spawn(|| run_polled(&mut device, &mut servo, &loop_cfg, &stop, monotonic_ns).unwrap())
            .join()
            .unwrap();
    });
    let sum = stats.loop_stats.summary();
    println!(
        "haptic loop, 5 s at 1 kHz ({}, spin {} us): {} ticks, period deviation p50 {:.1} us p99 {:.1} us p99.9 {:.1} us max {:.1} us, overruns {}; tick compute p50 {:.2} us p99 {:.2} us max {:.1} us",
        if realtime { "SCHED_FIFO" } else { "normal priority" },
        loop_cfg.spin_ns / 1000,
        sum.ticks,
        sum.period_deviation.us().p50_us,
        sum.period_deviation.us().p99_us,
        sum.period_deviation.us().p999_us,
        sum.period_deviation.us().max_us,
        sum.overruns,
        sum.compute.us().p50_us,
        sum.compute.us().p99_us,
        sum.compute.us().max_us,
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
