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
    /// A camera policy's frames, `[T, H, W, C]` bytes (`roll.frames`; docs/encoder.md); empty
    /// for a state policy. `obs` then holds the states, `[T, state_dim]`.
    pub frames: Vec<u8>,
}

impl RollInputs {
    /// Step `k`'s frame (empty for a state policy).
    pub fn frame(&self, k: usize) -> &[u8] {
        let n = self.frames.len() / self.steps.max(1);
        self.frames.get(k * n..(k + 1) * n).unwrap_or(&[])
    }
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

    /// [`Reader::get`] for an input: every value must be finite (a NaN input would run and
    /// write NaN rows, or finite garbage through an int8 blob's quantiser).
    fn input(&self, name: &str, expected: &[Option<usize>]) -> Result<Vec<f32>> {
        let values = self.get(name, expected)?;
        match values.iter().position(|v| !v.is_finite()) {
            Some(index) => {
                Err(ExportError::IoFile(format!("{name} value {index} is {}; inputs must be finite", values[index])))
            }
            None => Ok(values),
        }
    }

    /// A u8 tensor of exactly `expected` shape (a camera policy's frames).
    fn bytes(&self, name: &str, expected: &[usize]) -> Result<Vec<u8>> {
        let view = self.st.tensor(name).map_err(|_| ExportError::IoFile(format!("{name} is missing")))?;
        if view.dtype() != safetensors::Dtype::U8 || view.shape() != expected {
            return Err(ExportError::IoShape {
                name: name.into(),
                expected: expected.to_vec(),
                found: view.shape().to_vec(),
            });
        }
        Ok(view.data().to_vec())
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
        let (w, d, o) = (config.window as usize, config.action_dim as usize, config.normalized_obs_dim() as usize);
        let hc = config.global_cond_dim() as usize;
        let mut file = GoldenFile::default();
        if r.has("net.sample") || r.has("net.timestep") || r.has("net.global_cond") {
            let b = r.leading("net.sample")?;
            let net = NetInputs {
                batch: b,
                sample: r.input("net.sample", &[Some(b), Some(w), Some(d)])?,
                timestep: r.input("net.timestep", &[Some(b), Some(w)])?,
                global_cond: r.input("net.global_cond", &[Some(b), Some(hc)])?,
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
            let frames = match &config.encoder {
                Some(e) => r.bytes("roll.frames", &[t, e.height as usize, e.width as usize, e.channels as usize])?,
                None => Vec::new(),
            };
            let roll = RollInputs {
                steps: t,
                obs: r.input("roll.obs", &[Some(t), Some(o)])?,
                noise: r.input("roll.noise", &[Some(noise_rows), Some(d)])?,
                frames,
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
    let (o, d) = (cfg.normalized_obs_dim() as usize, cfg.action_dim as usize);
    let mut arena = vec![0.0; model.arena_len()];
    let mut policy = Policy::new(model, &mut arena)?;
    let mut noise = StreamNoise::new(&roll.noise);
    let mut actions = vec![0.0; roll.steps * d];
    for (k, (obs, action)) in roll.obs.chunks_exact(o).zip(actions.chunks_exact_mut(d)).enumerate() {
        match cfg.encoder {
            Some(_) => policy.step_frame(roll.frame(k), obs, &mut noise, action)?,
            None => policy.step(obs, &mut noise, action)?,
        }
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

/// How far one output tensor is from its reference, absolute and as a fraction of the action
/// range (the raw width `2 / |scale|` that the normaliser maps onto `[-1, 1]`; in the network's
/// normalised space that width is 2).
#[derive(Clone, Debug, PartialEq)]
pub struct OutputError {
    /// `net.velocity` or `roll.action`.
    pub name: &'static str,
    /// Values compared.
    pub compared: usize,
    /// Values left out: the rows of net items a quantised blob cannot evaluate.
    pub skipped: usize,
    /// Largest absolute difference (infinite where an output is not finite).
    pub max_abs: f64,
    /// Root mean square of the differences.
    pub rmse: f64,
    /// Largest difference divided by its dimension's action range.
    pub max_rel: f64,
    /// Root mean square of the differences divided by their dimension's action range.
    pub rmse_rel: f64,
}

impl OutputError {
    /// Compares `ours` with `reference` (row-major, action dimension innermost); values whose
    /// index `skip` names are left out.
    pub fn measure(
        name: &'static str,
        ours: &[f32],
        reference: &[f32],
        range: impl Fn(usize) -> f32,
        skip: impl Fn(usize) -> bool,
    ) -> Self {
        let mut e = OutputError { name, compared: 0, skipped: 0, max_abs: 0.0, rmse: 0.0, max_rel: 0.0, rmse_rel: 0.0 };
        let (mut sq, mut sq_rel) = (0.0f64, 0.0f64);
        for (i, (&a, &r)) in ours.iter().zip(reference).enumerate() {
            if skip(i) {
                e.skipped += 1;
                continue;
            }
            e.compared += 1;
            let diff = (f64::from(a) - f64::from(r)).abs();
            let diff = if diff.is_finite() { diff } else { f64::INFINITY };
            let rel = diff / f64::from(range(i));
            e.max_abs = e.max_abs.max(diff);
            e.max_rel = e.max_rel.max(rel);
            sq += diff * diff;
            sq_rel += rel * rel;
        }
        if e.compared > 0 {
            e.rmse = (sq / e.compared as f64).sqrt();
            e.rmse_rel = (sq_rel / e.compared as f64).sqrt();
        }
        e
    }
}

impl std::fmt::Display for OutputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: max |error| {:.3e} ({:.3e} of the action range), RMSE {:.3e} ({:.3e} of the range), {} values",
            self.name, self.max_abs, self.max_rel, self.rmse, self.rmse_rel, self.compared
        )?;
        if self.skipped > 0 {
            write!(f, " ({} off-schedule values skipped)", self.skipped)?;
        }
        Ok(())
    }
}

/// The error of every output that has a reference: `net.velocity` against `net_reference`
/// (the items in `skip_items` left out) and `roll.action` against `roll_reference`. Ranges come
/// from `model`'s normaliser.
pub fn output_errors(
    model: &Model<'_>,
    outputs: &GoldenOutputs,
    net_reference: Option<&[f32]>,
    roll_reference: Option<&[f32]>,
    skip_items: &[usize],
) -> Vec<OutputError> {
    let cfg = model.config();
    let (d, wd) = (cfg.action_dim as usize, cfg.window_len());
    let mut errors = Vec::new();
    if let (Some((_, ours)), Some(reference)) = (&outputs.net_velocity, net_reference) {
        // Normalised space: an action dimension's range [-1, 1] is 2 wide.
        let skip = |i: usize| skip_items.contains(&(i / wd.max(1)));
        errors.push(OutputError::measure("net.velocity", ours, reference, |_| 2.0, skip));
    }
    if let (Some((_, ours)), Some(reference)) = (&outputs.roll_action, roll_reference) {
        let range = |i: usize| model.normalizer().action_range(i % d.max(1));
        errors.push(OutputError::measure("roll.action", ours, reference, range, |_| false));
    }
    errors
}

/// The default tolerance of `sfp-export eval` and `compare` for output `name` (`net.velocity`
/// or `roll.action`) of a blob of `precision` against a float32 reference, as a fraction of
/// the action range. f32 agrees with PyTorch to float rounding (measured below 1e-5; the
/// fixture tests hold rollouts to 1e-3). The int8 defaults hold about twice the worst error
/// measured on the bundled policies' goldens (`python -m sfp_train.golden --bundle`, seed 0):
/// int8x16 at most 0.041 (velocity) and 0.0053 (actions), int8x8 0.243 and 0.018. A single
/// network evaluation errs more than the actions, which move by `velocity / W` per step.
pub fn default_tolerance(precision: sfp_core::blob::Precision, name: &str) -> f64 {
    use sfp_core::blob::Precision;
    let velocity = name == "net.velocity";
    match precision {
        Precision::F32 => 1e-3,
        Precision::Int8x16 if velocity => 0.1,
        Precision::Int8x16 => 0.02,
        Precision::Int8x8 if velocity => 0.5,
        Precision::Int8x8 => 0.05,
    }
}
