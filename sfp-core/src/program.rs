//! The layer program: the docs/spec.md §4 network as a flat list of typed layer descriptors, built once
//! from the config.
//!
//! This is the only place that knows the UNet's shape. Binding a blob's tensors, the
//! executor, scratch planning, MAC counts, the quantisation sites the exporter calibrates,
//! `inspect` and the per-layer error report all read this list; nothing else walks the
//! architecture. (TensorFlow Lite Micro keeps its model as a flat operator list for the same
//! reason.)
//!
//! Activations between layers are channel-major `[channels, length]`. Each layer reads the
//! current activation and, except [`Op::SaveSkip`], replaces it with its output.

use heapless::Vec;

use crate::backend::{Conv1dShape, Conv2dShape};
#[cfg(feature = "camera")]
use crate::config::EncoderConfig;
use crate::config::{ModelConfig, FINAL_GROUPS, MAX_ENCODER_CONVS, MAX_LEVELS};
use crate::tensor::{BlockId, OpTensors, Param, Stage, TensorPath};

/// Most layers an observation encoder can have: the pixels, its convolutions, the keypoint
/// convolution, the spatial softmax and the features Linear; none in a build without the
/// `camera` feature, whose programs (and every copy of one on a firmware's stack) stay the
/// size they were.
pub const MAX_ENCODER_LAYERS: usize = if cfg!(feature = "camera") { MAX_ENCODER_CONVS + 4 } else { 0 };

/// Most layers a program can hold: the encoder's; condition and input; per down level two
/// blocks, a stored skip (not at level 0) and a Downsample (not at the last); two mid blocks;
/// per up level a concatenation, two blocks and an Upsample; the final block and the output.
pub const MAX_LAYERS: usize = MAX_ENCODER_LAYERS + 2 + (4 * MAX_LEVELS - 2) + 2 + 4 * (MAX_LEVELS - 1) + 2;

/// Checkpoint names of the encoder's convolutions: `obs_encoder.convs.{i}.{weight,bias}`.
pub static ENCODER_CONVS: OpTensors = OpTensors { module: "obs_encoder.convs", part: "" };
/// `obs_encoder.keypoints.{weight,bias}`: the 1×1 convolution to the keypoint maps.
pub static ENCODER_KEYPOINTS: OpTensors = OpTensors { module: "obs_encoder.keypoints", part: "" };
/// `obs_encoder.features.{weight,bias}`: the Linear after the spatial softmax.
pub static ENCODER_FEATURES: OpTensors = OpTensors { module: "obs_encoder.features", part: "" };

/// A place in the forward pass whose activation a quantised blob stores as integers; the
/// exporter calibrates one scale per site by observing the f32 forward there.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Site {
    /// The window handed to the network (`[D, W]`).
    Input,
    /// Residual block `k` (program order: down, mid, up) after its first conv block and FiLM.
    ResFilm(u16),
    /// Residual block `k`'s output.
    ResOut(u16),
    /// Down level `l`'s Downsample output.
    Downsample(u8),
    /// Up level `u`'s `[x; skip]` concatenation.
    Concat(u8),
    /// Up level `u`'s Upsample output.
    Upsample(u8),
    /// The final `Conv1dBlock`'s output.
    FinalBlock,
    /// The encoder's input: the cropped frame in `[-1, 1]`.
    Pixels,
    /// Encoder convolution `i`'s output (`i = convs`: the keypoint maps, before the softmax).
    EncoderConv(u8),
    /// The spatial softmax's `(x, y)` pairs.
    Keypoints,
}

