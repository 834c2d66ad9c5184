//! The device loop of the README, compiled and run: what firmware does with a blob.
//!
//! ```sh
//! target/release/sfp-export convert policies/default -o policy.sfp --quantize int8 \
//!     --calib policies/default/calib.safetensors
//! cargo run --release -p sfp-core --example device -- policy.sfp
//! ```
//!
//! On a board the blob is a `&'static [u8]` over its flash partition and the arena a static
//! buffer (the firmware's `sfp_firmware::Arena`); here the file is read into 4-byte-aligned
//! memory and the arena lives on the stack. Nothing else differs.

use sfp_core::{GaussianNoise, Model, Policy};

/// Working memory the device reserves, in f32 words: every blob this device runs must fit.
const ARENA_WORDS: usize = 16 * 1024;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args().nth(1).ok_or("usage: device <BLOB>")?;
    let bytes = std::fs::read(&path)?;
    // Flash images are linked 4-byte aligned; copy the file into words to be the same.
    let mut words = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
    let flash: &[u8] = &bytemuck::cast_slice(&words)[..bytes.len()];

    // --- what the firmware does ---
    let model = Model::from_blob(flash)?; // magic, version, CRC, shapes, every tensor
    let mut arena = [0.0f32; ARENA_WORDS];
    if model.arena_len() > ARENA_WORDS {
        return Err(format!("the blob needs {} arena words, this device has {ARENA_WORDS}", model.arena_len()).into());
    }
    let mut policy = Policy::new(&model, &mut arena)?;
    let mut noise = GaussianNoise::new(7);
    let cfg = *model.config();
    let mut action = vec![0.0f32; cfg.action_dim as usize];
    // An observation in the middle of the demonstrations (normalised 0): one far outside
    // them — beyond the blob's observation limit — is refused, not acted on.
    let mut observation = vec![0.0f32; cfg.obs_dim as usize];
    model.normalizer().unnormalize_obs(&vec![0.0; cfg.obs_dim as usize], &mut observation);
    for k in 0..3 {
        let evaluations = policy.evaluations_next_step();
        policy.step(&observation, &mut noise, &mut action)?; // warm-up on the first call
        println!("step {k}: {evaluations} evaluation(s), action {action:?}");
    }
    println!("arena: {} of {ARENA_WORDS} words, {} MACs per evaluation", model.arena_len(), model.macs());
    Ok(())
}
