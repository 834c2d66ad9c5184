//! Scalar f32 kernels over [`WeightLayout::Blocked8`](super::WeightLayout::Blocked8) weights,
//! in the references' order of operations, and the transposed convolution's phase loop that
//! the SIMD packed backends (x86-64 AVX2, aarch64 NEON) fill with their vector tiles. Plain
//! Rust: the fallback of a packed model on a CPU without the vectors, and the definition the
//! vector tiles are tested against.

#[cfg(any(target_arch = "x86_64", test))]
use super::columns::f32_columns;
use super::layout::blocked8_index;
use crate::backend::portable::{margin, padded_row_len, padded_rows, COLS};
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

/// The vector tiles a SIMD backend runs in [`conv_transpose1d_blocked`].
pub(super) trait TransposeTiles {
    /// How many leading output channels (whole 8-row blocks) the vector tiles compute; 0
    /// where the CPU lacks the vectors.
    fn vector_channels(cout: usize) -> usize;

    /// Output channels `o ..` of one phase tile, with `remaining ≥ 8` channels of the vector
    /// range left: computes whole 8-channel blocks in the order of [`transpose_channel`] and
    /// returns how many channels it did.
    fn tile(
        s: &Conv1dShape,
        tile: PhaseTile,
        xp: (&[f32], usize),
        params: (&[f32], &[f32]),
        o: usize,
        remaining: usize,
        out: (&mut [f32], usize),
    ) -> usize;
}

/// No vector tiles: every channel scalar (the definition the vector tiles are tested against).
#[cfg(test)]
pub(super) struct ScalarTiles;

#[cfg(test)]
impl TransposeTiles for ScalarTiles {
    fn vector_channels(_: usize) -> usize {
        0
    }

    fn tile(
        s: &Conv1dShape,
        tile: PhaseTile,
        xp: (&[f32], usize),
        (weight, bias): (&[f32], &[f32]),
        o: usize,
        _: usize,
        out: (&mut [f32], usize),
    ) -> usize {
        transpose_channel(s, tile, xp, weight, bias[o], o, out);
        1
    }
}

/// `ConvTranspose1d` over Blocked8 weights (the blocked `[cout, cin·k]` transpose), in the
/// order `crate::backend::portable::conv_transpose1d_fast` adds (bias, then per input channel the taps in
/// increasing input position), through its zero-padded input rows in `scratch`: `T`'s vector
/// tiles for the leading channels, the others one at a time.
pub(super) fn conv_transpose1d_blocked<T: TransposeTiles>(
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
    let full = T::vector_channels(s.cout);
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
                o += T::tile(s, tile, (xp, row_len), (weight, bias), o, full - o, (&mut *out, out_len));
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
            conv_transpose1d_blocked::<ScalarTiles>(&s, &x, len, &packed, &b, &mut got, &mut scratch);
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
