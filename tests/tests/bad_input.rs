//! Bad input gets a typed error that names the problem, never a panic.

use std::path::PathBuf;

use sfp_core::blob::FORMAT_VERSION;
use sfp_core::tensor::{NormParam, Param, ResPart, Stage, TensorPath};
use sfp_core::{ConfigError, Error, GaussianNoise, Model, Policy, StreamNoise};
use sfp_export::{AlignedBytes, Bundle, ExportError, GoldenFile};
use sfp_tests::fixtures_dir;

fn small() -> PathBuf {
    fixtures_dir().join("small_w8_k5")
}

fn read(name: &str) -> Vec<u8> {
    std::fs::read(small().join(name)).unwrap()
}

fn small_blob() -> Vec<u8> {
    sfp_export::convert_f32(&Bundle::load(&small()).unwrap()).unwrap()
}

fn parse(bytes: &[u8]) -> Result<(), Error> {
    Model::from_blob(AlignedBytes::new(bytes).as_bytes()).map(|_| ())
}

/// Rewrites the CRC so a corruption reaches the decoder instead of the checksum check.
fn reseal(blob: &mut [u8]) {
    let n = blob.len();
    let crc = sfp_core::blob::CRC.checksum(&blob[..n - 4]);
    blob[n - 4..].copy_from_slice(&crc.to_le_bytes());
}

#[test]
fn truncated_blob() {
    let blob = small_blob();
    for len in [0, 3, 19, 64, blob.len() / 2, blob.len() - 1] {
        let err = parse(&blob[..len]).unwrap_err();
        assert!(matches!(err, Error::Truncated { .. }), "len {len}: {err}");
    }
    let err = parse(&blob[..blob.len() - 1]).unwrap_err();
    assert_eq!(err, Error::Truncated { needed: blob.len() as u32, available: blob.len() as u32 - 1 });
}

#[test]
fn trailing_bytes_after_the_blob_are_allowed() {
    // A blob flashed into a larger partition is followed by erased flash.
    let mut blob = small_blob();
    blob.extend_from_slice(&[0xff; 100]);
    parse(&blob).unwrap();
}

#[test]
fn flipped_byte_fails_the_checksum() {
    let mut blob = small_blob();
    let mid = blob.len() / 2;
    blob[mid] ^= 0x10;
    assert!(matches!(parse(&blob), Err(Error::ChecksumMismatch { .. })));
}

#[test]
fn wrong_magic() {
    let mut blob = small_blob();
    blob[0] = b'X';
    assert_eq!(parse(&blob), Err(Error::BadMagic { found: *b"XFPB" }));
}

#[test]
fn unknown_version_is_named_before_anything_else_is_decoded() {
    let mut blob = small_blob();
    blob[4..6].copy_from_slice(&7u16.to_le_bytes());
    assert_eq!(parse(&blob), Err(Error::UnsupportedVersion { found: 7, supported: FORMAT_VERSION }));
    assert!(parse(&blob).unwrap_err().to_string().contains("version 7"));
}

#[test]
fn unknown_precision_is_named() {
    let mut blob = small_blob();
    // The precision code is the first byte of the postcard header.
    blob[16] = 9;
    reseal(&mut blob);
    assert_eq!(parse(&blob), Err(Error::UnsupportedPrecision { code: 9 }));
}

#[test]
fn misaligned_blob_is_refused_not_copied() {
    let blob = small_blob();
    let mut shifted = vec![0u8; blob.len() + 1];
    shifted[1..].copy_from_slice(&blob);
    let aligned = AlignedBytes::new(&shifted);
    assert_eq!(Model::from_blob(&aligned.as_bytes()[1..]).map(|_| ()), Err(Error::Misaligned));
}

