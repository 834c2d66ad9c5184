//! Blocked8 f32 kernels: the scalar kernels over
//! [`WeightLayout::Blocked8`](super::WeightLayout::Blocked8) weights, in the references' order
//! of operations, and the tile drivers the SIMD backends (x86-64 AVX2, aarch64 NEON) plug
//! their vector tiles into. Plain Rust: the scalar kernels are the fallback of a packed model
//! on a CPU without the vectors and the definition the vector tiles are tested against.
//!
//! The drivers ([`conv1d_tiles`], [`linear_tiles`], [`conv_transpose1d_blocked`]) own the
//! loops every instruction set shares: which blocks of 8 output channels and which runs of
//! positions go to one tile, and the last `cout mod 8` channels (row-major after the blocks,
//! so the same scalar loop serves either layout). An instruction set supplies only its tiles
//! ([`ConvTiles`], [`LinearTiles`], [`TransposeTiles`]: the vector inner block), as a value
//! that is itself the proof that the CPU runs them. The drivers are `#[inline(always)]`, so
//! called from an instruction set's `#[target_feature]` entry point they compile for its
//! vectors, as if written there.

use super::columns::f32_columns;
use super::layout::{blocked8_index, BLOCK_ROWS};
use crate::backend::portable::{margin, padded_row_len, padded_rows, COLS};
use crate::backend::reference;
use crate::backend::Conv1dShape;

/// `reference::conv1d` over Blocked8 weights: each output its bias plus its products in the
/// reference's order. (On aarch64 every core has NEON, so only x86-64 falls back to it.)
#[cfg(any(target_arch = "x86_64", test))]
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

/// `reference::linear` over Blocked8 weights.
#[cfg(any(target_arch = "x86_64", test))]
pub(super) fn linear_blocked(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
    let (rows, n) = (out.len(), input.len());
    for (o, (v, &b)) in out.iter_mut().zip(bias).enumerate() {
        *v = b + input.iter().enumerate().map(|(i, x)| weight[blocked8_index(rows, n, o, i)] * x).sum::<f32>();
    }
}

/// `R` Blocked8 blocks of output channels of a convolution (`8·R` rows from the first one
/// a tile computes): their weights, biases and the position-major columns of every output
/// position (`ck = cin·k` values each).
pub(super) struct ConvBlocks<'a> {
    /// The blocks' weights, `8·R·ck` values.
    pub w: &'a [f32],
    /// Their biases, `8·R` values.
    pub bias: &'a [f32],
    /// Every output position's columns.
    pub cols: &'a [f32],
    /// Taps per output, `cin·k`.
    pub ck: usize,
}

/// The convolution tiles of an instruction set, for [`conv1d_tiles`]. A value of the type is
/// the proof that the CPU runs them.
pub(super) trait ConvTiles: Copy {
    /// Whether two blocks (16 channels) share a tile, where 16 or more channels remain, in a
    /// convolution of `out_len` output positions.
    fn pair_blocks(self, out_len: usize) -> bool;

    /// Outputs `p0 .. p0 + P` of the `8·R` channels of `blocks` into `out` (`[8·R, out_len]`):
    /// each its bias plus its products added one at a time in the reference's order; returns
    /// `P`.
    fn tile<const R: usize, const P: usize>(
        self,
        blocks: &ConvBlocks<'_>,
        p0: usize,
        out: &mut [f32],
        out_len: usize,
    ) -> usize;
}

/// The Linear tiles of an instruction set, for [`linear_tiles`]. A value of the type is the
/// proof that the CPU runs them.
pub(super) trait LinearTiles: Copy {
    /// Rows `o .. o + 8·R` (whole blocks of 8 rows, at `weight[o·n ..]` for `n` inputs): each
    /// its bias plus the sum of its products in input order, the sum starting from the first
    /// product (as `Iterator::sum` does); returns `8·R`.
    fn rows<const R: usize>(self, input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32], o: usize) -> usize;
}

