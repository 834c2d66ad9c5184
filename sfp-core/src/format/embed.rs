//! Sinusoidal embedding of docs/spec.md §4: `[sin(x f_0) … sin(x f_{h-1}), cos(x f_0) … cos(x f_{h-1})]`
//! with `f_j = exp(−j · ln(10000)/(h − 1))`, computed in f32 as PyTorch does.

/// Writes the `out.len()`-wide embedding of `x` (`out.len()` even and ≥ 4).
pub fn sinusoidal_embedding(x: f32, out: &mut [f32]) {
    let width = out.len();
    sinusoidal_embeddings(core::iter::once(x), width, out);
}

/// [`sinusoidal_embedding`] of every `x` into consecutive `width`-wide rows of `out`, each
/// frequency computed once for all of them. `libm::sincosf` gives exactly `libm::sinf` and
/// `libm::cosf` (the same reduction and kernels; tested on every f32 the time conditioning
/// meets) at the cost of one.
pub fn sinusoidal_embeddings(xs: impl Iterator<Item = f32> + Clone, width: usize, out: &mut [f32]) {
    let half = width / 2;
    // PyTorch computes the exponent step in f64 (a Python float) and the rest in f32.
    let step = -(core::f64::consts::LN_10 * 4.0 / (half as f64 - 1.0)) as f32;
    for j in 0..half {
        let frequency = libm::expf(j as f32 * step);
        for (x, row) in xs.clone().zip(out.chunks_exact_mut(width)) {
            let (s, c) = libm::sincosf(x * frequency);
            row[j] = s;
            row[half + j] = c;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `sincosf(x) == (sinf(x), cosf(x))` bit for bit on every `step`-th f32 of `|x| ≤ 1024`.
    fn check_sincos(step: usize) {
        let top = 1024.0f32.to_bits();
        for sign in [0u32, 0x8000_0000] {
            for b in (0..=top).step_by(step) {
                let x = f32::from_bits(b | sign);
                let (s, c) = libm::sincosf(x);
                assert!(s.to_bits() == libm::sinf(x).to_bits() && c.to_bits() == libm::cosf(x).to_bits(), "{x:e}");
            }
        }
    }

    #[test]
    fn sincos_is_sin_and_cos() {
        check_sincos(997);
    }

    /// Every f32 with `|x| ≤ 1024` (about 2.2·10⁹; a few minutes in release):
    /// `cargo test --release -p sfp-core sincos_exhaustive -- --ignored`.
    #[test]
    #[ignore]
    fn sincos_exhaustive() {
        check_sincos(1);
    }

    #[test]
    fn rows_are_single_embeddings() {
        let xs = [0.0f32, 1.0, 37.5, 99.9];
        let mut rows = [0.0; 4 * 32];
        sinusoidal_embeddings(xs.iter().copied(), 32, &mut rows);
        for (x, row) in xs.iter().zip(rows.chunks_exact(32)) {
            let half = 16;
            let step = -(core::f64::consts::LN_10 * 4.0 / (half as f64 - 1.0)) as f32;
            for j in 0..half {
                let arg = x * libm::expf(j as f32 * step);
                assert_eq!(row[j].to_bits(), libm::sinf(arg).to_bits());
                assert_eq!(row[half + j].to_bits(), libm::cosf(arg).to_bits());
            }
        }
    }

    #[test]
    fn first_frequency_is_one_last_is_ten_thousandth() {
        let mut e = [0.0; 8];
        sinusoidal_embedding(2.0, &mut e);
        assert!((e[0] - libm::sinf(2.0)).abs() < 1e-7);
        assert!((e[4] - libm::cosf(2.0)).abs() < 1e-7);
        assert!((e[3] - libm::sinf(2.0e-4)).abs() < 1e-7);
        assert!((e[7] - libm::cosf(2.0e-4)).abs() < 1e-7);
    }
}
