//! Session recording to MCAP, for replay, figures and Foxglove.
//!
//! Why a crate of its own: both programs record (the master its device samples, forces,
//! commands and link statistics; the slave its commands, states and arm targets), the lab reads
//! recordings back, and none of them should carry the MCAP and JSON machinery in their
//! real-time code. The real-time side only pushes `Copy` values into a bounded lock-free queue
//! per channel ([`ChannelWriter::record`]: no allocation, no lock, never blocks; a full queue
//! drops and counts). A writer thread serialises them to JSON and writes MCAP chunks.
//!
//! Crash safety: the writer closes a chunk and flushes the file every
//! [`RecorderConfig::flush_interval`], so a recorder killed without warning leaves a file
//! whose every complete chunk is readable ([`read_recording`] tolerates the missing end).
//!
//! Messages are JSON with a JSON Schema per channel (MCAP's `json` message encoding and
//! `jsonschema` schema encoding), which Foxglove opens as they are. The arm's 3-D channels
//! ([`foxglove`]: frames, links and table, the commanded pose and the force, in Foxglove's
//! well-known schemas) are made on the writer thread from the recorded states
//! ([`RecorderBuilder::channel_deriving`]), never on a real-time thread; the live view sends
//! the same messages.
//!
//! The programs' `[record]` configuration section is here too ([`settings`]), so both
//! validate it alike.
#![warn(missing_docs)]

mod error;
pub mod foxglove;
pub mod messages;
mod reader;
pub mod schema;
pub mod settings;
mod writer;

pub use error::RecordError;
pub use reader::{
    read_recording, scan_recording, RawMessage, RecordedMessage, Recording, RecordingStream,
    ScanSummary,
};
pub use settings::{
    MasterLinkSampler, RawRecord, RecordConfigError, RecordSettings, SlaveStatsSampler,
    StatsSampler,
};
pub use writer::{
    ChannelSpec, ChannelWriter, Derive, Derived, JsonChannelWriter, Recorder, RecorderBuilder,
    RecorderConfig, RecordingSummary,
};
