//! Demonstrations as a LeRobot dataset (format v2.1: one Parquet file per episode), the layout
//! `lerobot.datasets.LeRobotDataset` loads from a local directory.
//!
//! ```text
//! meta/info.json            fps, features (dtype and shape of every column), path template
//! meta/tasks.jsonl          {"task_index": 0, "task": "<task name>"}
//! meta/episodes.jsonl       {"episode_index": e, "tasks": [...], "length": T}
//! meta/episodes_stats.jsonl per-episode min / max / mean / std / count of every column
//! data/chunk-000/episode_000000.parquet ...
//! ```
//!
//! Columns: `observation.state` and `action` (lists of f32), `timestamp` (f32, `frame_index /
//! fps`), `frame_index`, `episode_index`, `index` (the row across the dataset) and `task_index`
//! (i64); a camera task adds `observation.image` (`dtype: image`: LeRobot's struct of PNG
//! `bytes` and a null `path`, one frame per row). The Parquet files are uncompressed. The demos' own metadata (seeds, dropped seeds)
//! travels in `info.json` under `sfp_metadata`, which LeRobot ignores.

use std::fs::{self, File};
use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result};
use parquet::data_type::{ByteArray, ByteArrayType, FloatType, Int64Type};
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::parser::parse_message_type;
use serde_json::{json, Value};

use super::Demos;

/// The LeRobot format version written.
pub const CODEBASE_VERSION: &str = "v2.1";
/// Episodes per `data/chunk-NNN` directory (LeRobot's default).
const CHUNKS_SIZE: usize = 1000;
/// The observation column (LeRobot's name for a robot's low-dimensional state).
pub const OBS_KEY: &str = "observation.state";
/// The camera column of a task seen through one (LeRobot's name for a single camera).
pub const IMAGE_KEY: &str = "observation.image";

/// The Parquet columns of an episode file: two list columns, then the scalar ones, as
/// `LeRobotDataset` writes them.
const COLUMNS: &str = "
    REQUIRED group observation.state (LIST) { REPEATED group list { REQUIRED FLOAT element; } }
    REQUIRED group action (LIST) { REPEATED group list { REQUIRED FLOAT element; } }
    REQUIRED FLOAT timestamp;
    REQUIRED INT64 frame_index;
    REQUIRED INT64 episode_index;
    REQUIRED INT64 index;
    REQUIRED INT64 task_index;";

/// The camera column after them (LeRobot's `Image` feature: PNG bytes and a path, here null).
const IMAGE_COLUMN: &str = "
    REQUIRED group observation.image { OPTIONAL BYTE_ARRAY bytes; OPTIONAL BYTE_ARRAY path (UTF8); }";

/// The episode files' Parquet schema, with the camera column for a task seen through one.
fn schema(camera: bool) -> String {
    format!("message lerobot_episode {{{COLUMNS}{}\n}}", if camera { IMAGE_COLUMN } else { "" })
}

/// One episode's rows, column by column.
struct EpisodeColumns<'a> {
    obs: &'a [f32],
    action: &'a [f32],
    timestamp: Vec<f32>,
    frame_index: Vec<i64>,
    episode_index: Vec<i64>,
    index: Vec<i64>,
    /// The frames' bytes `[T, H, W, C]` and `[H, W, C]` (camera tasks).
    frames: Option<(&'a [u8], [usize; 3])>,
}

