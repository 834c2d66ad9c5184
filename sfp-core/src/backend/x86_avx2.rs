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
//! Integer kernels and the transposed convolution are [`Portable`]'s, as is everything on a
//! CPU without AVX2 (detected once with `cpuid`; `core` has no `is_x86_feature_detected!`).

use core::arch::x86_64::*;
use core::sync::atomic::{AtomicU8, Ordering};

use super::{Kernels, Portable};
use crate::ops::{self, Conv1dShape};
use crate::quant::Activation;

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
    fn conv1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32], cols: &mut [f32]) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { conv1d(s, x, len, weight, bias, out, cols) }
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
            unsafe { linear(input, weight, bias, out) }
        } else {
            Portable::linear(input, weight, bias, out)
        }
    }

    fn group_norm_in_place(x: &mut [f32], channels: usize, groups: usize, gamma: &[f32], beta: &[f32]) {
        if avx2_available() && groups == LANES && x.len() % channels == 0 {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { group_norm_in_place(x, channels, gamma, beta) }
        } else {
            ops::group_norm_in_place(x, channels, groups, gamma, beta)
        }
    }

    fn mish_in_place(values: &mut [f32]) {
        if avx2_available() {
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe { mish_in_place(values) }
        } else {
            ops::mish_in_place(values)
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
        Portable::conv1d_acc(s, x, len, weight, cols, emit)
    }

    fn conv_transpose1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        scratch: (&mut [i16], &mut [i8]),
        emit: impl FnMut(usize, usize, i64),
    ) {
        Portable::conv_transpose1d_acc(s, x, len, weight, scratch, emit)
    }

    fn linear_acc(weight: &[i8], x: &[i16], scratch: &mut [i16], emit: impl FnMut(usize, i64)) {
        Portable::linear_acc(weight, x, scratch, emit)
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

/// `Conv1d` as `ops::conv1d` (bit-identical for finite values; zero sums may differ in sign),
/// through position-major columns `cols[p·cin·k + i·k + j] = x[i, p·stride + j − padding]`.
#[target_feature(enable = "avx2")]
unsafe fn conv1d(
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
    let cols = &mut cols[..out_len * ck];
    // The kernel sizes of the SPEC network get copies of known length (no `memcpy` calls).
    match s.kernel {
        1 => im2col::<1>(s, x, len, cols),
        3 => im2col::<3>(s, x, len, cols),
        5 => im2col::<5>(s, x, len, cols),
        _ => im2col::<0>(s, x, len, cols),
    }
    let cols = &*cols;
    let full = s.cout - s.cout % LANES;
    for o in (0..full).step_by(LANES) {
        let tile = Tile { w: &weight[o * ck..(o + LANES) * ck], bias: &bias[o..o + LANES], cols, ck };
        let out_o = &mut out[o * out_len..(o + LANES) * out_len];
        let mut p = 0;
        while p < out_len {
            p += match out_len - p {
                8.. => tile.run::<8>(p, out_o, out_len),
                4.. => tile.run::<4>(p, out_o, out_len),
                2.. => tile.run::<2>(p, out_o, out_len),
                _ => tile.run::<1>(p, out_o, out_len),
            };
        }
    }
    // The last cout mod 8 channels, one output at a time in the same order.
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

/// Position-major columns: `cols[p·cin·k + i·k + j] = x[i, p·stride + j − padding]`, zero
/// outside the input. `K` is the kernel size, or 0 for "known at run time only".
#[inline(always)]
fn im2col<const K: usize>(s: &Conv1dShape, x: &[f32], len: usize, cols: &mut [f32]) {
    let (k, pad) = (if K > 0 { K } else { s.kernel }, s.padding);
    for (p, col) in cols.chunks_exact_mut(s.cin * k).enumerate() {
        // Position p reads x[i, start − pad .. start − pad + k].
        let start = p * s.stride;
        if start >= pad && start - pad + k <= len {
            let lo = start - pad;
            for (col_i, x_i) in col.chunks_exact_mut(k).zip(x.chunks_exact(len)) {
                if K > 0 {
                    let taps: &[f32; K] = x_i[lo..lo + K].try_into().expect("K taps");
                    let dst: &mut [f32; K] = col_i.try_into().expect("K taps");
                    *dst = *taps;
                } else {
                    col_i.copy_from_slice(&x_i[lo..lo + k]);
                }
            }
            continue;
        }
        for (col_i, x_i) in col.chunks_exact_mut(k).zip(x.chunks_exact(len)) {
            for (j, c) in col_i.iter_mut().enumerate() {
                let pos = start + j;
                *c = if pos >= pad && pos - pad < len { x_i[pos - pad] } else { 0.0 };
            }
        }
    }
}

/// 8 output channels of a convolution: their weight rows, biases and the columns.
struct Tile<'a> {
    w: &'a [f32],
    bias: &'a [f32],
    cols: &'a [f32],
    ck: usize,
}

impl Tile<'_> {
    /// Outputs `p0 .. p0 + P` of the 8 channels into `out` (`[8, out_len]`); returns `P`.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn run<const P: usize>(&self, p0: usize, out: &mut [f32], out_len: usize) -> usize {
        let ck = self.ck;
        // The bounds every pointer below stays inside.
        assert!(self.w.len() >= LANES * ck && self.cols.len() >= (p0 + P) * ck && self.bias.len() >= LANES);
        let w = self.w.as_ptr();
        // SAFETY: `cols` holds positions `p0 .. p0 + P` (asserted).
        let cols = unsafe { self.cols.as_ptr().add(p0 * ck) };
        // SAFETY: `bias` holds 8 floats (asserted).
        let b = unsafe { _mm256_loadu_ps(self.bias.as_ptr()) };
        let mut acc = [b; P];
        let mut m = 0;
        while m + LANES <= ck {
            // SAFETY: rows `i < 8` at taps `m .. m + 8 ≤ ck`, positions `q < P` at tap
            // `m + j < ck`: inside the asserted lengths.
            unsafe {
                let rows = [0, 1, 2, 3, 4, 5, 6, 7].map(|i| w.add(i * ck + m));
                let w_t = transpose8([
                    _mm256_loadu_ps(rows[0]),
                    _mm256_loadu_ps(rows[1]),
                    _mm256_loadu_ps(rows[2]),
                    _mm256_loadu_ps(rows[3]),
                    _mm256_loadu_ps(rows[4]),
                    _mm256_loadu_ps(rows[5]),
                    _mm256_loadu_ps(rows[6]),
                    _mm256_loadu_ps(rows[7]),
                ]);
                for (j, w_j) in w_t.iter().enumerate() {
                    for (q, a) in acc.iter_mut().enumerate() {
                        let c = _mm256_broadcast_ss(&*cols.add(q * ck + m + j));
                        *a = _mm256_add_ps(*a, _mm256_mul_ps(*w_j, c));
                    }
                }
            }
            m += LANES;
        }
        while m < ck {
            let w_m = column(self.w, ck, m);
            for (q, a) in acc.iter_mut().enumerate() {
                let c = _mm256_broadcast_ss(&self.cols[(p0 + q) * ck + m]);
                *a = _mm256_add_ps(*a, _mm256_mul_ps(w_m, c));
            }
            m += 1;
        }
        for (q, a) in acc.iter().enumerate() {
            let mut lanes = [0.0f32; LANES];
            // SAFETY: `lanes` holds 8 floats.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), *a) };
            for (i, v) in lanes.iter().enumerate() {
                out[i * out_len + p0 + q] = *v;
            }
        }
        P
    }
}