#[test]
fn no_corruption_of_a_resealed_blob_panics() {
    // Every byte of the prefix and header, and a sample of the data, of the smallest fixture
    // overwritten with a few
    // values, CRC fixed up: the loader must answer Ok or Err, never panic or read out of bounds.
    let tiny = fixtures_dir().join("single_level_w5_k7");
    let blob = sfp_export::convert_f32(&Bundle::load(&tiny).unwrap()).unwrap();
    let header_end = 16 + u32::from_le_bytes(blob[12..16].try_into().unwrap()) as usize;
    let positions = (0..header_end.min(blob.len() - 4)).chain((header_end..blob.len() - 4).step_by(997));
    let mut outcomes = [0usize; 2];
    for pos in positions {
        for value in [0x00, 0x01, 0x7f, 0x80, 0xff] {
            let mut bad = blob.clone();
            bad[pos] = value;
            reseal(&mut bad);
            outcomes[parse(&bad).is_ok() as usize] += 1;
        }
    }
    assert!(outcomes[0] > 0, "some corruptions must be detected");
}

fn bundle_with(edit: impl FnOnce(&mut Vec<(String, Vec<usize>, Vec<f32>)>)) -> Result<Bundle, ExportError> {
    let original = Bundle::load(&small()).unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> =
        original.tensors.iter().map(|(n, t)| (n.clone(), t.shape.clone(), t.values.clone())).collect();
    edit(&mut tensors);
    let views: Vec<(&str, Vec<usize>, &[f32])> =
        tensors.iter().map(|(n, s, v)| (n.as_str(), s.clone(), v.as_slice())).collect();
    let bytes = sfp_export::serialize_f32(&views).unwrap();
    let config = String::from_utf8(read("config.json")).unwrap();
    Bundle::from_parts(&config, &bytes)
}

#[test]
fn bundle_with_a_missing_tensor() {
    let name = "model.up_modules.0.1.cond_encoder.1.weight";
    let bundle = bundle_with(|t| t.retain(|(n, _, _)| n != name)).unwrap();
    let err = sfp_export::convert_f32(&bundle).unwrap_err();
    let path = TensorPath::Res { stage: Stage::Up, level: 0, block: 1, part: ResPart::Film, param: Param::Weight };
    assert!(matches!(err, ExportError::Core(Error::MissingTensor { path: p }) if p == path), "{err}");
    assert_eq!(err.to_string(), format!("missing tensor {name}"));
}

#[test]
fn bundle_with_a_missing_normalizer_tensor() {
    let bundle = bundle_with(|t| t.retain(|(n, _, _)| n != "normalizer.params_dict.obs.offset")).unwrap();
    let err = sfp_export::convert_f32(&bundle).unwrap_err();
    let expected = Error::MissingTensor { path: TensorPath::Normalizer(NormParam::ObsOffset) };
    assert!(matches!(err, ExportError::Core(e) if e == expected));
}

#[test]
fn bundle_with_an_unexpected_tensor() {
    // A residual conv where in == out channels: diffusion_policy would not have one.
    let bundle = bundle_with(|t| {
        t.push(("model.mid_modules.0.residual_conv.weight".into(), vec![32, 32, 1], vec![0.0; 32 * 32]))
    })
    .unwrap();
    let err = sfp_export::convert_f32(&bundle).unwrap_err();
    assert!(
        matches!(&err, ExportError::UnexpectedTensor { name } if name == "model.mid_modules.0.residual_conv.weight"),
        "{err}"
    );
}

#[test]
fn non_policy_normalizer_entries_are_ignored() {
    let bundle = bundle_with(|t| {
        t.push(("normalizer.params_dict.obs.input_stats.median".into(), vec![5], vec![0.0; 5]));
    })
    .unwrap();
    sfp_export::convert_f32(&bundle).unwrap();
}

#[test]
fn bundle_with_a_wrong_shape() {
    let name = "model.down_modules.1.0.blocks.0.block.0.weight";
    let bundle = bundle_with(|t| {
        let (_, shape, _) = t.iter_mut().find(|(n, _, _)| n == name).unwrap();
        // Same number of values, transposed in/out: a layout mix-up.
        shape.swap(0, 1);
    })
    .unwrap();
    let err = sfp_export::convert_f32(&bundle).unwrap_err();
    assert_eq!(err.to_string(), format!("tensor {name} has shape [16, 32, 5], expected [32, 16, 5]"));
}