/// A convolution (`reference::conv1d`, bit-identical for finite values; zero sums may differ
/// in sign) through the position-major columns in `cols` and `T`'s tiles: blocks of 8 output
/// channels (two at a time where `T` pairs them) by runs of 8, 4, 2 and 1 positions (4, 2, 1
/// for two blocks); the last `cout mod 8` channels one output at a time in the same order.
/// `weight` is in whatever layout `T`'s tiles read whole blocks of; the last `cout mod 8` rows
/// are row-major in either.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn conv1d_tiles<T: ConvTiles>(
    tiles: T,
    s: &Conv1dShape,
    x: &[f32],
    len: usize,
    weight: &[f32],
    bias: &[f32],
    out: &mut [f32],
    cols: &mut [f32],
) {
    let out_len = s.conv_out_len(len);
    let ck = s.cin * s.kernel;
    let cols = f32_columns(s, x, len, cols);
    let full = s.cout - s.cout % BLOCK_ROWS;
    let mut o = 0;
    while o < full {
        let blocks = if full - o >= 2 * BLOCK_ROWS && tiles.pair_blocks(out_len) { 2 } else { 1 };
        let rows = blocks * BLOCK_ROWS;
        let b = ConvBlocks { w: &weight[o * ck..(o + rows) * ck], bias: &bias[o..o + rows], cols, ck };
        let out_o = &mut out[o * out_len..(o + rows) * out_len];
        let mut p = 0;
        while p < out_len {
            p += match (blocks, out_len - p) {
                (2, 4..) => tiles.tile::<2, 4>(&b, p, out_o, out_len),
                (2, 2..) => tiles.tile::<2, 2>(&b, p, out_o, out_len),
                (2, _) => tiles.tile::<2, 1>(&b, p, out_o, out_len),
                (_, 8..) => tiles.tile::<1, 8>(&b, p, out_o, out_len),
                (_, 4..) => tiles.tile::<1, 4>(&b, p, out_o, out_len),
                (_, 2..) => tiles.tile::<1, 2>(&b, p, out_o, out_len),
                _ => tiles.tile::<1, 1>(&b, p, out_o, out_len),
            };
        }
        o += rows;
    }
    // The last cout mod 8 channels (row-major after the blocks), one output at a time.
    for o in full..s.cout {
        let w_o = &weight[o * ck..(o + 1) * ck];
        for (p, col) in cols.chunks_exact(ck).enumerate() {
            let mut acc = bias[o];
            for (w, c) in w_o.iter().zip(col) {
                acc += w * c;
            }
            out[o * out_len + p] = acc;
        }
    }
}

/// A Linear (`reference::linear`) through `T`'s tiles: up to 4 blocks of 8 rows at a time
/// (independent sums in flight), the last `rows mod 8` rows (and every row of an empty input)
/// by the reference.
#[inline(always)]
pub(super) fn linear_tiles<T: LinearTiles>(tiles: T, input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
    let n = input.len();
    let full = if n == 0 { 0 } else { out.len() - out.len() % BLOCK_ROWS };
    let mut o = 0;
    while o < full {
        o += match (full - o) / BLOCK_ROWS {
            4.. => tiles.rows::<4>(input, weight, bias, out, o),
            2..=3 => tiles.rows::<2>(input, weight, bias, out, o),
            _ => tiles.rows::<1>(input, weight, bias, out, o),
        };
    }
    reference::linear(input, &weight[full * n..], &bias[full..], &mut out[full..]);
}

/// One phase's tile geometry in [`conv_transpose1d_blocked`]: outputs `q0 + q·stride` for
/// `q < width` take taps `t < taps` (weight `phase + t·stride`) of input `m0 + q − t`.
#[derive(Clone, Copy)]
pub(super) struct PhaseTile {
    pub taps: usize,
    pub phase: usize,
    /// Padded-row index of the window's first input (`margin + m0 + 1 − taps`).
    pub lo: usize,
    pub q0: usize,
    pub width: usize,
}

