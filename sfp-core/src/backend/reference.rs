//! The scalar reference kernels as a backend: the oracle every other backend is tested against.

use super::Kernels;
use crate::ops::{self, Conv1dShape};
use crate::quant::{self, Activation};

/// Plain scalar kernels (no scratch, no tiling), exactly the definitions.
#[derive(Clone, Copy, Debug, Default)]
pub struct Reference;

impl Kernels for Reference {
    fn conv1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32], _: &mut [f32]) {
        ops::conv1d(s, x, len, weight, bias, out);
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
        ops::conv_transpose1d(s, x, len, weight, bias, out);
    }

    fn linear(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
        ops::linear(input, weight, bias, out);
    }

    fn conv1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        _: &mut [i16],
        emit: impl FnMut(usize, usize, i64),
    ) {
        quant::conv1d_acc(s, x, len, weight, emit);
    }

    fn conv_transpose1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        _: (&mut [i16], &mut [i8]),
        emit: impl FnMut(usize, usize, i64),
    ) {
        quant::conv_transpose1d_acc(s, x, len, weight, emit);
    }

    fn linear_acc(weight: &[i8], x: &[i16], _: &mut [i16], mut emit: impl FnMut(usize, i64)) {
        for (o, row) in weight.chunks_exact(x.len().max(1)).enumerate() {
            emit(o, quant::dot_acc(row, x));
        }
    }
}