/// `Linear` as `ops::linear`: each output is its bias plus the sum of its products, added in
/// input order; 8 rows at a time.
#[target_feature(enable = "avx2")]
unsafe fn linear(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
    let n = input.len();
    let full = if n == 0 { 0 } else { out.len() - out.len() % LANES };
    for o in (0..full).step_by(LANES) {
        let w = &weight[o * n..(o + LANES) * n];
        // The sum starts from the first product, as `Iterator::sum` (from −0.0) does.
        let mut sum = _mm256_mul_ps(column(w, n, 0), _mm256_set1_ps(input[0]));
        let mut i = 1;
        while i + LANES <= n {
            for (j, w_j) in load_transposed(w, n, i).iter().enumerate() {
                sum = _mm256_add_ps(sum, _mm256_mul_ps(*w_j, _mm256_set1_ps(input[i + j])));
            }
            i += LANES;
        }
        while i < n {
            sum = _mm256_add_ps(sum, _mm256_mul_ps(column(w, n, i), _mm256_set1_ps(input[i])));
            i += 1;
        }
        // SAFETY: `bias[o..]` and `out[o..]` hold 8 floats.
        unsafe {
            let b = _mm256_loadu_ps(bias[o..o + LANES].as_ptr());
            _mm256_storeu_ps(out[o..o + LANES].as_mut_ptr(), _mm256_add_ps(b, sum));
        }
    }
    ops::linear(input, &weight[full * n..], &bias[full..], &mut out[full..]);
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
    let mut sum = term(mean, column(x, gl, 0));
    let mut i = 1;
    while i + LANES <= gl {
        for v in load_transposed(x, gl, i) {
            sum = _mm256_add_ps(sum, term(mean, v));
        }
        i += LANES;
    }
    while i < gl {
        sum = _mm256_add_ps(sum, term(mean, column(x, gl, i)));
        i += 1;
    }
    sum
}

