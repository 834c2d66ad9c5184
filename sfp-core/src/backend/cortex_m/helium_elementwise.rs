//! The quantised residual block's element-wise passes on Helium (MVE with floating point,
//! Cortex-M55): table Mish, then the FiLM affine or the residual, then quantisation, four
//! values per instruction — the same f32 operations in the same order as the scalar
//! definitions (`MishTable::eval`, `quant::quantize`, the `Kernels` defaults), so the same
//! integers.
//!
//! Per vector of four: `t = (u − LOW) · PER_UNIT`, `i = t as u32` (`vcvt`, truncating and
//! saturating as Rust's `as` does); a vector with any index outside `[1, LEN − 2]` (the
//! table's ends, NaN) stops the loop, and that vector goes through the scalar `eval`. Then
//! two gathers (`vldrw.u32 [table, i, uxtw #2]`), the interpolation, the affine, `x = v · inv`,
//! `x + copysign(0.5 − ε/4, x)`, `vcvt` to `i32` (truncating, saturating, NaN to 0) and a
//! clamp to `[−MAX, MAX]` — `A::saturate` of the scalar path.
//!
//! Subnormals: MVE floating-point instructions flush subnormal inputs and results to zero
//! (the "standard" FPSCR behaviour, which QEMU models), where the scalar FPU keeps them. That
//! changes no output integer, given what is checked: every non-zero Mish table entry is at
//! least 2^−60 in magnitude (`source::LoadChecks`; the exporter's are above 10^−6), and every
//! scale and FiLM coefficient the vector path sees is 0 or in `[2^−60, 2^60]` in magnitude
//! (checked per call, and per row; otherwise the scalar path runs). Then `t`, `frac`, the
//! table entries, their difference and its product with `frac`, the interpolated Mish (0 or
//! above 2^−106: a multiple of 2^−83 · 2^−23), `x·scale` and `inv_scale` are never subnormal.
//! What can be: a residual input `r`, a product `s·m`, or a sum that cancels. A flushed value
//! `δ < 2^−126` changes the f32 sum it feeds only where that sum is below `2^−126 · 2^24 =
//! 2^−102` in magnitude (elsewhere δ is below half its ulp), and such a sum times
//! `inv_scale ≤ 2^60` is below 2^−42: it quantises to 0 with or without the flush (FTZ keeps
//! the sign, so `copysign` agrees too). A flushed `x = v·inv_scale` is below ½ already.
//!
//! Outside `--cfg sfp_helium` builds for Arm these passes are the scalar definitions.

use crate::quant::{quantize, Activation, MishTable};

/// f32 lanes of an MVE vector.
pub(super) const LANES: usize = 4;

/// Whether `v` keeps every MVE intermediate out of the range where flushing subnormals could
/// change an output (see the module docs): 0, or a magnitude in `[2^−60, 2^60]`.
#[cfg(all(target_arch = "arm", sfp_helium))]
#[inline(always)]
fn tame(v: f32) -> bool {
    const LO: f32 = 8.673_617e-19; // 2^-60
    const HI: f32 = 1.152_921_5e18; // 2^60
    v == 0.0 || (LO..=HI).contains(&v.abs())
}

