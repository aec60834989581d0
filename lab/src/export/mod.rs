//! Session recordings become a LeRobot v3.0 dataset (`teleop-lab export lerobot`).
//!
//! Why: teleoperation is how robot-learning labs collect demonstrations, and LeRobot's
//! dataset is what they train from; what they cannot record and we can is the operator's
//! side at its own rate. So every frame, at the dataset's fps on the master's clock, carries
//! the arm's state and the commanded target, and the 1 kHz haptic channels (force, stylus,
//! arm position) ride along as fixed windows of `1000 / fps` samples, none dropped or
//! repeated ([`frames`]).
//!
//! The steps: [`session`] surveys the recordings (one pass each: the clock offset, the
//! session's end, how far out of order each channel comes) and cuts the episodes (each
//! engagement, or each recording); `stream` reads them again, merged in time order on the
//! master's clock; [`frames`] places the 1 kHz ticks on a slot grid; `build` samples every
//! feature per frame; `files` writes the Parquet files and the metadata, `stats` the
//! statistics. What two of these steps pass between them stands below both: `plan` (the
//! items read out of the recordings and the session's plan, between the survey and the
//! streams) and `column` (a feature's values, between the frames and the files). Everything is written into a temporary folder beside the output and renamed
//! into place at the end, so a failed export leaves nothing behind, and an existing dataset
//! is replaced only when asked (`--force`).
//!
//! Why two passes and no more: the slave's times go through the offset the master estimated
//! over the whole session, and the session ends with the master's last tick, so the frames
//! can be made only once the recordings were read through; the second pass makes them as it
//! reads. Nothing of a session is held whole: the memory an export needs is what a few
//! frames, the channels' reordering and the statistics take, whatever the session's length
//! (docs/lerobot.md has the figures).

mod build;
mod column;
mod files;
pub mod frames;
mod plan;
pub mod session;
mod stats;
mod stream;

use std::path::{Path, PathBuf};

use plan::SessionPlan;

/// How a session is cut into episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EpisodeRule {
    /// Each engagement, from the operator's press to the release (the master's engagement
    /// changes, or else the slave's Engaged mode).
    Engagement,
    /// Each recording given is one episode, whole (recordings of separate sessions allowed).
    Recording,
}

/// What to export, and how.
#[derive(Debug, Clone)]
pub struct ExportOptions {
    /// The recordings (MCAP).
    pub recordings: Vec<PathBuf>,
    /// The dataset's folder.
    pub out: PathBuf,
    /// Frames per second: a divisor of 1000, so each frame holds a whole number of 1 kHz samples.
    pub fps: u32,
    /// The task every frame is labelled with.
    pub task: String,
    /// Episodes per engagement or per recording.
    pub episodes: EpisodeRule,
    /// Replace an existing output folder.
    pub force: bool,
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ExportSummary {
    /// The dataset's folder.
    pub out: PathBuf,
    /// Episodes.
    pub episodes: usize,
    /// Frames.
    pub frames: usize,
    /// Frames per second.
    pub fps: u32,
    /// 1 kHz samples in the windows (each tick once; 0 without a master recording).
    pub samples_1khz: usize,
    /// Window slots without a tick (gaps and the padding of last frames), held and masked.
    pub masked_slots: usize,
    /// Features written.
    pub features: Vec<String>,
    /// Recordings that ended without their footer, read to their last complete chunk.
    pub truncated: Vec<PathBuf>,
    /// LeRobot's `robot_type`.
    pub robot_type: String,
    /// Bytes written.
    pub bytes: u64,
}

/// Why an export failed; each names what was wrong.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// `--fps` does not divide the haptic rate.
    #[error("--fps {fps}: must divide 1000 (the haptic loop's rate), so that every frame holds a whole number of 1 kHz samples (e.g. 10, 20, 25, 50, 100)")]
    Fps {
        /// What was asked.
        fps: u32,
    },
    /// No recording was given.
    #[error("no recording given")]
    NoRecordings,
    /// A file could not be read or written.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a recording.
    #[error("{path}: not a session recording: {message}")]
    NotARecording {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// The recording holds no message.
    #[error("{path}: the recording is empty (no message in it)")]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// The recording holds no state of the arm.
    #[error("{path}: the recording has no arm states (/teleop/state): nothing to observe")]
    NoStates {
        /// The file.
        path: PathBuf,
    },
    /// Two recordings are not of one session.
    #[error("{first} and {other} are not of one session (no command or state in common); pass --episodes recording to export each as an episode of its own")]
    DifferentSessions {
        /// The first recording.
        first: PathBuf,
        /// The one that does not match it.
        other: PathBuf,
    },
    /// Two master recordings of one session.
    #[error("{first} and {other} are both a master's recording of one session; give one")]
    TwoMasters {
        /// The first.
        first: PathBuf,
        /// The second.
        other: PathBuf,
    },
    /// Nothing to export: the operator never engaged.
    #[error("{recordings}: the operator never engaged (no engagement in the recordings); pass --episodes recording to export the whole recordings")]
    NoEngagement {
        /// The recordings, comma-separated.
        recordings: String,
    },
    /// The output exists.
    #[error("{path} exists; pass --force to replace it")]
    OutputExists {
        /// The folder.
        path: PathBuf,
    },
    /// The Parquet writer failed.
    #[error("{path}: Parquet: {message}")]
    Parquet {
        /// The file.
        path: PathBuf,
        /// What the writer said.
        message: String,
    },
}

impl ExportError {
    fn io(path: &Path, source: std::io::Error) -> ExportError {
        ExportError::Io {
            path: path.to_owned(),
            source,
        }
    }

