//! The resampling layers' fixed-point output stage in 32-bit arithmetic, for kernels that
//! requantise a tile of sums at once (Cortex-M DSP and Helium): the bounds under which that is
//! exact, checked once per layer instead of at every output.

use crate::quant::{self, Activation};

/// A resampling layer's requantisation parameters, checked: at most 256 taps per output (so no
/// sum exceeds `256 · 128 · 32768 = 2^30` in magnitude), every bias below 2^30 (so `sum +
/// bias` fits `i32`), every shift in `17 ..= 31` and multiplier in `0 ..= 2^15` (so `m ·
/// 2^(32 − shift) ≤ 2^30`).
pub(super) struct RequantTiles<'p> {
    pub(super) bias: &'p [i32],
    pub(super) requant: &'p [i32],
}

impl<'p> RequantTiles<'p> {
    /// The parameters of `cout` channels whose outputs sum at most `taps` products, or `None`
    /// where they are out of these bounds (the caller then takes the general path).
    pub(super) fn new(cout: usize, taps: usize, (bias, requant): (&'p [i32], &'p [i32])) -> Option<Self> {
        let (bias, requant) = (bias.get(..cout)?, requant.get(..2 * cout)?);
        let params_ok = bias.iter().all(|&b| b.unsigned_abs() < 1 << 30)
            && requant
                .chunks_exact(2)
                .all(|p| (0..=quant::MAX_MULTIPLIER).contains(&p[0]) && (17..=31).contains(&p[1]));
        (taps <= 256 && params_ok).then_some(RequantTiles { bias, requant })
    }

    /// Channel `o`'s bias and multiplier scaled to `m · 2^(32 − shift)`, the operands of
    /// [`requantize_sum`].
    #[inline(always)]
    pub(super) fn channel(&self, o: usize) -> Option<(i32, i32)> {
        match (self.bias.get(o), self.requant.get(2 * o..2 * o + 2)) {
            (Some(&b), Some(&[m, shift])) => Some((b, m << (32 - shift))),
            _ => None,
        }
    }
}

/// `A::saturate(quant::requantize(sum + b, m, shift))` for a sum of a layer that
/// [`RequantTiles`] admits, given `scaled = m · 2^(32 − shift)`: the sum plus bias fits `i32`,
/// and `(a · scaled + 2^31) >> 32` is the definition (the argument at
/// `quant::requantize_accumulator`), a rounded high multiply (`smmulr` on a Cortex-M).
#[inline(always)]
pub(super) fn requantize_sum<A: Activation>(sum: i32, (b, scaled): (i32, i32)) -> A {
    let a = sum.wrapping_add(b);
    A::saturate_i32(((a as i64 * scaled as i64 + (1 << 31)) >> 32) as i32)
}