#[test]
fn bundle_with_a_non_f32_tensor() {
    let original = Bundle::load(&small()).unwrap();
    let mut views = Vec::new();
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = original
        .tensors
        .iter()
        .map(|(n, t)| {
            let data = if n == "model.final_conv.1.bias" {
                t.values.iter().flat_map(|v| (*v as f64).to_le_bytes()).collect()
            } else {
                t.values.iter().flat_map(|v| v.to_le_bytes()).collect()
            };
            (n.clone(), t.shape.clone(), data)
        })
        .collect();
    for (n, s, d) in &bytes {
        let dtype = if n == "model.final_conv.1.bias" { safetensors::Dtype::F64 } else { safetensors::Dtype::F32 };
        views.push((n.clone(), safetensors::tensor::TensorView::new(dtype, s.clone(), d).unwrap()));
    }
    let st = safetensors::serialize(views, None).unwrap();
    let config = String::from_utf8(read("config.json")).unwrap();
    let err = Bundle::from_parts(&config, &st).unwrap_err();
    assert!(err.to_string().contains("model.final_conv.1.bias has dtype F64"), "{err}");
}

fn config_with(edit: impl FnOnce(&mut serde_json::Map<String, serde_json::Value>)) -> Result<Bundle, ExportError> {
    let mut config: serde_json::Value = serde_json::from_slice(&read("config.json")).unwrap();
    edit(config.as_object_mut().unwrap());
    Bundle::from_parts(&config.to_string(), &read("model.safetensors"))
}

#[test]
fn config_with_a_missing_field() {
    for field in ["action_dim", "window", "down_dims", "time_embed_scale", "format"] {
        let err = config_with(|c| {
            c.remove(field);
        })
        .unwrap_err();
        assert!(matches!(&err, ExportError::ConfigField { field: f, .. } if *f == field), "{field}: {err}");
        assert_eq!(err.to_string(), format!("config.json: field `{field}` is missing"));
    }
}

#[test]
fn config_with_an_ill_typed_field() {
    let err = config_with(|c| {
        c.insert("kernel_size".into(), "five".into());
    })
    .unwrap_err();
    let expected = "config.json: field `kernel_size` is invalid: invalid type: string \"five\", expected u32";
    assert_eq!(err.to_string(), expected);
    let err = config_with(|c| {
        c.insert("down_dims".into(), serde_json::json!([16, -2]));
    })
    .unwrap_err();
    let expected = "config.json: field `down_dims` is invalid: invalid value: integer `-2`, expected u32";
    assert_eq!(err.to_string(), expected);
    let err = config_with(|c| {
        c.insert("version".into(), 2.into());
    })
    .unwrap_err();
    assert!(err.to_string().contains("`version` 2 is not supported"), "{err}");
}

#[test]
fn config_whose_window_does_not_divide_into_the_levels() {
    // Two levels need W divisible by 2.
    let err = config_with(|c| {
        c.insert("window".into(), 7.into());
    })
    .unwrap_err();
    assert!(
        matches!(err, ExportError::Core(Error::Config(ConfigError::WindowNotDivisible { window: 7, levels: 2 }))),
        "{err}"
    );
}

#[test]
fn config_breaking_the_other_shape_rules() {
    let cases: [(&str, serde_json::Value, &str); 4] = [
        ("kernel_size", 4.into(), "kernel_size 4 is even"),
        ("n_groups", 5.into(), "5 GroupNorm groups do not divide 16 channels"),
        ("diffusion_step_embed_dim", 3.into(), "diffusion_step_embed_dim 3 must be even"),
        ("down_dims", serde_json::json!([12, 24]), "8 GroupNorm groups do not divide 12 channels"),
    ];
    for (field, value, message) in cases {
        let err = config_with(|c| {
            c.insert(field.into(), value.clone());
        })
        .unwrap_err();
        assert!(err.to_string().contains(message), "{field}: {err}");
    }
}

