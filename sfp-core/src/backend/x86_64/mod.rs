//! x86-64 host kernels with AVX2, picked at run time: the f32 convolution, Linear, GroupNorm
//! statistics and Mish, **bit-identical** to the scalar references.
//!
//! Bit-identity, not just closeness: every output is computed with the same f32 operations in
//! the same order as the reference (start from the bias, add `w · x` products one at a time,
//! multiply and add rounded separately), so host runs, MCU runs and the closed-loop results
//! stay what they were. The vectors therefore never run along a sum, always across
//! independent ones:
//!
//! - **Convolution and Linear**: 8 output channels per vector. Weights are stored
//!   `[cout, cin·k]`, so 8 rows × 8 taps are loaded and transposed in registers (24 shuffles)
//!   into 8 vectors of one tap across 8 channels; each is multiplied by a broadcast column
//!   value and added to the accumulators of up to 8 positions.
//! - **GroupNorm**: the 8 groups' sums (mean, then variance) side by side, one lane per group,
//!   with the same transpose.
//! - **Mish**: `x · tanhf(log1pf(expf(x)))` as the `libm` crate computes each of the three
//!   (FreeBSD's float algorithms), every branch evaluated and the right one selected per lane.
//!   The vector path covers `x ∈ [−16, 16]`, where those functions take a handful of branches
//!   (checked exhaustively by an ignored test, and on random and boundary values by the
//!   normal ones); a vector with any lane outside, or NaN, goes through the scalar `libm` path.
//!
//! No FMA: a fused multiply-add rounds once where the reference rounds twice. On the cores
//! this was measured on (AMD Zen 3) multiplies and adds issue on separate pipes, so keeping
//! them apart costs little throughput.
//!
//! The integer kernels run along their reductions with `vpmaddwd` ([`integer`]); the f32
//! transposed convolution is [`Portable`]'s, as is everything on a CPU without AVX2 (detected once with `cpuid`; `core` has no `is_x86_feature_detected!`).

mod elementwise;
mod integer;
mod mish;
mod packed;

use core::arch::x86_64::*;
use core::sync::atomic::{AtomicU8, Ordering};

pub use packed::X86Avx2Packed;

use super::blocked::{self, ConvBlocks, ConvTiles, LinearTiles};
use super::columns::im2col;
use super::{Kernels, Portable};
use crate::backend::reference::{self, Conv1dShape};
use crate::quant::{Activation, MishTable};

/// AVX2 kernels where the CPU has AVX2, [`Portable`] elsewhere; bit-identical / bit-exact to
/// [`super::Reference`] either way.
#[derive(Clone, Copy, Debug, Default)]
pub struct X86Avx2;

/// Whether this CPU and OS run AVX2 code: cached after the first call.
pub fn avx2_available() -> bool {
    // 0: not yet known, 1: no, 2: yes.
    static STATE: AtomicU8 = AtomicU8::new(0);
    match STATE.load(Ordering::Relaxed) {
        1 => false,
        2 => true,
        _ => {
            let yes = detect_avx2();
            STATE.store(if yes { 2 } else { 1 }, Ordering::Relaxed);
            yes
        }
    }
}

/// CPUID: leaf 1 says AVX and OSXSAVE, XCR0 that the OS saves the YMM state, leaf 7 AVX2.
// `cpuid` became a safe function in Rust 1.87; the blocks keep older compilers building.
#[allow(unused_unsafe)]
fn detect_avx2() -> bool {
    // SAFETY: `cpuid` exists on every x86-64 processor.
    let (max_leaf, leaf1) = unsafe { (__cpuid(0).eax, __cpuid(1)) };
    let osxsave_avx = (1 << 27) | (1 << 28);
    if max_leaf < 7 || leaf1.ecx & osxsave_avx != osxsave_avx {
        return false;
    }
    // SAFETY: OSXSAVE is set, so the OS has enabled `xgetbv`.
    let xcr0 = unsafe { _xgetbv(0) };
    // SAFETY: leaf 7 exists (max_leaf >= 7).
    let leaf7 = unsafe { __cpuid_count(7, 0) };
    xcr0 & 0b110 == 0b110 && leaf7.ebx & (1 << 5) != 0
}

