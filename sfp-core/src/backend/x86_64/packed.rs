//! [`X86Avx2Packed`]: the AVX2 kernels of [`X86Avx2`] over a model repacked once at load
//! ([`crate::Model::packed`]), whose f32 convolution and Linear weights are
//! [`WeightLayout::Blocked8`]: each 8-channel tap is one vector load, where PyTorch's rows
//! need 24 shuffles per 8×8 block (about a fifth of an f32 step on the default policy).
//! Every result is bit-identical to [`X86Avx2`]'s and the references': only where the
//! weights are read from changes, never the order of the arithmetic.

use core::arch::x86_64::*;

use super::{avx2_available, conv1d, linear, Avx2Tiles, X86Avx2, LANES};
use crate::backend::blocked::{self, PhaseTile, ScalarTiles, TransposeTiles};
use crate::backend::layout::WeightLayout;
use crate::backend::portable::COLS;
use crate::backend::Conv1dShape;
use crate::backend::Kernels;

/// [`X86Avx2`] reading [`WeightLayout::Blocked8`] f32 convolution and Linear weights; on a
/// CPU without AVX2, scalar loops over the same layout in the references' order.
#[derive(Clone, Copy, Debug, Default)]
pub struct X86Avx2Packed;

impl Kernels for X86Avx2Packed {
    type Fallback = X86Avx2;

    const WEIGHT_LAYOUT: WeightLayout = WeightLayout::Blocked8;

    fn conv1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32], cols: &mut [f32]) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { conv1d::<true>(s, x, len, weight, bias, out, cols) }
        } else {
            blocked::conv1d_blocked(s, x, len, weight, bias, out, cols)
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
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            let tiles = unsafe { Avx2Tiles::<true>::assume() };
            blocked::conv_transpose1d_blocked(tiles, s, x, len, weight, bias, out, cols)
        } else {
            blocked::conv_transpose1d_blocked(ScalarTiles, s, x, len, weight, bias, out, cols)
        }
    }

    fn linear(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
        if avx2_available() && !input.is_empty() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { linear::<true>(input, weight, bias, out) }
        } else {
            blocked::linear_blocked(input, weight, bias, out)
        }
    }
}

/// The AVX2 tiles of [`blocked::conv_transpose1d_blocked`] (Blocked8 weights): 16 or 8 output
/// channels at a time.
impl TransposeTiles for Avx2Tiles<true> {
    fn tile<const R: usize>(
        self,
        s: &Conv1dShape,
        tile: PhaseTile,
        xp: (&[f32], usize),
        params: (&[f32], &[f32]),
        o: usize,
        out: (&mut [f32], usize),
    ) -> usize {
        // SAFETY: `self` exists only where the CPU has AVX2.
        unsafe { transpose_tile::<R>(s, tile, xp, params, o, out) }
    }
}

/// Output channels `o .. o + 8·R` (whole Blocked8 blocks) of one [`PhaseTile`]; returns `8·R`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn transpose_tile<const R: usize>(
    s: &Conv1dShape,
    tile: PhaseTile,
    (xp, row_len): (&[f32], usize),
    (weight, bias): (&[f32], &[f32]),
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
