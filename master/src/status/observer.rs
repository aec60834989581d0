//! The status observer: the servo's ticks into what the status line, the event log and the
//! end-of-run summary read.
//!
//! Why an observer: none of this steers the device or the arm, so it has no place in the
//! servo's own path ([`crate::servo`]); as a [`TickObserver`] it sees the tick's output and
//! the state it read, as the recorder does. It runs on the servo's thread, so each tick it
//! only stores into the shared block's lock-free fields: the telemetry snapshot (a mailbox),
//! the state-age histogram and the session totals (atomics), and the events of the tick
//! ([`crate::events::EventTracker`]) into the drop-counting queue. It allocates, locks, logs
//! and blocks never. The programs and the lab's harness install it through
//! [`crate::servo::HapticServo::new`] and [`crate::servo::HapticServo::observed`], so the
//! harness's figures are the programs'.

use std::sync::Arc;

use crate::control::Engagement;
use crate::events::{EventTracker, Measures};
use crate::shared::{Shared, TickReport, TickTotals};
use crate::tick::{Tick, TickObserver};

/// See the module docs.
#[derive(Debug)]
pub struct StatusObserver {
    shared: Arc<Shared>,
    events: EventTracker,
}

impl StatusObserver {
    /// An observer writing into `shared`.
    pub fn new(shared: Arc<Shared>) -> StatusObserver {
        StatusObserver {
            shared,
            events: EventTracker::new(),
        }
    }

    /// The event tracker (which conditions hold now).
    pub fn events(&self) -> &EventTracker {
        &self.events
    }
}

/// What a tick adds to the session totals: the force written; and, from a usable state, the
/// tracking error and the channel's energy by both programs' sums.
fn tick_totals(tick: &Tick<'_>) -> TickTotals {
    let out = tick.output;
    let t = &out.telemetry;
    let usable = tick.state.filter(|_| t.state_usable).map(|(_, r)| &r.msg);
    TickTotals {
        force_n: out.force.force_n.norm(),
        tracking_error_m: usable.map(|s| f64::from(s.tracking_error_m)),
        in_contact: t.in_contact && t.engagement == Engagement::Engaged,
        channel_energy_j: usable
            .map(|s| t.port_energy.net_j() + s.energy.input_j() - s.energy.output_j()),
    }
}

/// The age of the state a tick rendered from, ns: a usable state, once the clock offset is
/// known (before that the slave's stamp means nothing on our clock).
fn state_age_ns(tick: &Tick<'_>, offset_ns: Option<i64>) -> Option<u64> {
    let (_, r) = tick.state?;
    let offset_ns = offset_ns.filter(|_| tick.output.telemetry.state_usable)?;
    let sent_ns = (r.msg.slave_sent_ns as i128 - offset_ns as i128).max(0) as u64;
    Some(tick.now_ns.saturating_sub(sent_ns))
}