impl Kernels for X86Avx2 {
    type Fallback = Portable;

    fn conv1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32], cols: &mut [f32]) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { conv1d::<false>(s, x, len, weight, bias, out, cols) }
        } else {
            Portable::conv1d(s, x, len, weight, bias, out, cols)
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
        Portable::conv_transpose1d(s, x, len, weight, bias, out, cols)
    }

    fn linear(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { linear::<false>(input, weight, bias, out) }
        } else {
            Portable::linear(input, weight, bias, out)
        }
    }

    fn group_norm_in_place(x: &mut [f32], channels: usize, groups: usize, gamma: &[f32], beta: &[f32]) {
        if avx2_available() && groups == LANES && x.len() % channels == 0 {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { group_norm_in_place(x, channels, gamma, beta) }
        } else {
            reference::group_norm_in_place(x, channels, groups, gamma, beta)
        }
    }

    fn mish_in_place(values: &mut [f32]) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { mish::mish_in_place(values) }
        } else {
            reference::mish_in_place(values)
        }
    }

    fn conv1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        cols: &mut [i16],
        emit: impl FnMut(usize, usize, i64),
    ) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { integer::conv1d_acc(s, x, len, weight, cols, emit) }
        } else {
            Portable::conv1d_acc(s, x, len, weight, cols, emit)
        }
    }

    fn conv_transpose1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        scratch: (&mut [i16], &mut [i8]),
        emit: impl FnMut(usize, usize, i64),
    ) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { integer::conv_transpose1d_acc(s, x, len, weight, scratch, emit) }
        } else {
            Portable::conv_transpose1d_acc(s, x, len, weight, scratch, emit)
        }
    }

    fn mish_film_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        len: usize,
        film: (&[f32], &[f32]),
        inv_scale: f32,
        out: &mut [A],
    ) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { elementwise::mish_film_quantize(mish, e, len, film, inv_scale, out) }
        } else {
            Portable::mish_film_quantize(mish, e, len, film, inv_scale, out)
        }
    }

    fn mish_residual_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        residual: &[f32],
        inv_scale: f32,
        out: &mut [A],
    ) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { elementwise::mish_residual_quantize(mish, e, residual, inv_scale, out) }
        } else {
            Portable::mish_residual_quantize(mish, e, residual, inv_scale, out)
        }
    }

    fn mish_identity_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        x: (&[A], f32),
        inv_scale: f32,
        out: &mut [A],
    ) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { elementwise::mish_identity_quantize(mish, e, x, inv_scale, out) }
        } else {
            Portable::mish_identity_quantize(mish, e, x, inv_scale, out)
        }
    }

    fn linear_acc(weight: &[i8], x: &[i16], scratch: &mut [i16], emit: impl FnMut(usize, i64)) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { integer::linear_acc(weight, x, emit) }
        } else {
            Portable::linear_acc(weight, x, scratch, emit)
        }
    }
}

/// f32 lanes of a vector: output channels per tile, groups per GroupNorm pass.
const LANES: usize = 8;