/// What a layer computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// `Mish(g)`, `g = [time_encoder(timestep); global_cond]`, once per evaluation: the FiLM
    /// input every residual block reads. Produces no activation.
    Condition,
    /// The window (rows of `D`) into channel-major `[D, W]`.
    Input,
    /// `ConditionalResidualBlock1D` with FiLM scale and bias.
    ResBlock {
        /// Which block: its tensor names.
        block: BlockId,
        /// Number in program order, for its [`Site`]s.
        index: u16,
    },
    /// Stores the activation as the skip connection of a down level (levels 1 … n-1).
    SaveSkip {
        /// The down level whose output it stores.
        level: u8,
        /// Where in the skip store, in elements.
        offset: u32,
    },
    /// `Conv1d(c, c, 3, stride 2, padding 1)` of down level `level`.
    Downsample {
        /// Down level.
        level: u8,
    },
    /// `[x; skip]` on channels, before up level `level`'s blocks.
    Concat {
        /// Up level.
        level: u8,
        /// The skip's place in the skip store, in elements.
        skip_offset: u32,
        /// The site whose scale the skip carries.
        skip_site: Site,
    },
    /// `ConvTranspose1d(c, c, 4, stride 2, padding 1)` of up level `level`.
    Upsample {
        /// Up level.
        level: u8,
    },
    /// The final `Conv1dBlock` (GroupNorm with [`FINAL_GROUPS`] groups).
    FinalBlock,
    /// The output 1×1 convolution, written as window rows of `D`.
    Output,
    /// The encoder's input: the frame's centre crop, channel-major `[C, h·w]`, each pixel
    /// `p` as `p · 2/255 − 1`.
    Pixels {
        /// Width of the crop.
        width: u16,
    },
    /// An encoder 2-D convolution (`kernel` the layer's, padding `kernel / 2`), with a ReLU
    /// unless it is the keypoint convolution (`keypoints`, the last, 1×1).
    Conv2d {
        /// Its place among the encoder's convolutions (the keypoint one is `convs`).
        index: u8,
        /// Input width; the input height is `len_in / width`.
        width: u16,
        /// Stride in both directions.
        stride: u8,
        /// Whether this is the keypoint convolution (no ReLU; named `obs_encoder.keypoints`).
        keypoints: bool,
    },
    /// robomimic's `SpatialSoftmax` (temperature 1): each of the `cin` maps' softmax over its
    /// `h·w` positions and its expected `(x, y)` on a `[-1, 1]` grid, `[x0, y0, x1, y1, …]`.
    SpatialSoftmax {
        /// Map width; the height is `len_in / width`.
        width: u16,
    },
    /// The Linear `2·keypoints → features`, written to the encoder's output.
    Features,
}

/// One layer: what it computes and the activation shapes around it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layer {
    /// The operation.
    pub op: Op,
    /// Input channels (for [`Op::Concat`]: those of `x` before the skip is appended).
    pub cin: u32,
    /// Output channels.
    pub cout: u32,
    /// Input length.
    pub len_in: u32,
    /// Output length.
    pub len_out: u32,
    /// Kernel size of the `Conv1dBlock` convolutions (the config's `kernel_size`).
    pub kernel: u32,
    /// GroupNorm groups of the layer's norms (the final block always has [`FINAL_GROUPS`]).
    pub groups: u32,
    /// The site whose scale this layer's input carries (quantised networks).
    pub input_site: Site,
}

impl Layer {
    /// Elements of the input activation.
    pub fn input_len(&self) -> usize {
        (self.cin * self.len_in) as usize
    }

    /// Elements of the output activation.
    pub fn output_len(&self) -> usize {
        (self.cout * self.len_out) as usize
    }

    /// The site its output is stored at, if it produces an activation of its own.
    pub fn output_site(&self) -> Option<Site> {
        match self.op {
            Op::Input => Some(Site::Input),
            Op::ResBlock { index, .. } => Some(Site::ResOut(index)),
            Op::Downsample { level } => Some(Site::Downsample(level)),
            Op::Concat { level, .. } => Some(Site::Concat(level)),
            Op::Upsample { level } => Some(Site::Upsample(level)),
            Op::FinalBlock => Some(Site::FinalBlock),
            Op::Pixels { .. } => Some(Site::Pixels),
            Op::Conv2d { index, .. } => Some(Site::EncoderConv(index)),
            Op::SpatialSoftmax { .. } => Some(Site::Keypoints),
            Op::Condition | Op::SaveSkip { .. } | Op::Output | Op::Features => None,
        }
    }

