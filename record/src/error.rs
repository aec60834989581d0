//! The one error type of recording and of reading recordings.
//!
//! Why a module of its own: the writer and the reader both return it and the crate's root
//! names it for the programs, so it stands below all three rather than in the root that
//! gathers them.

/// Errors of recording and reading recordings.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordError {
    /// The file could not be created, written or read.
    #[error("recording {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP library refused an operation or the file is not MCAP.
    #[error("recording {path}: MCAP: {message}")]
    Mcap {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// Two channels were declared with the same topic.
    #[error("recording: topic `{topic}` declared twice")]
    DuplicateTopic {
        /// The topic.
        topic: String,
    },
    /// A message on a topic is not the JSON its reader expects.
    #[error("recording: message on `{topic}` does not decode: {message}")]
    Decode {
        /// The topic.
        topic: String,
        /// What serde said.
        message: String,
    },
}
