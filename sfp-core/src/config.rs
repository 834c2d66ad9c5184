//! The policy's hyper-parameters (docs/spec.md §5 `config.json`) and the shapes they imply.
//!
//! Shapes are runtime values, not const generics: one firmware image must run whatever
//! model is flashed into its model partition, and the blob already says the shapes. The
//! fixed maxima below bound every array the runtime keeps, so nothing is ever allocated.

use serde::{Deserialize, Serialize};

use crate::error::{ConfigError, EncoderRule, Error};

/// Most UNet levels (`down_dims` entries) a blob may have. diffusion_policy uses 3.
pub const MAX_LEVELS: usize = 6;
/// Largest window, action, observation, channel or embedding size a blob may declare.
pub const MAX_DIM: u32 = 4096;
/// Largest observation history (`n_obs_steps`).
pub const MAX_OBS_STEPS: u32 = 64;
/// GroupNorm groups of the final `Conv1dBlock`, whatever `n_groups` says (docs/spec.md §4).
pub const FINAL_GROUPS: u32 = 8;
/// Most 2-D convolutions (before the keypoint convolution) an observation encoder may have.
pub const MAX_ENCODER_CONVS: usize = 8;
/// Largest stride of an encoder convolution.
pub const MAX_ENCODER_STRIDE: u32 = 4;
/// Largest encoder kernel (square, odd).
pub const MAX_ENCODER_KERNEL: u32 = 9;
/// Most image channels (RGB is 3; a board's mono camera 1).
pub const MAX_IMAGE_CHANNELS: u32 = 4;
/// Largest frame side, in pixels (the camera's frame as the board delivers it).
pub const MAX_IMAGE_SIDE: u32 = 512;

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
    /// The observation encoder of a camera policy (`obs_encoder` in `config.json`,
    /// docs/encoder.md): each observation is then a frame and a state vector, and `obs_dim`
    /// is the encoder's `features + state_dim`. `None` for a state-vector policy. Not part of
    /// this struct's serialised form: a blob of version 3 carries it after the header
    /// (`crate::blob`), so a state policy's header is byte for byte the version-2 one.
    #[serde(skip)]
    pub encoder: Option<EncoderConfig>,
}

/// A camera policy's observation encoder (docs/encoder.md): a `u8` frame, centre-cropped,
/// mapped to `[-1, 1]`, through `convs` 2-D convolutions with ReLU (padding `kernel / 2`), a
/// 1×1 convolution to `keypoints` maps, a spatial softmax (each map's expected `(x, y)` on a
/// `[-1, 1]` grid) and a Linear `2·keypoints → features`; the state vector follows the
/// features in the observation (diffusion_policy's order: image features, then low-dim keys).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EncoderConfig {
    /// Channels of the frame (3 for RGB, 1 for mono).
    pub channels: u32,
    /// Frame height as delivered, in pixels.
    pub height: u32,
    /// Frame width as delivered, in pixels.
    pub width: u32,
    /// Height of the centre crop the network sees.
    pub crop_height: u32,
    /// Width of the centre crop.
    pub crop_width: u32,
    /// Number of valid entries in `conv_channels`, `conv_kernel` and `conv_stride`.
    pub convs: u32,
    /// Output channels of each convolution; entries past `convs` are zero.
    pub conv_channels: [u32; MAX_ENCODER_CONVS],
    /// Kernel size (square, odd) of each convolution.
    pub conv_kernel: [u32; MAX_ENCODER_CONVS],
    /// Stride of each convolution.
    pub conv_stride: [u32; MAX_ENCODER_CONVS],
    /// Keypoint maps, each giving an `(x, y)` pair.
    pub keypoints: u32,
    /// Features the Linear after the spatial softmax writes.
    pub features: u32,
    /// Length of the state vector that follows the features (normalised by the blob's
    /// normaliser, as a state policy's whole observation is).
    pub state_dim: u32,
}

/// One encoder convolution: output channels, kernel, stride.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EncoderConv {
    /// Output channels.
    pub channels: u32,
    /// Kernel size (odd, square).
    pub kernel: u32,
    /// Stride.
    pub stride: u32,
}

