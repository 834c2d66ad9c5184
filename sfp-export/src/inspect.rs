//! `sfp-export inspect`: what a blob holds and what it costs to run.

use std::fmt;

use sfp_core::blob::Blob;
use sfp_core::blob::DType;
use sfp_core::source::TensorSource;
use sfp_core::tensor::{Element, Param, ResPart, Shape, TensorPath};
use sfp_core::{Model, ModelConfig};

use crate::error::Result;

/// A blob's vital statistics.
#[derive(Clone, Debug)]
pub struct BlobSummary {
    /// Format version.
    pub version: u16,
    /// Normalised observations beyond ±this are refused (training data spans ±1).
    pub obs_limit: f32,
    /// Precision code (0 = f32).
    pub precision: u8,
    /// The policy's configuration.
    pub config: ModelConfig,
    /// The sampler.
    pub sampler: sfp_core::SamplerKind,
    /// Parameters (all tensors, normaliser included).
    pub parameters: usize,
    /// Multiply-accumulates of one network evaluation (= one steady-state step).
    pub macs_per_step: u64,
    /// Blob length in bytes.
    pub blob_bytes: usize,
    /// Working memory a policy needs, in bytes.
    pub arena_bytes: usize,
    /// Every tensor: name, shape, element type, bytes.
    pub tensors: Vec<(TensorPath, Shape, DType)>,
    /// Bytes of weights (the layers' `weight` tensors).
    pub weight_bytes: usize,
    /// Bytes of lookup tables (Mish, time conditioning).
    pub table_bytes: usize,
    /// Bytes of everything else: biases, GroupNorm affines, normaliser, scales, multipliers.
    pub constant_bytes: usize,
    /// Activation scales of each residual block `(name, [s_film, s_in, s_out])` (quantised only).
    pub block_scales: Vec<(TensorPath, [f32; 3])>,
    /// Input and final-block activation scales (quantised only).
    pub io_scales: Option<[f32; 2]>,
}

/// Delegates to a source and remembers what was taken (and the f32 scale tensors' values).
struct Recording<S> {
    inner: S,
    taken: Vec<(TensorPath, Shape, DType)>,
    scales: Vec<(TensorPath, Vec<f32>)>,
}

impl<'a, S: TensorSource<'a>> TensorSource<'a> for Recording<S> {
    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> std::result::Result<&'a [T], sfp_core::Error> {
        let t = self.inner.take::<T>(path, shape)?;
        self.taken.push((path, shape, T::DTYPE));
        if matches!(path, TensorPath::ResScales { .. } | TensorPath::QuantIo) {
            self.scales.push((path, bytemuck::cast_slice::<T, f32>(t).to_vec()));
        }
        Ok(t)
    }
}

impl BlobSummary {
    /// Checks the blob fully (as the device would) and summarises it.
    pub fn new(bytes: &[u8]) -> Result<Self> {
        let model = Model::from_blob(bytes)?;
        let blob = Blob::parse(bytes)?;
        let mut recording = Recording { inner: blob.tensors(), taken: Vec::new(), scales: Vec::new() };
        Model::check_tensors(blob.config(), model.precision(), model.sampler(), &mut recording)?;
        let bytes = |pred: &dyn Fn(&TensorPath) -> bool| -> usize {
            recording.taken.iter().filter(|(p, _, _)| pred(p)).map(|(_, s, d)| s.numel() * d.size()).sum()
        };
        let is_weight = |p: &TensorPath| {
            matches!(
                p,
                TensorPath::TimeEncoder(_, Param::Weight)
                    | TensorPath::Res {
                        param: Param::Weight,
                        part: ResPart::Conv(_) | ResPart::Film | ResPart::Residual,
                        ..
                    }
                    | TensorPath::Downsample(_, Param::Weight)
                    | TensorPath::Upsample(_, Param::Weight)
                    | TensorPath::FinalBlockConv(Param::Weight)
                    | TensorPath::FinalConv(Param::Weight)
                    | TensorPath::Op { param: Param::Weight, .. }
            )
        };
        let is_table = |p: &TensorPath| matches!(p, TensorPath::MishTable | TensorPath::TimeTable);
        let weight_bytes = bytes(&is_weight);
        let table_bytes = bytes(&is_table);
        let constant_bytes = bytes(&|p| !is_weight(p) && !is_table(p));
        let mut block_scales = Vec::new();
        let mut io_scales = None;
        for (path, v) in &recording.scales {
            match path {
                // Stored as reciprocals where the device multiplies by them.
                TensorPath::QuantIo => io_scales = Some([1.0 / v[0], 1.0 / v[1]]),
                _ => block_scales.push((*path, [1.0 / v[0], v[1], 1.0 / v[2]])),
            }
        }
        Ok(Self {
            version: blob.version(),
            obs_limit: blob.header().obs_limit,
            precision: blob.header().precision,
            config: *blob.config(),
            sampler: model.sampler(),
            parameters: recording
                .taken
                .iter()
                .filter(|(p, _, _)| !matches!(p, TensorPath::Normalizer(_)))
                .map(|(_, s, _)| s.numel())
                .sum(),
            macs_per_step: model.macs(),
            blob_bytes: blob.len(),
            arena_bytes: model.arena_len() * 4,
            tensors: recording.taken,
            weight_bytes,
            table_bytes,
            constant_bytes,
            block_scales,
            io_scales,
        })
    }
}

