//! The quantised residual block's element-wise stages with AVX2, 8 values per vector:
//! table Mish, the FiLM affine or the residual, and quantisation, bit-identical to the scalar
//! definitions (`MishTable::eval`, `quant::quantize`): the same f32 operations in the same
//! order, every rounding and saturation case reproduced.
//!
//! - Mish: `t = (u − LOW) · PER_UNIT`, truncated to the table index; a vector whose indices
//!   are all inside `[1, LEN − 2]` (where `MishTable::eval` interpolates without a check)
//!   gathers its two entries per lane, any other vector (the table's ends, NaN) goes through
//!   the scalar `eval`.
//! - Quantise: `x = v · inv`, `x + copysign(0.5 − ε/4, x)`, clamped to `[−MAX, MAX]` in f32
//!   and truncated: the same integer as truncating then saturating, with NaN lanes set to 0
//!   as Rust's `as i32` does.

use core::arch::x86_64::*;

use crate::quant::{quantize, Activation, MishTable};

const LANES: usize = 8;

/// Table Mish of 8 values, or `None` when a lane leaves the interpolation fast path.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn mish8(table: &[f32; MishTable::LEN], u: __m256) -> Option<__m256> {
    let t = _mm256_mul_ps(_mm256_sub_ps(u, _mm256_set1_ps(MishTable::LOW)), _mm256_set1_ps(MishTable::PER_UNIT));
    // Truncation: `t as u32` wherever 1 ≤ t < LEN − 1; negative, huge and NaN `t` give
    // values outside [1, LEN − 2] (i32::MIN for the last two), which fail the check.
    let i = _mm256_cvttps_epi32(t);
    let inside = _mm256_and_si256(
        _mm256_cmpgt_epi32(i, _mm256_setzero_si256()),
        _mm256_cmpgt_epi32(_mm256_set1_epi32(MishTable::LEN as i32 - 1), i),
    );
    if _mm256_movemask_epi8(inside) != -1 {
        return None;
    }
    let frac = _mm256_sub_ps(t, _mm256_cvtepi32_ps(i));
    // SAFETY: every index is in [1, LEN − 2], so entries `i` and `i + 1` are in the table.
    let (a, b) =
        unsafe { (_mm256_i32gather_ps::<4>(table.as_ptr(), i), _mm256_i32gather_ps::<4>(table.as_ptr().add(1), i)) };
    Some(_mm256_add_ps(a, _mm256_mul_ps(frac, _mm256_sub_ps(b, a))))
}

/// `quantize(v, inv)` of 8 values as `i32` lanes (already in `[−A::MAX, A::MAX]`).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn quantize8<A: Activation>(v: __m256, inv: f32) -> __m256i {
    let x = _mm256_mul_ps(v, _mm256_set1_ps(inv));
    let half = _mm256_set1_ps(0.5 - 0.25 * f32::EPSILON);
    let sign = _mm256_and_ps(x, _mm256_set1_ps(-0.0));
    let y = _mm256_add_ps(x, _mm256_or_ps(half, sign));
    let max = A::MAX as f32;
    let clamped = _mm256_min_ps(_mm256_max_ps(y, _mm256_set1_ps(-max)), _mm256_set1_ps(max));
    let ordered = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_ORD_Q>(y, y));
    _mm256_and_si256(_mm256_cvttps_epi32(clamped), ordered)
}

/// Stores 8 `i32` lanes (in `A`'s range) as `A` into `out[..8]`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn store8<A: Activation>(q: __m256i, out: &mut [A]) {
    let out = &mut out[..LANES];
    let words = _mm_packs_epi32(_mm256_castsi256_si128(q), _mm256_extracti128_si256::<1>(q));
    // SAFETY: `out` holds 8 elements of 1 or 2 bytes: 8 or 16 bytes.
    unsafe {
        if core::mem::size_of::<A>() == 2 {
            _mm_storeu_si128(out.as_mut_ptr().cast(), words);
        } else {
            _mm_storel_epi64(out.as_mut_ptr().cast(), _mm_packs_epi16(words, words));
        }
    }
}

/// 8 activations from `x[..8]`, widened and converted to f32.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn load8<A: Activation>(x: &[A]) -> __m256 {
    let x = &x[..LANES];
    // SAFETY: `x` holds 8 elements of 1 or 2 bytes.
    let wide = unsafe {
        if core::mem::size_of::<A>() == 2 {
            _mm256_cvtepi16_epi32(_mm_loadu_si128(x.as_ptr().cast()))
        } else {
            _mm256_cvtepi8_epi32(_mm_loadl_epi64(x.as_ptr().cast()))
        }
    };
    _mm256_cvtepi32_ps(wide)
}

/// `quantize(f(mish(e[i]), i) + …)` over whole vectors: for each vector start `i` (a multiple
/// of 8) `stage(i, mish)` gives the value to quantise; a vector off the Mish fast path and the
/// last `len % 8` values take `scalar(i)` one by one.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn run<A: Activation>(
    mish: &MishTable<'_>,
    e: &[f32],
    out: &mut [A],
    inv: f32,
    stage: impl Fn(usize, __m256) -> __m256,
    scalar: impl Fn(usize) -> A,
) {
    let n = e.len().min(out.len());
    let mut i = 0;
    while i + LANES <= n {
        // SAFETY: `e[i..i + 8]` is inside `e`.
        let u = unsafe { _mm256_loadu_ps(e[i..i + LANES].as_ptr()) };
        // SAFETY: AVX2 is enabled in this function, and so in its callees.
        match unsafe { mish8(mish.values(), u) } {
            Some(m) => unsafe { store8(quantize8::<A>(stage(i, m), inv), &mut out[i..]) },
            None => {
                for (j, q) in out[i..i + LANES].iter_mut().enumerate() {
                    *q = scalar(i + j);
                }
            }
        }
        i += LANES;
    }
    for (j, q) in out[i..n].iter_mut().enumerate() {
        *q = scalar(i + j);
    }
}

