//! Writes a seeded random-weight checkpoint bundle of a user's shape plus a short golden file,
//! for `firmware-sim/ci.sh`'s user-shape run (a policy no board was sized for):
//!
//! ```sh
//! cargo run --release -p sfp-export --example random_bundle -- DIR OBS_DIM ACTION_DIM WINDOW STEPS [DOWN_DIMS...]
//! ```
//!
//! `DIR/config.json` and `DIR/model.safetensors` (n_obs_steps 2, kernel 3, n_groups 8, step
//! embedding 32, time scale 100, like the default policy; down_dims default 32 64 128), and
//! `DIR/io.safetensors` with `roll.obs` (`STEPS` observations in [-1, 1]) and `roll.noise`
//! (standard normal) drawn from the same seed, and `roll.action`: the host library's f32
//! rollout, the reference the device's run is compared with besides its own precision's.

use std::path::PathBuf;

use sfp_core::{ModelConfig, SamplerKind};
use sfp_export::golden::{eval_rollout, RollInputs};
use sfp_export::{serialize_f32, ConfigFile};

/// SplitMix64 draws: uniform in [-1, 1] and standard normal (Box-Muller).
struct Draws(u64);

impl Draws {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    fn unit(&mut self) -> f64 {
        ((self.next() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn uniform(&mut self) -> f32 {
        (2.0 * self.unit() - 1.0) as f32
    }

    fn normal(&mut self) -> f32 {
        let (u, v) = (self.unit(), self.unit());
        ((-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()) as f32
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 5 {
        anyhow::bail!("usage: random_bundle DIR OBS_DIM ACTION_DIM WINDOW STEPS [DOWN_DIMS...]");
    }
    let dir = PathBuf::from(&args[0]);
    let number = |i: usize| -> anyhow::Result<u32> { Ok(args[i].parse()?) };
    let (obs_dim, action_dim, window, steps) = (number(1)?, number(2)?, number(3)?, number(4)? as usize);
    let down_dims: Vec<u32> =
        if args.len() > 5 { args[5..].iter().map(|a| a.parse()).collect::<Result<_, _>>()? } else { vec![32, 64, 128] };
    let config = ModelConfig::new(action_dim, obs_dim, 2, window, &down_dims, 3, 8, 32, 100.0)?;
    let seed = 0x05f9_u64 ^ ((obs_dim as u64) << 32) ^ ((action_dim as u64) << 16) ^ window as u64;
    let bundle = sfp_export::synthetic::random_bundle(&config, seed);
    std::fs::create_dir_all(&dir)?;
    let json = serde_json::to_string_pretty(&ConfigFile::new(&config, SamplerKind::Shifted))?;
    std::fs::write(dir.join("config.json"), json + "\n")?;
    let tensors: Vec<(&str, Vec<usize>, &[f32])> =
        bundle.tensors.iter().map(|(name, t)| (name.as_str(), t.shape.clone(), t.values.as_slice())).collect();
    std::fs::write(dir.join("model.safetensors"), serialize_f32(&tensors)?)?;

    let mut draws = Draws(seed.wrapping_mul(3));
    let (o, d, w) = (obs_dim as usize, action_dim as usize, window as usize);
    let obs: Vec<f32> = (0..steps * o).map(|_| draws.uniform()).collect();
    let noise: Vec<f32> = (0..(w + steps - 1) * d).map(|_| draws.normal()).collect();
    let roll = RollInputs { steps, obs, noise, frames: Vec::new() };
    let blob = bundle.f32_blob()?;
    let action = eval_rollout(&blob.model()?, &roll)?;
    let io = serialize_f32(&[
        ("roll.obs", vec![steps, o], &roll.obs),
        ("roll.noise", vec![w + steps - 1, d], &roll.noise),
        ("roll.action", vec![steps, d], &action),
    ])?;
    std::fs::write(dir.join("io.safetensors"), io)?;
    println!("wrote {} ({} tensors, {steps} steps)", dir.display(), tensors.len());
    Ok(())
}
