//! Reading recordings back, including ones whose writer was killed mid-way.

use crate::error::RecordError;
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

/// A recording read as a stream, one message at a time, on demand: one chunk in memory at a
/// time, so a long recording is never held whole, and a reader of several recordings can
/// take from each as far as it needs (a merge in time order). The tolerance is
/// [`read_recording`]'s: a file without its end (a killed recorder) is read up to its last
/// complete record; a file that is not MCAP is an error at [`RecordingStream::open`].
pub struct RecordingStream {
    path: String,
    file: std::fs::File,
    reader: mcap::sans_io::LinearReader,
    complete: bool,
    past_data_end: bool,
    /// Schema id → name; channel id → (topic, schema name).
    schemas: BTreeMap<u16, String>,
    channels: BTreeMap<u16, (String, String)>,
    metadata: BTreeMap<String, String>,
    messages: u64,
    /// The current message: its channel, log time and bytes (copied out of the chunk).
    current: Option<(u16, u64)>,
    data: Vec<u8>,
}

impl std::fmt::Debug for RecordingStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingStream")
            .field("path", &self.path)
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

impl RecordingStream {
    /// Opens `path`, checking that it is MCAP and whether it ends with its footer.
    pub fn open(path: &Path) -> Result<RecordingStream, RecordError> {
        use mcap::sans_io::{LinearReader, LinearReaderOptions};
        use std::io::{Read, Seek, SeekFrom};

        let path_str = path.display().to_string();
        let io = |source| RecordError::Io {
            path: path_str.clone(),
            source,
        };
        let mut file = std::fs::File::open(path).map_err(io)?;
        let len = file.metadata().map_err(io)?.len();
        let magic_len = mcap::MAGIC.len() as u64;
        let mut head = [0u8; 8];
        if len < magic_len || file.read_exact(&mut head).is_err() || head[..] != mcap::MAGIC[..] {
            return Err(RecordError::Mcap {
                path: path_str,
                message: "not an MCAP file (no MCAP magic at the start)".into(),
            });
        }
        // A recorder that finished wrote the end magic; a killed one did not.
        let mut tail = [0u8; 8];
        let complete = len >= 2 * magic_len
            && file.seek(SeekFrom::Start(len - magic_len)).is_ok()
            && file.read_exact(&mut tail).is_ok()
            && tail[..] == mcap::MAGIC[..];
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        let reader = LinearReader::new_with_options(
            LinearReaderOptions::default().with_skip_end_magic(!complete),
        );
        Ok(RecordingStream {
            path: path_str,
            file,
            reader,
            complete,
            past_data_end: false,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            metadata: BTreeMap::new(),
            messages: 0,
            current: None,
            data: Vec::new(),
        })
    }

    /// True when the file ended before its footer (the recorder was killed).
    pub fn truncated(&self) -> bool {
        !self.complete
    }

    /// The `session` metadata record, once read (it is written before the first message).
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// Messages handed out so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// The next message in file order, or `None` at the end (of the file, or of its last
    /// complete record when it was cut short).
    pub fn next_message(&mut self) -> Result<Option<RawMessage<'_>>, RecordError> {
        use mcap::records::Record;
        use mcap::sans_io::LinearReadEvent;
        use std::io::Read;

        self.current = None;
        let fail = |path: &str, e: mcap::McapError| RecordError::Mcap {
            path: path.to_owned(),
            message: e.to_string(),
        };
        while self.current.is_none() {
            let Some(event) = self.reader.next_event() else {
                break;
            };
            let event = match event {
                Ok(e) => e,
                Err(e) if !self.complete => {
                    tracing::debug!(error = %e, "recording ends in a partial record");
                    break;
                }
                Err(e) => return Err(fail(&self.path, e)),
            };
            match event {
                LinearReadEvent::ReadRequest(n) => {
                    let buf = self.reader.insert(n);
                    let read = self.file.read(buf).map_err(|source| RecordError::Io {
                        path: self.path.clone(),
                        source,
                    })?;
                    self.reader.notify_read(read);
                }
                LinearReadEvent::Record { opcode, data } => {
                    if opcode == mcap::records::op::DATA_END {
                        self.past_data_end = true;
                        continue;
                    }
                    // The summary repeats schemas and channels: nothing new there.
                    if self.past_data_end {
                        continue;
                    }
                    let record = match mcap::parse_record(opcode, data) {
                        Ok(r) => r,
                        Err(e) if !self.complete => {
                            tracing::debug!(error = %e, "recording ends in a damaged record");
                            break;
                        }
                        Err(e) => return Err(fail(&self.path, e)),
                    };
                    match record {
                        Record::Schema { header, .. } => {
                            self.schemas.insert(header.id, header.name);
                        }
                        Record::Channel(c) => {
                            let schema =
                                self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                            self.channels.insert(c.id, (c.topic, schema));
                        }
                        Record::Metadata(m) if m.name == "session" => self.metadata = m.metadata,
                        Record::Message { header, data } => {
                            if !self.channels.contains_key(&header.channel_id) {
                                return Err(RecordError::Mcap {
                                    path: self.path.clone(),
                                    message: format!(
                                        "a message on channel {} before its channel record",
                                        header.channel_id
                                    ),
                                });
                            }
                            self.data.clear();
                            self.data.extend_from_slice(&data);
                            self.current = Some((header.channel_id, header.log_time));
                        }
                        _ => {}
                    }
                }
            }
        }
        let Some((channel, log_time_ns)) = self.current else {
            return Ok(None);
        };
        self.messages += 1;
        let (topic, schema) = &self.channels[&channel];
        Ok(Some(RawMessage {
            topic,
            schema,
            log_time_ns,
            data: &self.data,
        }))
    }
}

/// Hands every message of a recording to `visit`, in file order, reading the file as a
/// stream ([`RecordingStream`]), and says whether the file was cut short. The first error
/// `visit` returns ends the scan.
pub fn scan_recording(
    path: &Path,
    mut visit: impl FnMut(RawMessage<'_>) -> Result<(), RecordError>,
) -> Result<ScanSummary, RecordError> {
    let mut stream = RecordingStream::open(path)?;
    while let Some(m) = stream.next_message()? {
        visit(m)?;
    }
    Ok(ScanSummary {
        truncated: stream.truncated(),
        metadata: stream.metadata().clone(),
        messages: stream.messages(),
    })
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
