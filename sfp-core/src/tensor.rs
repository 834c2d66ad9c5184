//! Tensor identities and shapes: every weight of the network has a [`TensorPath`] whose
//! `Display` is its docs/spec.md §5 checkpoint name, so errors on the device and in the exporter
//! name the same tensor the same way.

use core::fmt;

/// Alignment of the data section and of every tensor in it.
pub const DATA_ALIGN: usize = 16;

/// Element type of a tensor in the data section.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum DType {
    /// Little-endian IEEE-754 f32.
    F32 = 0,
    /// Signed 8-bit integer.
    I8 = 1,
    /// Little-endian signed 32-bit integer.
    I32 = 2,
}

impl DType {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::F32 | DType::I32 => 4,
            DType::I8 => 1,
        }
    }
}

/// Geometry of a 1-D convolution (shared by the plain and the transposed kernel).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv1dShape {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel taps.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on each side.
    pub padding: usize,
}

impl Conv1dShape {
    /// Output length of `Conv1d` for an input of `len` (PyTorch's formula).
    pub fn conv_out_len(&self, len: usize) -> usize {
        (len + 2 * self.padding - self.kernel) / self.stride + 1
    }

    /// Output length of `ConvTranspose1d` for an input of `len` (PyTorch's formula).
    pub fn transpose_out_len(&self, len: usize) -> usize {
        (len - 1) * self.stride + self.kernel - 2 * self.padding
    }
}

/// Geometry of an observation encoder's 2-D convolution (square kernel, the same stride and
/// zero padding in both directions) over a `[cin, height, width]` input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dShape {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel side.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on each side.
    pub padding: usize,
    /// Input height.
    pub height: usize,
    /// Input width.
    pub width: usize,
}

impl Conv2dShape {
    /// Output `(height, width)` (PyTorch's formula in each direction).
    pub fn out_size(&self) -> (usize, usize) {
        let side = |n: usize| (n + 2 * self.padding).saturating_sub(self.kernel) / self.stride.max(1) + 1;
        (side(self.height), side(self.width))
    }

    /// Output positions, `out_height · out_width`.
    pub fn out_len(&self) -> usize {
        let (h, w) = self.out_size();
        h * w
    }

    /// Multiply-accumulates (zero-padding taps counted, as CMSIS-NN counts them).
    pub fn macs(&self) -> usize {
        self.cout * self.cin * self.kernel * self.kernel * self.out_len()
    }
}

/// The element order of the f32 convolution (`[cout, cin, k]`), transposed convolution
/// (`[cin, cout, k]`) and Linear (`[out, in]`) weights. Every non-f32 tensor stays in
/// PyTorch's order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum WeightLayout {
    /// PyTorch's row-major order: what a blob holds and what every backend reads.
    Torch,
    /// Rows in blocks of 8: element `(r, m)` of a full block (rows `8b .. 8b + 8`) at
    /// `8b·n + m·8 + r % 8`; the last `rows % 8` rows row-major after the blocks, as in
    /// [`WeightLayout::Torch`]. A block occupies the same range as its rows did, so only the
    /// order inside a block changes. A transposed convolution's `[cin, cout, k]` weight is
    /// stored as the blocked form of its `[cout, cin·k]` transpose ([`crate::backend::layout::pack_transposed_blocked8`]).
    Blocked8,
}

/// Shape of a weight tensor, rank 1 to 3.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Shape {
    rank: u8,
    dims: [u32; 3],
}

impl Shape {
    /// A vector of `n` values.
    pub const fn d1(n: u32) -> Self {
        Self { rank: 1, dims: [n, 1, 1] }
    }
    /// A matrix `[a, b]`.
    pub const fn d2(a: u32, b: u32) -> Self {
        Self { rank: 2, dims: [a, b, 1] }
    }
    /// A 3-tensor `[a, b, c]`.
    pub const fn d3(a: u32, b: u32, c: u32) -> Self {
        Self { rank: 3, dims: [a, b, c] }
    }
    /// Builds a shape from up to three dimensions; `None` for rank 0 or above 3.
    pub fn from_dims(dims: &[u32]) -> Option<Self> {
        match *dims {
            [a] => Some(Self::d1(a)),
            [a, b] => Some(Self::d2(a, b)),
            [a, b, c] => Some(Self::d3(a, b, c)),
            _ => None,
        }
    }
    /// The dimensions, outermost first.
    pub fn dims(&self) -> &[u32] {
        &self.dims[..self.rank as usize]
    }
    /// Number of elements (saturating, so a corrupt shape cannot overflow).
    pub fn numel(&self) -> usize {
        self.dims().iter().fold(1usize, |n, &d| n.saturating_mul(d as usize))
    }
}

