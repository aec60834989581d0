//! The dataset's files: the frames' Parquet file, `meta/info.json`, `meta/stats.json`,
//! `meta/tasks.parquet` and `meta/episodes/chunk-000/file-000.parquet`, in LeRobot v3.0's
//! layout and with the Arrow types LeRobot's own writer gives them (a vector as a fixed-size
//! list of `float32`, a window as a list of lists, as Hugging Face `datasets` stores its
//! `Array2D`), so `LeRobotDataset` reads them as if it had written them. Snappy, as LeRobot
//! writes.
//!
//! Why a sink: the frames come one at a time, and nothing of a session may be held whole.
//! [`DataSink`] keeps a batch of frames (about 1 MB of values), hands it to the Parquet
//! writer, which closes a row group when it holds 16 MB for it and at each episode's end (so a row group never
//! mixes episodes, and a reader that wants one skips the others' pages), and starts a new
//! data file, as LeRobot does, when the next episode would pass 100 MB of values. It keeps
//! the statistics running ([`super::stats`]) and writes each episode's row of the episodes
//! file when the episode ends.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow_array::{
    Array, ArrayRef, FixedSizeListArray, Float32Array, Int64Array, ListArray, RecordBatch,
    StringArray,
};
use arrow_buffer::OffsetBuffer;
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use serde_json::{json, Map, Value};

use super::column::{Column, Values};
use super::stats::FeatureStats;
use super::ExportError;

/// LeRobot's dataset format version this exporter writes.
pub(crate) const CODEBASE_VERSION: &str = "v3.0";
/// LeRobot's files per chunk folder.
const CHUNK_FILES: usize = 1000;

/// `(chunk, file)` of data file number `n`.
pub(crate) fn chunk_file(n: usize) -> (usize, usize) {
    (n / CHUNK_FILES, n % CHUNK_FILES)
}

/// Where data file number `n` goes (LeRobot's `data_path`).
fn data_file(n: usize) -> String {
    let (chunk, file) = chunk_file(n);
    format!("data/chunk-{chunk:03}/file-{file:03}.parquet")
}
/// Where the episodes' rows go.
pub(crate) const EPISODES_FILE: &str = "meta/episodes/chunk-000/file-000.parquet";

fn item(dt: DataType) -> Arc<Field> {
    Arc::new(Field::new("item", dt, true))
}

/// The Arrow array of one column over every frame, its values moved in (no copy).
fn array(col: Column) -> ArrayRef {
    let w = col.width();
    match (col.values, col.shape.as_slice()) {
        (Values::I64(d), _) => Arc::new(Int64Array::from(d)),
        (Values::F32(d), [1]) => Arc::new(Float32Array::from(d)),
        (Values::F32(d), [n]) => Arc::new(FixedSizeListArray::new(
            item(DataType::Float32),
            *n as i32,
            Arc::new(Float32Array::from(d)),
            None,
        )),
        (Values::F32(d), [rows, n]) => {
            let frames = d.len() / w.max(1);
            let inner = ListArray::new(
                item(DataType::Float32),
                OffsetBuffer::from_lengths(std::iter::repeat_n(*n, frames * rows)),
                Arc::new(Float32Array::from(d)),
                None,
            );
            Arc::new(ListArray::new(
                item(inner.data_type().clone()),
                OffsetBuffer::from_lengths(std::iter::repeat_n(*rows, frames)),
                Arc::new(inner),
                None,
            ))
        }
        (Values::F32(_), shape) => unreachable!("no feature has shape {shape:?}"),
    }
}

fn props(max_row_group_rows: Option<usize>) -> WriterProperties {
    let b = WriterProperties::builder().set_compression(Compression::SNAPPY);
    match max_row_group_rows {
        Some(n) => b.set_max_row_group_row_count(Some(n)),
        None => b,
    }
    .build()
}

