//! Strategies the property tests share (proptest draws the cases and shrinks a failure to
//! its smallest shape).

use std::vec::Vec;

use proptest::prelude::*;

use crate::backend::Conv1dShape;
use crate::quant::Activation;

/// A convolution shape and input length with at least one output: kernels 1, 3, 5, 7 and
/// padding up to half the kernel for a plain convolution; also kernels 2 and 4 (the UNet's
/// upsampling), strides up to 3 and padding up to `kernel − 1` for a transposed one; up to
/// `max_channels` in and out, lengths up to `max_len`.
pub fn conv_shape(transpose: bool, max_channels: usize, max_len: usize) -> impl Strategy<Value = (Conv1dShape, usize)> {
    let kernels: &[usize] = if transpose { &[1, 2, 3, 4, 5, 7] } else { &[1, 3, 5, 7] };
    let strides = if transpose { 1..=3usize } else { 1..=2usize };
    (prop::sample::select(kernels), strides, 1..=max_channels, 1..=max_channels, 1..=max_len)
        .prop_flat_map(move |(kernel, stride, cin, cout, len)| {
            let max_padding = if transpose { kernel - 1 } else { kernel / 2 };
            (Just(kernel), Just(stride), Just(cin), Just(cout), Just(len), 0..=max_padding)
        })
        .prop_map(|(kernel, stride, cin, cout, len, padding)| (Conv1dShape { cin, cout, kernel, stride, padding }, len))
        .prop_filter("at least one output position", move |(s, len)| {
            if transpose {
                (len - 1) * s.stride + s.kernel > 2 * s.padding
            } else {
                len + 2 * s.padding >= s.kernel
            }
        })
}

/// `n` values in `[-1, 1)`.
pub fn values(n: usize) -> impl Strategy<Value = Vec<f32>> {
    prop::collection::vec(-1.0f32..1.0, n)
}

/// `n` int8 weights over the whole `i8` range (the exporter writes ±127; a blob may hold −128),
/// the extremes drawn often.
pub fn weights(n: usize) -> impl Strategy<Value = Vec<i8>> {
    prop::collection::vec(prop_oneof![Just(127i8), Just(-128i8), any::<i8>()], n)
}

/// `n` activations over the whole symmetric range, the extremes drawn often (where an `i32`
/// accumulator would overflow without the kernels' runs).
pub fn activations<A: Activation + 'static>(n: usize) -> impl Strategy<Value = Vec<A>> {
    let max = A::MAX as i64;
    let value = prop_oneof![Just(max), Just(-max), -max..=max];
    prop::collection::vec(value.prop_map(A::saturate), n)
}