impl Shape {
    /// A 2-D convolution's weight `[cout, cin, kh, kw]`, held as `[cout, cin, kh·kw]` (the
    /// same memory; a checkpoint's rank-4 tensor is read so, docs/encoder.md).
    pub fn conv2d_weight(s: &Conv2dShape) -> Self {
        Self::d3(s.cout as u32, s.cin as u32, (s.kernel * s.kernel) as u32)
    }

    /// The weight shape of a convolution: `[cout, cin, k]`, or PyTorch's `[cin, cout, k]` for a
    /// transposed one.
    pub fn conv_weight(s: &Conv1dShape, transposed: bool) -> Self {
        let (cin, cout, k) = (s.cin as u32, s.cout as u32, s.kernel as u32);
        if transposed {
            Self::d3(cin, cout, k)
        } else {
            Self::d3(cout, cin, k)
        }
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("[")?;
        for (i, d) in self.dims().iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{d}")?;
        }
        f.write_str("]")
    }
}

/// Which parameter of a layer. `Weight` and `Bias` are the checkpoint's own (GroupNorm's
/// affine too); the rest exist only in quantised blobs and are computed at export.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Param {
    /// The weight (int8 in quantised blobs).
    Weight,
    /// The bias (f32, or int32 at the accumulator's scale where the output is requantised).
    Bias,
    /// Per-output-channel f32 factor turning an integer accumulator into a real value.
    Dequant,
    /// Per-output-channel fixed-point requantisation `[multiplier, shift]` pairs (int32).
    Requant,
    /// Activation scales of a block (f32; the layer's doc says which).
    Scales,
}

/// Which UNet stage a residual block belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[allow(missing_docs)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Stage {
    Down,
    Mid,
    Up,
}

/// Which residual block: its place in the UNet, which names its tensors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BlockId {
    /// UNet stage.
    pub stage: Stage,
    /// Level within the stage (always 0 for mid).
    pub level: u8,
    /// Block within the level (0 or 1).
    pub block: u8,
}

impl BlockId {
    /// Mid block `block`.
    pub const fn mid(block: u8) -> Self {
        Self { stage: Stage::Mid, level: 0, block }
    }

    /// The tensor `param` of `part` of this block.
    pub const fn path(self, part: ResPart, param: Param) -> TensorPath {
        TensorPath::Res { stage: self.stage, level: self.level, block: self.block, part, param }
    }

    /// The block's activation scales (quantised blobs).
    pub const fn scales(self) -> TensorPath {
        TensorPath::ResScales { stage: self.stage, level: self.level, block: self.block }
    }
}

/// A part of a `ConditionalResidualBlock1D`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ResPart {
    /// Convolution of `blocks.{n}` (n = 0, 1).
    Conv(u8),
    /// GroupNorm of `blocks.{n}`.
    Norm(u8),
    /// The FiLM Linear (`cond_encoder.1`).
    Film,
    /// The 1×1 residual convolution (present only when in ≠ out channels).
    Residual,
}

/// Which normaliser parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[allow(missing_docs)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum NormParam {
    ObsScale,
    ObsOffset,
    ActionScale,
    ActionOffset,
}

