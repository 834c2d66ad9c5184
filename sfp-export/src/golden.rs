//! The golden I/O file of docs/spec.md §6 and its evaluation on the runtime.

use sfp_core::{Model, ModelConfig, Policy, SamplerKind, StreamNoise};

use crate::error::{ExportError, Result};
use crate::tensors::{f32_values, parse_safetensors, serialize_f32};

/// Network-level inputs (normalised space), `B` items.
#[derive(Clone, Debug, PartialEq)]
pub struct NetInputs {
    /// Batch size.
    pub batch: usize,
    /// `[B, W, D]`.
    pub sample: Vec<f32>,
    /// `[B, W]`.
    pub timestep: Vec<f32>,
    /// `[B, H·O]`.
    pub global_cond: Vec<f32>,
}

/// Sampler-level inputs (raw space), `T` control steps.
#[derive(Clone, Debug, PartialEq)]
pub struct RollInputs {
    /// Number of control steps.
    pub steps: usize,
    /// `[T, O]`.
    pub obs: Vec<f32>,
    /// `[W+T-1, D]`.
    pub noise: Vec<f32>,
}

/// The inputs (and, when present, reference outputs) of a golden file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GoldenFile {
    /// `net.*` inputs, if the group is present.
    pub net: Option<NetInputs>,
    /// `net.velocity` reference, if present.
    pub net_velocity: Option<Vec<f32>>,
    /// `roll.*` inputs, if the group is present.
    pub roll: Option<RollInputs>,
    /// `roll.action` reference, if present.
    pub roll_action: Option<Vec<f32>>,
}

/// Outputs of evaluating a golden file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GoldenOutputs {
    /// `net.velocity [B, W, D]`.
    pub net_velocity: Option<(usize, Vec<f32>)>,
    /// `roll.action [T, D]`.
    pub roll_action: Option<(usize, Vec<f32>)>,
}

struct Reader<'a> {
    st: safetensors::SafeTensors<'a>,
}

impl Reader<'_> {
    fn has(&self, name: &str) -> bool {
        self.st.names().contains(&name)
    }

    /// Reads `name`, checking its shape; `None` in `expected` accepts any size there.
    fn get(&self, name: &str, expected: &[Option<usize>]) -> Result<Vec<f32>> {
        let view = self.st.tensor(name).map_err(|_| ExportError::IoFile(format!("{name} is missing")))?;
        let found = view.shape().to_vec();
        let fits = found.len() == expected.len() && found.iter().zip(expected).all(|(f, e)| e.is_none_or(|e| e == *f));
        if !fits {
            let expected =
                expected.iter().zip(found.iter().chain(std::iter::repeat(&0))).map(|(e, f)| e.unwrap_or(*f)).collect();
            return Err(ExportError::IoShape { name: name.into(), expected, found });
        }
        f32_values(name, &view)
    }

    fn leading(&self, name: &str) -> Result<usize> {
        let view = self.st.tensor(name).map_err(|_| ExportError::IoFile(format!("{name} is missing")))?;
        view.shape().first().copied().ok_or_else(|| ExportError::IoFile(format!("{name} has rank 0")))
    }
}

impl GoldenFile {
    /// Parses a golden file of the shifted sampler and checks every present tensor's shape
    /// against `config`.
    pub fn parse(bytes: &[u8], config: &ModelConfig) -> Result<Self> {
        Self::parse_for(bytes, config, SamplerKind::Shifted)
    }

    /// [`GoldenFile::parse`] for a policy driven by `sampler`: the chunked sampler's
    /// `roll.noise` has one `[W, D]` block per replan (`ceil(T / execute) · W` rows).
    pub fn parse_for(bytes: &[u8], config: &ModelConfig, sampler: SamplerKind) -> Result<Self> {
        let r = Reader { st: parse_safetensors("io file", bytes)? };
        let (w, d, o) = (config.window as usize, config.action_dim as usize, config.obs_dim as usize);
        let hc = config.global_cond_dim() as usize;
        let mut file = GoldenFile::default();
        if r.has("net.sample") || r.has("net.timestep") || r.has("net.global_cond") {
            let b = r.leading("net.sample")?;
            let net = NetInputs {
                batch: b,
                sample: r.get("net.sample", &[Some(b), Some(w), Some(d)])?,
                timestep: r.get("net.timestep", &[Some(b), Some(w)])?,
                global_cond: r.get("net.global_cond", &[Some(b), Some(hc)])?,
            };
            if r.has("net.velocity") {
                file.net_velocity = Some(r.get("net.velocity", &[Some(b), Some(w), Some(d)])?);
            }
            file.net = Some(net);
        }
        if r.has("roll.obs") || r.has("roll.noise") {
            let t = r.leading("roll.obs")?;
            if t == 0 {
                return Err(ExportError::IoFile("roll.obs has no steps".into()));
            }
            let values: usize = (0..t as u32).map(|k| sampler.noise_values(w as u32, d as u32, k)).sum();
            let noise_rows = values / d.max(1);
            let roll = RollInputs {
                steps: t,
                obs: r.get("roll.obs", &[Some(t), Some(o)])?,
                noise: r.get("roll.noise", &[Some(noise_rows), Some(d)])?,
            };
            if r.has("roll.action") {
                file.roll_action = Some(r.get("roll.action", &[Some(t), Some(d)])?);
            }
            file.roll = Some(roll);
        }
        if file.net.is_none() && file.roll.is_none() {
            return Err(ExportError::IoFile("neither net.* nor roll.* inputs are present".into()));
        }
        Ok(file)
    }
}

