//! The one error type of `sfp-core`. Every variant names what is wrong, so a bad blob or a
//! bad input is reported, never a panic.

use core::fmt;

use crate::tensor::{Shape, TensorPath};

/// The largest observation limit a blob may state, and the one version-1 blobs run with
/// (re-exported as `normalizer::OBSERVATION_LIMIT`; a blob's own limit is in its header,
/// `normalizer::DEFAULT_OBS_LIMIT` when the bundle states none): ±10 000 is four orders of
/// magnitude past anything the policy has seen and keeps every sum the FiLM Linears form far
/// from f32 overflow. See `docs/reliability.md`.
pub const OBSERVATION_LIMIT: f32 = 1.0e4;

/// Largest magnitude a noise value may have; a step that draws anything beyond it (or NaN or
/// infinity) is refused ([`Error::NoiseOutOfRange`]). A standard normal exceeds 64 with
/// probability below 1e-890; [`crate::GaussianNoise`] never exceeds 5.8. Re-exported as `noise::NOISE_LIMIT`.
pub const NOISE_LIMIT: f32 = 64.0;

/// A configuration that breaks docs/spec.md §4 "Valid shapes" or this runtime's maxima.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ConfigError {
    /// `down_dims` is empty or longer than [`crate::MAX_LEVELS`].
    Levels {
        /// Number of levels given.
        found: u32,
        /// The most levels this runtime supports ([`crate::MAX_LEVELS`]).
        max: u32,
    },
    /// A size field is zero or above its maximum.
    OutOfRange {
        /// The config field.
        field: &'static str,
        /// Its value.
        value: u32,
        /// The largest accepted value.
        max: u32,
    },
    /// A `down_dims` entry is zero or too large.
    Channels {
        /// Level index.
        level: u32,
        /// Its channel count.
        channels: u32,
        /// The largest accepted count ([`crate::config::MAX_DIM`]).
        max: u32,
    },
    /// A group count does not divide a channel count.
    GroupsDivide {
        /// GroupNorm groups.
        groups: u32,
        /// Channels it must divide.
        channels: u32,
    },
    /// `window` is not divisible by `2^(levels-1)`.
    WindowNotDivisible {
        /// Window size.
        window: u32,
        /// Number of UNet levels.
        levels: u32,
    },
    /// `kernel_size` is even.
    EvenKernel {
        /// The kernel size.
        kernel_size: u32,
    },
    /// `diffusion_step_embed_dim` is odd or below 4.
    EmbedDim {
        /// The embedding size.
        dim: u32,
    },
    /// `time_embed_scale` is NaN or infinite.
    TimeScale,
    /// A field of the observation encoder (`obs_encoder`) breaks a rule of docs/encoder.md.
    EncoderField {
        /// The field (`crop_height`, `conv.stride`, `features + state_dim`, …).
        field: &'static str,
        /// Its value.
        value: u32,
        /// The rule it breaks.
        rule: EncoderRule,
    },
    /// The streaming sampler's `window / execute` chunks do not divide the 100 DDPM steps, so
    /// its schedule would not repeat from call to call.
    StreamingChunks {
        /// Window size.
        window: u32,
        /// Actions executed per call.
        execute: u32,
    },
}

/// What an observation-encoder field must be ([`ConfigError::EncoderField`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum EncoderRule {
    /// Within `[lo, hi]`.
    Between(u32, u32),
    /// At most this.
    AtMost(u32),
    /// Odd and at most this.
    OddAtMost(u32),
    /// Equal to this.
    Equals(u32),
    /// Entries past the count must be zero.
    UnusedEntries,
}

impl fmt::Display for EncoderRule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EncoderRule::Between(lo, hi) => write!(f, "must be {lo} to {hi}"),
            EncoderRule::AtMost(max) => write!(f, "must be at most {max}"),
            EncoderRule::OddAtMost(max) => write!(f, "must be odd and at most {max}"),
            EncoderRule::Equals(v) => write!(f, "must equal {v}"),
            EncoderRule::UnusedEntries => f.write_str("leaves non-zero entries past the count"),
        }
    }
}

/// Which caller-supplied buffer has the wrong length.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[allow(missing_docs)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Buffer {
    Sample,
    Timestep,
    GlobalCond,
    Velocity,
    Observation,
    Action,
    Scratch,
    /// A camera frame (`channels · height · width` bytes).
    Frame,
    /// The observation encoder's output (`features` values).
    Features,
}

