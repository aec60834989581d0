//! The dataset's files: the frames' Parquet file, `meta/info.json`, `meta/stats.json`,
//! `meta/tasks.parquet` and `meta/episodes/chunk-000/file-000.parquet`, in LeRobot v3.0's
//! layout and with the Arrow types LeRobot's own writer gives them (a vector as a fixed-size
//! list of `float32`, a window as a list of lists, as Hugging Face `datasets` stores its
//! `Array2D`), so `LeRobotDataset` reads them as if it had written them. Snappy, as LeRobot
//! writes.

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

use super::build::{Column, EpisodeRow, Frames, Values};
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

fn write_parquet(path: &Path, batches: &[RecordBatch]) -> Result<(), ExportError> {
    let schema = batches
        .first()
        .map(|b| b.schema())
        .expect("at least one batch");
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| ExportError::io(dir, e))?;
    }
    let file = File::create(path).map_err(|e| ExportError::io(path, e))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .build();
    let parquet = |e: parquet::errors::ParquetError| ExportError::Parquet {
        path: path.to_owned(),
        message: e.to_string(),
    };
    let mut writer = ArrowWriter::try_new(file, schema, Some(props)).map_err(parquet)?;
    // A row group per batch (an episode, in a data file), so a reader that wants some
    // episodes skips the others' pages.
    for b in batches {
        writer.write(b).map_err(parquet)?;
        writer.flush().map_err(parquet)?;
    }
    writer.close().map_err(parquet)?;
    Ok(())
}

fn batch(fields: Vec<Field>, arrays: Vec<ArrayRef>, metadata: Option<String>) -> RecordBatch {
    let mut schema = Schema::new(fields);
    if let Some(m) = metadata {
        schema = schema.with_metadata(std::collections::HashMap::from([("pandas".to_owned(), m)]));
    }
    RecordBatch::try_new(Arc::new(schema), arrays).expect("columns of one length")
}

/// The frames, one row group per episode (a zero-copy slice of the whole), in the data
/// files [`EpisodeRow::file`] says.
pub(crate) fn write_data(root: &Path, frames: Frames) -> Result<(), ExportError> {
    let Frames {
        columns, episodes, ..
    } = frames;
    let fields: Vec<(&'static str, ArrayRef)> =
        columns.into_iter().map(|c| (c.name, array(c))).collect();
    let whole = batch(
        fields
            .iter()
            .map(|(name, a)| Field::new(*name, a.data_type().clone(), true))
            .collect(),
        fields.into_iter().map(|(_, a)| a).collect(),
        None,
    );
    let files = episodes.iter().map(|e| e.file).max().unwrap_or(0) + 1;
    for n in 0..files {
        let batches: Vec<RecordBatch> = episodes
            .iter()
            .filter(|e| e.file == n && e.length > 0)
            .map(|e| whole.slice(e.from, e.length))
            .collect();
        if !batches.is_empty() {
            write_parquet(&root.join(data_file(n)), &batches)?;
        }
    }
    Ok(())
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
        &[batch(fields, arrays, Some(pandas.to_string()))],
    )
}

/// `meta/episodes/chunk-000/file-000.parquet`: one row per episode, where its frames are
/// (LeRobot's columns), and where it came from (ours: its start on the master's clock and
/// its recordings, so any frame can be found in the recording again).
pub(crate) fn write_episodes(root: &Path, frames: &Frames, task: &str) -> Result<(), ExportError> {
    let episodes = &frames.episodes;
    let n = episodes.len();
    let ints = |f: &dyn Fn(&EpisodeRow) -> i64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(episodes.iter().map(f)))
    };
    let strings = |lists: Vec<Vec<String>>| -> ArrayRef {
        let lengths: Vec<usize> = lists.iter().map(Vec::len).collect();
        let values = StringArray::from_iter_values(lists.into_iter().flatten());
        Arc::new(ListArray::new(
            item(DataType::Utf8),
            OffsetBuffer::from_lengths(lengths),
            Arc::new(values),
            None,
        ))
    };
    let columns: Vec<(&str, ArrayRef)> = vec![
        ("episode_index", ints(&|e| e.index as i64)),
        ("tasks", strings(vec![vec![task.to_owned()]; n])),
        ("length", ints(&|e| e.length as i64)),
        ("data/chunk_index", ints(&|e| chunk_file(e.file).0 as i64)),
        ("data/file_index", ints(&|e| chunk_file(e.file).1 as i64)),
        ("dataset_from_index", ints(&|e| e.from as i64)),
        ("dataset_to_index", ints(&|e| e.to as i64)),
        ("meta/episodes/chunk_index", ints(&|_| 0)),
        ("meta/episodes/file_index", ints(&|_| 0)),
        ("teleop/master_clock_start_ns", ints(&|e| e.start_ns as i64)),
        (
            "teleop/recordings",
            strings(episodes.iter().map(|e| e.recordings.clone()).collect()),
        ),
    ];
    // Each episode's statistics, as LeRobot keeps them: `stats/<feature>/<statistic>`.
    let mut stats_columns: Vec<(String, ArrayRef)> = Vec::new();
    let per_episode: Vec<Vec<Value>> = frames
        .columns
        .iter()
        .map(|c| {
            episodes
                .iter()
                .map(|e| super::stats::column_stats(c, e.from..e.to))
                .collect()
        })
        .collect();
    for (c, stats) in frames.columns.iter().zip(&per_episode) {
        let Some(first) = stats.first().and_then(Value::as_object) else {
            continue;
        };
        for key in first.keys() {
            let values: Vec<&Value> = stats.iter().map(|s| &s[key.as_str()]).collect();
            stats_columns.push((
                format!("stats/{}/{key}", c.name),
                nested(&values, key == "count"),
            ));
        }
    }
    let mut fields: Vec<Field> = columns
        .iter()
        .map(|(name, a)| Field::new(*name, a.data_type().clone(), true))
        .collect();
    let mut arrays: Vec<ArrayRef> = columns.into_iter().map(|(_, a)| a).collect();
    for (name, a) in stats_columns {
        fields.push(Field::new(name, a.data_type().clone(), true));
        arrays.push(a);
    }
    write_parquet(&root.join(EPISODES_FILE), &[batch(fields, arrays, None)])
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
pub(crate) fn write_meta(
    root: &Path,
    frames: &Frames,
    extras: &InfoExtras,
) -> Result<(), ExportError> {
    let total_frames: usize = frames.episodes.iter().map(|e| e.length).sum();
    let mut features = Map::new();
    let mut stats = Map::new();
    for c in &frames.columns {
        features.insert(
            c.name.to_owned(),
            json!({"dtype": c.dtype(), "shape": c.shape, "names": c.names}),
        );
        stats.insert(
            c.name.to_owned(),
            super::stats::column_stats(c, 0..total_frames),
        );
    }
    let info = json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": extras.robot_type,
        "total_episodes": frames.episodes.len(),
        "total_frames": total_frames,
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": super::build::DATA_FILE_MB,
        "video_files_size_in_mb": 200,
        "fps": extras.fps,
        "splits": {"train": format!("0:{}", frames.episodes.len())},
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
    write("meta/stats.json", &Value::Object(stats))
}