/// [`crate::backend::Kernels::mish_film_quantize`]: rows of `len` values; a vector spans one
/// row (`len` a multiple of 8) or two (`len` 4), else the scalar loop.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn mish_film_quantize<A: Activation>(
    mish: &MishTable<'_>,
    e: &[f32],
    len: usize,
    (scale, bias): (&[f32], &[f32]),
    inv: f32,
    out: &mut [A],
) {
    let rows = (e.len() / len.max(1)).min(scale.len()).min(bias.len());
    let e = &e[..rows * len];
    let scalar = |i: usize| quantize(scale[i / len] * mish.eval(e[i]) + bias[i / len], inv);
    let lanes = |v: &[f32], i: usize| {
        let c = i / len;
        if len == 4 {
            _mm256_set_m128(_mm_set1_ps(v[c + 1]), _mm_set1_ps(v[c]))
        } else {
            _mm256_set1_ps(v[c])
        }
    };
    if len % LANES == 0 || len == 4 {
        let stage = |i: usize, m: __m256| _mm256_add_ps(_mm256_mul_ps(lanes(scale, i), m), lanes(bias, i));
        // SAFETY: AVX2 is enabled in this function.
        unsafe { run(mish, e, out, inv, stage, scalar) }
    } else {
        for (i, q) in out.iter_mut().enumerate().take(e.len()) {
            *q = scalar(i);
        }
    }
}

/// [`crate::backend::Kernels::mish_residual_quantize`].
#[target_feature(enable = "avx2")]
pub(super) unsafe fn mish_residual_quantize<A: Activation>(
    mish: &MishTable<'_>,
    e: &[f32],
    residual: &[f32],
    inv: f32,
    out: &mut [A],
) {
    let e = &e[..e.len().min(residual.len())];
    let scalar = |i: usize| quantize(mish.eval(e[i]) + residual[i], inv);
    // SAFETY: `residual[i..i + 8]` is inside `residual` (as long as `e`).
    let stage = |i: usize, m: __m256| _mm256_add_ps(m, unsafe { _mm256_loadu_ps(residual[i..i + LANES].as_ptr()) });
    // SAFETY: AVX2 is enabled in this function.
    unsafe { run(mish, e, out, inv, stage, scalar) }
}

/// [`crate::backend::Kernels::mish_identity_quantize`].
#[target_feature(enable = "avx2")]
pub(super) unsafe fn mish_identity_quantize<A: Activation>(
    mish: &MishTable<'_>,
    e: &[f32],
    (x, in_scale): (&[A], f32),
    inv: f32,
    out: &mut [A],
) {
    let e = &e[..e.len().min(x.len())];
    let scalar = |i: usize| quantize(mish.eval(e[i]) + x[i].widen() as f32 * in_scale, inv);
    let scale = _mm256_set1_ps(in_scale);
    // SAFETY: `x[i..i + 8]` is inside `x` (as long as `e`).
    let stage = |i: usize, m: __m256| _mm256_add_ps(m, _mm256_mul_ps(unsafe { load8(&x[i..]) }, scale));
    // SAFETY: AVX2 is enabled in this function.
    unsafe { run(mish, e, out, inv, stage, scalar) }
}

#[cfg(test)]
mod tests {
    use std::vec;
    use std::vec::Vec;

    use crate::quant::Activation;

    // The three passes against the reference's scalar loops: the integer conformance suite
    // (`testing::integer_kernel_conformance!`, its `x86_avx2` instance in `backend/mod.rs`).

    fn bits<A: Activation>(v: &[A]) -> Vec<i32> {
        v.iter().map(|a| a.widen()).collect()
    }

    /// `quantize8` on every rounding and saturation case: halves and their neighbours,
    /// the range ends, infinities and NaN.
    #[test]
    fn vector_quantize_is_quantize_at_the_edges() {
        if !crate::backend::avx2_available() {
            return;
        }
        let mut xs = vec![f32::NAN, -f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.0, 1e30, -1e30];
        for k in [0.0f32, 1.0, 2.0, 126.0, 127.0, 128.0, 32766.0, 32767.0, 32768.0, 1e6] {
            for v in [k + 0.5, k - 0.5, k] {
                for d in 0..3u32 {
                    for s in [1.0f32, -1.0] {
                        xs.push(s * f32::from_bits(v.to_bits() + d));
                        xs.push(s * f32::from_bits(v.to_bits().saturating_sub(d)));
                    }
                }
            }
        }
        while xs.len() % 8 != 0 {
            xs.push(0.25);
        }
        fn each<A: Activation>(xs: &[f32]) {
            for chunk in xs.chunks_exact(8) {
                let mut got = [A::default(); 8];
                // SAFETY: AVX2 is available (checked by the caller).
                unsafe {
                    let q = super::quantize8::<A>(core::arch::x86_64::_mm256_loadu_ps(chunk.as_ptr()), 1.0);
                    super::store8(q, &mut got);
                }
                let want: Vec<A> = chunk.iter().map(|&v| crate::quant::quantize::<A>(v, 1.0)).collect();
                assert_eq!(bits(&got), bits(&want), "{chunk:?}");
            }
        }
        each::<i16>(&xs);
        each::<i8>(&xs);
    }
}
