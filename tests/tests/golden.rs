//! Every fixture written by the PyTorch reference, converted and evaluated by the Rust
//! runtime, must reproduce PyTorch's outputs (issue tolerances: network `1e-4·(1+max|ref|)`,
//! rollout `1e-3` of the action range).

use sfp_export::golden::{eval_network, eval_rollout};
use sfp_tests::{fixture_dirs, max_abs, max_abs_diff, Fixture};

/// The largest action error of a rollout, as a fraction of each dimension's action range.
fn worst_error_of_range(model: &sfp_core::Model<'_>, ours: &[f32], reference: &[f32]) -> f32 {
    let d = model.config().action_dim as usize;
    let range = |i: usize| model.normalizer().action_range(i % d);
    ours.iter().zip(reference).enumerate().map(|(i, (a, r))| (a - r).abs() / range(i)).fold(0.0f32, f32::max)
}

/// A sampler fixture's bundle (`dir`) against its PyTorch rollout (`io_file`): the f32 blob
/// within `1e-3` of the action range, and the int8x16 blob, calibrated on the fixture's
/// `calib.safetensors`, within 5 %. Returns the f32 model's evaluations for its first step.
fn check_sampler_fixture(dir: &std::path::Path, io_file: &str, sampler: sfp_core::SamplerKind, label: &str) -> u32 {
    let bundle = sfp_export::Bundle::load(dir).unwrap();
    assert_eq!(bundle.sampler, sampler);
    let blob = sfp_export::AlignedBytes::new(&sfp_export::convert_f32(&bundle).unwrap());
    let model = sfp_core::Model::from_blob(blob.as_bytes()).unwrap();
    let io = std::fs::read(dir.join(io_file)).unwrap();
    let golden = sfp_export::GoldenFile::parse_for(&io, model.config(), model.sampler()).unwrap();
    let roll = golden.roll.as_ref().unwrap();
    let reference = golden.roll_action.as_ref().unwrap();
    let ours = eval_rollout(&model, roll).unwrap();
    let worst = worst_error_of_range(&model, &ours, reference);
    println!("{label} f32: max action error {worst:.2e} of range");
    assert!(worst <= 1e-3, "{label} f32 action error {worst} of range");
    // Quantised with its sampler-path calibration (a time-table row per evaluation of a plan).
    let calib_model = bundle.f32_blob().unwrap();
    let calib_model = calib_model.model().unwrap();
    let calib = sfp_export::quantize::Calibration::from_file(&calib_model, &dir.join("calib.safetensors")).unwrap();
    let qblob = sfp_export::quantize::quantize_bundle(&bundle, &calib, sfp_core::blob::Precision::Int8x16).unwrap();
    let qblob = sfp_export::AlignedBytes::new(&qblob);
    let qmodel = sfp_core::Model::from_blob(qblob.as_bytes()).unwrap();
    assert_eq!(qmodel.sampler(), model.sampler());
    let q = eval_rollout(&qmodel, roll).unwrap();
    let worst = worst_error_of_range(&model, &q, reference);
    println!("{label} int8x16: max action error {:.3} % of range", 100.0 * worst);
    assert!(worst < 0.05, "{label} int8x16 action error {worst} of range");
    let mut arena = vec![0.0; model.arena_len()];
    let policy = sfp_core::Policy::new(&model, &mut arena).unwrap();
    policy.evaluations_next_step()
}

#[test]
fn there_are_fixtures_of_several_shapes() {
    assert!(fixture_dirs().len() >= 3, "expected at least three fixtures in tests/fixtures");
}

#[test]
fn network_matches_pytorch_on_every_fixture() {
    for dir in fixture_dirs() {
        let f = Fixture::load(&dir);
        let model = f.model();
        let net = f.golden.net.as_ref().expect("fixture has net.* inputs");
        let reference = f.golden.net_velocity.as_ref().expect("fixture has net.velocity");
        let ours = eval_network(&model, net).unwrap();
        let diff = max_abs_diff(&ours, reference);
        let tol = 1e-4 * (1.0 + max_abs(reference));
        println!("{}: net.velocity max |diff| {diff:.3e} (tolerance {tol:.3e})", f.name);
        assert!(diff <= tol, "{}: net.velocity differs by {diff} > {tol}", f.name);
    }
}

#[test]
fn rollout_matches_pytorch_on_every_fixture() {
    for dir in fixture_dirs() {
        let f = Fixture::load(&dir);
        let model = f.model();
        let roll = f.golden.roll.as_ref().expect("fixture has roll.* inputs");
        let reference = f.golden.roll_action.as_ref().expect("fixture has roll.action");
        let ours = eval_rollout(&model, roll).unwrap();
        let d = model.config().action_dim as usize;
        let mut worst = 0.0f32;
        for (k, (a, r)) in ours.chunks_exact(d).zip(reference.chunks_exact(d)).enumerate() {
            for dim in 0..d {
                let range = model.normalizer().action_range(dim);
                let rel = (a[dim] - r[dim]).abs() / range;
                worst = worst.max(rel);
                assert!(rel <= 1e-3, "{}: step {k} dim {dim}: {} vs {} ({rel:.2e} of range)", f.name, a[dim], r[dim]);
            }
        }
        println!("{}: roll.action max |diff| {worst:.3e} of the action range", f.name);
    }
}

