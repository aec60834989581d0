//! Recorded stylus trajectories (CSV), for the replay backend and the sim's replay script.
//!
//! One header line names the columns; the kind of recording follows from it:
//!
//! * raw angles: `t_s,j1_rad,j2_rad,j3_rad,g1_rad,g2_rad,g3_rad[,button1,button2]` — what
//!   OpenHaptics reported, replayable verbatim;
//! * pose: `t_s,x_m,y_m,z_m[,q4_rad,q5_rad,q6_rad][,button1,button2]` — the wrist centre in
//!   the Omni's device axes (x right, y up, z toward the operator; and, optionally, the DH gimbal angles), for scripted motions
//!   written by hand or by another tool.
//!
//! Times start anywhere but must increase strictly; buttons are `0`/`1`. Lines starting with
//! `#` and blank lines are ignored. Errors name the line and the column.

use std::path::Path;

/// What a recording's rows hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordingKind {
    /// Raw actuator and gimbal angles.
    RawAngles,
    /// Wrist-centre position (and optional gimbal angles).
    Pose,
}

/// One row of a recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedSample {
    /// Time since the first row, s.
    pub t_s: f64,
    /// Raw actuator angles (raw recordings) or wrist position, m (pose recordings).
    pub values: [f64; 3],
    /// Raw gimbal angles (raw recordings) or DH gimbal angles q4..q6 (pose recordings), rad;
    /// zero when a pose recording has none.
    pub gimbal_rad: [f64; 3],
    /// Buttons when the recording has them.
    pub buttons: Option<[bool; 2]>,
}

/// A recording loaded in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// Kind of the rows.
    pub kind: RecordingKind,
    /// Rows, times starting at 0.
    pub samples: Vec<RecordedSample>,
}

/// Errors reading a recording.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordingError {
    /// The file could not be read.
    #[error("cannot read recording {path}: {source}")]
    Io {
        /// Path.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// The header names an unknown layout.
    #[error("recording header `{header}` is neither raw angles (t_s,j1_rad,j2_rad,j3_rad,g1_rad,g2_rad,g3_rad[,button1,button2]) nor pose (t_s,x_m,y_m,z_m[,q4_rad,q5_rad,q6_rad][,button1,button2])")]
    BadHeader {
        /// The header line.
        header: String,
    },
    /// A row has the wrong number of fields.
    #[error("line {line}: expected {expected} fields, found {found}")]
    FieldCount {
        /// 1-based line number.
        line: usize,
        /// Fields in the header.
        expected: usize,
        /// Fields on the line.
        found: usize,
    },
    /// A field is not a finite number (or not 0/1 for a button).
    #[error("line {line}, column `{column}`: `{value}` is not a valid value")]
    BadValue {
        /// 1-based line number.
        line: usize,
        /// Column name.
        column: String,
        /// The text.
        value: String,
    },
    /// Times do not increase.
    #[error("line {line}: time {t_s} s does not increase (previous {previous_s} s)")]
    TimeNotIncreasing {
        /// 1-based line number.
        line: usize,
        /// Time on this line.
        t_s: f64,
        /// Time on the previous row.
        previous_s: f64,
    },
    /// No rows.
    #[error("recording has no rows")]
    Empty,
}

const RAW_COLUMNS: [&str; 7] = [
    "t_s", "j1_rad", "j2_rad", "j3_rad", "g1_rad", "g2_rad", "g3_rad",
];
const POSE_COLUMNS: [&str; 4] = ["t_s", "x_m", "y_m", "z_m"];
const POSE_GIMBAL_COLUMNS: [&str; 3] = ["q4_rad", "q5_rad", "q6_rad"];
const BUTTON_COLUMNS: [&str; 2] = ["button1", "button2"];

