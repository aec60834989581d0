//! The targets sent recently, by sequence number, so that the "current" force rendering can
//! find the target a (delayed) slave state was answering. A fixed ring: no allocation.

use nalgebra::Point3;

/// Number of targets kept: 4 s of commands at 1 kHz, beyond the longest round trip a
/// session renders from (the Analog-1-like link's outliers reach 3 s).
pub const HISTORY_LEN: usize = 4096;

#[derive(Debug, Clone)]
pub(crate) struct TargetHistory {
    entries: Box<[(u64, Point3<f64>); HISTORY_LEN]>,
}

impl TargetHistory {
    pub(crate) fn new() -> TargetHistory {
        TargetHistory {
            // Sequence 0 is never used by a command, so zeroed entries never match.
            entries: Box::new([(0, Point3::origin()); HISTORY_LEN]),
        }
    }

    pub(crate) fn record(&mut self, seq: u64, target_m: Point3<f64>) {
        self.entries[(seq % HISTORY_LEN as u64) as usize] = (seq, target_m);
    }

    pub(crate) fn get(&self, seq: u64) -> Option<Point3<f64>> {
        let (s, p) = self.entries[(seq % HISTORY_LEN as u64) as usize];
        (s == seq && seq != 0).then_some(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_recent_and_forgets_overwritten() {
        let mut h = TargetHistory::new();
        assert_eq!(h.get(0), None);
        for seq in 1..=2000u64 {
            h.record(seq, Point3::new(seq as f64, 0.0, 0.0));
        }
        assert_eq!(h.get(2000).unwrap().x, 2000.0);
        assert_eq!(h.get(1).unwrap().x, 1.0);
        for seq in 2001..=5000u64 {
            h.record(seq, Point3::new(seq as f64, 0.0, 0.0));
        }
        assert_eq!(h.get(5000 - HISTORY_LEN as u64 + 1).unwrap().x, 905.0);
        assert_eq!(h.get(100), None);
        assert_eq!(h.get(6000), None);
    }
}
