//! The writing side: typed channel handles for the real-time threads, one writer thread.

use crate::error::RecordError;
use crate::schema::Recordable;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use teleop_protocol::queue::DropQueue;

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
    queue: Arc<DropQueue<(u64, T)>>,
}

impl<T> Clone for ChannelWriter<T> {
    fn clone(&self) -> Self {
        Self {
            queue: self.queue.clone(),
        }
    }
}

impl<T: Recordable> ChannelWriter<T> {
    /// Queues `value` stamped `log_time_ns`. Returns false (and counts it) when the queue is
    /// full: a recording may lose values under overload, a control loop must not stall.
    pub fn record(&self, log_time_ns: u64, value: T) -> bool {
        self.queue.push((log_time_ns, value))
    }

    /// Values dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.queue.dropped()
    }
}

/// The producer's handle on a channel of messages encoded as JSON before they are queued, for
/// schemas defined elsewhere (Foxglove's well-known ones: nested arrays and names do not fit a
/// `Copy` value). Cheap to clone; `record` never blocks. Each message is an allocation, so this
/// is for observers and viewers, not for a real-time thread.
#[derive(Debug, Clone)]
pub struct JsonChannelWriter {
    queue: Arc<DropQueue<(u64, Vec<u8>)>>,
}

impl JsonChannelWriter {
    /// Queues one JSON message stamped `log_time_ns`. Returns false (and counts it) when the
    /// queue is full.
    pub fn record(&self, log_time_ns: u64, json: Vec<u8>) -> bool {
        self.queue.push((log_time_ns, json))
    }

    /// Messages dropped so far because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.queue.dropped()
    }
}

/// One channel's name and schema as the file declares it.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelSpec {
    /// The topic.
    pub topic: String,
    /// The schema's name (e.g. `foxglove.FrameTransforms`).
    pub schema_name: String,
    /// The JSON Schema.
    pub schema: serde_json::Value,
}

/// Messages made on the writer thread from the values of one channel, for channels whose
/// messages cost too much to make on a real-time thread (the arm's frames: forward kinematics
/// and JSON). The producer pushes its `Copy` values as usual; the writer writes each value,
/// then hands it to the derivation, which writes on its own channels through [`Derived`].
pub trait Derive<T>: Send {
    /// The channels it writes, in the order [`Derived::write`] numbers them.
    fn channels(&self) -> Vec<ChannelSpec>;
    /// Called with each value written on the source channel, in order, stamped `log_time_ns`.
    fn derive(&mut self, log_time_ns: u64, value: &T, out: &mut Derived<'_>);
}

/// Where a [`Derive`] writes: its channels, numbered as [`Derive::channels`] lists them.
pub struct Derived<'a> {
    writer: &'a mut mcap::Writer<BufWriter<File>>,
    sequence: &'a mut u32,
    ids: &'a [u16],
    counts: &'a mut [u64],
    error: Option<String>,
}

impl std::fmt::Debug for Derived<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Derived").field("ids", &self.ids).finish()
    }
}

impl Derived<'_> {
    /// Writes one JSON message on derived channel `index`, stamped `log_time_ns`. After a
    /// write error the rest are skipped; the recording reports the error when it finishes.
    pub fn write(&mut self, index: usize, log_time_ns: u64, json: &[u8]) {
        if self.error.is_some() {
            return;
        }
        let Some(&id) = self.ids.get(index) else {
            self.error = Some(format!("derived channel {index} was not declared"));
            return;
        };
        match write_message(self.writer, id, self.sequence, log_time_ns, json) {
            Ok(()) => self.counts[index] += 1,
            Err(e) => self.error = Some(e),
        }
    }
}

trait Drain: Send {
    /// The channels it writes: its own first, then any derived ones.
    fn specs(&self) -> Vec<ChannelSpec>;
    /// Values dropped because its queue was full.
    fn dropped(&self) -> u64;
    /// Writes what is queued on `ids` (as `specs` lists them), adding to `counts`.
    fn drain(
        &mut self,
        ids: &[u16],
        counts: &mut [u64],
        writer: &mut mcap::Writer<BufWriter<File>>,
        sequence: &mut u32,
        buf: &mut Vec<u8>,
    ) -> Result<(), String>;
}

struct Channel<T> {
    topic: String,
    queue: Arc<DropQueue<(u64, T)>>,
    derive: Option<Box<dyn Derive<T>>>,
}

impl<T: Recordable> Drain for Channel<T> {
    fn specs(&self) -> Vec<ChannelSpec> {
        let mut specs = vec![ChannelSpec {
            topic: self.topic.clone(),
            schema_name: T::SCHEMA_NAME.to_owned(),
            schema: T::json_schema(),
        }];
        if let Some(d) = &self.derive {
            specs.extend(d.channels());
        }
        specs
    }
    fn dropped(&self) -> u64 {
        self.queue.dropped()
    }
    fn drain(
        &mut self,
        ids: &[u16],
        counts: &mut [u64],
        writer: &mut mcap::Writer<BufWriter<File>>,
        sequence: &mut u32,
        buf: &mut Vec<u8>,
    ) -> Result<(), String> {
        let (own, derived_counts) = counts.split_at_mut(1);
        while let Some((t_ns, value)) = self.queue.pop() {
            buf.clear();
            serde_json::to_writer(&mut *buf, &value).map_err(|e| e.to_string())?;
            write_message(writer, ids[0], sequence, t_ns, buf)?;
            own[0] += 1;
            if let Some(d) = &mut self.derive {
                let mut out = Derived {
                    writer: &mut *writer,
                    sequence: &mut *sequence,
                    ids: &ids[1..],
                    counts: &mut *derived_counts,
                    error: None,
                };
                d.derive(t_ns, &value, &mut out);
                if let Some(e) = out.error {
                    return Err(e);
                }
            }
        }
        Ok(())
    }
}

