//! The model partition: a region of flash, separate from the firmware, that holds one blob.
//!
//! The firmware is built once; any blob is flashed (or, in QEMU, loaded) at the partition's
//! base address. The partition is larger than any one blob, so the blob's own length (bytes
//! 8..12 of its prefix) says where it ends; that length is checked against the partition
//! before anything else reads the blob, so a blank or half-written partition is reported,
//! never read past.

use sfp_core::blob::{MAGIC, PREFIX_LEN};
use sfp_core::Model;

use crate::protocol::{BlobInfo, ModelFault, MAX_ACTION_VALUES, MAX_OBS_VALUES, PROTOCOL_VERSION};

/// Smallest possible blob: the prefix and the trailing CRC.
const MIN_BLOB: usize = PREFIX_LEN + 4;

/// The blob at the start of `partition`, cut to the length its prefix states.
pub fn blob_in_partition(partition: &[u8]) -> Result<&[u8], ModelFault> {
    if partition.len() < MIN_BLOB {
        return Err(ModelFault::Length);
    }
    if partition[..4] != MAGIC {
        // Erased flash reads 0xFF: "nothing flashed" lands here.
        return Err(ModelFault::BadMagic);
    }
    let total = u32::from_le_bytes([partition[8], partition[9], partition[10], partition[11]]) as usize;
    if total < MIN_BLOB || total > partition.len() {
        return Err(ModelFault::Length);
    }
    Ok(&partition[..total])
}

/// A checked model and what the device tells the host about it.
#[derive(Clone, Debug)]
pub struct LoadedModel<'a> {
    /// The model, borrowing its weights from the partition.
    pub model: Model<'a>,
    /// The summary sent in `Ready`.
    pub info: BlobInfo,
}

/// Finds, checks (magic, version, length, CRC, shapes) and loads the blob in `partition`, for
/// a device with `arena_capacity_words` f32 words of working memory.
///
/// Runs once at boot; the CRC pass over the whole blob takes a few tens of milliseconds on a
/// Cortex-M4 even for a large blob.
pub fn load(partition: &[u8], arena_capacity_words: usize) -> Result<LoadedModel<'_>, ModelFault> {
    let bytes = blob_in_partition(partition)?;
    let model = Model::from_blob(bytes).map_err(|e| ModelFault::of(&e))?;
    let cfg = *model.config();
    if cfg.obs_dim as usize > MAX_OBS_VALUES || cfg.action_dim as usize > MAX_ACTION_VALUES {
        return Err(ModelFault::Dimensions);
    }
    let arena_words = model.arena_len();
    if arena_words > arena_capacity_words {
        return Err(ModelFault::ArenaTooSmall);
    }
    let n = bytes.len();
    let (sampler, execute, euler_steps) = model.sampler().to_code();
    let info = BlobInfo {
        protocol_version: PROTOCOL_VERSION,
        format_version: u16::from_le_bytes([bytes[4], bytes[5]]),
        precision: model.precision() as u8,
        config: cfg,
        sampler,
        execute,
        euler_steps,
        macs_per_step: model.macs(),
        arena_words: arena_words as u32,
        arena_capacity_words: arena_capacity_words as u32,
        blob_bytes: n as u32,
        blob_crc: u32::from_le_bytes([bytes[n - 4], bytes[n - 3], bytes[n - 2], bytes[n - 1]]),
        // The handler sets it: what of its arena the policy leaves free.
        frame_capacity_bytes: 0,
    };
    Ok(LoadedModel { model, info })
}
