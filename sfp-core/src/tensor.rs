//! Tensor identities and shapes: every weight of the network has a [`TensorPath`] whose
//! `Display` is its docs/spec.md §5 checkpoint name, so errors on the device and in the exporter
//! name the same tensor the same way.

use core::fmt;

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
    /// The weight shape of a convolution: `[cout, cin, k]`, or PyTorch's `[cin, cout, k]` for a
    /// transposed one.
    pub fn conv_weight(s: &crate::ops::Conv1dShape, transposed: bool) -> Self {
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
        }
    }
}

/// An element type a blob tensor can have.
pub trait Element: bytemuck::Pod {
    /// Its [`crate::blob::DType`] code.
    const DTYPE: crate::blob::DType;
}

impl Element for f32 {
    const DTYPE: crate::blob::DType = crate::blob::DType::F32;
}

impl Element for i8 {
    const DTYPE: crate::blob::DType = crate::blob::DType::I8;
}

impl Element for i32 {
    const DTYPE: crate::blob::DType = crate::blob::DType::I32;
}

/// Supplies the weights of a network in program order; implemented by the blob reader
/// (borrowing from flash) and by the exporter (borrowing from a checkpoint).
pub trait TensorSource<'a> {
    /// Returns the tensor at `path`, which must have `shape` and element type `T`.
    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> Result<&'a [T], crate::Error>;
}

impl<'a, S: TensorSource<'a> + ?Sized> TensorSource<'a> for &mut S {
    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> Result<&'a [T], crate::Error> {
        (**self).take(path, shape)
    }
}

/// The smallest magnitude a non-zero Mish table entry may have: 2^-60.
pub const MISH_TABLE_FLOOR: f32 = 8.673_617e-19;

/// Passes tensors through from `S` with the value checks of loading a blob: no f32 tensor may
/// hold a NaN or an infinity ([`crate::Error::NonFiniteTensor`], naming it), every
/// fixed-point requantisation pair must be in range and every non-zero Mish table entry at
/// least [`MISH_TABLE_FLOOR`] in magnitude ([`crate::Error::QuantParam`]). Every
/// model's tensors pass through it once, when it is loaded; the formats' binders only check
/// shapes, so binding again at every evaluation costs nothing more.
pub struct LoadChecks<S>(pub S);

impl<'a, S: TensorSource<'a>> TensorSource<'a> for LoadChecks<S> {
    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> Result<&'a [T], crate::Error> {
        let values = self.0.take::<T>(path, shape)?;
        match T::DTYPE {
            crate::blob::DType::F32 => {
                let floats: &[f32] = bytemuck::cast_slice(values);
                if let Some(index) = floats.iter().position(|v| !v.is_finite()) {
                    return Err(crate::Error::NonFiniteTensor { path, index: index as u32 });
                }
                // Mish on the table's range is 0 only at 0 and above 10^-6 in magnitude
                // elsewhere; the Helium kernels' bit-exactness relies on no entry lying
                // between 0 and 2^-60 (they flush subnormals: `helium_elementwise`).
                if path == TensorPath::MishTable && floats.iter().any(|v| *v != 0.0 && v.abs() < MISH_TABLE_FLOOR) {
                    return Err(crate::Error::QuantParam { path });
                }
            }
            crate::blob::DType::I32 if path.is_requant() => {
                let pairs: &[i32] = bytemuck::cast_slice(values);
                let (m, s) = (0..=crate::quant::MAX_MULTIPLIER, 1..=crate::quant::MAX_SHIFT);
                if !pairs.chunks_exact(2).all(|p| m.contains(&p[0]) && s.contains(&p[1])) {
                    return Err(crate::Error::QuantParam { path });
                }
            }
            _ => {}
        }
        Ok(values)
    }
}

/// The tensors of a checked blob's data section, taken in order: each starts at the next
/// 16-byte boundary after the one before, as the writer lays them out and the loader verified
/// (`Blob::parse` refuses any other layout). So a tensor's place follows from the shapes alone:
/// binding a layer at evaluation time needs no table.
#[derive(Clone, Copy, Debug)]
pub struct Sequential<'a> {
    data: &'a [u8],
    at: usize,
}

impl<'a> Sequential<'a> {
    /// Tensors from `at` bytes into `data` (a data section).
    pub fn new(data: &'a [u8], at: usize) -> Self {
        Self { data, at }
    }

    /// Where the next tensor starts.
    pub fn position(&self) -> usize {
        self.at.next_multiple_of(crate::blob::DATA_ALIGN)
    }
}

impl<'a> TensorSource<'a> for Sequential<'a> {
    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> Result<&'a [T], crate::Error> {
        let start = self.position();
        let len = shape.numel().checked_mul(core::mem::size_of::<T>()).ok_or(crate::Error::TensorBounds { path })?;
        let end = start.checked_add(len).ok_or(crate::Error::TensorBounds { path })?;
        let bytes = self.data.get(start..end).ok_or(crate::Error::TensorBounds { path })?;
        self.at = end;
        bytemuck::try_cast_slice(bytes).map_err(|_| crate::Error::Misaligned)
    }
}