/// Transposes 8 rows of 8: `out[j]` lane `i` is `rows[i]` lane `j`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn transpose8(r: [__m256; 8]) -> [__m256; 8] {
    let t0 = _mm256_unpacklo_ps(r[0], r[1]);
    let t1 = _mm256_unpackhi_ps(r[0], r[1]);
    let t2 = _mm256_unpacklo_ps(r[2], r[3]);
    let t3 = _mm256_unpackhi_ps(r[2], r[3]);
    let t4 = _mm256_unpacklo_ps(r[4], r[5]);
    let t5 = _mm256_unpackhi_ps(r[4], r[5]);
    let t6 = _mm256_unpacklo_ps(r[6], r[7]);
    let t7 = _mm256_unpackhi_ps(r[6], r[7]);
    let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
    let u1 = _mm256_shuffle_ps::<0xee>(t0, t2);
    let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
    let u3 = _mm256_shuffle_ps::<0xee>(t1, t3);
    let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
    let u5 = _mm256_shuffle_ps::<0xee>(t4, t6);
    let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
    let u7 = _mm256_shuffle_ps::<0xee>(t5, t7);
    [
        _mm256_permute2f128_ps::<0x20>(u0, u4),
        _mm256_permute2f128_ps::<0x20>(u1, u5),
        _mm256_permute2f128_ps::<0x20>(u2, u6),
        _mm256_permute2f128_ps::<0x20>(u3, u7),
        _mm256_permute2f128_ps::<0x31>(u0, u4),
        _mm256_permute2f128_ps::<0x31>(u1, u5),
        _mm256_permute2f128_ps::<0x31>(u2, u6),
        _mm256_permute2f128_ps::<0x31>(u3, u7),
    ]
}

/// Element `at + j` of 8 rows `stride` apart, as one vector (lane `i`: row `i`): for the
/// remainders the transpose does not cover.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn column(v: &[f32], stride: usize, at: usize) -> __m256 {
    let e = |i: usize| v[i * stride + at];
    _mm256_setr_ps(e(0), e(1), e(2), e(3), e(4), e(5), e(6), e(7))
}

/// 8 consecutive rows (`stride` apart) from column `at`, transposed: `out[j]` lane `i` is
/// `v[i·stride + at + j]`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn load_transposed(v: &[f32], stride: usize, at: usize) -> [__m256; 8] {
    let row = |i: usize| {
        let row = &v[i * stride + at..i * stride + at + LANES];
        row.as_ptr()
    };
    // SAFETY: each `row(i)` points at 8 floats.
    let rows = unsafe {
        [
            _mm256_loadu_ps(row(0)),
            _mm256_loadu_ps(row(1)),
            _mm256_loadu_ps(row(2)),
            _mm256_loadu_ps(row(3)),
            _mm256_loadu_ps(row(4)),
            _mm256_loadu_ps(row(5)),
            _mm256_loadu_ps(row(6)),
            _mm256_loadu_ps(row(7)),
        ]
    };
    transpose8(rows)
}

/// Taps `m .. m + 8` of the 8 weight rows of the block at `block` (`n` taps per row), one
/// vector per tap (lane `i`: row `i`): plain loads from a [`WeightLayout::Blocked8`](super::WeightLayout::Blocked8) block,
/// loads and a transpose from PyTorch's rows.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn load_taps<const PACKED: bool>(w: &[f32], n: usize, block: usize, m: usize) -> [__m256; 8] {
    if !PACKED {
        // SAFETY: the caller's rows hold taps `m .. m + 8` (as `load_transposed` requires).
        return unsafe { load_transposed(w, n, block + m) };
    }
    let taps = &w[block + m * LANES..block + (m + LANES) * LANES];
    let at = |j: usize| taps[j * LANES..].as_ptr();
    // SAFETY: `taps` holds 8 vectors of 8 floats.
    unsafe {
        [
            _mm256_loadu_ps(at(0)),
            _mm256_loadu_ps(at(1)),
            _mm256_loadu_ps(at(2)),
            _mm256_loadu_ps(at(3)),
            _mm256_loadu_ps(at(4)),
            _mm256_loadu_ps(at(5)),
            _mm256_loadu_ps(at(6)),
            _mm256_loadu_ps(at(7)),
        ]
    }
}

/// Tap `m` of the 8 weight rows of the block starting at `w[0]` (`n` taps per row).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn tap<const PACKED: bool>(w: &[f32], n: usize, m: usize) -> __m256 {
    if PACKED {
        let v = &w[m * LANES..(m + 1) * LANES];
        // SAFETY: `v` holds 8 floats.
        unsafe { _mm256_loadu_ps(v.as_ptr()) }
    } else {
        // SAFETY: the rows hold tap `m`.
        unsafe { column(w, n, m) }
    }
}

