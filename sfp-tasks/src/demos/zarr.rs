//! Demonstrations as a diffusion_policy replay buffer: a Zarr (format 2) directory store,
//! the layout `diffusion_policy.common.replay_buffer.ReplayBuffer` reads and writes.
//!
//! ```text
//! .zgroup  .zattrs            root group; .zattrs holds the demos' metadata (task, control_hz, ...)
//! data/.zgroup
//! data/obs/.zarray   data/obs/0.0         f32 [N, O], one uncompressed chunk
//! data/action/.zarray  data/action/0.0    f32 [N, D]
//! data/img/.zarray  data/img/0.0.0.0     u8 [N, H, W, C], camera tasks only (diffusion_policy's image key)
//! meta/.zgroup
//! meta/episode_ends/.zarray  meta/episode_ends/0   i64 [E]
//! ```
//!
//! One chunk per array and no compressor: every Zarr reader (zarr-python 2 and 3, zarrs,
//! TensorStore) reads it without a codec, and demonstration sets are a few MiB.

use std::fs;
use std::path::Path;

use anyhow::{Context, Result};
use serde_json::{json, Value};

use super::Demos;

/// The observation array's name under `data/` (diffusion_policy's low-dim datasets name theirs
/// `state`, `keypoint`, ...; the trainer's `--obs-key` picks any of them).
pub const OBS_KEY: &str = "obs";
/// The camera frames' array under `data/` (diffusion_policy's image replay buffers' name;
/// `--image-key img` for the trainer).
pub const IMAGE_KEY: &str = "img";

/// Writes `demos` as a Zarr replay buffer at `dir` (created; must not exist as a file).
pub fn write(demos: &Demos, dir: &Path) -> Result<()> {
    let n = demos.len();
    let group = json!({ "zarr_format": 2 });
    write_json(&dir.join(".zgroup"), &group)?;
    write_json(
        &dir.join(".zattrs"),
        &Value::Object(demos.metadata().into_iter().map(|(k, v)| (k, v.into())).collect()),
    )?;
    for sub in ["data", "meta"] {
        write_json(&dir.join(sub).join(".zgroup"), &group)?;
    }
    let f32_le = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    write_array(&dir.join("data").join(OBS_KEY), &[n, demos.obs_dim], "<f4", &f32_le(&demos.obs))?;
    write_array(&dir.join("data/action"), &[n, demos.action_dim], "<f4", &f32_le(&demos.action))?;
    if let Some(frames) = &demos.frames {
        let [h, w, c] = frames.shape;
        write_array(&dir.join("data").join(IMAGE_KEY), &[n, h, w, c], "|u1", &frames.pixels)?;
    }
    let ends: Vec<u8> = demos.episode_ends.iter().flat_map(|e| e.to_le_bytes()).collect();
    write_array(&dir.join("meta/episode_ends"), &[demos.episode_ends.len()], "<i8", &ends)?;
    Ok(())
}

/// One array of `shape` in a single chunk (chunk key `0.0…`, one `0` per dimension).
fn write_array(dir: &Path, shape: &[usize], dtype: &str, data: &[u8]) -> Result<()> {
    let zarray = json!({
        "zarr_format": 2,
        "shape": shape,
        // Zarr refuses zero-length chunks; an empty array still gets a chunk shape of 1.
        "chunks": shape.iter().map(|&s| s.max(1)).collect::<Vec<_>>(),
        "dtype": dtype,
        "compressor": null,
        "fill_value": 0,
        "filters": null,
        "order": "C",
        "dimension_separator": ".",
    });
    write_json(&dir.join(".zarray"), &zarray)?;
    let key = vec!["0"; shape.len()].join(".");
    let path = dir.join(key);
    fs::write(&path, data).with_context(|| format!("writing {}", path.display()))
}

fn write_json(path: &Path, value: &Value) -> Result<()> {
    if let Some(parent) = path.parent() {
        fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    }
    let text = serde_json::to_string_pretty(value)?;
    fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}