    /// A residual block's site after its first conv block and FiLM.
    pub fn film_site(&self) -> Option<Site> {
        match self.op {
            Op::ResBlock { index, .. } => Some(Site::ResFilm(index)),
            _ => None,
        }
    }

    /// Every site the layer produces, in the order it produces them.
    pub fn sites(&self) -> impl Iterator<Item = Site> {
        self.film_site().into_iter().chain(self.output_site())
    }

    fn same(&self, cin: u32, cout: u32) -> Conv1dShape {
        let k = self.kernel as usize;
        Conv1dShape { cin: cin as usize, cout: cout as usize, kernel: k, stride: 1, padding: k / 2 }
    }

    /// The layer's main convolution: a residual block's first, the Downsample
    /// (`k 3, stride 2, padding 1`), the Upsample (transposed, `k 4, stride 2, padding 1`), the
    /// final block's, or the output 1×1. (Layers without one get a residual block's shape.)
    pub fn conv(&self) -> Conv1dShape {
        let (cin, cout) = (self.cin as usize, self.cout as usize);
        match self.op {
            Op::Downsample { .. } => Conv1dShape { cin, cout, kernel: 3, stride: 2, padding: 1 },
            Op::Upsample { .. } => Conv1dShape { cin, cout, kernel: 4, stride: 2, padding: 1 },
            Op::Output => Conv1dShape { cin, cout, kernel: 1, stride: 1, padding: 0 },
            _ => self.same(self.cin, self.cout),
        }
    }

    /// An encoder convolution's geometry ([`Op::Conv2d`]; the spatial softmax and the pixels
    /// get a 1×1 over their maps, other layers a 1×1 over one row).
    pub fn conv2d(&self) -> Conv2dShape {
        let (cin, cout, kernel) = (self.cin as usize, self.cout as usize, self.kernel as usize);
        let (width, stride) = match self.op {
            Op::Conv2d { width, stride, .. } => (width as usize, stride as usize),
            Op::SpatialSoftmax { width } | Op::Pixels { width } => (width as usize, 1),
            _ => (self.len_in.max(1) as usize, 1),
        };
        let height = self.len_in as usize / width.max(1);
        Conv2dShape { cin, cout, kernel, stride, padding: kernel / 2, height, width }
    }

    /// The tensor path of an encoder layer's parameter `param` (its convolution's or the
    /// features Linear's); other layers get the features path.
    pub fn encoder_path(&self, param: Param) -> TensorPath {
        match self.op {
            Op::Conv2d { keypoints: true, .. } | Op::SpatialSoftmax { .. } => {
                TensorPath::Op { names: &ENCODER_KEYPOINTS, index: None, param }
            }
            Op::Conv2d { index, .. } => TensorPath::Op { names: &ENCODER_CONVS, index: Some(index), param },
            _ => TensorPath::Op { names: &ENCODER_FEATURES, index: None, param },
        }
    }

    /// Whether [`Layer::conv`] is a transposed convolution.
    pub fn transposed(&self) -> bool {
        matches!(self.op, Op::Upsample { .. })
    }

    /// A residual block's second convolution.
    pub fn conv2(&self) -> Conv1dShape {
        self.same(self.cout, self.cout)
    }

    /// A residual block's 1×1 residual convolution, present when in ≠ out channels.
    pub fn residual(&self) -> Option<Conv1dShape> {
        let (cin, cout) = (self.cin as usize, self.cout as usize);
        let one = Conv1dShape { cin, cout, kernel: 1, stride: 1, padding: 0 };
        (matches!(self.op, Op::ResBlock { .. }) && cin != cout).then_some(one)
    }