fn parquet_error(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> ExportError + '_ {
    move |e| ExportError::Parquet {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

/// A Parquet file being written batch by batch.
struct ParquetFile {
    path: std::path::PathBuf,
    writer: ArrowWriter<File>,
}

impl std::fmt::Debug for ParquetFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParquetFile")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl ParquetFile {
    fn create(
        path: &Path,
        schema: Arc<Schema>,
        max_row_group_rows: Option<usize>,
    ) -> Result<ParquetFile, ExportError> {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| ExportError::io(dir, e))?;
        }
        let file = File::create(path).map_err(|e| ExportError::io(path, e))?;
        let writer = ArrowWriter::try_new(file, schema, Some(props(max_row_group_rows)))
            .map_err(parquet_error(path))?;
        Ok(ParquetFile {
            path: path.to_owned(),
            writer,
        })
    }

    fn write(&mut self, batch: &RecordBatch) -> Result<(), ExportError> {
        self.writer.write(batch).map_err(parquet_error(&self.path))
    }

    /// Ends the row group being written.
    fn flush(&mut self) -> Result<(), ExportError> {
        self.writer.flush().map_err(parquet_error(&self.path))
    }

    fn close(self) -> Result<(), ExportError> {
        self.writer.close().map_err(parquet_error(&self.path))?;
        Ok(())
    }
}

fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<(), ExportError> {
    let mut f = ParquetFile::create(path, batch.schema(), None)?;
    f.write(batch)?;
    f.close()
}

fn batch(fields: Vec<Field>, arrays: Vec<ArrayRef>, metadata: Option<String>) -> RecordBatch {
    let mut schema = Schema::new(fields);
    if let Some(m) = metadata {
        schema = schema.with_metadata(std::collections::HashMap::from([("pandas".to_owned(), m)]));
    }
    RecordBatch::try_new(Arc::new(schema), arrays).expect("columns of one length")
}

/// LeRobot's data file size, MB: a file takes episodes until the next would pass it.
pub(crate) const DATA_FILE_MB: usize = 100;
/// Values of the frames handed to the Parquet writer at a time, bytes.
const BATCH_BYTES: usize = 1 << 20;
/// A row group closes when the writer holds this much for it, bytes (and at every
/// episode's end): its encoders' buffers, about five times the encoded size, so some 2000
/// frames at 50 fps.
const ROW_GROUP_BYTES: usize = 16 << 20;
/// Rows of the episodes file per row group (each row holds the episode's statistics).
const EPISODE_ROWS_PER_GROUP: usize = 64;

/// Whether an episode of `episode_bytes` of values starts a new data file after
/// `file_bytes` (of values, before compression: Snappy only makes them smaller), as
/// LeRobot's writer does: whole episodes, a file past [`DATA_FILE_MB`] only for an episode
/// larger than a file.
pub(crate) fn starts_new_file(file_bytes: usize, episode_bytes: usize) -> bool {
    file_bytes > 0 && file_bytes + episode_bytes > DATA_FILE_MB * 1_000_000
}

/// An episode as written: where its frames are and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct EpisodeRow {
    /// Its index.
    pub index: usize,
    /// Its frames.
    pub length: usize,
    /// Global index of its first frame.
    pub from: usize,
    /// Its start on the master's clock, ns (frame `k`'s instant is this plus
    /// `((k + 1) · samples_per_frame − 1)` ms).
    pub start_ns: u64,
    /// The recordings it was read from.
    pub recordings: Vec<String>,
    /// The data file it is in (chunk `file / 1000`, file `file % 1000`).
    pub file: usize,
}

/// What a finished sink wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Written {
    pub episodes: usize,
    pub frames: usize,
}

/// The dataset's frames as they come, into the data files, the episodes file and the
/// statistics.
#[derive(Debug)]
pub(crate) struct DataSink {
    root: std::path::PathBuf,
    task: String,
    /// The features, their values those of the batch not yet written.
    columns: Vec<Column>,
    index: std::collections::HashMap<&'static str, usize>,
    stats: Vec<FeatureStats>,
    episode_stats: Vec<FeatureStats>,
    bins: usize,
    batch_frames: usize,
    batch_max: usize,
    frame_bytes: usize,
    data: Option<ParquetFile>,
    file: usize,
    file_bytes: usize,
    episodes_file: Option<ParquetFile>,
    episode: Option<EpisodeRow>,
    written: Written,
}