/// `Conv1d` as `reference::conv1d` (bit-identical for finite values; zero sums may differ in sign),
/// through position-major columns `cols[p·cin·k + i·k + j] = x[i, p·stride + j − padding]`;
/// `weight` in [`WeightLayout::Blocked8`](super::WeightLayout::Blocked8) when `PACKED`, else PyTorch's order.
/// The driver is the shared one (`blocked::conv1d_tiles`), compiled here for AVX2.
///
/// # Safety
/// The CPU has AVX2.
#[target_feature(enable = "avx2")]
unsafe fn conv1d<const PACKED: bool>(
    s: &Conv1dShape,
    x: &[f32],
    len: usize,
    weight: &[f32],
    bias: &[f32],
    out: &mut [f32],
    cols: &mut [f32],
) {
    // SAFETY: the caller's contract.
    let tiles = unsafe { Avx2Tiles::<PACKED>::assume() };
    blocked::conv1d_tiles(tiles, s, x, len, weight, bias, out, cols)
}

/// `Linear` as `reference::linear`: each output is its bias plus the sum of its products, added in
/// input order; 8 rows at a time (the shared driver, `blocked::linear_tiles`, compiled for AVX2).
///
/// # Safety
/// The CPU has AVX2.
#[target_feature(enable = "avx2")]
unsafe fn linear<const PACKED: bool>(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
    // SAFETY: the caller's contract.
    let tiles = unsafe { Avx2Tiles::<PACKED>::assume() };
    blocked::linear_tiles(tiles, input, weight, bias, out)
}

/// The AVX2 tiles of the shared Blocked8 drivers (`blocked`), reading weights in
/// [`WeightLayout::Blocked8`](super::WeightLayout::Blocked8) when `PACKED`, else PyTorch's
/// rows. A value is the proof that the CPU has AVX2: only [`Avx2Tiles::assume`] makes one.
#[derive(Clone, Copy)]
struct Avx2Tiles<const PACKED: bool>(());

impl<const PACKED: bool> Avx2Tiles<PACKED> {
    /// The tiles.
    ///
    /// # Safety
    /// The CPU has AVX2.
    #[inline(always)]
    unsafe fn assume() -> Self {
        Self(())
    }
}

impl<const PACKED: bool> ConvTiles for Avx2Tiles<PACKED> {
    /// Two blocks of 8 channels where there are: twice the independent sums in flight (the
    /// additions' latency, not their number, bounds short position runs). Packed weights need
    /// no transposed taps in registers, so two blocks fit beside four positions' sums at every
    /// length; PyTorch-ordered ones only on short rows.
    #[inline(always)]
    fn pair_blocks(self, out_len: usize) -> bool {
        PACKED || out_len < 8
    }

    #[inline(always)]
    fn tile<const R: usize, const P: usize>(
        self,
        blocks: &ConvBlocks<'_>,
        p0: usize,
        out: &mut [f32],
        out_len: usize,
    ) -> usize {
        // SAFETY: `self` exists only where the CPU has AVX2.
        unsafe { conv_tile::<PACKED, R, P>(blocks, p0, out, out_len) }
    }
}

impl<const PACKED: bool> LinearTiles for Avx2Tiles<PACKED> {
    #[inline(always)]
    fn rows<const R: usize>(self, input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32], o: usize) -> usize {
        // SAFETY: `self` exists only where the CPU has AVX2.
        unsafe { linear_rows::<R, PACKED>(input, weight, bias, out, o) }
    }
}