    /// Every convolution of the layer and whether it is transposed; each runs over
    /// `len_in` input positions. Used for MAC counts and kernel scratch sizes.
    pub fn convs(&self) -> impl Iterator<Item = (Conv1dShape, bool)> {
        let (main, second) = match self.op {
            Op::ResBlock { .. } => (Some(self.conv()), Some(self.conv2())),
            Op::Downsample { .. } | Op::Upsample { .. } | Op::FinalBlock | Op::Output => (Some(self.conv()), None),
            Op::Condition | Op::Input | Op::SaveSkip { .. } | Op::Concat { .. } => (None, None),
            Op::Pixels { .. } | Op::Conv2d { .. } | Op::SpatialSoftmax { .. } | Op::Features => (None, None),
        };
        let transposed = self.transposed();
        main.into_iter().chain(second).chain(self.residual()).map(move |s| (s, transposed))
    }

    /// Multiply-accumulates of the layer (convolutions and Linears). The time encoder counts
    /// only where it runs (`time_tabulated` false: f32 networks).
    pub fn macs(&self, config: &ModelConfig, time_tabulated: bool) -> u64 {
        let len = self.len_in as usize;
        let conv_macs: u64 = self
            .convs()
            .map(|(s, transposed)| {
                // A transposed convolution does cin·cout·k MACs per input position.
                let positions = if transposed { len } else { s.conv_out_len(len) };
                (s.cout * s.cin * s.kernel * positions) as u64
            })
            .sum();
        let extra = match self.op {
            Op::Condition if !time_tabulated => {
                let (w, dsed) = (config.window as u64, config.diffusion_step_embed_dim as u64);
                w * dsed * 4 * dsed + 4 * dsed * dsed
            }
            Op::ResBlock { .. } => 2 * self.cout as u64 * config.cond_dim() as u64,
            Op::Conv2d { .. } => self.conv2d().macs() as u64,
            Op::Features => self.cin as u64 * self.cout as u64,
            _ => 0,
        };
        conv_macs + extra
    }
}

/// A short name (`down1.res0`, `mid.res1`, `up0.upsample`, `final_block`, …) for profiles and
/// reports.
impl core::fmt::Display for Layer {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self.op {
            Op::Condition => f.write_str("condition"),
            Op::Input => f.write_str("input"),
            Op::ResBlock { block, .. } => match block.stage {
                Stage::Down => write!(f, "down{}.res{}", block.level, block.block),
                Stage::Mid => write!(f, "mid.res{}", block.block),
                Stage::Up => write!(f, "up{}.res{}", block.level, block.block),
            },
            Op::SaveSkip { level, .. } => write!(f, "down{level}.skip"),
            Op::Downsample { level } => write!(f, "down{level}.downsample"),
            Op::Concat { level, .. } => write!(f, "up{level}.concat"),
            Op::Upsample { level } => write!(f, "up{level}.upsample"),
            Op::FinalBlock => f.write_str("final_block"),
            Op::Output => f.write_str("output"),
            Op::Pixels { .. } => f.write_str("encoder.pixels"),
            Op::Conv2d { keypoints: true, .. } => f.write_str("encoder.keypoints"),
            Op::Conv2d { index, .. } => write!(f, "encoder.conv{index}"),
            Op::SpatialSoftmax { .. } => f.write_str("encoder.softmax"),
            Op::Features => f.write_str("encoder.features"),
        }
    }
}

/// A part of the program that runs as one walk of the executor.
///
/// The denoiser is the docs/spec.md §4 UNet, one walk per network evaluation. The observation
/// encoder of a camera policy (2-D layers that turn pixels into the features the UNet is
/// conditioned on, docs/encoder.md) is the segment before it: its layers come first in
/// [`Program::layers`] and in the blob, and it runs once per observation
/// ([`crate::exec::encode`]), writing the features of the newest observation into the history
/// the denoiser's [`Op::Condition`] reads (`docs/architecture.md`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Segment {
    /// The observation encoder: empty for a state-vector policy.
    Encoder,
    /// The denoising network, evaluated by every sampler step.
    Denoiser,
}