/// Everything that can go wrong in `sfp-core`.
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Error {
    /// The blob ends before `needed` bytes (it has `available`).
    Truncated {
        /// Bytes the blob needs.
        needed: u32,
        /// Bytes present.
        available: u32,
    },
    /// The blob does not start with the `SFPB` magic.
    BadMagic {
        /// The first four bytes found.
        found: [u8; 4],
    },
    /// The blob's format version is not one this runtime reads.
    UnsupportedVersion {
        /// Version in the blob.
        found: u16,
        /// Version this runtime reads.
        supported: u16,
    },
    /// The CRC-32 over the blob does not match the stored one: the blob is corrupted.
    ChecksumMismatch {
        /// CRC stored in the blob.
        stored: u32,
        /// CRC computed over the bytes.
        computed: u32,
    },
    /// The postcard header could not be decoded.
    MalformedHeader,
    /// The blob's bytes do not start on a 4-byte boundary, so f32 weights cannot be borrowed.
    Misaligned,
    /// The blob's numeric format (f32, int8, …) is not one this runtime runs.
    UnsupportedPrecision {
        /// The precision code in the header.
        code: u8,
    },
    /// The configuration is invalid.
    Config(ConfigError),
    /// The tensor table ends before this tensor.
    MissingTensor {
        /// The tensor expected next.
        path: TensorPath,
    },
    /// A tensor has the wrong shape.
    TensorShape {
        /// The tensor.
        path: TensorPath,
        /// Shape the architecture needs.
        expected: Shape,
        /// Shape found.
        found: Shape,
    },
    /// A tensor has an element type the runtime cannot use there.
    TensorDtype {
        /// The tensor.
        path: TensorPath,
        /// Element-type code found.
        code: u8,
    },
    /// A tensor's bytes lie outside the blob's data section, or are misaligned.
    TensorBounds {
        /// The tensor.
        path: TensorPath,
    },
    /// The tensor table holds more entries than the architecture uses.
    UnexpectedTensors {
        /// Entries left over.
        count: u32,
    },
    /// The blob header's working-memory figure disagrees with its config.
    ArenaMismatch {
        /// Words the header states.
        stated: u32,
        /// Words the config needs.
        needed: u32,
    },
    /// The working memory handed to the runtime is too small.
    ArenaTooSmall {
        /// f32 words needed.
        needed: u32,
        /// f32 words given.
        available: u32,
    },
    /// A caller buffer has the wrong length.
    BufferLength {
        /// Which buffer.
        buffer: Buffer,
        /// Length needed.
        expected: u32,
        /// Length given.
        found: u32,
    },
    /// An observation value is NaN or infinite; the step was not taken.
    NonFiniteObservation {
        /// Index of the offending value within the observation.
        index: u32,
    },
    /// An injected noise stream has no rows left.
    NoiseExhausted,
    /// A quantisation parameter (scale, multiplier, shift) is out of its valid range.
    QuantParam {
        /// The tensor holding it.
        path: TensorPath,
    },
    /// A quantised blob can only evaluate the time vectors its sampler uses, and this is not one.
    UnscheduledTime,
    /// The blob's sampler code is not one this runtime implements.
    UnsupportedSampler {
        /// The sampler code in the header.
        code: u8,
    },
    /// The blob prefix's reserved field is not zero (a newer or corrupted writer).
    ReservedField {
        /// The value found.
        found: u16,
    },
    /// The header length field disagrees with the header and tensor table it frames.
    HeaderLength {
        /// Bytes the prefix states.
        stated: u32,
        /// Bytes the header and `tensor_count` entries take.
        decoded: u32,
    },
    /// A tensor-table entry is misaligned, outside the data section, or overlaps the entry
    /// before it.
    TensorLayout {
        /// Position of the entry in the table.
        index: u32,
    },
    /// A tensor-table entry's rank is not 1, 2 or 3.
    TensorRank {
        /// Position of the entry in the table.
        index: u32,
        /// The rank it states.
        rank: u8,
    },
    /// A tensor-table entry sets a dimension beyond its rank to something other than 1.
    UnusedDims {
        /// Position of the entry in the table.
        index: u32,
    },
    /// A padding byte of the blob (after the table, between tensors or after the last one) is
    /// not zero.
    NonZeroPadding {
        /// Offset of the first non-zero padding byte from the start of the blob.
        offset: u32,
    },
    /// The data section does not end at the 16-byte boundary after its last tensor.
    DataLength {
        /// Bytes the data section has.
        found: u32,
        /// Bytes the tensor table lays out.
        expected: u32,
    },
    /// A header field that belongs to another sampler is set.
    UnusedSamplerField {
        /// The field.
        field: &'static str,
    },
    /// A stored f32 value is NaN or infinite.
    NonFiniteTensor {
        /// The tensor.
        path: TensorPath,
        /// Index of the first bad value.
        index: u32,
    },
    /// A stored value makes the policy degenerate (e.g. a zero action scale, whose inverse the
    /// runtime would take).
    DegenerateTensor {
        /// The tensor.
        path: TensorPath,
        /// Index of the first bad value.
        index: u32,
    },
    /// A normalised observation value is non-finite or beyond the blob's observation limit
    /// (training data spans ±1); the step was not taken.
    ObservationOutOfRange {
        /// Index of the offending value within the observation.
        index: u32,
        /// The value it normalises to.
        value: f32,
        /// The blob's limit.
        limit: f32,
    },
    /// The blob is a camera policy's (format version 3) and this runtime was built without
    /// the `camera` feature.
    CameraNotBuilt,
    /// A camera policy was stepped with a state vector alone, or a state policy with a frame:
    /// the observation does not match the blob's `obs_encoder`.
    ObservationKind {
        /// Whether the blob's policy takes a frame with each observation.
        needs_frame: bool,
    },
    /// A blob states an observation limit that is not finite, below 1 or above
    /// [`OBSERVATION_LIMIT`].
    ObservationLimit {
        /// The limit stated.
        found: f32,
    },
    /// A noise value is NaN, infinite or beyond [`NOISE_LIMIT`]; the step was
    /// not taken.
    NoiseOutOfRange {
        /// Index of the offending value within the values drawn for the step.
        index: u32,
    },
    /// The network produced a non-finite velocity or action (a last line of defence: it does
    /// not happen for blobs `sfp-export` writes). The step is refused and the policy restarts
    /// its window: the next step warms up again.
    NonFiniteOutput,
    /// An f32 model was evaluated on a backend that reads its weights in another order (a
    /// packed model on the plain kernels, or the reverse).
    WeightLayout {
        /// The model's layout.
        model: crate::tensor::WeightLayout,
        /// The layout the backend reads.
        kernels: crate::tensor::WeightLayout,
    },
}

