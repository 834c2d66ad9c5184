//! `sfp-export inspect`: what a blob holds and what it costs to run.

use std::fmt;

use sfp_core::blob::Blob;
use sfp_core::tensor::{Element, Shape, TensorPath, TensorSource};
use sfp_core::{Model, ModelConfig};

use crate::error::Result;

/// A blob's vital statistics.
#[derive(Clone, Debug)]
pub struct BlobSummary {
    /// Format version.
    pub version: u16,
    /// Precision code (0 = f32).
    pub precision: u8,
    /// The policy's configuration.
    pub config: ModelConfig,
    /// Parameters (all tensors, normaliser included).
    pub parameters: usize,
    /// Multiply-accumulates of one network evaluation (= one steady-state step).
    pub macs_per_step: u64,
    /// Blob length in bytes.
    pub blob_bytes: usize,
    /// Working memory a policy needs, in bytes.
    pub arena_bytes: usize,
    /// Every tensor: name, shape.
    pub tensors: Vec<(TensorPath, Shape)>,
}

/// Delegates to a source and remembers what was taken.
struct Recording<S> {
    inner: S,
    taken: Vec<(TensorPath, Shape)>,
}

impl<'a, S: TensorSource<'a>> TensorSource<'a> for Recording<S> {
    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> std::result::Result<&'a [T], sfp_core::Error> {
        let t = self.inner.take::<T>(path, shape)?;
        self.taken.push((path, shape));
        Ok(t)
    }
}

impl BlobSummary {
    /// Checks the blob fully (as the device would) and summarises it.
    pub fn new(bytes: &[u8]) -> Result<Self> {
        let model = Model::from_blob(bytes)?;
        let blob = Blob::parse(bytes)?;
        let mut recording = Recording { inner: blob.tensors(), taken: Vec::new() };
        Model::build(blob.config(), &mut recording)?;
        Ok(Self {
            version: sfp_core::blob::FORMAT_VERSION,
            precision: blob.header().precision,
            config: *blob.config(),
            parameters: recording.taken.iter().map(|(_, s)| s.numel()).sum(),
            macs_per_step: model.network().macs(),
            blob_bytes: blob.len(),
            arena_bytes: model.arena_len() * 4,
            tensors: recording.taken,
        })
    }
}

impl fmt::Display for BlobSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let c = &self.config;
        writeln!(
            f,
            "format            v{}, precision {}",
            self.version,
            if self.precision == 0 { "f32" } else { "?" }
        )?;
        writeln!(f, "action_dim        {}", c.action_dim)?;
        writeln!(f, "obs_dim           {} x {} steps", c.obs_dim, c.n_obs_steps)?;
        writeln!(f, "window            {}", c.window)?;
        writeln!(f, "down_dims         {:?}", c.down_dims())?;
        writeln!(f, "kernel_size       {}", c.kernel_size)?;
        writeln!(f, "n_groups          {}", c.n_groups)?;
        writeln!(f, "step embed dim    {} (time scale {})", c.diffusion_step_embed_dim, c.time_embed_scale)?;
        writeln!(f, "parameters        {}", self.parameters)?;
        writeln!(f, "MACs per step     {} (one network evaluation)", self.macs_per_step)?;
        writeln!(f, "MACs for warm-up  {} ({} evaluations)", self.macs_per_step * c.window as u64, c.window)?;
        writeln!(f, "blob bytes        {}", self.blob_bytes)?;
        write!(f, "working memory    {} bytes", self.arena_bytes)
    }
}
