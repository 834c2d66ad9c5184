//! Integer kernels: scalar references. They accumulate exactly in `i64` and hand each output's
//! accumulator to an epilogue closure, so the same loop serves fixed-point requantisation and
//! the f32 GroupNorm epilogue. Integer sums do not depend on order, so any faster kernel that
//! avoids overflow is bit-exact to these by construction; the property tests check it.

use super::Activation;
use crate::ops::Conv1dShape;

/// `Conv1d` accumulators: `emit(o, p, Σ_i Σ_j w[o, i, j] · x[i, p·stride + j − padding])`.
/// `x` is `[cin, len]`, `weight` `[cout, cin, k]` (PyTorch layout).
pub fn conv1d_acc<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    mut emit: impl FnMut(usize, usize, i64),
) {
    let out_len = s.conv_out_len(len);
    for (o, w_o) in weight.chunks_exact(s.cin * s.kernel).enumerate().take(s.cout) {
        for p in 0..out_len {
            let mut acc = 0i64;
            for (x_i, w_oi) in x.chunks_exact(len).zip(w_o.chunks_exact(s.kernel)) {
                for (j, &w) in w_oi.iter().enumerate() {
                    let pos = p * s.stride + j;
                    if pos >= s.padding && pos - s.padding < len {
                        acc += w as i64 * x_i[pos - s.padding].widen() as i64;
                    }
                }
            }
            emit(o, p, acc);
        }
    }
}

/// `ConvTranspose1d` accumulators, output-stationary: output `p` gathers every `x[i, l]` with
/// `l·stride + j − padding = p`. `weight` is `[cin, cout, k]` (PyTorch layout).
pub fn conv_transpose1d_acc<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    mut emit: impl FnMut(usize, usize, i64),
) {
    let out_len = s.transpose_out_len(len);
    for o in 0..s.cout {
        for p in 0..out_len {
            let mut acc = 0i64;
            for (x_i, w_i) in x.chunks_exact(len).zip(weight.chunks_exact(s.cout * s.kernel)) {
                let w_io = &w_i[o * s.kernel..(o + 1) * s.kernel];
                for (j, &w) in w_io.iter().enumerate() {
                    let shifted = p + s.padding;
                    if shifted >= j && (shifted - j) % s.stride == 0 {
                        let l = (shifted - j) / s.stride;
                        if l < len {
                            acc += w as i64 * x_i[l].widen() as i64;
                        }
                    }
                }
            }
            emit(o, p, acc);
        }
    }
}

/// `Σ_i w[i] · x[i]` exactly.
pub fn dot_acc(weight: &[i8], x: &[i16]) -> i64 {
    weight.iter().zip(x).map(|(&w, &v)| w as i64 * v as i64).sum()
}

/// `acc as f32` (correctly rounded) without a 64-bit float conversion routine: for
/// `|acc| < 2^48` the high part is exact in f32 and the sum rounds once.
#[inline(always)]
pub fn acc_to_f32(acc: i64) -> f32 {
    let high = (acc >> 24) as i32;
    let low = (acc & 0x00ff_ffff) as i32;
    high as f32 * 16_777_216.0 + low as f32
}

/// Mish sampled on `[LOW, HIGH]` at `1/64` steps, linearly interpolated; built at export.
/// Above `HIGH` Mish is the identity to f32 precision, below `LOW` it is within `2e-6` of the
/// first entry. Interpolation error is below `2e-5` (measured in the tests).
#[derive(Clone, Copy, Debug)]
pub struct MishTable<'a> {
    values: &'a [f32],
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

    /// Wraps `values` (exactly [`MishTable::LEN`] entries, checked by the loader).
    pub fn new(values: &'a [f32]) -> Self {
        Self { values }
    }

    /// The table's entry `j`: `mish(LOW + j / PER_UNIT)`, as the exporter writes it.
    pub fn entry(j: usize) -> f32 {
        crate::ops::mish(Self::LOW + j as f32 / Self::PER_UNIT)
    }

    /// Interpolated Mish.
    #[inline(always)]
    pub fn eval(&self, u: f32) -> f32 {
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
    use super::*;

    fn lcg(state: &mut u32) -> i32 {
        *state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        (*state >> 16) as i32
    }

    #[test]
    fn conv_accumulators_match_the_f32_reference_exactly() {
        // Small integers are exact in f32, so the f32 reference kernel is an oracle here.
        let mut seed = 1;
        for (cin, cout, kernel, stride, padding, len) in
            [(3, 4, 3, 1, 1, 8), (2, 3, 3, 2, 1, 8), (1, 2, 7, 1, 3, 5), (4, 2, 5, 1, 2, 6)]
        {
            let s = Conv1dShape { cin, cout, kernel, stride, padding };
            let mut x = [0i16; 64];
            let mut w = [0i8; 128];
            for v in x.iter_mut() {
                *v = (lcg(&mut seed) % 200 - 100) as i16;
            }
            for v in w.iter_mut() {
                *v = (lcg(&mut seed) % 254 - 127) as i8;
            }
            let (xf, wf) = (x.map(|v| v as f32), w.map(|v| v as f32));
            let out_len = s.conv_out_len(len);
            let mut reference = [0.0f32; 64];
            crate::ops::conv1d(
                &s,
                &xf[..cin * len],
                len,
                &wf[..cout * cin * kernel],
                &[0.0; 8][..cout],
                &mut reference[..cout * out_len],
            );
            conv1d_acc(&s, &x[..cin * len], len, &w[..cout * cin * kernel], |o, p, acc| {
                assert_eq!(acc as f32, reference[o * out_len + p], "{s:?} o{o} p{p}");
            });
        }
    }

    #[test]
    fn transposed_accumulators_match_the_f32_reference_exactly() {
        let mut seed = 7;
        let s = Conv1dShape { cin: 3, cout: 2, kernel: 4, stride: 2, padding: 1 };
        let len = 4;
        let mut x = [0i16; 12];
        let mut w = [0i8; 24];
        for v in x.iter_mut() {
            *v = (lcg(&mut seed) % 200 - 100) as i16;
        }
        for v in w.iter_mut() {
            *v = (lcg(&mut seed) % 254 - 127) as i8;
        }
        let mut reference = [0.0f32; 16];
        crate::ops::conv_transpose1d(&s, &x.map(|v| v as f32), len, &w.map(|v| v as f32), &[0.0; 2], &mut reference);
        let mut seen = 0;
        conv_transpose1d_acc(&s, &x, len, &w, |o, p, acc| {
            assert_eq!(acc as f32, reference[o * 8 + p]);
            seen += 1;
        });
        assert_eq!(seen, 16);
    }

    #[test]
    fn acc_to_f32_is_the_correctly_rounded_conversion() {
        let mut seed = 3;
        for _ in 0..10_000 {
            let hi = lcg(&mut seed) as i64;
            let lo = lcg(&mut seed) as i64;
            let acc = ((hi << 32) ^ (lo << 16) ^ lo) >> 17; // |acc| < 2^47
            assert_eq!(acc_to_f32(acc), acc as f32, "{acc}");
        }
        assert_eq!(acc_to_f32(-1), -1.0);
        assert_eq!(acc_to_f32((1 << 47) - 1), ((1i64 << 47) - 1) as f32);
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
            worst = worst.max((table.eval(u) - crate::ops::mish(u)).abs());
            u += 0.001_37;
        }
        assert!(worst < 2e-5, "worst interpolation error {worst}");
        assert!(table.eval(f32::NAN).is_nan() || table.eval(f32::NAN) == values[0]);
    }
}
