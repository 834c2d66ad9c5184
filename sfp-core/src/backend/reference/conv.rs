//! 1-D convolution and transposed convolution, PyTorch semantics and weight layouts.

use crate::tensor::Conv1dShape;

/// `Conv1d`: `out[o, p] = bias[o] + Σ_i Σ_j weight[o, i, j] · x[i, p·stride + j − padding]`,
/// zero outside the input. `x` is `[cin, len]`, `weight` `[cout, cin, kernel]`,
/// `out` `[cout, conv_out_len(len)]`.
pub fn conv1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32]) {
    let out_len = s.conv_out_len(len);
    debug_assert_eq!(x.len(), s.cin * len);
    debug_assert_eq!(weight.len(), s.cout * s.cin * s.kernel);
    debug_assert_eq!(out.len(), s.cout * out_len);
    for ((row, &b), w_o) in out.chunks_exact_mut(out_len).zip(bias).zip(weight.chunks_exact(s.cin * s.kernel)) {
        row.fill(b);
        for (x_i, w_oi) in x.chunks_exact(len).zip(w_o.chunks_exact(s.kernel)) {
            for (j, &w) in w_oi.iter().enumerate() {
                // Output positions p whose tap lands inside the input:
                // 0 <= p·stride + j − padding < len.
                let lo = s.padding.saturating_sub(j).div_ceil(s.stride);
                let hi = (len + s.padding).saturating_sub(j).div_ceil(s.stride).min(out_len);
                if lo >= hi {
                    continue;
                }
                let src = x_i[lo * s.stride + j - s.padding..].iter().step_by(s.stride);
                for (r, &xv) in row[lo..hi].iter_mut().zip(src) {
                    *r += w * xv;
                }
            }
        }
    }
}

/// `ConvTranspose1d`: every input value scatters `x[i, l] · weight[i, o, j]` to output position
/// `l·stride + j − padding`. `x` is `[cin, len]`, `weight` `[cin, cout, kernel]` (PyTorch's
/// layout for transposed convolutions), `out` `[cout, transpose_out_len(len)]`.
pub fn conv_transpose1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32]) {
    let out_len = s.transpose_out_len(len);
    debug_assert_eq!(x.len(), s.cin * len);
    debug_assert_eq!(weight.len(), s.cin * s.cout * s.kernel);
    debug_assert_eq!(out.len(), s.cout * out_len);
    for (row, &b) in out.chunks_exact_mut(out_len).zip(bias) {
        row.fill(b);
    }
    for (x_i, w_i) in x.chunks_exact(len).zip(weight.chunks_exact(s.cout * s.kernel)) {
        for (row, w_io) in out.chunks_exact_mut(out_len).zip(w_i.chunks_exact(s.kernel)) {
            for (l, &xv) in x_i.iter().enumerate() {
                for (j, &w) in w_io.iter().enumerate() {
                    let dst = l * s.stride + j;
                    if dst >= s.padding && dst - s.padding < out_len {
                        row[dst - s.padding] += xv * w;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct evaluation of the defining sum, one output at a time.
    fn conv_naive(s: &Conv1dShape, x: &[f32], len: usize, w: &[f32], b: &[f32]) -> [f32; 64] {
        let out_len = s.conv_out_len(len);
        let mut out = [0.0; 64];
        for o in 0..s.cout {
            for p in 0..out_len {
                let mut acc = b[o];
                for i in 0..s.cin {
                    for j in 0..s.kernel {
                        let pos = (p * s.stride + j) as isize - s.padding as isize;
                        if pos >= 0 && (pos as usize) < len {
                            acc += w[(o * s.cin + i) * s.kernel + j] * x[i * len + pos as usize];
                        }
                    }
                }
                out[o * out_len + p] = acc;
            }
        }
        out
    }

    fn ramp(n: usize, k: f32) -> [f32; 64] {
        let mut v = [0.0; 64];
        for (i, x) in v.iter_mut().take(n).enumerate() {
            *x = libm::sinf(i as f32 * k + 0.3);
        }
        v
    }

    #[test]
    fn conv_matches_definition_for_strides_paddings_and_wide_kernels() {
        for (cin, cout, kernel, stride, padding, len) in
            [(2, 3, 3, 1, 1, 8), (3, 2, 3, 2, 1, 8), (1, 2, 7, 1, 3, 5), (2, 2, 5, 1, 2, 4), (2, 1, 1, 1, 0, 6)]
        {
            let s = Conv1dShape { cin, cout, kernel, stride, padding };
            let x = ramp(cin * len, 0.7);
            let w = ramp(cout * cin * kernel, 1.3);
            let b = ramp(cout, 2.1);
            let out_len = s.conv_out_len(len);
            let mut out = [0.0; 64];
            conv1d(&s, &x[..cin * len], len, &w[..cout * cin * kernel], &b[..cout], &mut out[..cout * out_len]);
            let expected = conv_naive(&s, &x, len, &w, &b);
            for i in 0..cout * out_len {
                assert!((out[i] - expected[i]).abs() < 1e-5, "{s:?} at {i}");
            }
        }
    }

    #[test]
    fn transpose_is_the_adjoint_of_conv() {
        // <conv(x), y> == <x, convT(y)> with the same weights (zero bias), which pins the
        // transposed kernel's indexing to the plain one's.
        let s = Conv1dShape { cin: 3, cout: 2, kernel: 4, stride: 2, padding: 1 };
        let (len_small, len_big) = (4, 8);
        assert_eq!(s.transpose_out_len(len_small), len_big);
        assert_eq!(s.conv_out_len(len_big), len_small);
        // Conv from 2 channels (big) to 3 (small): weight [3, 2, 4]; the transpose maps back.
        let conv_s = Conv1dShape { cin: 2, cout: 3, ..s };
        let w = ramp(3 * 2 * 4, 0.9);
        let x_big = ramp(2 * len_big, 0.4);
        let y_small = ramp(3 * len_small, 1.7);
        let mut conv_out = [0.0; 12];
        conv1d(&conv_s, &x_big[..16], len_big, &w[..24], &[0.0; 3], &mut conv_out);
        let mut t_out = [0.0; 16];
        conv_transpose1d(&s, &y_small[..12], len_small, &w[..24], &[0.0; 2], &mut t_out);
        let lhs: f32 = conv_out.iter().zip(&y_small[..12]).map(|(a, b)| a * b).sum();
        let rhs: f32 = x_big[..16].iter().zip(&t_out).map(|(a, b)| a * b).sum();
        assert!((lhs - rhs).abs() < 1e-4, "{lhs} vs {rhs}");
    }
}
