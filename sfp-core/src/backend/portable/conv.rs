//! Faster f32 convolutions: same semantics, layouts and arguments as [`conv1d`] and
//! [`conv_transpose1d`], plus a caller-owned scratch slice, and **bit-identical** results.
//!
//! The reference kernels loop innermost over the length axis, which is short here (4…16), so
//! the compiler cannot vectorise them and every multiply-accumulate loads and stores the
//! output. These kernels compute a register tile of [`ROWS`] output channels × 4 output
//! positions instead: per step, one contiguous load of 4 input values (one per position)
//! and one weight per channel, multiplied in and added to the tile's accumulators, which
//! LLVM keeps in SIMD registers (on a Cortex-M4F, in its 32 single-precision registers).
//!
//! - [`conv1d_fast`] first unrolls the input into column blocks (im2col) so that the 4
//!   positions' taps lie side by side, then contracts over `cin·k` with the weight rows as
//!   stored.
//! - [`conv_transpose1d_fast`] splits the output positions by phase (`(q + padding) mod
//!   stride`): within a phase, positions `q = m·stride + φ − padding` for consecutive `m`
//!   read consecutive input positions, so it needs only a zero-padded copy of the input.
//!
//! Each output starts from its bias and adds its products one at a time in the reference's
//! order (input channel, then tap, resp. input position). The products the reference skips
//! (taps in the padding) are added here as `w · 0`, which leaves a finite sum unchanged, so
//! for finite weights the results equal the reference's exactly, on every target: Rust
//! neither reassociates nor fuses f32 arithmetic. (The one visible difference: a sum of
//! exactly zero may come out as `+0.0` where the reference has `-0.0`.)
//!
//! [`conv1d`]: crate::backend::reference::conv1d
//! [`conv_transpose1d`]: crate::backend::reference::conv_transpose1d

use crate::backend::Conv1dShape;

/// Output positions per tile (the SIMD width the tile is written for).
pub(crate) const COLS: usize = 4;

/// Output channels per tile. On 32-bit Arm (no f32 SIMD) 4 × [`COLS`] = 16 accumulators fit
/// the register file next to the loaded values; elsewhere 8 rows (8 SIMD accumulators) keep
/// enough independent additions in flight. The tile shape does not change the results.
const ROWS: usize = if cfg!(target_arch = "arm") { 4 } else { 8 };

/// Scratch words [`conv1d_fast`] needs: `cin · kernel` taps for each output position, the
/// positions rounded up to a multiple of 4: `⌈conv_out_len(len) / 4⌉ · 4 · cin · kernel`.
pub fn conv1d_scratch_len(s: &Conv1dShape, len: usize) -> usize {
    s.conv_out_len(len).div_ceil(COLS) * COLS * s.cin * s.kernel
}

/// Scratch words [`conv_transpose1d_fast`] needs: a zero-padded copy of the input,
/// `cin · (len + 2·⌈kernel / stride⌉ + 4)`.
pub fn conv_transpose1d_scratch_len(s: &Conv1dShape, len: usize) -> usize {
    s.cin * padded_row_len(s, len)
}

/// `Conv1d` exactly as [`conv1d`](crate::backend::reference::conv1d) computes it (same arguments), through a
/// column buffer: `scratch` needs at least [`conv1d_scratch_len`] words; its contents on
/// entry do not matter and on return are unspecified.
pub fn conv1d_fast(
    s: &Conv1dShape,
    x: &[f32],
    len: usize,
    weight: &[f32],
    bias: &[f32],
    out: &mut [f32],
    scratch: &mut [f32],
) {
    let out_len = s.conv_out_len(len);
    let ck = s.cin * s.kernel;
    debug_assert_eq!(x.len(), s.cin * len);
    debug_assert_eq!(weight.len(), s.cout * ck);
    debug_assert_eq!(bias.len(), s.cout);
    debug_assert_eq!(out.len(), s.cout * out_len);
    let cols = &mut scratch[..conv1d_scratch_len(s, len)];
    im2col(s, x, len, out_len, cols);

    for (blk, col) in cols.chunks_exact(COLS * ck).enumerate() {
        let p0 = blk * COLS;
        let width = COLS.min(out_len - p0);
        let mut o = 0;
        while o < s.cout {
            let rows = ROWS.min(s.cout - o);
            let out_o = &mut out[o * out_len..(o + rows) * out_len];
            if rows == ROWS {
                let acc = conv_tile::<ROWS>(&weight[o * ck..(o + ROWS) * ck], &bias[o..o + ROWS], col);
                store(&acc, out_o, out_len, p0, 1, width);
            } else {
                for (r, out_r) in out_o.chunks_exact_mut(out_len).enumerate() {
                    let acc = conv_tile::<1>(&weight[(o + r) * ck..(o + r + 1) * ck], &bias[o + r..o + r + 1], col);
                    store(&acc, out_r, out_len, p0, 1, width);
                }
            }
            o += rows;
        }
    }
}