/// The chunked baseline sampler against `sfp_train.chunked` on the `small_w8_k5` policy
/// (execute 5 of W = 8, 4 Euler steps per plan), f32 and int8x16.
#[test]
fn chunked_rollout_matches_pytorch() {
    let dir = sfp_tests::fixtures_dir().join("small_w8_k5");
    let mut config: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("config.json")).unwrap()).unwrap();
    let obj = config.as_object_mut().unwrap();
    obj.insert("sampler".into(), "chunked".into());
    obj.insert("execute".into(), 5.into());
    obj.insert("euler_steps".into(), 4.into());
    let weights = std::fs::read(dir.join("model.safetensors")).unwrap();
    let bundle = sfp_export::Bundle::from_parts(&config.to_string(), &weights).unwrap();
    assert_eq!(bundle.sampler, sfp_core::SamplerKind::Chunked { execute: 5, euler_steps: 4 });
    let blob = sfp_export::AlignedBytes::new(&sfp_export::convert_f32(&bundle).unwrap());
    let model = sfp_core::Model::from_blob(blob.as_bytes()).unwrap();
    let io = std::fs::read(dir.join("chunked_io.safetensors")).unwrap();
    let golden = sfp_export::GoldenFile::parse_for(&io, model.config(), model.sampler()).unwrap();
    let roll = golden.roll.as_ref().unwrap();
    let reference = golden.roll_action.as_ref().unwrap();
    let ours = eval_rollout(&model, roll).unwrap();
    let d = model.config().action_dim as usize;
    for (i, (a, r)) in ours.iter().zip(reference).enumerate() {
        let rel = (a - r).abs() / model.normalizer().action_range(i % d);
        assert!(rel <= 1e-3, "step {} dim {}: {a} vs {r}", i / d, i % d);
    }
    // The same policy quantised (its time table has one row per Euler step) stays close.
    let fmodel_blob = bundle.f32_blob().unwrap();
    let fmodel = fmodel_blob.model().unwrap();
    let calib = sfp_export::quantize::Calibration::from_sampler(&fmodel, 4, 16, 3).unwrap();
    let qblob = sfp_export::quantize::quantize_bundle(&bundle, &calib, sfp_core::blob::Precision::Int8x16).unwrap();
    let qblob = sfp_export::AlignedBytes::new(&qblob);
    let qmodel = sfp_core::Model::from_blob(qblob.as_bytes()).unwrap();
    assert_eq!(qmodel.sampler(), model.sampler());
    let q = eval_rollout(&qmodel, roll).unwrap();
    let worst = worst_error_of_range(&model, &q, reference);
    println!("chunked int8x16: max action error {:.3} % of range", 100.0 * worst);
    assert!(worst < 0.05, "chunked int8x16 action error {worst} of range");
    // Evaluations: 4 per plan, a plan every 5 steps.
    let mut arena = vec![0.0; model.arena_len()];
    let policy = sfp_core::Policy::new(&model, &mut arena).unwrap();
    assert_eq!(policy.evaluations_next_step(), 4);
}

/// Diffusion Policy (`sfp_train.dp`) on the runtime: the DDIM sampler against PyTorch's
/// rollout of the `dp/ddim_w8` bundle (execute 5 of W = 8, 4 DDIM steps per plan), f32 and
/// int8x16, and the schedule against diffusers' `alphas_cumprod`.
#[test]
fn ddim_rollout_matches_pytorch() {
    let dir = sfp_tests::fixtures_dir().join("dp/ddim_w8");
    let schedule = std::fs::read(dir.join("ddim_schedule.safetensors")).unwrap();
    let schedule = safetensors::SafeTensors::deserialize(&schedule).unwrap();
    let alphas: Vec<f32> = schedule
        .tensor("alphas_cumprod")
        .unwrap()
        .data()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert_eq!(alphas.len(), 100);
    for (k, (&ours, &a)) in sfp_core::alphas_cumprod().iter().zip(&alphas).enumerate() {
        assert_eq!(ours, a, "alphas_cumprod[{k}]");
    }
    let sampler = sfp_core::SamplerKind::Ddim { execute: 5, steps: 4 };
    assert_eq!(check_sampler_fixture(&dir, "ddim_io.safetensors", sampler, "ddim"), 4);
}

/// Streaming Diffusion Policy (`sfp_train.sdp`) on the runtime: the streaming sampler against
/// PyTorch's rollout of the `sdp/streaming_w8` bundle (execute 2 of W = 8: four chunks, 25
/// evaluations per call, DDPM posterior steps with injected noise), f32 and int8x16.
#[test]
fn streaming_rollout_matches_pytorch() {
    let dir = sfp_tests::fixtures_dir().join("sdp/streaming_w8");
    let sampler = sfp_core::SamplerKind::Streaming { execute: 2, chunks: 4 };
    assert_eq!(check_sampler_fixture(&dir, "streaming_io.safetensors", sampler, "streaming"), 25);
}
