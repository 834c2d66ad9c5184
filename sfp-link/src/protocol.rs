//! The messages of the link, defined once for the device and the host.
//!
//! The exchange is strictly request → reply: the host sends one [`Request`] frame and the
//! device answers with exactly one [`Response`] frame, never anything unsolicited. A host
//! therefore always knows which reply belongs to which request, and a lost or corrupted frame
//! shows up as an [`Response::Error`] or a timeout, never as a reply shifted by one.
//!
//! Every variable-length field is a `heapless::Vec` with a documented maximum, so a frame's
//! size is bounded ([`MAX_PAYLOAD`]) and decoding never allocates.

use heapless::Vec;
use serde::{Deserialize, Serialize};
use sfp_core::{ModelConfig, SamplerKind};

/// Version of this protocol, sent in [`BlobInfo`]; bumped on any change to the wire format.
/// Version 3 added camera frames ([`Request::FrameBegin`], [`Request::FrameChunk`], their
/// replies and error codes) and [`BlobInfo::frame_capacity_bytes`]. Version 4: a camera
/// policy's observation takes the frame held for its step ([`ErrorCode::NoFrame`],
/// [`ErrorCode::FrameMismatch`]). Version 5: a frame taken from the device's own camera
/// ([`Request::FrameCapture`], [`ErrorCode::NoCameraSource`]).
pub const PROTOCOL_VERSION: u16 = 5;

/// Most values in one [`Request::Observation`] (`O`; Push-T uses 20).
pub const MAX_OBS_VALUES: usize = 64;
/// Most values in one [`Response::Action`] (`D`).
pub const MAX_ACTION_VALUES: usize = 16;
/// Most noise values in one [`Request::Noise`] frame (a warm-up of `W·D` values larger than
/// this is sent as several frames).
pub const MAX_NOISE_VALUES: usize = 256;
/// Most injected noise values the device queues at once: one warm-up (`W·D`) of the largest
/// supported shape, plus rows sent ahead.
pub const NOISE_QUEUE_VALUES: usize = 512;

/// Largest postcard encoding of any message (checked by the tests): the largest `Noise`
/// request is 1 tag + 2 length + 4·[`MAX_NOISE_VALUES`] bytes.
pub const MAX_PAYLOAD: usize = 1040;

/// Cameras a device tells apart (ids `0..MAX_CAMERAS`); it holds the latest complete frame of
/// each.
pub const MAX_CAMERAS: usize = 4;
/// Most frame bytes in one [`Request::FrameChunk`]: the largest chunk is 1 tag + 1 camera +
/// 5 sequence + 2 length + 1024 bytes = 1033 bytes, within [`MAX_PAYLOAD`].
pub const MAX_CHUNK_BYTES: usize = 1024;

/// How a frame's pixels are stored: row-major, rows top to bottom, no padding between rows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum PixelFormat {
    /// One byte per pixel, 0 black to 255 white (a DCMI's 8-bit monochrome, or the Y byte of
    /// YCbCr).
    Gray8 = 0,
    /// Three bytes per pixel: R, G, B (a uint8 height × width × 3 array, as numpy holds a
    /// camera image).
    Rgb888 = 1,
    /// Two bytes per pixel: one little-endian `u16` with red in bits 15–11, green in 10–5,
    /// blue in 4–0.
    Rgb565 = 2,
}

impl PixelFormat {
    /// The format of a wire code (`FrameInfo::format`), if it is one.
    pub const fn from_code(code: u8) -> Option<Self> {
        match code {
            0 => Some(PixelFormat::Gray8),
            1 => Some(PixelFormat::Rgb888),
            2 => Some(PixelFormat::Rgb565),
            _ => None,
        }
    }

    /// Bytes per pixel.
    pub const fn bytes_per_pixel(self) -> u32 {
        match self {
            PixelFormat::Gray8 => 1,
            PixelFormat::Rgb888 => 3,
            PixelFormat::Rgb565 => 2,
        }
    }
}

