//! Noise sources for the sampler: a seeded Gaussian PRNG for deployment, and an injected
//! stream so golden tests replay exactly the noise the PyTorch reference used.

use crate::Error;

/// Fills buffers with standard-normal samples.
pub trait NoiseSource {
    /// Fills `out` with the next `out.len()` samples of the stream. On error nothing is
    /// written (the policy relies on this to stay unchanged when noise runs out).
    fn fill(&mut self, out: &mut [f32]) -> Result<(), Error>;
}

/// xoshiro128++ with Box–Muller: small state, 32-bit arithmetic (cheap on a Cortex-M4) and
/// bit-identical on every target because it uses only integer ops and `libm`.
#[derive(Clone, Debug)]
pub struct GaussianNoise {
    state: [u32; 4],
    spare: Option<f32>,
}

impl GaussianNoise {
    /// A generator seeded through SplitMix32, so nearby seeds give unrelated streams.
    pub fn new(seed: u64) -> Self {
        let mut x = (seed as u32) ^ ((seed >> 32) as u32).rotate_left(16);
        let mut state = [0u32; 4];
        for s in &mut state {
            x = x.wrapping_add(0x9e37_79b9);
            let mut z = x;
            z = (z ^ (z >> 16)).wrapping_mul(0x21f0_aaad);
            z = (z ^ (z >> 15)).wrapping_mul(0x735a_2d97);
            *s = z ^ (z >> 15);
        }
        if state == [0; 4] {
            state[0] = 1;
        }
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

/// Replays a recorded noise stream (SPEC §6 `roll.noise`, rows of `D` values in order).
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
}

impl NoiseSource for StreamNoise<'_> {
    fn fill(&mut self, out: &mut [f32]) -> Result<(), Error> {
        let rest = &self.values[self.position..];
        let taken = rest.get(..out.len()).ok_or(Error::NoiseExhausted)?;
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
