//! Noise sources for the sampler: a seeded Gaussian PRNG for deployment, and an injected
//! stream so golden tests replay exactly the noise the PyTorch reference used.

use crate::Error;

/// Largest magnitude a noise value may have (defined beside the error that reports it,
/// `error.rs`, so that the error imports nothing above it).
pub use crate::error::NOISE_LIMIT;

/// SplitMix32's finaliser: a bijection of `u32` (xor-shifts and odd multipliers invert).
fn mix32(mut z: u32) -> u32 {
    z = (z ^ (z >> 16)).wrapping_mul(0x21f0_aaad);
    z = (z ^ (z >> 15)).wrapping_mul(0x735a_2d97);
    z ^ (z >> 15)
}

/// Every value is finite and within ±[`NOISE_LIMIT`]; otherwise the index of the first that
/// is not ([`Error::NoiseOutOfRange`]). Sources of recorded noise run it *before* they consume
/// anything, so a refused step leaves them where they were.
pub fn check_noise<'a>(values: impl IntoIterator<Item = &'a f32>) -> Result<(), Error> {
    match values.into_iter().position(|v| v.is_nan() || v.abs() > NOISE_LIMIT) {
        Some(index) => Err(Error::NoiseOutOfRange { index: index as u32 }),
        None => Ok(()),
    }
}

/// Fills buffers with standard-normal samples.
pub trait NoiseSource {
    /// Fills `out` with the next `out.len()` samples of the stream. On error nothing is
    /// written and nothing is consumed: a source that holds recorded values refuses values
    /// outside [`check_noise`]'s range before it takes them, so the policy and the stream both
    /// stay as they were when noise runs out or a bad value comes.
    fn fill(&mut self, out: &mut [f32]) -> Result<(), Error>;
}

/// xoshiro128++ with Box–Muller: small state, 32-bit arithmetic (cheap on a Cortex-M4) and
/// bit-identical on every target because it uses only integer ops and `libm`.
#[derive(Clone, Debug)]
pub struct GaussianNoise {
    state: [u32; 4],
    spare: Option<f32>,
}

/// SplitMix32's increment (the golden ratio).
const GOLDEN: u32 = 0x9e37_79b9;

impl GaussianNoise {
    /// A generator seeded through SplitMix32, so nearby seeds give unrelated streams.
    ///
    /// All 64 bits of the seed count, and distinct seeds give distinct states: the low half
    /// fills the state through SplitMix32 (`state[0]` alone is a bijection of it), and the
    /// high half is mixed into `state[2]` through a bijection that maps 0 to 0, so seeds below
    /// 2^32 keep the streams they had when only the low half was used (the bundled results'
    /// seeds among them). No seed gives the all-zero state xoshiro cannot leave (tested).
    pub fn new(seed: u64) -> Self {
        let (low, high) = (seed as u32, (seed >> 32) as u32);
        let mut x = low;
        let mut state = [0u32; 4];
        for s in &mut state {
            x = x.wrapping_add(GOLDEN);
            *s = mix32(x);
        }
        state[2] ^= mix32(high) ^ mix32(0);
        Self { state, spare: None }
    }

    /// Next raw 32-bit output.
    pub fn next_u32(&mut self) -> u32 {
        let s = &mut self.state;
        let result = s[0].wrapping_add(s[3]).rotate_left(7).wrapping_add(s[0]);
        let t = s[1] << 9;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(11);
        result
    }

    /// Next standard-normal sample.
    pub fn next_gaussian(&mut self) -> f32 {
        if let Some(z) = self.spare.take() {
            return z;
        }
        const SCALE: f32 = 1.0 / (1u32 << 24) as f32;
        // u1 in (0, 1] keeps the logarithm finite; u2 in [0, 1).
        let u1 = ((self.next_u32() >> 8) + 1) as f32 * SCALE;
        let u2 = (self.next_u32() >> 8) as f32 * SCALE;
        let r = libm::sqrtf(-2.0 * libm::logf(u1));
        let angle = 2.0 * core::f32::consts::PI * u2;
        self.spare = Some(r * libm::sinf(angle));
        r * libm::cosf(angle)
    }
}

impl NoiseSource for GaussianNoise {
    fn fill(&mut self, out: &mut [f32]) -> Result<(), Error> {
        for v in out {
            *v = self.next_gaussian();
        }
        Ok(())
    }
}

