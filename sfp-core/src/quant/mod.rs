//! Quantised inference: int8 weights (symmetric, one scale per output channel) with int16
//! ("16x8", the default) or int8 activations (symmetric, one scale per tensor, calibrated at
//! export).
//!
//! Arithmetic contract, bit-exact on every target:
//! - Convolutions and Linears accumulate `i8 × activation` products exactly in `i64`
//!   (the scalar references here; faster kernels must give the same integers).
//! - Where a layer's output is stored as integers directly (Downsample, Upsample, the
//!   up-level concatenation) it is requantised by a fixed-point multiplier and shift computed
//!   at export: `q = sat((acc · m + 2^(s-1)) >> s)`, i.e. round half up, with
//!   `m ∈ [2^14, 2^15]` (or 0) and `s ∈ [1, 62]`; see [`requantize`].
//! - Where a convolution feeds a GroupNorm (every `Conv1dBlock`), its accumulators are turned
//!   into f32 (`acc · dequant[o] + bias[o]`), normalised in f32, passed through the Mish table,
//!   FiLM-modulated or added to the residual, and rounded once to the output scale
//!   (`roundf`, half away from zero, then saturated). GroupNorm needs per-group statistics
//!   anyway and the Cortex-M4F has a single-precision FPU; doing this epilogue in f32 keeps
//!   GroupNorm as accurate as the f32 path, at a per-element (not per-MAC) cost.
//! - The time encoder depends only on time, and only `W` time vectors ever reach the network:
//!   its output (through Mish) is a `[W, dsed]` table computed at export, and the device never
//!   runs it. FiLM's Linear then sees `[table row; Mish(obs)]`, quantised on the fly to int16.
//!   Tabulating FiLM's time half too would cost `W · Σ 2·channels` floats (114 KiB for the
//!   default policy, more than the weights it replaces for narrow networks, so the issue's
//!   flash budget could not hold); keeping it in the int8 Linear costs about 2 % more MACs.

//!
//! This module is the fixed-point maths only (the activation types, requantisation, the output
//! stages, the Mish table); the integer kernels are in [`crate::backend`] (the scalar references
//! in [`crate::backend::reference`]) and the quantised network format in [`crate::format`].

mod output;

pub use output::{acc_to_f32, dequantize, film_dequantize, MishTable};

/// Storage type of quantised activations: `i16` (16x8) or `i8`.
pub trait Activation: bytemuck::Pod + Default + core::fmt::Debug {
    /// Largest magnitude; the range is symmetric, `[-MAX, MAX]`.
    const MAX: i32;
    /// Widens to `i32`.
    fn widen(self) -> i32;
    /// Narrows with saturation to `[-MAX, MAX]`.
    fn saturate(v: i64) -> Self;
    /// [`Activation::saturate`] of a 32-bit value (fewer instructions on a 32-bit core).
    #[inline(always)]
    fn saturate_i32(v: i32) -> Self {
        Self::saturate(v.clamp(-Self::MAX, Self::MAX) as i64)
    }
}

impl Activation for i16 {
    const MAX: i32 = i16::MAX as i32;
    #[inline(always)]
    fn widen(self) -> i32 {
        self as i32
    }
    #[inline(always)]
    fn saturate(v: i64) -> Self {
        // The type's own range first (one `ssat` on a Cortex-M), then the symmetric floor.
        (v.clamp(i16::MIN as i64, i16::MAX as i64) as i16).max(-i16::MAX)
    }
}

impl Activation for i8 {
    const MAX: i32 = i8::MAX as i32;
    #[inline(always)]
    fn widen(self) -> i32 {
        self as i32
    }
    #[inline(always)]
    fn saturate(v: i64) -> Self {
        (v.clamp(i8::MIN as i64, i8::MAX as i64) as i8).max(-i8::MAX)
    }
}

/// Largest fixed-point multiplier mantissa (`2^15`): with `|acc| < 2^47`, which the config
/// maxima guarantee, `acc · m` cannot overflow `i64`.
pub const MAX_MULTIPLIER: i32 = 1 << 15;
/// Largest requantisation shift.
pub const MAX_SHIFT: i32 = 62;