/// The network of one config as a list of layers.
#[derive(Clone, Debug, PartialEq)]
pub struct Program {
    config: ModelConfig,
    layers: Vec<Layer, MAX_LAYERS>,
    /// Layers of [`Segment::Encoder`] at the front of `layers` (0 for every config today).
    encoder_layers: usize,
    skip_len: usize,
    max_activation: usize,
}

/// Appends layers while tracking the current activation's shape and site.
struct Builder {
    layers: Vec<Layer, MAX_LAYERS>,
    kernel: u32,
    groups: u32,
    channels: u32,
    len: u32,
    site: Site,
    blocks: u16,
    skip_len: u32,
}

impl Builder {
    fn push(&mut self, op: Op, cout: u32, len_out: u32) {
        let groups = if op == Op::FinalBlock { FINAL_GROUPS } else { self.groups };
        let (cin, len_in, kernel, input_site) = (self.channels, self.len, self.kernel, self.site);
        let layer = Layer { op, cin, cout, len_in, len_out, kernel, groups, input_site };
        // MAX_LAYERS bounds every valid config (at most MAX_LEVELS levels, validated first).
        let _ = self.layers.push(layer);
        if let Some(site) = layer.output_site() {
            (self.channels, self.len, self.site) = (cout, len_out, site);
        }
    }

    /// The observation encoder's layers (docs/encoder.md), before the denoiser's.
    #[cfg(feature = "camera")]
    fn encoder(&mut self, e: &EncoderConfig) {
        let (mut h, mut w) = (e.crop_height, e.crop_width);
        (self.channels, self.len, self.kernel) = (e.channels, h * w, 1);
        self.push(Op::Pixels { width: w as u16 }, e.channels, h * w);
        let convs = (0..e.convs as usize).map(|i| (e.conv(i), false));
        let keypoints = crate::config::EncoderConv { channels: e.keypoints, kernel: 1, stride: 1 };
        for (index, (conv, is_keypoints)) in convs.chain([(keypoints, true)]).enumerate() {
            let s = conv.stride;
            let (h_out, w_out) = ((h - 1) / s + 1, (w - 1) / s + 1);
            self.kernel = conv.kernel;
            let op = Op::Conv2d { index: index as u8, width: w as u16, stride: s as u8, keypoints: is_keypoints };
            self.push(op, conv.channels, h_out * w_out);
            (h, w) = (h_out, w_out);
        }
        self.kernel = 1;
        self.push(Op::SpatialSoftmax { width: w as u16 }, 2 * e.keypoints, 1);
        self.push(Op::Features, e.features, 1);
    }

    fn res_block(&mut self, stage: Stage, level: u8, block: u8, cout: u32) {
        let index = self.blocks;
        self.blocks += 1;
        self.push(Op::ResBlock { block: BlockId { stage, level, block }, index }, cout, self.len);
    }
}

