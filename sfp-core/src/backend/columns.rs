//! Position-major columns (im2col) for the SIMD backends' convolutions: every output
//! position's `cin·k` inputs side by side, so a kernel reads one tap of one position as one
//! value. Plain Rust, shared by the x86-64 and aarch64 kernels (f32 and integer).

use crate::backend::Conv1dShape;

/// The f32 columns of every output position of a convolution (position-major: `cols[p·cin·k + i·k + j] = x[i, p·stride + j − padding]`).
#[inline(always)]
pub(super) fn f32_columns<'c>(s: &Conv1dShape, x: &[f32], len: usize, cols: &'c mut [f32]) -> &'c [f32] {
    let out_len = s.conv_out_len(len);
    let cols = &mut cols[..out_len * s.cin * s.kernel];
    // The kernel sizes of the docs/spec.md network get copies of known length (no `memcpy` calls).
    let (input, positions) = ((x, len), (0, out_len));
    match s.kernel {
        1 => im2col::<1, f32, f32>(s, input, positions, cols, |v| v),
        3 => im2col::<3, f32, f32>(s, input, positions, cols, |v| v),
        5 => im2col::<5, f32, f32>(s, input, positions, cols, |v| v),
        _ => im2col::<0, f32, f32>(s, input, positions, cols, |v| v),
    }
    cols
}

/// Position-major columns of positions `p0 ..`: entry `[q, i·k + j]` is `f` of input
/// `x[i, (p0 + q)·stride + j − padding]`, zero outside the input and for `q ≥ width`. `K` is
/// the kernel size, or 0 for "known at run time only" (the f32 and the integer convolutions
/// share it).
#[inline(always)]
pub(super) fn im2col<const K: usize, T: Copy, U: Copy + Default>(
    s: &Conv1dShape,
    (x, len): (&[T], usize),
    (p0, width): (usize, usize),
    cols: &mut [U],
    f: impl Fn(T) -> U,
) {
    let (k, pad) = (if K > 0 { K } else { s.kernel }, s.padding);
    for (q, col) in cols.chunks_exact_mut(s.cin * k).enumerate() {
        // Position p0 + q reads x[i, start − pad .. start − pad + k].
        let start = (p0 + q) * s.stride;
        if q < width && start >= pad && start - pad + k <= len {
            let lo = start - pad;
            for (col_i, x_i) in col.chunks_exact_mut(k).zip(x.chunks_exact(len)) {
                for (c, v) in col_i.iter_mut().zip(&x_i[lo..lo + k]) {
                    *c = f(*v);
                }
            }
            continue;
        }
        for (col_i, x_i) in col.chunks_exact_mut(k).zip(x.chunks_exact(len)) {
            for (j, c) in col_i.iter_mut().enumerate() {
                let pos = start + j;
                *c = if q < width && pos >= pad && pos - pad < len { f(x_i[pos - pad]) } else { U::default() };
            }
        }
    }
}
