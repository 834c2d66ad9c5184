//! The check rollout every conversion ends with: a blob that loads but whose network overflows
//! f32 (finite weights near 1e38 pass every load-time check) would fail step after step on the
//! device with `NonFiniteOutput`. Such a checkpoint is refused here, at convert time, instead.
//!
//! A rollout, not a proof: it steps the policy from the corners of the observation range the
//! blob accepts (every value at +limit, at −limit, alternating) and from random observations
//! inside it (a camera policy's frames likewise over the pixel range), with Gaussian noise,
//! for two windows each. A network that overflows anywhere in
//! that range almost always overflows on one of them; the runtime's own `NonFiniteOutput`
//! stays as the last line of defence for what the rollout did not try (`docs/reliability.md`).

use sfp_core::{Error, GaussianNoise, Model, Policy};

use crate::error::{ExportError, Result};

/// Normalised observations the rollout feeds, as a fraction of the blob's limit per value.
fn pattern(episode: usize, step: usize, index: usize, rng: &mut GaussianNoise) -> f32 {
    match episode {
        0 => 1.0,
        1 => -1.0,
        2 => {
            if (index + step) % 2 == 0 {
                1.0
            } else {
                -1.0
            }
        }
        // Uniform in (−1, 1).
        _ => (rng.next_u32() >> 8) as f32 / (1u32 << 23) as f32 - 1.0,
    }
}

/// What the rollout's episodes feed, for the error message.
const EPISODES: [&str; 5] = [
    "every value at +limit",
    "every value at -limit",
    "values alternating between the limits",
    "random values within the limits",
    "random values within the limits",
];

/// Steps the policy over `model` as the device would, and refuses it if any step produces a
/// non-finite action.
pub fn check_policy_acts(model: &Model<'_>) -> Result<()> {
    let cfg = model.config();
    let (o, d, w) = (cfg.normalized_obs_dim() as usize, cfg.action_dim as usize, cfg.window as usize);
    // A camera policy's frames follow the same patterns over the pixel range (all white, all
    // black, a checkerboard, noise).
    let mut frame = vec![0u8; cfg.encoder.map_or(0, |e| e.frame_len())];
    let normalizer = model.normalizer();
    // Just inside the limit, so the observation check never refuses a rollout observation.
    let reach = normalizer.obs_limit() * (1.0 - 1e-3);
    let mut arena = vec![0.0; model.arena_len()];
    let mut policy = Policy::new(model, &mut arena)?;
    let (mut normalised, mut raw, mut action) = (vec![0.0; o], vec![0.0; o], vec![0.0; d]);
    let mut rng = GaussianNoise::new(0x5eed);
    for (episode, what) in EPISODES.iter().enumerate() {
        policy.reset();
        let mut noise = GaussianNoise::new(episode as u64);
        for step in 0..2 * w {
            for (i, v) in normalised.iter_mut().enumerate() {
                *v = reach * pattern(episode, step, i, &mut rng);
            }
            normalizer.unnormalize_obs(&normalised, &mut raw);
            for (i, p) in frame.iter_mut().enumerate() {
                *p = ((pattern(episode, step, i, &mut rng) + 1.0) * 127.5) as u8;
            }
            let stepped = match cfg.encoder {
                Some(_) => policy.step_frame(&frame, &raw, &mut noise, &mut action),
                None => policy.step(&raw, &mut noise, &mut action),
            };
            match stepped {
                Ok(()) => {}
                Err(Error::NonFiniteOutput) => {
                    return Err(ExportError::CannotAct { step: step as u32, observations: what });
                }
                // Unnormalising and normalising again may land a hair outside the limit.
                Err(Error::ObservationOutOfRange { .. }) => {}
                Err(e) => return Err(e.into()),
            }
        }
    }
    Ok(())
}
