//! diffusion_policy's `LinearNormalizer`: `x_norm = x ⊙ scale + offset`.

use crate::tensor::{NormParam, Shape, TensorPath, TensorSource};
use crate::{Error, ModelConfig};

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
        Ok(Self {
            obs_scale: source.take::<f32>(TensorPath::Normalizer(NormParam::ObsScale), obs)?,
            obs_offset: source.take::<f32>(TensorPath::Normalizer(NormParam::ObsOffset), obs)?,
            action_scale: source.take::<f32>(TensorPath::Normalizer(NormParam::ActionScale), action)?,
            action_offset: source.take::<f32>(TensorPath::Normalizer(NormParam::ActionOffset), action)?,
        })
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
