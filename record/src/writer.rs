//! The writing side: typed channel handles for the real-time threads, one writer thread.

use crate::schema::Recordable;
use crate::RecordError;
use crossbeam_queue::ArrayQueue;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How a recording is written.
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    /// Close the open chunk and flush the file this often; bounds what a crash can lose.
    pub flush_interval: Duration,
    /// Values each channel can hold before the writer drains them; beyond, values are dropped
    /// (and counted) rather than blocking the producer.
    pub queue_capacity: usize,
    /// Target size of an MCAP chunk, bytes.
    pub chunk_size_bytes: u64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            flush_interval: Duration::from_millis(200),
            queue_capacity: 8192,
            chunk_size_bytes: 256 * 1024,
        }
    }
}

/// The producer's handle on one channel. Cheap to clone; `record` never blocks.
#[derive(Debug)]
pub struct ChannelWriter<T> {
    queue: Arc<ArrayQueue<(u64, T)>>,
    dropped: Arc<AtomicU64>,
}

impl<T> Clone for ChannelWriter<T> {
    fn clone(&self) -> Self {
        Self {
            queue: self.queue.clone(),
            dropped: self.dropped.clone(),
        }
    }
}

impl<T: Recordable> ChannelWriter<T> {
    /// Queues `value` stamped `log_time_ns`. Returns false (and counts it) when the queue is
    /// full: a recording may lose values under overload, a control loop must not stall.
    pub fn record(&self, log_time_ns: u64, value: T) -> bool {
        if self.queue.push((log_time_ns, value)).is_ok() {
            true
        } else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }

    /// Values dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// The producer's handle on a channel of messages encoded as JSON before they are queued, for
/// schemas defined elsewhere (Foxglove's well-known ones: nested arrays and names do not fit a
/// `Copy` value). Cheap to clone; `record` never blocks. Each message is an allocation, so this
/// is for observers and viewers, not for a real-time thread.
#[derive(Debug, Clone)]
pub struct JsonChannelWriter {
    queue: Arc<ArrayQueue<(u64, Vec<u8>)>>,
    dropped: Arc<AtomicU64>,
}

impl JsonChannelWriter {
    /// Queues one JSON message stamped `log_time_ns`. Returns false (and counts it) when the
    /// queue is full.
    pub fn record(&self, log_time_ns: u64, json: Vec<u8>) -> bool {
        if self.queue.push((log_time_ns, json)).is_ok() {
            true
        } else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }

    /// Messages dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

trait Drain: Send {
    fn topic(&self) -> &str;
    fn schema_name(&self) -> &str;
    fn schema(&self) -> serde_json::Value;
    fn dropped(&self) -> u64;
    /// Writes what is queued; returns how many values.
    fn drain(
        &self,
        channel_id: u16,
        writer: &mut mcap::Writer<BufWriter<File>>,
        sequence: &mut u32,
        buf: &mut Vec<u8>,
    ) -> Result<usize, String>;
}

struct Channel<T> {
    topic: String,
    queue: Arc<ArrayQueue<(u64, T)>>,
    dropped: Arc<AtomicU64>,
}

impl<T: Recordable> Drain for Channel<T> {
    fn topic(&self) -> &str {
        &self.topic
    }
    fn schema_name(&self) -> &str {
        T::SCHEMA_NAME
    }
    fn schema(&self) -> serde_json::Value {
        T::json_schema()
    }
    fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
    fn drain(
        &self,
        channel_id: u16,
        writer: &mut mcap::Writer<BufWriter<File>>,
        sequence: &mut u32,
        buf: &mut Vec<u8>,
    ) -> Result<usize, String> {
        let mut n = 0;
        while let Some((t_ns, value)) = self.queue.pop() {
            buf.clear();
            serde_json::to_writer(&mut *buf, &value).map_err(|e| e.to_string())?;
            write_message(writer, channel_id, sequence, t_ns, buf)?;
            n += 1;
        }
        Ok(n)
    }
}

struct JsonChannel {
    topic: String,
    schema_name: String,
    schema: serde_json::Value,
    queue: Arc<ArrayQueue<(u64, Vec<u8>)>>,
    dropped: Arc<AtomicU64>,
}

impl Drain for JsonChannel {
    fn topic(&self) -> &str {
        &self.topic
    }
    fn schema_name(&self) -> &str {
        &self.schema_name
    }
    fn schema(&self) -> serde_json::Value {
        self.schema.clone()
    }
    fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
    fn drain(
        &self,
        channel_id: u16,
        writer: &mut mcap::Writer<BufWriter<File>>,
        sequence: &mut u32,
        _buf: &mut Vec<u8>,
    ) -> Result<usize, String> {
        let mut n = 0;
        while let Some((t_ns, json)) = self.queue.pop() {
            write_message(writer, channel_id, sequence, t_ns, &json)?;
            n += 1;
        }
        Ok(n)
    }
}

/// Writes one message of `channel_id` at `t_ns` (log and publish time), numbering it.
fn write_message(
    writer: &mut mcap::Writer<BufWriter<File>>,
    channel_id: u16,
    sequence: &mut u32,
    t_ns: u64,
    bytes: &[u8],
) -> Result<(), String> {
    *sequence = sequence.wrapping_add(1);
    writer
        .write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence: *sequence,
                log_time: t_ns,
                publish_time: t_ns,
            },
            bytes,
        )
        .map_err(|e| e.to_string())
}