    fn from_record(path: &Path, e: teleop_record::RecordError) -> ExportError {
        match e {
            teleop_record::RecordError::Io { source, .. } => ExportError::io(path, source),
            other => ExportError::NotARecording {
                path: path.to_owned(),
                message: match other {
                    teleop_record::RecordError::Mcap { message, .. } => message,
                    e => e.to_string(),
                },
            },
        }
    }
}

/// A folder being written, removed unless [`Staging::commit`] renames it into place.
#[derive(Debug)]
struct Staging {
    path: PathBuf,
    done: bool,
}

impl Staging {
    fn new(out: &Path) -> Result<Staging, ExportError> {
        let name = out
            .file_name()
            .map_or_else(|| "dataset".into(), |n| n.to_string_lossy().into_owned());
        let parent = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(|e| ExportError::io(&parent, e))?;
        let path = parent.join(format!(".{name}.partial-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir(&path).map_err(|e| ExportError::io(&path, e))?;
        Ok(Staging { path, done: false })
    }

    fn commit(mut self, out: &Path, force: bool) -> Result<(), ExportError> {
        if out.exists() {
            if !force {
                return Err(ExportError::OutputExists {
                    path: out.to_owned(),
                });
            }
            std::fs::remove_dir_all(out).map_err(|e| ExportError::io(out, e))?;
        }
        std::fs::rename(&self.path, out).map_err(|e| ExportError::io(out, e))?;
        self.done = true;
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_dir_all(&self.path);
        }
    }
}

fn folder_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| match e.file_type() {
            Ok(t) if t.is_dir() => folder_bytes(&e.path()),
            _ => e.metadata().map_or(0, |m| m.len()),
        })
        .sum()
}

/// Exports the recordings to a LeRobot v3.0 dataset in `opts.out`.
pub fn export(opts: &ExportOptions) -> Result<ExportSummary, ExportError> {
    if opts.fps == 0 || 1000 % opts.fps != 0 {
        return Err(ExportError::Fps { fps: opts.fps });
    }
    if opts.recordings.is_empty() {
        return Err(ExportError::NoRecordings);
    }
    if opts.out.exists() && !opts.force {
        return Err(ExportError::OutputExists {
            path: opts.out.clone(),
        });
    }
    let plans: Vec<SessionPlan> = match opts.episodes {
        EpisodeRule::Engagement => vec![session::plan(&opts.recordings, opts.episodes)?],
        EpisodeRule::Recording => opts
            .recordings
            .iter()
            .map(|p| session::plan(std::slice::from_ref(p), opts.episodes))
            .collect::<Result<_, _>>()?,
    };
    if plans.iter().all(|p| p.spans.is_empty()) {
        for p in &plans {
            session::check_sessions(p, None)?;
        }
        return Err(ExportError::NoEngagement {
            recordings: opts
                .recordings
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
        });
    }
    let avail = build::Available::of(&plans);
    let extras = files::InfoExtras {
        robot_type: plans[0].robot_type.clone(),
        fps: opts.fps,
        samples_per_frame: (1000 / opts.fps) as usize,
        clock: plans
            .iter()
            .map(|s| {
                serde_json::json!({
                    "recordings": s.recordings().iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
                    "slave_minus_master_ns": s.offset_ns,
                    "estimate": if s.offset_from_exchanges {
                        "the master's clock-offset estimate over the recorded exchanges"
                    } else {
                        "one-way: the smallest slave receive minus master send"
                    },
                })
            })
            .collect(),
    };
    let truncated: Vec<PathBuf> = plans.iter().flat_map(SessionPlan::truncated).collect();
    let staging = Staging::new(&opts.out)?;
    files::write_tasks(&staging.path, std::slice::from_ref(&opts.task))?;
    let mut sink = files::DataSink::new(
        &staging.path,
        build::columns(avail, (1000 / opts.fps) as usize),
        &opts.task,
    );
    let features: Vec<String> = sink.columns().iter().map(|c| c.name.to_owned()).collect();
    let mut counts = build::WindowCounts::default();
    for plan in &plans {
        build::build_session(plan, avail, opts.fps, &mut sink, &mut counts)?;
    }
    let written = sink.finish(&extras)?;
    let bytes = folder_bytes(&staging.path);
    staging.commit(&opts.out, opts.force)?;
    Ok(ExportSummary {
        out: opts.out.clone(),
        episodes: written.episodes,
        frames: written.frames,
        fps: opts.fps,
        samples_1khz: counts.samples_1khz,
        masked_slots: counts.masked_slots,
        features,
        truncated,
        robot_type: extras.robot_type,
        bytes,
    })
}