impl Program {
    /// The program of `config` (which must be valid; see [`ModelConfig::validate`]).
    pub fn new(config: &ModelConfig) -> Result<Self, crate::Error> {
        config.validate()?;
        let n = config.levels as usize;
        let (d, w) = (config.action_dim, config.window);
        let mut b = Builder {
            layers: Vec::new(),
            kernel: config.kernel_size,
            groups: config.n_groups,
            channels: 0,
            len: 0,
            site: Site::Input,
            blocks: 0,
            skip_len: 0,
        };
        #[cfg(feature = "camera")]
        if let Some(encoder) = &config.encoder {
            b.encoder(encoder);
        }
        let encoder_layers = b.layers.len();
        // The denoiser's layers are those of the same config without an encoder.
        (b.kernel, b.channels, b.len, b.site) = (config.kernel_size, 0, 0, Site::Input);
        b.push(Op::Condition, 0, 0);
        (b.channels, b.len) = (d, w);
        b.push(Op::Input, d, w);
        // (offset, site) of each stored skip, by down level.
        let mut skips = [(0u32, Site::Input); MAX_LEVELS];
        for (l, skip) in skips.iter_mut().enumerate().take(n) {
            let (level, c) = (l as u8, config.dim(l + 1));
            b.res_block(Stage::Down, level, 0, c);
            b.res_block(Stage::Down, level, 1, c);
            if l >= 1 {
                // The skip of down level 0 is never used (as in diffusion_policy).
                *skip = (b.skip_len, b.site);
                b.push(Op::SaveSkip { level, offset: b.skip_len }, c, b.len);
                b.skip_len += c * b.len;
            }
            if l + 1 < n {
                b.push(Op::Downsample { level }, c, b.len / 2);
            }
        }
        let c = config.dim(n);
        b.res_block(Stage::Mid, 0, 0, c);
        b.res_block(Stage::Mid, 0, 1, c);
        for u in 0..n - 1 {
            let (level, l) = (u as u8, n - 1 - u);
            let (skip_offset, skip_site) = skips[l];
            let skip_channels = config.dim(l + 1);
            b.push(Op::Concat { level, skip_offset, skip_site }, b.channels + skip_channels, b.len);
            let c = config.dim(n - u - 1);
            b.res_block(Stage::Up, level, 0, c);
            b.res_block(Stage::Up, level, 1, c);
            b.push(Op::Upsample { level }, c, 2 * b.len);
        }
        b.push(Op::FinalBlock, config.dim(1), b.len);
        b.push(Op::Output, d, b.len);
        let max_activation = b.layers.iter().map(|l| l.input_len().max(l.output_len())).max().unwrap_or(0);
        let skip_len = b.skip_len as usize;
        Ok(Self { config: *config, layers: b.layers, encoder_layers, skip_len, max_activation })
    }

    /// The configuration the program was built from.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The layers, in execution order (and blob order): every segment, the encoder first.
    pub fn layers(&self) -> &[Layer] {
        &self.layers
    }

    /// The layers of one segment, in execution order: what one walk of
    /// [`crate::exec::forward`] runs.
    pub fn segment(&self, segment: Segment) -> &[Layer] {
        let (encoder, denoiser) = self.layers.split_at(self.segment_start(Segment::Denoiser));
        match segment {
            Segment::Encoder => encoder,
            Segment::Denoiser => denoiser,
        }
    }

    /// The index in [`Program::layers`] of `segment`'s first layer.
    pub fn segment_start(&self, segment: Segment) -> usize {
        match segment {
            Segment::Encoder => 0,
            Segment::Denoiser => self.encoder_layers.min(self.layers.len()),
        }
    }

    /// This program with `layers` put before it as its [`Segment::Encoder`] (tests of the
    /// segment walk with layers the builder would not put there).
    #[cfg(test)]
    pub(crate) fn with_encoder(&self, layers: &[Layer]) -> Self {
        let mut all = Vec::new();
        for layer in layers.iter().chain(&self.layers) {
            all.push(*layer).expect("fits MAX_LAYERS");
        }
        Self { layers: all, encoder_layers: layers.len(), ..self.clone() }
    }

    /// Elements of the skip store (every [`Op::SaveSkip`] together).
    pub fn skip_len(&self) -> usize {
        self.skip_len
    }

    /// Elements of the largest activation any layer reads or writes.
    pub fn max_activation(&self) -> usize {
        self.max_activation
    }

    /// Elements of the largest activation a layer of `segment` reads or writes (the
    /// denoiser's alone sizes what only the denoiser's layers use: a quantised format's f32
    /// epilogue buffers, which a camera policy's large first encoder layer would otherwise size).
    pub fn max_activation_in(&self, segment: Segment) -> usize {
        self.segment(segment).iter().map(|l| l.input_len().max(l.output_len())).max().unwrap_or(0)
    }

