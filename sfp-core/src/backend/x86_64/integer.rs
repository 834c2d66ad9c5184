//! The integer convolution with AVX2: `vpmaddwd` multiplies 16 weight/activation pairs and
//! adds neighbouring products, 8 `i32` sums per instruction.
//!
//! Integer sums are exact in any order, so these kernels run along the reduction (the
//! `cin·k` taps), which the f32 kernels must not. Weights are widened from `i8` to `i16` as
//! they are loaded (PyTorch's order, as the blob stores them); the 4-position tile's columns
//! are unrolled once per tile, position-major, widened to `i16` whatever the activation type,
//! into the `cin·k·4` elements every backend's scratch holds.

use core::arch::x86_64::*;

use crate::backend::Conv1dShape;
use crate::quant::Activation;

/// Positions per tile (the scratch every backend reserves holds `cin·k` taps for 4).
const TILE: usize = 4;

/// Taps per `vpmaddwd`.
const STEP: usize = 16;

/// Bytes of gathered transposed-convolution weights on the stack (host only): several output
/// channels' worth when one channel's taps fit.
const GATHER_BYTES: usize = 4096;

/// `vpmaddwd` steps an `i32` lane can take before it could overflow: each adds at most two
/// products of `|w| ≤ 128` and `|x| ≤ 32768`.
const SAFE_STEPS: usize = (i32::MAX as usize) / (2 * 128 * 32768);

/// `crate::backend::reference::conv1d_acc` exactly: `emit(o, p, Σ w·x)` once per output.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn conv1d_acc<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    cols: &mut [i16],
    mut emit: impl FnMut(usize, usize, i64),
) {
    let out_len = s.conv_out_len(len);
    let ck = s.cin * s.kernel;
    let cols = &mut cols[..TILE * ck];
    let mut p0 = 0;
    while p0 < out_len {
        let width = TILE.min(out_len - p0);
        let widen = |v: A| v.widen() as i16;
        match s.kernel {
            3 => super::im2col::<3, A, i16>(s, (x, len), (p0, width), cols, widen),
            5 => super::im2col::<5, A, i16>(s, (x, len), (p0, width), cols, widen),
            _ => super::im2col::<0, A, i16>(s, (x, len), (p0, width), cols, widen),
        }
        // Two channels at a time share every column load.
        let weight = &weight[..s.cout * ck];
        let mut pairs = weight.chunks_exact(2 * ck);
        for (pair, w) in pairs.by_ref().enumerate() {
            let (w0, w1) = w.split_at(ck);
            let sums = tile_dot([w0, w1], cols, ck);
            for (c, sums_c) in sums.iter().enumerate() {
                for (q, &acc) in sums_c.iter().enumerate().take(width) {
                    emit(2 * pair + c, p0 + q, acc);
                }
            }
        }
        if !pairs.remainder().is_empty() {
            let [sums] = tile_dot([pairs.remainder()], cols, ck);
            for (q, &acc) in sums.iter().enumerate().take(width) {
                emit(s.cout - 1, p0 + q, acc);
            }
        }
        p0 += TILE;
    }
}

/// `Σ_t w[c][t] · cols[q·ck + t]` for the `C` weight rows `c` and the 4 positions `q`,
/// exactly; each column vector is loaded once for all `C` rows.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn tile_dot<const C: usize>(w: [&[i8]; C], cols: &[i16], ck: usize) -> [[i64; TILE]; C] {
    assert!(w.iter().all(|w| w.len() >= ck) && cols.len() >= TILE * ck);
    let mut total = [[0i64; TILE]; C];
    let vector_taps = ck - ck % STEP;
    let mut t = 0;
    while t < vector_taps {
        let end = (t + SAFE_STEPS * STEP).min(vector_taps);
        let mut acc = [[_mm256_setzero_si256(); TILE]; C];
        while t < end {
            // SAFETY: taps `t .. t + 16 ≤ ck` of every weight row and of each position's
            // columns, inside the asserted lengths.
            unsafe {
                let w16 = w.map(|w| _mm256_cvtepi8_epi16(_mm_loadu_si128(w.as_ptr().add(t).cast())));
                for q in 0..TILE {
                    let c = _mm256_loadu_si256(cols.as_ptr().add(q * ck + t).cast());
                    for (acc_c, w_c) in acc.iter_mut().zip(&w16) {
                        acc_c[q] = _mm256_add_epi32(acc_c[q], _mm256_madd_epi16(*w_c, c));
                    }
                }
            }
            t += STEP;
        }
        for (total_c, acc_c) in total.iter_mut().zip(acc) {
            for (sum, a) in total_c.iter_mut().zip(sums4(acc_c)) {
                *sum += a;
            }
        }
    }
    for t in vector_taps..ck {
        for (total_c, w_c) in total.iter_mut().zip(w) {
            for (q, sum) in total_c.iter_mut().enumerate() {
                *sum += w_c[t] as i64 * cols[q * ck + t] as i64;
            }
        }
    }
    total
}

