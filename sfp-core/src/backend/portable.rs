//! Portable fast kernels (plain Rust, tiled so LLVM vectorises them on any target): the
//! default backend until a target has one of its own.

use super::{ConvScratch, Kernels};
use crate::ops::{self, Conv1dShape};
use crate::quant::{self, Activation};

/// Tiled f32 convolutions (`ops::conv1d_fast`) and integer kernels with 4-position tiles and
/// `i32` runs (`quant::conv1d_acc_fast`); bit-identical / bit-exact to [`super::Reference`].
#[derive(Clone, Copy, Debug, Default)]
pub struct Portable;

/// What these kernels need for one convolution.
pub(super) fn scratch(s: &Conv1dShape, len: usize, transposed: bool) -> ConvScratch {
    if transposed {
        let (columns, gathered_bytes) = quant::conv_transpose1d_fast_scratch_len(s, len);
        ConvScratch { f32_words: ops::conv_transpose1d_scratch_len(s, len), columns, gathered_bytes }
    } else {
        let columns = quant::conv1d_fast_scratch_len(s);
        ConvScratch { f32_words: ops::conv1d_scratch_len(s, len), columns, gathered_bytes: 0 }
    }
}

impl Kernels for Portable {
    fn conv1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32], cols: &mut [f32]) {
        ops::conv1d_fast(s, x, len, weight, bias, out, cols);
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
        ops::conv_transpose1d_fast(s, x, len, weight, bias, out, cols);
    }

    fn linear(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
        ops::linear(input, weight, bias, out);
    }

    fn conv1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        cols: &mut [i16],
        emit: impl FnMut(usize, usize, i64),
    ) {
        quant::conv1d_acc_fast(s, x, len, weight, bytemuck::cast_slice_mut(cols), emit);
    }

    fn conv_transpose1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        (cols, gathered): (&mut [i16], &mut [i8]),
        emit: impl FnMut(usize, usize, i64),
    ) {
        quant::conv_transpose1d_acc_fast(s, x, len, weight, (bytemuck::cast_slice_mut(cols), gathered), emit);
    }

    fn linear_acc(weight: &[i8], x: &[i16], _: &mut [i16], mut emit: impl FnMut(usize, i64)) {
        for (o, row) in weight.chunks_exact(x.len().max(1)).enumerate() {
            emit(o, quant::dot_acc_fast(row, x));
        }
    }
}
