//! The shifted time schedule of docs/spec.md §1 and §3, and the sampler kinds that drive a network
//! through time ([`SamplerKind`], with the DDPM schedule [`alphas_cumprod`] of the DP and SDP
//! baselines).

use crate::{ConfigError, Error};

/// `τ^i_w = clip((i − w)/W, 0, 1)`: flow time of window position `w` after `i` warm-up steps.
#[inline]
pub fn tau(i: u32, w: u32, window: u32) -> f32 {
    ((i as f32 - w as f32) / window as f32).clamp(0.0, 1.0)
}

/// Writes the time vector `τ^i` (one entry per window position).
pub fn tau_vector(i: u32, out: &mut [f32]) {
    let window = out.len() as u32;
    for (w, t) in out.iter_mut().enumerate() {
        *t = tau(i, w as u32, window);
    }
}

/// `t_w(t) = clip(t − w/W, 0, 1)`: the shifted time of position `w` at base time `t`
/// (docs/spec.md §1, used by training).
#[inline]
pub fn shifted_time(t: f32, w: u32, window: u32) -> f32 {
    (t - w as f32 / window as f32).clamp(0.0, 1.0)
}

/// How a policy turns network evaluations into actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SamplerKind {
    /// docs/spec.md §3: a `W`-evaluation warm-up, then one evaluation per action.
    Shifted,
    /// The chunked flow-matching baseline: from fresh noise, `euler_steps` Euler steps with
    /// one time `k / euler_steps` for the whole chunk, execute its first `execute` actions,
    /// then replan on the newest observations.
    Chunked {
        /// Actions executed per chunk (1 ..= W).
        execute: u32,
        /// Network evaluations per chunk.
        euler_steps: u32,
    },
    /// Diffusion Policy (the seed's DP baseline, `sfp_train.dp`): from fresh noise, `steps`
    /// DDIM steps (η = 0, the predicted clean chunk clipped to ±1) over the 100-step
    /// `squaredcos_cap_v2` schedule, the network predicting the noise with time vector
    /// `[k; W]`; execute the first `execute` actions, then replan.
    Ddim {
        /// Actions executed per chunk (1 ..= W).
        execute: u32,
        /// Network evaluations (DDIM steps) per chunk (1 ..= 100).
        steps: u32,
    },
    /// Streaming Diffusion Policy (the seed's SDP baseline, `sfp_train.sdp`): a persistent
    /// window whose `h = W / execute` chunks sit at rising DDPM steps; every `execute` control
    /// steps, `100 / h` evaluations with the per-position step vector, each followed by a DDPM
    /// posterior step of every position, leave the first chunk clean; it is executed, the
    /// window shifts by one chunk and pure noise refills the end.
    Streaming {
        /// Actions executed per call (1 ..= W).
        execute: u32,
        /// `h = W / execute` (stored so that the sampler knows its schedule without the
        /// config; it must divide 100).
        chunks: u32,
    },
}

/// A chunk sampler executes 1 ..= W actions per plan.
fn check_execute(execute: u32, window: u32) -> Result<(), Error> {
    if execute == 0 || execute > window {
        let (field, value, max) = ("execute", execute, window);
        return Err(ConfigError::OutOfRange { field, value, max }.into());
    }
    Ok(())
}

/// Largest `euler_steps` of a chunked sampler.
pub const MAX_EULER_STEPS: u32 = 1024;
/// DDPM training steps of a DP network (diffusion_policy's `num_train_timesteps`).
pub const DDPM_STEPS: u32 = 100;

