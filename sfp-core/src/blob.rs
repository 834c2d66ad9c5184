//! Blob format v3 (and v2 and v1, read as before): the policy as it sits in flash. See
//! `docs/blob-format.md`.
//!
//! ```text
//! offset 0   magic "SFPB"
//!        4   format version, u16 LE (3 with an observation encoder, else 2; 1 is still read)
//!        6   reserved, u16 LE (0)
//!        8   total length in bytes incl. the CRC, u32 LE
//!       12   header length in bytes, u32 LE
//!       16   postcard: BlobHeader, (v3) EncoderConfig, then `tensor_count` × TensorEntry
//!            zero padding to a 16-byte boundary
//!            data section: tensors, each at a 16-byte-aligned offset within it
//! total-4    CRC-32 (ISO-HDLC, as zlib) of bytes [0, total-4), u32 LE
//! ```
//! The fixed prefix is read before any postcard decoding, so a newer blob is reported as an
//! unsupported version rather than as a garbled header. Tensor bytes live outside postcard
//! because postcard's byte strings carry no alignment; here every f32 tensor is 4-aligned
//! when the blob is, so weights are borrowed from flash as `&[f32]` without a copy.

use serde::{Deserialize, Serialize};

// The element types and the alignment are facts of a tensor, kept in `tensor.rs` (which the
// blob's reader builds on) and re-exported here, where the format documents them.
use crate::source::TensorSource;
pub use crate::tensor::{DType, DATA_ALIGN};
use crate::tensor::{Element, Shape, TensorPath};
use crate::{Error, ModelConfig};

/// First four bytes of every blob.
pub const MAGIC: [u8; 4] = *b"SFPB";
/// The newest format version: it reads this one, [`STATE_VERSION`] and [`LEGACY_VERSION`].
/// Version 3 is version 2 with the observation encoder's [`crate::EncoderConfig`] after the
/// header; the writer uses it only for camera policies ([`version_for`]).
pub const FORMAT_VERSION: u16 = 3;
/// Version 2: the header with `obs_limit`, no observation encoder. What a state-vector
/// policy is still written as, byte for byte as before version 3 existed.
pub const STATE_VERSION: u16 = 2;
/// Version 1: the header without `obs_limit`; such a blob runs with the legacy limit
/// [`crate::normalizer::OBSERVATION_LIMIT`], as it did before version 2 existed.
pub const LEGACY_VERSION: u16 = 1;
/// The version a writer gives a blob of `config`: [`FORMAT_VERSION`] for a camera policy
/// (its encoder config follows the header), [`STATE_VERSION`] otherwise.
pub fn version_for(config: &ModelConfig) -> u16 {
    if config.encoder.is_some() {
        FORMAT_VERSION
    } else {
        STATE_VERSION
    }
}

/// A version-3 header's encoder config, after the header, into its config.
#[cfg(feature = "camera")]
fn with_encoder(mut header: BlobHeader, after: &[u8]) -> Result<(BlobHeader, &[u8]), Error> {
    let (encoder, rest) =
        postcard::take_from_bytes::<crate::EncoderConfig>(after).map_err(|_| Error::MalformedHeader)?;
    header.config.encoder = Some(encoder);
    Ok((header, rest))
}

/// Built without camera policies: a version-3 blob is refused by name.
#[cfg(not(feature = "camera"))]
fn with_encoder(_: BlobHeader, _: &[u8]) -> Result<(BlobHeader, &[u8]), Error> {
    Err(Error::CameraNotBuilt)
}

/// Bytes of the fixed prefix before the postcard header.
pub const PREFIX_LEN: usize = 16;
/// The CRC used over the blob and the serial link's frames (CRC-32/ISO-HDLC, as zlib computes
/// it). A `static`, so its lookup table exists once in flash.
pub static CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// Numeric format of a blob's network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Precision {
    /// f32 weights and activations.
    F32 = 0,
    /// int8 weights, int16 activations (TFLite Micro's "16x8").
    Int8x16 = 1,
    /// int8 weights, int8 activations.
    Int8x8 = 2,
}

impl Precision {
    /// Decodes a precision code; unknown codes are a typed error, so a format this runtime
    /// does not implement is refused by name, not garbled.
    pub fn from_code(code: u8) -> Result<Self, Error> {
        match code {
            0 => Ok(Precision::F32),
            1 => Ok(Precision::Int8x16),
            2 => Ok(Precision::Int8x8),
            _ => Err(Error::UnsupportedPrecision { code }),
        }
    }

