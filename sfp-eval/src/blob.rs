//! Blobs for evaluation: reading one from disk, and random-initialised ones shaped for a task
//! (for tests and the CI smoke run, where no trained checkpoint is needed).

use std::path::Path;

use anyhow::{bail, Context, Result};
use sfp_core::{Model, ModelConfig, SamplerKind};
use sfp_export::synthetic::random_bundle;
use sfp_export::{convert_f32, AlignedBytes};
use sfp_tasks::TaskKind;

/// Reads a blob into aligned storage and checks that it loads.
pub fn read_blob(path: &Path) -> Result<AlignedBytes> {
    // The error names the file already.
    let bytes = AlignedBytes::read(path)?;
    Model::from_blob(bytes.as_bytes()).with_context(|| format!("{} is not a loadable blob", path.display()))?;
    Ok(bytes)
}

/// Checks that `model` takes `kind`'s observations (a camera policy: the task's state vector
/// and frames of the task's camera shape) and emits its actions.
pub fn check_shapes(model: &Model<'_>, kind: TaskKind) -> Result<()> {
    let task = kind.make();
    let cfg = model.config();
    let state = cfg.normalized_obs_dim() as usize;
    if state != task.obs_dim() || cfg.action_dim as usize != task.action_dim() {
        bail!(
            "the policy takes {} observation values and emits {} action values; task {} has {} and {}",
            state,
            cfg.action_dim,
            task.name(),
            task.obs_dim(),
            task.action_dim()
        );
    }
    let frame = cfg.encoder.map(|e| [e.height as usize, e.width as usize, e.channels as usize]);
    if frame != task.camera() {
        let show = |f: Option<[usize; 3]>| f.map_or("no frames".to_string(), |[h, w, c]| format!("{h}x{w}x{c} frames"));
        bail!("the policy takes {}; task {} has {}", show(frame), task.name(), show(task.camera()));
    }
    Ok(())
}

/// The small architecture of random-initialised test blobs: `n_obs_steps` 2, `down_dims`
/// [16, 32], kernel 5, 4 groups, a 16-wide time embedding.
pub fn small_config(kind: TaskKind, window: u32) -> Result<ModelConfig> {
    let task = kind.make();
    Ok(ModelConfig::new(task.action_dim() as u32, task.obs_dim() as u32, 2, window, &[16, 32], 5, 4, 16, 100.0)?)
}

/// The tiny architecture of the tests (fast even unoptimised): `n_obs_steps` 2, `down_dims`
/// [8, 16], kernel 3, 2 groups, an 8-wide time embedding.
pub fn tiny_config(kind: TaskKind, window: u32) -> Result<ModelConfig> {
    let task = kind.make();
    Ok(ModelConfig::new(task.action_dim() as u32, task.obs_dim() as u32, 2, window, &[8, 16], 3, 2, 8, 100.0)?)
}

/// A random-initialised f32 blob for `kind` of architecture `config` (whose observation and
/// action sizes must be the task's), driven by `sampler`, weights from
/// `sfp_export::synthetic::random_bundle(seed)`, and a normaliser that maps the task's action
/// bounds (and the same box for every observation coordinate: all the tasks observe positions
/// in their workspace) onto `[-1, 1]`, so that its actions spread over the workspace instead of
/// piling up at a bound.
pub fn random_task_blob(kind: TaskKind, config: &ModelConfig, sampler: SamplerKind, seed: u64) -> Result<Vec<u8>> {
    let config = *config;
    let task = kind.make();
    if config.obs_dim as usize != task.obs_dim() || config.action_dim as usize != task.action_dim() {
        bail!("{} takes {} observation and {} action values", task.name(), task.obs_dim(), task.action_dim());
    }
    sampler.validate(config.window)?;
    let mut bundle = random_bundle(&config, seed);
    bundle.sampler = sampler;
    let (lo, hi) = kind.make().action_bounds();
    let (wlo, whi) =
        (lo.iter().copied().fold(f32::INFINITY, f32::min), hi.iter().copied().fold(f32::NEG_INFINITY, f32::max));
    let affine = |l: f32, h: f32| {
        let scale = 2.0 / (h - l);
        (scale, -1.0 - l * scale)
    };
    let action: Vec<(f32, f32)> = lo.iter().zip(&hi).map(|(&l, &h)| affine(l, h)).collect();
    let obs = affine(wlo, whi);
    let set = |bundle: &mut sfp_export::Bundle, name: &str, values: Vec<f32>| -> Result<()> {
        let tensor = bundle.tensors.get_mut(name).with_context(|| format!("random bundle has no {name}"))?;
        if tensor.values.len() != values.len() {
            bail!("{name} has {} values, expected {}", tensor.values.len(), values.len());
        }
        tensor.values = values;
        Ok(())
    };
    let o = config.obs_dim as usize;
    set(&mut bundle, "normalizer.params_dict.action.scale", action.iter().map(|a| a.0).collect())?;
    set(&mut bundle, "normalizer.params_dict.action.offset", action.iter().map(|a| a.1).collect())?;
    set(&mut bundle, "normalizer.params_dict.obs.scale", vec![obs.0; o])?;
    set(&mut bundle, "normalizer.params_dict.obs.offset", vec![obs.1; o])?;
    Ok(convert_f32(&bundle)?)
}