impl DataSink {
    /// A sink writing under `root` the frames of `columns` (empty), labelled `task`.
    pub(crate) fn new(root: &Path, columns: Vec<Column>, task: &str) -> DataSink {
        let elements: usize = columns.iter().map(Column::width).sum();
        let bins = super::stats::bins_for(elements);
        let frame_bytes: usize = columns
            .iter()
            .map(|c| {
                c.width()
                    * match c.values {
                        Values::F32(_) => 4,
                        Values::I64(_) => 8,
                    }
            })
            .sum();
        let stats: Vec<FeatureStats> = columns
            .iter()
            .map(|c| FeatureStats::new(&c.shape, bins))
            .collect();
        DataSink {
            root: root.to_owned(),
            task: task.to_owned(),
            index: columns
                .iter()
                .enumerate()
                .map(|(i, c)| (c.name, i))
                .collect(),
            episode_stats: stats.clone(),
            stats,
            bins,
            batch_frames: 0,
            batch_max: (BATCH_BYTES / frame_bytes.max(1)).max(1),
            frame_bytes,
            data: None,
            file: 0,
            file_bytes: 0,
            episodes_file: None,
            episode: None,
            written: Written {
                episodes: 0,
                frames: 0,
            },
            columns,
        }
    }

    /// The features, in the order written.
    pub(crate) fn columns(&self) -> &[Column] {
        &self.columns
    }

    /// Starts an episode planned to have `frames` frames; returns its index and the global
    /// index of its first frame.
    pub(crate) fn begin_episode(
        &mut self,
        start_ns: u64,
        frames: usize,
        recordings: Vec<String>,
    ) -> Result<(usize, usize), ExportError> {
        if starts_new_file(self.file_bytes, frames * self.frame_bytes) {
            if let Some(f) = self.data.take() {
                f.close()?;
            }
            self.file += 1;
            self.file_bytes = 0;
        }
        self.episode = Some(EpisodeRow {
            index: self.written.episodes,
            length: 0,
            from: self.written.frames,
            start_ns,
            recordings,
            file: self.file,
        });
        Ok((self.written.episodes, self.written.frames))
    }

    /// One value of the current frame.
    pub(crate) fn f32(&mut self, name: &str, v: &[f32]) {
        let i = self.index[name];
        self.columns[i].push_f32(v);
        let values = v.iter().map(|x| f64::from(*x));
        self.stats[i].add_frame(values.clone());
        self.episode_stats[i].add_frame(values);
    }

    /// One integer of the current frame.
    pub(crate) fn i64(&mut self, name: &str, v: i64) {
        let i = self.index[name];
        self.columns[i].push_i64(v);
        self.stats[i].add_frame([v as f64]);
        self.episode_stats[i].add_frame([v as f64]);
    }

    /// The current frame is complete.
    pub(crate) fn end_frame(&mut self) -> Result<(), ExportError> {
        self.batch_frames += 1;
        if let Some(e) = &mut self.episode {
            e.length += 1;
        }
        self.written.frames += 1;
        if self.batch_frames >= self.batch_max {
            self.write_batch(false)?;
        }
        Ok(())
    }