/// Column block `b` of `cols` (`[⌈out_len/4⌉, cin·k, 4]`) gets, at `[b, i·k + j, q]`, the
/// tap `x[i, p·stride + j − padding]` of output position `p = 4b + q`: zero where that falls
/// outside the input or `p ≥ out_len`.
fn im2col(s: &Conv1dShape, x: &[f32], len: usize, out_len: usize, cols: &mut [f32]) {
    let (k, pad, stride) = (s.kernel, s.padding, s.stride);
    for (blk, col) in cols.chunks_exact_mut(COLS * s.cin * k).enumerate() {
        let p0 = blk * COLS;
        let full = p0 + COLS <= out_len;
        for (col_i, x_i) in col.chunks_exact_mut(COLS * k).zip(x.chunks_exact(len)) {
            for (j, dst) in col_i.chunks_exact_mut(COLS).enumerate() {
                // Position p0 + q reads padded index (p0 + q)·stride + j.
                let pos0 = p0 * stride + j;
                if stride == 1 && full && pos0 >= pad && pos0 + COLS <= len + pad {
                    dst.copy_from_slice(&x_i[pos0 - pad..pos0 - pad + COLS]);
                    continue;
                }
                for (q, d) in dst.iter_mut().enumerate() {
                    let pos = pos0 + q * stride;
                    *d = if p0 + q < out_len && pos >= pad && pos - pad < len { x_i[pos - pad] } else { 0.0 };
                }
            }
        }
    }
}

/// `R` weight rows (`[R, cin·k]`) times one column block (`[cin·k, 4]`): each output
/// starts from its bias and adds the products in order, one at a time.
#[inline(always)]
fn conv_tile<const R: usize>(w: &[f32], bias: &[f32], col: &[f32]) -> [[f32; COLS]; R] {
    let n = col.len() / COLS;
    let col = &col[..n * COLS];
    let rows: [&[f32]; R] = core::array::from_fn(|r| &w[r * n..(r + 1) * n]);
    let mut acc: [[f32; COLS]; R] = core::array::from_fn(|r| [bias[r]; COLS]);
    for m in 0..n {
        let c = &col[m * COLS..(m + 1) * COLS];
        for (a, row) in acc.iter_mut().zip(&rows) {
            multiply_add(a, row[m], c);
        }
    }
    acc
}

/// `acc[q] += w · c[q]` for the 4 positions of a tile row.
#[inline(always)]
fn multiply_add(acc: &mut [f32; COLS], w: f32, c: &[f32]) {
    for (a, &c) in acc.iter_mut().zip(c) {
        *a += w * c;
    }
}

/// Writes a tile's first `width` columns to its `R` output rows, column `q` to position
/// `p0 + q·step`.
#[inline(always)]
fn store<const R: usize>(
    acc: &[[f32; COLS]; R],
    out: &mut [f32],
    out_len: usize,
    p0: usize,
    step: usize,
    width: usize,
) {
    for (a, row) in acc.iter().zip(out.chunks_exact_mut(out_len)) {
        for (q, &v) in a[..width].iter().enumerate() {
            row[p0 + q * step] = v;
        }
    }
}

/// Taps per phase at most, `⌈kernel / stride⌉`: the zero margin before each padded row.
pub(crate) fn margin(s: &Conv1dShape) -> usize {
    s.kernel.div_ceil(s.stride)
}

/// One padded input row: `margin` zeros, the `len` inputs, then zeros far enough for the
/// last tile of every phase.
pub(crate) fn padded_row_len(s: &Conv1dShape, len: usize) -> usize {
    len + 2 * margin(s) + COLS
}

/// The input's rows, each [`padded_row_len`] long: [`margin`] zeros, the `len` inputs, zeros;
/// written into `scratch` (at least [`conv_transpose1d_scratch_len`] words).
#[inline]
pub(crate) fn padded_rows<'s>(s: &Conv1dShape, x: &[f32], len: usize, scratch: &'s mut [f32]) -> &'s [f32] {
    let (a, row_len) = (margin(s), padded_row_len(s, len));
    let xp = &mut scratch[..s.cin * row_len];
    for (dst, x_i) in xp.chunks_exact_mut(row_len).zip(x.chunks_exact(len)) {
        dst[..a].fill(0.0);
        dst[a..a + len].copy_from_slice(x_i);
        dst[a + len..].fill(0.0);
    }
    xp
}

