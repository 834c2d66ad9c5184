//! Integer kernels: scalar references. They accumulate exactly in `i64` and hand each output's
//! accumulator to an epilogue closure, so the same loop serves fixed-point requantisation and
//! the f32 GroupNorm epilogue. Integer sums do not depend on order, so any faster kernel that
//! avoids overflow is bit-exact to these by construction; the property tests check it.

use super::Conv1dShape;
use crate::quant::Activation;

/// `Conv1d` accumulators: `emit(o, p, Σ_i Σ_j w[o, i, j] · x[i, p·stride + j − padding])`.
/// `x` is `[cin, len]`, `weight` `[cout, cin, k]` (PyTorch layout).
pub fn conv1d_acc<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    mut emit: impl FnMut(usize, usize, i64),
) {
    let out_len = s.conv_out_len(len);
    for (o, w_o) in weight.chunks_exact(s.cin * s.kernel).enumerate().take(s.cout) {
        for p in 0..out_len {
            let mut acc = 0i64;
            for (x_i, w_oi) in x.chunks_exact(len).zip(w_o.chunks_exact(s.kernel)) {
                for (j, &w) in w_oi.iter().enumerate() {
                    let pos = p * s.stride + j;
                    if pos >= s.padding && pos - s.padding < len {
                        acc += w as i64 * x_i[pos - s.padding].widen() as i64;
                    }
                }
            }
            emit(o, p, acc);
        }
    }
}

/// `ConvTranspose1d` accumulators, output-stationary: output `p` gathers every `x[i, l]` with
/// `l·stride + j − padding = p`. `weight` is `[cin, cout, k]` (PyTorch layout).
pub fn conv_transpose1d_acc<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    mut emit: impl FnMut(usize, usize, i64),
) {
    let out_len = s.transpose_out_len(len);
    for o in 0..s.cout {
        for p in 0..out_len {
            let mut acc = 0i64;
            for (x_i, w_i) in x.chunks_exact(len).zip(weight.chunks_exact(s.cout * s.kernel)) {
                let w_io = &w_i[o * s.kernel..(o + 1) * s.kernel];
                for (j, &w) in w_io.iter().enumerate() {
                    let shifted = p + s.padding;
                    if shifted >= j && (shifted - j) % s.stride == 0 {
                        let l = (shifted - j) / s.stride;
                        if l < len {
                            acc += w as i64 * x_i[l].widen() as i64;
                        }
                    }
                }
            }
            emit(o, p, acc);
        }
    }
}

/// `Σ_i w[i] · x[i]` exactly.
pub fn dot_acc(weight: &[i8], x: &[i16]) -> i64 {
    weight.iter().zip(x).map(|(&w, &v)| w as i64 * v as i64).sum()
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;
    use std::vec;
    use std::vec::Vec;

    use super::*;
    use crate::testing::conv_shape;

    /// Small integers: every partial sum stays below 2^24, so the f32 reference kernels
    /// compute these convolutions exactly and are an oracle for the integer ones.
    fn small_case(transpose: bool) -> impl Strategy<Value = (Conv1dShape, usize, Vec<i16>, Vec<i8>)> {
        conv_shape(transpose, 8, 12).prop_flat_map(|(s, len)| {
            let x = prop::collection::vec(-100i16..=100, s.cin * len);
            (Just(s), Just(len), x, prop::collection::vec(-127i8..=127, s.cout * s.cin * s.kernel))
        })
    }

    fn f32s<T: Copy + Into<f32>>(v: &[T]) -> Vec<f32> {
        v.iter().map(|&a| a.into()).collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]

        #[test]
        fn conv_accumulators_match_the_f32_reference_exactly((s, len, x, w) in small_case(false)) {
            let out_len = s.conv_out_len(len);
            let mut reference = vec![0.0f32; s.cout * out_len];
            crate::backend::reference::conv1d(&s, &f32s(&x), len, &f32s(&w), &vec![0.0; s.cout], &mut reference);
            let mut seen = 0;
            conv1d_acc(&s, &x, len, &w, |o, p, acc| {
                assert_eq!(acc as f32, reference[o * out_len + p], "{s:?} o{o} p{p}");
                seen += 1;
            });
            prop_assert_eq!(seen, s.cout * out_len);
        }

        #[test]
        fn transposed_accumulators_match_the_f32_reference_exactly((s, len, x, w) in small_case(true)) {
            let out_len = s.transpose_out_len(len);
            let mut reference = vec![0.0f32; s.cout * out_len];
            crate::backend::reference::conv_transpose1d(&s, &f32s(&x), len, &f32s(&w), &vec![0.0; s.cout], &mut reference);
            let mut seen = 0;
            conv_transpose1d_acc(&s, &x, len, &w, |o, p, acc| {
                assert_eq!(acc as f32, reference[o * out_len + p], "{s:?} o{o} p{p}");
                seen += 1;
            });
            prop_assert_eq!(seen, s.cout * out_len);
        }
    }
}
