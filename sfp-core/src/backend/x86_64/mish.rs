//! Mish, `x · tanhf(log1pf(expf(x)))`, exactly as the `libm` crate computes each of the three
//! functions (FreeBSD's float algorithms), on 8·N lanes at once.
//!
//! Each function's branches are all evaluated and the right result selected per lane. The
//! inputs are limited to `x ∈ [−16, 16]` ([`MISH_DOMAIN`]), where the three functions take
//! only a handful of branches and every intermediate stays a normal float; a chunk with any
//! lane outside (or NaN) goes through the scalar `libm` path instead.
//!
//! One Mish is a dependency chain of about 150 operations, five of them divisions, so a
//! single vector leaves the core mostly waiting. [`F<N>`] holds N vectors and every operation
//! below is issued for all N before the next, so N independent chains interleave; a block of
//! vectors goes through one function at a time (`expf`, then `log1pf`, then `tanhf`), whose
//! shorter chains the core overlaps from one step of the loop to the next.

use core::arch::x86_64::*;

use crate::backend::reference;

/// The vector Mish is exact for `|x| ≤` this (see the module docs).
pub(super) const MISH_DOMAIN: f32 = 16.0;

/// Vectors per block: the unit of the domain check, and of each stage's loop.
const N: usize = 8;

/// Vectors per step of a stage: 4 chains in lockstep (in registers), the loop's independent
/// steps overlapped by the core. Measured on Zen 3, 512-value rows: the whole Mish of 3
/// vectors in lockstep 6.4 ns per value, of 8 5.2, staged (8 × 4) 4.2.
const S: usize = 4;

/// N vectors of 8 f32 lanes.
#[derive(Clone, Copy)]
struct F<const N: usize>([__m256; N]);

/// N vectors of 8 i32 lanes.
#[derive(Clone, Copy)]
struct I<const N: usize>([__m256i; N]);

/// Element-wise operations on `F` / `I`, one intrinsic per vector.
macro_rules! lanewise {
    ($($name:ident($($arg:ident: $ty:ident),*) -> $out:ident = $intr:expr;)*) => {$(
        #[inline]
        #[target_feature(enable = "avx2")]
        unsafe fn $name<const N: usize>($($arg: $ty<N>),*) -> $out<N> {
            let mut out = $out::<N>::zero();
            for i in 0..N {
                out.0[i] = $intr($($arg.0[i]),*);
            }
            out
        }
    )*};
}

impl<const N: usize> F<N> {
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn zero() -> Self {
        F([_mm256_setzero_ps(); N])
    }

    /// Every lane `v`.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn splat(v: f32) -> Self {
        F([_mm256_set1_ps(v); N])
    }

    /// Every lane the float with these bits.
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn bits(b: u32) -> Self {
        F([_mm256_castsi256_ps(_mm256_set1_epi32(b as i32)); N])
    }
}

impl<const N: usize> I<N> {
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn zero() -> Self {
        I([_mm256_setzero_si256(); N])
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn splat(v: i32) -> Self {
        I([_mm256_set1_epi32(v); N])
    }
}

lanewise! {
    add(a: F, b: F) -> F = _mm256_add_ps;
    sub(a: F, b: F) -> F = _mm256_sub_ps;
    mul(a: F, b: F) -> F = _mm256_mul_ps;
    div(a: F, b: F) -> F = _mm256_div_ps;
    and(a: F, b: F) -> F = _mm256_and_ps;
    or(a: F, b: F) -> F = _mm256_or_ps;
    xor(a: F, b: F) -> F = _mm256_xor_ps;
    lt(a: F, b: F) -> F = _mm256_cmp_ps::<_CMP_LT_OQ>;
    blend(otherwise: F, then: F, mask: F) -> F = _mm256_blendv_ps;
    iadd(a: I, b: I) -> I = _mm256_add_epi32;
    isub(a: I, b: I) -> I = _mm256_sub_epi32;
    iand(a: I, b: I) -> I = _mm256_and_si256;
    ior(a: I, b: I) -> I = _mm256_or_si256;
    igt(a: I, b: I) -> I = _mm256_cmpgt_epi32;
    ieq(a: I, b: I) -> I = _mm256_cmpeq_epi32;
    shr23(a: I) -> I = _mm256_srli_epi32::<23>;
    shl23(a: I) -> I = _mm256_slli_epi32::<23>;
    trunc(a: F) -> I = _mm256_cvttps_epi32;
    to_f(a: I) -> F = _mm256_cvtepi32_ps;
    as_i(a: F) -> I = _mm256_castps_si256;
    as_f(a: I) -> F = _mm256_castsi256_ps;
}

/// `if mask { then } else { otherwise }` per lane.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn select<const N: usize>(mask: F<N>, then: F<N>, otherwise: F<N>) -> F<N> {
    blend(otherwise, then, mask)
}

