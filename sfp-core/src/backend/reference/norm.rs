//! GroupNorm over a `[channels, length]` activation, PyTorch semantics (biased variance).

/// GroupNorm's epsilon (PyTorch's default, used by every docs/spec.md §4 block).
pub const GROUP_NORM_EPS: f32 = 1e-5;

/// Normalises each group of `channels / groups` channels over all of its values, then applies
/// the per-channel affine `gamma`, `beta`. Two passes (mean, then variance) keep f32 accurate.
pub fn group_norm_in_place(x: &mut [f32], channels: usize, groups: usize, gamma: &[f32], beta: &[f32]) {
    debug_assert!(channels % groups == 0 && x.len() % channels == 0);
    let length = x.len() / channels;
    let per_group = channels / groups;
    for (g, group) in x.chunks_exact_mut(per_group * length).enumerate() {
        let n = group.len() as f32;
        let mean = group.iter().sum::<f32>() / n;
        let var = group.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
        let inv_std = 1.0 / libm::sqrtf(var + GROUP_NORM_EPS);
        for (c, row) in group.chunks_exact_mut(length).enumerate() {
            let channel = g * per_group + c;
            let scale = gamma[channel] * inv_std;
            let shift = beta[channel] - mean * scale;
            for v in row {
                *v = *v * scale + shift;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_group_gets_zero_mean_unit_variance_then_affine() {
        // 4 channels, 2 groups, length 2.
        let mut x = [1.0, 3.0, 5.0, 7.0, 10.0, 10.0, 20.0, 20.0];
        group_norm_in_place(&mut x, 4, 2, &[1.0, 2.0, 1.0, 1.0], &[0.0, 0.0, 0.0, 1.0]);
        let z = 1.0 / libm::sqrtf(5.0 + GROUP_NORM_EPS);
        let expected = [-3.0 * z, -z, 2.0 * z, 6.0 * z];
        for (a, e) in x[..4].iter().zip(expected) {
            assert!((a - e).abs() < 1e-6, "{a} vs {e}");
        }
        let z2 = 1.0 / libm::sqrtf(25.0 + GROUP_NORM_EPS);
        assert!((x[4] + 5.0 * z2).abs() < 1e-6);
        assert!((x[7] - (5.0 * z2 + 1.0)).abs() < 1e-6);
    }
}
