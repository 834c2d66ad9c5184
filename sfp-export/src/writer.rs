//! Writes blob format v2 (layout in `sfp_core::blob` and `docs/blob-format.md`).

use sfp_core::blob::{BlobHeader, DType, Precision, TensorEntry, CRC, DATA_ALIGN, MAGIC, PREFIX_LEN};
use sfp_core::tensor::Shape;
use sfp_core::{Model, ModelConfig, SamplerKind};

use crate::bundle::{Bundle, TakenTensor};
use crate::error::{ExportError, Result};

/// One tensor to write: element type, shape, little-endian bytes.
#[derive(Clone, Copy, Debug)]
pub struct BlobTensor<'a> {
    /// Element type.
    pub dtype: DType,
    /// Shape.
    pub shape: Shape,
    /// Raw little-endian bytes (`numel · dtype.size()`).
    pub bytes: &'a [u8],
}

/// Serialises a blob: fixed prefix, postcard header and tensor table, aligned data, CRC.
pub fn write_blob(
    precision: Precision,
    sampler: SamplerKind,
    config: &ModelConfig,
    obs_limit: f32,
    arena_words: u32,
    tensors: &[BlobTensor<'_>],
) -> Result<Vec<u8>> {
    let encode_err = |e: postcard::Error| ExportError::IoFile(format!("blob header encoding failed: {e}"));
    let (sampler, execute, euler_steps) = sampler.to_code();
    let header = BlobHeader {
        precision: precision as u8,
        sampler,
        execute,
        euler_steps,
        config: *config,
        arena_words,
        tensor_count: tensors.len() as u32,
        obs_limit,
    };
    let mut table = postcard::to_allocvec(&header).map_err(encode_err)?;
    // Version 3: a camera policy's encoder config follows the header (docs/blob-format.md).
    if let Some(encoder) = &config.encoder {
        table.extend(postcard::to_allocvec(encoder).map_err(encode_err)?);
    }
    let mut offset = 0usize;
    for t in tensors {
        let dims = t.shape.dims();
        let mut padded = [1u32; 3];
        padded[..dims.len()].copy_from_slice(dims);
        let entry = TensorEntry {
            dtype: t.dtype as u8,
            rank: dims.len() as u8,
            dims: padded,
            offset: offset as u32,
            byte_len: t.bytes.len() as u32,
        };
        table.extend(postcard::to_allocvec(&entry).map_err(encode_err)?);
        offset = (offset + t.bytes.len()).next_multiple_of(DATA_ALIGN);
    }
    let data_start = (PREFIX_LEN + table.len()).next_multiple_of(DATA_ALIGN);
    let total = data_start + offset + 4;
    let mut blob = Vec::with_capacity(total);
    blob.extend_from_slice(&MAGIC);
    blob.extend_from_slice(&sfp_core::blob::version_for(config).to_le_bytes());
    blob.extend_from_slice(&0u16.to_le_bytes());
    blob.extend_from_slice(&(total as u32).to_le_bytes());
    blob.extend_from_slice(&(table.len() as u32).to_le_bytes());
    blob.extend_from_slice(&table);
    for t in tensors {
        blob.resize(blob.len().next_multiple_of(DATA_ALIGN).max(data_start), 0);
        blob.extend_from_slice(t.bytes);
    }
    blob.resize(total - 4, 0);
    let crc = CRC.checksum(&blob);
    blob.extend_from_slice(&crc.to_le_bytes());
    Ok(blob)
}

/// Serialises an f32 blob of `config` with `tensors` in program order; a policy over it needs
/// `arena_words` of working memory.
pub fn write_f32_blob(
    config: &ModelConfig,
    sampler: SamplerKind,
    obs_limit: f32,
    arena_words: u32,
    tensors: &[TakenTensor<'_>],
) -> Result<Vec<u8>> {
    let entries: Vec<BlobTensor<'_>> = tensors
        .iter()
        .map(|t| BlobTensor { dtype: DType::F32, shape: t.shape, bytes: bytemuck::cast_slice(t.values) })
        .collect();
    write_blob(Precision::F32, sampler, config, obs_limit, arena_words, &entries)
}

/// Converts a bundle to an f32 blob and proves it loads (the device's own checks, run here)
/// and acts ([`crate::act_check`]).
pub fn convert_f32(bundle: &Bundle) -> Result<Vec<u8>> {
    let tensors = bundle.tensors_in_order()?;
    let arena = Model::arena_words(&bundle.config, Precision::F32)? as u32;
    let blob = write_f32_blob(&bundle.config, bundle.sampler, bundle.obs_limit, arena, &tensors)?;
    let aligned = AlignedBytes::new(&blob);
    crate::act_check::check_policy_acts(&Model::from_blob(aligned.as_bytes())?)?;
    Ok(blob)
}

/// Bytes kept in 4-byte-aligned storage, as a blob needs to be for its f32 weights to be
/// borrowed in place (flash images are linked aligned; host buffers must be made so).
#[derive(Clone, Debug)]
pub struct AlignedBytes {
    words: Vec<u32>,
    len: usize,
}

impl AlignedBytes {
    /// Copies `bytes` into aligned storage.
    pub fn new(bytes: &[u8]) -> Self {
        let mut words = vec![0u32; bytes.len().div_ceil(4)];
        bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
        Self { words, len: bytes.len() }
    }

    /// Reads a file into aligned storage.
    pub fn read(path: &std::path::Path) -> Result<Self> {
        Ok(Self::new(&crate::error::read_file(path)?))
    }

    /// The bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<u32, u8>(&self.words)[..self.len]
    }

    /// The model over these bytes (which must be a blob).
    pub fn model(&self) -> Result<Model<'_>> {
        Ok(Model::from_blob(self.as_bytes())?)
    }
}