    /// Every precision the blob format defines.
    pub const ALL: [Precision; 3] = [Precision::F32, Precision::Int8x16, Precision::Int8x8];

    /// Whether this build of sfp-core runs blobs of this precision (f32 needs the `f32`
    /// feature; the int8 formats are always built in).
    pub const fn built_in(self) -> bool {
        match self {
            Precision::F32 => cfg!(feature = "f32"),
            Precision::Int8x16 | Precision::Int8x8 => true,
        }
    }

    /// Short name for reports (`f32`, `int8x16`, `int8x8`).
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Int8x16 => "int8x16",
            Precision::Int8x8 => "int8x8",
        }
    }
}

/// The postcard-encoded header that follows the fixed prefix.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BlobHeader {
    /// [`Precision`] code.
    pub precision: u8,
    /// [`crate::SamplerKind`] code (0 shifted, 1 chunked).
    pub sampler: u8,
    /// Chunked sampler: actions executed per chunk (0 for the shifted sampler).
    pub execute: u32,
    /// Chunked sampler: Euler steps per chunk (0 for the shifted sampler).
    pub euler_steps: u32,
    /// The policy's hyper-parameters.
    pub config: ModelConfig,
    /// f32 words of working memory a [`crate::Policy`] over this blob needs.
    pub arena_words: u32,
    /// Number of [`TensorEntry`] records after the header.
    pub tensor_count: u32,
    /// The largest magnitude a normalised observation value may have (training data spans
    /// ±1); beyond it a step is refused ([`Error::ObservationOutOfRange`]). Set at export
    /// (`docs/reliability.md`); a version-1 blob reads as the legacy
    /// [`crate::normalizer::OBSERVATION_LIMIT`].
    pub obs_limit: f32,
}

/// The version-1 header: [`BlobHeader`] without `obs_limit`.
#[derive(Deserialize)]
struct HeaderV1 {
    precision: u8,
    sampler: u8,
    execute: u32,
    euler_steps: u32,
    config: ModelConfig,
    arena_words: u32,
    tensor_count: u32,
}

impl From<HeaderV1> for BlobHeader {
    fn from(h: HeaderV1) -> Self {
        let HeaderV1 { precision, sampler, execute, euler_steps, config, arena_words, tensor_count } = h;
        let obs_limit = crate::normalizer::OBSERVATION_LIMIT;
        Self { precision, sampler, execute, euler_steps, config, arena_words, tensor_count, obs_limit }
    }
}

impl BlobHeader {
    /// The decoded sampler; fields that belong to another sampler must be zero.
    pub fn sampler(&self) -> Result<crate::SamplerKind, Error> {
        crate::SamplerKind::from_code(self.sampler, self.execute, self.euler_steps)
    }
}

/// Where one tensor lies in the data section; records follow the header in the order the
/// architecture consumes them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorEntry {
    /// [`DType`] code.
    pub dtype: u8,
    /// Number of valid entries in `dims`.
    pub rank: u8,
    /// Dimensions, outermost first.
    pub dims: [u32; 3],
    /// Byte offset from the start of the data section (a multiple of [`DATA_ALIGN`]).
    pub offset: u32,
    /// Length in bytes.
    pub byte_len: u32,
}

/// A checked blob borrowed from memory (typically flash).
#[derive(Clone, Copy, Debug)]
pub struct Blob<'a> {
    bytes: &'a [u8],
    header: BlobHeader,
    entries: &'a [u8],
    data_start: usize,
}