/// A camera frame: the fields of [`Request::FrameBegin`] and of the reply
/// [`Response::FrameHeld`] that names the frame the device then holds. (Protocol version 3.)
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FrameInfo {
    /// Which camera (`0..MAX_CAMERAS`).
    pub camera: u8,
    /// The control step the frame belongs to: the `k` of the next observation.
    pub k: u32,
    /// Pixels per row.
    pub width: u16,
    /// Rows.
    pub height: u16,
    /// The [`PixelFormat`] code.
    pub format: u8,
    /// Length of the whole frame in bytes: `width · height · bytes per pixel`.
    pub bytes: u32,
    /// CRC-32/ISO-HDLC (the link's CRC) of the whole frame's bytes.
    pub crc: u32,
}

impl FrameInfo {
    /// The pixel format, if `format` is a known code.
    pub const fn pixel_format(&self) -> Option<PixelFormat> {
        PixelFormat::from_code(self.format)
    }
}

/// Host → device.
///
/// The bounded vectors live inline (there is no allocator on the device), so variants differ
/// in size by design.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(clippy::large_enum_variant)]
pub enum Request {
    /// Start a new episode: the next observation is `k = 0` and triggers the warm-up. Clears
    /// any queued noise and reseeds the device's PRNG. Answered with [`Response::Ready`].
    Reset {
        /// Seed of the device's Gaussian PRNG (used unless noise is injected).
        seed: u64,
    },
    /// The observation of control step `k`. Answered with [`Response::Action`].
    Observation {
        /// Control step: 0 after a reset, then 1, 2, …; anything else is refused.
        k: u32,
        /// The raw (unnormalised) observation of this step, `obs_dim` values; the device keeps
        /// the `n_obs_steps` history itself.
        values: Vec<f32, MAX_OBS_VALUES>,
    },
    /// Noise rows (`D` values each, row-major) appended to the device's injection queue.
    /// Once an episode has received noise, every step takes its noise from the queue and never
    /// from the PRNG (a golden run must not silently fall back). Answered with
    /// [`Response::Queued`].
    Noise {
        /// Whole rows of `D` values.
        rows: Vec<f32, MAX_NOISE_VALUES>,
    },
    /// Ask for the device's resource use. Answered with [`Response::Stats`].
    Stats,
    /// Ask for the per-layer instruction counts of the last control step. Answered with
    /// [`Response::Profile`]. (Protocol version 2.)
    Profile,
    /// Open a camera frame for step `k` (the `k` the next observation carries); its bytes
    /// follow in [`Request::FrameChunk`]s numbered from 0. Releases the frame the device held
    /// for this camera and abandons any frame still open. Answered with
    /// [`Response::FrameAwaiting`] (chunk 0). (Protocol version 3.)
    FrameBegin(FrameInfo),
    /// The next piece of the open frame. Answered with [`Response::FrameAwaiting`] (the next
    /// chunk), or, for the chunk that completes the frame and whose frame CRC matches,
    /// [`Response::FrameHeld`]. (Protocol version 3.)
    FrameChunk {
        /// The open frame's camera.
        camera: u8,
        /// Chunk number: 0 for the first chunk after [`Request::FrameBegin`], then 1, 2, …
        seq: u32,
        /// The frame's next bytes (1 to [`MAX_CHUNK_BYTES`]).
        bytes: Vec<u8, MAX_CHUNK_BYTES>,
    },
    /// Take camera `camera`'s frame for step `k` from the device's own camera (a camera port
    /// writing into the frame buffer; under QEMU the emulator's semihosting camera, a file the
    /// host writes) instead of over the link. Checked as a [`Request::FrameBegin`] and its last
    /// [`Request::FrameChunk`] are: shape, size, room, and the captured bytes' CRC against
    /// `crc` (a host that cannot know the frame sends the CRC of the reply of an earlier
    /// capture; a mismatch is [`ErrorCode::FrameChecksum`] with the computed CRC and leaves no
    /// frame held). Answered with [`Response::FrameHeld`]. (Protocol version 5.) Only a device
    /// built with `camera` knows it (netduinoplus2 has no flash for the decoder: it answers
    /// [`ErrorCode::Decode`], as to any unknown request; it runs no camera policy either).
    #[cfg(feature = "camera")]
    FrameCapture(FrameInfo),
}