/// The transposed convolution's vector tiles of an instruction set, for
/// [`conv_transpose1d_blocked`]. A value of the type is the proof that the CPU runs them.
pub(super) trait TransposeTiles: Copy {
    /// How many leading output channels (whole 8-row blocks) the vector tiles compute.
    fn vector_channels(self, cout: usize) -> usize {
        cout - cout % BLOCK_ROWS
    }

    /// Output channels `o .. o + 8·R` (whole blocks) of one phase tile, in the order of
    /// [`transpose_channel`]; returns `8·R`.
    #[allow(clippy::too_many_arguments)]
    fn tile<const R: usize>(
        self,
        s: &Conv1dShape,
        tile: PhaseTile,
        xp: (&[f32], usize),
        params: (&[f32], &[f32]),
        o: usize,
        out: (&mut [f32], usize),
    ) -> usize;
}

/// No vector tiles: every channel scalar (a packed model's transposed convolution on a CPU
/// without the vectors, and the definition the vector tiles are tested against).
#[cfg(any(target_arch = "x86_64", test))]
#[derive(Clone, Copy)]
pub(super) struct ScalarTiles;

#[cfg(any(target_arch = "x86_64", test))]
impl TransposeTiles for ScalarTiles {
    fn vector_channels(self, _: usize) -> usize {
        0
    }

    fn tile<const R: usize>(
        self,
        s: &Conv1dShape,
        tile: PhaseTile,
        xp: (&[f32], usize),
        (weight, bias): (&[f32], &[f32]),
        o: usize,
        (out, out_len): (&mut [f32], usize),
    ) -> usize {
        for (o, &b) in bias.iter().enumerate().skip(o).take(R * BLOCK_ROWS) {
            transpose_channel(s, tile, xp, weight, b, o, (&mut *out, out_len));
        }
        R * BLOCK_ROWS
    }
}

/// `ConvTranspose1d` over Blocked8 weights (the blocked `[cout, cin·k]` transpose), in the
/// order `crate::backend::portable::conv_transpose1d_fast` adds (bias, then per input channel
/// the taps in increasing input position), through its zero-padded input rows in `scratch`:
/// `T`'s vector tiles for the leading channels (two blocks at a time where 16 or more remain),
/// the others one at a time.
#[allow(clippy::too_many_arguments)]
pub(super) fn conv_transpose1d_blocked<T: TransposeTiles>(
    tiles: T,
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
    let (a, row_len) = (margin(s), padded_row_len(s, len));
    let xp = padded_rows(s, x, len, scratch);
    let full = tiles.vector_channels(s.cout);
    for phase in 0..stride {
        let taps = k.saturating_sub(phase).div_ceil(stride);
        let m_lo = pad.saturating_sub(phase).div_ceil(stride);
        let m_hi = (out_len + pad).saturating_sub(phase).div_ceil(stride);
        let mut m0 = m_lo;
        while m0 < m_hi {
            let tile = PhaseTile {
                taps,
                phase,
                lo: (a + m0 + 1).saturating_sub(taps),
                q0: m0 * stride + phase - pad,
                width: COLS.min(m_hi - m0),
            };
            let mut o = 0;
            while o < full {
                let (xp, params, out) = ((xp, row_len), (weight, bias), (&mut *out, out_len));
                o += if full - o >= 2 * BLOCK_ROWS {
                    tiles.tile::<2>(s, tile, xp, params, o, out)
                } else {
                    tiles.tile::<1>(s, tile, xp, params, o, out)
                };
            }
            for (o, &b) in bias.iter().enumerate().take(s.cout).skip(full) {
                transpose_channel(s, tile, (xp, row_len), weight, b, o, (out, out_len));
            }
            m0 += COLS;
        }
    }
}