/// `ops::group_norm_in_place` with 8 groups: both passes' sums one lane per group.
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
    let eps = _mm256_set1_ps(crate::ops::GROUP_NORM_EPS);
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

/// [`ops::mish`] of every element: 8 at a time where all 8 lie in the vector path's domain.
#[target_feature(enable = "avx2")]
unsafe fn mish_in_place(values: &mut [f32]) {
    let (lo, hi) = (_mm256_set1_ps(-MISH_DOMAIN), _mm256_set1_ps(MISH_DOMAIN));
    let mut chunks = values.chunks_exact_mut(LANES);
    for chunk in &mut chunks {
        // SAFETY: `chunk` holds 8 floats.
        let x = unsafe { _mm256_loadu_ps(chunk.as_ptr()) };
        let inside = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(x, lo), _mm256_cmp_ps::<_CMP_LE_OQ>(x, hi));
        if _mm256_movemask_ps(inside) == 0xff {
            // SAFETY: as above.
            unsafe { _mm256_storeu_ps(chunk.as_mut_ptr(), mish8(x)) };
        } else {
            ops::mish_in_place(chunk);
        }
    }
    ops::mish_in_place(chunks.into_remainder());
}

/// The vector Mish is exact for `|x| ≤` this (see the module docs).
const MISH_DOMAIN: f32 = 16.0;

/// `x · tanhf(log1pf(expf(x)))` for 8 values in `[−16, 16]`, bit-identical to `libm`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn mish8(x: __m256) -> __m256 {
    _mm256_mul_ps(x, tanhf_positive(log1pf_positive(expf(x))))
}

/// Helpers over 8 lanes.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn splat(bits: u32) -> __m256 {
    _mm256_castsi256_ps(_mm256_set1_epi32(bits as i32))
}

#[inline]
#[target_feature(enable = "avx2")]
unsafe fn abs_bits(x: __m256) -> __m256i {
    _mm256_and_si256(_mm256_castps_si256(x), _mm256_set1_epi32(0x7fff_ffff))
}

/// Lanes where `a > b` as unsigned integers below 2³¹ (all the bit patterns compared here).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn gt(a: __m256i, b: u32) -> __m256 {
    _mm256_castsi256_ps(_mm256_cmpgt_epi32(a, _mm256_set1_epi32(b as i32)))
}

/// `if mask { a } else { b }` per lane.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn select(mask: __m256, a: __m256, b: __m256) -> __m256 {
    _mm256_blendv_ps(b, a, mask)
}

#[inline]
#[target_feature(enable = "avx2")]
unsafe fn select_i(mask: __m256, a: __m256i, b: __m256i) -> __m256i {
    _mm256_castps_si256(_mm256_blendv_ps(_mm256_castsi256_ps(b), _mm256_castsi256_ps(a), mask))
}

/// `2^k` for `k` in the normal exponent range.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn pow2(k: __m256i) -> __m256 {
    _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(k, _mm256_set1_epi32(0x7f))))
}

/// Lanes where `k == v`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn k_is(k: __m256i, v: i32) -> __m256 {
    _mm256_castsi256_ps(_mm256_cmpeq_epi32(k, _mm256_set1_epi32(v)))
}

/// `−v`, exactly (the sign bit flipped).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn neg(v: __m256) -> __m256 {
    _mm256_xor_ps(v, splat(0x8000_0000))
}

/// `±0.5` with the sign of `x`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn half_with_sign_of(x: __m256) -> __m256 {
    let sign = _mm256_and_ps(x, splat(0x8000_0000));
    _mm256_or_ps(_mm256_set1_ps(0.5), sign)
}