/// As [`select`], on integers.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn select_i<const N: usize>(mask: F<N>, then: I<N>, otherwise: I<N>) -> I<N> {
    as_i(blend(as_f(otherwise), as_f(then), mask))
}

/// Lanes where `a > b` (as signed integers: every bit pattern compared here is below 2³¹).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn gt<const N: usize>(a: I<N>, b: u32) -> F<N> {
    as_f(igt(a, I::splat(b as i32)))
}

/// Lanes where `b > a`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn below<const N: usize>(a: I<N>, b: u32) -> F<N> {
    as_f(igt(I::splat(b as i32), a))
}

/// Lanes where `k == v`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn k_is<const N: usize>(k: I<N>, v: i32) -> F<N> {
    as_f(ieq(k, I::splat(v)))
}

/// The bits of `|x|`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn abs_bits<const N: usize>(x: F<N>) -> I<N> {
    iand(as_i(x), I::splat(0x7fff_ffff))
}

/// `−v`, exactly (the sign bit flipped).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn neg<const N: usize>(v: F<N>) -> F<N> {
    xor(v, F::bits(0x8000_0000))
}

/// `2^k` for `k` in the normal exponent range.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn pow2<const N: usize>(k: I<N>) -> F<N> {
    as_f(shl23(iadd(k, I::splat(0x7f))))
}

/// `±0.5` with the sign of `x`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn half_with_sign_of<const N: usize>(x: F<N>) -> F<N> {
    or(F::splat(0.5), and(x, F::bits(0x8000_0000)))
}

/// `k = ±1` with the sign of `x` (as `1 − 2·sign`).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn unit_with_sign_of<const N: usize>(x: F<N>) -> I<N> {
    ior(I::splat(1), as_i(lt(x, F::zero())))
}

/// `reference::mish` of every element: blocks of `8·N` where all lie in [`MISH_DOMAIN`], else
/// vector by vector, then the scalar path for the last `len % 8`.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn mish_in_place(values: &mut [f32]) {
    let mut blocks = values.chunks_exact_mut(8 * N);
    for block in &mut blocks {
        mish_block(block);
    }
    let mut narrow = blocks.into_remainder().chunks_exact_mut(8);
    for v in &mut narrow {
        mish_vector(v);
    }
    reference::mish_in_place(narrow.into_remainder());
}

/// Whether all 8 values of `v` lie in [`MISH_DOMAIN`] (false for NaN).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn inside(v: __m256) -> bool {
    let (lo, hi) = (_mm256_set1_ps(-MISH_DOMAIN), _mm256_set1_ps(MISH_DOMAIN));
    let ok = _mm256_and_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(v, lo), _mm256_cmp_ps::<_CMP_LE_OQ>(v, hi));
    _mm256_movemask_ps(ok) == 0xff
}

/// Mish of 8 values in place: the vector path when all are inside the domain.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn mish_vector(v: &mut [f32]) {
    let v = &mut v[..8];
    // SAFETY: `v` holds 8 floats.
    let x = unsafe { _mm256_loadu_ps(v.as_ptr()) };
    if !inside(x) {
        reference::mish_in_place(v);
        return;
    }
    let x = F::<1>([x]);
    let y = mul(x, tanhf_positive(log1pf_positive(expf(x))));
    // SAFETY: `v` holds 8 floats.
    unsafe { _mm256_storeu_ps(v.as_mut_ptr(), y.0[0]) };
}

