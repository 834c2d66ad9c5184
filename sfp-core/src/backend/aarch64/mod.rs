//! [`Aarch64Neon`]: f32 convolution, transposed convolution and Linear kernels for aarch64
//! (Cortex-A boards: Raspberry Pi 4/5, Jetson, i.MX 8) over a model repacked once at load
//! ([`crate::Model::packed`]) into [`WeightLayout::Blocked8`]: one 8-channel tap is two
//! 128-bit loads, multiplied by a broadcast input value and added to the accumulators of up
//! to eight positions. NEON is part of the aarch64 base ISA, so there is no run-time check.
//!
//! **Bit-identical** to the scalar references, as the x86-64 kernels are: every output starts
//! from its bias and adds its products one at a time in the reference's order, multiply and
//! add rounded separately (`fmul` + `fadd`, never `fmla`, which rounds once); the vectors run
//! across output channels, never along a sum. GroupNorm, Mish and the integer kernels are
//! [`Portable`]'s (LLVM vectorises the integer tiles for NEON itself).
//!
//! Tested here under `qemu-aarch64` (`scripts/test-aarch64.sh`): the property tests below and
//! the whole-network backend test on every fixture. Not timed on aarch64 hardware.

use core::arch::aarch64::*;

use super::blocked::{self, ConvBlocks, ConvTiles, LinearTiles, PhaseTile, TransposeTiles};
use super::layout::{WeightLayout, BLOCK_ROWS};
use super::{Kernels, Portable};
use crate::backend::portable::COLS;
use crate::backend::reference::{self, Conv1dShape};

/// NEON f32 kernels over [`WeightLayout::Blocked8`] weights; everything else [`Portable`]'s.
#[derive(Clone, Copy, Debug, Default)]
pub struct Aarch64Neon;

/// f32 lanes of a NEON vector; a Blocked8 block of 8 channels is two vectors.
const LANES: usize = 4;
/// Vectors per Blocked8 block.
const HALVES: usize = BLOCK_ROWS / LANES;

impl Kernels for Aarch64Neon {
    type Fallback = Portable;

    const WEIGHT_LAYOUT: WeightLayout = WeightLayout::Blocked8;

    fn conv1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32], cols: &mut [f32]) {
        // SAFETY: NEON is in every aarch64 core's base ISA.
        unsafe { conv1d(s, x, len, weight, bias, out, cols) }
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
        blocked::conv_transpose1d_blocked(NeonTiles, s, x, len, weight, bias, out, cols)
    }

    fn linear(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
        if input.is_empty() {
            return reference::linear(input, weight, bias, out);
        }
        // SAFETY: NEON is in every aarch64 core's base ISA.
        unsafe { linear(input, weight, bias, out) }
    }
}

/// `acc + w · c` on each lane, rounded twice (the reference's `acc += w * c`).
#[inline(always)]
fn mul_add(acc: float32x4_t, w: float32x4_t, c: float32x4_t) -> float32x4_t {
    // SAFETY: NEON arithmetic on registers only.
    unsafe { vaddq_f32(acc, vmulq_f32(w, c)) }
}

/// The 8 floats of one Blocked8 tap at `p`, as two vectors.
///
/// # Safety
/// `p` points at 8 readable floats.
#[inline(always)]
unsafe fn load8(p: *const f32) -> [float32x4_t; HALVES] {
    // SAFETY: the caller's contract.
    unsafe { [vld1q_f32(p), vld1q_f32(p.add(LANES))] }
}

/// Writes the 8 lanes of `v` to `out[(o + lane)·out_len + at]` (one output position of 8
/// channels).
#[inline(always)]
fn store8(v: &[float32x4_t; HALVES], out: &mut [f32], o: usize, out_len: usize, at: usize) {
    let mut lanes = [0.0f32; BLOCK_ROWS];
    // SAFETY: `lanes` holds 8 floats.
    unsafe {
        vst1q_f32(lanes.as_mut_ptr(), v[0]);
        vst1q_f32(lanes.as_mut_ptr().add(LANES), v[1]);
    }
    for (i, l) in lanes.iter().enumerate() {
        out[(o + i) * out_len + at] = *l;
    }
}

