//! [`X86Avx2Packed`]: the AVX2 kernels of [`X86Avx2`] over a model repacked once at load
//! ([`crate::Model::packed`]), whose f32 convolution and Linear weights are
//! [`WeightLayout::Blocked8`]: each 8-channel tap is one vector load, where PyTorch's rows
//! need 24 shuffles per 8×8 block (about a fifth of an f32 step on the default policy).
//! Every result is bit-identical to [`X86Avx2`]'s and the references': only where the
//! weights are read from changes, never the order of the arithmetic.

use core::arch::x86_64::*;

use super::{avx2_available, conv1d, f32_columns, linear, X86Avx2, LANES};
use crate::backend::layout::{blocked8_index, WeightLayout};
use crate::backend::Kernels;
use crate::ops::conv_fast::{margin, padded_row_len, padded_rows, COLS};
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
        conv_transpose1d_blocked(s, x, len, weight, bias, out, cols)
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

/// One phase's tile geometry in [`conv_transpose1d_blocked`]: outputs `q0 + q·stride` for
/// `q < width` take taps `t < taps` (weight `phase + t·stride`) of input `m0 + q − t`.
#[derive(Clone, Copy)]
struct PhaseTile {
    taps: usize,
    phase: usize,
    /// Padded-row index of the window's first input (`margin + m0 + 1 − taps`).
    lo: usize,
    q0: usize,
    width: usize,
}

/// `ConvTranspose1d` over [`WeightLayout::Blocked8`] weights (the blocked `[cout, cin·k]`
/// transpose), in the order `ops::conv_transpose1d_fast` adds (bias, then per input channel
/// the taps in increasing input position), through its zero-padded input rows in `scratch`.
/// 16 or 8 output channels per AVX2 tile, the other channels (and every channel without
/// AVX2) one at a time.
pub(super) fn conv_transpose1d_blocked(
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
    let full = if avx2_available() { s.cout - s.cout % LANES } else { 0 };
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
                // SAFETY: the CPU has AVX2 (`full` is 0 otherwise).
                o += unsafe {
                    if full - o >= 2 * LANES {
                        transpose_tile::<2>(s, tile, (xp, row_len), weight, bias, o, (out, out_len))
                    } else {
                        transpose_tile::<1>(s, tile, (xp, row_len), weight, bias, o, (out, out_len))
                    }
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

/// Output channels `o .. o + 8·R` (whole Blocked8 blocks) of one [`PhaseTile`]; returns `8·R`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn transpose_tile<const R: usize>(
    s: &Conv1dShape,
    tile: PhaseTile,
    (xp, row_len): (&[f32], usize),
    weight: &[f32],
    bias: &[f32],
    o: usize,
    (out, out_len): (&mut [f32], usize),
) -> usize {
    let (ck, k) = (s.cin * s.kernel, s.kernel);
    let (w, b) = (&weight[o * ck..(o + R * LANES) * ck], &bias[o..o + R * LANES]);
    let mut acc = [[_mm256_setzero_ps(); COLS]; R];
    for (r, acc_r) in acc.iter_mut().enumerate() {
        // SAFETY: `b` holds 8·R floats.
        *acc_r = [unsafe { _mm256_loadu_ps(b[r * LANES..].as_ptr()) }; COLS];
    }
    if tile.taps > 0 {
        for (i, xp_i) in xp.chunks_exact(row_len).enumerate() {
            let window = &xp_i[tile.lo..tile.lo + tile.taps - 1 + COLS];
            for u in 0..tile.taps {
                let j = tile.phase + (tile.taps - 1 - u) * s.stride;
                for (r, acc_r) in acc.iter_mut().enumerate() {
                    let at = r * LANES * ck + (i * k + j) * LANES;
                    // SAFETY: block `r`'s tap `i·k + j < ck` is 8 floats inside `w`.
                    let w_m = unsafe { _mm256_loadu_ps(w[at..at + LANES].as_ptr()) };
                    for (a, c) in acc_r.iter_mut().zip(&window[u..u + COLS]) {
                        *a = _mm256_add_ps(*a, _mm256_mul_ps(w_m, _mm256_set1_ps(*c)));
                    }
                }
            }
        }
    }
    for (r, acc_r) in acc.iter().enumerate() {
        for (q, a) in acc_r.iter().enumerate().take(tile.width) {
            let mut lanes = [0.0f32; LANES];
            // SAFETY: `lanes` holds 8 floats.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), *a) };
            for (l, v) in lanes.iter().enumerate() {
                out[(o + r * LANES + l) * out_len + tile.q0 + q * s.stride] = *v;
            }
        }
    }
    R * LANES
}
