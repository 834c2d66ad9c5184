//! The scalar reference kernels, one file per operation, and [`Reference`], the backend made of
//! them: the oracle every other backend is tested against. Channel-major activations
//! (`[channels, length]`, PyTorch's layout) and PyTorch's weight layouts, so every kernel can be
//! checked against PyTorch directly.
//!
//! - f32: [`conv1d`], [`conv_transpose1d`] (`conv.rs`; their geometry, [`Conv1dShape`], is a
//!   tensor fact in `tensor.rs`), [`linear()`]
//!   (`linear.rs`), [`group_norm_in_place`] (`norm.rs`), [`mish`] (`activation.rs`), the
//!   observation encoder's [`conv2d`] and [`spatial_softmax`] (`conv2d.rs`);
//! - integer: [`conv1d_acc`], [`conv_transpose1d_acc`], [`dot_acc`] (`integer.rs`) and the
//!   encoder's [`conv2d_acc`] (`conv2d.rs`), exact `i64` sums handed to an epilogue.

mod activation;
mod conv;
mod conv2d;
mod integer;
mod linear;
mod norm;

pub use crate::tensor::{Conv1dShape, Conv2dShape};
pub use activation::{mish, mish_in_place};
pub use conv::{conv1d, conv_transpose1d};
pub use conv2d::{conv2d, conv2d_acc, gather_columns, grid, spatial_softmax, spatial_softmax_of};
pub use integer::{conv1d_acc, conv_transpose1d_acc, dot_acc};
pub use linear::linear;
pub use norm::{group_norm_in_place, GROUP_NORM_EPS};

use super::Kernels;
use crate::quant::{self, Activation, MishTable};

/// Plain scalar kernels (no scratch, no tiling), exactly the definitions.
#[derive(Clone, Copy, Debug, Default)]
pub struct Reference;

impl Kernels for Reference {
    type Fallback = Reference;

    fn conv1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32], _: &mut [f32]) {
        conv1d(s, x, len, weight, bias, out);
    }

    fn conv_transpose1d(
        s: &Conv1dShape,
        x: &[f32],
        len: usize,
        weight: &[f32],
        bias: &[f32],
        out: &mut [f32],
        _: &mut [f32],
    ) {
        conv_transpose1d(s, x, len, weight, bias, out);
    }

    fn linear(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
        linear(input, weight, bias, out);
    }

    fn conv2d(s: &Conv2dShape, x: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
        conv2d(s, x, weight, bias, out);
    }

    fn conv2d_acc<A: Activation>(
        s: &Conv2dShape,
        x: &[A],
        weight: &[i8],
        _: &mut [i16],
        emit: impl FnMut(usize, usize, i64),
    ) {
        conv2d_acc(s, x, weight, emit);
    }

    fn conv1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        _: &mut [i16],
        emit: impl FnMut(usize, usize, i64),
    ) {
        conv1d_acc(s, x, len, weight, emit);
    }

    fn conv_transpose1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        _: (&mut [i16], &mut [i8]),
        emit: impl FnMut(usize, usize, i64),
    ) {
        conv_transpose1d_acc(s, x, len, weight, emit);
    }

    fn linear_acc(weight: &[i8], x: &[i16], _: &mut [i16], mut emit: impl FnMut(usize, i64)) {
        for (o, row) in weight.chunks_exact(x.len().max(1)).enumerate() {
            emit(o, dot_acc(row, x));
        }
    }

    fn group_norm_in_place(x: &mut [f32], channels: usize, groups: usize, gamma: &[f32], beta: &[f32]) {
        group_norm_in_place(x, channels, groups, gamma, beta)
    }

    fn mish_in_place(values: &mut [f32]) {
        mish_in_place(values)
    }

    fn requantize_activations<A: Activation>(values: &mut [A], multiplier: i32, shift: i32) {
        for v in values {
            *v = quant::requantize_activation(*v, multiplier, shift);
        }
    }

    fn mish_film_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        len: usize,
        (scale, bias): (&[f32], &[f32]),
        inv_scale: f32,
        out: &mut [A],
    ) {
        for (((q_row, e_row), &s), &b) in out.chunks_exact_mut(len).zip(e.chunks_exact(len)).zip(scale).zip(bias) {
            for (q, &v) in q_row.iter_mut().zip(e_row) {
                *q = quant::quantize(s * mish.eval(v) + b, inv_scale);
            }
        }
    }

    fn mish_residual_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        residual: &[f32],
        inv_scale: f32,
        out: &mut [A],
    ) {
        for ((q, &v), &r) in out.iter_mut().zip(e).zip(residual) {
            *q = quant::quantize(mish.eval(v) + r, inv_scale);
        }
    }

    fn mish_identity_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        (x, in_scale): (&[A], f32),
        inv_scale: f32,
        out: &mut [A],
    ) {
        for ((q, &v), r) in out.iter_mut().zip(e).zip(x) {
            *q = quant::quantize(mish.eval(v) + r.widen() as f32 * in_scale, inv_scale);
        }
    }
}
