//! Portable fast kernels (plain Rust, tiled so LLVM vectorises them on any target) and
//! [`Portable`], the backend made of them: the default backend until a target has one of its
//! own. f32 convolutions in `conv.rs`, integer ones in `integer.rs`.

mod conv;
mod integer;

pub use conv::{conv1d_fast, conv1d_scratch_len, conv_transpose1d_fast, conv_transpose1d_scratch_len};
// The Blocked8 drivers (`blocked.rs`) and the packed kernels share the portable tiling.
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64", test))]
pub(crate) use conv::{margin, padded_row_len, padded_rows, COLS};
pub(crate) use integer::phase_taps;
pub use integer::{
    conv1d_acc_fast, conv1d_fast_scratch_len, conv_transpose1d_acc_fast, conv_transpose1d_fast_scratch_len,
    dot_acc_fast,
};

use super::reference::Conv1dShape;
use super::{ConvScratch, Kernels};
use crate::quant::Activation;

/// Tiled f32 convolutions ([`conv1d_fast`]) and integer kernels with 4-position tiles and
/// `i32` runs ([`conv1d_acc_fast`]); bit-identical / bit-exact to [`super::Reference`].
#[derive(Clone, Copy, Debug, Default)]
pub struct Portable;

/// What these kernels need for one convolution.
pub(super) fn scratch(s: &Conv1dShape, len: usize, transposed: bool) -> ConvScratch {
    if transposed {
        let (columns, gathered_bytes) = conv_transpose1d_fast_scratch_len(s, len);
        ConvScratch { f32_words: conv_transpose1d_scratch_len(s, len), columns, gathered_bytes }
    } else {
        let columns = conv1d_fast_scratch_len(s);
        ConvScratch { f32_words: conv1d_scratch_len(s, len), columns, gathered_bytes: 0 }
    }
}

impl Kernels for Portable {
    type Fallback = super::Reference;

    fn conv1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32], cols: &mut [f32]) {
        conv1d_fast(s, x, len, weight, bias, out, cols);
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
        conv_transpose1d_fast(s, x, len, weight, bias, out, cols);
    }

    fn conv1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        cols: &mut [i16],
        emit: impl FnMut(usize, usize, i64),
    ) {
        conv1d_acc_fast(s, x, len, weight, bytemuck::cast_slice_mut(cols), emit);
    }

    fn conv_transpose1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        (cols, gathered): (&mut [i16], &mut [i8]),
        emit: impl FnMut(usize, usize, i64),
    ) {
        conv_transpose1d_acc_fast(s, x, len, weight, (bytemuck::cast_slice_mut(cols), gathered), emit);
    }

    fn linear_acc(weight: &[i8], x: &[i16], _: &mut [i16], mut emit: impl FnMut(usize, i64)) {
        for (o, row) in weight.chunks_exact(x.len().max(1)).enumerate() {
            emit(o, dot_acc_fast(row, x));
        }
    }
}
