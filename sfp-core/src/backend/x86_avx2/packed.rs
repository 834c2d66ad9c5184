//! [`X86Avx2Packed`]: the AVX2 kernels of [`X86Avx2`] over a model repacked once at load
//! ([`crate::Model::packed`]), whose f32 convolution and Linear weights are
//! [`WeightLayout::Blocked8`]: each 8-channel tap is one vector load, where PyTorch's rows
//! need 24 shuffles per 8×8 block (about a fifth of an f32 step on the default policy).
//! Every result is bit-identical to [`X86Avx2`]'s and the references': only where the
//! weights are read from changes, never the order of the arithmetic.

use super::{avx2_available, conv1d, f32_columns, linear, X86Avx2};
use crate::backend::layout::{blocked8_index, WeightLayout};
use crate::backend::Kernels;
use crate::ops::Conv1dShape;
use crate::quant::{Activation, MishTable};

/// [`X86Avx2`] reading [`WeightLayout::Blocked8`] f32 convolution and Linear weights; on a
/// CPU without AVX2, scalar loops over the same layout in the references' order.
#[derive(Clone, Copy, Debug, Default)]
pub struct X86Avx2Packed;

impl Kernels for X86Avx2Packed {
    const WEIGHT_LAYOUT: WeightLayout = WeightLayout::Blocked8;

    fn conv1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32], cols: &mut [f32]) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { conv1d::<true>(s, x, len, weight, bias, out, cols) }
        } else {
            conv1d_blocked(s, x, len, weight, bias, out, cols)
        }
    }

    fn conv_transpose1d(
        s: &Conv1dShape,
        x: &[f32],
        len: usize,
        weight: &[f32],
        bias: &[f32],
        out: &mut [f32],
        cols: &mut [f32],
    ) {
        // Transposed convolutions keep PyTorch's order in a packed model.
        X86Avx2::conv_transpose1d(s, x, len, weight, bias, out, cols)
    }

    fn linear(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
        if avx2_available() && !input.is_empty() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { linear::<true>(input, weight, bias, out) }
        } else {
            linear_blocked(input, weight, bias, out)
        }
    }

    fn group_norm_in_place(x: &mut [f32], channels: usize, groups: usize, gamma: &[f32], beta: &[f32]) {
        X86Avx2::group_norm_in_place(x, channels, groups, gamma, beta)
    }

    fn mish_in_place(values: &mut [f32]) {
        X86Avx2::mish_in_place(values)
    }

    fn conv1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        cols: &mut [i16],
        emit: impl FnMut(usize, usize, i64),
    ) {
        X86Avx2::conv1d_acc(s, x, len, weight, cols, emit)
    }

    fn conv1d_dequant<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        params: (&[f32], &[f32]),
        out: &mut [f32],
        cols: &mut [i16],
    ) {
        X86Avx2::conv1d_dequant(s, x, len, weight, params, out, cols)
    }

    fn conv_transpose1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        scratch: (&mut [i16], &mut [i8]),
        emit: impl FnMut(usize, usize, i64),
    ) {
        X86Avx2::conv_transpose1d_acc(s, x, len, weight, scratch, emit)
    }

    fn mish_film_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        len: usize,
        film: (&[f32], &[f32]),
        inv_scale: f32,
        out: &mut [A],
    ) {
        X86Avx2::mish_film_quantize(mish, e, len, film, inv_scale, out)
    }

    fn mish_residual_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        residual: &[f32],
        inv_scale: f32,
        out: &mut [A],
    ) {
        X86Avx2::mish_residual_quantize(mish, e, residual, inv_scale, out)
    }

    fn mish_identity_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        x: (&[A], f32),
        inv_scale: f32,
        out: &mut [A],
    ) {
        X86Avx2::mish_identity_quantize(mish, e, x, inv_scale, out)
    }

    fn linear_acc(weight: &[i8], x: &[i16], scratch: &mut [i16], emit: impl FnMut(usize, i64)) {
        X86Avx2::linear_acc(weight, x, scratch, emit)
    }
}

/// `ops::conv1d` over [`WeightLayout::Blocked8`] weights: each output its bias plus its
/// products in the reference's order.
pub(super) fn conv1d_blocked(
    s: &Conv1dShape,
    x: &[f32],
    len: usize,
    weight: &[f32],
    bias: &[f32],
    out: &mut [f32],
    cols: &mut [f32],
) {
    let (out_len, ck) = (s.conv_out_len(len), s.cin * s.kernel);
    let cols = f32_columns(s, x, len, cols);
    for (o, (row, &b)) in out.chunks_exact_mut(out_len).zip(bias).enumerate().take(s.cout) {
        for (v, col) in row.iter_mut().zip(cols.chunks_exact(ck)) {
            let mut acc = b;
            for (m, c) in col.iter().enumerate() {
                acc += weight[blocked8_index(s.cout, ck, o, m)] * c;
            }
            *v = acc;
        }
    }
}

/// `ops::linear` over [`WeightLayout::Blocked8`] weights.
pub(super) fn linear_blocked(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
    let (rows, n) = (out.len(), input.len());
    for (o, (v, &b)) in out.iter_mut().zip(bias).enumerate() {
        *v = b + input.iter().enumerate().map(|(i, x)| weight[blocked8_index(rows, n, o, i)] * x).sum::<f32>();
    }
}
