//! Faster integer kernels, bit-exact to the scalar references in `reference/integer.rs`.
//!
//! Integer sums do not depend on their order, so these only have to avoid overflow to be
//! exact: they accumulate in `i32` over runs short enough that `128 · A::MAX · run < 2^31`,
//! then widen to `i64`. The convolution unrolls the input into columns of four output
//! positions (`cols[t·4 + q]`, `t = i·k + j`), so one int8 weight load feeds four
//! multiply-accumulates and the inner loop has no bounds logic.

use crate::backend::Conv1dShape;
use crate::quant::Activation;

/// Output positions computed together.
const TILE: usize = 4;

/// Longest run of products that cannot overflow an `i32` accumulator, for any `i8` weight
/// (−128 included: the exporter writes ±127, but a blob is not trusted to).
fn safe_run<A: Activation>() -> usize {
    (i32::MAX as usize) / (128 * A::MAX as usize)
}

/// Scratch elements [`conv1d_acc_fast`] needs for `s`.
pub fn conv1d_fast_scratch_len(s: &Conv1dShape) -> usize {
    s.cin * s.kernel * TILE
}

/// [`crate::backend::reference::conv1d_acc`], faster; `cols` needs [`conv1d_fast_scratch_len`] elements.
pub fn conv1d_acc_fast<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    cols: &mut [A],
    mut emit: impl FnMut(usize, usize, i64),
) {
    let out_len = s.conv_out_len(len);
    let taps = s.cin * s.kernel;
    let cols = &mut cols[..taps * TILE];
    let run = safe_run::<A>().max(1);
    let mut p0 = 0;
    while p0 < out_len {
        let tile = TILE.min(out_len - p0);
        // Unroll the input for positions p0 .. p0 + tile (zero padding and tail included).
        for (t, col) in cols.chunks_exact_mut(TILE).enumerate() {
            let (i, j) = (t / s.kernel, t % s.kernel);
            for (q, c) in col.iter_mut().enumerate() {
                let pos = (p0 + q) * s.stride + j;
                *c = if q < tile && pos >= s.padding && pos - s.padding < len {
                    x[i * len + pos - s.padding]
                } else {
                    A::default()
                };
            }
        }
        for (o, w_o) in weight.chunks_exact(taps).enumerate().take(s.cout) {
            let total = tile_dot(w_o, cols, run);
            for (q, &acc) in total.iter().enumerate().take(tile) {
                emit(o, p0 + q, acc);
            }
        }
        p0 += TILE;
    }
}

/// `Σ_t w[t] · cols[t·4 + q]` for the four positions `q`, exactly: `i32` runs of `run`
/// products, widened between runs.
#[inline(always)]
fn tile_dot<A: Activation>(w: &[i8], cols: &[A], run: usize) -> [i64; TILE] {
    let mut total = [0i64; TILE];
    for (w_run, c_run) in w.chunks(run).zip(cols.chunks(run * TILE)) {
        let mut acc = [0i32; TILE];
        // Two taps per iteration halve the loop overhead per multiply-accumulate.
        let pairs = w_run.len() / 2;
        for (w2, c) in w_run.chunks_exact(2).zip(c_run.chunks_exact(2 * TILE)) {
            let (w0, w1) = (w2[0] as i32, w2[1] as i32);
            acc[0] += w0 * c[0].widen() + w1 * c[4].widen();
            acc[1] += w0 * c[1].widen() + w1 * c[5].widen();
            acc[2] += w0 * c[2].widen() + w1 * c[6].widen();
            acc[3] += w0 * c[3].widen() + w1 * c[7].widen();
        }
        if let (Some(&w), Some(c)) = (w_run.get(2 * pairs), c_run.get(2 * pairs * TILE..)) {
            let w = w as i32;
            acc[0] += w * c[0].widen();
            acc[1] += w * c[1].widen();
            acc[2] += w * c[2].widen();
            acc[3] += w * c[3].widen();
        }
        for (t, a) in total.iter_mut().zip(acc) {
            *t += a as i64;
        }
    }
    total
}

/// Taps of a transposed convolution that reach outputs of phase `r` (`p ≡ r mod stride`):
/// `j ≡ (r + padding) mod stride`, so `(first tap, tap count)`.
pub(crate) fn phase_taps(s: &Conv1dShape, r: usize) -> (usize, usize) {
    let j0 = (r + s.padding) % s.stride;
    (j0, if j0 < s.kernel { (s.kernel - j0).div_ceil(s.stride) } else { 0 })
}

