//! GroupNorm for Cortex-M cores with a single-precision FPU (M4F, M7, M33, M55): the same
//! operations in the same order as `reference::group_norm_in_place`, so bit-identical results, with
//! the values moved by `vldmia`/`vstmia` (eight or four floats per instruction) instead of one
//! `vldr`/`vstr` each, and the square root by `vsqrt.f32` instead of libm's `sqrtf`, which the
//! reference calls and which is software on Arm: both are correctly rounded, so they agree on
//! every non-NaN input (GroupNorm's is a variance plus a positive epsilon). No fused
//! multiply-add: that would round differently.
//!
//! Each pass has a portable twin (plain Rust, the same sums in the same order) that the host
//! tests compare with `reference::group_norm_in_place` bit for bit; the firmware golden runs check
//! the assembly the same way on every GroupNorm of the network.

use crate::backend::reference::GROUP_NORM_EPS;

/// `reference::group_norm_in_place`, pass by pass.
pub(super) fn group_norm_in_place(x: &mut [f32], channels: usize, groups: usize, gamma: &[f32], beta: &[f32]) {
    if channels == 0 || groups == 0 || channels % groups != 0 || x.len() % channels != 0 {
        // Not a shape the executor gives; the reference says what it means.
        return crate::backend::reference::group_norm_in_place(x, channels, groups, gamma, beta);
    }
    let length = x.len() / channels;
    let per_group = channels / groups;
    // Whatever the empty sum is (`Iterator::sum`'s starting value), start there too.
    let zero: f32 = core::iter::empty::<f32>().sum();
    for (g, group) in x.chunks_exact_mut(per_group * length).enumerate() {
        let n = group.len() as f32;
        let mean = sum(group, zero) / n;
        let var = sum_squared_deviations(group, mean, zero) / n;
        let inv_std = 1.0 / sqrt(var + GROUP_NORM_EPS);
        let channels = g * per_group..(g + 1) * per_group;
        let (Some(gamma), Some(beta)) = (gamma.get(channels.clone()), beta.get(channels)) else { return };
        affine_rows(group, length, (gamma, beta), (inv_std, mean));
    }
}

/// `acc + v0 + v1 + …`, left to right.
fn sum(values: &[f32], acc: f32) -> f32 {
    let (blocks, rest) = values.split_at(values.len() / 8 * 8);
    rest.iter().fold(sum_blocks(blocks, acc), |a, &v| a + v)
}

/// `acc + (v0 − mean)² + (v1 − mean)² + …`, left to right.
fn sum_squared_deviations(values: &[f32], mean: f32, acc: f32) -> f32 {
    let (blocks, rest) = values.split_at(values.len() / 8 * 8);
    rest.iter().fold(squared_deviation_blocks(blocks, mean, acc), |a, &v| a + (v - mean) * (v - mean))
}

// The blocks below exchange their floats through memory and save the FPU registers they use
// (`vpush`/`vpop`): naming `s` registers as operands needs the `vfp2` target feature (double
// precision), which single-precision cores such as the M4F do not have. They run once per
// group, so that costs nothing per element.

#[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
fn sqrt(x: f32) -> f32 {
    let mut bits = x.to_bits();
    // SAFETY: register moves and one `vsqrt.f32` on s0, which is saved in a core register
    // first and restored last; no memory is touched.
    unsafe {
        core::arch::asm!(
            "vmov {save}, s0",
            "vmov s0, {bits}",
            "vsqrt.f32 s0, s0",
            "vmov {bits}, s0",
            "vmov s0, {save}",
            bits = inout(reg) bits,
            save = out(reg) _,
            options(nomem, nostack, pure),
        );
    }
    f32::from_bits(bits)
}