/// Outputs `p0 .. p0 + P` of the `8·R` channels of `blocks` (each block in
/// [`WeightLayout::Blocked8`](super::WeightLayout::Blocked8) when `PACKED`, else PyTorch's
/// rows) into `out` (`[8·R, out_len]`); returns `P`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn conv_tile<const PACKED: bool, const R: usize, const P: usize>(
    blocks: &ConvBlocks<'_>,
    p0: usize,
    out: &mut [f32],
    out_len: usize,
) -> usize {
    let ck = blocks.ck;
    // The bounds every pointer below stays inside.
    assert!(blocks.w.len() >= R * LANES * ck && blocks.cols.len() >= (p0 + P) * ck && blocks.bias.len() >= R * LANES);
    // SAFETY: `cols` holds positions `p0 .. p0 + P` (asserted).
    let cols = unsafe { blocks.cols.as_ptr().add(p0 * ck) };
    let mut acc = [[_mm256_setzero_ps(); P]; R];
    for (r, acc_r) in acc.iter_mut().enumerate() {
        // SAFETY: `bias` holds 8·R floats (asserted).
        let b = unsafe { _mm256_loadu_ps(blocks.bias.as_ptr().add(r * LANES)) };
        *acc_r = [b; P];
    }
    let mut m = 0;
    if PACKED {
        // One tap at a time: a vector load per block, a broadcast per position (the
        // weights need no transpose, so nothing is gained by holding 8 taps).
        let w = blocks.w.as_ptr();
        while m < ck {
            // SAFETY: block `r < R` holds taps `< ck` at `r·8·ck + m·8 ..`, 8 floats
            // each; positions `q < P` at tap `m < ck`: inside the asserted lengths.
            unsafe {
                for (r, acc_r) in acc.iter_mut().enumerate() {
                    let w_m = _mm256_loadu_ps(w.add(r * LANES * ck + m * LANES));
                    for (q, a) in acc_r.iter_mut().enumerate() {
                        let c = _mm256_broadcast_ss(&*cols.add(q * ck + m));
                        *a = _mm256_add_ps(*a, _mm256_mul_ps(w_m, c));
                    }
                }
            }
            m += 1;
        }
    }
    while m + LANES <= ck {
        // SAFETY: rows `< 8·R` at taps `m .. m + 8 ≤ ck`, positions `q < P` at tap
        // `m + j < ck`: inside the asserted lengths.
        unsafe {
            let mut w_t = [[_mm256_setzero_ps(); LANES]; R];
            for (r, w_r) in w_t.iter_mut().enumerate() {
                *w_r = load_taps::<PACKED>(blocks.w, ck, r * LANES * ck, m);
            }
            for j in 0..LANES {
                for q in 0..P {
                    let c = _mm256_broadcast_ss(&*cols.add(q * ck + m + j));
                    for (acc_r, w_r) in acc.iter_mut().zip(&w_t) {
                        acc_r[q] = _mm256_add_ps(acc_r[q], _mm256_mul_ps(w_r[j], c));
                    }
                }
            }
        }
        m += LANES;
    }
    while m < ck {
        for (r, acc_r) in acc.iter_mut().enumerate() {
            let w_m = tap::<PACKED>(&blocks.w[r * LANES * ck..], ck, m);
            for (q, a) in acc_r.iter_mut().enumerate() {
                let c = _mm256_broadcast_ss(&blocks.cols[(p0 + q) * ck + m]);
                *a = _mm256_add_ps(*a, _mm256_mul_ps(w_m, c));
            }
        }
        m += 1;
    }
    for (r, acc_r) in acc.iter().enumerate() {
        for (q, a) in acc_r.iter().enumerate() {
            let mut lanes = [0.0f32; LANES];
            // SAFETY: `lanes` holds 8 floats.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), *a) };
            for (i, v) in lanes.iter().enumerate() {
                out[(r * LANES + i) * out_len + p0 + q] = *v;
            }
        }
    }
    P
}

