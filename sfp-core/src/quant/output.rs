//! The fixed-point output stages every integer kernel ends in (an accumulator to f32, the
//! dequantising epilogues) and the Mish table of the quantised residual blocks.

/// `acc as f32` (correctly rounded) without a 64-bit float conversion routine: for
/// `|acc| < 2^48` the high part is exact in f32 and the sum rounds once.
#[inline(always)]
pub fn acc_to_f32(acc: i64) -> f32 {
    // Most accumulators fit 32 bits, where one conversion (also correctly rounded) does.
    // (Compared this way it is one compare of the high word on a 32-bit core.)
    let small = acc as i32;
    if small as i64 == acc {
        return small as f32;
    }
    let high = (acc >> 24) as i32;
    let low = (acc & 0x00ff_ffff) as i32;
    high as f32 * 16_777_216.0 + low as f32
}

/// The f32 output stage of a convolution that feeds a GroupNorm: `acc · dequant + bias`
/// (the channel's weight scale times the input scale, and its bias). Every backend's
/// [`crate::backend::Kernels::conv1d_dequant`] computes exactly this.
#[inline(always)]
pub fn dequantize(acc: i64, dequant: f32, bias: f32) -> f32 {
    acc_to_f32(acc) * dequant + bias
}

/// The f32 output stage of a FiLM projection: `acc · dequant · scale + bias`, in that order
/// (the row's weight scale, the condition's input scale, the row's bias). Every backend's
/// [`crate::backend::Kernels::linear_dequant`] computes exactly this.
#[inline(always)]
pub fn film_dequantize(acc: i64, dequant: f32, scale: f32, bias: f32) -> f32 {
    acc_to_f32(acc) * dequant * scale + bias
}

/// Mish sampled on `[LOW, HIGH]` at `1/64` steps, linearly interpolated; built at export.
/// Above `HIGH` Mish is the identity to f32 precision, below `LOW` it is within `2e-6` of the
/// first entry. Interpolation error is below `2e-5` (measured in the tests).
#[derive(Clone, Copy, Debug)]
pub struct MishTable<'a> {
    values: &'a [f32; MishTable::LEN],
}

impl<'a> MishTable<'a> {
    /// Lower end of the sampled range.
    pub const LOW: f32 = -16.0;
    /// Upper end of the sampled range.
    pub const HIGH: f32 = 8.0;
    /// Samples per unit.
    pub const PER_UNIT: f32 = 64.0;
    /// Number of entries (`(HIGH − LOW) · PER_UNIT + 1`).
    pub const LEN: usize = 1537;

    /// Wraps `values` (its length is in the type, so lookups need no bounds checks).
    pub fn new(values: &'a [f32; MishTable::LEN]) -> Self {
        Self { values }
    }

