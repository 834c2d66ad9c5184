//! The quantised residual block's element-wise passes on a Cortex-M single-precision FPU with
//! the DSP extension (M4F, M7, M33): table Mish, then the FiLM affine or the residual, then
//! quantisation, one value per step in a hand-scheduled loop — the same f32 operations in the
//! same order as the scalar definitions (`MishTable::eval`, `quant::quantize`, the `Kernels`
//! defaults), so the same integers.
//!
//! Per value: `t = (u − LOW) · PER_UNIT`, `i = t as u32` (`vcvt`, truncating and saturating as
//! Rust's `as` does); an index outside `[1, LEN − 2]` (the table's ends, NaN) stops the loop and
//! that value goes through the scalar `eval`. Then the two entries in one `vldmia`, the
//! interpolation `a + frac · (b − a)`, the term, and the quantisation of `x = v · inv`.
//!
//! Quantisation without the `copysign` of [`quant::quantize`](crate::quant::quantize) (four
//! instructions there): `quantize` is round-half-away-from-zero of `x`, saturated to `[−MAX,
//! MAX]` (tested against `roundf` on every f32 near the range, `round_by_halves` against it
//! below). With `t = trunc(2x)` — one `vcvt` to fixed point with one fraction bit, exact as
//! `2x` is, saturating, NaN to 0 — the rounded value is `(t + 1) >> 1` for `t ≥ 0` and `t >>
//! 1` for `t < 0`, that is `(t − ¬(t >> 31)) >> 1` with a saturating subtraction (`qsub`, so
//! `t = i32::MAX` does not wrap). The loop computes it for `x' = v · (−inv) = −x`, which is
//! exact and gives `−round(x)`; `ssat` takes the `>> 1` and clamps that to `[−MAX − 1,
//! MAX]`, and negating and clamping again gives `round(x)` in `[−MAX, MAX]`, the symmetric
//! range, in three instructions instead of four.
//!
//! Elsewhere the passes are the scalar definitions (the portable twin: the host tests and the
//! kernel check compare the two on the target).

use crate::quant::{quantize, Activation, MishTable};

/// What a pass adds to the table Mish before quantising.
#[derive(Clone, Copy)]
pub(super) enum Term<'a, A> {
    /// `scale[r] · mish + bias[r]` for value `i` of row `r = i / len` (FiLM).
    Film { scale: &'a [f32], bias: &'a [f32], len: usize },
    /// `mish + r[i]` (the residual convolution's f32 outputs).
    Residual(&'a [f32]),
    /// `mish + x[i] · scale` (the identity residual, dequantised).
    Identity(&'a [A], f32),
}

impl<A: Activation> Term<'_, A> {
    /// How many values the term has (for FiLM: whole rows with both coefficients).
    fn len(&self) -> usize {
        match self {
            Term::Film { scale, bias, len } => len.saturating_mul(scale.len().min(bias.len())),
            Term::Residual(r) => r.len(),
            Term::Identity(x, _) => x.len(),
        }
    }

    /// The scalar definition of output `i` for the Mish value `m`.
    #[inline(always)]
    fn scalar(&self, m: f32, i: usize, inv_scale: f32) -> A {
        match *self {
            Term::Film { scale, bias, len } => quantize(scale[i / len] * m + bias[i / len], inv_scale),
            Term::Residual(r) => quantize(m + r[i], inv_scale),
            Term::Identity(x, scale) => quantize(m + x[i].widen() as f32 * scale, inv_scale),
        }
    }
}

/// `out[i] = quantize(term(mish(e[i])), inv_scale)` for every `i` below the shortest of
/// `out`, `e` and the term's values (as the `Kernels` defaults zip them).
pub(super) fn pass<A: Activation>(mish: &MishTable<'_>, e: &[f32], term: Term<'_, A>, inv_scale: f32, out: &mut [A]) {
    if let Term::Film { len: 0, .. } = term {
        return;
    }
    let mut n = out.len().min(e.len()).min(term.len());
    if let Term::Film { len, .. } = term {
        // Whole rows only, as the default's `chunks_exact`.
        n = n / len * len;
    }
    let mut i = 0;
    while i < n {
        i += run(mish, e, term, (i, n), inv_scale, out);
        if i < n {
            // Outside the interpolation fast path (or no loop here): this value the scalar way.
            out[i] = term.scalar(mish.eval(e[i]), i, inv_scale);
            i += 1;
        }
    }
}