/// The f32 conformance suite of one backend: its convolution, transposed convolution, Linear,
/// GroupNorm and Mish against the references on random shapes (every `cout` and `cin·k`
/// remainder of 8, strides, paddings), the weights in the backend's
/// [`crate::backend::Kernels::WEIGHT_LAYOUT`] (packed for it as [`crate::Model::packed`] packs
/// them), garbage in the outputs and scratch beforehand. Convolutions and Linears equal the
/// references' values (a zero sum may differ in sign), GroupNorm and Mish bit for bit.
/// Instantiated once per backend in `backend/mod.rs` (the integer kernels' suite is
/// `backend::kernel_check`, which the boards run too).
macro_rules! f32_kernel_conformance {
    ($name:ident, $backend:ty, $cases:expr) => {
        mod $name {
            use proptest::prelude::*;
            use std::vec;
            use std::vec::Vec;

            use crate::backend::layout::{pack_blocked8, pack_transposed_blocked8};
            use crate::backend::{reference, Kernels, WeightLayout};
            use crate::testing::{conv_shape, values};

            type K = $backend;

            /// A `[rows, n]` weight in `K`'s layout.
            fn in_layout(w: &[f32], rows: usize, n: usize) -> Vec<f32> {
                match K::WEIGHT_LAYOUT {
                    WeightLayout::Torch => w.to_vec(),
                    WeightLayout::Blocked8 => {
                        let mut packed = vec![f32::NAN; w.len()];
                        pack_blocked8(w, rows, n, &mut packed);
                        packed
                    }
                }
            }

            proptest! {
                #![proptest_config(ProptestConfig::with_cases($cases))]

                #[test]
                fn conv1d_equals_reference((s, len, [x, w, b]) in conv_shape(false, 40, 20).prop_flat_map(|(s, len)| {
                    let parts = [s.cin * len, s.cout * s.cin * s.kernel, s.cout];
                    (Just(s), Just(len), parts.map(values))
                })) {
                    let out_len = s.conv_out_len(len);
                    let mut want = vec![0.0; s.cout * out_len];
                    reference::conv1d(&s, &x, len, &w, &b, &mut want);
                    let w = in_layout(&w, s.cout, s.cin * s.kernel);
                    let mut cols = vec![7.0; crate::backend::conv_scratch(&s, len, false).f32_words];
                    let mut got = vec![7.0; s.cout * out_len];
                    K::conv1d(&s, &x, len, &w, &b, &mut got, &mut cols);
                    prop_assert!(got == want, "{s:?} len {len}");
                }

                #[test]
                fn conv_transpose1d_equals_reference((s, len, [x, w, b]) in conv_shape(true, 40, 20).prop_flat_map(|(s, len)| {
                    let parts = [s.cin * len, s.cin * s.cout * s.kernel, s.cout];
                    (Just(s), Just(len), parts.map(values))
                })) {
                    let out_len = s.transpose_out_len(len);
                    let mut want = vec![0.0; s.cout * out_len];
                    reference::conv_transpose1d(&s, &x, len, &w, &b, &mut want);
                    let w = match K::WEIGHT_LAYOUT {
                        WeightLayout::Torch => w,
                        WeightLayout::Blocked8 => {
                            let mut packed = vec![f32::NAN; w.len()];
                            pack_transposed_blocked8(&w, (s.cin, s.cout, s.kernel), &mut packed);
                            packed
                        }
                    };
                    let mut scratch = vec![7.0; crate::backend::conv_scratch(&s, len, true).f32_words];
                    let mut got = vec![7.0; s.cout * out_len];
                    K::conv_transpose1d(&s, &x, len, &w, &b, &mut got, &mut scratch);
                    prop_assert!(got == want, "{s:?} len {len}");
                }

                #[test]
                fn linear_equals_reference((rows, x, w, b) in (1usize..40, 1usize..70).prop_flat_map(|(rows, n)| {
                    (Just(rows), values(n), values(rows * n), values(rows))
                })) {
                    let mut want = vec![0.0; rows];
                    reference::linear(&x, &w, &b, &mut want);
                    let w = in_layout(&w, rows, x.len());
                    let mut got = vec![7.0; rows];
                    K::linear(&x, &w, &b, &mut got);
                    prop_assert!(got == want);
                }

                #[test]
                fn group_norm_equals_reference((channels, x, gamma, beta) in (1usize..9, 1usize..20).prop_flat_map(|(per, len)| {
                    let channels = 8 * per;
                    (Just(channels), values(channels * len), values(channels), values(channels))
                })) {
                    let mut want = x.clone();
                    reference::group_norm_in_place(&mut want, channels, 8, &gamma, &beta);
                    let mut got = x;
                    K::group_norm_in_place(&mut got, channels, 8, &gamma, &beta);
                    prop_assert!(got.iter().zip(&want).all(|(g, w)| g.to_bits() == w.to_bits()));
                }

                #[test]
                fn mish_equals_reference(x in prop::collection::vec(-20.0f32..20.0, 0..70)) {
                    let mut want = x.clone();
                    reference::mish_in_place(&mut want);
                    let mut got = x;
                    K::mish_in_place(&mut got);
                    prop_assert!(got.iter().zip(&want).all(|(g, w)| g.to_bits() == w.to_bits()));
                }
            }
        }
    };
}
pub(crate) use f32_kernel_conformance;