fn read_u32(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

/// Padding `bytes[from..to]` is all zero; otherwise the offset of the first non-zero byte.
fn check_zero(bytes: &[u8], from: usize, to: usize) -> Result<(), Error> {
    match bytes[from..to].iter().position(|&b| b != 0) {
        Some(i) => Err(Error::NonZeroPadding { offset: (from + i) as u32 }),
        None => Ok(()),
    }
}

impl<'a> Blob<'a> {
    /// Validates magic, version, reserved field, lengths, checksum, header and tensor table;
    /// `bytes` may be longer than the blob (a flash partition), never shorter. Nothing is
    /// copied.
    ///
    /// The table must be exactly what the writer lays out: `tensor_count` entries filling the
    /// stated header length to the byte, each tensor inside the data section at the next
    /// 16-byte boundary after the one before it (so no two overlap or alias).
    pub fn parse(bytes: &'a [u8]) -> Result<Self, Error> {
        let available = bytes.len() as u32;
        if bytes.len() < PREFIX_LEN + 4 {
            return Err(Error::Truncated { needed: (PREFIX_LEN + 4) as u32, available });
        }
        let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
        if magic != MAGIC {
            return Err(Error::BadMagic { found: magic });
        }
        let version = u16::from_le_bytes([bytes[4], bytes[5]]);
        if !(LEGACY_VERSION..=FORMAT_VERSION).contains(&version) {
            return Err(Error::UnsupportedVersion { found: version, supported: FORMAT_VERSION });
        }
        let reserved = u16::from_le_bytes([bytes[6], bytes[7]]);
        if reserved != 0 {
            return Err(Error::ReservedField { found: reserved });
        }
        let total = read_u32(bytes, 8);
        if (total as usize) < PREFIX_LEN + 4 {
            return Err(Error::MalformedHeader);
        }
        if total > available {
            return Err(Error::Truncated { needed: total, available });
        }
        let bytes = &bytes[..total as usize];
        let body_end = bytes.len() - 4;
        let stored = read_u32(bytes, body_end);
        let computed = CRC.checksum(&bytes[..body_end]);
        if stored != computed {
            return Err(Error::ChecksumMismatch { stored, computed });
        }
        let header_len = read_u32(bytes, 12) as usize;
        let header_end = PREFIX_LEN.checked_add(header_len).filter(|&e| e <= body_end).ok_or(Error::MalformedHeader)?;
        let region = &bytes[PREFIX_LEN..header_end];
        let decoded = if version == LEGACY_VERSION {
            postcard::take_from_bytes::<HeaderV1>(region).map(|(h, rest)| (h.into(), rest))
        } else {
            postcard::take_from_bytes::<BlobHeader>(region)
        };
        let (header, entries) = decoded.map_err(|_| Error::MalformedHeader)?;
        let (header, entries) =
            if version == FORMAT_VERSION { with_encoder(header, entries)? } else { (header, entries) };
        crate::normalizer::check_obs_limit(header.obs_limit)?;
        Precision::from_code(header.precision)?;
        header.config.validate()?;
        header.sampler()?.validate(header.config.window)?;
        if bytes.as_ptr() as usize % 4 != 0 {
            return Err(Error::Misaligned);
        }
        let data_start = header_end.checked_next_multiple_of(DATA_ALIGN).filter(|&d| d <= body_end);
        let blob = Self { bytes, header, entries, data_start: data_start.ok_or(Error::MalformedHeader)? };
        blob.check_table()?;
        Ok(blob)
    }

    /// Walks the tensor table once: every entry decodes, has a rank of 1 to 3 with the unused
    /// dimensions 1, lies in the data section at the next 16-byte boundary after the one before
    /// (the writer's layout: no gap, overlap or alias, so tensors can later be found from their
    /// shapes alone), and the entries end exactly where the stated header ends. The bytes no
    /// tensor owns — the padding after the table, between tensors and after the last one — are
    /// zero, and the data section ends at the 16-byte boundary after the last tensor: a blob
    /// the writer did not lay out byte for byte is refused, even with a valid CRC.
    fn check_table(&self) -> Result<(), Error> {
        let body_end = self.bytes.len() - 4;
        let data_len = body_end - self.data_start;
        let header_end = PREFIX_LEN + read_u32(self.bytes, 12) as usize;
        check_zero(self.bytes, header_end, self.data_start)?;
        let mut rest = self.entries;
        let mut end = 0usize;
        for index in 0..self.header.tensor_count {
            let (entry, tail) = postcard::take_from_bytes::<TensorEntry>(rest).map_err(|_| Error::MalformedHeader)?;
            rest = tail;
            let rank = entry.rank as usize;
            if !(1..=entry.dims.len()).contains(&rank) {
                return Err(Error::TensorRank { index, rank: entry.rank });
            }
            if entry.dims[rank..].iter().any(|&d| d != 1) {
                return Err(Error::UnusedDims { index });
            }
            let start = entry.offset as usize;
            let stop = start.checked_add(entry.byte_len as usize).ok_or(Error::TensorLayout { index })?;
            if start != end.next_multiple_of(DATA_ALIGN) || stop > data_len {
                return Err(Error::TensorLayout { index });
            }
            check_zero(self.bytes, self.data_start + end, self.data_start + start)?;
            end = stop;
        }
        if !rest.is_empty() {
            let stated = read_u32(self.bytes, 12);
            return Err(Error::HeaderLength { stated, decoded: stated - rest.len() as u32 });
        }
        let expected = end.next_multiple_of(DATA_ALIGN);
        if data_len != expected {
            return Err(Error::DataLength { found: data_len as u32, expected: expected as u32 });
        }
        check_zero(self.bytes, self.data_start + end, body_end)
    }

    /// The decoded header.
    pub fn header(&self) -> &BlobHeader {
        &self.header
    }

    /// The blob's format version ([`FORMAT_VERSION`], [`STATE_VERSION`] or [`LEGACY_VERSION`]).
    pub fn version(&self) -> u16 {
        u16::from_le_bytes([self.bytes[4], self.bytes[5]])
    }

    /// The policy's configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.header.config
    }

    /// Blob length in bytes.
    pub fn len(&self) -> usize {
        self.bytes.len()
    }

    /// Whether the blob is empty (never, once parsed).
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// The data section: every tensor, in the canonical layout `parse` checked.
    pub fn data(&self) -> &'a [u8] {
        &self.bytes[self.data_start..self.bytes.len() - 4]
    }

    /// The tensors, in the order the program takes them.
    pub fn tensors(&self) -> BlobTensors<'a> {
        BlobTensors { blob: *self, rest: self.entries, remaining: self.header.tensor_count }
    }
}

