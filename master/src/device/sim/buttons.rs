//! Scripted stylus buttons: when the operator holds the deadman and the clutch.

use crate::device::recording::Recording;
use crate::device::DeviceButtons;

/// Button presses over script time, as half-open intervals `[from_s, to_s)`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ButtonScript {
    /// Intervals during which button 1 (operator present) is held.
    pub present_s: Vec<(f64, f64)>,
    /// Intervals during which button 2 (clutch) is held.
    pub clutch_s: Vec<(f64, f64)>,
    /// Button samples taken from a recording (time, buttons), used instead of the intervals.
    recorded: Vec<(f64, [bool; 2])>,
}

impl ButtonScript {
    /// Operator present from `t_s` on, never clutching.
    pub fn present_from(t_s: f64) -> ButtonScript {
        ButtonScript {
            present_s: vec![(t_s, f64::INFINITY)],
            ..ButtonScript::default()
        }
    }

    /// No button ever pressed.
    pub fn never() -> ButtonScript {
        ButtonScript::default()
    }

    /// Adds a press of the operator-present button from `from_s` to `to_s`.
    pub fn with_present(mut self, from_s: f64, to_s: f64) -> ButtonScript {
        self.present_s.push((from_s, to_s));
        self
    }

    /// Adds a clutch press from `from_s` to `to_s`.
    pub fn with_clutch(mut self, from_s: f64, to_s: f64) -> ButtonScript {
        self.clutch_s.push((from_s, to_s));
        self
    }

    /// Releases the operator-present button at `t_s` (cuts every interval there).
    pub fn released_at(mut self, t_s: f64) -> ButtonScript {
        for iv in &mut self.present_s {
            iv.1 = iv.1.min(t_s);
        }
        self
    }

    /// The buttons of a recording, if it has them.
    pub fn from_recording(recording: &Recording) -> Option<ButtonScript> {
        let recorded: Vec<(f64, [bool; 2])> = recording
            .samples
            .iter()
            .map(|s| s.buttons.map(|b| (s.t_s, b)))
            .collect::<Option<_>>()?;
        Some(ButtonScript {
            recorded,
            ..ButtonScript::default()
        })
    }

    /// Buttons at script time `t_s`.
    pub fn at(&self, t_s: f64) -> DeviceButtons {
        if !self.recorded.is_empty() {
            // Last recorded row at or before t (rows are few and sorted).
            let i = self.recorded.partition_point(|(t, _)| *t <= t_s);
            let [b1, b2] = if i == 0 {
                [false, false]
            } else {
                self.recorded[i - 1].1
            };
            return DeviceButtons {
                button1: b1,
                button2: b2,
            };
        }
        let inside = |ivs: &[(f64, f64)]| ivs.iter().any(|&(a, b)| t_s >= a && t_s < b);
        DeviceButtons {
            button1: inside(&self.present_s),
            button2: inside(&self.clutch_s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_are_half_open() {
        let b = ButtonScript::present_from(1.0)
            .with_clutch(2.0, 3.0)
            .released_at(5.0);
        assert!(!b.at(0.99).button1);
        assert!(b.at(1.0).button1);
        assert!(!b.at(1.5).button2);
        assert!(b.at(2.0).button2 && b.at(2.99).button2 && !b.at(3.0).button2);
        assert!(b.at(4.99).button1 && !b.at(5.0).button1);
    }

    #[test]
    fn recorded_buttons_hold_the_last_row() {
        let rec = Recording::parse(
            "t_s,x_m,y_m,z_m,button1,button2\n0,0,0,0,0,0\n1,0,0,0,1,0\n2,0,0,0,1,1\n",
        )
        .unwrap();
        let b = ButtonScript::from_recording(&rec).unwrap();
        assert!(!b.at(0.5).button1);
        assert!(b.at(1.5).button1 && !b.at(1.5).button2);
        assert!(b.at(7.0).button2);
    }
}