/// Declares the channels of a recording, then starts it.
#[derive(Default)]
pub struct RecorderBuilder {
    config: RecorderConfig,
    channels: Vec<Box<dyn Drain>>,
    metadata: BTreeMap<String, String>,
}

impl std::fmt::Debug for RecorderBuilder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecorderBuilder")
            .field("config", &self.config)
            .field(
                "topics",
                &self.channels.iter().map(|c| c.topic()).collect::<Vec<_>>(),
            )
            .finish()
    }
}

impl RecorderBuilder {
    /// A builder with the given configuration.
    pub fn new(config: RecorderConfig) -> Self {
        Self {
            config,
            ..Self::default()
        }
    }

    /// Adds a key/value to the recording's `session` metadata record (program, version, …).
    pub fn metadata(mut self, key: &str, value: &str) -> Self {
        self.metadata.insert(key.to_owned(), value.to_owned());
        self
    }

    /// Declares a channel of `T` on `topic` and returns the producer's handle.
    pub fn channel<T: Recordable>(&mut self, topic: &str) -> Result<ChannelWriter<T>, RecordError> {
        if self.channels.iter().any(|c| c.topic() == topic) {
            return Err(RecordError::DuplicateTopic {
                topic: topic.to_owned(),
            });
        }
        let queue = Arc::new(ArrayQueue::new(self.config.queue_capacity.max(1)));
        let dropped = Arc::new(AtomicU64::new(0));
        self.channels.push(Box::new(Channel::<T> {
            topic: topic.to_owned(),
            queue: queue.clone(),
            dropped: dropped.clone(),
        }));
        Ok(ChannelWriter { queue, dropped })
    }