/// `(acc · multiplier + 2^(shift-1)) >> shift`: multiply by `multiplier · 2^-shift`, rounding
/// half up. Parameters are validated when the blob is loaded.
///
/// Computed as `((acc · multiplier >> (shift − 1)) + 1) >> 1`, the same integer (write the
/// product as `q · 2^(shift−1) + r` with `0 ≤ r < 2^(shift−1)`: both are `⌊(q + 1) / 2⌋`;
/// tested against the sum form), without building the 64-bit rounding constant, which a
/// Cortex-M pays for with a variable 64-bit shift.
#[inline(always)]
pub fn requantize(acc: i64, multiplier: i32, shift: i32) -> i64 {
    (((acc * multiplier as i64) >> (shift - 1)) + 1) >> 1
}

/// [`requantize`] of a convolution's accumulator (bias added), by one 32 × 32 → 64 multiply
/// where that is exact: for `acc` in `i32`, `0 ≤ m ≤ 2^15` and `17 ≤ shift ≤ 32`,
/// `M = m · 2^(32 − shift) ≤ 2^30` fits `i32`, and `(acc · M + 2^31) >> 32 =
/// ⌊(acc · m + 2^(shift − 1)) / 2^shift⌋`, the definition (numerator and denominator scaled by
/// `2^(32 − shift)`); the result fits `i32`. No variable 64-bit shift (a dozen instructions on
/// a Cortex-M4) and a 32-bit saturation. Other arguments take the definition. Equal to
/// `A::saturate(requantize(acc, m, shift))` everywhere (tested).
#[inline(always)]
pub fn requantize_accumulator<A: Activation>(acc: i64, multiplier: i32, shift: i32) -> A {
    // A range test, not `acc as i32 as i64 == acc`: the compiler would then multiply `acc`
    // itself, in 64 bits.
    let in_i32 = (acc as u64).wrapping_add(1 << 31) < 1 << 32;
    if in_i32 && (17..=32).contains(&shift) && (0..=MAX_MULTIPLIER).contains(&multiplier) {
        let scaled = multiplier << (32 - shift);
        let high = ((acc as i32 as i64 * scaled as i64 + (1 << 31)) >> 32) as i32;
        return A::saturate_i32(high);
    }
    A::saturate(requantize(acc, multiplier, shift))
}

/// `A::saturate(requantize(v, multiplier, shift))` for one activation, in 32-bit arithmetic
/// where that is exact (a Cortex-M spends about four times as long on the 64-bit form): an
/// activation and a multiplier are at most 2^15 in magnitude, so `|v · m| ≤ 2^30`, and with
/// `shift ≤ 30` the rounding term keeps the sum inside `i32`. Other parameters take the
/// 64-bit definition. Equal to it for every activation (tested exhaustively).
#[inline(always)]
pub fn requantize_activation<A: Activation>(v: A, multiplier: i32, shift: i32) -> A {
    if activation_requant_fits_i32(multiplier, shift) {
        A::saturate(((v.widen() * multiplier + (1 << (shift - 1))) >> shift) as i64)
    } else {
        requantize_activation_wide(v, multiplier, shift)
    }
}

/// Whether [`requantize_activation`] with these parameters is exact in 32-bit arithmetic:
/// shift `1 ..= 30`, multiplier `0 ..= 2^15` (vector kernels use the same form under it).
#[inline(always)]
pub fn activation_requant_fits_i32(multiplier: i32, shift: i32) -> bool {
    (1..=30).contains(&shift) && (0..=MAX_MULTIPLIER).contains(&multiplier)
}

/// [`requantize_activation`]'s other parameters: the 64-bit definition, out of line.
#[cold]
#[inline(never)]
fn requantize_activation_wide<A: Activation>(v: A, multiplier: i32, shift: i32) -> A {
    A::saturate(requantize(v.widen() as i64, multiplier, shift))
}

/// The fixed-point `(multiplier, shift)` closest to `real` with a 15-bit mantissa; `None` when
/// `real` is negative, not finite, or too large (≥ 2^13) to represent. Reals below `2^-47`
/// become multiplier 0 (the product rounds to zero anyway).
pub fn fixed_point(real: f64) -> Option<(i32, i32)> {
    if !real.is_finite() || real < 0.0 {
        return None;
    }
    if real < libm::ldexp(1.0, -47) {
        return Some((0, 1));
    }
    // real = mantissa · 2^exp with mantissa in [0.5, 1).
    let (mantissa, exp) = libm::frexp(real);
    let mut m = libm::round(mantissa * (1u32 << 15) as f64) as i64;
    let mut shift = 15 - exp;
    if m == 1 << 15 && shift > 1 {
        m >>= 1;
        shift -= 1;
    }
    if !(1..=MAX_SHIFT).contains(&shift) {
        return None;
    }
    Some((m as i32, shift))
}