/// Identity of one weight tensor; `Display` gives its docs/spec.md §5 state-dict name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum TensorPath {
    /// `normalizer.params_dict.{obs,action}.{scale,offset}`.
    Normalizer(NormParam),
    /// `model.diffusion_step_encoder.{1,3}.*`: the two time-encoder Linears (index 1 or 3).
    TimeEncoder(u8, Param),
    /// A tensor of a residual block: `stage`, level (0 for mid), block (0 or 1), part.
    Res {
        /// UNet stage.
        stage: Stage,
        /// Level within the stage (always 0 for mid).
        level: u8,
        /// Block within the level (0 or 1).
        block: u8,
        /// Which part of the block.
        part: ResPart,
        /// Weight or bias.
        param: Param,
    },
    /// `model.down_modules.{l}.2.conv.*` (Downsample).
    Downsample(u8, Param),
    /// `model.up_modules.{u}.2.conv.*` (Upsample, a transposed convolution).
    Upsample(u8, Param),
    /// `model.final_conv.0.block.0.*`: the final block's convolution.
    FinalBlockConv(Param),
    /// `model.final_conv.0.block.1.*`: the final block's GroupNorm (8 groups).
    FinalBlockNorm(Param),
    /// `model.final_conv.1.*`: the output 1×1 convolution.
    FinalConv(Param),
    /// Quantised blobs: scales of the network input and of the final block's output.
    QuantIo,
    /// Quantised blobs: the Mish lookup table shared by every layer.
    MishTable,
    /// Quantised blobs: `Mish(time_encoder(τ^i))` for the `W` schedule vectors, `[W, dsed]`.
    TimeTable,
    /// Quantised blobs: requantisation of the `[x; skip]` concatenation of up level `u`.
    Concat(u8),
    /// Quantised blobs: activation scales of one residual block.
    ResScales {
        /// UNet stage.
        stage: Stage,
        /// Level within the stage (0 for mid).
        level: u8,
        /// Block within the level.
        block: u8,
    },
    /// A tensor of a layer op that has no variant of its own here: its checkpoint name is
    /// stated beside the op, in `program.rs` (so a new op, an encoder's convolution say, adds
    /// no variant to this file): `{module}.{index}.{part}.{param}` of its [`OpTensors`],
    /// without `.{index}` where `index` is `None` and without `.{part}` where `part` is empty
    /// (`model.obs_encoder.nets.2.conv.weight`). The names sit behind one reference, so the
    /// path (and every error that carries one) stays a few bytes.
    Op {
        /// The names.
        names: &'static OpTensors,
        /// The op's index among its module's, if it has one.
        index: Option<u8>,
        /// Which parameter.
        param: Param,
    },
}

/// The names of an op's tensors in [`TensorPath::Op`]: a `static` beside the op.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct OpTensors {
    /// The module path up to the op's index (`model.obs_encoder.nets`).
    pub module: &'static str,
    /// The part of the op the tensors belong to, after the index (may be empty: `conv`).
    pub part: &'static str,
}

impl TensorPath {
    /// Whether the tensor holds fixed-point `[multiplier, shift]` requantisation pairs.
    pub fn is_requant(&self) -> bool {
        matches!(
            self,
            TensorPath::Concat(_)
                | TensorPath::Downsample(_, Param::Requant)
                | TensorPath::Upsample(_, Param::Requant)
                | TensorPath::Res { param: Param::Requant, .. }
                | TensorPath::Op { param: Param::Requant, .. }
        )
    }
}

impl fmt::Display for Param {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Param::Weight => "weight",
            Param::Bias => "bias",
            Param::Dequant => "dequant",
            Param::Requant => "requant",
            Param::Scales => "scales",
        })
    }
}

