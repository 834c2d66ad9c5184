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