/// [`tame`] of every value, four per step on MVE: on the bits with the sign shifted out (`m`,
/// the exponent in the top eight bits), a value is tame where `m − (67 << 24)` is at most
/// `120 << 24` unsigned (`2^−60 ≤ |v| ≤ 2^60`: biased exponents 67 to 187, and 187 only with
/// a zero fraction) or `m` is 0 (±0); `vpt` takes the first test, the predicated `vcmp` ANDs
/// in the second, so P0 holds the lanes that are neither. The last `len mod 4` by [`tame`].
#[cfg(all(target_arch = "arm", sfp_helium))]
fn all_tame(values: &[f32]) -> bool {
    let n = values.len() / LANES;
    let mut bad = 0u32;
    if n > 0 {
        // SAFETY: reads `4n ≤ values.len()` floats of `values`, word aligned (an `&[f32]`) as
        // `vldrw` needs. It writes only its operands, `lr` (the loop counter), q0–q2 (d0–d5)
        // and the predicate, which the AAPCS does not preserve. No stack, no memory written.
        unsafe {
            core::arch::asm!(
                "dls lr, {n}",
                "2:",
                "vldrw.u32 q0, [{p}], #16",
                "vshl.i32 q1, q0, #1",
                "vsub.i32 q2, q1, {low}",
                "vpt.u32 hi, q2, {span}",
                "vcmpt.i32 ne, q1, {zero}",
                "vmrs {t}, p0",
                "orrs {bad}, {t}",
                "le lr, 2b",
                n = in(reg) n,
                p = inout(reg) values.as_ptr() => _,
                low = in(reg) 67u32 << 24,
                span = in(reg) 120u32 << 24,
                zero = in(reg) 0u32,
                t = out(reg) _,
                bad = inout(reg) bad,
                out("lr") _,
                out("d0") _, out("d1") _, out("d2") _, out("d3") _, out("d4") _, out("d5") _,
                options(nostack, readonly),
            );
        }
    }
    bad == 0 && values[LANES * n..].iter().all(|&v| tame(v))
}

/// Whether a convolution's output stage may run on MVE: every row's `dequant` and `bias`
/// tame. Then for a sum `acc` that fits 32 bits, `acc as f32 · d + b` has no subnormal
/// anywhere: the conversion is exact or a normal rounding, `acc · d` is 0 or at least 2^−60
/// (`|acc| ≥ 1`) and below 2^91, and the sum of two such values is a multiple of
/// 2^−60 · 2^−23, so 0 or normal. MVE's flushing changes nothing; its `vcvt`, `vmul` and `vadd`
/// round to nearest as the scalar FPU does, so [`dequantize4`] is `quant::dequantize` bit for
/// bit.
#[inline(always)]
pub(super) fn dequant_ok(dequant: &[f32], bias: &[f32]) -> bool {
    #[cfg(all(target_arch = "arm", sfp_helium))]
    return all_tame(dequant) && all_tame(bias);
    #[cfg(not(all(target_arch = "arm", sfp_helium)))]
    {
        // The portable twin computes the scalar definition: any coefficient will do.
        let _ = (dequant, bias);
        true
    }
}

/// `out[q] = acc[q] as f32 · d + b` for a tile of four sums, one vector (two `vmov` in,
/// `vcvt`, `vmul` and `vadd` by scalars, `vstrw`): `quant::dequantize` of each, for `d`, `b` that
/// [`dequant_ok`] passed.
#[inline(always)]
pub(super) fn dequantize4(acc: [i32; LANES], (d, b): (f32, f32), out: &mut [f32; LANES]) {
    #[cfg(all(target_arch = "arm", sfp_helium))]
    // SAFETY: one `vstrw.32` of four floats to `out`, a `&mut [f32; 4]` (word aligned, as
    // the store needs); the block writes q0 (d0, d1) besides, and reads only its operands.
    unsafe {
        core::arch::asm!(
            // The FPU's doubleword moves (lanes 0, 1 are d0; 2, 3 are d1), not MVE's two-lane
            // `vmov q0[2], q0[0], …`, whose operand order LLVM's assembler and QEMU 7.2 read
            // the opposite way round.
            "vmov d0, {a0}, {a1}",
            "vmov d1, {a2}, {a3}",
            "vcvt.f32.s32 q0, q0",
            "vmul.f32 q0, q0, {d}",
            "vadd.f32 q0, q0, {b}",
            "vstrw.32 q0, [{out}]",
            a0 = in(reg) acc[0],
            a1 = in(reg) acc[1],
            a2 = in(reg) acc[2],
            a3 = in(reg) acc[3],
            d = in(reg) d.to_bits(),
            b = in(reg) b.to_bits(),
            out = in(reg) out.as_mut_ptr(),
            out("d0") _,
            out("d1") _,
            options(nostack),
        );
    }
    #[cfg(not(all(target_arch = "arm", sfp_helium)))]
    for (v, &a) in out.iter_mut().zip(&acc) {
        *v = crate::quant::dequantize(a as i64, d, b);
    }
}