/// Mish of `8·N` values in place, one function at a time over all N vectors: each stage's
/// vectors are independent chains of a few dozen operations, which the core overlaps.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn mish_block(block: &mut [f32]) {
    assert_eq!(block.len(), 8 * N);
    let mut x = [_mm256_setzero_ps(); N];
    let mut all_inside = true;
    for (v, src) in x.iter_mut().zip(block.chunks_exact(8)) {
        // SAFETY: `src` holds 8 floats.
        *v = unsafe { _mm256_loadu_ps(src.as_ptr()) };
        all_inside &= inside(*v);
    }
    if !all_inside {
        for v in block.chunks_exact_mut(8) {
            mish_vector(v);
        }
        return;
    }
    let mut t = x;
    for v in t.chunks_exact_mut(S) {
        let r = expf(F::<S>(core::array::from_fn(|i| v[i])));
        v.copy_from_slice(&r.0);
    }
    for v in t.chunks_exact_mut(S) {
        let r = log1pf_positive(F::<S>(core::array::from_fn(|i| v[i])));
        v.copy_from_slice(&r.0);
    }
    for v in t.chunks_exact_mut(S) {
        let r = tanhf_positive(F::<S>(core::array::from_fn(|i| v[i])));
        v.copy_from_slice(&r.0);
    }
    for ((x, t), dst) in x.iter().zip(&t).zip(block.chunks_exact_mut(8)) {
        // SAFETY: `dst` holds 8 floats.
        unsafe { _mm256_storeu_ps(dst.as_mut_ptr(), _mm256_mul_ps(*x, *t)) };
    }
}

/// `libm::expf` for `x ∈ [−16, 16]`: reduction by `k·ln 2`, its rational approximation,
/// scaling by `2^k`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn expf<const N: usize>(x: F<N>) -> F<N> {
    let (ln2_hi, ln2_lo, inv_ln2) = (F::bits(0x3f31_7200), F::bits(0x35bf_be8e), F::bits(0x3fb8_aa3b));
    let (p1, p2) = (F::bits(0x3e2a_aa8f), F::bits(0xbb35_5215));
    let one = F::splat(1.0);
    let hx = abs_bits(x);
    // |x| > 1.5 ln 2: k = trunc(x / ln 2 ± 0.5); |x| > 0.5 ln 2: k = ±1; else 0.
    let k_far = trunc(add(mul(inv_ln2, x), half_with_sign_of(x)));
    let k_near = unit_with_sign_of(x);
    let k = select_i(gt(hx, 0x3f85_1592), k_far, select_i(gt(hx, 0x3eb1_7218), k_near, I::zero()));
    let kf = to_f(k);
    // With k = 0 these give hi = x, lo = 0, r = x: the reference's middle branch.
    let hi = sub(x, mul(kf, ln2_hi));
    let lo = mul(kf, ln2_lo);
    let r = sub(hi, lo);
    let rr = mul(r, r);
    let c = sub(r, mul(rr, add(p1, mul(rr, p2))));
    let q = div(mul(r, c), sub(F::splat(2.0), c));
    let y = add(one, add(sub(q, lo), hi));
    // |x| ≤ 2^−14: 1 + x; else y · 2^k (exact: the result is a normal float).
    select(gt(hx, 0x3900_0000), mul(y, pow2(k)), add(one, x))
}

/// `libm::log1pf` for `e ∈ [2^−24, 2^24)` (what `expf` gives on the domain).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn log1pf_positive<const N: usize>(e: F<N>) -> F<N> {
    let (ln2_hi, ln2_lo) = (F::bits(0x3f31_7180), F::bits(0x3717_f7d1));
    let (lg1, lg2, lg3, lg4) = (F::bits(0x3f2a_aaaa), F::bits(0x3ecc_ce13), F::bits(0x3e91_e9ee), F::bits(0x3e78_9e26));
    let one = F::splat(1.0);
    // e ≥ √2 − 1: u = 1 + e = 2^k · (1 + f), with a correction term c for u's rounding.
    let u = add(one, e);
    let iu = iadd(as_i(u), I::splat(0x3f80_0000 - 0x3f35_04f3));
    let k = isub(shr23(iu), I::splat(0x7f));
    let c_far = sub(one, sub(u, e));
    let c_near = sub(e, sub(u, one));
    let c_big = div(select(as_f(igt(k, I::splat(1))), c_far, c_near), u);
    let f_big = sub(as_f(iadd(iand(iu, I::splat(0x007f_ffff)), I::splat(0x3f35_04f3))), one);
    // e < √2 − 1: k = 0, c = 0, f = e.
    let small = below(as_i(e), 0x3ed4_13d0);
    let f = select(small, e, f_big);
    let c = select(small, F::zero(), c_big);
    let dk = select(small, F::zero(), to_f(k));
    let s = div(f, add(F::splat(2.0), f));
    let z = mul(s, s);
    let w = mul(z, z);
    let t1 = mul(w, add(lg2, mul(w, lg4)));
    let t2 = mul(z, add(lg1, mul(w, lg3)));
    let r = add(t2, t1);
    let hfsq = mul(mul(F::splat(0.5), f), f);
    let a = add(mul(s, add(hfsq, r)), add(mul(dk, ln2_lo), c));
    add(add(sub(a, hfsq), f), mul(dk, ln2_hi))
}