/// The lane sums of 4 vectors of 8 `i32`, in `i64` (the lanes widened before any addition,
/// so no sum can overflow), with vector adds and shuffles.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn sums4(v: [__m256i; 4]) -> [i64; 4] {
    // Each vector's 8 i32 lanes as 4 i64 pair sums.
    let v = v.map(|v| {
        let lo = _mm256_cvtepi32_epi64(_mm256_castsi256_si128(v));
        let hi = _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(v));
        _mm256_add_epi64(lo, hi)
    });
    // [v0₀+v0₁, v1₀+v1₁ | v0₂+v0₃, v1₂+v1₃] and the same of v2, v3.
    let s01 = _mm256_add_epi64(_mm256_unpacklo_epi64(v[0], v[1]), _mm256_unpackhi_epi64(v[0], v[1]));
    let s23 = _mm256_add_epi64(_mm256_unpacklo_epi64(v[2], v[3]), _mm256_unpackhi_epi64(v[2], v[3]));
    let sums =
        _mm256_add_epi64(_mm256_permute2x128_si256::<0x20>(s01, s23), _mm256_permute2x128_si256::<0x31>(s01, s23));
    let mut out = [0i64; 4];
    // SAFETY: `out` holds 4 i64.
    unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), sums) };
    out
}

/// `crate::backend::reference::conv_transpose1d_acc` exactly. Outputs of one phase (`p ≡ r mod stride`) use the
/// same taps, so each phase is a stride-1 correlation: its inputs are unrolled into
/// position-major columns once, each output channel's weights for those taps gathered once
/// (`scratch.1`), and the 4-position tiles run [`tile_dot`].
#[target_feature(enable = "avx2")]
pub(super) unsafe fn conv_transpose1d_acc<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    (cols, gathered): (&mut [i16], &mut [i8]),
    mut emit: impl FnMut(usize, usize, i64),
) {
    let out_len = s.transpose_out_len(len);
    for r in 0..s.stride.min(out_len) {
        let (j0, taps) = crate::backend::portable::phase_taps(s, r);
        let outputs = (out_len - r).div_ceil(s.stride);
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
        let tiles = outputs.div_ceil(TILE);
        let cols = &mut cols[..tiles * TILE * width];
        // cols[m][i·taps + t] = x[i, l] with l·stride + j_t − padding = r + m·stride, where
        // j_t = j0 + t·stride: l = base + m − t, base = (r + padding − j0) / stride (exact).
        let base = (r + s.padding - j0) / s.stride;
        for (m, col) in cols.chunks_exact_mut(width).enumerate() {
            for (col_i, x_i) in col.chunks_exact_mut(taps).zip(x.chunks_exact(len)) {
                for (t, c) in col_i.iter_mut().enumerate() {
                    let l = (base + m).wrapping_sub(t);
                    *c = if m < outputs && l < len { x_i[l].widen() as i16 } else { 0 };
                }
            }
        }
        // The weights of several output channels are gathered before any is read: a vector
        // load right after the byte stores that wrote it would wait for them (no store
        // forwarding), so one channel at a time ran at a fraction of the speed.
        let mut block = [0i8; GATHER_BYTES];
        let (block, per_round) =
            if width <= GATHER_BYTES { (&mut block[..], GATHER_BYTES / width) } else { (&mut gathered[..width], 1) };
        let mut o0 = 0;
        while o0 < s.cout {
            let round = per_round.min(s.cout - o0);
            let phase = PhaseTaps { j0, taps, stride: s.stride, kernel: s.kernel };
            match taps {
                1 => gather::<1>(s, phase, weight, o0, round, block),
                2 => gather::<2>(s, phase, weight, o0, round, block),
                _ => gather::<0>(s, phase, weight, o0, round, block),
            }
            for (c, g_o) in block.chunks_exact(width).take(round).enumerate() {
                for (tile, chunk) in cols.chunks_exact(TILE * width).enumerate() {
                    let [sums] = tile_dot([g_o], chunk, width);
                    for (q, &acc) in sums.iter().enumerate() {
                        let m = tile * TILE + q;
                        if m < outputs {
                            emit(o0 + c, r + m * s.stride, acc);
                        }
                    }
                }
            }
            o0 += round;
        }
    }
}