/// `out[r] = acc[r] as f32 · d[r] · scale + b[r]` for four FiLM projection rows, one
/// vector (`vcvt`, `vmul` by the four `d`, `vmul` by `scale`, `vadd` of the four `b`):
/// `quant::film_dequantize` of each, bit for bit, for `d`, `b` and `scale` that
/// [`dequant_ok`] passed. As in [`dequantize4`], `acc · d` is 0 or a normal in `[2^−60,
/// 2^91]`; times a tame `scale` it is 0, normal (at least 2^−120) or infinite; and its sum
/// with a tame `b` is 0, normal or not finite: if both terms are non-zero and the sum is
/// below half the larger, they are within a factor of three of each other, so both at least
/// 2^−62 and multiples of 2^−85, and so is the sum. Nothing is subnormal, so MVE's flushing
/// changes nothing.
#[inline(always)]
pub(super) fn film4(acc: [i32; LANES], (d, b): (&[f32; LANES], &[f32; LANES]), scale: f32, out: &mut [f32; LANES]) {
    #[cfg(all(target_arch = "arm", sfp_helium))]
    // SAFETY: two `vldrw.32` of four floats from `d` and `b` and one `vstrw.32` of four to
    // `out`, each a `[f32; 4]` (word aligned, as the loads and the store need); the block
    // writes q0, q1 (d0–d3) besides, and reads only its operands.
    unsafe {
        core::arch::asm!(
            // The FPU's doubleword moves, as in `dequantize4`.
            "vmov d0, {a0}, {a1}",
            "vmov d1, {a2}, {a3}",
            "vcvt.f32.s32 q0, q0",
            "vldrw.u32 q1, [{d}]",
            "vmul.f32 q0, q0, q1",
            "vmul.f32 q0, q0, {scale}",
            "vldrw.u32 q1, [{b}]",
            "vadd.f32 q0, q0, q1",
            "vstrw.32 q0, [{out}]",
            a0 = in(reg) acc[0],
            a1 = in(reg) acc[1],
            a2 = in(reg) acc[2],
            a3 = in(reg) acc[3],
            d = in(reg) d.as_ptr(),
            b = in(reg) b.as_ptr(),
            scale = in(reg) scale.to_bits(),
            out = in(reg) out.as_mut_ptr(),
            out("d0") _, out("d1") _, out("d2") _, out("d3") _,
            options(nostack),
        );
    }
    #[cfg(not(all(target_arch = "arm", sfp_helium)))]
    for (((v, &a), &d), &b) in out.iter_mut().zip(&acc).zip(d).zip(b) {
        *v = crate::quant::film_dequantize(a as i64, d, scale, b);
    }
}

/// What a pass adds to the table Mish before quantising.
#[derive(Clone, Copy)]
pub(super) enum Term<'a, A> {
    /// `s · mish + b` (one FiLM row).
    Film(f32, f32),
    /// `s[i / 4] · mish + b[i / 4]`: FiLM over rows of four values (one vector each).
    FilmRows4(&'a [f32], &'a [f32]),
    /// `mish + r[i]` (the residual convolution's f32 outputs).
    Residual(&'a [f32]),
    /// `mish + x[i] · scale` (the identity residual, dequantised).
    Identity(&'a [A], f32),
}

impl<A: Activation> Term<'_, A> {
    /// How many values the term has (any number for FiLM's two coefficients).
    fn len(&self) -> usize {
        match self {
            Term::Film(..) => usize::MAX,
            Term::FilmRows4(s, b) => LANES * s.len().min(b.len()),
            Term::Residual(r) => r.len(),
            Term::Identity(x, _) => x.len(),
        }
    }

    /// The scalar definition of output `i` for the Mish value `m`.
    #[inline(always)]
    fn scalar(&self, m: f32, i: usize, inv_scale: f32) -> A {
        match *self {
            Term::Film(s, b) => quantize(s * m + b, inv_scale),
            Term::FilmRows4(s, b) => quantize(s[i / LANES] * m + b[i / LANES], inv_scale),
            Term::Residual(r) => quantize(m + r[i], inv_scale),
            Term::Identity(x, scale) => quantize(m + x[i].widen() as f32 * scale, inv_scale),
        }
    }
}