/// `ConvTranspose1d` exactly as [`conv_transpose1d`](crate::backend::reference::conv_transpose1d) computes it
/// (same arguments), through a zero-padded copy of the input in `scratch`, which needs at
/// least [`conv_transpose1d_scratch_len`] words; its contents on entry do not matter and on
/// return are unspecified.
pub fn conv_transpose1d_fast(
    s: &Conv1dShape,
    x: &[f32],
    len: usize,
    weight: &[f32],
    bias: &[f32],
    out: &mut [f32],
    scratch: &mut [f32],
) {
    let out_len = s.transpose_out_len(len);
    let (k, stride, pad) = (s.kernel, s.stride, s.padding);
    debug_assert_eq!(x.len(), s.cin * len);
    debug_assert_eq!(weight.len(), s.cin * s.cout * k);
    debug_assert_eq!(bias.len(), s.cout);
    debug_assert_eq!(out.len(), s.cout * out_len);
    let (a, row_len) = (margin(s), padded_row_len(s, len));
    let xp = padded_rows(s, x, len, scratch);

    // Output q = m·stride + φ − padding gets x[i, l]·weight[i, o, j] for l = m − t and
    // j = t·stride + φ, t = 0 … taps − 1; the reference adds them in increasing l, i.e.
    // decreasing t, for each i in turn.
    for phase in 0..stride {
        let taps = k.saturating_sub(phase).div_ceil(stride);
        let m_lo = pad.saturating_sub(phase).div_ceil(stride);
        let m_hi = (out_len + pad).saturating_sub(phase).div_ceil(stride);
        let mut m0 = m_lo;
        while m0 < m_hi {
            let width = COLS.min(m_hi - m0);
            let q0 = m0 * stride + phase - pad;
            let mut o = 0;
            while o < s.cout {
                let rows = ROWS.min(s.cout - o);
                let out_o = &mut out[o * out_len..(o + rows) * out_len];
                let tile = TransposeTile { s, weight, xp, row_len, o, taps, phase, base: a + m0 };
                if rows == ROWS {
                    store(&tile.run::<ROWS>(&bias[o..o + ROWS]), out_o, out_len, q0, stride, width);
                } else {
                    for (r, out_r) in out_o.chunks_exact_mut(out_len).enumerate() {
                        let tile = TransposeTile { o: o + r, ..tile };
                        store(&tile.run::<1>(&bias[o + r..o + r + 1]), out_r, out_len, q0, stride, width);
                    }
                }
                o += rows;
            }
            m0 += COLS;
        }
    }
}

/// One register tile of the transposed convolution: output channels `o..o + R`, the 4
/// positions `m0 … m0 + 3` of one phase.
#[derive(Clone, Copy)]
struct TransposeTile<'a> {
    s: &'a Conv1dShape,
    weight: &'a [f32],
    xp: &'a [f32],
    row_len: usize,
    o: usize,
    taps: usize,
    phase: usize,
    /// Padded-row index of input position `m0` (`margin + m0`).
    base: usize,
}