#[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
fn sum_blocks(values: &[f32], mut acc: f32) -> f32 {
    let n = values.len() / 8;
    if n == 0 {
        return acc;
    }
    // SAFETY: reads `8n ≤ values.len()` floats from `values` (4-byte aligned, as `vldmia`
    // needs) and reads and writes `acc`; s0-s9 are saved first and restored last, so the
    // block leaves every register but its operands as it found them.
    unsafe {
        core::arch::asm!(
            "vpush {{s0-s9}}",
            "vldr s0, [{acc}]",
            "2:",
            "vldmia {p}!, {{s2-s9}}",
            "vadd.f32 s0, s0, s2",
            "vadd.f32 s0, s0, s3",
            "vadd.f32 s0, s0, s4",
            "vadd.f32 s0, s0, s5",
            "vadd.f32 s0, s0, s6",
            "vadd.f32 s0, s0, s7",
            "vadd.f32 s0, s0, s8",
            "vadd.f32 s0, s0, s9",
            "subs {n}, {n}, #1",
            "bne 2b",
            "vstr s0, [{acc}]",
            "vpop {{s0-s9}}",
            acc = in(reg) &mut acc as *mut f32,
            p = inout(reg) values.as_ptr() => _,
            n = inout(reg) n => _,
        );
    }
    acc
}

#[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
fn squared_deviation_blocks(values: &[f32], mean: f32, mut acc: f32) -> f32 {
    let n = values.len() / 8;
    if n == 0 {
        return acc;
    }
    macro_rules! term {
        ($s:literal) => {
            concat!(
                "vsub.f32 ",
                $s,
                ", ",
                $s,
                ", s1\n",
                "vmul.f32 ",
                $s,
                ", ",
                $s,
                ", ",
                $s,
                "\n",
                "vadd.f32 s0, s0, ",
                $s,
                "\n",
            )
        };
    }
    // SAFETY: as in `sum_blocks`, and reads `mean`.
    unsafe {
        core::arch::asm!(
            "vpush {{s0-s9}}",
            "vldr s0, [{acc}]",
            "vldr s1, [{mean}]",
            "2:",
            "vldmia {p}!, {{s2-s9}}",
            term!("s2"), term!("s3"), term!("s4"), term!("s5"),
            term!("s6"), term!("s7"), term!("s8"), term!("s9"),
            "subs {n}, {n}, #1",
            "bne 2b",
            "vstr s0, [{acc}]",
            "vpop {{s0-s9}}",
            acc = in(reg) &mut acc as *mut f32,
            mean = in(reg) &mean as *const f32,
            p = inout(reg) values.as_ptr() => _,
            n = inout(reg) n => _,
        );
    }
    acc
}

/// `v = v · scale_r + shift_r` for row `r` of `rows` (rows of `length`), with
/// `scale_r = gamma[r] · inv_std` and `shift_r = beta[r] − mean · scale_r` as the reference
/// computes them: the whole group in one loop, four values per `vldmia`/`vstmia` and the
/// last `length mod 4` of a row one at a time.
#[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
fn affine_rows(rows: &mut [f32], length: usize, (gamma, beta): (&[f32], &[f32]), (inv_std, mean): (f32, f32)) {
    let n = gamma.len();
    if n == 0 || length == 0 || beta.len() != n || rows.len() != n * length {
        return;
    }
    let coefficients = [inv_std, mean];
    // SAFETY: reads and writes back `n·length = rows.len()` floats of `rows` (4-byte aligned,
    // as `vldmia`/`vstmia` need), each value stored where it was loaded, and reads the `n`
    // floats of `gamma` and of `beta` and the two of `coefficients`; s0-s7 are saved first and
    // restored last.
    unsafe {
        core::arch::asm!(
            "vpush {{s0-s7}}",
            "vldmia {c}, {{s6-s7}}",
            "3:",
            "vldmia {g}!, {{s0}}",
            "vldmia {b}!, {{s1}}",
            "vmul.f32 s0, s0, s6",
            "vmul.f32 s2, s7, s0",
            "vsub.f32 s1, s1, s2",
            "movs {k}, {blocks}",
            "beq 4f",
            "2:",
            "vldmia {p}, {{s2-s5}}",
            "vmul.f32 s2, s2, s0",
            "vmul.f32 s3, s3, s0",
            "vmul.f32 s4, s4, s0",
            "vmul.f32 s5, s5, s0",
            "vadd.f32 s2, s2, s1",
            "vadd.f32 s3, s3, s1",
            "vadd.f32 s4, s4, s1",
            "vadd.f32 s5, s5, s1",
            "vstmia {p}!, {{s2-s5}}",
            "subs {k}, {k}, #1",
            "bne 2b",
            "4:",
            "movs {k}, {rest}",
            "beq 5f",
            "6:",
            "vldmia {p}, {{s2}}",
            "vmul.f32 s2, s2, s0",
            "vadd.f32 s2, s2, s1",
            "vstmia {p}!, {{s2}}",
            "subs {k}, {k}, #1",
            "bne 6b",
            "5:",
            "subs {n}, {n}, #1",
            "bne 3b",
            "vpop {{s0-s7}}",
            c = in(reg) coefficients.as_ptr(),
            g = inout(reg) gamma.as_ptr() => _,
            b = inout(reg) beta.as_ptr() => _,
            p = inout(reg) rows.as_mut_ptr() => _,
            n = inout(reg) n => _,
            blocks = in(reg) length / 4,
            rest = in(reg) length % 4,
            k = out(reg) _,
        );
    }
}

