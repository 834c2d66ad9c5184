//! Demonstration sets, and the files they are written to: this project's safetensors replay
//! buffer (below), a diffusion_policy Zarr replay buffer ([`zarr`]) or a LeRobot dataset
//! ([`lerobot`]). The trainer (`python -m sfp_train.train --demos`) reads all three.
//!
//! The safetensors layout: tensors `obs` f32 `[N, O]`, `action` f32 `[N, D]` (the action executed at that step),
//! `episode_ends` i64 `[E]` (exclusive cumulative ends: episode `e` is rows
//! `episode_ends[e−1]..episode_ends[e]`, with `episode_ends[−1] = 0`), and for a task seen
//! through a camera `frames` u8 `[N, H, W, C]` (the frame seen with each `obs` row). Metadata:
//! `task`, `control_hz` (`"10"`), `obs_dim`, `action_dim`, `episodes`, `seed`.

pub mod lerobot;
pub mod zarr;

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use anyhow::{bail, Context, Result};
use safetensors::tensor::{Dtype, TensorView};

use crate::Episode;

/// The file formats a demonstration set is written in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// One safetensors file (`obs`, `action`, `episode_ends`).
    Safetensors,
    /// A LeRobot v2.1 dataset directory (Parquet per episode).
    Lerobot,
    /// A diffusion_policy Zarr replay-buffer directory.
    Zarr,
}

/// The frames of a demonstration set: `[N, H, W, C]` bytes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DemoFrames {
    /// `[H, W, C]` of one frame.
    pub shape: [usize; 3],
    /// `N · H · W · C` bytes, row `i` the frame seen with observation row `i`.
    pub pixels: Vec<u8>,
}

/// A loaded (or about to be written) demonstration set.
#[derive(Clone, Debug, PartialEq)]
pub struct Demos {
    /// Task name.
    pub task: String,
    /// Observation length `O`.
    pub obs_dim: usize,
    /// Action length `D`.
    pub action_dim: usize,
    /// Row-major `[N, O]`.
    pub obs: Vec<f32>,
    /// Row-major `[N, D]`.
    pub action: Vec<f32>,
    /// Exclusive cumulative episode ends.
    pub episode_ends: Vec<i64>,
    /// The camera's frames, one per step, for a task seen through one.
    pub frames: Option<DemoFrames>,
    /// Other metadata (beyond `task`, `control_hz`, `obs_dim`, `action_dim`).
    pub extra: HashMap<String, String>,
}

impl Demos {
    /// Concatenates episodes (with their frames when `camera` names the frame shape `[H, W, C]`).
    pub fn from_episodes(
        task: &str,
        obs_dim: usize,
        action_dim: usize,
        camera: Option<[usize; 3]>,
        episodes: &[Episode],
    ) -> Self {
        let mut demos = Demos {
            task: task.to_string(),
            obs_dim,
            action_dim,
            obs: Vec::new(),
            action: Vec::new(),
            episode_ends: Vec::new(),
            frames: camera.map(|shape| DemoFrames { shape, pixels: Vec::new() }),
            extra: HashMap::new(),
        };
        for ep in episodes {
            if let Some(frames) = &mut demos.frames {
                let size: usize = frames.shape.iter().product();
                assert_eq!(ep.frames.len(), ep.actions.len(), "episode {} has a frame per step", ep.seed);
                for f in &ep.frames {
                    assert_eq!(f.len(), size, "episode {} has frames of the wrong size", ep.seed);
                    frames.pixels.extend_from_slice(f);
                }
            }
            for (o, a) in ep.observations.iter().zip(&ep.actions) {
                assert_eq!((o.len(), a.len()), (obs_dim, action_dim), "episode {} has the wrong widths", ep.seed);
                demos.obs.extend_from_slice(o);
                demos.action.extend_from_slice(a);
            }
            demos.episode_ends.push((demos.obs.len() / obs_dim) as i64);
        }
        demos
    }

    /// Total steps `N`.
    pub fn len(&self) -> usize {
        self.obs.len() / self.obs_dim.max(1)
    }

    /// Whether there are no steps.
    pub fn is_empty(&self) -> bool {
        self.obs.is_empty()
    }