    /// Hands the batch to the data file; `end` closes the row group (an episode's end).
    fn write_batch(&mut self, end: bool) -> Result<(), ExportError> {
        if self.batch_frames > 0 {
            let fields: Vec<(&'static str, ArrayRef)> = self
                .columns
                .iter_mut()
                .map(|c| (c.name, array(c.take())))
                .collect();
            let b = batch(
                fields
                    .iter()
                    .map(|(name, a)| Field::new(*name, a.data_type().clone(), true))
                    .collect(),
                fields.into_iter().map(|(_, a)| a).collect(),
                None,
            );
            self.batch_frames = 0;
            let file = match &mut self.data {
                Some(f) => f,
                None => self.data.insert(ParquetFile::create(
                    &self.root.join(data_file(self.file)),
                    b.schema(),
                    None,
                )?),
            };
            file.write(&b)?;
            if end || file.writer.memory_size() >= ROW_GROUP_BYTES {
                file.flush()?;
            }
        } else if end {
            if let Some(f) = &mut self.data {
                f.flush()?;
            }
        }
        Ok(())
    }

    /// Ends the current episode: its last frames written, its row in the episodes file.
    pub(crate) fn end_episode(&mut self) -> Result<(), ExportError> {
        self.write_batch(true)?;
        let Some(e) = self.episode.take() else {
            return Ok(());
        };
        self.file_bytes += e.length * self.frame_bytes;
        let stats: Vec<Value> = self
            .episode_stats
            .iter()
            .map(FeatureStats::to_json)
            .collect();
        for (s, c) in self.episode_stats.iter_mut().zip(&self.columns) {
            *s = FeatureStats::new(&c.shape, self.bins);
        }
        let row = episode_row(&e, &self.task, &self.columns, &stats);
        let file = match &mut self.episodes_file {
            Some(f) => f,
            None => self.episodes_file.insert(ParquetFile::create(
                &self.root.join(EPISODES_FILE),
                row.schema(),
                Some(EPISODE_ROWS_PER_GROUP),
            )?),
        };
        file.write(&row)?;
        self.written.episodes += 1;
        Ok(())
    }

    /// Closes the files and writes `meta/info.json` and `meta/stats.json`.
    pub(crate) fn finish(mut self, extras: &InfoExtras) -> Result<Written, ExportError> {
        self.end_episode()?;
        if let Some(f) = self.data.take() {
            f.close()?;
        }
        if let Some(f) = self.episodes_file.take() {
            f.close()?;
        }
        write_meta(
            &self.root,
            &self.columns,
            &self.stats,
            &self.written,
            extras,
        )?;
        Ok(self.written)
    }
}

/// `meta/tasks.parquet`: the tasks indexed by their text, as pandas writes a frame whose
/// index is the task (LeRobot reads it with `pandas.read_parquet` and looks tasks up by
/// index).
pub(crate) fn write_tasks(root: &Path, tasks: &[String]) -> Result<(), ExportError> {
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "teleop-lab", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.0"
    });
    let arrays: Vec<ArrayRef> = vec![
        Arc::new(Int64Array::from_iter_values(0..tasks.len() as i64)),
        Arc::new(StringArray::from_iter_values(tasks)),
    ];
    let fields = vec![
        Field::new("task_index", DataType::Int64, true),
        Field::new("task", DataType::Utf8, true),
    ];
    write_parquet(
        &root.join("meta/tasks.parquet"),
        &batch(fields, arrays, Some(pandas.to_string())),
    )
}

/// An episode's row of `meta/episodes/chunk-000/file-000.parquet`: where its frames are
/// (LeRobot's columns), where it came from (ours: its start on the master's clock and its
/// recordings, so any frame can be found in the recording again), and its statistics as
/// LeRobot keeps them (`stats/<feature>/<statistic>`, `stats` one per column).
fn episode_row(e: &EpisodeRow, task: &str, columns: &[Column], stats: &[Value]) -> RecordBatch {
    let int = |v: i64| -> ArrayRef { Arc::new(Int64Array::from_iter_values([v])) };
    let strings = |list: &[String]| -> ArrayRef {
        Arc::new(ListArray::new(
            item(DataType::Utf8),
            OffsetBuffer::from_lengths([list.len()]),
            Arc::new(StringArray::from_iter_values(list)),
            None,
        ))
    };
    let (chunk, file) = chunk_file(e.file);
    let mut fields: Vec<(String, ArrayRef)> = vec![
        ("episode_index".into(), int(e.index as i64)),
        ("tasks".into(), strings(&[task.to_owned()])),
        ("length".into(), int(e.length as i64)),
        ("data/chunk_index".into(), int(chunk as i64)),
        ("data/file_index".into(), int(file as i64)),
        ("dataset_from_index".into(), int(e.from as i64)),
        ("dataset_to_index".into(), int((e.from + e.length) as i64)),
        ("meta/episodes/chunk_index".into(), int(0)),
        ("meta/episodes/file_index".into(), int(0)),
        (
            "teleop/master_clock_start_ns".into(),
            int(e.start_ns as i64),
        ),
        ("teleop/recordings".into(), strings(&e.recordings)),
    ];
    for (c, s) in columns.iter().zip(stats) {
        let Some(map) = s.as_object() else {
            continue;
        };
        for (key, value) in map {
            fields.push((
                format!("stats/{}/{key}", c.name),
                nested(&[value], key == "count"),
            ));
        }
    }
    batch(
        fields
            .iter()
            .map(|(name, a)| Field::new(name.as_str(), a.data_type().clone(), true))
            .collect(),
        fields.into_iter().map(|(_, a)| a).collect(),
        None,
    )
}