/// `out[i] = quantize(term(mish(e[i])), inv_scale)` for every `i` below the shortest of
/// `out`, `e` and the term's slice (as the `Kernels` defaults zip them).
pub(super) fn pass<A: Activation>(mish: &MishTable<'_>, e: &[f32], term: Term<'_, A>, inv_scale: f32, out: &mut [A]) {
    let n = out.len().min(e.len()).min(term.len());
    #[allow(unused_mut)]
    let mut i = 0;
    #[cfg(all(target_arch = "arm", sfp_helium))]
    if vector_ok(&term, inv_scale) {
        while i + LANES <= n {
            i += LANES * vectors(mish, &e[i..n], term, i, inv_scale, &mut out[i..n]);
            if i + LANES <= n {
                // A lane outside the interpolation fast path: this vector the scalar way.
                for j in i..i + LANES {
                    out[j] = term.scalar(mish.eval(e[j]), j, inv_scale);
                }
                i += LANES;
            }
        }
    }
    for j in i..n {
        out[j] = term.scalar(mish.eval(e[j]), j, inv_scale);
    }
}

/// Whether the vector loop may run: tame scales and coefficients (see the module docs).
#[cfg(all(target_arch = "arm", sfp_helium))]
fn vector_ok<A: Activation>(term: &Term<'_, A>, inv_scale: f32) -> bool {
    tame(inv_scale)
        && match *term {
            Term::Film(s, b) => tame(s) && tame(b),
            Term::FilmRows4(s, b) => all_tame(s) && all_tame(b),
            Term::Residual(_) => true,
            Term::Identity(_, scale) => tame(scale),
        }
}

/// The MVE loop from value `at` of the pass over whole vectors of `e` (`e`, `out` start at
/// `at`), until the first vector whose table indices leave `[1, LEN − 2]`; returns how many
/// vectors it stored.
#[cfg(all(target_arch = "arm", sfp_helium))]
fn vectors<A: Activation>(
    mish: &MishTable<'_>,
    e: &[f32],
    term: Term<'_, A>,
    at: usize,
    inv_scale: f32,
    out: &mut [A],
) -> usize {
    let n = e.len().min(out.len()) / LANES;
    if n == 0 {
        return 0;
    }
    let table = mish.values().as_ptr();
    // Constants of the loop, as f32 bits or integers in core registers.
    let consts = Consts {
        low: MishTable::LOW.to_bits(),
        per_unit: MishTable::PER_UNIT.to_bits(),
        limit: (MishTable::LEN - 2) as u32,
        inv: inv_scale.to_bits(),
        half: (0.5f32 - 0.25 * f32::EPSILON).to_bits(),
        max: A::MAX as u32,
        vectors: n as u32,
    };
    let wide = core::mem::size_of::<A>() == 2;
    let out_ptr = out.as_mut_ptr() as *mut u8;
    // SAFETY (for each call): the loop reads `4n` floats of `e` and, for the residual terms,
    // `4n` values of their slice from `at` (`pass` stops at the shortest of the three, so
    // `at + 4n` is inside each), writes `4n` activations of `out`, and gathers table entries `i` and `i + 1` only
    // for indices it has checked to be in `[1, LEN − 2]` (the table holds `LEN` floats).
    let stored = unsafe {
        match term {
            Term::Film(s, b) => film(e.as_ptr(), out_ptr, table, &consts, (s.to_bits(), b.to_bits()), wide),
            Term::FilmRows4(s, b) => {
                let row = at / LANES;
                film_rows4(e.as_ptr(), out_ptr, table, &consts, (s[row..].as_ptr(), b[row..].as_ptr()), wide)
            }
            Term::Residual(r) => residual(e.as_ptr(), out_ptr, table, &consts, r[at..].as_ptr(), wide),
            Term::Identity(x, scale) => {
                identity(e.as_ptr(), out_ptr, table, &consts, (x[at..].as_ptr() as *const u8, scale.to_bits()), wide)
            }
        }
    };
    (stored as usize - out_ptr as usize) / (core::mem::size_of::<A>() * LANES)
}