/// `libm::expf` for `x ∈ [−16, 16]`: reduction by `k·ln 2`, its rational approximation,
/// scaling by `2^k`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn expf(x: __m256) -> __m256 {
    let (ln2_hi, ln2_lo, inv_ln2) = (splat(0x3f31_7200), splat(0x35bf_be8e), splat(0x3fb8_aa3b));
    let (p1, p2) = (splat(0x3e2a_aa8f), splat(0xbb35_5215));
    let hx = abs_bits(x);
    let one = _mm256_set1_ps(1.0);
    let negative = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_LT_OQ>(x, _mm256_setzero_ps()));
    // |x| > 1.5 ln 2: k = trunc(x / ln 2 ± 0.5); |x| > 0.5 ln 2: k = ±1; else 0.
    let k_far = _mm256_cvttps_epi32(_mm256_add_ps(_mm256_mul_ps(inv_ln2, x), half_with_sign_of(x)));
    let k_near = _mm256_or_si256(_mm256_set1_epi32(1), negative); // 1 or −1
    let k = select_i(gt(hx, 0x3f85_1592), k_far, select_i(gt(hx, 0x3eb1_7218), k_near, _mm256_setzero_si256()));
    let kf = _mm256_cvtepi32_ps(k);
    // With k = 0 these give hi = x, lo = 0, r = x: the reference's middle branch.
    let hi = _mm256_sub_ps(x, _mm256_mul_ps(kf, ln2_hi));
    let lo = _mm256_mul_ps(kf, ln2_lo);
    let r = _mm256_sub_ps(hi, lo);
    let rr = _mm256_mul_ps(r, r);
    let c = _mm256_sub_ps(r, _mm256_mul_ps(rr, _mm256_add_ps(p1, _mm256_mul_ps(rr, p2))));
    let q = _mm256_div_ps(_mm256_mul_ps(r, c), _mm256_sub_ps(_mm256_set1_ps(2.0), c));
    let y = _mm256_add_ps(one, _mm256_add_ps(_mm256_sub_ps(q, lo), hi));
    let scaled = _mm256_mul_ps(y, pow2(k));
    // |x| ≤ 2^−14: 1 + x.
    select(gt(hx, 0x3900_0000), scaled, _mm256_add_ps(one, x))
}

/// `libm::log1pf` for `e ∈ [2^−24, 2^24)` (what `expf` gives on `[−16, 16]`).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn log1pf_positive(e: __m256) -> __m256 {
    let (ln2_hi, ln2_lo) = (splat(0x3f31_7180), splat(0x3717_f7d1));
    let (lg1, lg2, lg3, lg4) = (splat(0x3f2a_aaaa), splat(0x3ecc_ce13), splat(0x3e91_e9ee), splat(0x3e78_9e26));
    let one = _mm256_set1_ps(1.0);
    // 1 + e ≥ √2 (roughly): reduce u = 1 + e to 2^k · (1 + f), with a correction term c.
    let u = _mm256_add_ps(one, e);
    let iu = _mm256_add_epi32(_mm256_castps_si256(u), _mm256_set1_epi32(0x3f80_0000 - 0x3f35_04f3));
    let k = _mm256_sub_epi32(_mm256_srli_epi32::<23>(iu), _mm256_set1_epi32(0x7f));
    let c_far = _mm256_sub_ps(one, _mm256_sub_ps(u, e));
    let c_near = _mm256_sub_ps(e, _mm256_sub_ps(u, one));
    let k_ge2 = _mm256_castsi256_ps(_mm256_cmpgt_epi32(k, _mm256_set1_epi32(1)));
    let c_big = _mm256_div_ps(select(k_ge2, c_far, c_near), u);
    let reduced =
        _mm256_add_epi32(_mm256_and_si256(iu, _mm256_set1_epi32(0x007f_ffff)), _mm256_set1_epi32(0x3f35_04f3));
    let f_big = _mm256_sub_ps(_mm256_castsi256_ps(reduced), one);
    // e < √2 − 1: k = 0, c = 0, f = e.
    let small = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(0x3ed4_13d0), _mm256_castps_si256(e)));
    let f = select(small, e, f_big);
    let c = select(small, _mm256_setzero_ps(), c_big);
    let dk = select(small, _mm256_setzero_ps(), _mm256_cvtepi32_ps(k));
    let s = _mm256_div_ps(f, _mm256_add_ps(_mm256_set1_ps(2.0), f));
    let z = _mm256_mul_ps(s, s);
    let w = _mm256_mul_ps(z, z);
    let t1 = _mm256_mul_ps(w, _mm256_add_ps(lg2, _mm256_mul_ps(w, lg4)));
    let t2 = _mm256_mul_ps(z, _mm256_add_ps(lg1, _mm256_mul_ps(w, lg3)));
    let r = _mm256_add_ps(t2, t1);
    let hfsq = _mm256_mul_ps(_mm256_mul_ps(_mm256_set1_ps(0.5), f), f);
    let a = _mm256_add_ps(_mm256_mul_ps(s, _mm256_add_ps(hfsq, r)), _mm256_add_ps(_mm256_mul_ps(dk, ln2_lo), c));
    _mm256_add_ps(_mm256_add_ps(_mm256_sub_ps(a, hfsq), f), _mm256_mul_ps(dk, ln2_hi))
}

