//! Shared set-up of the latency benchmarks: the policy sizes, their random models and the
//! names criterion stores their results under.
//!
//! `benches/latency.rs` measures them; the `sfp-bench-report` binary reads criterion's
//! estimates back, adds parameters and MACs, and joins them with the PyTorch numbers of
//! `python -m sfp_train.bench` into one table. `benches/run.sh` runs all three.

use sfp_core::tensor::TensorPath;
use sfp_core::ModelConfig;
use sfp_export::AlignedBytes;

/// The benchmarked sizes, `(down_dims, kernel_size)`; the same list as `sfp_train.bench.SIZES`.
pub const SIZES: [(&[u32], u32); 3] = [(&[16, 32, 64], 3), (&[32, 64, 128], 3), (&[64, 128, 256], 5)];

/// Seed of every size's random weights.
pub const SEED: u64 = 0x5f9;

/// The config of one size: D=2, O=20, H=2, W=16, dsed=32, n_groups=8, time scale 100.
pub fn config(down_dims: &[u32], kernel_size: u32) -> ModelConfig {
    ModelConfig::new(2, 20, 2, 16, down_dims, kernel_size, 8, 32, 100.0).expect("benchmark sizes are valid")
}

/// A size's label, e.g. `[32,64,128]k3`: the last part of its criterion ids.
pub fn label(config: &ModelConfig) -> String {
    let dims: Vec<String> = config.down_dims().iter().map(u32::to_string).collect();
    format!("[{}]k{}", dims.join(","), config.kernel_size)
}

/// A random f32 blob of `config` in aligned storage, ready for `Model::from_blob`.
pub fn blob(config: &ModelConfig) -> AlignedBytes {
    let bundle = sfp_export::synthetic::random_bundle(config, SEED);
    let bytes = sfp_export::convert_f32(&bundle).expect("a random bundle converts");
    AlignedBytes::new(&bytes)
}

/// The same policy quantised to int8 weights / int16 activations, calibrated on its own
/// sampler path (one short episode: latency does not depend on the calibration).
pub fn int8_blob(config: &ModelConfig) -> AlignedBytes {
    let bundle = sfp_export::synthetic::random_bundle(config, SEED);
    let blob_bytes = bundle.f32_blob().expect("a random bundle builds");
    let model = blob_bytes.model().expect("a random bundle builds");
    let calib = sfp_export::quantize::Calibration::from_sampler(&model, 1, 4, 1).expect("calibration runs");
    let bytes = sfp_export::quantize::quantize_bundle(&bundle, &calib, sfp_core::blob::Precision::Int8x16)
        .expect("a random bundle quantises");
    AlignedBytes::new(&bytes)
}

/// Network parameters (normaliser vectors excluded, as PyTorch's `policy.model.parameters()`).
pub fn network_params(config: &ModelConfig) -> u64 {
    sfp_export::synthetic::tensor_shapes(config)
        .iter()
        .filter(|(path, _)| !matches!(path, TensorPath::Normalizer(_)))
        .map(|(_, shape)| shape.numel() as u64)
        .sum()
}

/// A fixed raw observation of `obs_dim` values in `[-1, 1]`.
pub fn observation(obs_dim: usize) -> Vec<f32> {
    (0..obs_dim).map(|i| ((i as f32) * 0.7).sin()).collect()
}

/// Criterion group of the f32 benchmarks (one group per size, all under this name).
pub const GROUP: &str = "f32";
/// Criterion group of the int8-weight, int16-activation benchmarks.
pub const INT8_GROUP: &str = "int8x16";
/// Function id of one steady-state `Policy::step`.
pub const STEP: &str = "step";
/// Function id of `reset` plus the warm-up `step` (W network evaluations).
pub const WARMUP: &str = "warmup";