/// Iterates a blob's tensor table; the [`TensorSource`] the model is built from.
#[derive(Clone, Copy, Debug)]
pub struct BlobTensors<'a> {
    blob: Blob<'a>,
    rest: &'a [u8],
    remaining: u32,
}

impl<'a> BlobTensors<'a> {
    /// Decodes the next table entry, if any.
    pub fn next_entry(&mut self) -> Option<Result<TensorEntry, Error>> {
        if self.remaining == 0 {
            return None;
        }
        self.remaining -= 1;
        Some(match postcard::take_from_bytes::<TensorEntry>(self.rest) {
            Ok((entry, rest)) => {
                self.rest = rest;
                Ok(entry)
            }
            Err(_) => Err(Error::MalformedHeader),
        })
    }

    /// Errors if entries are left over once the architecture has taken its tensors.
    pub fn finish(&self) -> Result<(), Error> {
        match self.remaining {
            0 => Ok(()),
            count => Err(Error::UnexpectedTensors { count }),
        }
    }

    /// Bytes of a checked entry.
    fn bytes_of(&self, path: TensorPath, entry: &TensorEntry) -> Result<&'a [u8], Error> {
        // Checked arithmetic: on a 32-bit part a hostile offset must not wrap around.
        let start = self.blob.data_start.checked_add(entry.offset as usize).ok_or(Error::TensorBounds { path })?;
        let end = start.checked_add(entry.byte_len as usize).ok_or(Error::TensorBounds { path })?;
        let data_end = self.blob.bytes.len() - 4;
        if end > data_end || start % DATA_ALIGN != 0 {
            return Err(Error::TensorBounds { path });
        }
        Ok(&self.blob.bytes[start..end])
    }
}

impl<'a> TensorSource<'a> for BlobTensors<'a> {
    /// The next table entry's offset (none once the table is done).
    fn next_offset(&self) -> Option<usize> {
        let mut next = *self;
        match next.next_entry() {
            Some(Ok(entry)) => Some(entry.offset as usize),
            _ => None,
        }
    }

    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> Result<&'a [T], Error> {
        let entry = self.next_entry().ok_or(Error::MissingTensor { path })??;
        let found = Shape::from_dims(&entry.dims[..(entry.rank as usize).min(3)]).ok_or(Error::MalformedHeader)?;
        if found != shape {
            return Err(Error::TensorShape { path, expected: shape, found });
        }
        if entry.dtype != T::DTYPE as u8 {
            return Err(Error::TensorDtype { path, code: entry.dtype });
        }
        let bytes = self.bytes_of(path, &entry)?;
        if bytes.len() != shape.numel() * T::DTYPE.size() {
            return Err(Error::TensorBounds { path });
        }
        bytemuck::try_cast_slice(bytes).map_err(|_| Error::Misaligned)
    }
}