/// What the device found in its model partition.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BlobInfo {
    /// [`PROTOCOL_VERSION`] of the device.
    pub protocol_version: u16,
    /// Blob format version.
    pub format_version: u16,
    /// Blob precision code (`sfp_core::blob::Precision`).
    pub precision: u8,
    /// The policy's hyper-parameters.
    pub config: ModelConfig,
    /// Sampler code (`sfp_core::SamplerKind::to_code`: 0 shifted, 1 chunked, 2 DDIM, 3
    /// streaming).
    pub sampler: u8,
    /// Actions executed per plan (chunked, DDIM) or per call (streaming); 0 for the shifted
    /// sampler.
    pub execute: u32,
    /// Euler steps per plan (chunked), DDIM steps per plan (DDIM) or chunks `W / execute`
    /// (streaming); 0 for the shifted sampler.
    pub euler_steps: u32,
    /// Multiply-accumulates of one network evaluation.
    pub macs_per_step: u64,
    /// f32 words of working memory the policy uses.
    pub arena_words: u32,
    /// f32 words of working memory the device has.
    pub arena_capacity_words: u32,
    /// Length of the blob in bytes.
    pub blob_bytes: u32,
    /// The CRC-32 stored at the end of the blob: lets the host check it talks to the same blob.
    pub blob_crc: u32,
    /// Bytes of the device's frame buffer: the working memory the policy leaves free
    /// (`4 · (arena_capacity_words − arena_words)` on a board). The frames every camera holds
    /// and the one being received share it. (Protocol version 3.)
    pub frame_capacity_bytes: u32,
}

/// Stack use of the device, in bytes (painted-stack high-water marks); all 0 where unknown.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct StackUse {
    /// Deepest use since reset, boot (blob check, model build) included: what a part must
    /// reserve.
    pub peak: u32,
    /// Deepest use while serving requests (steps included), measured from a repaint after boot.
    pub serving: u32,
    /// Bytes reserved for the stack.
    pub capacity: u32,
}

impl BlobInfo {
    /// The sampler the device runs.
    pub fn sampler_kind(&self) -> Result<SamplerKind, sfp_core::Error> {
        SamplerKind::from_code(self.sampler, self.execute, self.euler_steps)
    }
}

/// Noise values step `k` of an episode draws ([`SamplerKind::noise_values`]: the whole window
/// when the shifted sampler warms up or a chunk sampler replans, one row for every later
/// shifted step, `1 + 100/h` windows at each streaming call, none between). The device checks
/// its injected queue against this before a step, and the host streams a golden file's noise
/// by it, so both ends agree on the schedule by construction.
pub fn noise_values_for_step(config: &ModelConfig, sampler: SamplerKind, k: u32) -> usize {
    sampler.noise_values(config.window, config.action_dim, k)
}

/// The device's resource use so far.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DeviceStats {
    /// Stack use.
    pub stack: StackUse,
    /// Control steps answered since boot.
    pub steps: u32,
}

