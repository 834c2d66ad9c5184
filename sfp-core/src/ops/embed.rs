//! Sinusoidal embedding of SPEC §4: `[sin(x f_0) … sin(x f_{h-1}), cos(x f_0) … cos(x f_{h-1})]`
//! with `f_j = exp(−j · ln(10000)/(h − 1))`, computed in f32 as PyTorch does.

/// Writes the `out.len()`-wide embedding of `x` (`out.len()` even and ≥ 4).
pub fn sinusoidal_embedding(x: f32, out: &mut [f32]) {
    let half = out.len() / 2;
    // PyTorch computes the exponent step in f64 (a Python float) and the rest in f32.
    let step = -(core::f64::consts::LN_10 * 4.0 / (half as f64 - 1.0)) as f32;
    let (sin_part, cos_part) = out.split_at_mut(half);
    for (j, (s, c)) in sin_part.iter_mut().zip(cos_part).enumerate() {
        let arg = x * libm::expf(j as f32 * step);
        *s = libm::sinf(arg);
        *c = libm::cosf(arg);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