    /// Largest output channel count of any residual block (its FiLM writes twice as many).
    pub fn widest_block(&self) -> usize {
        let blocks = self.layers.iter().filter(|l| matches!(l.op, Op::ResBlock { .. }));
        blocks.map(|l| l.cout as usize).max().unwrap_or(0)
    }

    /// Multiply-accumulates of one evaluation (see [`Layer::macs`]).
    pub fn macs(&self, time_tabulated: bool) -> u64 {
        self.layers.iter().map(|l| l.macs(&self.config, time_tabulated)).sum()
    }

    /// The largest value `need` gives over every convolution of the program: the scratch a
    /// kernel needs for the largest layer.
    pub fn max_conv_scratch(&self, need: impl Fn(&Conv1dShape, usize, bool) -> usize) -> usize {
        let convs = self.layers.iter().flat_map(|l| l.convs().map(|(s, t)| (s, l.len_in as usize, t)));
        convs.map(|(s, len, transposed)| need(&s, len, transposed)).max().unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(down: &[u32], window: u32) -> ModelConfig {
        ModelConfig::new(2, 5, 2, window, down, 3, 8, 16, 100.0).unwrap()
    }

    #[cfg(feature = "camera")]
    use crate::config::EncoderConfig;

    fn count(p: &Program, f: impl Fn(&Op) -> bool) -> usize {
        p.layers().iter().filter(|l| f(&l.op)).count()
    }

    #[test]
    fn layers_follow_spec_section_4() {
        let p = Program::new(&config(&[16, 32, 64], 16)).unwrap();
        // 3 levels: 6 down blocks, 2 mid, 4 up; 2 Downsamples, 2 Upsamples, 2 stored skips.
        assert_eq!(count(&p, |o| matches!(o, Op::ResBlock { .. })), 12);
        assert_eq!(count(&p, |o| matches!(o, Op::Downsample { .. })), 2);
        assert_eq!(count(&p, |o| matches!(o, Op::Upsample { .. })), 2);
        assert_eq!(count(&p, |o| matches!(o, Op::SaveSkip { .. })), 2);
        let last = p.layers().last().unwrap();
        assert_eq!((last.op, last.cout, last.len_out), (Op::Output, 2, 16));
        // Skips of levels 1 and 2 only: 32·8 + 64·4.
        assert_eq!(p.skip_len(), 32 * 8 + 64 * 4);
        // Every layer reads what the previous activation layer wrote.
        let mut shape = (2, 16);
        for l in p.layers().iter().skip(1) {
            assert_eq!((l.cin, l.len_in), shape, "{l:?}");
            if l.output_site().is_some() {
                shape = (l.cout, l.len_out);
            }
        }
        let final_block = p.layers().iter().find(|l| l.op == Op::FinalBlock).unwrap();
        assert_eq!((final_block.groups, final_block.cin), (FINAL_GROUPS, 16));
    }

    #[test]
    fn every_layer_of_a_program_without_an_encoder_is_the_denoisers() {
        let p = Program::new(&config(&[16, 32, 64], 16)).unwrap();
        assert!(p.segment(Segment::Encoder).is_empty());
        assert_eq!(p.segment(Segment::Denoiser), p.layers());
        assert_eq!(p.segment(Segment::Denoiser).first().map(|l| l.op), Some(Op::Condition));
    }

    #[cfg(feature = "camera")]
    fn encoder(convs: usize) -> EncoderConfig {
        let conv = crate::config::EncoderConv { channels: 4, kernel: 3, stride: 2 };
        EncoderConfig::new((3, 96, 96), (84, 84), &[conv; MAX_ENCODER_CONVS][..convs], 8, 3, 2).unwrap()
    }

    #[test]
    fn the_largest_config_fits_max_layers() {
        let p = Program::new(&config(&[8, 8, 8, 8, 8, 8], 32)).unwrap();
        assert_eq!(p.layers().len(), MAX_LAYERS - MAX_ENCODER_LAYERS);
        #[cfg(feature = "camera")]
        let with = config(&[8, 8, 8, 8, 8, 8], 32).with_encoder(encoder(MAX_ENCODER_CONVS)).unwrap();
        #[cfg(feature = "camera")]
        assert_eq!(Program::new(&with).unwrap().layers().len(), MAX_LAYERS);
    }

    /// The encoder's layers come first, each reading what the one before wrote, down to the
    /// features; the denoiser after them is the program of the same config without one.
    #[test]
    #[cfg(feature = "camera")]
    fn an_encoder_segment_precedes_the_same_denoiser() {
        let plain = config(&[16, 32], 8);
        let camera = plain.with_encoder(encoder(3)).unwrap();
        let p = Program::new(&camera).unwrap();
        assert_eq!(p.segment(Segment::Denoiser), Program::new(&plain).unwrap().layers());
        let e = p.segment(Segment::Encoder);
        let ops: std::vec::Vec<_> = e.iter().map(|l| std::format!("{l}")).collect();
        assert_eq!(
            ops,
            [
                "encoder.pixels",
                "encoder.conv0",
                "encoder.conv1",
                "encoder.conv2",
                "encoder.keypoints",
                "encoder.softmax",
                "encoder.features"
            ]
        );
        // 84 → 42 → 21 → 11 (stride 2, padding 1), the keypoint maps 8 × 11·11.
        let sizes: std::vec::Vec<_> = e.iter().map(|l| (l.cout, l.len_out)).collect();
        assert_eq!(sizes, [(3, 84 * 84), (4, 42 * 42), (4, 21 * 21), (4, 11 * 11), (8, 121), (16, 1), (3, 1)]);
        assert_eq!(camera.encoder.unwrap().size_after(3), (11, 11));
        for pair in e.windows(2).take(5) {
            assert_eq!((pair[1].cin, pair[1].len_in), (pair[0].cout, pair[0].len_out), "{:?}", pair[1]);
        }
        let keypoints = e[4].conv2d();
        assert_eq!((keypoints.kernel, keypoints.height, keypoints.width), (1, 11, 11));
        assert_eq!(e[5].conv2d().width, 11);
        assert_eq!(e[1].macs(&camera, false), 4 * 3 * 9 * 42 * 42);
    }

    /// An encoder whose output is not the config's observation is refused by name.
    #[test]
    #[cfg(feature = "camera")]
    fn an_encoder_must_produce_the_observation() {
        let wrong = ModelConfig::new(2, 6, 2, 8, &[16, 32], 3, 8, 16, 100.0).unwrap().with_encoder(encoder(2));
        let rule = crate::error::EncoderRule::Equals(6);
        let want = crate::error::ConfigError::EncoderField { field: "features + state_dim", value: 5, rule };
        assert_eq!(wrong, Err(want.into()));
        let stride = crate::config::EncoderConv { channels: 4, kernel: 3, stride: 5 };
        let bad = EncoderConfig::new((3, 96, 96), (84, 84), &[stride], 8, 3, 2);
        assert!(matches!(
            bad,
            Err(crate::Error::Config(crate::error::ConfigError::EncoderField { field: "conv.stride", .. }))
        ));
    }

    #[test]
    fn up_blocks_read_the_concatenation_and_skips_carry_their_sites() {
        let p = Program::new(&config(&[16, 32], 8)).unwrap();
        let concat = p.layers().iter().find(|l| matches!(l.op, Op::Concat { .. })).unwrap();
        assert_eq!((concat.cin, concat.cout, concat.len_in), (32, 64, 4));
        // Level 1's skip is its second block's output (blocks 0, 1 at level 0; 2, 3 at level 1).
        assert!(matches!(concat.op, Op::Concat { skip_site: Site::ResOut(3), skip_offset: 0, level: 0 }));
        assert_eq!(concat.input_site, Site::ResOut(5));
    }
}