    /// The sampled values (what vector kernels gather from).
    pub fn values(&self) -> &'a [f32; MishTable::LEN] {
        self.values
    }

    /// The table's entry `j`: `mish(LOW + j / PER_UNIT)`, as the exporter writes it.
    pub fn entry(j: usize) -> f32 {
        // Upward on purpose: the table samples the definition it approximates, the reference
        // Mish (built at export and in tests; the device only reads a table).
        crate::backend::reference::mish(Self::LOW + j as f32 / Self::PER_UNIT)
    }

    /// Interpolated Mish.
    ///
    /// One range check instead of two compares in the common case: where the table position
    /// `t` is in `[1, LEN − 2]` after truncation, `LOW < u < HIGH` holds and the index needs no
    /// clamp (`t ≥ 1` means `u + 16 > 0`, and `t < LEN − 1` means `u < HIGH`, both by
    /// monotonic rounding), so the interpolation below is the one [`Self::eval_checked`] does.
    /// Every other `u` (the ends, `t < 1`, NaN) takes that careful path; the result is the same
    /// for every `u` (tested on every f32 near the table and at the specials).
    #[inline(always)]
    pub fn eval(&self, u: f32) -> f32 {
        let t = (u - Self::LOW) * Self::PER_UNIT;
        // Saturating and NaN-to-zero, as every float-to-int `as` in Rust.
        let i = t as u32 as usize;
        if i.wrapping_sub(1) < Self::LEN - 2 {
            let frac = t - i as f32;
            let (a, b) = (self.values[i], self.values[i + 1]);
            return a + frac * (b - a);
        }
        self.eval_checked(u)
    }

    /// Interpolated Mish, every case checked in turn: the definition [`Self::eval`] follows.
    /// Out of line: [`Self::eval`] takes it only at the ends of the table.
    #[inline(never)]
    #[cold]
    pub fn eval_checked(&self, u: f32) -> f32 {
        if u >= Self::HIGH {
            return u;
        }
        if u <= Self::LOW {
            return self.values[0];
        }
        let t = (u - Self::LOW) * Self::PER_UNIT;
        // t is in (0, LEN - 1) here (NaN fails both guards and becomes index 0).
        let i = (t as usize).min(Self::LEN - 2);
        let frac = t - i as f32;
        let (a, b) = (self.values[i], self.values[i + 1]);
        a + frac * (b - a)
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    proptest! {
        #[test]
        fn acc_to_f32_is_the_correctly_rounded_conversion(acc in -(1i64 << 47) + 1..(1i64 << 47)) {
            prop_assert_eq!(acc_to_f32(acc), acc as f32);
        }
    }

    #[test]
    fn acc_to_f32_at_the_ends_of_its_range() {
        assert_eq!(acc_to_f32(-1), -1.0);
        assert_eq!(acc_to_f32((1 << 47) - 1), ((1i64 << 47) - 1) as f32);
        assert_eq!(acc_to_f32(-(1 << 47) + 1), (-(1i64 << 47) + 1) as f32);
    }

    /// `eval`'s one-check fast path gives `eval_checked`'s result bit for bit: on every f32
    /// from −32 to 32 that is a multiple of 2^-12 and all floats around both ends of the table
    /// and the fast path's edges, the specials and a sweep of bit patterns.
    #[test]
    fn mish_table_fast_path_equals_the_checked_definition() {
        let mut values = [0.0f32; MishTable::LEN];
        for (j, v) in values.iter_mut().enumerate() {
            *v = MishTable::entry(j);
        }
        let table = MishTable::new(&values);
        let same = |u: f32| {
            let (a, b) = (table.eval(u), table.eval_checked(u));
            assert!(a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()), "{u:e}: {a:e} vs {b:e}");
        };
        for k in -(32 << 12)..=(32 << 12) {
            same(k as f32 / 4096.0);
        }
        // ±4096 ulps around the ends of the table and the fast path's edges (t = 1, t = LEN − 1).
        let edges = [MishTable::LOW, MishTable::HIGH, MishTable::LOW + 1.0 / MishTable::PER_UNIT, 0.0];
        for edge in edges {
            for d in -4096i32..=4096 {
                same(f32::from_bits((edge.to_bits() as i32 + d) as u32));
                same(-f32::from_bits((edge.to_bits() as i32 + d) as u32));
            }
        }
        for bits in (0u32..=u32::MAX).step_by(65_537) {
            same(f32::from_bits(bits));
        }
        for u in [f32::NAN, -f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MAX, f32::MIN, 0.0, -0.0] {
            same(u);
        }
    }

    #[test]
    fn mish_table_error_is_small_everywhere() {
        let mut values = [0.0f32; MishTable::LEN];
        for (j, v) in values.iter_mut().enumerate() {
            *v = MishTable::entry(j);
        }
        let table = MishTable::new(&values);
        let mut worst = 0.0f32;
        let mut u = -20.0f32;
        while u < 20.0 {
            worst = worst.max((table.eval(u) - crate::backend::reference::mish(u)).abs());
            u += 0.001_37;
        }
        assert!(worst < 2e-5, "worst interpolation error {worst}");
        assert!(table.eval(f32::NAN).is_nan() || table.eval(f32::NAN) == values[0]);
    }
}