/// The taps of one phase of a transposed convolution: weights `j0 + t·stride`, `t < taps`.
#[derive(Clone, Copy)]
struct PhaseTaps {
    j0: usize,
    taps: usize,
    stride: usize,
    kernel: usize,
}

/// `block[c·width + i·taps + t] = weight[i, o0 + c, j0 + t·stride]` for the `round` output
/// channels from `o0` (`width = cin·taps`); `T` is `taps` where known at compile time (0: not).
/// Input channel by input channel, the block's channels in order: the weights are
/// `[cin, cout, k]`, so this reads them front to back.
#[inline(always)]
fn gather<const T: usize>(s: &Conv1dShape, p: PhaseTaps, weight: &[i8], o0: usize, round: usize, block: &mut [i8]) {
    let taps = if T > 0 { T } else { p.taps };
    let width = s.cin * taps;
    let (k, last) = (p.kernel, p.j0 + (taps - 1) * p.stride);
    assert!(last < k && o0 + round <= s.cout && weight.len() >= s.cin * s.cout * k && block.len() >= round * width);
    for i in 0..s.cin {
        // SAFETY: channel `o0 + c < cout` of input `i < cin` has its `k` weights at
        // `(i·cout + o0 + c)·k`, and tap `j0 + t·stride ≤ last < k`; `c·width + i·taps + t <
        // round·width`: all inside the asserted lengths.
        unsafe {
            let src = weight.as_ptr().add((i * s.cout + o0) * k);
            let dst = block.as_mut_ptr().add(i * taps);
            for c in 0..round {
                for t in 0..taps {
                    *dst.add(c * width + t) = *src.add(c * k + p.j0 + t * p.stride);
                }
            }
        }
    }
}

/// `crate::backend::reference::dot_acc` of every row: `emit(o, Σ_i weight[o, i] · x[i])`.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn linear_acc(weight: &[i8], x: &[i16], mut emit: impl FnMut(usize, i64)) {
    let n = x.len();
    if n == 0 {
        // No inputs: the weight has no rows to tell apart (as `weight.chunks_exact` gives none).
        return;
    }
    let rows = weight.len() / n;
    let mut o = 0;
    // Four rows at a time: their lane sums reduced together.
    while o + 4 <= rows {
        let sums = rows4(&weight[o * n..(o + 4) * n], x);
        for (r, &sum) in sums.iter().enumerate() {
            emit(o + r, sum);
        }
        o += 4;
    }
    while o < rows {
        let row = &weight[o * n..(o + 1) * n];
        emit(o, row.iter().zip(x).map(|(&w, &v)| w as i64 * v as i64).sum());
        o += 1;
    }
}

/// `Σ_i w[r, i] · x[i]` exactly for the 4 rows of `w` (`[4, x.len()]`): 16 taps per
/// `vpmaddwd`, then 8, then one at a time.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn rows4(w: &[i8], x: &[i16]) -> [i64; 4] {
    let n = x.len();
    assert!(w.len() >= 4 * n);
    let mut total = [0i64; 4];
    let vector = n - n % STEP;
    let mut t = 0;
    while t < vector {
        let end = (t + SAFE_STEPS * STEP).min(vector);
        let mut acc = [_mm256_setzero_si256(); 4];
        while t < end {
            // SAFETY: elements `t .. t + 16 ≤ n` of `x` and of each row.
            unsafe {
                let v = _mm256_loadu_si256(x.as_ptr().add(t).cast());
                for (r, a) in acc.iter_mut().enumerate() {
                    let w16 = _mm256_cvtepi8_epi16(_mm_loadu_si128(w.as_ptr().add(r * n + t).cast()));
                    *a = _mm256_add_epi32(*a, _mm256_madd_epi16(w16, v));
                }
            }
            t += STEP;
        }
        for (sum, a) in total.iter_mut().zip(sums4(acc)) {
            *sum += a;
        }
    }
    if t + STEP / 2 <= n {
        // SAFETY: elements `t .. t + 8 ≤ n` of `x` and of each row.
        unsafe {
            let v = _mm_loadu_si128(x.as_ptr().add(t).cast());
            // Four i32 lanes of products, the upper four zero.
            let half = |r: usize| {
                let w16 = _mm_cvtepi8_epi16(_mm_loadl_epi64(w.as_ptr().add(r * n + t).cast()));
                _mm256_zextsi128_si256(_mm_madd_epi16(w16, v))
            };
            let acc = [0, 1, 2, 3].map(half);
            for (sum, a) in total.iter_mut().zip(sums4(acc)) {
                *sum += a;
            }
        }
        t += STEP / 2;
    }
    for (r, sum) in total.iter_mut().enumerate() {
        for i in t..n {
            *sum += w[r * n + i] as i64 * x[i] as i64;
        }
    }
    total
}