/// `libm::tanhf` for `t ∈ (2^−126, 16]`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn tanhf_positive(t: __m256) -> __m256 {
    let w = _mm256_castps_si256(t);
    let (one, two) = (_mm256_set1_ps(1.0), _mm256_set1_ps(2.0));
    // t > log(5/3)/2: from expm1(2t); below: from expm1(−2t).
    let above_low = gt(w, 0x3e82_c578);
    let two_t = _mm256_mul_ps(two, t);
    let y = select(above_low, two_t, neg(two_t));
    let e = expm1f(y);
    // 1 − 2/(e + 2), e/(e + 2) or −e/(e + 2): one division, of the numerator each lane needs.
    let above_mid = gt(w, 0x3f0c_9f54);
    let numerator = select(above_mid, two, select(above_low, e, neg(e)));
    let q = _mm256_div_ps(numerator, _mm256_add_ps(e, two));
    let r = select(above_mid, _mm256_sub_ps(one, q), q);
    // t > 10: 1.
    select(gt(w, 0x4120_0000), one, r)
}

/// `libm::expm1f` for `y ∈ [−1, 32]` (what `tanhf_positive` passes).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn expm1f(y: __m256) -> __m256 {
    let (ln2_hi, ln2_lo, inv_ln2) = (splat(0x3f31_7180), splat(0x3717_f7d1), splat(0x3fb8_aa3b));
    let (q1, q2) = (splat(0xbd08_8868), splat(0x3acf_3010));
    let (half, one) = (_mm256_set1_ps(0.5), _mm256_set1_ps(1.0));
    let hy = abs_bits(y);
    let negative = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_LT_OQ>(y, _mm256_setzero_ps()));
    let k_far = _mm256_cvttps_epi32(_mm256_add_ps(_mm256_mul_ps(inv_ln2, y), half_with_sign_of(y)));
    let k_near = _mm256_or_si256(_mm256_set1_epi32(1), negative);
    let reduce = gt(hy, 0x3eb1_7218);
    let far =
        _mm256_xor_ps(_mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(0x3f85_1592), hy)), splat(0xffff_ffff));
    let k = select_i(reduce, select_i(far, k_far, k_near), _mm256_setzero_si256());
    let kf = _mm256_cvtepi32_ps(k);
    // With k = 0: hi = y, lo = 0, x = y, c = 0, as the reference's unreduced branch.
    let hi = _mm256_sub_ps(y, _mm256_mul_ps(kf, ln2_hi));
    let lo = _mm256_mul_ps(kf, ln2_lo);
    let x = _mm256_sub_ps(hi, lo);
    let c = _mm256_sub_ps(_mm256_sub_ps(hi, x), lo);
    let hfx = _mm256_mul_ps(half, x);
    let hxs = _mm256_mul_ps(x, hfx);
    let r1 = _mm256_add_ps(one, _mm256_mul_ps(hxs, _mm256_add_ps(q1, _mm256_mul_ps(hxs, q2))));
    let t = _mm256_sub_ps(_mm256_set1_ps(3.0), _mm256_mul_ps(r1, hfx));
    let e = _mm256_mul_ps(
        hxs,
        _mm256_div_ps(_mm256_sub_ps(r1, t), _mm256_sub_ps(_mm256_set1_ps(6.0), _mm256_mul_ps(x, t))),
    );
    let k0 = _mm256_sub_ps(x, _mm256_sub_ps(_mm256_mul_ps(x, e), hxs));
    let e = _mm256_sub_ps(_mm256_sub_ps(_mm256_mul_ps(x, _mm256_sub_ps(e, c)), c), hxs);
    let km1 = _mm256_sub_ps(_mm256_mul_ps(half, _mm256_sub_ps(x, e)), half);
    let k1_low = _mm256_mul_ps(_mm256_set1_ps(-2.0), _mm256_sub_ps(e, _mm256_add_ps(x, half)));
    let k1_high = _mm256_add_ps(one, _mm256_mul_ps(_mm256_set1_ps(2.0), _mm256_sub_ps(x, e)));
    let k1 = select(_mm256_cmp_ps::<_CMP_LT_OQ>(x, _mm256_set1_ps(-0.25)), k1_low, k1_high);
    let two_k = pow2(k);
    let two_minus_k = pow2(_mm256_sub_epi32(_mm256_setzero_si256(), k));
    let k_lt23 = _mm256_mul_ps(_mm256_add_ps(_mm256_sub_ps(x, e), _mm256_sub_ps(one, two_minus_k)), two_k);
    let k_ge23 = _mm256_mul_ps(_mm256_add_ps(_mm256_sub_ps(x, _mm256_add_ps(e, two_minus_k)), one), two_k);
    let large = select(_mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(23), k)), k_lt23, k_ge23);
    let r = select(k_is(k, 0), k0, select(k_is(k, -1), km1, select(k_is(k, 1), k1, large)));
    // |y| < 2^−25: y.
    select(_mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(0x3300_0000), hy)), y, r)
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;
    use crate::testing::{conv_shape, values};
    use std::vec;
    use std::vec::Vec;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]

        /// Every shape (cout and cin·k remainders of 8, strides, paddings): equal to the
        /// reference convolution; garbage in the output and scratch does not matter.
        #[test]
        fn conv1d_equals_reference((s, len, [x, w, b]) in conv_shape(false, 40, 20).prop_flat_map(|(s, len)| {
            let parts = [s.cin * len, s.cout * s.cin * s.kernel, s.cout];
            (Just(s), Just(len), parts.map(values))
        })) {
            let out_len = s.conv_out_len(len);
            let mut want = vec![0.0; s.cout * out_len];
            ops::conv1d(&s, &x, len, &w, &b, &mut want);
            let mut got = vec![7.0; s.cout * out_len];
            let mut cols = vec![7.0; ops::conv1d_scratch_len(&s, len)];
            X86Avx2::conv1d(&s, &x, len, &w, &b, &mut got, &mut cols);
            prop_assert!(got == want, "{s:?} len {len}");
        }

        #[test]
        fn linear_equals_reference((rows, x, w, b) in (1usize..40, 1usize..70).prop_flat_map(|(rows, n)| {
            (Just(rows), values(n), values(rows * n), values(rows))
        })) {
            let mut want = vec![0.0; rows];
            ops::linear(&x, &w, &b, &mut want);
            let mut got = vec![7.0; rows];
            X86Avx2::linear(&x, &w, &b, &mut got);
            prop_assert!(got == want);
        }

        #[test]
        fn group_norm_equals_reference((channels, x, gamma, beta) in (1usize..9, 1usize..20).prop_flat_map(|(per, len)| {
            let channels = 8 * per;
            (Just(channels), values(channels * len), values(channels), values(channels))
        })) {
            let mut want = x.clone();
            ops::group_norm_in_place(&mut want, channels, 8, &gamma, &beta);
            let mut got = x;
            X86Avx2::group_norm_in_place(&mut got, channels, 8, &gamma, &beta);
            prop_assert!(got.iter().zip(&want).all(|(g, w)| g.to_bits() == w.to_bits()));
        }
    }

    #[test]
    fn mish_of_any_length_equals_reference() {
        let xs: Vec<f32> = (0..37).map(|i| i as f32 * 0.77 - 13.0).collect();
        for n in 0..xs.len() {
            let mut got = xs[..n].to_vec();
            X86Avx2::mish_in_place(&mut got);
            assert!(got.iter().zip(&xs).all(|(g, &x)| g.to_bits() == ops::mish(x).to_bits()));
        }
    }

    /// Compares the vector Mish with `ops::mish` on `xs` (multiples of 8 long), bit for bit.
    fn check_mish(xs: &[f32]) {
        assert!(avx2_available(), "these tests need AVX2");
        let mut got = xs.to_vec();
        // SAFETY: AVX2 is available (asserted above).
        unsafe { mish_in_place(&mut got) };
        for (x, g) in xs.iter().zip(&got) {
            let want = ops::mish(*x);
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