impl Recording {
    /// Reads a recording from a file.
    pub fn load(path: &Path) -> Result<Recording, RecordingError> {
        let text = std::fs::read_to_string(path).map_err(|source| RecordingError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Recording::parse(&text)
    }

    /// Parses a recording from CSV text.
    pub fn parse(text: &str) -> Result<Recording, RecordingError> {
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim()))
            .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
        let (_, header) = lines.next().ok_or(RecordingError::Empty)?;
        let columns: Vec<&str> = header.split(',').map(str::trim).collect();
        let (kind, has_gimbal, has_buttons) =
            classify(&columns).ok_or_else(|| RecordingError::BadHeader {
                header: header.to_string(),
            })?;
        let mut samples = Vec::new();
        let mut t0 = None;
        let mut previous_s = f64::NEG_INFINITY;
        for (line, row) in lines {
            let fields: Vec<&str> = row.split(',').map(str::trim).collect();
            if fields.len() != columns.len() {
                return Err(RecordingError::FieldCount {
                    line,
                    expected: columns.len(),
                    found: fields.len(),
                });
            }
            let num = |i: usize| -> Result<f64, RecordingError> {
                fields[i]
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| RecordingError::BadValue {
                        line,
                        column: columns[i].to_string(),
                        value: fields[i].to_string(),
                    })
            };
            let button = |i: usize| -> Result<bool, RecordingError> {
                match fields[i] {
                    "0" => Ok(false),
                    "1" => Ok(true),
                    other => Err(RecordingError::BadValue {
                        line,
                        column: columns[i].to_string(),
                        value: other.to_string(),
                    }),
                }
            };
            let t_abs = num(0)?;
            if t_abs <= previous_s {
                return Err(RecordingError::TimeNotIncreasing {
                    line,
                    t_s: t_abs,
                    previous_s,
                });
            }
            previous_s = t_abs;
            let t_start = *t0.get_or_insert(t_abs);
            let values = [num(1)?, num(2)?, num(3)?];
            let gimbal_rad = if has_gimbal {
                [num(4)?, num(5)?, num(6)?]
            } else {
                [0.0; 3]
            };
            let buttons = if has_buttons {
                let b = columns.len() - 2;
                Some([button(b)?, button(b + 1)?])
            } else {
                None
            };
            samples.push(RecordedSample {
                t_s: t_abs - t_start,
                values,
                gimbal_rad,
                buttons,
            });
        }
        if samples.is_empty() {
            return Err(RecordingError::Empty);
        }
        Ok(Recording { kind, samples })
    }

    /// Duration from the first to the last row, s.
    pub fn duration_s(&self) -> f64 {
        self.samples.last().map_or(0.0, |s| s.t_s)
    }

    /// The row interpolated linearly at `t_s` (held at the ends); buttons from the row at or
    /// before `t_s`. `hint` is the index found last time, so a forward scan costs O(1).
    pub fn sample_at(&self, t_s: f64, hint: &mut usize) -> RecordedSample {
        let s = &self.samples;
        if *hint >= s.len() || s[*hint].t_s > t_s {
            *hint = 0;
        }
        while *hint + 1 < s.len() && s[*hint + 1].t_s <= t_s {
            *hint += 1;
        }
        let a = s[*hint];
        if *hint + 1 >= s.len() || t_s <= a.t_s {
            return RecordedSample { t_s, ..a };
        }
        let b = s[*hint + 1];
        let w = (t_s - a.t_s) / (b.t_s - a.t_s);
        let lerp = |x: [f64; 3], y: [f64; 3]| core::array::from_fn(|i| x[i] + w * (y[i] - x[i]));
        RecordedSample {
            t_s,
            values: lerp(a.values, b.values),
            gimbal_rad: lerp(a.gimbal_rad, b.gimbal_rad),
            buttons: a.buttons,
        }
    }
}

fn classify(columns: &[&str]) -> Option<(RecordingKind, bool, bool)> {
    let (has_buttons, body) =
        if columns.len() >= 2 && columns[columns.len() - 2..] == BUTTON_COLUMNS {
            (true, &columns[..columns.len() - 2])
        } else {
            (false, columns)
        };
    if body == RAW_COLUMNS {
        return Some((RecordingKind::RawAngles, true, has_buttons));
    }
    if body.len() >= 4 && body[..4] == POSE_COLUMNS {
        if body.len() == 4 {
            return Some((RecordingKind::Pose, false, has_buttons));
        }
        if body[4..] == POSE_GIMBAL_COLUMNS {
            return Some((RecordingKind::Pose, true, has_buttons));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_raw_angles_with_buttons_and_interpolates() {
        let text = "# comment\nt_s,j1_rad,j2_rad,j3_rad,g1_rad,g2_rad,g3_rad,button1,button2\n\
                    10.0,0,0,0,0,0,0,1,0\n10.5,1,2,3,4,5,6,1,1\n";
        let rec = Recording::parse(text).unwrap();
        assert_eq!(rec.kind, RecordingKind::RawAngles);
        assert_eq!(rec.samples.len(), 2);
        assert_eq!(rec.duration_s(), 0.5);
        let mut hint = 0;
        let mid = rec.sample_at(0.25, &mut hint);
        assert_eq!(mid.values, [0.5, 1.0, 1.5]);
        assert_eq!(mid.gimbal_rad, [2.0, 2.5, 3.0]);
        assert_eq!(mid.buttons, Some([true, false]));
        let end = rec.sample_at(9.0, &mut hint);
        assert_eq!(end.values, [1.0, 2.0, 3.0]);
    }

    #[test]
    fn parses_pose_without_gimbal() {
        let rec = Recording::parse("t_s,x_m,y_m,z_m\n0,0.1,0,0\n1,0.2,0,0\n").unwrap();
        assert_eq!(rec.kind, RecordingKind::Pose);
        assert_eq!(rec.samples[1].gimbal_rad, [0.0; 3]);
        assert_eq!(rec.samples[1].buttons, None);
    }

    #[test]
    fn rejects_bad_input_with_the_place_named() {
        let err = Recording::parse("t_s,a,b\n").unwrap_err();
        assert!(matches!(err, RecordingError::BadHeader { .. }), "{err}");
        let err = Recording::parse("t_s,x_m,y_m,z_m\n0,1,2\n").unwrap_err();
        assert!(matches!(
            err,
            RecordingError::FieldCount {
                line: 2,
                expected: 4,
                found: 3
            }
        ));
        let err = Recording::parse("t_s,x_m,y_m,z_m\n0,1,nan,3\n").unwrap_err();
        assert!(err.to_string().contains("y_m"), "{err}");
        let err = Recording::parse("t_s,x_m,y_m,z_m\n1,1,2,3\n1,1,2,3\n").unwrap_err();
        assert!(matches!(
            err,
            RecordingError::TimeNotIncreasing { line: 3, .. }
        ));
        let err = Recording::parse("t_s,x_m,y_m,z_m,button1,button2\n0,1,2,3,1,2\n").unwrap_err();
        assert!(err.to_string().contains("button2"), "{err}");
        assert!(matches!(
            Recording::parse("t_s,x_m,y_m,z_m\n"),
            Err(RecordingError::Empty)
        ));
    }
}