/// Rows `o .. o + 8·R` of [`linear`]; returns `8·R`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn linear_rows<const R: usize, const PACKED: bool>(
    input: &[f32],
    weight: &[f32],
    bias: &[f32],
    out: &mut [f32],
    o: usize,
) -> usize {
    let n = input.len();
    let w = &weight[o * n..(o + R * LANES) * n];
    let block = |r: usize| &w[r * LANES * n..(r + 1) * LANES * n];
    // The sum starts from the first product, as `Iterator::sum` (from −0.0) does.
    let mut sum = [_mm256_setzero_ps(); R];
    let mut i = 0;
    while i + LANES <= n {
        let mut w_t = [[_mm256_setzero_ps(); LANES]; R];
        for (r, w_r) in w_t.iter_mut().enumerate() {
            *w_r = load_taps::<PACKED>(w, n, r * LANES * n, i);
        }
        for j in 0..LANES {
            let x = _mm256_set1_ps(input[i + j]);
            for (s, w_r) in sum.iter_mut().zip(&w_t) {
                let product = _mm256_mul_ps(w_r[j], x);
                *s = if i + j == 0 { product } else { _mm256_add_ps(*s, product) };
            }
        }
        i += LANES;
    }
    while i < n {
        let x = _mm256_set1_ps(input[i]);
        for (r, s) in sum.iter_mut().enumerate() {
            let product = _mm256_mul_ps(tap::<PACKED>(block(r), n, i), x);
            *s = if i == 0 { product } else { _mm256_add_ps(*s, product) };
        }
        i += 1;
    }
    for (r, s) in sum.iter().enumerate() {
        let at = o + r * LANES;
        // SAFETY: `bias[at..]` and `out[at..]` hold 8 floats.
        unsafe {
            let b = _mm256_loadu_ps(bias[at..at + LANES].as_ptr());
            _mm256_storeu_ps(out[at..at + LANES].as_mut_ptr(), _mm256_add_ps(b, *s));
        }
    }
    R * LANES
}

/// `v`, or `(v − mean)²`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn term(mean: Option<__m256>, v: __m256) -> __m256 {
    match mean {
        Some(m) => {
            let d = _mm256_sub_ps(v, m);
            _mm256_mul_ps(d, d)
        }
        None => v,
    }
}

/// Sums of 8 groups of `gl` values (group `g` at `x[g·gl..]`), each in order from its first:
/// of the values themselves, or with `mean` of their squared deviations `(v − mean)²`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn group_sums(x: &[f32], gl: usize, mean: Option<__m256>) -> __m256 {
    let mut sum = _mm256_setzero_ps();
    let mut i = 0;
    while i + LANES <= gl {
        for (j, v) in load_transposed(x, gl, i).into_iter().enumerate() {
            sum = if i + j == 0 { term(mean, v) } else { _mm256_add_ps(sum, term(mean, v)) };
        }
        i += LANES;
    }
    while i < gl {
        let v = term(mean, column(x, gl, i));
        sum = if i == 0 { v } else { _mm256_add_ps(sum, v) };
        i += 1;
    }
    sum
}