impl From<ConfigError> for Error {
    fn from(e: ConfigError) -> Self {
        Error::Config(e)
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ConfigError::Levels { found, max } => write!(f, "down_dims has {found} levels; 1 to {max} are supported"),
            ConfigError::OutOfRange { field, value, max } => {
                write!(f, "{field} = {value} is outside 1..={max}")
            }
            ConfigError::Channels { level, channels, max } => {
                write!(f, "down_dims[{level}] = {channels} is outside 1..={max}")
            }
            ConfigError::GroupsDivide { groups, channels } => {
                write!(f, "{groups} GroupNorm groups do not divide {channels} channels")
            }
            ConfigError::WindowNotDivisible { window, levels } => write!(
                f,
                "window {window} is not divisible by 2^(levels-1) = {} for {levels} levels",
                1u32 << (levels.clamp(1, 31) - 1)
            ),
            ConfigError::EvenKernel { kernel_size } => write!(f, "kernel_size {kernel_size} is even; it must be odd"),
            ConfigError::EmbedDim { dim } => {
                write!(f, "diffusion_step_embed_dim {dim} must be even and at least 4")
            }
            ConfigError::TimeScale => f.write_str("time_embed_scale is not finite"),
            ConfigError::EncoderField { field, value, rule } => write!(f, "obs_encoder.{field} = {value} {rule}"),
            ConfigError::StreamingChunks { window, execute } => write!(
                f,
                "the streaming sampler's window / execute = {window} / {execute} chunks must divide 100 DDPM steps"
            ),
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Error::Truncated { needed, available } => {
                write!(f, "blob truncated: needs {needed} bytes, has {available}")
            }
            Error::BadMagic { found } => write!(f, "not an sfp blob: magic is {found:02x?}, expected \"SFPB\""),
            Error::UnsupportedVersion { found, supported } => {
                write!(
                    f,
                    "blob format version {found} is not supported (this runtime reads versions {} to {supported})",
                    crate::blob::LEGACY_VERSION
                )
            }
            Error::ChecksumMismatch { stored, computed } => {
                write!(f, "blob corrupted: CRC-32 is {computed:#010x}, header says {stored:#010x}")
            }
            Error::MalformedHeader => f.write_str("blob header could not be decoded"),
            Error::Misaligned => f.write_str("blob bytes must start on a 4-byte boundary"),
            Error::UnsupportedPrecision { code } => write!(f, "blob precision code {code} is not supported"),
            Error::Config(e) => write!(f, "invalid config: {e}"),
            Error::MissingTensor { path } => write!(f, "missing tensor {path}"),
            Error::TensorShape { path, expected, found } => {
                write!(f, "tensor {path} has shape {found}, expected {expected}")
            }
            Error::TensorDtype { path, code } => write!(f, "tensor {path} has unsupported element type code {code}"),
            Error::TensorBounds { path } => write!(f, "tensor {path} lies outside the blob's data or is misaligned"),
            Error::UnexpectedTensors { count } => write!(f, "blob has {count} tensors the architecture does not use"),
            Error::ArenaMismatch { stated, needed } => {
                write!(f, "blob header states {stated} words of working memory but its config needs {needed}")
            }
            Error::ArenaTooSmall { needed, available } => {
                write!(f, "working memory too small: needs {needed} f32 words, got {available}")
            }
            Error::BufferLength { buffer, expected, found } => {
                write!(f, "{buffer:?} buffer has length {found}, expected {expected}")
            }
            Error::NonFiniteObservation { index } => {
                write!(f, "observation value {index} is NaN or infinite; step rejected")
            }
            Error::NoiseExhausted => f.write_str("the injected noise stream has no rows left"),
            Error::QuantParam { path } => write!(f, "quantisation parameter out of range in {path}"),
            Error::UnscheduledTime => f.write_str(
                "a quantised blob evaluates only its sampler's time vectors (tau^0 … tau^(W-1) for the shifted sampler); this one is not among them",
            ),
            Error::UnsupportedSampler { code } => write!(f, "blob sampler code {code} is not supported"),
            Error::ReservedField { found } => write!(f, "blob reserved field is {found:#06x}, must be 0"),
            Error::HeaderLength { stated, decoded } => {
                write!(f, "blob header length is {stated} bytes but the header and tensor table take {decoded}")
            }
            Error::TensorLayout { index } => write!(
                f,
                "tensor table entry {index} is misaligned, outside the data section or overlaps the one before"
            ),
            Error::TensorRank { index, rank } => {
                write!(f, "tensor table entry {index} has rank {rank}; 1 to 3 are valid")
            }
            Error::UnusedDims { index } => {
                write!(f, "tensor table entry {index} sets dimensions beyond its rank; they must be 1")
            }
            Error::NonZeroPadding { offset } => write!(f, "blob byte {offset} is padding and must be 0"),
            Error::DataLength { found, expected } => write!(
                f,
                "the blob's data section has {found} bytes but its tensor table lays out {expected}"
            ),
            Error::UnusedSamplerField { field } => {
                write!(f, "blob header field {field} does not apply to its sampler and must be 0")
            }
            Error::NonFiniteTensor { path, index } => write!(f, "tensor {path} value {index} is NaN or infinite"),
            Error::DegenerateTensor { path, index } => {
                write!(f, "tensor {path} value {index} makes the policy degenerate (e.g. a zero scale)")
            }
            Error::ObservationOutOfRange { index, value, limit } => write!(
                f,
                "observation value {index} normalises to {value}, outside ±{limit} (the training data spans ±1: a sensor in the wrong unit or far outside the demonstrations?); step rejected"
            ),
            Error::ObservationLimit { found } => write!(
                f,
                "blob states an observation limit of {found}; 1 to {} are valid",
                OBSERVATION_LIMIT
            ),
            Error::NoiseOutOfRange { index } => {
                write!(f, "noise value {index} is NaN, infinite or beyond ±{}; step rejected", NOISE_LIMIT)
            }
            Error::NonFiniteOutput => {
                f.write_str("the network produced a non-finite velocity or action; the policy restarts its window")
            }
            Error::WeightLayout { model, kernels } => {
                write!(f, "the model's weights are in {model:?} order but the kernels read {kernels:?}")
            }
            Error::CameraNotBuilt => {
                f.write_str("the blob is a camera policy's and this runtime was built without camera policies")
            }
            Error::ObservationKind { needs_frame: true } => {
                f.write_str("this policy sees through a camera: each observation needs a frame and a state vector")
            }
            Error::ObservationKind { needs_frame: false } => {
                f.write_str("this policy has no observation encoder: it takes a state vector, not a frame")
            }
        }
    }
}

impl core::error::Error for Error {}
impl core::error::Error for ConfigError {}