impl fmt::Display for BlobSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = &self.config;
        let precision = sfp_core::blob::Precision::from_code(self.precision).map_or("?", |p| p.name());
        writeln!(f, "format            v{}, precision {precision}", self.version)?;
        writeln!(f, "action_dim        {}", c.action_dim)?;
        writeln!(f, "obs_dim           {} x {} steps", c.obs_dim, c.n_obs_steps)?;
        writeln!(f, "obs_limit         ±{} normalised (training data spans ±1)", self.obs_limit)?;
        writeln!(f, "window            {}", c.window)?;
        match self.sampler {
            sfp_core::SamplerKind::Shifted => writeln!(
                f,
                "sampler           shifted (1 evaluation per action after a {}-evaluation warm-up)",
                c.window
            )?,
            sfp_core::SamplerKind::Chunked { execute, euler_steps } => writeln!(
                f,
                "sampler           chunked ({euler_steps} evaluations per chunk, {execute} actions executed per chunk)"
            )?,
            sfp_core::SamplerKind::Ddim { execute, steps } => writeln!(
                f,
                "sampler           ddim (Diffusion Policy: {steps} DDIM steps per chunk, {execute} actions executed per chunk)"
            )?,
            sfp_core::SamplerKind::Streaming { execute, chunks } => writeln!(
                f,
                "sampler           streaming (Streaming Diffusion Policy: {} evaluations per call over {chunks} chunks, {execute} actions executed per call)",
                sfp_core::DDPM_STEPS / chunks.max(1)
            )?,
        }
        writeln!(f, "down_dims         {:?}", c.down_dims())?;
        writeln!(f, "kernel_size       {}", c.kernel_size)?;
        writeln!(f, "n_groups          {}", c.n_groups)?;
        writeln!(f, "step embed dim    {} (time scale {})", c.diffusion_step_embed_dim, c.time_embed_scale)?;
        writeln!(f, "stored values     {} (all tensors but the normaliser)", self.parameters)?;
        writeln!(f, "MACs per step     {} (one network evaluation)", self.macs_per_step)?;
        writeln!(f, "MACs for warm-up  {} ({} evaluations)", self.macs_per_step * c.window as u64, c.window)?;
        writeln!(f, "blob bytes        {}", self.blob_bytes)?;
        writeln!(f, "  weights         {}", self.weight_bytes)?;
        writeln!(f, "  tables          {}", self.table_bytes)?;
        writeln!(f, "  constants       {}", self.constant_bytes)?;
        writeln!(
            f,
            "  header+padding  {}",
            self.blob_bytes - self.weight_bytes - self.table_bytes - self.constant_bytes
        )?;
        write!(f, "working memory    {} bytes", self.arena_bytes)?;
        if let Some([s_in, s_final]) = self.io_scales {
            write!(f, "\nactivation scales (real = q · scale)\n  input {s_in:.4e}, final block {s_final:.4e}")?;
            for (path, [film, input, out]) in &self.block_scales {
                write!(f, "\n  {path}: in {input:.4e}, film {film:.4e}, out {out:.4e}")?;
            }
        }
        Ok(())
    }
}