    /// Declares a channel of pre-encoded JSON messages on `topic`, with the schema `schema`
    /// named `schema_name` (e.g. `foxglove.FrameTransforms`), and returns the producer's
    /// handle.
    pub fn json_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema: serde_json::Value,
    ) -> Result<JsonChannelWriter, RecordError> {
        if self.channels.iter().any(|c| c.topic() == topic) {
            return Err(RecordError::DuplicateTopic {
                topic: topic.to_owned(),
            });
        }
        let queue = Arc::new(ArrayQueue::new(self.config.queue_capacity.max(1)));
        let dropped = Arc::new(AtomicU64::new(0));
        self.channels.push(Box::new(JsonChannel {
            topic: topic.to_owned(),
            schema_name: schema_name.to_owned(),
            schema,
            queue: queue.clone(),
            dropped: dropped.clone(),
        }));
        Ok(JsonChannelWriter { queue, dropped })
    }

    /// Creates the file, writes the schemas and channels, and starts the writer thread.
    pub fn start(self, path: &Path) -> Result<Recorder, RecordError> {
        let path_str = path.display().to_string();
        let mcap_err = |e: mcap::McapError| RecordError::Mcap {
            path: path_str.clone(),
            message: e.to_string(),
        };
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path_str.clone(),
            source,
        })?;
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("teleop-record ", env!("CARGO_PKG_VERSION")))
            .chunk_size(Some(self.config.chunk_size_bytes))
            .compression(Some(mcap::Compression::Lz4))
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        let mut ids = Vec::with_capacity(self.channels.len());
        for c in &self.channels {
            let schema = serde_json::to_vec(&c.schema()).expect("a JSON value serialises");
            let schema_id = writer
                .add_schema(c.schema_name(), "jsonschema", &schema)
                .map_err(mcap_err)?;
            let id = writer
                .add_channel(schema_id, c.topic(), "json", &BTreeMap::new())
                .map_err(mcap_err)?;
            ids.push(id);
        }
        if !self.metadata.is_empty() {
            writer
                .write_metadata(&mcap::records::Metadata {
                    name: "session".into(),
                    metadata: self.metadata.clone(),
                })
                .map_err(mcap_err)?;
        }
        writer.flush().map_err(mcap_err)?;
        let stop = Arc::new(AtomicBool::new(false));
        let stop_thread = stop.clone();
        let config = self.config.clone();
        let channels = self.channels;
        let thread_path = path_str.clone();
        let handle = std::thread::Builder::new()
            .name("recorder".into())
            .spawn(move || writer_thread(writer, channels, ids, config, stop_thread, thread_path))
            .map_err(|source| RecordError::Io {
                path: path_str.clone(),
                source,
            })?;
        Ok(Recorder {
            path: path.to_owned(),
            stop,
            handle: Some(handle),
        })
    }
}

/// What a finished recording holds.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RecordingSummary {
    /// Messages written, per topic.
    pub messages: BTreeMap<String, u64>,
    /// Values dropped because a queue was full, per topic.
    pub dropped: BTreeMap<String, u64>,
}

fn writer_thread(
    mut writer: mcap::Writer<BufWriter<File>>,
    channels: Vec<Box<dyn Drain>>,
    ids: Vec<u16>,
    config: RecorderConfig,
    stop: Arc<AtomicBool>,
    path: String,
) -> Result<RecordingSummary, RecordError> {
    let err = |message: String| RecordError::Mcap {
        path: path.clone(),
        message,
    };
    let mut summary = RecordingSummary::default();
    let mut sequence = 0u32;
    let mut buf = Vec::with_capacity(1024);
    let mut last_flush = Instant::now();
    loop {
        let stopping = stop.load(Ordering::Acquire);
        for (c, &id) in channels.iter().zip(&ids) {
            let n = c
                .drain(id, &mut writer, &mut sequence, &mut buf)
                .map_err(err)?;
            *summary.messages.entry(c.topic().to_owned()).or_default() += n as u64;
        }
        if stopping {
            break;
        }
        if last_flush.elapsed() >= config.flush_interval {
            writer.flush().map_err(|e| err(e.to_string()))?;
            last_flush = Instant::now();
        }
        std::thread::park_timeout(Duration::from_millis(5));
    }
    for c in &channels {
        summary.dropped.insert(c.topic().to_owned(), c.dropped());
    }
    writer.finish().map_err(|e| err(e.to_string()))?;
    Ok(summary)
}

/// A recording in progress. Dropping it finishes the file too; call [`Recorder::finish`] to
/// learn how it went.
#[derive(Debug)]
pub struct Recorder {
    path: PathBuf,
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<Result<RecordingSummary, RecordError>>>,
}

impl Recorder {
    /// Where the recording goes.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Drains every queue, writes the summary and footer, and closes the file.
    pub fn finish(mut self) -> Result<RecordingSummary, RecordError> {
        self.stop_and_join()
    }

    fn stop_and_join(&mut self) -> Result<RecordingSummary, RecordError> {
        self.stop.store(true, Ordering::Release);
        match self.handle.take() {
            Some(h) => {
                h.thread().unpark();
                h.join().unwrap_or_else(|_| {
                    Err(RecordError::Mcap {
                        path: self.path.display().to_string(),
                        message: "the writer thread panicked".into(),
                    })
                })
            }
            None => Ok(RecordingSummary::default()),
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.handle.is_some() {
            if let Err(e) = self.stop_and_join() {
                tracing::warn!(error = %e, "recording did not finish cleanly");
            }
        }
    }
}