/// Runs the network on every batch item; returns `[B, W, D]`. For a quantised blob, items
/// whose time vector is not one of the schedule vectors `τ^0 … τ^{W-1}` come out as NaN rows
/// (see [`unscheduled_items`]).
pub fn eval_network(model: &Model<'_>, net: &NetInputs) -> Result<Vec<f32>> {
    let cfg = model.config();
    let (wd, w, hc) = (cfg.window_len(), cfg.window as usize, cfg.global_cond_dim() as usize);
    let mut scratch = vec![0.0; model.scratch_len()];
    let mut out = vec![0.0; net.batch * wd];
    for i in 0..net.batch {
        let sample = sfp_core::window::RingView::contiguous(&net.sample[i * wd..(i + 1) * wd], cfg.action_dim as usize);
        let velocity = &mut out[i * wd..(i + 1) * wd];
        let (t, gc) = (&net.timestep[i * w..(i + 1) * w], &net.global_cond[i * hc..(i + 1) * hc]);
        match model.evaluate(sample, t, None, gc, &mut scratch, velocity) {
            // Quantised blobs tabulate time conditioning for the schedule vectors only.
            Err(sfp_core::Error::UnscheduledTime) => velocity.fill(f32::NAN),
            other => other?,
        }
    }
    Ok(out)
}

/// Indices of the items a quantised blob cannot evaluate (time vector off the schedule).
pub fn unscheduled_items(model: &Model<'_>, net: &NetInputs) -> Vec<usize> {
    if model.precision() == sfp_core::blob::Precision::F32 {
        return Vec::new();
    }
    let w = model.config().window as usize;
    (0..net.batch).filter(|&i| model.schedule_index(&net.timestep[i * w..(i + 1) * w]).is_err()).collect()
}

/// Runs the sampler over the observation sequence with the injected noise; returns `[T, D]`.
pub fn eval_rollout(model: &Model<'_>, roll: &RollInputs) -> Result<Vec<f32>> {
    let cfg = model.config();
    let (o, d) = (cfg.obs_dim as usize, cfg.action_dim as usize);
    let mut arena = vec![0.0; model.arena_len()];
    let mut policy = Policy::new(model, &mut arena)?;
    let mut noise = StreamNoise::new(&roll.noise);
    let mut actions = vec![0.0; roll.steps * d];
    for (obs, action) in roll.obs.chunks_exact(o).zip(actions.chunks_exact_mut(d)) {
        policy.step(obs, &mut noise, action)?;
    }
    Ok(actions)
}

/// Evaluates whatever inputs the file has.
pub fn eval_golden(model: &Model<'_>, file: &GoldenFile) -> Result<GoldenOutputs> {
    Ok(GoldenOutputs {
        net_velocity: file.net.as_ref().map(|n| eval_network(model, n).map(|v| (n.batch, v))).transpose()?,
        roll_action: file.roll.as_ref().map(|r| eval_rollout(model, r).map(|a| (r.steps, a))).transpose()?,
    })
}

impl GoldenOutputs {
    /// Serialises the outputs as a docs/spec.md §6 file (`net.velocity` and/or `roll.action`).
    pub fn to_safetensors(&self, config: &ModelConfig) -> Result<Vec<u8>> {
        let (w, d) = (config.window as usize, config.action_dim as usize);
        let mut tensors = Vec::new();
        if let Some((b, v)) = &self.net_velocity {
            tensors.push(("net.velocity", vec![*b, w, d], v.as_slice()));
        }
        if let Some((t, a)) = &self.roll_action {
            tensors.push(("roll.action", vec![*t, d], a.as_slice()));
        }
        serialize_f32(&tensors)
    }
}
