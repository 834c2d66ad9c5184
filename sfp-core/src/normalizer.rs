//! diffusion_policy's `LinearNormalizer`: `x_norm = x ⊙ scale + offset`.

use crate::source::TensorSource;
use crate::tensor::{NormParam, Shape, TensorPath};
use crate::{Error, ModelConfig};

/// Largest magnitude a normalised observation value may have (defined beside the error that
/// reports it, `error.rs`, so that the error imports nothing above it).
pub use crate::error::OBSERVATION_LIMIT;

/// Per-dimension affine maps for observations and actions.
#[derive(Clone, Copy, Debug)]
pub struct Normalizer<'a> {
    obs_scale: &'a [f32],
    obs_offset: &'a [f32],
    action_scale: &'a [f32],
    action_offset: &'a [f32],
}

impl<'a> Normalizer<'a> {
    /// Takes the four normaliser vectors from `source`.
    pub fn build(config: &ModelConfig, source: &mut impl TensorSource<'a>) -> Result<Self, Error> {
        let obs = Shape::d1(config.obs_dim);
        let action = Shape::d1(config.action_dim);
        let normalizer = Self {
            obs_scale: source.take::<f32>(TensorPath::Normalizer(NormParam::ObsScale), obs)?,
            obs_offset: source.take::<f32>(TensorPath::Normalizer(NormParam::ObsOffset), obs)?,
            action_scale: source.take::<f32>(TensorPath::Normalizer(NormParam::ActionScale), action)?,
            action_offset: source.take::<f32>(TensorPath::Normalizer(NormParam::ActionOffset), action)?,
        };
        // Unnormalising divides by the action scale.
        if let Some(index) = normalizer.action_scale.iter().position(|&s| s == 0.0) {
            let path = TensorPath::Normalizer(NormParam::ActionScale);
            return Err(Error::DegenerateTensor { path, index: index as u32 });
        }
        Ok(normalizer)
    }

    /// Checks that `raw` normalises to finite values within [`OBSERVATION_LIMIT`], without
    /// writing anything (so a refused observation leaves every buffer as it was).
    pub fn check_obs(&self, raw: &[f32]) -> Result<(), Error> {
        let mut values = raw.iter().zip(self.obs_scale).zip(self.obs_offset).map(|((&x, &s), &b)| x * s + b);
        match values.position(|v: f32| v.is_nan() || v.abs() > OBSERVATION_LIMIT) {
            Some(index) => Err(Error::ObservationOutOfRange { index: index as u32 }),
            None => Ok(()),
        }
    }

    /// Raw observation → network space.
    pub fn normalize_obs(&self, raw: &[f32], out: &mut [f32]) {
        for (((o, &x), &s), &b) in out.iter_mut().zip(raw).zip(self.obs_scale).zip(self.obs_offset) {
            *o = x * s + b;
        }
    }

    /// Network-space observation → raw observation (the inverse of [`Normalizer::normalize_obs`]).
    pub fn unnormalize_obs(&self, normalized: &[f32], out: &mut [f32]) {
        for (((o, &x), &s), &b) in out.iter_mut().zip(normalized).zip(self.obs_scale).zip(self.obs_offset) {
            *o = (x - b) / s;
        }
    }

    /// Network-space action → raw action.
    pub fn unnormalize_action(&self, normalized: &[f32], out: &mut [f32]) {
        for (((o, &a), &s), &b) in out.iter_mut().zip(normalized).zip(self.action_scale).zip(self.action_offset) {
            *o = (a - b) / s;
        }
    }

    /// Raw action width that maps onto the normalised range `[-1, 1]` in dimension `d`
    /// (`2 / |scale|`): the unit of action tolerances.
    pub fn action_range(&self, d: usize) -> f32 {
        2.0 / self.action_scale[d].abs()
    }
}