/// The loop over values `from .. n` until the first whose table index leaves `[1, LEN − 2]`;
/// returns how many it stored.
#[cfg(all(target_arch = "arm", target_abi = "eabihf", target_feature = "dsp"))]
fn run<A: Activation>(
    mish: &MishTable<'_>,
    e: &[f32],
    term: Term<'_, A>,
    (from, n): (usize, usize),
    inv_scale: f32,
    out: &mut [A],
) -> usize {
    let size = core::mem::size_of::<A>();
    let whole_rows = match term {
        Term::Film { len, .. } => len > 0 && n % len == 0,
        _ => true,
    };
    // The loops store `i8` or `i16` (`ssat` to 8 or 16 bits): other activation types, lengths
    // the caller did not check, the definition.
    let known = matches!((size, A::MAX), (1, 127) | (2, 32767));
    if from >= n || n > e.len().min(out.len()).min(term.len()) || !whole_rows || !known {
        return 0;
    }
    let consts = Consts {
        low: MishTable::LOW,
        per_unit: MishTable::PER_UNIT,
        neg_inv: -inv_scale,
        term: match term {
            Term::Identity(_, scale) => scale,
            _ => 0.0,
        },
    };
    let (e_ptr, out_ptr) = (e[from..].as_ptr(), out[from..].as_mut_ptr() as *mut u8);
    let table = mish.values().as_ptr();
    let count = n - from;
    // SAFETY (each arm): the loop reads at most `count` floats of `e` from `from`, writes at
    // most `count` activations of `out` from `from` (both hold `n ≥ from + count` values,
    // checked above), reads the term's values `from .. n` (its slice holds `n`: `term.len()`;
    // for FiLM the rows `from / len ..` of `scale` and `bias`, at most `n / len` of them), and
    // reads table entries `i` and `i + 1` only for an `i` it has checked to be in `[1, LEN −
    // 2]` (the table holds `LEN` floats); FiLM's `n` is whole rows (checked above), so its
    // loop ends at `n`. `A` is `i8` or `i16` (checked by size and range above).
    let stored = unsafe {
        match (term, size == 2) {
            (Term::Film { scale, bias, len }, wide) => {
                let (row, col) = (from / len, from % len);
                let coefficients = (scale[row..].as_ptr(), bias[row..].as_ptr());
                let rows = (len - col, n.div_ceil(len) - row, len);
                film(e_ptr, out_ptr, table, &consts, coefficients, rows, wide)
            }
            (Term::Residual(r), wide) => residual(e_ptr, out_ptr, table, &consts, r[from..].as_ptr(), count, wide),
            (Term::Identity(x, _), wide) => {
                identity(e_ptr, out_ptr, table, &consts, x[from..].as_ptr() as *const u8, count, wide)
            }
        }
    };
    (stored as usize - out_ptr as usize) / size
}

/// The portable twin: no loop, every value through [`Term::scalar`].
#[cfg(not(all(target_arch = "arm", target_abi = "eabihf", target_feature = "dsp")))]
#[inline(always)]
fn run<A: Activation>(_: &MishTable<'_>, _: &[f32], _: Term<'_, A>, _: (usize, usize), _: f32, _: &mut [A]) -> usize {
    0
}

/// The loops' f32 constants, read by the assembly from memory at its start (in this order):
/// s8 `LOW`, s9 `PER_UNIT`, s10 `−inv`, s11 the identity term's scale.
#[cfg(all(target_arch = "arm", target_abi = "eabihf", target_feature = "dsp"))]
#[repr(C)]
struct Consts {
    low: f32,
    per_unit: f32,
    neg_inv: f32,
    term: f32,
}