/// The loop's constants, read by the assembly from memory at its start (in this order).
#[cfg(all(target_arch = "arm", sfp_helium))]
#[repr(C)]
struct Consts {
    low: u32,
    per_unit: u32,
    limit: u32,
    inv: u32,
    half: u32,
    max: u32,
    vectors: u32,
}

/// One pass's loop over `c.vectors` vectors: per vector the table Mish, the term's
/// instructions (`$term`: q2 holds the Mish, r4/r12 the term's operands; the result in q2),
/// quantisation and the store (`$store`). Registers: r0 the constants, then scratch; r1 `e`,
/// r2 `out`, r3/r11 the table and the table one entry on; r5, r8–r10 `LOW`, `PER_UNIT`,
/// `LEN − 2`, `inv`; r6 (saved on the stack: LLVM's base pointer cannot be an operand) 1;
/// lr the loop count; q4–q7 −MAX, the sign mask, ½ − ε/4, MAX. A vector with an index
/// outside `[1, LEN − 2]` branches out before storing. Evaluates to the output pointer after
/// the last vector stored.
#[cfg(all(target_arch = "arm", sfp_helium))]
macro_rules! pass_loop {
    ($c:expr, $e:expr, $out:expr, $table:expr, $t:expr, [$($term:literal),*], $store:literal) => {{
        let out_end: *mut u8;
        core::arch::asm!(
            "push {{r6, r7}}",
            "ldm r0, {{r5, r8, r9, r10}}",
            "ldr lr, [r0, #16]",
            "vdup.32 q6, lr",
            "ldr lr, [r0, #20]",
            "vdup.32 q7, lr",
            "vneg.s32 q4, q7",
            "vmov.i32 q5, #0x80000000",
            "movs r6, #1",
            "add.w r11, r3, #4",
            "ldr lr, [r0, #24]",
            "dls lr, lr",
            "2:",
            "vldrw.u32 q0, [r1], #16",
            "vsub.f32 q0, q0, r5",
            "vmul.f32 q0, q0, r8",
            "vcvt.u32.f32 q1, q0",
            // Indices 1 ..= LEN − 2: (i − 1) unsigned below LEN − 2.
            "vsub.i32 q2, q1, r6",
            "vcmp.u32 cs, q2, r9",
            "vmrs r0, p0",
            "cbnz r0, 3f",
            "vcvt.f32.u32 q2, q1",
            "vsub.f32 q0, q0, q2",
            "vldrw.u32 q2, [r3, q1, uxtw #2]",
            "vldrw.u32 q3, [r11, q1, uxtw #2]",
            "vsub.f32 q3, q3, q2",
            "vmul.f32 q3, q0, q3",
            "vadd.f32 q2, q2, q3",
            $($term,)*
            "vmul.f32 q2, q2, r10",
            "vand q3, q2, q5",
            "vorr q3, q3, q6",
            "vadd.f32 q2, q2, q3",
            "vcvt.s32.f32 q2, q2",
            "vmin.s32 q2, q2, q7",
            "vmax.s32 q2, q2, q4",
            $store,
            "le lr, 2b",
            "3:",
            "pop {{r6, r7}}",
            inout("r0") $c as *const Consts => _,
            inout("r1") $e => _,
            inout("r2") $out => out_end,
            in("r3") $table,
            inout("r4") $t.0 => _,
            out("r5") _,
            out("r8") _,
            out("r9") _,
            out("r10") _,
            out("r11") _,
            inout("r12") $t.1 => _,
            out("lr") _,
            out("d0") _, out("d1") _, out("d2") _, out("d3") _,
            out("d4") _, out("d5") _, out("d6") _, out("d7") _,
            out("d8") _, out("d9") _, out("d10") _, out("d11") _,
            out("d12") _, out("d13") _, out("d14") _, out("d15") _,
        );
        out_end
    }};
}

