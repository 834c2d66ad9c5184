//! The policy's hyper-parameters (docs/spec.md §5 `config.json`) and the shapes they imply.
//!
//! Shapes are runtime values, not const generics: one firmware image must run whatever
//! model is flashed into its model partition, and the blob already says the shapes. The
//! fixed maxima below bound every array the runtime keeps, so nothing is ever allocated.

use serde::{Deserialize, Serialize};

use crate::error::{ConfigError, Error};

/// Most UNet levels (`down_dims` entries) a blob may have. diffusion_policy uses 3.
pub const MAX_LEVELS: usize = 6;
/// Largest window, action, observation, channel or embedding size a blob may declare.
pub const MAX_DIM: u32 = 4096;
/// Largest observation history (`n_obs_steps`).
pub const MAX_OBS_STEPS: u32 = 64;
/// GroupNorm groups of the final `Conv1dBlock`, whatever `n_groups` says (docs/spec.md §4).
pub const FINAL_GROUPS: u32 = 8;

/// Hyper-parameters of one policy, exactly the fields of docs/spec.md §5 `config.json`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// `D`: action dimension.
    pub action_dim: u32,
    /// `O`: observation dimension (one step).
    pub obs_dim: u32,
    /// `H`: observation history length.
    pub n_obs_steps: u32,
    /// `W`: window size.
    pub window: u32,
    /// Number of valid entries in `down_dims`.
    pub levels: u32,
    /// UNet channel widths per level; entries past `levels` are zero.
    pub down_dims: [u32; MAX_LEVELS],
    /// Convolution kernel size (odd).
    pub kernel_size: u32,
    /// GroupNorm groups of every `Conv1dBlock` except the final one.
    pub n_groups: u32,
    /// `dsed`: sinusoidal time-embedding size per window position.
    pub diffusion_step_embed_dim: u32,
    /// Factor applied to flow times before the sinusoidal embedding.
    pub time_embed_scale: f32,
}

impl ModelConfig {
    /// Builds a config from `down_dims` as a slice; call [`ModelConfig::validate`] next.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        action_dim: u32,
        obs_dim: u32,
        n_obs_steps: u32,
        window: u32,
        down_dims: &[u32],
        kernel_size: u32,
        n_groups: u32,
        diffusion_step_embed_dim: u32,
        time_embed_scale: f32,
    ) -> Result<Self, Error> {
        if down_dims.is_empty() || down_dims.len() > MAX_LEVELS {
            return Err(ConfigError::Levels { found: down_dims.len() as u32, max: MAX_LEVELS as u32 }.into());
        }
        let mut dims = [0; MAX_LEVELS];
        dims[..down_dims.len()].copy_from_slice(down_dims);
        let config = Self {
            action_dim,
            obs_dim,
            n_obs_steps,
            window,
            levels: down_dims.len() as u32,
            down_dims: dims,
            kernel_size,
            n_groups,
            diffusion_step_embed_dim,
            time_embed_scale,
        };
        config.validate()?;
        Ok(config)
    }

    /// Checks every rule of docs/spec.md §4 "Valid shapes" plus this runtime's maxima.
    pub fn validate(&self) -> Result<(), Error> {
        let levels = self.levels as usize;
        if levels == 0 || levels > MAX_LEVELS {
            return Err(ConfigError::Levels { found: self.levels, max: MAX_LEVELS as u32 }.into());
        }
        let sizes = [
            ("action_dim", self.action_dim),
            ("obs_dim", self.obs_dim),
            ("window", self.window),
            ("kernel_size", self.kernel_size),
            ("n_groups", self.n_groups),
            ("diffusion_step_embed_dim", self.diffusion_step_embed_dim),
        ];
        for (field, value) in sizes {
            if value == 0 || value > MAX_DIM {
                return Err(ConfigError::OutOfRange { field, value, max: MAX_DIM }.into());
            }
        }
        if self.n_obs_steps == 0 || self.n_obs_steps > MAX_OBS_STEPS {
            let (field, value, max) = ("n_obs_steps", self.n_obs_steps, MAX_OBS_STEPS);
            return Err(ConfigError::OutOfRange { field, value, max }.into());
        }
        for (level, &dim) in self.down_dims().iter().enumerate() {
            if dim == 0 || dim > MAX_DIM {
                return Err(ConfigError::Channels { level: level as u32, channels: dim, max: MAX_DIM }.into());
            }
            if dim % self.n_groups != 0 {
                let (groups, channels) = (self.n_groups, dim);
                return Err(ConfigError::GroupsDivide { groups, channels }.into());
            }
        }
        if self.down_dims.iter().skip(levels).any(|&d| d != 0) {
            return Err(ConfigError::Levels { found: self.levels, max: MAX_LEVELS as u32 }.into());
        }
        if self.down_dims[0] % FINAL_GROUPS != 0 {
            let channels = self.down_dims[0];
            return Err(ConfigError::GroupsDivide { groups: FINAL_GROUPS, channels }.into());
        }
        if self.window % (1 << (levels - 1)) != 0 {
            return Err(ConfigError::WindowNotDivisible { window: self.window, levels: self.levels }.into());
        }
        if self.kernel_size % 2 == 0 {
            return Err(ConfigError::EvenKernel { kernel_size: self.kernel_size }.into());
        }
        let dsed = self.diffusion_step_embed_dim;
        if dsed % 2 != 0 || dsed < 4 {
            return Err(ConfigError::EmbedDim { dim: dsed }.into());
        }
        if !self.time_embed_scale.is_finite() {
            return Err(ConfigError::TimeScale.into());
        }
        Ok(())
    }

    /// The valid part of `down_dims`.
    pub fn down_dims(&self) -> &[u32] {
        &self.down_dims[..self.levels as usize]
    }

    /// `dims = [D, d_0 … d_{n-1}]` of docs/spec.md §4, element `i`.
    pub fn dim(&self, i: usize) -> u32 {
        if i == 0 {
            self.action_dim
        } else {
            self.down_dims[i - 1]
        }
    }

    /// `H·O`: length of the flattened observation history.
    pub fn global_cond_dim(&self) -> u32 {
        self.n_obs_steps * self.obs_dim
    }

    /// `dsed + H·O`: length of the FiLM conditioning vector.
    pub fn cond_dim(&self) -> u32 {
        self.diffusion_step_embed_dim + self.global_cond_dim()
    }

    /// Sequence length at UNet level `l` (`W / 2^l`).
    pub fn length_at(&self, level: usize) -> u32 {
        self.window >> level
    }

    /// Number of values in one window (`W·D`).
    pub fn window_len(&self) -> usize {
        (self.window * self.action_dim) as usize
    }
}