/// The table Mish of the next value of `e` (r0, post-incremented) into s3: s1 `t`, r11 `i`,
/// a branch to `9f` (the loop's exit, before anything is stored) where `i − 1 ≥ LEN − 2`
/// (unsigned: r10 holds `LEN − 2`), then the entries at r2 + 4i.
#[cfg(all(target_arch = "arm", target_abi = "eabihf", target_feature = "dsp"))]
macro_rules! mish {
    () => {
        concat! {
            "vldmia r0!, {{s0}}\n",
            "vsub.f32 s1, s0, s8\n",
            "vmul.f32 s1, s1, s9\n",
            "vcvt.u32.f32 s2, s1\n",
            "vmov r11, s2\n",
            "sub r12, r11, #1\n",
            "cmp r12, r10\n",
            "bhs 9f\n",
            "add r12, r2, r11, lsl #2\n",
            "vcvt.f32.u32 s2, s2\n",
            "vldmia r12, {{s3-s4}}\n",
            "vsub.f32 s2, s1, s2\n",
            "vsub.f32 s4, s4, s3\n",
            "vmul.f32 s4, s2, s4\n",
            "vadd.f32 s3, s3, s4\n",
        }
    };
}

/// Quantises s3 and stores it at r1 (post-incremented), as the module docs derive: `$bits`
/// the activation's width, `$store` its store.
#[cfg(all(target_arch = "arm", target_abi = "eabihf", target_feature = "dsp"))]
macro_rules! quantize_store {
    ($bits:literal, $store:literal) => {
        concat! {
            "vmul.f32 s3, s3, s10\n",
            "vcvt.s32.f32 s3, s3, #1\n",
            "vmov r11, s3\n",
            "mvn r12, r11, asr #31\n",
            "qsub r12, r11, r12\n",
            "ssat r11, #", $bits, ", r12, asr #1\n",
            "rsb r11, r11, #0\n",
            "ssat r11, #", $bits, ", r11\n",
            $store, "\n",
        }
    };
}

/// The FiLM loop: per row its coefficients (r4, r5 post-incremented, into s11, s12), then r3
/// values (the first row's remainder, then `len` = r9 each) for r8 rows. Returns the output
/// pointer after the last value stored.
///
/// # Safety
/// As at the call in [`run`]: the pointers hold what the loop reads and writes.
#[cfg(all(target_arch = "arm", target_abi = "eabihf", target_feature = "dsp"))]
unsafe fn film(
    e: *const f32,
    mut out: *mut u8,
    table: *const f32,
    c: &Consts,
    (scale, bias): (*const f32, *const f32),
    (first, rows, len): (usize, usize, usize),
    wide: bool,
) -> *mut u8 {
    macro_rules! film_asm {
        ($bits:literal, $store:literal) => {
            // Registers: every one written is an operand; s0–s12 are saved first and restored
            // last (naming `s` registers as operands needs the `vfp2` feature, which
            // single-precision cores lack), so the block leaves the FPU as it found it.
            core::arch::asm!(
                "vpush {{s0-s12}}",
                "vldmia r11, {{s8-s10}}",
                "5:",
                "vldmia r4!, {{s11}}",
                "vldmia r5!, {{s12}}",
                "1:",
                mish!(),
                "vmul.f32 s3, s11, s3",
                "vadd.f32 s3, s3, s12",
                quantize_store!($bits, $store),
                "subs r3, r3, #1",
                "bne 1b",
                "mov r3, r9",
                "subs r8, r8, #1",
                "bne 5b",
                "9:",
                "vpop {{s0-s12}}",
                inout("r0") e => _,
                inout("r1") out,
                in("r2") table,
                inout("r3") first => _,
                inout("r4") scale => _,
                inout("r5") bias => _,
                inout("r8") rows => _,
                in("r9") len,
                in("r10") MishTable::LEN - 2,
                inout("r11") c as *const Consts => _,
                out("r12") _,
            )
        };
    }
    if wide {
        film_asm!("16", "strh r11, [r1], #2");
    } else {
        film_asm!("8", "strb r11, [r1], #1");
    }
    out
}

