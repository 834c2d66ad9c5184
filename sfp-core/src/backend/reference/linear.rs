//! Fully connected layer with PyTorch's `[out, in]` weight layout.

/// `out[o] = bias[o] + Σ_i weight[o, i] · input[i]`.
///
/// Lengths must agree (`weight.len() == out.len() * input.len()`); callers check shapes once
/// when the model is loaded, so this only debug-asserts.
pub fn linear(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
    debug_assert_eq!(weight.len(), out.len() * input.len());
    debug_assert_eq!(bias.len(), out.len());
    for ((o, row), &b) in out.iter_mut().zip(weight.chunks_exact(input.len())).zip(bias) {
        *o = b + row.iter().zip(input).map(|(w, x)| w * x).sum::<f32>();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_matrix() {
        let w = [1.0, 2.0, 3.0, -1.0, 0.5, 0.0];
        let mut out = [0.0; 2];
        linear(&[1.0, 1.0, 2.0], &w, &[0.5, -0.5], &mut out);
        assert_eq!(out, [0.5 + 1.0 + 2.0 + 6.0, -0.5 - 1.0 + 0.5]);
    }
}