/// `libm::tanhf` for `t ∈ (2^−126, 16]`.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn tanhf_positive<const N: usize>(t: F<N>) -> F<N> {
    let w = as_i(t);
    let (one, two) = (F::splat(1.0), F::splat(2.0));
    // t > log(5/3)/2: from expm1(2t); below: from expm1(−2t).
    let above_low = gt(w, 0x3e82_c578);
    let two_t = mul(two, t);
    let e = expm1f(select(above_low, two_t, neg(two_t)));
    // 1 − 2/(e + 2), e/(e + 2) or −e/(e + 2): one division, of the numerator each lane needs.
    let above_mid = gt(w, 0x3f0c_9f54);
    let q = div(select(above_mid, two, select(above_low, e, neg(e))), add(e, two));
    let r = select(above_mid, sub(one, q), q);
    // t > 10: 1.
    select(gt(w, 0x4120_0000), one, r)
}

/// `libm::expm1f` for `y ∈ [−1, 32]` (what `tanhf_positive` passes).
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn expm1f<const N: usize>(y: F<N>) -> F<N> {
    let (ln2_hi, ln2_lo, inv_ln2) = (F::bits(0x3f31_7180), F::bits(0x3717_f7d1), F::bits(0x3fb8_aa3b));
    let (q1, q2) = (F::bits(0xbd08_8868), F::bits(0x3acf_3010));
    let (half, one, two) = (F::splat(0.5), F::splat(1.0), F::splat(2.0));
    let hy = abs_bits(y);
    // |y| > 0.5 ln 2: k = ±1 below 1.5 ln 2, else trunc(y / ln 2 ± 0.5); else 0.
    let k_far = trunc(add(mul(inv_ln2, y), half_with_sign_of(y)));
    let k_near = unit_with_sign_of(y);
    let k = select_i(gt(hy, 0x3eb1_7218), select_i(below(hy, 0x3f85_1592), k_near, k_far), I::zero());
    let kf = to_f(k);
    // With k = 0: hi = y, lo = 0, x = y, c = 0, as the reference's unreduced branch.
    let hi = sub(y, mul(kf, ln2_hi));
    let lo = mul(kf, ln2_lo);
    let x = sub(hi, lo);
    let c = sub(sub(hi, x), lo);
    let hfx = mul(half, x);
    let hxs = mul(x, hfx);
    let r1 = add(one, mul(hxs, add(q1, mul(hxs, q2))));
    let t = sub(F::splat(3.0), mul(r1, hfx));
    let e = mul(hxs, div(sub(r1, t), sub(F::splat(6.0), mul(x, t))));
    let k0 = sub(x, sub(mul(x, e), hxs));
    let e = sub(sub(mul(x, sub(e, c)), c), hxs);
    let km1 = sub(mul(half, sub(x, e)), half);
    let k1_low = mul(F::splat(-2.0), sub(e, add(x, half)));
    let k1_high = add(one, mul(two, sub(x, e)));
    let k1 = select(lt(x, F::splat(-0.25)), k1_low, k1_high);
    let two_k = pow2(k);
    let two_minus_k = pow2(isub(I::zero(), k));
    let k_lt23 = mul(add(sub(x, e), sub(one, two_minus_k)), two_k);
    let k_ge23 = mul(add(sub(x, add(e, two_minus_k)), one), two_k);
    let large = select(below(k, 23), k_lt23, k_ge23);
    let r = select(k_is(k, 0), k0, select(k_is(k, -1), km1, select(k_is(k, 1), k1, large)));
    // |y| < 2^−25: y.
    select(below(hy, 0x3300_0000), y, r)
}