/// `sat(roundf(v · inv_scale))`: the one rounding of the f32 epilogue (half away from zero;
/// NaN becomes 0).
///
/// Computed as `libm::roundf` defines it, `trunc(x + copysign(0.5 − ε/4, x))`, with the
/// truncation done by the float-to-int conversion itself (one `vcvt` on a Cortex-M4F, which
/// rounds toward zero and saturates): the same integer for every `x`, NaN and infinities
/// included (checked against `libm::roundf` on all 2^32 floats), at a fraction of the cost of
/// the bit-twiddling `truncf`.
#[inline(always)]
pub fn quantize<A: Activation>(v: f32, inv_scale: f32) -> A {
    let x = v * inv_scale;
    let half = 0.5 - 0.25 * f32::EPSILON;
    A::saturate((x + half.copysign(x)) as i32 as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixed_point_is_within_half_an_ulp_of_its_mantissa() {
        for real in [1e-9, 3.7e-5, 0.001, 0.25, 0.5, 0.999_999, 1.0, 1.5, 7.3, 4095.0] {
            let (m, s) = fixed_point(real).unwrap();
            let back = m as f64 / libm::ldexp(1.0, s);
            assert!((back - real).abs() <= real * 2f64.powi(-15), "{real}: {m} >> {s} = {back}");
            assert!((0..=MAX_MULTIPLIER).contains(&m) && (1..=MAX_SHIFT).contains(&s));
        }
        assert_eq!(fixed_point(-1.0), None);
        assert_eq!(fixed_point(f64::NAN), None);
        assert_eq!(fixed_point(1e6), None);
        assert_eq!(fixed_point(0.0), Some((0, 1)));
    }

    /// Every i16 and i8 activation, every shift, multipliers across the range.
    #[test]
    fn requantize_activation_equals_the_64_bit_definition() {
        let multipliers = [0, 1, 2, 3, 255, 4097, 16_383, 16_384, 23_170, 32_767, MAX_MULTIPLIER];
        for shift in 1..=MAX_SHIFT {
            for &m in &multipliers {
                for v in i16::MIN..=i16::MAX {
                    let want = i16::saturate(requantize(v as i64, m, shift));
                    assert_eq!(requantize_activation(v, m, shift), want, "{v} * {m} >> {shift}");
                }
                for v in i8::MIN..=i8::MAX {
                    let want = i8::saturate(requantize(v as i64, m, shift));
                    assert_eq!(requantize_activation(v, m, shift), want, "{v} * {m} >> {shift}");
                }
            }
        }
    }

    /// The shifted form equals the definition's sum form on accumulators at and around every
    /// power of two up to the config maxima's 2^47, every shift, multipliers across the range.
    #[test]
    fn requantize_equals_its_definition() {
        let definition = |acc: i64, m: i32, s: i32| (acc * m as i64 + (1i64 << (s - 1))) >> s;
        let mut accs = std::vec![0i64, 1, -1, (1 << 47) - 1, -(1 << 47) + 1];
        for b in 0..47 {
            for d in [-2i64, -1, 0, 1, 2] {
                accs.extend([(1i64 << b) + d, -(1i64 << b) + d, (3i64 << b) / 2 + d, -(3i64 << b) / 2 + d]);
            }
        }
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..2000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            accs.push((x as i64) >> 17);
        }
        for shift in 1..=MAX_SHIFT {
            for m in [0, 1, 3, 255, 4097, 16_383, 16_384, 23_170, 32_767, MAX_MULTIPLIER] {
                for &acc in &accs {
                    assert_eq!(requantize(acc, m, shift), definition(acc, m, shift), "{acc} * {m} >> {shift}");
                }
            }
        }
    }

    /// The high-multiply form equals the definition: every shift, multipliers across the
    /// range, accumulators at the ends of `i32` and around powers of two, and beyond `i32`.
    #[test]
    fn requantize_accumulator_equals_the_definition() {
        let mut accs =
            std::vec![0i64, 1, -1, i32::MAX as i64, i32::MIN as i64, i32::MAX as i64 + 1, i32::MIN as i64 - 1];
        for b in 0..47 {
            for d in [-1i64, 0, 1] {
                accs.extend([(1i64 << b) + d, -(1i64 << b) + d, (3i64 << b) / 2 + d, -(3i64 << b) / 2 + d]);
            }
        }
        let mut x = 0x2545_f491_4f6c_dd1du64;
        for _ in 0..4000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            accs.push((x as i64) >> (17 + (x % 16)));
        }
        for shift in 1..=MAX_SHIFT {
            for m in [0, 1, 3, 255, 4097, 16_383, 16_384, 23_170, 32_767, MAX_MULTIPLIER] {
                for &acc in &accs {
                    let want = i16::saturate(requantize(acc, m, shift));
                    assert_eq!(requantize_accumulator::<i16>(acc, m, shift), want, "{acc} * {m} >> {shift}");
                    let want = i8::saturate(requantize(acc, m, shift));
                    assert_eq!(requantize_accumulator::<i8>(acc, m, shift), want, "{acc} * {m} >> {shift}");
                }
            }
        }
    }

    proptest::proptest! {
        #[test]
        fn requantize_accumulator_equals_the_definition_on_any_i32(
            acc in proptest::num::i32::ANY,
            m in 0..=MAX_MULTIPLIER,
            shift in 1..=MAX_SHIFT,
        ) {
            let want = i16::saturate(requantize(acc as i64, m, shift));
            proptest::prop_assert_eq!(requantize_accumulator::<i16>(acc as i64, m, shift), want);
            let want = i8::saturate(requantize(acc as i64, m, shift));
            proptest::prop_assert_eq!(requantize_accumulator::<i8>(acc as i64, m, shift), want);
        }
    }

    #[test]
    fn requantize_rounds_half_up() {
        // Multiply by 0.5: 3 → 1.5 → 2, -3 → -1.5 → -1, 5 → 2.5 → 3.
        assert_eq!(requantize(3, 1 << 14, 15), 2);
        assert_eq!(requantize(-3, 1 << 14, 15), -1);
        assert_eq!(requantize(5, 1 << 14, 15), 3);
        // Extreme accumulator and multiplier stay exact.
        let acc = (1i64 << 47) - 1;
        assert_eq!(requantize(acc, 1 << 15, 62), ((acc << 15) + (1 << 61)) >> 62);
    }

    /// The libm-defined rounding, for comparison.
    fn quantize_by_roundf<A: Activation>(v: f32, inv_scale: f32) -> A {
        A::saturate(libm::roundf(v * inv_scale) as i64)
    }

    /// Every one of the 2^32 f32 bit patterns (about a minute in release; run by hand:
    /// `cargo test --release -p sfp-core -- --ignored quantize_equals_roundf_on_every_f32`).
    #[test]
    #[ignore = "exhaustive over 2^32 floats; the sampled test below runs in CI"]
    fn quantize_equals_roundf_on_every_f32() {
        for bits in 0..=u32::MAX {
            let x = f32::from_bits(bits);
            assert_eq!(quantize::<i16>(x, 1.0), quantize_by_roundf::<i16>(x, 1.0), "{x:e}");
            assert_eq!(quantize::<i8>(x, 1.0), quantize_by_roundf::<i8>(x, 1.0), "{x:e}");
        }
    }

    #[test]
    fn quantize_equals_roundf_on_every_float_near_the_activation_range() {
        // Every seventh f32 bit pattern of magnitude below 2^17 (beyond ±MAX of int16), every
        // pattern just above 0.5 (the first tie), the specials.
        let mut checked = 0u64;
        for bits in (0u32..0x4800_0000).step_by(7).chain(0x3f00_0000..0x3f00_1000) {
            for x in [f32::from_bits(bits), -f32::from_bits(bits)] {
                assert_eq!(quantize::<i16>(x, 1.0), quantize_by_roundf::<i16>(x, 1.0), "{x:e}");
                assert_eq!(quantize::<i8>(x, 1.0), quantize_by_roundf::<i8>(x, 1.0), "{x:e}");
                checked += 1;
            }
        }
        for x in [f32::MAX, f32::MIN, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 2.5e9, -2.5e9, 32767.5, -32767.5] {
            assert_eq!(quantize::<i16>(x, 1.0), quantize_by_roundf::<i16>(x, 1.0), "{x:e}");
        }
        assert!(checked > 300_000_000);
    }

    #[test]
    fn quantize_saturates_and_maps_nan_to_zero() {
        assert_eq!(quantize::<i8>(1000.0, 1.0), 127);
        assert_eq!(quantize::<i8>(-1000.0, 1.0), -127);
        assert_eq!(quantize::<i16>(2.5, 1.0), 3);
        assert_eq!(quantize::<i16>(-2.5, 1.0), -3);
        assert_eq!(quantize::<i16>(f32::NAN, 1.0), 0);
    }
}
