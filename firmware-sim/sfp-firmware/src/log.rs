//! Optional defmt logging (cargo feature `defmt`, off by default).
//!
//! With the feature the firmware logs boot events through defmt over RTT, for a debug probe
//! (`probe-rs run`, or `defmt-print -e <elf>` on the RTT stream). Without it these calls
//! compile to nothing, so the default build runs on a board with no probe and under QEMU.

/// The blob in the model partition loaded.
pub fn info_loaded(blob_bytes: u32, arena_words: u32) {
    #[cfg(feature = "defmt")]
    defmt::info!("model loaded: {=u32} bytes, {=u32} arena words", blob_bytes, arena_words);
    let _ = (blob_bytes, arena_words);
}

/// The model partition holds no usable blob (the fault says why, by name under defmt).
pub fn info_no_model(fault: sfp_link::ModelFault) {
    #[cfg(feature = "defmt")]
    defmt::warn!("no model: {}", fault);
    let _ = fault;
}