impl TransposeTile<'_> {
    /// Dispatches on the phase's tap count, so that the common 1 and 2 unroll.
    #[inline(always)]
    fn run<const R: usize>(&self, bias: &[f32]) -> [[f32; COLS]; R] {
        match self.taps {
            1 => self.run_taps::<R, 1>(bias),
            2 => self.run_taps::<R, 2>(bias),
            _ => self.run_taps::<R, 0>(bias),
        }
    }

    /// The tile with `T` taps (`T = 0`: `self.taps`, known at run time only).
    #[inline(always)]
    fn run_taps<const R: usize, const T: usize>(&self, bias: &[f32]) -> [[f32; COLS]; R] {
        let (cout, k, stride) = (self.s.cout, self.s.kernel, self.s.stride);
        let taps = if T > 0 { T } else { self.taps };
        let mut acc: [[f32; COLS]; R] = core::array::from_fn(|r| [bias[r]; COLS]);
        if taps == 0 {
            return acc;
        }
        // Tap t of this phase is weight j = phase + t·stride, input l = m − t.
        let span = (taps - 1) * stride + 1;
        let lo = self.base + 1 - taps;
        for (xp_i, w_i) in self.xp.chunks_exact(self.row_len).zip(self.weight.chunks_exact(cout * k)) {
            let window = &xp_i[lo..lo + taps - 1 + COLS];
            let w: [&[f32]; R] = core::array::from_fn(|r| &w_i[(self.o + r) * k + self.phase..][..span]);
            // Increasing l (the reference's order): the window slides right while t falls.
            for u in 0..taps {
                let c = &window[u..u + COLS];
                for (a, w_r) in acc.iter_mut().zip(&w) {
                    multiply_add(a, w_r[(taps - 1 - u) * stride], c);
                }
            }
        }
        acc
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;
    use crate::backend::reference::{conv1d, conv_transpose1d};
    use crate::testing::{conv_shape, values};
    use std::vec;
    use std::vec::Vec;

    /// A shape with its input, weights, bias, and garbage for the output and the scratch
    /// (which must not matter).
    fn case(transpose: bool) -> impl Strategy<Value = (Conv1dShape, usize, [Vec<f32>; 5])> {
        conv_shape(transpose, 40, 20).prop_flat_map(move |(s, len)| {
            let out_len = if transpose { s.transpose_out_len(len) } else { s.conv_out_len(len) };
            let need = if transpose { conv_transpose1d_scratch_len(&s, len) } else { conv1d_scratch_len(&s, len) };
            let parts = [s.cin * len, s.cout * s.cin * s.kernel, s.cout, s.cout * out_len, need];
            (Just(s), Just(len), parts.map(values))
        })
    }

    /// Runs the reference and the fast kernel and requires equal results.
    fn check(s: &Conv1dShape, len: usize, [x, w, b, mut got, mut scratch]: [Vec<f32>; 5], transpose: bool) {
        let mut want = vec![0.0; got.len()];
        if transpose {
            conv_transpose1d(s, &x, len, &w, &b, &mut want);
            conv_transpose1d_fast(s, &x, len, &w, &b, &mut got, &mut scratch);
        } else {
            conv1d(s, &x, len, &w, &b, &mut want);
            conv1d_fast(s, &x, len, &w, &b, &mut got, &mut scratch);
        }
        let out_len = got.len() / s.cout;
        for (idx, (g, w)) in got.iter().zip(&want).enumerate() {
            assert!(g == w, "{s:?} len {len} at [{}, {}]: {g} vs {w}", idx / out_len, idx % out_len);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(1000))]

        #[test]
        fn conv1d_fast_equals_reference((s, len, parts) in case(false)) {
            check(&s, len, parts, false);
        }

        #[test]
        fn conv_transpose1d_fast_equals_reference((s, len, parts) in case(true)) {
            check(&s, len, parts, true);
        }
    }

    #[test]
    fn edge_shapes_equal_reference() {
        // Output length 1 from a kernel as wide as the padded input, 1×1 convolutions, odd
        // lengths at stride 2, padding wider than the kernel's half, a stride beyond the kernel
        // (output positions no tap reaches), every tile remainder, and the largest shape.
        let ramp = |n: usize, k: f32| (0..n).map(|i| libm::sinf(i as f32 * k + 0.3)).collect::<Vec<f32>>();
        let run = |s: Conv1dShape, len: usize, transpose: bool| {
            let out_len = if transpose { s.transpose_out_len(len) } else { s.conv_out_len(len) };
            let need = if transpose { conv_transpose1d_scratch_len(&s, len) } else { conv1d_scratch_len(&s, len) };
            let parts = [ramp(s.cin * len, 0.7), ramp(s.cout * s.cin * s.kernel, 1.3), ramp(s.cout, 2.1)];
            let [x, w, b] = parts;
            check(&s, len, [x, w, b, vec![9.0; s.cout * out_len], vec![9.0; need]], transpose);
        };
        for (s, len) in [
            (Conv1dShape { cin: 3, cout: 5, kernel: 7, stride: 1, padding: 3 }, 1),
            (Conv1dShape { cin: 9, cout: 3, kernel: 1, stride: 1, padding: 0 }, 7),
            (Conv1dShape { cin: 5, cout: 7, kernel: 3, stride: 2, padding: 1 }, 9),
            (Conv1dShape { cin: 1, cout: 1, kernel: 5, stride: 2, padding: 0 }, 5),
            (Conv1dShape { cin: 2, cout: 3, kernel: 3, stride: 1, padding: 3 }, 2),
            (Conv1dShape { cin: 40, cout: 40, kernel: 7, stride: 1, padding: 3 }, 20),
        ] {
            run(s, len, false);
        }
        for (s, len) in [
            (Conv1dShape { cin: 3, cout: 5, kernel: 4, stride: 2, padding: 1 }, 1),
            (Conv1dShape { cin: 6, cout: 9, kernel: 1, stride: 1, padding: 0 }, 7),
            (Conv1dShape { cin: 4, cout: 4, kernel: 2, stride: 3, padding: 0 }, 5),
            (Conv1dShape { cin: 2, cout: 3, kernel: 7, stride: 2, padding: 3 }, 3),
            (Conv1dShape { cin: 40, cout: 40, kernel: 4, stride: 2, padding: 1 }, 20),
        ] {
            run(s, len, true);
        }
    }
}