/// Device → host.
///
/// As for [`Request`], the bounded vectors live inline, so variants differ in size by design.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[allow(clippy::large_enum_variant)]
pub enum Response {
    /// The reply to [`Request::Reset`]: the policy is loaded and the episode starts.
    Ready(BlobInfo),
    /// The reply to [`Request::Noise`].
    Queued {
        /// Noise values now waiting in the queue.
        values: u32,
    },
    /// The reply to [`Request::Observation`]: the action to execute now.
    Action {
        /// The step this answers.
        k: u32,
        /// The raw action, `D` values.
        values: Vec<f32, MAX_ACTION_VALUES>,
        /// Network evaluations this step ran: for the shifted sampler `W` for the warm-up
        /// (`k = 0`), then 1.
        evaluations: u32,
        /// Instructions the step took on the device (SysTick under QEMU `-icount shift=0`;
        /// core cycles on a board), policy work only, not the link. 0 where not measured.
        instructions: u64,
    },
    /// The reply to [`Request::Stats`].
    Stats(DeviceStats),
    /// The request could not be served; the device state is as before it.
    Error {
        /// What went wrong.
        code: ErrorCode,
        /// A number that narrows it down (see each code).
        detail: u32,
    },
    /// The reply to [`Request::Profile`]: instructions each layer of the program took in the
    /// last control step (summed over its network evaluations), in program order; the rest of
    /// the step (input checks, the window update) is the step's count minus their sum. Empty
    /// before the first step. (Protocol version 2.)
    Profile {
        /// Instructions per layer.
        layers: Vec<u64, { sfp_core::program::MAX_LAYERS }>,
    },
    /// The reply to [`Request::FrameBegin`] and to every chunk but the last: the open frame
    /// waits for chunk `seq`. (Protocol version 3.)
    FrameAwaiting {
        /// The open frame's camera.
        camera: u8,
        /// The chunk number the device expects next.
        seq: u32,
        /// Bytes of the frame still to come.
        remaining: u32,
    },
    /// The reply to the chunk that completed a frame whose CRC matched: the frame the device
    /// now holds for its camera (until the next [`Request::FrameBegin`] for that camera or a
    /// [`Request::Reset`]). (Protocol version 3.)
    FrameHeld(FrameInfo),
}

/// Why a request failed. The device keeps serving after every one of these.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ErrorCode {
    /// The frame was longer than the receive buffer; it was discarded up to its delimiter.
    /// `detail`: the buffer size in bytes.
    Oversized,
    /// The frame was not valid COBS.
    Framing,
    /// The frame's CRC-32 did not match. `detail`: the CRC computed over the bytes received.
    Checksum,
    /// The frame was intact but not a valid [`Request`] (unknown tag, too many values, bytes
    /// left over).
    Decode,
    /// No valid model: the model partition holds no loadable blob (every request gets this).
    /// `detail`: the [`ModelFault`] code.
    NoModel,
    /// An observation or noise request came before the first [`Request::Reset`].
    NotReset,
    /// An observation's `k` is not the next step. `detail`: the `k` expected.
    OutOfOrder,
    /// An observation has the wrong number of values. `detail`: the number expected (`O`).
    ObservationLength,
    /// An observation value is NaN or infinite; the step was not taken. `detail`: its index.
    NonFiniteObservation,
    /// A noise request does not hold whole rows of `D`. `detail`: `D`.
    NoiseShape,
    /// The noise would overflow the queue. `detail`: values the queue still has room for.
    NoiseOverflow,
    /// The episode uses injected noise and the queue has too few values for this step.
    /// `detail`: values this step needs.
    NoiseExhausted,
    /// The runtime refused the step for another reason. `detail`: a [`ModelFault`] code.
    Runtime,
    /// An observation value normalises beyond the runtime's limit; the step was not taken.
    /// `detail`: its index. (Protocol version 2.)
    ObservationOutOfRange,
    /// A noise value (injected or drawn) is NaN, infinite or out of range; the step was not
    /// taken. `detail`: its index among the step's noise values. (Protocol version 2.)
    NoiseOutOfRange,
    /// The network produced a non-finite value; the step was refused and the next one warms
    /// up again. (Protocol version 2.)
    NonFiniteOutput,
    /// A frame names a camera the device does not have, or a chunk a camera other than the
    /// open frame's. `detail`: [`MAX_CAMERAS`] (a `FrameBegin`), or the open frame's camera (a
    /// `FrameChunk`). (Protocol version 3.)
    FrameCamera,
    /// A frame's pixel format code is none of [`PixelFormat`]'s. `detail`: the code.
    /// (Protocol version 3.)
    FrameFormat,
    /// A frame's `bytes` is not `width · height · bytes per pixel`, or that is 0. `detail`:
    /// the product (saturated at `u32::MAX`). (Protocol version 3.)
    FrameShape,
    /// A frame is larger than the frame buffer has room for. `detail`: the bytes it has for
    /// this frame (the frame buffer less the frames other cameras hold). (Protocol version 3.)
    FrameTooLarge,
    /// A chunk came with no frame open. (Protocol version 3.)
    NoFrameOpen,
    /// A chunk's sequence number is not the next one (a chunk missing, repeated or out of
    /// order). `detail`: the sequence number expected. (Protocol version 3.)
    FrameSequence,
    /// A chunk is empty or runs past the frame's declared `bytes`. `detail`: the bytes the
    /// frame still expects. (Protocol version 3.)
    FrameChunkSize,
    /// The completed frame's CRC-32 does not match its `FrameBegin`'s. `detail`: the CRC
    /// computed over the bytes received. (Protocol version 3.)
    FrameChecksum,
    /// A camera policy's observation of step `k` came with no frame of camera 0 held for
    /// `k`. `detail`: `k`. The step was not taken. (Protocol version 4.)
    NoFrame,
    /// The frame held for the step is not the policy's camera frame (`obs_encoder`'s width,
    /// height and channels: `Gray8` for 1, `Rgb888` for 3). `detail`: the bytes the policy's
    /// frame has. The step was not taken. (Protocol version 4.)
    FrameMismatch,
    /// A [`Request::FrameCapture`] on a device without a camera of its own (or a camera that
    /// delivered nothing). `detail`: the camera. Nothing is held. (Protocol version 5.)
    NoCameraSource,
}