impl SamplerKind {
    /// Checks the parameters against the window.
    pub fn validate(&self, window: u32) -> Result<(), Error> {
        match *self {
            SamplerKind::Shifted => Ok(()),
            SamplerKind::Chunked { execute, euler_steps } => {
                check_execute(execute, window)?;
                if euler_steps == 0 || euler_steps > MAX_EULER_STEPS {
                    let (field, value, max) = ("euler_steps", euler_steps, MAX_EULER_STEPS);
                    return Err(ConfigError::OutOfRange { field, value, max }.into());
                }
                Ok(())
            }
            SamplerKind::Ddim { execute, steps } => {
                check_execute(execute, window)?;
                if steps == 0 || steps > DDPM_STEPS {
                    let (field, value, max) = ("ddim_steps", steps, DDPM_STEPS);
                    return Err(ConfigError::OutOfRange { field, value, max }.into());
                }
                Ok(())
            }
            SamplerKind::Streaming { execute, chunks } => {
                check_execute(execute, window)?;
                if chunks != window / execute || DDPM_STEPS % chunks != 0 {
                    return Err(ConfigError::StreamingChunks { window, execute }.into());
                }
                Ok(())
            }
        }
    }

    /// A streaming sampler executing `execute` of `window` actions per call (`chunks` derived).
    pub fn streaming(window: u32, execute: u32) -> Self {
        SamplerKind::Streaming { execute, chunks: window / execute.max(1) }
    }

    /// The streaming sampler's DDPM step of window position `w` at evaluation `index` of a
    /// call: `100·(c + 1)/h − 1 − index` for its chunk `c = min(w / execute, h − 1)`
    /// (`sfp_train.sdp.start_levels`). Saturates at 0; a valid call never goes below.
    pub fn streaming_step(execute: u32, chunks: u32, w: u32, index: u32) -> u32 {
        let h = chunks.max(1);
        let chunk = (w / execute.max(1)).min(h - 1);
        (DDPM_STEPS * (chunk + 1) / h).saturating_sub(1 + index)
    }

    /// Noise values step `k` of an episode draws, for a window of `window` rows of `row`
    /// values: the whole window when the shifted sampler warms up or a chunk sampler replans,
    /// one row for every later shifted step, `(1 + 100/h)` windows at each streaming call (its
    /// start or refill block, then one block per evaluation for the posterior steps), none
    /// between calls. The device checks its injected queue against this, and golden files
    /// carry their noise in this order.
    pub fn noise_values(&self, window: u32, row: u32, k: u32) -> usize {
        let (window_len, row) = (window as usize * row as usize, row as usize);
        match *self {
            SamplerKind::Shifted if k == 0 => window_len,
            SamplerKind::Shifted => row,
            SamplerKind::Streaming { execute, chunks } if k % execute.max(1) == 0 => {
                (1 + (DDPM_STEPS / chunks.max(1)) as usize) * window_len
            }
            SamplerKind::Chunked { execute, .. } | SamplerKind::Ddim { execute, .. } if k % execute.max(1) == 0 => {
                window_len
            }
            _ => 0,
        }
    }

    /// `(execute, evaluations per plan)` of a sampler that plans whole chunks (chunked, DDIM,
    /// streaming: `100 / h` per call); `None` for the shifted sampler.
    pub fn chunking(&self) -> Option<(u32, u32)> {
        match *self {
            SamplerKind::Shifted => None,
            SamplerKind::Chunked { execute, euler_steps } => Some((execute, euler_steps)),
            SamplerKind::Ddim { execute, steps } => Some((execute, steps)),
            SamplerKind::Streaming { execute, chunks } => Some((execute, DDPM_STEPS / chunks.max(1))),
        }
    }

    /// The diffusion step of DDIM step `index` of a plan (descending: `(steps − 1 − index) ·
    /// 100 / steps`, diffusers' "leading" spacing with offset 0).
    pub fn ddim_timestep(steps: u32, index: u32) -> u32 {
        (steps.saturating_sub(1 + index)) * (DDPM_STEPS / steps.max(1))
    }

    /// How many distinct time vectors reach the network (`W`, or the evaluations per plan).
    pub fn time_vectors(&self, window: u32) -> u32 {
        self.chunking().map_or(window, |(_, per_plan)| per_plan)
    }

