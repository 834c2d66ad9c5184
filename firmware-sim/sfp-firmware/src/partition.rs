//! The model partition in flash (see `memory.x`).

use core::ptr::addr_of;

extern "C" {
    static _model_start: u8;
    static _model_end: u8;
}

/// The whole model partition. Which part of it is the blob is decided by the blob's own
/// length field (`sfp_link::partition::blob_in_partition`).
pub fn bytes() -> &'static [u8] {
    let start = addr_of!(_model_start);
    let len = addr_of!(_model_end) as usize - start as usize;
    // SAFETY: memory.x defines MODEL as a flash region of exactly this size at this address
    // and links nothing into it; flash is always readable and this firmware never writes it,
    // so a shared 'static slice over it is sound. An empty partition reads as zero/0xFF bytes
    // and is then refused by the blob checks, not by a fault.
    unsafe { core::slice::from_raw_parts(start, len) }
}