impl EncoderConfig {
    /// An encoder config from its convolutions as a list; call [`EncoderConfig::validate`]
    /// (or [`ModelConfig::with_encoder`]) next.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        (channels, height, width): (u32, u32, u32),
        (crop_height, crop_width): (u32, u32),
        convs: &[EncoderConv],
        keypoints: u32,
        features: u32,
        state_dim: u32,
    ) -> Result<Self, Error> {
        if convs.len() > MAX_ENCODER_CONVS {
            let (value, max) = (convs.len() as u32, MAX_ENCODER_CONVS as u32);
            return Err(ConfigError::EncoderField { field: "conv", value, rule: EncoderRule::AtMost(max) }.into());
        }
        let mut config = Self {
            channels,
            height,
            width,
            crop_height,
            crop_width,
            convs: convs.len() as u32,
            conv_channels: [0; MAX_ENCODER_CONVS],
            conv_kernel: [0; MAX_ENCODER_CONVS],
            conv_stride: [0; MAX_ENCODER_CONVS],
            keypoints,
            features,
            state_dim,
        };
        for (i, c) in convs.iter().enumerate() {
            (config.conv_channels[i], config.conv_kernel[i], config.conv_stride[i]) = (c.channels, c.kernel, c.stride);
        }
        config.validate()?;
        Ok(config)
    }

    /// Convolution `i` (of [`EncoderConfig::convs`]).
    pub fn conv(&self, i: usize) -> EncoderConv {
        EncoderConv { channels: self.conv_channels[i], kernel: self.conv_kernel[i], stride: self.conv_stride[i] }
    }

    /// Bytes of one frame as delivered: `height · width · channels` (`[H, W, C]`, channels
    /// interleaved).
    pub fn frame_len(&self) -> usize {
        (self.channels * self.height * self.width) as usize
    }

    /// The `(height, width)` after convolution `i` (`i = convs` is the keypoint maps', which
    /// keep the last convolution's).
    pub fn size_after(&self, i: usize) -> (u32, u32) {
        let mut size = (self.crop_height, self.crop_width);
        for c in 0..i.min(self.convs as usize) {
            let s = self.conv_stride[c];
            // Odd kernel, padding k/2: out = (in - 1) / stride + 1.
            size = ((size.0 - 1) / s + 1, (size.1 - 1) / s + 1);
        }
        size
    }

    /// Checks the encoder's own rules (docs/encoder.md) and this runtime's maxima.
    pub fn validate(&self) -> Result<(), Error> {
        let err = |field, value, rule| Err(ConfigError::EncoderField { field, value, rule }.into());
        if self.channels == 0 || self.channels > MAX_IMAGE_CHANNELS {
            return err("channels", self.channels, EncoderRule::Between(1, MAX_IMAGE_CHANNELS));
        }
        for (field, value) in [("height", self.height), ("width", self.width)] {
            if value == 0 || value > MAX_IMAGE_SIDE {
                return err(field, value, EncoderRule::Between(1, MAX_IMAGE_SIDE));
            }
        }
        if self.crop_height == 0 || self.crop_height > self.height {
            return err("crop_height", self.crop_height, EncoderRule::Between(1, self.height));
        }
        if self.crop_width == 0 || self.crop_width > self.width {
            return err("crop_width", self.crop_width, EncoderRule::Between(1, self.width));
        }
        let convs = self.convs as usize;
        if convs > MAX_ENCODER_CONVS {
            return err("conv", self.convs, EncoderRule::AtMost(MAX_ENCODER_CONVS as u32));
        }
        for i in 0..convs {
            let c = self.conv(i);
            if c.channels == 0 || c.channels > MAX_DIM {
                return err("conv.channels", c.channels, EncoderRule::Between(1, MAX_DIM));
            }
            if c.kernel % 2 == 0 || c.kernel > MAX_ENCODER_KERNEL {
                return err("conv.kernel", c.kernel, EncoderRule::OddAtMost(MAX_ENCODER_KERNEL));
            }
            if c.stride == 0 || c.stride > MAX_ENCODER_STRIDE {
                return err("conv.stride", c.stride, EncoderRule::Between(1, MAX_ENCODER_STRIDE));
            }
        }
        let unused =
            (convs..MAX_ENCODER_CONVS).any(|i| self.conv(i) != EncoderConv { channels: 0, kernel: 0, stride: 0 });
        if unused {
            return err("conv", self.convs, EncoderRule::UnusedEntries);
        }
        for (field, value) in [("keypoints", self.keypoints), ("features", self.features)] {
            if value == 0 || value > MAX_DIM {
                return err(field, value, EncoderRule::Between(1, MAX_DIM));
            }
        }
        if self.state_dim > MAX_DIM {
            return err("state_dim", self.state_dim, EncoderRule::Between(0, MAX_DIM));
        }
        Ok(())
    }

    /// `features + state_dim`: one observation step as the denoiser sees it.
    pub fn obs_dim(&self) -> u32 {
        self.features + self.state_dim
    }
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
            encoder: None,
        };
        config.validate()?;
        Ok(config)
    }

    /// This config with the observation encoder `encoder` (whose `features + state_dim` must
    /// be `obs_dim`), checked.
    pub fn with_encoder(self, encoder: EncoderConfig) -> Result<Self, Error> {
        let config = Self { encoder: Some(encoder), ..self };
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
        #[cfg(feature = "camera")]
        if let Some(encoder) = &self.encoder {
            encoder.validate()?;
            if encoder.obs_dim() != self.obs_dim {
                let (value, rule) = (encoder.obs_dim(), EncoderRule::Equals(self.obs_dim));
                return Err(ConfigError::EncoderField { field: "features + state_dim", value, rule }.into());
            }
        }
        Ok(())
    }

    /// Length of the part of one observation the blob's normaliser maps: the whole
    /// observation of a state policy, the state vector of a camera policy.
    pub fn normalized_obs_dim(&self) -> u32 {
        self.encoder.map_or(self.obs_dim, |e| e.state_dim)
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