    /// Writes time vector `index`: `τ^index`, `[index / euler_steps; W]`, DDIM step `index`'s
    /// diffusion step `[k; W]`, or the streaming call's per-position steps at evaluation `index`.
    pub fn time_vector(&self, index: u32, out: &mut [f32]) {
        match *self {
            SamplerKind::Shifted => tau_vector(index, out),
            SamplerKind::Chunked { euler_steps, .. } => out.fill(index as f32 / euler_steps as f32),
            SamplerKind::Ddim { steps, .. } => out.fill(Self::ddim_timestep(steps, index) as f32),
            SamplerKind::Streaming { execute, chunks } => {
                for (w, t) in (0u32..).zip(out.iter_mut()) {
                    *t = Self::streaming_step(execute, chunks, w, index) as f32;
                }
            }
        }
    }

    /// `(code, execute, third field)` as stored in a blob header: the third is the chunked
    /// sampler's Euler steps, DP's DDIM steps or the streaming sampler's chunks.
    pub fn to_code(self) -> (u8, u32, u32) {
        match self {
            SamplerKind::Shifted => (0, 0, 0),
            SamplerKind::Chunked { execute, euler_steps } => (1, execute, euler_steps),
            SamplerKind::Ddim { execute, steps } => (2, execute, steps),
            SamplerKind::Streaming { execute, chunks } => (3, execute, chunks),
        }
    }

    /// Decodes a blob header's sampler fields; the chunked sampler's fields must be zero for
    /// the shifted sampler (a field that does not apply is an error, not ignored).
    pub fn from_code(code: u8, execute: u32, euler_steps: u32) -> Result<Self, Error> {
        match code {
            0 if execute != 0 => Err(Error::UnusedSamplerField { field: "execute" }),
            0 if euler_steps != 0 => Err(Error::UnusedSamplerField { field: "euler_steps" }),
            0 => Ok(SamplerKind::Shifted),
            1 => Ok(SamplerKind::Chunked { execute, euler_steps }),
            2 => Ok(SamplerKind::Ddim { execute, steps: euler_steps }),
            3 => Ok(SamplerKind::Streaming { execute, chunks: euler_steps }),
            _ => Err(Error::UnsupportedSampler { code }),
        }
    }
}

/// `ᾱ_0 … ᾱ_99` of the 100-step `squaredcos_cap_v2` schedule as diffusers computes them
/// (what `sfp_train.dp.alphas_cumprod` checks against): `β_i = min(1 − ᾱ(i+1)/ᾱ(i), 0.999)`
/// from `ᾱ(t) = cos²((t/100 + 0.008)/1.008 · π/2)` in f64, rounded to f32, `1 − β_i` in f32,
/// and their running product accumulated in f64 and rounded once per entry (PyTorch's CPU
/// `cumprod` accumulates f32 in f64). Computed where needed (once per DDIM plan, on the
/// stack), so the policy holds no table.
pub fn alphas_cumprod() -> [f32; DDPM_STEPS as usize] {
    let bar = |i: u32| {
        let c = libm::cos((i as f64 / DDPM_STEPS as f64 + 0.008) / 1.008 * core::f64::consts::FRAC_PI_2);
        c * c
    };
    let mut table = [0.0f32; DDPM_STEPS as usize];
    let mut product = 1.0f64;
    let mut previous = bar(0);
    for (i, entry) in (0u32..).zip(table.iter_mut()) {
        let next = bar(i + 1);
        let beta = (1.0 - next / previous).min(0.999) as f32;
        product *= f64::from(1.0 - beta);
        *entry = product as f32;
        previous = next;
    }
    table
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_identities() {
        let window = 16;
        for i in 1..=window {
            for w in 1..window {
                assert_eq!(tau(i, w, window), tau(i - 1, w - 1, window));
            }
        }
        // Steady state is [(W-1)/W, …, 1/W, 0]; τ^W = [1, (W-1)/W, …, 1/W] so that after a
        // shift positions 0 … W-2 sit at τ^{W-1} again; τ^0 is all zeros.
        for w in 0..window {
            assert_eq!(tau(window - 1, w, window), (window - 1 - w) as f32 / window as f32);
            assert_eq!(tau(window, w, window), (window - w) as f32 / window as f32);
            assert_eq!(tau(0, w, window), 0.0);
        }
        for w in 0..window - 1 {
            assert_eq!(tau(window, w + 1, window), tau(window - 1, w, window));
        }
    }
}
