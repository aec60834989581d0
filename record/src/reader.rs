//! Reading recordings back, including ones whose writer was killed mid-way.

use crate::RecordError;
use serde::de::DeserializeOwned;
use std::collections::BTreeMap;
use std::path::Path;

/// One recorded message.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedMessage {
    /// Its channel's topic.
    pub topic: String,
    /// Log time, ns (the recording program's monotonic clock).
    pub log_time_ns: u64,
    /// The message, as JSON.
    pub value: serde_json::Value,
}

/// A recording read back.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// Every message, in log-time order.
    pub messages: Vec<RecordedMessage>,
    /// True when the file ended before its footer (the recorder was killed); everything up to
    /// the last complete chunk is in `messages`.
    pub truncated: bool,
    /// Schema name of each topic that has messages (e.g. `teleop.State`).
    pub schemas: BTreeMap<String, String>,
    /// The `session` metadata record (recorder, program version, options), if written.
    pub metadata: BTreeMap<String, String>,
}

impl Recording {
    /// The messages of one topic, decoded as `T`, with their log times.
    pub fn topic<T: DeserializeOwned>(&self, topic: &str) -> Result<Vec<(u64, T)>, RecordError> {
        self.messages
            .iter()
            .filter(|m| m.topic == topic)
            .map(|m| {
                serde_json::from_value(m.value.clone())
                    .map(|v| (m.log_time_ns, v))
                    .map_err(|e| RecordError::Decode {
                        topic: topic.to_owned(),
                        message: e.to_string(),
                    })
            })
            .collect()
    }

    /// The topics present, sorted.
    pub fn topics(&self) -> Vec<String> {
        let mut t: Vec<String> = self.messages.iter().map(|m| m.topic.clone()).collect();
        t.sort();
        t.dedup();
        t
    }
}

/// One message as [`scan_recording`] hands it over: still the recorded JSON bytes, so a
/// reader that wants typed values decodes them straight into its own type.
#[derive(Debug, Clone, Copy)]
pub struct RawMessage<'a> {
    /// Its channel's topic.
    pub topic: &'a str,
    /// Its channel's schema name (e.g. `teleop.State`; empty when the channel has none).
    pub schema: &'a str,
    /// Log time, ns (the recording program's monotonic clock).
    pub log_time_ns: u64,
    /// The message, as recorded (JSON).
    pub data: &'a [u8],
}

/// What a scan found besides the messages.
#[derive(Debug, Clone, Default)]
pub struct ScanSummary {
    /// True when the file ended before its footer (the recorder was killed).
    pub truncated: bool,
    /// The `session` metadata record (recorder, program version, options), if written.
    pub metadata: BTreeMap<String, String>,
    /// Messages handed to the visitor.
    pub messages: u64,
}

/// Hands every message of a recording to `visit`, in file order (chunk by chunk, so a long
/// recording is never decoded whole into memory), and says whether the file was cut short.
/// The tolerance is [`read_recording`]'s: a file without its footer is read up to its last
/// complete record; a file that is not MCAP is an error. The first error `visit` returns
/// ends the scan.
pub fn scan_recording(
    path: &Path,
    mut visit: impl FnMut(RawMessage<'_>) -> Result<(), RecordError>,
) -> Result<ScanSummary, RecordError> {
    let path_str = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|source| RecordError::Io {
        path: path_str.clone(),
        source,
    })?;
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordError::Mcap {
            path: path_str,
            message: "not an MCAP file (no MCAP magic at the start)".into(),
        });
    }
    let complete = mcap::read::footer(&bytes).is_ok();
    let stream = mcap::MessageStream::new_with_options(
        &bytes,
        enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic),
    )
    .map_err(|e| RecordError::Mcap {
        path: path_str.clone(),
        message: e.to_string(),
    })?;
    let mut out = ScanSummary {
        truncated: !complete,
        metadata: session_metadata(&bytes),
        messages: 0,
    };
    for item in stream {
        match item {
            Ok(msg) => {
                visit(RawMessage {
                    topic: &msg.channel.topic,
                    schema: msg.channel.schema.as_ref().map_or("", |s| s.name.as_str()),
                    log_time_ns: msg.log_time,
                    data: &msg.data,
                })?;
                out.messages += 1;
            }
            Err(e) if !complete => {
                tracing::debug!(error = %e, "recording ends in a partial record");
                break;
            }
            Err(e) => {
                return Err(RecordError::Mcap {
                    path: path_str,
                    message: e.to_string(),
                })
            }
        }
    }
    Ok(out)
}

/// Reads a recording. A file cut short (no footer, a partial last chunk) is read up to its last
/// complete record and marked `truncated`; a file that is not MCAP at all is an error.
pub fn read_recording(path: &Path) -> Result<Recording, RecordError> {
    let mut messages = Vec::new();
    let mut schemas = BTreeMap::new();
    let scan = scan_recording(path, |msg| {
        if !schemas.contains_key(msg.topic) {
            schemas.insert(msg.topic.to_owned(), msg.schema.to_owned());
        }
        let value = serde_json::from_slice(msg.data).map_err(|e| RecordError::Decode {
            topic: msg.topic.to_owned(),
            message: e.to_string(),
        })?;
        messages.push(RecordedMessage {
            topic: msg.topic.to_owned(),
            log_time_ns: msg.log_time_ns,
            value,
        });
        Ok(())
    })?;
    messages.sort_by_key(|m| m.log_time_ns);
    Ok(Recording {
        messages,
        truncated: scan.truncated,
        schemas,
        metadata: scan.metadata,
    })
}

/// The `session` metadata record, read by a linear scan that stops at the first damaged
/// record (the writer puts it before any chunk, so a truncated file still has it).
fn session_metadata(bytes: &[u8]) -> BTreeMap<String, String> {
    let Ok(reader) = mcap::read::LinearReader::new_with_options(
        bytes,
        enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic),
    ) else {
        return BTreeMap::new();
    };
    for record in reader {
        match record {
            Ok(mcap::records::Record::Metadata(m)) if m.name == "session" => return m.metadata,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    BTreeMap::new()
}
