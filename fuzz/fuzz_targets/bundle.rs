//! config.json and bundle parsing: the first two bytes give the length of a config.json
//! text, the rest is a model.safetensors file. Whatever parses must convert to a blob the
//! device loads (exporter and loader agree), or be refused with a typed error; a converted
//! policy gives finite actions.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((len, rest)) = data.split_first_chunk::<2>() else { return };
    let len = (u16::from_le_bytes(*len) as usize).min(rest.len());
    let (config, weights) = rest.split_at(len);
    let Ok(config) = std::str::from_utf8(config) else { return };
    let _ = sfp_export::ConfigFile::parse(config);
    let Ok(bundle) = sfp_export::Bundle::from_parts(config, weights) else { return };
    let Ok(blob) = sfp_export::convert_f32(&bundle) else { return };
    let aligned = sfp_export::AlignedBytes::new(&blob);
    let model = sfp_core::Model::from_blob(aligned.as_bytes()).expect("a converted bundle loads");
    sfp_fuzz::step_model(&model, 2, weights.len() as u8);
});