fn golden_with(edit: impl FnOnce(&mut Vec<(String, Vec<usize>, Vec<f32>)>)) -> Result<GoldenFile, ExportError> {
    let io = read("io.safetensors");
    let st = safetensors::SafeTensors::deserialize(&io).unwrap();
    let mut tensors: Vec<(String, Vec<usize>, Vec<f32>)> = st
        .tensors()
        .into_iter()
        .map(|(n, v)| {
            let values = v.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
            (n, v.shape().to_vec(), values)
        })
        .collect();
    edit(&mut tensors);
    let views: Vec<(&str, Vec<usize>, &[f32])> =
        tensors.iter().map(|(n, s, v)| (n.as_str(), s.clone(), v.as_slice())).collect();
    let config = Bundle::load(&small()).unwrap().config;
    GoldenFile::parse(&sfp_export::serialize_f32(&views).unwrap(), &config)
}

#[test]
fn io_file_with_wrong_shapes() {
    let err = golden_with(|t| {
        let (_, shape, values) = t.iter_mut().find(|(n, _, _)| n == "net.global_cond").unwrap();
        // H·O is 15 for this fixture; drop one observation value per item.
        let b = shape[0];
        *values = values.chunks_exact(15).flat_map(|c| c[..14].to_vec()).collect();
        *shape = vec![b, 14];
    })
    .unwrap_err();
    assert!(
        matches!(&err, ExportError::IoShape { name, expected, found } if name == "net.global_cond" && expected == &vec![8, 15] && found == &vec![8, 14]),
        "{err}"
    );
    let err = golden_with(|t| {
        let (_, shape, values) = t.iter_mut().find(|(n, _, _)| n == "roll.noise").unwrap();
        values.truncate(values.len() - 3);
        shape[0] -= 1;
    })
    .unwrap_err();
    assert!(err.to_string().contains("roll.noise"), "{err}");
    let err = golden_with(|t| t.retain(|(n, _, _)| n != "net.timestep")).unwrap_err();
    assert_eq!(err.to_string(), "io file: net.timestep is missing");
}

#[test]
fn nan_observation_is_rejected_and_leaves_the_policy_unchanged() {
    let blob = AlignedBytes::new(&small_blob());
    let model = Model::from_blob(blob.as_bytes()).unwrap();
    let (o, d) = (model.config().obs_dim as usize, model.config().action_dim as usize);
    let run = |inject_nan: bool| {
        let mut arena = vec![0.0; model.arena_len()];
        let mut policy = Policy::new(&model, &mut arena).unwrap();
        let mut noise = GaussianNoise::new(3);
        let mut actions = Vec::new();
        for k in 0..12 {
            // Inside the training range (normalised ±1): the fixture's random normaliser puts
            // raw zero near the edge of its observation limit.
            let normalised: Vec<f32> = (0..o).map(|i| ((k * o + i) as f32 * 0.37).sin()).collect();
            let mut obs = vec![0.0; o];
            model.normalizer().unnormalize_obs(&normalised, &mut obs);
            if inject_nan && k == 5 {
                let mut bad = obs.clone();
                bad[2] = f32::NAN;
                let mut action = vec![0.0; d];
                assert_eq!(policy.step(&bad, &mut noise, &mut action), Err(Error::NonFiniteObservation { index: 2 }));
                bad[2] = f32::INFINITY;
                assert_eq!(policy.step(&bad, &mut noise, &mut action), Err(Error::NonFiniteObservation { index: 2 }));
            }
            let mut action = vec![0.0; d];
            policy.step(&obs, &mut noise, &mut action).unwrap();
            actions.push(action);
        }
        actions
    };
    assert_eq!(run(true), run(false), "a rejected observation must not change what follows");
}