    /// Every metadata field: `task`, `control_hz`, `obs_dim`, `action_dim` and the extras.
    pub fn metadata(&self) -> BTreeMap<String, String> {
        let mut meta: BTreeMap<String, String> = self.extra.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        meta.insert("task".into(), self.task.clone());
        meta.insert("control_hz".into(), crate::CONTROL_HZ.to_string());
        meta.insert("obs_dim".into(), self.obs_dim.to_string());
        meta.insert("action_dim".into(), self.action_dim.to_string());
        meta
    }

    /// Writes the set at `path` in `format` (a file for safetensors, a directory otherwise).
    pub fn write(&self, format: Format, path: &Path) -> Result<()> {
        match format {
            Format::Safetensors => {
                std::fs::write(path, self.to_bytes()?).with_context(|| format!("writing {}", path.display()))
            }
            Format::Lerobot => lerobot::write(self, path),
            Format::Zarr => zarr::write(self, path),
        }
    }

    /// Serialises to safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let n = self.len();
        let obs = f32_bytes(&self.obs);
        let action = f32_bytes(&self.action);
        let ends: Vec<u8> = self.episode_ends.iter().flat_map(|e| e.to_le_bytes()).collect();
        let mut tensors = vec![
            ("obs", TensorView::new(Dtype::F32, vec![n, self.obs_dim], &obs)?),
            ("action", TensorView::new(Dtype::F32, vec![n, self.action_dim], &action)?),
            ("episode_ends", TensorView::new(Dtype::I64, vec![self.episode_ends.len()], &ends)?),
        ];
        if let Some(frames) = &self.frames {
            let [h, w, c] = frames.shape;
            tensors.push(("frames", TensorView::new(Dtype::U8, vec![n, h, w, c], &frames.pixels)?));
        }
        let meta: HashMap<String, String> = self.metadata().into_iter().collect();
        Ok(safetensors::serialize(tensors, Some(meta))?)
    }

    /// Parses safetensors bytes and checks shapes and `episode_ends` for consistency.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)?;
        let st = safetensors::SafeTensors::deserialize(bytes)?;
        let mut meta = header.metadata().clone().unwrap_or_default();
        let mut take = |k: &str| meta.remove(k).with_context(|| format!("metadata has no {k:?}"));
        let task = take("task")?;
        let obs_dim: usize = take("obs_dim")?.parse()?;
        let action_dim: usize = take("action_dim")?.parse()?;
        let hz = take("control_hz")?;
        if hz != crate::CONTROL_HZ.to_string() {
            bail!("control_hz {hz} is not {}", crate::CONTROL_HZ);
        }
        let obs_t = st.tensor("obs")?;
        let act_t = st.tensor("action")?;
        let ends_t = st.tensor("episode_ends")?;
        if obs_t.dtype() != Dtype::F32 || act_t.dtype() != Dtype::F32 || ends_t.dtype() != Dtype::I64 {
            bail!("dtypes must be obs f32, action f32, episode_ends i64");
        }
        let n = obs_t.shape().first().copied().unwrap_or(0);
        if obs_t.shape() != [n, obs_dim] || act_t.shape() != [n, action_dim] || ends_t.shape().len() != 1 {
            bail!("shapes {:?} {:?} {:?} disagree with the metadata", obs_t.shape(), act_t.shape(), ends_t.shape());
        }
        let episode_ends: Vec<i64> =
            ends_t.data().chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes"))).collect();
        let mut prev = 0;
        for &e in &episode_ends {
            if e <= prev {
                bail!("episode_ends must be strictly increasing from above 0: {episode_ends:?}");
            }
            prev = e;
        }
        if prev as usize != n {
            bail!("the last episode ends at {prev}, but there are {n} steps");
        }
        let frames = match st.tensor("frames") {
            Err(_) => None,
            Ok(t) => match (t.dtype(), t.shape()) {
                (Dtype::U8, &[rows, h, w, c]) if rows == n => {
                    Some(DemoFrames { shape: [h, w, c], pixels: t.data().to_vec() })
                }
                (dtype, shape) => bail!("frames must be u8 [{n}, H, W, C], got {dtype:?} {shape:?}"),
            },
        };
        Ok(Demos {
            task,
            obs_dim,
            action_dim,
            obs: f32_vec(obs_t.data()),
            action: f32_vec(act_t.data()),
            episode_ends,
            frames,
            extra: meta,
        })
    }
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn f32_vec(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect()
}