impl TickObserver for StatusObserver {
    fn observe(&mut self, tick: &Tick<'_>) {
        let shared = &*self.shared;
        let out = tick.output;
        let f = out.force.force_n;
        shared.telemetry.store(TickReport {
            now_ns: tick.now_ns,
            force_n: [f.x, f.y, f.z],
            telemetry: out.telemetry,
            sample: *tick.sample,
        });
        if let Some(age_ns) = state_age_ns(tick, shared.clock_offset.offset_ns()) {
            shared.state_age.record(age_ns);
        }
        shared.totals.record(&tick_totals(tick));
        self.events.track(
            tick.now_ns,
            out.events,
            &Measures::of(&out.telemetry),
            |t_ns, e| {
                shared.events.push((t_ns, e));
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{ControlConfig, ControlOutput, Controller};
    use crate::device::{DeviceButtons, DeviceSample, ServoCallback};
    use crate::servo::HapticServo;
    use crate::shared::AlignmentSummary;
    use std::sync::atomic::Ordering;
    use teleop_protocol::link::Received;
    use teleop_protocol::stats::Exchange;
    use teleop_protocol::{EnergyReport, SlaveMode, State};

    /// One tick as the test keeps it: its time, its output, the state it read.
    type Kept = (u64, ControlOutput, Option<State>);

    /// Keeps every tick's output and the state it read (a test may allocate).
    #[derive(Default)]
    struct Keep(Vec<Kept>);

    impl TickObserver for Keep {
        fn observe(&mut self, tick: &Tick<'_>) {
            let state = tick.state.map(|(_, r)| r.msg);
            self.0.push((tick.now_ns, *tick.output, state));
        }
    }

    /// A scripted run: released, then pressed, the slave answering every other tick with an
    /// error and energy sums that vary, and a clock offset known from tick 100 on.
    fn scripted_run() -> (Arc<Shared>, Vec<Kept>) {
        let shared = Arc::new(Shared::new(1_000_000));
        shared.peer_ready.store(true, Ordering::Release);
        let controller = Controller::new(ControlConfig::eq10_one_port(), None).unwrap();
        let mut servo =
            HapticServo::observed(controller, Arc::clone(&shared), || 0, Keep::default());
        let mut state = State {
            mode: SlaveMode::Engaged,
            ..Default::default()
        };
        for tick in 0..1500u64 {
            let now = 1_000_000 * (tick + 1);
            if tick == 100 {
                // The slave's clock 3 ms ahead of ours.
                assert!(shared.clock_offset.observe(&Exchange {
                    sent_ns: now - 400_000,
                    peer_recv_ns: now - 200_000 + 3_000_000,
                    peer_sent_ns: now - 190_000 + 3_000_000,
                    recv_ns: now,
                }));
            }
            if tick % 2 == 0 {
                if let Some(c) = shared.command.load() {
                    let x = 0.01 + 0.03 * ((tick as f64) * 0.01).sin().abs();
                    state.seq += 1;
                    state.echo_seq = c.seq;
                    state.echo_sent_ns = c.sent_ns;
                    state.slave_sent_ns = now + 3_000_000 - 150_000 * (tick % 7);
                    state.set_position_error_m([x, -0.5 * x, 0.0]);
                    state.energy = EnergyReport {
                        input_j: (tick as f32) * 1e-4,
                        output_j: (tick as f32) * 2e-4,
                        granted_j: 0.0,
                    };
                    shared.state.store(Received {
                        msg: state,
                        recv_ns: now,
                    });
                }
            }
            let sample = DeviceSample {
                joints_rad: [0.001 * (tick % 50) as f64, 0.3, 0.6],
                gimbal_rad: [0.0; 3],
                buttons: DeviceButtons {
                    button1: tick >= 20,
                    button2: false,
                },
                calibrated: true,
            };
            servo.servo(&sample, now);
        }
        let kept = std::mem::take(&mut servo.observer_mut().1 .0);
        (shared, kept)
    }

    #[test]
    fn the_observers_totals_and_state_ages_are_those_of_an_independent_count() {
        let (shared, ticks) = scripted_run();
        let offset_ns = shared.clock_offset.offset_ns().unwrap();
        let (mut max_force, mut max_e, mut sum_sq, mut engaged) = (0.0f64, 0.0f64, 0.0, 0u64);
        let (mut contact_sum, mut contact_ticks, mut min_energy) = (0.0, 0u64, f64::INFINITY);
        let mut ages = Vec::new();
        for (i, (now, out, state)) in ticks.iter().enumerate() {
            let t = &out.telemetry;
            let f = out.force.force_n.norm();
            max_force = max_force.max(f);
            if let (true, Some(s)) = (t.state_usable, state) {
                let e = f64::from(s.tracking_error_m);
                max_e = max_e.max(e);
                sum_sq += e * e;
                engaged += 1;
                let energy = t.port_energy.input_j - t.port_energy.output_j
                    + f64::from(s.energy.input_j)
                    - f64::from(s.energy.output_j);
                min_energy = min_energy.min(energy);
                if i >= 100 {
                    ages.push(
                        now.saturating_sub((s.slave_sent_ns as i64 - offset_ns).max(0) as u64),
                    );
                }
            }
            if t.in_contact && t.engagement == Engagement::Engaged {
                contact_sum += f;
                contact_ticks += 1;
            }
        }
        assert!(engaged > 1000 && max_force > 0.5, "{engaged} {max_force}");
        let s = shared.totals.summary(AlignmentSummary::default());
        assert_eq!(s.max_force_n, max_force);
        assert_eq!(s.max_tracking_error_m, max_e);
        assert_eq!(s.engaged_ticks, engaged);
        assert!((s.rms_tracking_error_m - (sum_sq / engaged as f64).sqrt()).abs() < 1e-12);
        assert_eq!(s.contact_ticks, contact_ticks);
        if contact_ticks > 0 {
            let mean = contact_sum / contact_ticks as f64;
            assert!((s.contact_force_mean_n - mean).abs() < 1e-9);
        }
        assert_eq!(s.min_channel_energy_j, Some(min_energy));
        let a = shared.state_age.summary();
        assert_eq!(a.count, ages.len() as u64);
        assert_eq!(a.min_ns as u64, *ages.iter().min().unwrap());
        assert_eq!(a.max_ns as u64, *ages.iter().max().unwrap());
        // The snapshot is the last tick's.
        let last = ticks.last().unwrap();
        let report = shared.telemetry.load().unwrap();
        assert_eq!(
            (report.now_ns, report.telemetry),
            (last.0, last.1.telemetry)
        );
    }
}