/// Writes `demos` as a LeRobot v2.1 dataset at `dir` (created).
pub fn write(demos: &Demos, dir: &Path) -> Result<()> {
    let fps = crate::CONTROL_HZ;
    let (o, d) = (demos.obs_dim, demos.action_dim);
    let schema = Arc::new(parse_message_type(&schema(demos.frames.is_some())).context("the episode schema")?);
    let props = Arc::new(WriterProperties::builder().build());
    let mut episodes = Vec::new();
    let mut stats = Vec::new();
    let mut start = 0usize;
    for (e, &end) in demos.episode_ends.iter().enumerate() {
        let end = end as usize;
        let t = end - start;
        let cols = EpisodeColumns {
            obs: &demos.obs[start * o..end * o],
            action: &demos.action[start * d..end * d],
            timestamp: (0..t).map(|i| i as f32 / fps as f32).collect(),
            frame_index: (0..t as i64).collect(),
            episode_index: vec![e as i64; t],
            index: (start as i64..end as i64).collect(),
            frames: demos.frames.as_ref().map(|f| {
                let size: usize = f.shape.iter().product();
                (&f.pixels[start * size..end * size], f.shape)
            }),
        };
        let path = dir.join(format!("data/chunk-{:03}/episode_{e:06}.parquet", e / CHUNKS_SIZE));
        fs::create_dir_all(path.parent().expect("a data file has a parent"))?;
        write_episode(&path, &cols, o, d, schema.clone(), props.clone())
            .with_context(|| format!("writing {}", path.display()))?;
        episodes.push(json!({ "episode_index": e, "tasks": [demos.task], "length": t }));
        stats.push(json!({ "episode_index": e, "stats": episode_stats(&cols, o, d) }));
        start = end;
    }
    let n_episodes = demos.episode_ends.len();
    let feature = |dtype: &str, shape: usize| json!({ "dtype": dtype, "shape": [shape], "names": null });
    let mut features = json!({
        OBS_KEY: feature("float32", o),
        "action": feature("float32", d),
        "timestamp": feature("float32", 1),
        "frame_index": feature("int64", 1),
        "episode_index": feature("int64", 1),
        "index": feature("int64", 1),
        "task_index": feature("int64", 1),
    });
    if let Some(frames) = &demos.frames {
        let [h, w, c] = frames.shape;
        features[IMAGE_KEY] = json!({ "dtype": "image", "shape": [h, w, c], "names": ["height", "width", "channel"] });
    }
    let info = json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": demos.task,
        "total_episodes": n_episodes,
        "total_frames": demos.len(),
        "total_tasks": 1,
        "total_videos": 0,
        "total_chunks": n_episodes.div_ceil(CHUNKS_SIZE),
        "chunks_size": CHUNKS_SIZE,
        "fps": fps,
        "splits": { "train": format!("0:{n_episodes}") },
        "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
        "video_path": null,
        "features": features,
        "sfp_metadata": demos.metadata(),
    });
    let meta = dir.join("meta");
    fs::create_dir_all(&meta)?;
    fs::write(meta.join("info.json"), serde_json::to_string_pretty(&info)? + "\n")?;
    write_jsonl(&meta.join("tasks.jsonl"), &[json!({ "task_index": 0, "task": demos.task })])?;
    write_jsonl(&meta.join("episodes.jsonl"), &episodes)?;
    write_jsonl(&meta.join("episodes_stats.jsonl"), &stats)?;
    Ok(())
}

fn write_episode(
    path: &Path,
    cols: &EpisodeColumns,
    o: usize,
    d: usize,
    schema: Arc<parquet::schema::types::Type>,
    props: Arc<WriterProperties>,
) -> Result<()> {
    let mut writer = SerializedFileWriter::new(File::create(path)?, schema, props)?;
    let mut group = writer.next_row_group()?;
    let mut leaf = 0;
    while let Some(mut column) = group.next_column()? {
        match leaf {
            0 | 1 => {
                let (values, width) = if leaf == 0 { (cols.obs, o) } else { (cols.action, d) };
                // One list per row: the first element of a row starts it (repetition 0), the
                // rest continue it (1); every element is present (definition 1).
                let rep: Vec<i16> = (0..values.len()).map(|i| i16::from(i % width != 0)).collect();
                let def = vec![1i16; values.len()];
                column.typed::<FloatType>().write_batch(values, Some(&def), Some(&rep))?;
            }
            2 => {
                column.typed::<FloatType>().write_batch(&cols.timestamp, None, None)?;
            }
            3..=6 => {
                let values = match leaf {
                    3 => &cols.frame_index,
                    4 => &cols.episode_index,
                    5 => &cols.index,
                    _ => &vec![0i64; cols.frame_index.len()],
                };
                column.typed::<Int64Type>().write_batch(values, None, None)?;
            }
            7 => {
                // Each frame as a PNG file, present in every row (definition level 1).
                let (pixels, shape) = cols.frames.context("a camera column without frames")?;
                let values: Vec<ByteArray> = pixels
                    .chunks_exact(shape.iter().product())
                    .map(|frame| png(frame, shape).map(ByteArray::from))
                    .collect::<Result<_>>()?;
                column.typed::<ByteArrayType>().write_batch(&values, Some(&vec![1i16; values.len()]), None)?;
            }
            _ => {
                // The path, null in every row (definition level 0, no values).
                let rows = cols.frame_index.len();
                column.typed::<ByteArrayType>().write_batch(&[], Some(&vec![0i16; rows]), None)?;
            }
        }
        column.close()?;
        leaf += 1;
    }
    group.close()?;
    writer.close()?;
    Ok(())
}