/// Scratch `(columns, gathered weights)` [`conv_transpose1d_acc_fast`] needs for `s` at `len`.
pub fn conv_transpose1d_fast_scratch_len(s: &Conv1dShape, len: usize) -> (usize, usize) {
    let out_len = s.transpose_out_len(len);
    let per_phase = out_len.div_ceil(s.stride).div_ceil(TILE) * TILE;
    let taps = s.kernel.div_ceil(s.stride);
    (s.cin * taps * per_phase, s.cin * taps)
}

/// [`crate::backend::reference::conv_transpose1d_acc`], faster. Outputs of one phase (`p mod stride`) all use the
/// same taps, so each phase is a stride-1 correlation: its inputs are unrolled into columns
/// once, each output channel's weights for those taps gathered once, and the four-position
/// tiles run the same inner loop as [`conv1d_acc_fast`].
pub fn conv_transpose1d_acc_fast<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    (cols, gathered): (&mut [A], &mut [i8]),
    mut emit: impl FnMut(usize, usize, i64),
) {
    let out_len = s.transpose_out_len(len);
    let run = safe_run::<A>().max(1);
    for r in 0..s.stride.min(out_len) {
        let (j0, taps) = phase_taps(s, r);
        let outputs = (out_len - r).div_ceil(s.stride);
        let tiles = outputs.div_ceil(TILE);
        let width = s.cin * taps;
        if width == 0 {
            // No tap reaches this phase (kernel < stride): its outputs are empty sums.
            for o in 0..s.cout {
                for m in 0..outputs {
                    emit(o, r + m * s.stride, 0);
                }
            }
            continue;
        }
        let cols = &mut cols[..width * tiles * TILE];
        // cols[tile][i·taps + t][q] = x[i, l] with l·stride + j_t − padding = p_(tile·4+q).
        for (tile, chunk) in cols.chunks_exact_mut(width * TILE).enumerate() {
            for (it, col) in chunk.chunks_exact_mut(TILE).enumerate() {
                let (i, t) = (it / taps, it % taps);
                let j = j0 + t * s.stride;
                for (q, c) in col.iter_mut().enumerate() {
                    let m = tile * TILE + q;
                    let shifted = r + m * s.stride + s.padding;
                    *c = if m < outputs && shifted >= j && (shifted - j) / s.stride < len {
                        x[i * len + (shifted - j) / s.stride]
                    } else {
                        A::default()
                    };
                }
            }
        }
        let gathered = &mut gathered[..width];
        for o in 0..s.cout {
            for (it, g) in gathered.iter_mut().enumerate() {
                let (i, t) = (it / taps, it % taps);
                *g = weight[(i * s.cout + o) * s.kernel + j0 + t * s.stride];
            }
            for (tile, chunk) in cols.chunks_exact(width * TILE).enumerate() {
                let total = tile_dot(gathered, chunk, run);
                for (q, &acc) in total.iter().enumerate() {
                    let m = tile * TILE + q;
                    if m < outputs {
                        emit(o, r + m * s.stride, acc);
                    }
                }
            }
        }
    }
}

/// [`crate::backend::reference::dot_acc`], faster (i32 runs).
pub fn dot_acc_fast(weight: &[i8], x: &[i16]) -> i64 {
    let run = safe_run::<i16>().max(1);
    weight
        .chunks(run)
        .zip(x.chunks(run))
        .map(|(w, v)| w.iter().zip(v).map(|(&a, &b)| a as i32 * b as i32).sum::<i32>() as i64)
        .sum()
}

#[cfg(test)]
mod tests {
    use std::vec;

    use super::*;
    use crate::backend::reference::dot_acc;
    use crate::backend::Portable;
    use crate::testing::integer::check_conv;

    // The kernels against the references on random shapes: the integer conformance suite
    // (`testing::integer_kernel_conformance!`, its `portable` instance in `backend/mod.rs`).

    #[test]
    fn conv_is_exact_at_the_extremes_where_i32_would_overflow_without_runs() {
        let s = Conv1dShape { cin: 48, cout: 3, kernel: 7, stride: 1, padding: 3 };
        let len = 24;
        let w = vec![127i8; s.cout * s.cin * s.kernel];
        check_conv::<Portable, i16>(&(s, len, vec![i16::MAX; s.cin * len], w.clone()), false).unwrap();
        check_conv::<Portable, i16>(&(s, len, vec![-i16::MAX; s.cin * len], w), false).unwrap();
        let n = 1500;
        assert_eq!(dot_acc_fast(&vec![127; n], &vec![i16::MAX; n]), dot_acc(&vec![127; n], &vec![i16::MAX; n]));
    }
}
