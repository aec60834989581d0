//! The force–error alignment diagnostic: the angle between the rendered spring force and the
//! slave's reported error, seen in the device axes (equation 10 says the force points toward
//! the slave, so the angle is near 0).
//!
//! Why it is split in two: the angle is for analysis only (the end-of-run summary's
//! `totals.worst_force_error_angle_deg`), and its trigonometry and frame changes have no place
//! in the 1 kHz path. The servo's observer, [`AlignmentProbe`], only copies the two vectors
//! of each tick with a usable state into a bounded lock-free queue (a full queue drops and
//! counts, never blocks); [`ForceAlignment`], on the main thread, drains the queue and keeps
//! the worst angle.

use std::sync::Arc;

use nalgebra::Vector3;
use teleop_kinematics::mapping::WorkspaceMapping;
use teleop_protocol::queue::DropQueue;

pub use crate::shared::AlignmentSummary;
use crate::tick::{Tick, TickObserver};

/// Below this spring force, N, the direction of the force means nothing.
const MIN_FORCE_N: f64 = 0.05;

/// Ticks the queue holds: four seconds at 1 kHz, far more than the main thread's poll.
const QUEUE_LEN: usize = 4096;

/// The two vectors of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample {
    /// Eq. 10 spring force before gain and damping, device axes, N.
    spring_force_n: [f64; 3],
    /// The slave's reported position error, slave base frame, m.
    position_error_m: [f64; 3],
}

/// The servo's side: copies each usable tick's force and error into the queue.
#[derive(Debug)]
pub struct AlignmentProbe {
    queue: Arc<DropQueue<Sample>>,
}

impl TickObserver for AlignmentProbe {
    fn observe(&mut self, tick: &Tick<'_>) {
        let t = &tick.output.telemetry;
        let Some((_, received)) = tick.state.filter(|_| t.state_usable) else {
            return;
        };
        let s = t.spring_force_n;
        let sample = Sample {
            spring_force_n: [s.x, s.y, s.z],
            position_error_m: received.msg.position_error_m_f64(),
        };
        self.queue.push(sample);
    }
}

/// The analysis side: drains the probe's queue off the real-time thread.
#[derive(Debug)]
pub struct ForceAlignment {
    queue: Arc<DropQueue<Sample>>,
    mapping: WorkspaceMapping,
    summary: AlignmentSummary,
}

impl ForceAlignment {
    /// The analysis for a controller using `mapping`, and the probe to hand the servo.
    pub fn new(mapping: WorkspaceMapping) -> (ForceAlignment, AlignmentProbe) {
        let queue = Arc::new(DropQueue::new(QUEUE_LEN));
        let probe = AlignmentProbe {
            queue: Arc::clone(&queue),
        };
        let analysis = ForceAlignment {
            queue,
            mapping,
            summary: AlignmentSummary::default(),
        };
        (analysis, probe)
    }

    /// Takes every queued tick into the summary.
    pub fn drain(&mut self) {
        while let Some(s) = self.queue.pop() {
            let spring = Vector3::from(s.spring_force_n);
            let e_dev = teleop_kinematics::frames::baxter_to_omni_vector(
                &self
                    .mapping
                    .rotate_slave_to_master(&Vector3::from(s.position_error_m)),
            );
            if spring.norm() > MIN_FORCE_N && e_dev.norm() > 0.0 {
                let cos = (spring.dot(&e_dev) / (spring.norm() * e_dev.norm())).clamp(-1.0, 1.0);
                let angle_deg = cos.acos().to_degrees();
                let m = &mut self.summary;
                m.worst_force_error_angle_deg = m.worst_force_error_angle_deg.max(angle_deg);
                m.aligned_ticks += 1;
            }
        }
    }

    /// Ticks the probe dropped because the queue was full (not drained for seconds).
    pub fn dropped(&self) -> u64 {
        self.queue.dropped()
    }

    /// Drains, then the summary.
    pub fn summary(&mut self) -> AlignmentSummary {
        self.drain();
        self.summary
    }
}