/// The portable twin of the `vldmia`/`vstmia` rows: the same operations row by row.
#[cfg(not(all(target_arch = "arm", target_abi = "eabihf")))]
fn affine_rows(rows: &mut [f32], length: usize, (gamma, beta): (&[f32], &[f32]), (inv_std, mean): (f32, f32)) {
    for (row, (&gamma, &beta)) in rows.chunks_exact_mut(length.max(1)).zip(gamma.iter().zip(beta)) {
        let scale = gamma * inv_std;
        let shift = beta - mean * scale;
        for v in row {
            *v = *v * scale + shift;
        }
    }
}

/// The portable twin of `vsqrt.f32`: libm's correctly rounded square root.
#[cfg(not(all(target_arch = "arm", target_abi = "eabihf")))]
fn sqrt(x: f32) -> f32 {
    libm::sqrtf(x)
}

/// The portable twin of the `vldmia` sum: the same additions in the same order.
#[cfg(not(all(target_arch = "arm", target_abi = "eabihf")))]
fn sum_blocks(values: &[f32], acc: f32) -> f32 {
    values.iter().fold(acc, |a, &v| a + v)
}

/// The portable twin of the `vldmia` squared deviations.
#[cfg(not(all(target_arch = "arm", target_abi = "eabihf")))]
fn squared_deviation_blocks(values: &[f32], mean: f32, acc: f32) -> f32 {
    values.iter().fold(acc, |a, &v| a + (v - mean) * (v - mean))
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;
    use std::vec::Vec;

    /// Shapes with rows of any length (blocks and remainders), values over many magnitudes.
    fn case() -> impl Strategy<Value = (usize, usize, Vec<f32>, Vec<f32>, Vec<f32>)> {
        (1usize..5, 1usize..21, 1usize..21).prop_flat_map(|(groups, per_group, length)| {
            let channels = groups * per_group;
            let value = prop_oneof![-1e3f32..1e3, -1e-3f32..1e-3, Just(0.0), Just(-0.0)];
            (
                Just(groups),
                Just(channels),
                prop::collection::vec(value, channels * length),
                prop::collection::vec(-2f32..2.0, channels),
                prop::collection::vec(-2f32..2.0, channels),
            )
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn group_norm_is_bit_identical_to_the_reference((groups, channels, x, gamma, beta) in case()) {
            let mut want = x.clone();
            crate::backend::reference::group_norm_in_place(&mut want, channels, groups, &gamma, &beta);
            let mut got = x;
            super::group_norm_in_place(&mut got, channels, groups, &gamma, &beta);
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&got), bits(&want));
        }
    }
}