/// `reference::group_norm_in_place` with 8 groups: both passes' sums one lane per group.
#[target_feature(enable = "avx2")]
unsafe fn group_norm_in_place(x: &mut [f32], channels: usize, gamma: &[f32], beta: &[f32]) {
    let length = x.len() / channels;
    let per_group = channels / LANES;
    let gl = per_group * length;
    if gl == 0 {
        return;
    }
    let n = _mm256_set1_ps(gl as f32);
    let mean = _mm256_div_ps(group_sums(x, gl, None), n);
    let var = _mm256_div_ps(group_sums(x, gl, Some(mean)), n);
    let eps = _mm256_set1_ps(crate::backend::reference::GROUP_NORM_EPS);
    let inv_std = _mm256_div_ps(_mm256_set1_ps(1.0), _mm256_sqrt_ps(_mm256_add_ps(var, eps)));
    let (mut means, mut inv_stds) = ([0.0f32; LANES], [0.0f32; LANES]);
    // SAFETY: both arrays hold 8 floats.
    unsafe {
        _mm256_storeu_ps(means.as_mut_ptr(), mean);
        _mm256_storeu_ps(inv_stds.as_mut_ptr(), inv_std);
    }
    for (g, group) in x.chunks_exact_mut(gl).enumerate() {
        for (c, row) in group.chunks_exact_mut(length).enumerate() {
            let channel = g * per_group + c;
            let scale = gamma[channel] * inv_stds[g];
            let shift = beta[channel] - means[g] * scale;
            for v in row {
                *v = *v * scale + shift;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::mish::{mish_in_place, MISH_DOMAIN};
    use super::*;
    use std::vec::Vec;

    // The f32 kernels' equality with the references: the conformance suite (`backend/mod.rs`).

    #[test]
    fn mish_of_any_length_equals_reference() {
        let xs: Vec<f32> = (0..37).map(|i| i as f32 * 0.77 - 13.0).collect();
        for n in 0..xs.len() {
            let mut got = xs[..n].to_vec();
            X86Avx2::mish_in_place(&mut got);
            assert!(got.iter().zip(&xs).all(|(g, &x)| g.to_bits() == reference::mish(x).to_bits()));
        }
    }

    /// Compares the vector Mish with `reference::mish` on `xs` (multiples of 8 long), bit for bit.
    fn check_mish(xs: &[f32]) {
        assert!(avx2_available(), "these tests need AVX2");
        let mut got = xs.to_vec();
        // SAFETY: AVX2 is available (asserted above).
        unsafe { mish_in_place(&mut got) };
        for (x, g) in xs.iter().zip(&got) {
            let want = reference::mish(*x);
            assert!(g.to_bits() == want.to_bits(), "mish({x:e} = {:#x}): {g:e} vs libm {want:e}", x.to_bits());
        }
    }

    #[test]
    fn mish_is_libm_on_branch_boundaries_and_random_values() {
        if !avx2_available() {
            return;
        }
        // Both sides of every threshold the vector path selects on, and the domain's ends.
        let mut xs: std::vec::Vec<f32> = std::vec::Vec::new();
        for &x in &[0.0f32, -0.0, 1e-30, -1e-30, 6.1e-5, 0.173, 0.3466, 0.5, 1.0397, 2.0, 9.0, 9.9, 10.0, 10.01, 16.0] {
            for s in [1.0f32, -1.0] {
                let b = (s * x).to_bits();
                for d in 0..16u32 {
                    xs.push(f32::from_bits(b.wrapping_add(d)));
                    xs.push(f32::from_bits(b.wrapping_sub(d)));
                }
            }
        }
        // Thresholds of the inner functions, mapped back to x: expf(x) = √2 − 1 etc.
        for e in [0.41421354f32, 1.0, 3.0, 7.0] {
            xs.push(libm::logf(e));
        }
        // Outside the domain and NaN: the scalar path (mixed into vectors with inside lanes).
        xs.extend([16.5f32, -17.0, 100.0, -100.0, f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.5]);
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for _ in 0..200_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let u = (state >> 40) as f32 / (1u64 << 24) as f32;
            xs.push(-20.0 + 40.0 * u);
        }
        xs.truncate(xs.len() / 8 * 8);
        check_mish(&xs);
    }

    /// Every f32 in the vector domain (about 2.2·10⁹ values; minutes in release):
    /// `cargo test --release -p sfp-core mish_exhaustive -- --ignored`.
    #[test]
    #[ignore]
    fn mish_exhaustive() {
        if !avx2_available() {
            return;
        }
        let top = MISH_DOMAIN.to_bits();
        let mut xs = std::vec::Vec::with_capacity(1 << 20);
        for sign in [0u32, 0x8000_0000] {
            let mut b = 0u32;
            while b <= top {
                xs.clear();
                let end = (b + (1 << 20)).min(top + 1);
                xs.extend((b..end).map(|v| f32::from_bits(v | sign)));
                while xs.len() % 8 != 0 {
                    xs.push(0.0);
                }
                check_mish(&xs);
                b = end;
            }
        }
    }
}
