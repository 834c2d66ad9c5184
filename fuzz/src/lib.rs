//! What the fuzz targets share: a tiny policy to serve, aligned blob copies, and the check
//! every target makes: an accepted step gave finite actions.

use sfp_core::{GaussianNoise, Model, ModelConfig, Policy, SamplerKind};
use sfp_export::synthetic::random_bundle;
use sfp_export::{AlignedBytes, Bundle};

/// The tiny architecture of the seed corpus: two levels (so skips, concatenation and
/// resampling are in it), one observation step, small enough to load and step in
/// microseconds.
pub fn tiny_config() -> ModelConfig {
    ModelConfig::new(2, 3, 1, 4, &[8, 8], 3, 4, 4, 10.0).expect("a valid config")
}

/// A random-initialised bundle of [`tiny_config`] driven by `sampler`.
pub fn tiny_bundle(sampler: SamplerKind, seed: u64) -> Bundle {
    let mut bundle = random_bundle(&tiny_config(), seed);
    bundle.sampler = sampler;
    bundle
}

/// Largest working memory a fuzzed blob may ask for before the targets skip it (keeps the
/// fuzzer's memory bounded; a real device refuses such a blob with `ArenaTooSmall`).
pub const MAX_ARENA_WORDS: usize = 1 << 20;

/// Recomputes a blob's CRC so a mutation reaches the decoder instead of the checksum.
pub fn reseal(bytes: &mut [u8]) {
    if bytes.len() >= 20 {
        let n = bytes.len();
        let crc = sfp_core::blob::CRC.checksum(&bytes[..n - 4]);
        bytes[n - 4..].copy_from_slice(&crc.to_le_bytes());
    }
}

/// Loads `bytes` as a blob and, if it loads, runs `steps` control steps on observations from
/// `pick` (including values near and beyond the limits), panicking if a step that returns
/// `Ok` wrote a non-finite action: the reliability invariant.
pub fn load_and_step(bytes: &[u8], steps: usize, pick: u8) {
    let aligned = AlignedBytes::new(bytes);
    let Ok(model) = Model::from_blob(aligned.as_bytes()) else { return };
    step_model(&model, steps, pick);
}

/// Runs [`load_and_step`]'s steps on a loaded model.
pub fn step_model(model: &Model<'_>, steps: usize, pick: u8) {
    if model.arena_len() > MAX_ARENA_WORDS {
        return;
    }
    let mut arena = vec![0.0; model.arena_len()];
    let Ok(mut policy) = Policy::new(model, &mut arena) else { return };
    let cfg = *model.config();
    let mut noise = GaussianNoise::new(pick as u64);
    let mut action = vec![0.0; cfg.action_dim as usize];
    let specials = [0.0, 1.0, -3.5, 1e3, -1e4, 3e4, f32::MAX, f32::MIN_POSITIVE];
    for k in 0..steps {
        let value = specials[(pick as usize + k) % specials.len()];
        let obs: Vec<f32> = (0..cfg.obs_dim as usize).map(|i| value * (1.0 + i as f32 * 0.25)).collect();
        if policy.step(&obs, &mut noise, &mut action).is_ok() {
            assert!(action.iter().all(|v| v.is_finite()), "accepted step {k} gave {action:?}");
        }
    }
}