struct JsonChannel {
    spec: ChannelSpec,
    queue: Arc<DropQueue<(u64, Vec<u8>)>>,
}

impl Drain for JsonChannel {
    fn specs(&self) -> Vec<ChannelSpec> {
        vec![self.spec.clone()]
    }
    fn dropped(&self) -> u64 {
        self.queue.dropped()
    }
    fn drain(
        &mut self,
        ids: &[u16],
        counts: &mut [u64],
        writer: &mut mcap::Writer<BufWriter<File>>,
        sequence: &mut u32,
        _buf: &mut Vec<u8>,
    ) -> Result<(), String> {
        while let Some((t_ns, json)) = self.queue.pop() {
            write_message(writer, ids[0], sequence, t_ns, &json)?;
            counts[0] += 1;
        }
        Ok(())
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
                &self
                    .channels
                    .iter()
                    .flat_map(|c| c.specs())
                    .map(|s| s.topic)
                    .collect::<Vec<_>>(),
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
        self.typed_channel(topic, None)
    }

    /// Declares a channel of `T` on `topic` whose values also feed `derive` on the writer
    /// thread, with the channels it writes, and returns the producer's handle.
    pub fn channel_deriving<T: Recordable>(
        &mut self,
        topic: &str,
        derive: impl Derive<T> + 'static,
    ) -> Result<ChannelWriter<T>, RecordError> {
        for spec in derive.channels() {
            self.check_free(&spec.topic)?;
        }
        self.typed_channel(topic, Some(Box::new(derive)))
    }

    fn check_free(&self, topic: &str) -> Result<(), RecordError> {
        if self
            .channels
            .iter()
            .flat_map(|c| c.specs())
            .any(|s| s.topic == topic)
        {
            return Err(RecordError::DuplicateTopic {
                topic: topic.to_owned(),
            });
        }
        Ok(())
    }

    fn typed_channel<T: Recordable>(
        &mut self,
        topic: &str,
        derive: Option<Box<dyn Derive<T>>>,
    ) -> Result<ChannelWriter<T>, RecordError> {
        self.check_free(topic)?;
        let queue = Arc::new(DropQueue::new(self.config.queue_capacity));
        self.channels.push(Box::new(Channel::<T> {
            topic: topic.to_owned(),
            queue: queue.clone(),
            derive,
        }));
        Ok(ChannelWriter { queue })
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
        self.check_free(topic)?;
        let queue = Arc::new(DropQueue::new(self.config.queue_capacity));
        self.channels.push(Box::new(JsonChannel {
            spec: ChannelSpec {
                topic: topic.to_owned(),
                schema_name: schema_name.to_owned(),
                schema,
            },
            queue: queue.clone(),
        }));
        Ok(JsonChannelWriter { queue })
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
        let mut declared = Vec::with_capacity(self.channels.len());
        for c in &self.channels {
            let mut ids = Vec::new();
            let mut topics = Vec::new();
            for spec in c.specs() {
                let schema = serde_json::to_vec(&spec.schema).expect("a JSON value serialises");
                let schema_id = writer
                    .add_schema(&spec.schema_name, "jsonschema", &schema)
                    .map_err(mcap_err)?;
                ids.push(
                    writer
                        .add_channel(schema_id, &spec.topic, "json", &BTreeMap::new())
                        .map_err(mcap_err)?,
                );
                topics.push(spec.topic);
            }
            declared.push(Declared { ids, topics });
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
            .spawn(move || {
                writer_thread(writer, channels, declared, config, stop_thread, thread_path)
            })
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

/// The MCAP channels of one drain, as its `specs` list them.
struct Declared {
    ids: Vec<u16>,
    topics: Vec<String>,
}

fn writer_thread(
    mut writer: mcap::Writer<BufWriter<File>>,
    mut channels: Vec<Box<dyn Drain>>,
    declared: Vec<Declared>,
    config: RecorderConfig,
    stop: Arc<AtomicBool>,
    path: String,
) -> Result<RecordingSummary, RecordError> {
    let err = |message: String| RecordError::Mcap {
        path: path.clone(),
        message,
    };
    let mut counts: Vec<Vec<u64>> = declared.iter().map(|d| vec![0; d.ids.len()]).collect();
    let mut sequence = 0u32;
    let mut buf = Vec::with_capacity(1024);
    let mut last_flush = Instant::now();
    loop {
        let stopping = stop.load(Ordering::Acquire);
        for ((c, d), n) in channels.iter_mut().zip(&declared).zip(&mut counts) {
            c.drain(&d.ids, n, &mut writer, &mut sequence, &mut buf)
                .map_err(err)?;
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
    let mut summary = RecordingSummary::default();
    for ((c, d), n) in channels.iter().zip(&declared).zip(&counts) {
        for (i, (topic, &count)) in d.topics.iter().zip(n).enumerate() {
            summary.messages.insert(topic.clone(), count);
            // Derived channels have no queue of their own: nothing of theirs is dropped.
            let dropped = if i == 0 { c.dropped() } else { 0 };
            summary.dropped.insert(topic.clone(), dropped);
        }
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