/// The FiLM pass over `c.vectors` vectors of one row: `s · mish + b`.
///
/// # Safety
/// `e` holds `4·vectors` floats, `out` room for `4·vectors` activations (`wide`: i16, else
/// i8), `table` `MishTable::LEN` floats.
#[cfg(all(target_arch = "arm", sfp_helium))]
unsafe fn film(e: *const f32, out: *mut u8, table: *const f32, c: &Consts, (s, b): (u32, u32), wide: bool) -> *mut u8 {
    let term = (s, b);
    // SAFETY: the caller's contract; the block writes only its operands and clobbers, and
    // leaves the stack and r6/r7 as it found them.
    unsafe {
        if wide {
            pass_loop!(c, e, out, table, term, ["vmul.f32 q2, q2, r4", "vadd.f32 q2, q2, r12"], "vstrh.32 q2, [r2], #8")
        } else {
            pass_loop!(c, e, out, table, term, ["vmul.f32 q2, q2, r4", "vadd.f32 q2, q2, r12"], "vstrb.32 q2, [r2], #4")
        }
    }
}

/// The FiLM pass over `c.vectors` rows of four values, one vector each: `s[k] · mish + b[k]`
/// for vector `k`.
///
/// # Safety
/// As [`film`], and `s`, `b` hold `vectors` floats each.
#[cfg(all(target_arch = "arm", sfp_helium))]
unsafe fn film_rows4(
    e: *const f32,
    out: *mut u8,
    table: *const f32,
    c: &Consts,
    (s, b): (*const f32, *const f32),
    wide: bool,
) -> *mut u8 {
    let term = (s, b);
    // SAFETY: as in `film`.
    unsafe {
        if wide {
            pass_loop!(
                c,
                e,
                out,
                table,
                term,
                ["ldr r0, [r4], #4", "vmul.f32 q2, q2, r0", "ldr r0, [r12], #4", "vadd.f32 q2, q2, r0"],
                "vstrh.32 q2, [r2], #8"
            )
        } else {
            pass_loop!(
                c,
                e,
                out,
                table,
                term,
                ["ldr r0, [r4], #4", "vmul.f32 q2, q2, r0", "ldr r0, [r12], #4", "vadd.f32 q2, q2, r0"],
                "vstrb.32 q2, [r2], #4"
            )
        }
    }
}

/// The residual-convolution pass over `c.vectors` vectors: `mish + r`.
///
/// # Safety
/// As [`film`], and `r` holds `4·vectors` floats.
#[cfg(all(target_arch = "arm", sfp_helium))]
unsafe fn residual(e: *const f32, out: *mut u8, table: *const f32, c: &Consts, r: *const f32, wide: bool) -> *mut u8 {
    let term = (r, 0u32);
    // SAFETY: as in `film`.
    unsafe {
        if wide {
            pass_loop!(
                c,
                e,
                out,
                table,
                term,
                ["vldrw.u32 q3, [r4], #16", "vadd.f32 q2, q2, q3"],
                "vstrh.32 q2, [r2], #8"
            )
        } else {
            pass_loop!(
                c,
                e,
                out,
                table,
                term,
                ["vldrw.u32 q3, [r4], #16", "vadd.f32 q2, q2, q3"],
                "vstrb.32 q2, [r2], #4"
            )
        }
    }
}

/// The identity pass over `c.vectors` vectors: `mish + x · scale`, `x` the block's input
/// activations (`wide`: i16, else i8).
///
/// # Safety
/// As [`film`], and `x` holds `4·vectors` activations.
#[cfg(all(target_arch = "arm", sfp_helium))]
unsafe fn identity(
    e: *const f32,
    out: *mut u8,
    table: *const f32,
    c: &Consts,
    (x, scale): (*const u8, u32),
    wide: bool,
) -> *mut u8 {
    let term = (x, scale);
    // SAFETY: as in `film`.
    unsafe {
        if wide {
            pass_loop!(
                c,
                e,
                out,
                table,
                term,
                ["vldrh.s32 q3, [r4], #8", "vcvt.f32.s32 q3, q3", "vmul.f32 q3, q3, r12", "vadd.f32 q2, q2, q3"],
                "vstrh.32 q2, [r2], #8"
            )
        } else {
            pass_loop!(
                c,
                e,
                out,
                table,
                term,
                ["vldrb.s32 q3, [r4], #4", "vcvt.f32.s32 q3, q3", "vmul.f32 q3, q3, r12", "vadd.f32 q2, q2, q3"],
                "vstrb.32 q2, [r2], #4"
            )
        }
    }
}