/// `Conv1d` as `reference::conv1d` (bit-identical for finite values; zero sums may differ in sign)
/// through position-major columns, Blocked8 weights: the shared driver
/// (`blocked::conv1d_tiles`) with tiles of 2 blocks × 4 positions or 1 block × 8, one tap at a
/// time.
#[target_feature(enable = "neon")]
unsafe fn conv1d(
    s: &Conv1dShape,
    x: &[f32],
    len: usize,
    weight: &[f32],
    bias: &[f32],
    out: &mut [f32],
    cols: &mut [f32],
) {
    blocked::conv1d_tiles(NeonTiles, s, x, len, weight, bias, out, cols)
}

/// The NEON tiles of the shared Blocked8 drivers (`blocked`): NEON is in every aarch64 core's
/// base ISA, so any value will do.
#[derive(Clone, Copy)]
struct NeonTiles;

impl ConvTiles for NeonTiles {
    #[inline(always)]
    fn pair_blocks(self, _: usize) -> bool {
        true
    }

    /// Outputs `p0 .. p0 + P` of the `8·R` channels into `out` (`[8·R, out_len]`); returns `P`.
    #[inline(always)]
    fn tile<const R: usize, const P: usize>(
        self,
        blocks: &ConvBlocks<'_>,
        p0: usize,
        out: &mut [f32],
        out_len: usize,
    ) -> usize {
        let ck = blocks.ck;
        // The bounds every pointer below stays inside.
        assert!(
            blocks.w.len() >= R * BLOCK_ROWS * ck
                && blocks.cols.len() >= (p0 + P) * ck
                && blocks.bias.len() >= R * BLOCK_ROWS
        );
        let (w, cols) = (blocks.w.as_ptr(), blocks.cols[p0 * ck..].as_ptr());
        let mut acc = [[[zero(); HALVES]; P]; R];
        for (r, acc_r) in acc.iter_mut().enumerate() {
            // SAFETY: `bias` holds 8·R floats (asserted).
            let b = unsafe { load8(blocks.bias.as_ptr().add(r * BLOCK_ROWS)) };
            *acc_r = [b; P];
        }
        for m in 0..ck {
            for (r, acc_r) in acc.iter_mut().enumerate() {
                // SAFETY: block `r < R`'s tap `m < ck` is 8 floats at `r·8·ck + m·8` inside
                // `w`; position `q < P`'s tap `m` is inside `cols` (asserted lengths).
                unsafe {
                    let w_m = load8(w.add(r * BLOCK_ROWS * ck + m * BLOCK_ROWS));
                    for (q, a) in acc_r.iter_mut().enumerate() {
                        let c = vld1q_dup_f32(cols.add(q * ck + m));
                        a[0] = mul_add(a[0], w_m[0], c);
                        a[1] = mul_add(a[1], w_m[1], c);
                    }
                }
            }
        }
        for (r, acc_r) in acc.iter().enumerate() {
            for (q, a) in acc_r.iter().enumerate() {
                store8(a, out, r * BLOCK_ROWS, out_len, p0 + q);
            }
        }
        P
    }
}

/// A zero vector.
#[inline(always)]
fn zero() -> float32x4_t {
    // SAFETY: a register constant.
    unsafe { vdupq_n_f32(0.0) }
}

/// `Linear` as `reference::linear`: each output is its bias plus the sum of its products, added in
/// input order (the sum starting from the first product, as `Iterator::sum` does); the shared
/// driver (`blocked::linear_tiles`): up to 4 Blocked8 blocks of rows at a time, the last
/// `rows mod 8` rows by the reference.
#[target_feature(enable = "neon")]
unsafe fn linear(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
    blocked::linear_tiles(NeonTiles, input, weight, bias, out)
}

impl LinearTiles for NeonTiles {
    #[inline(always)]
    fn rows<const R: usize>(self, input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32], o: usize) -> usize {
        linear_rows::<R>(input, weight, bias, out, o)
    }
}