/// Replays a recorded noise stream (docs/spec.md §6 `roll.noise`, rows of `D` values in order).
#[derive(Clone, Debug)]
pub struct StreamNoise<'a> {
    values: &'a [f32],
    position: usize,
}

impl<'a> StreamNoise<'a> {
    /// Replays `values` from the start.
    pub fn new(values: &'a [f32]) -> Self {
        Self { values, position: 0 }
    }

    /// Values not yet consumed.
    pub fn remaining(&self) -> usize {
        self.values.len() - self.position
    }
}

impl NoiseSource for StreamNoise<'_> {
    fn fill(&mut self, out: &mut [f32]) -> Result<(), Error> {
        let rest = &self.values[self.position..];
        let taken = rest.get(..out.len()).ok_or(Error::NoiseExhausted)?;
        check_noise(taken)?;
        out.copy_from_slice(taken);
        self.position += out.len();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_moments_and_determinism() {
        let mut a = GaussianNoise::new(7);
        let mut b = GaussianNoise::new(7);
        let n = 20_000;
        let (mut sum, mut sq) = (0.0f64, 0.0f64);
        for _ in 0..n {
            let z = a.next_gaussian();
            assert_eq!(z.to_bits(), b.next_gaussian().to_bits());
            sum += z as f64;
            sq += (z * z) as f64;
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
        assert_ne!(GaussianNoise::new(8).next_gaussian(), GaussianNoise::new(7).next_gaussian());
    }

    #[test]
    fn seeds_use_all_64_bits() {
        let first = |seed: u64| GaussianNoise::new(seed).state;
        // Pairs the old 32-bit fold made equal.
        assert_ne!(first(1 << 32), first(1 << 16));
        assert_ne!(first(u64::MAX), first(0));
        assert_ne!(first(7 | 1 << 40), first(7));
        // Seeds below 2^32 keep the streams of the 32-bit seeding (the bundled results').
        for seed in [0u64, 1, 1000, 1049, 0xffff_ffff] {
            let mut x = seed as u32;
            let old: [u32; 4] = core::array::from_fn(|_| {
                x = x.wrapping_add(GOLDEN);
                mix32(x)
            });
            assert_eq!(first(seed), old, "seed {seed}");
        }
    }

    #[test]
    fn no_seed_gives_the_all_zero_state() {
        // state[0] = mix32(low + GOLDEN) is zero only for low = -GOLDEN (mix32 is a bijection
        // with mix32(0) = 0); that low's state[1] = mix32(GOLDEN) is not zero, and state[1]
        // does not depend on the high half.
        let low = GOLDEN.wrapping_neg();
        assert_eq!(mix32(low.wrapping_add(GOLDEN)), 0);
        assert_ne!(GaussianNoise::new(low as u64).state[1], 0);
    }

    #[test]
    fn a_stream_refuses_a_bad_value_without_consuming_it() {
        let data = [0.5, f32::NAN, 1.0, 2.0];
        let mut s = StreamNoise::new(&data);
        let mut two = [7.0; 2];
        assert_eq!(s.fill(&mut two), Err(Error::NoiseOutOfRange { index: 1 }));
        assert_eq!((s.remaining(), two), (4, [7.0; 2]), "nothing consumed or written");
        assert_eq!(s.fill(&mut two), Err(Error::NoiseOutOfRange { index: 1 }), "the same refusal again");
        let mut one = [0.0; 1];
        s.fill(&mut one).unwrap();
        assert_eq!((one, s.remaining()), ([0.5], 3));
        assert_eq!(check_noise(&[0.0, -NOISE_LIMIT, NOISE_LIMIT]), Ok(()));
        assert_eq!(check_noise(&[0.0, 65.0]), Err(Error::NoiseOutOfRange { index: 1 }));
        assert_eq!(check_noise(&[f32::NEG_INFINITY]), Err(Error::NoiseOutOfRange { index: 0 }));
    }

    #[test]
    fn stream_replays_then_reports_exhaustion() {
        let data = [1.0, 2.0, 3.0];
        let mut s = StreamNoise::new(&data);
        let mut two = [0.0; 2];
        s.fill(&mut two).unwrap();
        assert_eq!(two, [1.0, 2.0]);
        assert_eq!(s.fill(&mut two), Err(Error::NoiseExhausted));
        let mut one = [0.0; 1];
        s.fill(&mut one).unwrap();
        assert_eq!(one, [3.0]);
    }
}
