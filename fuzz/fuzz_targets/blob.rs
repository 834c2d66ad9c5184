//! Blob loading and steps: any bytes as a blob (first byte: bit 0 set recomputes the CRC so
//! mutations reach the decoder; the rest picks the observations). A blob `Model::from_blob`
//! accepts must give finite actions on every step `Policy::step` accepts.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else { return };
    let mut bytes = rest.to_vec();
    if mode & 1 == 1 {
        sfp_fuzz::reseal(&mut bytes);
    }
    sfp_fuzz::load_and_step(&bytes, 3, mode >> 1);
});