#[test]
fn runtime_buffers_of_the_wrong_size() {
    let blob = AlignedBytes::new(&small_blob());
    let model = Model::from_blob(blob.as_bytes()).unwrap();
    let mut arena = vec![0.0; model.arena_len() - 1];
    let err = Policy::new(&model, &mut arena).map(|_| ()).unwrap_err();
    assert_eq!(err, Error::ArenaTooSmall { needed: model.arena_len() as u32, available: model.arena_len() as u32 - 1 });

    let mut arena = vec![0.0; model.arena_len()];
    let mut policy = Policy::new(&model, &mut arena).unwrap();
    let mut action = [0.0; 3];
    let err = policy.step(&[0.0; 4], &mut GaussianNoise::new(0), &mut action).unwrap_err();
    assert!(matches!(err, Error::BufferLength { buffer: sfp_core::Buffer::Observation, expected: 5, found: 4 }));
    // Noise that runs out mid-warm-up is reported, and the policy stays cold.
    let short = [0.0; 5];
    let err = policy.step(&[0.0; 5], &mut StreamNoise::new(&short), &mut action).unwrap_err();
    assert_eq!(err, Error::NoiseExhausted);
    assert_eq!(policy.steps_taken(), 0);
}

#[test]
fn config_with_sampler_fields_that_do_not_fit() {
    let cases: [(serde_json::Value, &str); 11] = [
        (serde_json::json!({"sampler": "chunked", "euler_steps": 4}), "config.json: field `execute` is missing"),
        (
            serde_json::json!({"sampler": "shifted", "execute": 4}),
            "field `execute` does not apply to the shifted sampler",
        ),
        (serde_json::json!({"euler_steps": 4}), "field `euler_steps` does not apply to the shifted sampler"),
        (serde_json::json!({"sampler": "sdp"}), "field `sampler` is invalid: unknown variant `sdp`"),
        (serde_json::json!({"sampler": "streaming"}), "field `execute` is missing"),
        (
            serde_json::json!({"sampler": "streaming", "execute": 8, "ddim_steps": 4}),
            "field `ddim_steps` does not apply to the streaming sampler",
        ),
        (
            serde_json::json!({"sampler": "streaming", "execute": 8}),
            "field `time_embed_scale` must be 1 for the streaming sampler",
        ),
        // W = 8 in 8 chunks of 1: the schedule would not repeat from call to call.
        (
            serde_json::json!({"sampler": "streaming", "execute": 1, "time_embed_scale": 1.0}),
            "window / execute = 8 / 1 chunks must divide 100 DDPM steps",
        ),
        (
            serde_json::json!({"sampler": "ddim", "execute": 2, "euler_steps": 3}),
            "field `euler_steps` does not apply to the ddim sampler",
        ),
        (serde_json::json!({"sampler": "ddim", "execute": 2}), "field `ddim_steps` is missing"),
        // The fixture's time scale is not 1: a DP network embeds the raw diffusion step.
        (
            serde_json::json!({"sampler": "ddim", "execute": 2, "ddim_steps": 4}),
            "field `time_embed_scale` must be 1 for the ddim sampler",
        ),
    ];
    for (fields, message) in cases {
        let err = config_with(|c| c.extend(fields.as_object().unwrap().clone())).unwrap_err();
        assert!(err.to_string().contains(message), "{fields}: {err}");
    }
    let ok = config_with(|c| {
        c.extend(serde_json::json!({"sampler": "chunked", "execute": 2, "euler_steps": 3}).as_object().unwrap().clone())
    });
    assert_eq!(ok.unwrap().sampler, sfp_core::SamplerKind::Chunked { execute: 2, euler_steps: 3 });
    let ok = config_with(|c| {
        let fields = serde_json::json!({"sampler": "streaming", "execute": 4, "time_embed_scale": 1.0});
        c.extend(fields.as_object().unwrap().clone())
    });
    assert_eq!(ok.unwrap().sampler, sfp_core::SamplerKind::Streaming { execute: 4, chunks: 2 });
}
