//! diffusion_policy's `LinearNormalizer`: `x_norm = x ⊙ scale + offset`.

use crate::source::TensorSource;
use crate::tensor::{NormParam, Shape, TensorPath};
use crate::{Error, ModelConfig};

/// The largest observation limit a blob may state, and the one version-1 blobs run with
/// (defined beside the error that reports it, `error.rs`, so that the error imports nothing
/// above it).
pub use crate::error::OBSERVATION_LIMIT;

/// The observation limit `sfp-export` writes when the bundle states none: training data
/// normalises to `[-1, 1]`, so ±4 admits values up to one and a half training ranges beyond
/// either edge (closed-loop observations a little outside the demonstrations are normal) and
/// refuses a sensor in the wrong unit (metres for millimetres is a factor of 1000). Values
/// within the limit pass unchanged, not clamped: a clamped observation would be one the
/// sensor never reported.
pub const DEFAULT_OBS_LIMIT: f32 = 4.0;

/// A blob's stated observation limit is usable: finite, at least 1 (the training range
/// itself) and at most [`OBSERVATION_LIMIT`].
pub fn check_obs_limit(limit: f32) -> Result<(), Error> {
    if (1.0..=OBSERVATION_LIMIT).contains(&limit) {
        Ok(())
    } else {
        Err(Error::ObservationLimit { found: limit })
    }
}

/// Per-dimension affine maps for observations and actions.
#[derive(Clone, Copy, Debug)]
pub struct Normalizer<'a> {
    obs_scale: &'a [f32],
    obs_offset: &'a [f32],
    action_scale: &'a [f32],
    action_offset: &'a [f32],
    obs_limit: f32,
}

impl<'a> Normalizer<'a> {
    /// Takes the four normaliser vectors from `source`; observations must normalise to within
    /// ±`obs_limit` ([`check_obs_limit`]).
    pub fn build(config: &ModelConfig, source: &mut impl TensorSource<'a>, obs_limit: f32) -> Result<Self, Error> {
        check_obs_limit(obs_limit)?;
        // A camera policy's normaliser maps its state vector; the image features are the
        // encoder's own (docs/encoder.md).
        let obs = Shape::d1(config.normalized_obs_dim());
        let action = Shape::d1(config.action_dim);
        let normalizer = Self {
            obs_scale: source.take::<f32>(TensorPath::Normalizer(NormParam::ObsScale), obs)?,
            obs_offset: source.take::<f32>(TensorPath::Normalizer(NormParam::ObsOffset), obs)?,
            action_scale: source.take::<f32>(TensorPath::Normalizer(NormParam::ActionScale), action)?,
            action_offset: source.take::<f32>(TensorPath::Normalizer(NormParam::ActionOffset), action)?,
            obs_limit,
        };
        // Unnormalising divides by the action scale.
        if let Some(index) = normalizer.action_scale.iter().position(|&s| s == 0.0) {
            let path = TensorPath::Normalizer(NormParam::ActionScale);
            return Err(Error::DegenerateTensor { path, index: index as u32 });
        }
        Ok(normalizer)
    }

    /// Checks that `raw` normalises to finite values within the blob's observation limit,
    /// without writing anything (so a refused observation leaves every buffer as it was).
    pub fn check_obs(&self, raw: &[f32]) -> Result<(), Error> {
        let limit = self.obs_limit;
        let values = raw.iter().zip(self.obs_scale).zip(self.obs_offset).map(|((&x, &s), &b)| x * s + b);
        match values.enumerate().find(|&(_, v)| v.is_nan() || v.abs() > limit) {
            Some((index, value)) => Err(Error::ObservationOutOfRange { index: index as u32, value, limit }),
            None => Ok(()),
        }
    }

    /// The largest magnitude a normalised observation value may have.
    pub fn obs_limit(&self) -> f32 {
        self.obs_limit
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