/// Rows `o .. o + 8·R` of [`linear`]; returns `8·R`.
#[inline(always)]
fn linear_rows<const R: usize>(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32], o: usize) -> usize {
    let n = input.len();
    let w = &weight[o * n..(o + R * BLOCK_ROWS) * n];
    let mut sum = [[zero(); HALVES]; R];
    for (i, &x) in input.iter().enumerate() {
        // SAFETY: block `r < R`'s tap `i < n` is 8 floats at `r·8·n + i·8` inside `w`
        // (sliced above to `8·R·n`).
        unsafe {
            let x = vdupq_n_f32(x);
            for (r, s) in sum.iter_mut().enumerate() {
                let w_i = load8(w[r * BLOCK_ROWS * n + i * BLOCK_ROWS..][..BLOCK_ROWS].as_ptr());
                for (h, s_h) in s.iter_mut().enumerate() {
                    let product = vmulq_f32(w_i[h], x);
                    *s_h = if i == 0 { product } else { vaddq_f32(*s_h, product) };
                }
            }
        }
    }
    for (r, s) in sum.iter().enumerate() {
        let at = o + r * BLOCK_ROWS;
        // SAFETY: `bias[at..]` and `out[at..]` hold 8 floats (sliced).
        unsafe {
            let b = load8(bias[at..at + BLOCK_ROWS].as_ptr());
            let dst = out[at..at + BLOCK_ROWS].as_mut_ptr();
            vst1q_f32(dst, vaddq_f32(b[0], s[0]));
            vst1q_f32(dst.add(LANES), vaddq_f32(b[1], s[1]));
        }
    }
    R * BLOCK_ROWS
}

/// The NEON tiles of [`blocked::conv_transpose1d_blocked`]: 16 or 8 output channels at a time.
impl TransposeTiles for NeonTiles {
    fn tile<const R: usize>(
        self,
        s: &Conv1dShape,
        tile: PhaseTile,
        xp: (&[f32], usize),
        params: (&[f32], &[f32]),
        o: usize,
        out: (&mut [f32], usize),
    ) -> usize {
        transpose_tile::<R>(s, tile, xp, params, o, out)
    }
}

/// Output channels `o .. o + 8·R` (whole Blocked8 blocks) of one [`PhaseTile`], in the order
/// of the scalar `transpose_channel`; returns `8·R`.
#[inline(always)]
fn transpose_tile<const R: usize>(
    s: &Conv1dShape,
    tile: PhaseTile,
    (xp, row_len): (&[f32], usize),
    (weight, bias): (&[f32], &[f32]),
    o: usize,
    (out, out_len): (&mut [f32], usize),
) -> usize {
    let (ck, k) = (s.cin * s.kernel, s.kernel);
    let (w, b) = (&weight[o * ck..(o + R * BLOCK_ROWS) * ck], &bias[o..o + R * BLOCK_ROWS]);
    let mut acc = [[[zero(); HALVES]; COLS]; R];
    for (r, acc_r) in acc.iter_mut().enumerate() {
        // SAFETY: `b` holds 8·R floats.
        *acc_r = [unsafe { load8(b[r * BLOCK_ROWS..][..BLOCK_ROWS].as_ptr()) }; COLS];
    }
    if tile.taps > 0 {
        for (i, xp_i) in xp.chunks_exact(row_len).enumerate() {
            let window = &xp_i[tile.lo..tile.lo + tile.taps - 1 + COLS];
            for u in 0..tile.taps {
                let j = tile.phase + (tile.taps - 1 - u) * s.stride;
                for (r, acc_r) in acc.iter_mut().enumerate() {
                    let at = r * BLOCK_ROWS * ck + (i * k + j) * BLOCK_ROWS;
                    // SAFETY: block `r`'s tap `i·k + j < ck` is 8 floats inside `w` (sliced).
                    let w_m = unsafe { load8(w[at..at + BLOCK_ROWS].as_ptr()) };
                    for (a, c) in acc_r.iter_mut().zip(&window[u..u + COLS]) {
                        // SAFETY: a register broadcast.
                        let c = unsafe { vdupq_n_f32(*c) };
                        a[0] = mul_add(a[0], w_m[0], c);
                        a[1] = mul_add(a[1], w_m[1], c);
                    }
                }
            }
        }
    }
    for (r, acc_r) in acc.iter().enumerate() {
        for (q, a) in acc_r.iter().enumerate().take(tile.width) {
            store8(a, out, o + r * BLOCK_ROWS, out_len, tile.q0 + q * s.stride);
        }
    }
    R * BLOCK_ROWS
}

// Tested by the f32 conformance suite (`backend/mod.rs`, `testing::f32_kernel_conformance!`).