impl fmt::Display for TensorPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            TensorPath::Normalizer(p) => {
                let (group, field) = match p {
                    NormParam::ObsScale => ("obs", "scale"),
                    NormParam::ObsOffset => ("obs", "offset"),
                    NormParam::ActionScale => ("action", "scale"),
                    NormParam::ActionOffset => ("action", "offset"),
                };
                write!(f, "normalizer.params_dict.{group}.{field}")
            }
            TensorPath::TimeEncoder(i, p) => write!(f, "model.diffusion_step_encoder.{i}.{p}"),
            TensorPath::Res { stage, level, block, part, param } => {
                match stage {
                    Stage::Down => write!(f, "model.down_modules.{level}.{block}.")?,
                    Stage::Mid => write!(f, "model.mid_modules.{block}.")?,
                    Stage::Up => write!(f, "model.up_modules.{level}.{block}.")?,
                }
                match part {
                    ResPart::Conv(n) => write!(f, "blocks.{n}.block.0.{param}"),
                    ResPart::Norm(n) => write!(f, "blocks.{n}.block.1.{param}"),
                    ResPart::Film => write!(f, "cond_encoder.1.{param}"),
                    ResPart::Residual => write!(f, "residual_conv.{param}"),
                }
            }
            TensorPath::Downsample(l, p) => write!(f, "model.down_modules.{l}.2.conv.{p}"),
            TensorPath::Upsample(u, p) => write!(f, "model.up_modules.{u}.2.conv.{p}"),
            TensorPath::FinalBlockConv(p) => write!(f, "model.final_conv.0.block.0.{p}"),
            TensorPath::FinalBlockNorm(p) => write!(f, "model.final_conv.0.block.1.{p}"),
            TensorPath::FinalConv(p) => write!(f, "model.final_conv.1.{p}"),
            TensorPath::QuantIo => f.write_str("quant.io_scales"),
            TensorPath::MishTable => f.write_str("quant.mish_table"),
            TensorPath::TimeTable => f.write_str("quant.time_table"),
            TensorPath::Concat(u) => write!(f, "model.up_modules.{u}.concat.requant"),
            TensorPath::ResScales { stage, level, block } => match stage {
                Stage::Down => write!(f, "model.down_modules.{level}.{block}.scales"),
                Stage::Mid => write!(f, "model.mid_modules.{block}.scales"),
                Stage::Up => write!(f, "model.up_modules.{level}.{block}.scales"),
            },
            TensorPath::Op { names, index, param } => {
                f.write_str(names.module)?;
                if let Some(i) = index {
                    write!(f, ".{i}")?;
                }
                if !names.part.is_empty() {
                    write!(f, ".{}", names.part)?;
                }
                write!(f, ".{param}")
            }
        }
    }
}

/// An element type a blob tensor can have.
pub trait Element: bytemuck::Pod {
    /// Its [`DType`] code.
    const DTYPE: DType;
}

impl Element for f32 {
    const DTYPE: DType = DType::F32;
}

impl Element for i8 {
    const DTYPE: DType = DType::I8;
}

impl Element for i32 {
    const DTYPE: DType = DType::I32;
}

/// The smallest magnitude a non-zero Mish table entry may have: 2^-60.
pub const MISH_TABLE_FLOOR: f32 = 8.673_617e-19;

#[cfg(test)]
mod tests {
    use std::string::ToString;

    use super::*;

    /// An op's own names (`TensorPath::Op`) read as the checkpoint's, and its fixed-point pairs
    /// get the load-time range check as every other requantisation tensor does.
    #[test]
    fn an_ops_own_tensor_names_read_as_the_checkpoints() {
        static CONV: OpTensors = OpTensors { module: "model.obs_encoder.nets", part: "conv" };
        static NETS: OpTensors = OpTensors { module: "model.obs_encoder.nets", part: "" };
        let path = |names, index, param| TensorPath::Op { names, index, param };
        assert_eq!(path(&CONV, Some(2), Param::Weight).to_string(), "model.obs_encoder.nets.2.conv.weight");
        assert_eq!(path(&NETS, None, Param::Bias).to_string(), "model.obs_encoder.nets.bias");
        assert_eq!(path(&NETS, Some(0), Param::Requant).to_string(), "model.obs_encoder.nets.0.requant");
        assert!(path(&NETS, Some(0), Param::Requant).is_requant());
        assert!(!path(&CONV, Some(0), Param::Weight).is_requant());
        // A path is a few bytes wherever it goes (errors carry one).
        assert!(core::mem::size_of::<TensorPath>() <= 2 * core::mem::size_of::<usize>());
        // The UNet's own variants keep their names.
        assert_eq!(TensorPath::FinalConv(Param::Weight).to_string(), "model.final_conv.1.weight");
    }
}