/// The residual loop over `n` values: `mish + r[i]` (r4, post-incremented). Returns the
/// output pointer after the last value stored.
///
/// # Safety
/// As at the call in [`run`].
#[cfg(all(target_arch = "arm", target_abi = "eabihf", target_feature = "dsp"))]
unsafe fn residual(
    e: *const f32,
    mut out: *mut u8,
    table: *const f32,
    c: &Consts,
    r: *const f32,
    n: usize,
    wide: bool,
) -> *mut u8 {
    macro_rules! residual_asm {
        ($bits:literal, $store:literal) => {
            // Registers: as in `film`.
            core::arch::asm!(
                "vpush {{s0-s12}}",
                "vldmia r11, {{s8-s10}}",
                "1:",
                mish!(),
                "vldmia r4!, {{s5}}",
                "vadd.f32 s3, s3, s5",
                quantize_store!($bits, $store),
                "subs r3, r3, #1",
                "bne 1b",
                "9:",
                "vpop {{s0-s12}}",
                inout("r0") e => _,
                inout("r1") out,
                in("r2") table,
                inout("r3") n => _,
                inout("r4") r => _,
                in("r10") MishTable::LEN - 2,
                inout("r11") c as *const Consts => _,
                out("r12") _,
            )
        };
    }
    if wide {
        residual_asm!("16", "strh r11, [r1], #2");
    } else {
        residual_asm!("8", "strb r11, [r1], #1");
    }
    out
}

/// The identity loop over `n` values: `mish + x[i] · scale` (`x` at r4, post-incremented;
/// the scale in s11). Returns the output pointer after the last value stored.
///
/// # Safety
/// As at the call in [`run`].
#[cfg(all(target_arch = "arm", target_abi = "eabihf", target_feature = "dsp"))]
unsafe fn identity(
    e: *const f32,
    mut out: *mut u8,
    table: *const f32,
    c: &Consts,
    x: *const u8,
    n: usize,
    wide: bool,
) -> *mut u8 {
    macro_rules! identity_asm {
        ($bits:literal, $load:literal, $store:literal) => {
            // Registers: as in `film`.
            core::arch::asm!(
                "vpush {{s0-s12}}",
                "vldmia r11, {{s8-s11}}",
                "1:",
                mish!(),
                $load,
                "vmov s5, r11",
                "vcvt.f32.s32 s5, s5",
                "vmul.f32 s5, s5, s11",
                "vadd.f32 s3, s3, s5",
                quantize_store!($bits, $store),
                "subs r3, r3, #1",
                "bne 1b",
                "9:",
                "vpop {{s0-s12}}",
                inout("r0") e => _,
                inout("r1") out,
                in("r2") table,
                inout("r3") n => _,
                inout("r4") x => _,
                in("r10") MishTable::LEN - 2,
                inout("r11") c as *const Consts => _,
                out("r12") _,
            )
        };
    }
    if wide {
        identity_asm!("16", "ldrsh r11, [r4], #2", "strh r11, [r1], #2");
    } else {
        identity_asm!("8", "ldrsb r11, [r4], #1", "strb r11, [r1], #1");
    }
    out
}

/// The loop's quantisation in Rust, for the test below: `trunc(2x')` saturating (NaN to 0),
/// `(t − ¬(t >> 31)) >> 1` with a saturating subtraction, clamped to `[−MAX − 1, MAX]`,
/// negated, clamped to `[−MAX − 1, MAX]` again; `x' = v · (−inv)`.
#[cfg(test)]
fn round_by_halves<A: Activation>(v: f32, inv_scale: f32) -> A {
    let x = v * -inv_scale;
    let t = (2.0 * x as f64) as i32;
    let r = t.saturating_sub(!(t >> 31)) >> 1;
    let ssat = |v: i32| v.clamp(-A::MAX - 1, A::MAX);
    A::saturate(ssat(-ssat(r)) as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check<A: Activation + PartialEq>(v: f32, inv: f32) {
        assert_eq!(round_by_halves::<A>(v, inv), quantize::<A>(v, inv), "{v:e} · {inv:e}");
    }

    /// Every 13th f32 bit pattern of magnitude below 2^17 (beyond ±MAX of int16), the first
    /// ties, huge values, the specials; both widths and several scales.
    #[test]
    fn quantisation_by_halves_equals_quantize() {
        let specials = [0.0, -0.0, f32::INFINITY, f32::NEG_INFINITY, f32::NAN, f32::MAX, f32::MIN, 1e30, -1e30];
        let near = (0u32..0x4800_0000).step_by(13).chain(0x3f00_0000..0x3f00_1000).map(f32::from_bits);
        for v in near.chain(specials) {
            for x in [v, -v] {
                for inv in [1.0, 0.37, 3.0e4] {
                    check::<i8>(x, inv);
                    check::<i16>(x, inv);
                }
            }
        }
    }
}