/// A frame (`[H, W, C]` bytes, 1 or 3 channels) as a PNG file.
fn png(pixels: &[u8], [h, w, c]: [usize; 3]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    let mut encoder = ::png::Encoder::new(&mut out, w as u32, h as u32);
    encoder.set_color(if c == 1 { ::png::ColorType::Grayscale } else { ::png::ColorType::Rgb });
    encoder.set_depth(::png::BitDepth::Eight);
    encoder.write_header()?.write_image_data(pixels)?;
    Ok(out)
}

/// LeRobot's per-episode statistics of every column (`min`, `max`, `mean`, `std` per element,
/// `count` of rows).
fn episode_stats(cols: &EpisodeColumns, o: usize, d: usize) -> Value {
    let t = cols.frame_index.len();
    let as_f64 = |v: &[i64]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    let mut out = serde_json::Map::new();
    out.insert(OBS_KEY.into(), column_stats(&cols.obs.iter().map(|&x| f64::from(x)).collect::<Vec<_>>(), o));
    out.insert("action".into(), column_stats(&cols.action.iter().map(|&x| f64::from(x)).collect::<Vec<_>>(), d));
    out.insert("timestamp".into(), column_stats(&cols.timestamp.iter().map(|&x| f64::from(x)).collect::<Vec<_>>(), 1));
    out.insert("frame_index".into(), column_stats(&as_f64(&cols.frame_index), 1));
    out.insert("episode_index".into(), column_stats(&as_f64(&cols.episode_index), 1));
    out.insert("index".into(), column_stats(&as_f64(&cols.index), 1));
    out.insert("task_index".into(), column_stats(&vec![0.0; t], 1));
    if let Some((pixels, [_, _, channels])) = cols.frames {
        // LeRobot's image statistics: per channel, of values in [0, 1], shaped [C, 1, 1].
        let values: Vec<f64> = pixels.iter().map(|&p| f64::from(p) / 255.0).collect();
        let mut stats = column_stats(&values, channels);
        for key in ["min", "max", "mean", "std"] {
            stats[key] = Value::Array(
                stats[key].as_array().cloned().unwrap_or_default().into_iter().map(|v| json!([[v]])).collect(),
            );
        }
        stats["count"] = json!([t]);
        out.insert(IMAGE_KEY.into(), stats);
    }
    Value::Object(out)
}

/// Statistics of a row-major `[T, width]` column, per element.
fn column_stats(values: &[f64], width: usize) -> Value {
    let rows = values.len() / width.max(1);
    let per = |f: &dyn Fn(&mut dyn Iterator<Item = f64>) -> f64| -> Vec<f64> {
        (0..width).map(|j| f(&mut values.iter().skip(j).step_by(width).copied())).collect()
    };
    let mean = per(&|it| it.sum::<f64>() / rows as f64);
    let std: Vec<f64> = (0..width)
        .map(|j| {
            let m = mean[j];
            (values.iter().skip(j).step_by(width).map(|x| (x - m) * (x - m)).sum::<f64>() / rows as f64).sqrt()
        })
        .collect();
    json!({
        "min": per(&|it| it.fold(f64::INFINITY, f64::min)),
        "max": per(&|it| it.fold(f64::NEG_INFINITY, f64::max)),
        "mean": mean,
        "std": std,
        "count": [rows],
    })
}

fn write_jsonl(path: &Path, rows: &[Value]) -> Result<()> {
    let mut text = String::new();
    for row in rows {
        text += &serde_json::to_string(row)?;
        text.push('\n');
    }
    fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}
