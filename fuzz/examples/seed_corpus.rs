//! Writes the seed corpus (`fuzz/corpus/<target>/`): valid inputs of every target that the
//! fuzzer mutates from. Run from `fuzz/`: `cargo run --release --example seed_corpus`.

use std::path::Path;

use sfp_core::blob::Precision;
use sfp_core::SamplerKind;
use sfp_export::quantize::{quantize_bundle, Calibration};
use sfp_link::frame::write_frame;
use sfp_link::camera::{frame_chunks, frame_info, FrameShape};
use sfp_link::protocol::{PixelFormat, Request, MAX_OBS_VALUES};

fn write(target: &str, name: &str, bytes: &[u8]) {
    let dir = Path::new("corpus").join(target);
    std::fs::create_dir_all(&dir).expect("corpus directory");
    std::fs::write(dir.join(name), bytes).expect("corpus file");
}

fn main() {
    let samplers = [
        ("shifted", SamplerKind::Shifted),
        ("chunked", SamplerKind::Chunked { execute: 2, euler_steps: 3 }),
        ("ddim", SamplerKind::Ddim { execute: 2, steps: 3 }),
        ("streaming", SamplerKind::Streaming { execute: 2, chunks: 2 }),
    ];
    for (name, sampler) in samplers {
        let mut bundle = sfp_fuzz::tiny_bundle(sampler, 7);
        if matches!(sampler, SamplerKind::Ddim { .. } | SamplerKind::Streaming { .. }) {
            // DP and SDP networks embed the raw diffusion step (config.json requires it).
            bundle.config.time_embed_scale = 1.0;
        }
        let f32_blob = sfp_export::convert_f32(&bundle).expect("converts");
        let blob_bytes = bundle.f32_blob().expect("builds");
        let model = blob_bytes.model().expect("builds");
        let calib = Calibration::from_sampler(&model, 2, 8, 1).expect("calibrates");
        for (precision, tag) in [(Precision::Int8x16, "int8x16"), (Precision::Int8x8, "int8x8")] {
            let q = quantize_bundle(&bundle, &calib, precision).expect("quantises");
            write("blob", &format!("{name}-{tag}"), &[[1u8].as_slice(), &q].concat());
        }
        write("blob", &format!("{name}-f32"), &[[1u8].as_slice(), &f32_blob].concat());
        // The bundle target: config.json length, text, then the safetensors bytes.
        let config = serde_json_config(&bundle);
        let weights: Vec<(&str, Vec<usize>, &[f32])> =
            bundle.tensors.iter().map(|(n, t)| (n.as_str(), t.shape.clone(), t.values.as_slice())).collect();
        let st = sfp_export::serialize_f32(&weights).expect("serialises");
        let mut input = (config.len() as u16).to_le_bytes().to_vec();
        input.extend_from_slice(config.as_bytes());
        input.extend_from_slice(&st);
        write("bundle", name, &input);
    }
    // The link target: a reset, injected noise, a few observations and a stats request.
    let mut stream = vec![0u8];
    let mut scratch = [0u8; sfp_link::protocol::MAX_PAYLOAD + sfp_link::frame::CRC_LEN];
    let mut push = |r: &Request| write_frame(r, &mut scratch, |b| stream.push(b)).expect("encodes");
    push(&Request::Reset { seed: 3 });
    push(&Request::Noise { rows: (0..16).map(|i| (i as f32 * 0.7).sin()).collect() });
    for k in 0..3 {
        let values: heapless::Vec<f32, MAX_OBS_VALUES> = (0..3).map(|i| (k * 3 + i) as f32 * 0.1).collect();
        push(&Request::Observation { k, values });
    }
    push(&Request::Stats);
    write("link", "episode", &stream);

    // The link target's camera frames: a reset, an 8 x 8 gray frame in three chunks (the
    // second sent twice: a refused repeat), a step, and a frame of another camera cut short
    // by a new header.
    let mut stream = vec![0u8];
    let mut push = |r: &Request| write_frame(r, &mut scratch, |b| stream.push(b)).expect("encodes");
    push(&Request::Reset { seed: 4 });
    let pixels: Vec<u8> = (0..64).map(|i| (i * 37) as u8).collect();
    let shape = FrameShape { width: 8, height: 8, format: PixelFormat::Gray8 };
    push(&Request::FrameBegin(frame_info(0, 0, shape, &pixels)));
    let chunks: Vec<Request> = frame_chunks(0, &pixels, 24).collect();
    push(&chunks[0]);
    push(&chunks[1]);
    push(&chunks[1]);
    push(&chunks[2]);
    push(&Request::Observation { k: 0, values: (0..3).map(|i| i as f32 * 0.1).collect() });
    let rgb = FrameShape { width: 4, height: 2, format: PixelFormat::Rgb888 };
    push(&Request::FrameBegin(frame_info(1, 1, rgb, &pixels[..24])));
    push(&frame_chunks(1, &pixels[..24], 10).next().expect("a chunk"));
    push(&Request::FrameBegin(frame_info(2, 1, shape, &pixels)));
    push(&Request::Stats);
    write("link", "frames", &stream);
}

/// The bundle's config.json, as training writes it.
fn serde_json_config(bundle: &sfp_export::Bundle) -> String {
    let file = sfp_export::ConfigFile::new(&bundle.config, bundle.sampler);
    serde_json::to_string_pretty(&file).expect("serialises")
}