/// Output channel `o` of one [`PhaseTile`], scalar.
fn transpose_channel(
    s: &Conv1dShape,
    tile: PhaseTile,
    (xp, row_len): (&[f32], usize),
    weight: &[f32],
    bias: f32,
    o: usize,
    (out, out_len): (&mut [f32], usize),
) {
    let (ck, k) = (s.cin * s.kernel, s.kernel);
    let mut acc = [bias; COLS];
    if tile.taps > 0 {
        for (i, xp_i) in xp.chunks_exact(row_len).enumerate() {
            let window = &xp_i[tile.lo..tile.lo + tile.taps - 1 + COLS];
            for u in 0..tile.taps {
                let j = tile.phase + (tile.taps - 1 - u) * s.stride;
                let w = weight[blocked8_index(s.cout, ck, o, i * k + j)];
                for (a, &c) in acc.iter_mut().zip(&window[u..u + COLS]) {
                    *a += w * c;
                }
            }
        }
    }
    for (q, &v) in acc[..tile.width].iter().enumerate() {
        out[o * out_len + tile.q0 + q * s.stride] = v;
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;
    use std::vec;

    use super::*;
    use crate::backend::layout::{pack_blocked8, pack_transposed_blocked8};
    use crate::backend::reference;
    use crate::testing::{conv_shape, values};

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        /// The scalar packed kernels (a packed model's fallback) equal the references over
        /// PyTorch's order, garbage in outputs and scratch notwithstanding.
        #[test]
        fn blocked_conv1d_equals_reference((s, len, [x, w, b]) in conv_shape(false, 40, 20).prop_flat_map(|(s, len)| {
            let parts = [s.cin * len, s.cout * s.cin * s.kernel, s.cout];
            (Just(s), Just(len), parts.map(values))
        })) {
            let out_len = s.conv_out_len(len);
            let mut want = vec![0.0; s.cout * out_len];
            reference::conv1d(&s, &x, len, &w, &b, &mut want);
            let mut packed = vec![f32::NAN; w.len()];
            pack_blocked8(&w, s.cout, s.cin * s.kernel, &mut packed);
            let mut cols = vec![7.0; crate::backend::portable::conv1d_scratch_len(&s, len)];
            let mut got = vec![7.0; s.cout * out_len];
            conv1d_blocked(&s, &x, len, &packed, &b, &mut got, &mut cols);
            prop_assert!(got == want, "{s:?} len {len}");
        }

        #[test]
        fn blocked_conv_transpose1d_equals_reference((s, len, [x, w, b]) in conv_shape(true, 40, 20).prop_flat_map(|(s, len)| {
            let parts = [s.cin * len, s.cin * s.cout * s.kernel, s.cout];
            (Just(s), Just(len), parts.map(values))
        })) {
            let out_len = s.transpose_out_len(len);
            let mut want = vec![0.0; s.cout * out_len];
            reference::conv_transpose1d(&s, &x, len, &w, &b, &mut want);
            let mut packed = vec![f32::NAN; w.len()];
            pack_transposed_blocked8(&w, (s.cin, s.cout, s.kernel), &mut packed);
            let mut scratch = vec![7.0; crate::backend::portable::conv_transpose1d_scratch_len(&s, len)];
            let mut got = vec![7.0; s.cout * out_len];
            conv_transpose1d_blocked(ScalarTiles, &s, &x, len, &packed, &b, &mut got, &mut scratch);
            prop_assert!(got == want, "{s:?} len {len}");
        }

        #[test]
        fn blocked_linear_equals_reference((rows, x, w, b) in (1usize..40, 1usize..70).prop_flat_map(|(rows, n)| {
            (Just(rows), values(n), values(rows * n), values(rows))
        })) {
            let mut want = vec![0.0; rows];
            reference::linear(&x, &w, &b, &mut want);
            let mut packed = vec![f32::NAN; w.len()];
            pack_blocked8(&w, rows, x.len(), &mut packed);
            let mut got = vec![7.0; rows];
            linear_blocked(&x, &packed, &b, &mut got);
            prop_assert!(got.iter().zip(&want).all(|(g, w)| g.to_bits() == w.to_bits()));
        }
    }
}