/// One row per value: nested JSON arrays of numbers (all of one shape) as nested lists of
/// `float64`, or of `int64` for counts, as pyarrow makes them of LeRobot's numpy statistics.
fn nested(rows: &[&Value], integers: bool) -> ArrayRef {
    let depth = {
        let mut d = 0;
        let mut v = rows.first().copied();
        while let Some(Value::Array(a)) = v {
            d += 1;
            v = a.first();
        }
        d
    };
    fn flatten<'a>(v: &'a Value, out: &mut Vec<&'a Value>) {
        match v {
            Value::Array(a) => a.iter().for_each(|x| flatten(x, out)),
            x => out.push(x),
        }
    }
    // Lengths per level, outermost first.
    let mut levels: Vec<Vec<usize>> = vec![Vec::new(); depth];
    fn lengths(v: &Value, level: usize, levels: &mut [Vec<usize>]) {
        if let (Value::Array(a), Some(l)) = (v, levels.get_mut(level)) {
            l.push(a.len());
            a.iter().for_each(|x| lengths(x, level + 1, levels));
        }
    }
    let mut leaves = Vec::new();
    for r in rows {
        lengths(r, 0, &mut levels);
        flatten(r, &mut leaves);
    }
    let mut array: ArrayRef = if integers {
        Arc::new(Int64Array::from_iter_values(
            leaves.iter().map(|v| v.as_i64().unwrap_or(0)),
        ))
    } else {
        Arc::new(arrow_array::Float64Array::from_iter_values(
            leaves.iter().map(|v| v.as_f64().unwrap_or(f64::NAN)),
        ))
    };
    for l in levels.into_iter().rev() {
        array = Arc::new(ListArray::new(
            item(array.data_type().clone()),
            OffsetBuffer::from_lengths(l),
            array,
            None,
        ));
    }
    array
}

/// What `meta/info.json` says besides LeRobot's own keys.
#[derive(Debug, Clone)]
pub(crate) struct InfoExtras {
    /// LeRobot's `robot_type`.
    pub robot_type: String,
    /// Frames per second.
    pub fps: u32,
    /// Samples of the 1 kHz channels per frame.
    pub samples_per_frame: usize,
    /// Slave clock minus master clock of each session, ns, and how it was estimated.
    pub clock: Vec<Value>,
}

/// `meta/info.json` and `meta/stats.json`.
fn write_meta(
    root: &Path,
    columns: &[Column],
    stats: &[FeatureStats],
    written: &Written,
    extras: &InfoExtras,
) -> Result<(), ExportError> {
    let mut features = Map::new();
    let mut stats_json = Map::new();
    for (c, s) in columns.iter().zip(stats) {
        features.insert(
            c.name.to_owned(),
            json!({"dtype": c.dtype(), "shape": c.shape, "names": c.names}),
        );
        stats_json.insert(c.name.to_owned(), s.to_json());
    }
    let info = json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": extras.robot_type,
        "total_episodes": written.episodes,
        "total_frames": written.frames,
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": DATA_FILE_MB,
        "video_files_size_in_mb": 200,
        "fps": extras.fps,
        "splits": {"train": format!("0:{}", written.episodes)},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": null,
        "features": features,
        "teleop": {
            "cameras": "none: the session was simulated and the exporter writes no video",
            "clock": "master (the operator's); the slave's through the estimated offset",
            "haptic_rate_hz": 1000,
            "samples_per_frame": extras.samples_per_frame,
            "frame_instant": "the last 1 kHz slot of the frame's window",
            "sessions": extras.clock,
        },
    });
    let write = |rel: &str, v: &Value| {
        let path = root.join(rel);
        let bytes = serde_json::to_vec_pretty(v).expect("JSON values serialise");
        std::fs::write(&path, bytes).map_err(|e| ExportError::io(&path, e))
    };
    std::fs::create_dir_all(root.join("meta")).map_err(|e| ExportError::io(root, e))?;
    write("meta/info.json", &info)?;
    write("meta/stats.json", &Value::Object(stats_json))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn data_files_take_whole_episodes_up_to_lerobots_size() {
        // 4 kB a frame: 25,000 frames fill a 100 MB file.
        let frame = 4000;
        let (mut file, mut bytes) = (0usize, 0usize);
        let mut files = Vec::new();
        for frames in [20_000, 5_000, 1, 30_000, 10] {
            if starts_new_file(bytes, frames * frame) {
                file += 1;
                bytes = 0;
            }
            files.push(file);
            bytes += frames * frame;
        }
        // An episode larger than a file has a file of its own.
        assert_eq!(files, vec![0, 0, 1, 2, 3]);
    }
}
