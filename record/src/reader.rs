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

/// Reads a recording. A file cut short (no footer, a partial last chunk) is read up to its last
/// complete record and marked `truncated`; a file that is not MCAP at all is an error.
pub fn read_recording(path: &Path) -> Result<Recording, RecordError> {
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
    let mut out = Recording {
        truncated: !complete,
        metadata: session_metadata(&bytes),
        ..Recording::default()
    };
    for item in stream {
        match item {
            Ok(msg) => {
                if !out.schemas.contains_key(&msg.channel.topic) {
                    let name = msg.channel.schema.as_ref().map_or("", |s| s.name.as_str());
                    out.schemas
                        .insert(msg.channel.topic.clone(), name.to_owned());
                }
                let value = serde_json::from_slice(&msg.data).map_err(|e| RecordError::Decode {
                    topic: msg.channel.topic.clone(),
                    message: e.to_string(),
                })?;
                out.messages.push(RecordedMessage {
                    topic: msg.channel.topic.clone(),
                    log_time_ns: msg.log_time,
                    value,
                });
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
    out.messages.sort_by_key(|m| m.log_time_ns);
    Ok(out)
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