#[cfg(test)]
mod tests {
    //! The reader on hand-made blobs, with no exporter in the loop: small enough for Miri
    //! (`scripts/sanitize.sh miri`), which checks every index and pointer the parser forms.

    use super::*;

    /// A blob of `tensors` (f32 values) laid out as the writer lays them, in `out`.
    fn write(tensors: &[&[f32]], out: &mut [u8]) -> usize {
        let config = ModelConfig::new(2, 3, 1, 4, &[8], 3, 2, 8, 10.0).unwrap();
        let header = BlobHeader {
            precision: 0,
            sampler: 0,
            execute: 0,
            euler_steps: 0,
            config,
            arena_words: 0,
            tensor_count: tensors.len() as u32,
            obs_limit: 4.0,
        };
        let mut at = PREFIX_LEN + postcard::to_slice(&header, &mut out[PREFIX_LEN..]).unwrap().len();
        let mut offset = 0u32;
        for t in tensors {
            let entry =
                TensorEntry { dtype: 0, rank: 1, dims: [t.len() as u32, 1, 1], offset, byte_len: 4 * t.len() as u32 };
            at += postcard::to_slice(&entry, &mut out[at..]).unwrap().len();
            offset = (offset + entry.byte_len).next_multiple_of(DATA_ALIGN as u32);
        }
        let header_len = at - PREFIX_LEN;
        let data_start = at.next_multiple_of(DATA_ALIGN);
        out[at..data_start].fill(0);
        let mut end = data_start;
        for t in tensors {
            end = end.next_multiple_of(DATA_ALIGN);
            for v in *t {
                out[end..end + 4].copy_from_slice(&v.to_le_bytes());
                end += 4;
            }
        }
        let padded = end.next_multiple_of(DATA_ALIGN);
        out[end..padded].fill(0);
        let total = padded + 4;
        out[..4].copy_from_slice(&MAGIC);
        out[4..6].copy_from_slice(&STATE_VERSION.to_le_bytes());
        out[6..8].fill(0);
        out[8..12].copy_from_slice(&(total as u32).to_le_bytes());
        out[12..16].copy_from_slice(&(header_len as u32).to_le_bytes());
        let crc = CRC.checksum(&out[..padded]);
        out[padded..total].copy_from_slice(&crc.to_le_bytes());
        total
    }

    fn reseal(blob: &mut [u8]) {
        let n = blob.len();
        let crc = CRC.checksum(&blob[..n - 4]);
        blob[n - 4..].copy_from_slice(&crc.to_le_bytes());
    }

    /// Words, so the blob is 4-byte aligned as flash is.
    fn aligned(words: &mut [u32; 64]) -> &mut [u8] {
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut words[..]);
        bytes
    }

    #[test]
    fn a_hand_made_blob_parses_and_every_resealed_byte_flip_is_an_error_or_a_blob() {
        let mut words = [0u32; 64];
        let buf = aligned(&mut words);
        let n = write(&[&[1.0, 2.0, 3.0], &[0.5]], buf);
        let blob = Blob::parse(&buf[..n]).unwrap();
        assert_eq!((blob.header().tensor_count, blob.version(), blob.data().len()), (2, STATE_VERSION, 32));
        let mut tensors = blob.tensors();
        assert_eq!(tensors.next_entry().unwrap().unwrap().dims, [3, 1, 1]);
        // Every byte but the CRC, flipped and resealed: a typed error or a parse, never a panic
        // or an out-of-bounds read.
        for at in 0..n - 4 {
            let mut bad = [0u32; 64];
            let copy = aligned(&mut bad);
            copy[..n].copy_from_slice(&buf[..n]);
            copy[at] ^= 0x5a;
            reseal(&mut copy[..n]);
            if let Ok(b) = Blob::parse(&copy[..n]) {
                let mut t = b.tensors();
                while let Some(entry) = t.next_entry() {
                    let _ = entry;
                }
            }
        }
        // Short of every length.
        for len in 0..n {
            assert!(Blob::parse(&buf[..len]).is_err(), "{len}");
        }
    }
}