/// Why the model partition could not be loaded (the `detail` of [`ErrorCode::NoModel`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ModelFault {
    /// The partition does not start with a blob prefix (magic `SFPB`).
    BadMagic = 1,
    /// Unsupported blob format version.
    Version = 2,
    /// The blob's stated length is beyond the partition (or below the minimum).
    Length = 3,
    /// The blob's CRC-32 does not match: it is corrupted or only partly flashed.
    Checksum = 4,
    /// Header, config or tensor table could not be used.
    Malformed = 5,
    /// The blob's numeric format is not one this firmware runs.
    Precision = 6,
    /// The policy needs more working memory than the device has.
    ArenaTooSmall = 7,
    /// The blob does not start on a 4-byte boundary.
    Misaligned = 8,
    /// Observation or action dimension above the protocol maxima.
    Dimensions = 9,
    /// Any other runtime error.
    Other = 10,
}

impl ModelFault {
    /// Classifies a runtime error.
    pub fn of(error: &sfp_core::Error) -> Self {
        use sfp_core::Error as E;
        match error {
            E::BadMagic { .. } => ModelFault::BadMagic,
            E::UnsupportedVersion { .. } => ModelFault::Version,
            E::Truncated { .. } => ModelFault::Length,
            E::ChecksumMismatch { .. } => ModelFault::Checksum,
            E::UnsupportedPrecision { .. } => ModelFault::Precision,
            E::ArenaTooSmall { .. } => ModelFault::ArenaTooSmall,
            E::Misaligned => ModelFault::Misaligned,
            E::MalformedHeader
            | E::Config(_)
            | E::MissingTensor { .. }
            | E::TensorShape { .. }
            | E::TensorDtype { .. }
            | E::TensorBounds { .. }
            | E::UnexpectedTensors { .. }
            | E::ArenaMismatch { .. }
            | E::ReservedField { .. }
            | E::HeaderLength { .. }
            | E::TensorLayout { .. }
            | E::TensorRank { .. }
            | E::UnusedDims { .. }
            | E::NonZeroPadding { .. }
            | E::DataLength { .. }
            | E::UnusedSamplerField { .. }
            | E::NonFiniteTensor { .. }
            | E::DegenerateTensor { .. } => ModelFault::Malformed,
            _ => ModelFault::Other,
        }
    }

    /// Decodes a `detail` value, if it is a known fault.
    pub fn from_code(code: u32) -> Option<Self> {
        use ModelFault::*;
        [BadMagic, Version, Length, Checksum, Malformed, Precision, ArenaTooSmall, Misaligned, Dimensions, Other]
            .into_iter()
            .find(|f| *f as u32 == code)
    }
}
