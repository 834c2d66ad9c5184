//! Integer kernels for Cortex-M cores with the DSP extension (Cortex-M4, M7, M33, M55):
//! dual 16-bit multiply-accumulates, `smlad`, two MACs per instruction.
//!
//! Layout, chosen so one 32-bit load feeds two MACs with no repacking:
//! - Weights stay in the blob's PyTorch order (`[cout, cin·k]`, int8). One `ldr` fetches four
//!   taps `w0 w1 w2 w3`; `sxtb16` and `sxtb16 …, ror #8` sign-extend them into the halfword
//!   pairs `(w0, w2)` and `(w1, w3)`.
//! - The column buffer (the input unrolled for a tile of four output positions, `im2col`)
//!   holds each position's taps as 16-bit values in the matching order: per group of four taps
//!   `x0 x2 x1 x3`, so `ldrd` fetches the pairs `(x0, x2), (x1, x3)` for the two `smlad`s. The
//!   permutation costs nothing: the unrolling writes every value once anyway. Taps past the
//!   last whole group (`cin·k mod 4`) follow, position by position, in plain order.
//! - The inner loop, per group and output channel: two unpacks of the weight word, two `ldm` of
//!   the tile's four column words each and eight `smlad`, sixteen MACs over the tile's four
//!   positions; the weight words come two per `ldm` where the row is word-aligned, eight groups
//!   per pass (102 instructions per 128 MACs).
//!
//! Exactness: products are at most `128 · 32767` in magnitude (activations saturate at
//! ±[`Activation::MAX`](crate::quant::Activation)), so an `i32` accumulator is exact for
//! [`RUN_GROUPS`] groups; runs are widened into `i64` between them, and the tail taps are added
//! in `i64`. Every output therefore equals the scalar reference's, bit for bit
//! (`tests/tests/backends.rs`, the property tests below, and the firmware golden runs).
//!
//! On other targets the same layouts and loops run with the `smlad` loop written in Rust (the
//! portable twin), so the host tests check everything but the inline assembly, which the
//! firmware golden runs in QEMU check bit for bit.

use super::fpu_elementwise::{self, Term};
use super::requant_tiles::{requantize_sum, RequantTiles};
use crate::backend::portable::phase_taps;
use crate::backend::{Conv1dShape, Conv2dShape};
use crate::backend::{ConvScratch, Kernels, Portable};
use crate::quant::{self, Activation, MishTable};

/// Cortex-M DSP kernels (the f32 kernels are [`Portable`]'s).
#[derive(Clone, Copy, Debug, Default)]
pub struct CortexMDsp;

/// Output positions per tile.
const TILE: usize = 4;
/// Taps per `smlad` group.
const GROUP: usize = 4;
/// Column values of one group of one tile.
const GROUP_VALUES: usize = GROUP * TILE;
/// Groups an `i32` accumulator holds exactly: `127 · 4 · 128 · 32767 < 2^31`.
const RUN_GROUPS: usize = 127;

/// Scratch of these kernels for one convolution (the same as the portable kernels': one
/// tile's columns, or a transposed phase's).
pub(crate) fn scratch(s: &Conv1dShape, len: usize, transposed: bool) -> ConvScratch {
    if transposed {
        let (columns, gathered_bytes) = crate::backend::portable::conv_transpose1d_fast_scratch_len(s, len);
        ConvScratch { f32_words: 0, columns, gathered_bytes }
    } else {
        ConvScratch { f32_words: 0, columns: s.cin * s.kernel * TILE, gathered_bytes: 0 }
    }
}

/// Scratch (16-bit elements) of [`conv2d_tiles`] for one encoder convolution: one tile's
/// columns, then room for the weight rows copied to 4-byte strides (where a row's taps are
/// not a multiple of 4, or the weights are not word-aligned).
pub(crate) fn conv2d_scratch(s: &crate::backend::Conv2dShape) -> usize {
    let taps = s.cin * s.kernel * s.kernel;
    TILE * taps + (s.cout * taps.next_multiple_of(GROUP)).div_ceil(2)
}

/// Where tap `t` of tile position `q` goes in a tile's columns of `taps` taps: the layout's
/// definition, which the fast [`tap_slot`] + stride arithmetic is tested against.
#[cfg(test)]
fn column_index(t: usize, q: usize, taps: usize) -> usize {
    let groups = taps / GROUP;
    let (g, r) = (t / GROUP, t % GROUP);
    if g < groups {
        // x0 x2 x1 x3 within the group.
        g * GROUP_VALUES + q * GROUP + [0, 2, 1, 3][r]
    } else {
        groups * GROUP_VALUES + q * (taps % GROUP) + r
    }
}

/// `Σ_t w[t] · cols(t, q)` for the tile's four positions, exactly, from a row of `taps`
/// weights and a tile's columns laid out by `column_index`. Not inlined: in its own frame the
/// loop keeps its accumulators in registers instead of spilling them around the caller's.
#[inline(never)]
fn tile_row(w: &[i8], cols: &[i16], taps: usize) -> [i64; TILE] {
    let groups = taps / GROUP;
    let aligned = word_aligned(w);
    if taps <= MAX_RUN_TAPS {
        // Every convolution of the default policy: one run.
        return one_run_row(w, cols, taps, aligned).map(i64::from);
    }
    let mut total = [0i64; TILE];
    let mut g = 0;
    while g < groups {
        let n = RUN_GROUPS.min(groups - g);
        // A run starts a multiple of 4·RUN_GROUPS bytes into the row: aligned as the row is.
        let acc = group_loop(&w[g * GROUP..], &cols[g * GROUP_VALUES..], n, aligned);
        for (t, a) in total.iter_mut().zip(acc) {
            *t += a as i64;
        }
        g += n;
    }
    let rem = taps % GROUP;
    if rem > 0 {
        let tail = &cols[groups * GROUP_VALUES..groups * GROUP_VALUES + TILE * rem];
        for (r, &wv) in w[groups * GROUP..taps].iter().enumerate() {
            for (q, t) in total.iter_mut().enumerate() {
                *t += wv as i64 * tail[q * rem + r] as i64;
            }
        }
    }
    total
}

/// Whether `w` starts on a 4-byte boundary, as the `smlad` loop's paired weight loads need.
#[inline(always)]
fn word_aligned(w: &[i8]) -> bool {
    w.as_ptr() as usize % 4 == 0
}

/// Most taps of a row that one `i32` run holds exactly, tail included: `511 · 128 · 32767 <
/// 2^31`.
const MAX_RUN_TAPS: usize = GROUP * RUN_GROUPS + GROUP - 1;

/// [`tile_row`] of a row of at most [`MAX_RUN_TAPS`] taps, in `i32`: the `smlad` loop over
/// the whole groups, then the tail taps (`taps mod 4`, the first convolution's and the 1×1
/// residual convolutions' of narrow inputs) multiplied in. Zeros where a slice is shorter.
#[inline(always)]
fn one_run_row(w: &[i8], cols: &[i16], taps: usize, aligned: bool) -> [i32; TILE] {
    let groups = taps / GROUP;
    let mut acc = group_loop(w, cols, groups, aligned);
    let (rem, at) = (taps % GROUP, groups * GROUP_VALUES);
    if let (true, Some(tail), Some(wt)) = (rem > 0, cols.get(at..at + TILE * rem), w.get(groups * GROUP..taps)) {
        for (r, &wv) in wt.iter().enumerate() {
            for (q, a) in acc.iter_mut().enumerate() {
                // Exact: the run's bound (MAX_RUN_TAPS) leaves room for the tail.
                *a = a.wrapping_add(wv as i32 * tail[q * rem + r] as i32);
            }
        }
    }
    acc
}

/// `conv1d_dequant` for one whole tile (outputs `p0 … p0 + 3` of every one of `channels`
/// output channels) of rows of `taps ≤ MAX_RUN_TAPS` weights: the `smlad` loop's four
/// accumulators go to the output stage in registers. Not inlined, for the same reason as
/// [`tile_row`].
#[inline(never)]
fn dequantize_tile(
    weight: &[i8],
    cols: &[i16],
    (taps, channels): (usize, usize),
    (dequant, bias): (&[f32], &[f32]),
    (out, out_len, p0): (&mut [f32], usize, usize),
) {
    // Every row starts on a word boundary if the first does and rows are whole groups.
    let aligned = word_aligned(weight) && taps % GROUP == 0;
    let rows = weight.chunks_exact(taps.max(1)).zip(dequant).zip(bias).take(channels);
    for (o, ((w, &d), &b)) in rows.enumerate() {
        let acc = one_run_row(w, cols, taps, aligned);
        let at = o * out_len + p0;
        if let Some(Ok(dst)) = out.get_mut(at..at + TILE).map(<&mut [f32; TILE]>::try_from) {
            *dst = acc.map(|a| quant::dequantize(a.into(), d, b));
        }
    }
}

/// The `smlad` loop over the first `n` whole groups (at most [`RUN_GROUPS`]) of `w` (`4n`
/// weights) and `cols` (`16n` column values); zeros if either is shorter. `aligned` says `w`
/// starts on a word boundary (the caller knows it once for all rows of a convolution): then the
/// weights come two words per `ldm`, otherwise a word per `ldr`, which may be unaligned.
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
#[inline(always)]
fn group_loop(w: &[i8], cols: &[i16], n: usize, aligned: bool) -> [i32; TILE] {
    let [mut a0, mut a1, mut a2, mut a3] = [0i32; TILE];
    if n == 0 || w.len() < n * GROUP || cols.len() < n * GROUP_VALUES {
        return [0; TILE];
    }
    // Eight groups per pass of the first loop where the weights are aligned, the rest one by one.
    let (passes, rest) = if aligned { (n / 8, n % 8) } else { (0, n) };
    // One group's eight smlad into r8-r11, with its weight pair in (lr, $w) (`sxtb16` of the
    // word, and of the word rotated by 8: (w0, w2) and (w1, w3)) and the four positions' column
    // pairs in two `ldm`s of four words (r2-r5, ascending, so word k of the tile's group lands
    // in register 2 + k).
    macro_rules! group {
        ($w:literal) => {
            concat! {
                "sxtb16 lr, ", $w, "\n",
                "sxtb16 ", $w, ", ", $w, ", ror #8\n",
                "ldm r1!, {{r2, r3, r4, r5}}\n",
                "smlad r8, lr, r2, r8\n",
                "smlad r8, ", $w, ", r3, r8\n",
                "smlad r9, lr, r4, r9\n",
                "smlad r9, ", $w, ", r5, r9\n",
                "ldm r1!, {{r2, r3, r4, r5}}\n",
                "smlad r10, lr, r2, r10\n",
                "smlad r10, ", $w, ", r3, r10\n",
                "smlad r11, lr, r4, r11\n",
                "smlad r11, ", $w, ", r5, r11\n",
            }
        };
    }
    // Two groups whose weight words come in one `ldm` (r7, r12).
    macro_rules! two_groups {
        () => {
            concat!("ldm r0!, {{r7, r12}}\n", group!("r7"), group!("r12"))
        };
    }
    // SAFETY: the loops read exactly `4n` bytes from `w` and `16n` halfwords (32n bytes) from
    // `cols`, both checked above to be in bounds; `cols` is 4-byte aligned (the workspace is
    // carved from f32 words, a tile's columns start on a multiple of `4·taps` halfwords and its
    // groups on multiples of 16), as `ldm` needs; the weights' `ldm` runs only where the caller has found `w` word-aligned
    // (`passes` is 0 otherwise), and their `ldr` may be unaligned, which ARMv7-M and ARMv8-M
    // allow. Registers: every one it writes is an operand, except r6 (LLVM's base pointer) and
    // r7 (its frame pointer), which cannot be operands: they hold the loop count and a weight
    // word, and are pushed first and popped last with `rest` (lr, read back from the stack for
    // the second loop), so the block leaves the stack, r6 and r7 as it found them.
    unsafe {
        core::arch::asm!(
            "push {{r6, r7, lr}}",
            "movs r6, r12",
            "beq 2f",
            "1:",
            two_groups!(),
            two_groups!(),
            two_groups!(),
            two_groups!(),
            "subs r6, r6, #1",
            "bne 1b",
            "2:",
            "ldr r6, [sp, #8]",
            "cbz r6, 4f",
            "3:",
            "ldr r12, [r0], #4",
            group!("r12"),
            "subs r6, r6, #1",
            "bne 3b",
            "4:",
            "pop {{r6, r7, lr}}",
            inout("r0") w.as_ptr() => _,
            inout("r1") cols.as_ptr() => _,
            out("r2") _,
            out("r3") _,
            out("r4") _,
            out("r5") _,
            inout("r8") a0,
            inout("r9") a1,
            inout("r10") a2,
            inout("r11") a3,
            inout("r12") passes => _,
            inout("lr") rest => _,
        );
    }
    [a0, a1, a2, a3]
}

/// The portable twin of the `smlad` loop: the same layout and pairing, in Rust.
#[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
#[inline(always)]
fn group_loop(w: &[i8], cols: &[i16], n: usize, _aligned: bool) -> [i32; TILE] {
    let mut acc = [0i32; TILE];
    if w.len() < n * GROUP || cols.len() < n * GROUP_VALUES {
        return acc;
    }
    for (wg, cg) in w.chunks_exact(GROUP).zip(cols.chunks_exact(GROUP_VALUES)).take(n) {
        // sxtb16 and sxtb16 ror 8: (w0, w2) and (w1, w3).
        let (wa, wb) = ([wg[0] as i32, wg[2] as i32], [wg[1] as i32, wg[3] as i32]);
        for (a, c) in acc.iter_mut().zip(cg.chunks_exact(GROUP)) {
            // smlad: a + lo·lo + hi·hi, on the pairs (x0, x2) and (x1, x3).
            *a = a.wrapping_add(wa[0] * c[0] as i32 + wa[1] * c[1] as i32);
            *a = a.wrapping_add(wb[0] * c[2] as i32 + wb[1] * c[3] as i32);
        }
    }
    acc
}

/// `Σ w[i]·x[i]` over whole groups with `x` already permuted (`x0 x2 x1 x3`), at most
/// [`RUN_GROUPS`] groups.
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
#[inline(always)]
fn dot_groups(w: &[i8], x: &[i16]) -> i32 {
    let n = w.len() / GROUP;
    let mut acc = 0i32;
    if n == 0 || x.len() < n * GROUP {
        return 0;
    }
    // SAFETY: reads exactly `4n` bytes of `w` and `4n` halfwords of `x`, checked in bounds
    // above; `x` is 4-byte aligned (the workspace is carved from f32 words); no stack or
    // memory is written.
    unsafe {
        core::arch::asm!(
            "2:",
            "ldr {w}, [{wp}], #4",
            "sxtb16 {wb}, {w}, ror #8",
            "sxtb16 {w}, {w}",
            "ldrd {c0}, {c1}, [{xp}], #8",
            "smlad {a}, {w}, {c0}, {a}",
            "smlad {a}, {wb}, {c1}, {a}",
            "subs {n}, {n}, #1",
            "bne 2b",
            wp = inout(reg) w.as_ptr() => _,
            xp = inout(reg) x.as_ptr() => _,
            n = inout(reg) n => _,
            w = out(reg) _,
            wb = out(reg) _,
            c0 = out(reg) _,
            c1 = out(reg) _,
            a = inout(reg) acc,
            options(nostack, readonly),
        );
    }
    acc
}

/// The portable twin of [`dot_groups`].
#[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
#[inline(always)]
fn dot_groups(w: &[i8], x: &[i16]) -> i32 {
    w.chunks_exact(GROUP).zip(x.chunks_exact(GROUP)).fold(0i32, |a, (wg, c)| {
        let a = a.wrapping_add(wg[0] as i32 * c[0] as i32 + wg[2] as i32 * c[1] as i32);
        a.wrapping_add(wg[1] as i32 * c[2] as i32 + wg[3] as i32 * c[3] as i32)
    })
}

/// [`dot_groups`] of two weight rows against the same `x`, sharing its loads: `(Σ w0·x,
/// Σ w1·x)` over the first `n` groups (at most [`RUN_GROUPS`]); zeros if a slice is shorter.
/// `aligned` says both rows start on a word boundary: then four groups per pass, each row's
/// four words in two `ldm`s and `x`'s in two, otherwise a group at a time with `ldr`.
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
#[inline(always)]
fn dot2_groups(w0: &[i8], w1: &[i8], x: &[i16], n: usize, aligned: bool) -> (i32, i32) {
    let (mut a0, mut a1) = (0i32, 0i32);
    if n == 0 || w0.len() < n * GROUP || w1.len() < n * GROUP || x.len() < n * GROUP {
        return (0, 0);
    }
    let (passes, rest) = if aligned { (n / 4, n % 4) } else { (0, n) };
    // A group of row $w's word in $r: unpacked to (w0, w2) in place and (w1, w3) in r11, two
    // smlad with the group's column pairs ($c0, $c1) into $a.
    macro_rules! row_group {
        ($r:literal, $a:literal, $c0:literal, $c1:literal) => {
            concat! {
                "sxtb16 r11, ", $r, ", ror #8\n",
                "sxtb16 ", $r, ", ", $r, "\n",
                "smlad ", $a, ", ", $r, ", ", $c0, ", ", $a, "\n",
                "smlad ", $a, ", r11, ", $c1, ", ", $a, "\n",
            }
        };
    }
    // Two groups of both rows: x's four words (r3, r4, r5, r8), then each row's two words
    // (r9, r10) into its accumulator (r12, lr).
    macro_rules! two_groups {
        () => {
            concat! {
                "ldm r2!, {{r3, r4, r5, r8}}\n",
                "ldm r0!, {{r9, r10}}\n",
                row_group!("r9", "r12", "r3", "r4"),
                row_group!("r10", "r12", "r5", "r8"),
                "ldm r1!, {{r9, r10}}\n",
                row_group!("r9", "lr", "r3", "r4"),
                row_group!("r10", "lr", "r5", "r8"),
            }
        };
    }
    // SAFETY: reads exactly `4n` bytes of each of `w0` and `w1` and `4n` halfwords of `x`,
    // checked in bounds above; `x` is 4-byte aligned (the workspace is carved from f32 words),
    // as `ldm` and `ldrd` need; the rows' `ldm` runs only where the caller has found them
    // word-aligned (`passes` is 0 otherwise); their `ldr` may be unaligned. Registers: every
    // one written is an operand, except r6 (LLVM's base pointer, which cannot be one), which
    // holds the loop count and is pushed first and popped last with `rest` (r10), so the
    // block leaves the stack and r6 as it found them. No memory is written.
    unsafe {
        core::arch::asm!(
            "push {{r6, r10}}",
            "movs r6, r9",
            "beq 2f",
            "1:",
            two_groups!(),
            two_groups!(),
            "subs r6, r6, #1",
            "bne 1b",
            "2:",
            "ldr r6, [sp, #4]",
            "cbz r6, 4f",
            "3:",
            "ldrd r3, r4, [r2], #8",
            "ldr r9, [r0], #4",
            row_group!("r9", "r12", "r3", "r4"),
            "ldr r9, [r1], #4",
            row_group!("r9", "lr", "r3", "r4"),
            "subs r6, r6, #1",
            "bne 3b",
            "4:",
            "pop {{r6, r10}}",
            inout("r0") w0.as_ptr() => _,
            inout("r1") w1.as_ptr() => _,
            inout("r2") x.as_ptr() => _,
            out("r3") _,
            out("r4") _,
            out("r5") _,
            out("r8") _,
            inout("r9") passes => _,
            inout("r10") rest => _,
            out("r11") _,
            inout("r12") a0,
            inout("lr") a1,
        );
    }
    (a0, a1)
}

/// The portable twin of [`dot2_groups`].
#[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
#[inline(always)]
fn dot2_groups(w0: &[i8], w1: &[i8], x: &[i16], n: usize, _aligned: bool) -> (i32, i32) {
    if w0.len() < n * GROUP || w1.len() < n * GROUP || x.len() < n * GROUP {
        return (0, 0);
    }
    (dot_groups(&w0[..n * GROUP], &x[..n * GROUP]), dot_groups(&w1[..n * GROUP], &x[..n * GROUP]))
}

/// Where tap `t`'s value for tile position 0 goes (the `column_index` layout); position `q`'s is
/// `q · GROUP` further for taps in whole groups, `q · rem` for the tail.
#[inline(always)]
fn tap_slot(t: usize, groups: usize) -> usize {
    const PERMUTED: [usize; GROUP] = [0, 2, 1, 3];
    let g = t / GROUP;
    if g < groups {
        g * GROUP_VALUES + PERMUTED[t % GROUP]
    } else {
        groups * GROUP_VALUES + (t - groups * GROUP)
    }
}

/// Writes a tile's columns (the `column_index` layout) for `cin` channels of `per_channel` taps
/// each (tap `i·per_channel + jj`): `source(jj)` says, for each of the tile's four positions,
/// where in a channel's row of `len` values tap `jj` reads, or `None` for a zero (padding, or a
/// position past the output). Each (tap, channel) is then four loads and four stores.
#[inline(always)]
fn fill_columns<A: Activation>(
    x: &[A],
    len: usize,
    cin: usize,
    per_channel: usize,
    cols: &mut [i16],
    source: impl Fn(usize) -> [Option<usize>; TILE],
) {
    let taps = cin * per_channel;
    let groups = taps / GROUP;
    let rem = taps % GROUP;
    if x.len() < cin * len || cols.len() < taps * TILE {
        return;
    }
    for jj in 0..per_channel {
        let src = source(jj);
        // Every offset a `source` gives lies inside a row (its contract; debug-checked).
        debug_assert!(src.iter().flatten().all(|&o| o < len));
        let mut t = jj;
        let mut row = 0;
        if let [Some(o0), Some(o1), Some(o2), Some(o3)] = src {
            for _ in 0..cin {
                let (slot, step) = (tap_slot(t, groups), if t < groups * GROUP { GROUP } else { rem });
                // SAFETY: `row = i·len` with `i < cin` and every offset below `len`, so each
                // load is inside `x` (`x.len() ≥ cin·len`, checked above); `slot + 3·step` is
                // tap `t`'s place for position 3 (`column_index`), below `taps·TILE ≤
                // cols.len()` (checked above).
                unsafe {
                    let v = [
                        x.get_unchecked(row + o0).widen() as i16,
                        x.get_unchecked(row + o1).widen() as i16,
                        x.get_unchecked(row + o2).widen() as i16,
                        x.get_unchecked(row + o3).widen() as i16,
                    ];
                    *cols.get_unchecked_mut(slot) = v[0];
                    *cols.get_unchecked_mut(slot + step) = v[1];
                    *cols.get_unchecked_mut(slot + 2 * step) = v[2];
                    *cols.get_unchecked_mut(slot + 3 * step) = v[3];
                }
                t += per_channel;
                row += len;
            }
        } else {
            for _ in 0..cin {
                let (slot, step) = (tap_slot(t, groups), if t < groups * GROUP { GROUP } else { rem });
                for (q, offset) in src.iter().enumerate() {
                    // SAFETY: as above, for the positions that read (`Some`); zeros elsewhere.
                    unsafe {
                        *cols.get_unchecked_mut(slot + q * step) = match offset {
                            Some(o) => x.get_unchecked(row + o).widen() as i16,
                            None => 0,
                        };
                    }
                }
                t += per_channel;
                row += len;
            }
        }
    }
}

/// Unrolls the input for output positions `p0 … p0 + 3` of a convolution into `cols`
/// (zero for taps in the padding or past the output).
#[inline(never)]
fn im2col<A: Activation>(s: &Conv1dShape, x: &[A], len: usize, out_len: usize, p0: usize, cols: &mut [i16]) {
    fill_columns(x, len, s.cin, s.kernel, cols, |j| {
        core::array::from_fn(|q| {
            let p = p0 + q;
            // Padded input position p·stride + j, inside the input?
            let at = (p * s.stride + j).checked_sub(s.padding).filter(|&a| a < len);
            at.filter(|_| p < out_len)
        })
    });
}

/// [`im2col`] for the UNet's own convolutions (`k 3, padding 1`, stride `S`: 1 in the residual
/// blocks, 2 in the downsampling; channels in fours) on a tile of four positions inside the
/// output: four channels' twelve taps are exactly three whole groups, so every column slot of
/// such a block is a constant offset, and each channel's `3S + 3` input values (`p0·S − 1 …
/// (p0 + 3)·S + 1`, zero where that is padding) are loaded once instead of once per tap.
/// `false` (nothing written) where the shape or the tile does not qualify.
#[inline(never)]
fn im2col_k3<A: Activation, const S: usize, const WINDOW: usize>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    p0: usize,
    cols: &mut [i16],
) -> bool {
    const CHANNELS: usize = 4;
    const BLOCK: usize = CHANNELS * 3 * TILE;
    // The window: inputs p0·S − 1 … (p0 + 3)·S + 1, `WINDOW` of them (a parameter of its own:
    // array lengths cannot be computed from `S`).
    let fits = s.kernel == 3 && s.stride == S && s.padding == 1 && s.cin % CHANNELS == 0 && WINDOW == 3 * S + 3;
    // Every window value but the first and last is inside the input.
    if !fits || (p0 + TILE - 1) * S >= len || x.len() < s.cin * len || cols.len() < s.cin * 3 * TILE {
        return false;
    }
    // The padding at either end: read an in-bounds value and mask it away.
    let (left, left_keep) = if p0 > 0 { (p0 * S - 1, -1i16) } else { (0, 0) };
    let last = (p0 + TILE - 1) * S + 1;
    let (right, right_keep) = if last < len { (last, -1i16) } else { (0, 0) };
    for (b, block) in cols.chunks_exact_mut(BLOCK).take(s.cin / CHANNELS).enumerate() {
        let Ok(block) = <&mut [i16; BLOCK]>::try_from(block) else { return false };
        for c in 0..CHANNELS {
            let row = (b * CHANNELS + c) * len;
            // SAFETY: `row + len ≤ cin·len ≤ x.len()` (checked above) and every offset read is
            // below `len`: `left` is `p0·S − 1` or 0, the inner ones run from `p0·S` to
            // `(p0 + 3)·S < len` (checked above), `right` is `last < len` or 0.
            let v: [i16; WINDOW] = core::array::from_fn(|k| unsafe {
                // `k` is a constant once unrolled: one load per window value.
                if k == 0 {
                    x.get_unchecked(row + left).widen() as i16 & left_keep
                } else if k + 1 < WINDOW {
                    x.get_unchecked(row + p0 * S + k - 1).widen() as i16
                } else {
                    x.get_unchecked(row + right).widen() as i16 & right_keep
                }
            });
            // Tap `jj` of channel `c` is the block's tap `3c + jj`; position `q` reads
            // `(p0 + q)·S + jj − 1`, which is `v[q·S + jj]`.
            for jj in 0..3 {
                let t = 3 * c + jj;
                let slot = (t / GROUP) * GROUP_VALUES + [0, 2, 1, 3][t % GROUP];
                for q in 0..TILE {
                    block[slot + q * GROUP] = v[q * S + jj];
                }
            }
        }
    }
    true
}

/// The columns of the tile at `p0`: the UNet's k3 shapes by [`im2col_k3`], any other by
/// [`im2col`].
#[inline(always)]
fn columns<A: Activation>(s: &Conv1dShape, x: &[A], len: usize, out_len: usize, p0: usize, cols: &mut [i16]) {
    if !im2col_k3::<A, 1, 6>(s, x, len, p0, cols) && !im2col_k3::<A, 2, 9>(s, x, len, p0, cols) {
        im2col(s, x, len, out_len, p0, cols);
    }
}

/// Unrolls a transposed convolution's input for one tile of one output phase: output
/// `m = 4·tile + q` of the phase reads tap `t` from input `base + m − t` (`base` is where the
/// phase's first tap lands), zero outside the input or past the phase's `outputs`.
#[inline(never)]
fn transposed_columns<A: Activation>(
    x: &[A],
    len: usize,
    cin: usize,
    (taps, base, outputs, tile): (usize, usize, usize, usize),
    cols: &mut [i16],
) {
    fill_columns(x, len, cin, taps, cols, |t| {
        core::array::from_fn(|q| {
            let m = tile * TILE + q;
            (base + m).checked_sub(t).filter(|&l| l < len && m < outputs)
        })
    });
}

/// One output channel's weights for one phase of a transposed convolution, in column order
/// (`i·taps + t`): `weight[i, o, j0 + t·stride]` of the `[cin, cout, k]` tensor.
#[inline(never)]
pub(super) fn gather(s: &Conv1dShape, weight: &[i8], o: usize, (j0, taps): (usize, usize), out: &mut [i8]) {
    let per_input = s.cout * s.kernel;
    if out.len() < s.cin * taps
        || weight.len() < s.cin * per_input
        || o >= s.cout
        || j0 + (taps.max(1) - 1) * s.stride >= s.kernel
    {
        return;
    }
    let mut from = o * s.kernel + j0;
    if taps == 2 {
        // The UNet's upsampling (k 4, stride 2): two taps per phase, unrolled.
        for pair in out.chunks_exact_mut(2).take(s.cin) {
            // SAFETY: as below, for t = 0 and 1.
            unsafe {
                pair[0] = *weight.get_unchecked(from);
                pair[1] = *weight.get_unchecked(from + s.stride);
            }
            from += per_input;
        }
        return;
    }
    for chunk in out.chunks_exact_mut(taps.max(1)).take(s.cin) {
        for (t, g) in chunk.iter_mut().enumerate() {
            // SAFETY: `from = i·cout·k + o·k + j0` with `i < cin`, `o < cout` and
            // `j0 + t·stride < k` (checked above), so the index is below `cin·cout·k ≤
            // weight.len()`.
            *g = unsafe { *weight.get_unchecked(from + t * s.stride) };
        }
        from += per_input;
    }
}

/// The convolution's loop: per tile of four output positions its columns once, then per
/// output channel `tile(o, p0, 1, sums, n)` with the sums of positions `p0 … p0 + 3`, the
/// first `n` of them outputs.
fn conv_tiles<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    cols: &mut [i16],
    mut tile: impl FnMut(usize, usize, usize, [i64; TILE], usize),
) {
    let out_len = s.conv_out_len(len);
    let taps = s.cin * s.kernel;
    let cols = &mut cols[..taps * TILE];
    for p0 in (0..out_len).step_by(TILE) {
        columns(s, x, len, out_len, p0, cols);
        let n = TILE.min(out_len - p0);
        for (o, w) in weight.chunks_exact(taps).enumerate().take(s.cout) {
            tile(o, p0, 1, tile_row(w, cols, taps), n);
        }
    }
}

/// The transposed convolution's loop, as the portable kernel's: per phase of the output (`p
/// mod stride`) its inputs unrolled for every tile of the phase once, each output channel's
/// weights for the taps that reach it gathered once (the upsampling reads them in place:
/// [`upsample_k4s2`]); per channel and tile `tile(o, first, stride, sums, n)` for the outputs
/// `first + q·stride`, the first `n` of them outputs.
fn transposed_tiles<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    (cols, gathered): (&mut [i16], &mut [i8]),
    mut tile: impl FnMut(usize, usize, usize, [i64; TILE], usize),
) {
    if upsample_k4s2(s, x, len, weight, cols, &mut tile) {
        return;
    }
    let out_len = s.transpose_out_len(len);
    for r in 0..s.stride.min(out_len) {
        let (j0, taps) = phase_taps(s, r);
        let outputs = (out_len - r).div_ceil(s.stride);
        let tiles = outputs.div_ceil(TILE);
        let width = s.cin * taps;
        if width == 0 {
            // No tap reaches this phase (kernel < stride): its outputs are empty sums.
            for o in 0..s.cout {
                for t in 0..tiles {
                    tile(o, r + t * TILE * s.stride, s.stride, [0; TILE], TILE.min(outputs - t * TILE));
                }
            }
            continue;
        }
        let cols = &mut cols[..width * TILE * tiles];
        // Where the phase's first tap lands: r + padding − j0 is a multiple of the stride.
        let base = (r + s.padding - j0) / s.stride;
        for (t, chunk) in cols.chunks_exact_mut(width * TILE).enumerate() {
            transposed_columns(x, len, s.cin, (taps, base, outputs, t), chunk);
        }
        let gathered = &mut gathered[..width];
        for o in 0..s.cout {
            gather(s, weight, o, (j0, taps), gathered);
            for (t, chunk) in cols.chunks_exact(width * TILE).enumerate() {
                let total = tile_row(gathered, chunk, width);
                tile(o, r + t * TILE * s.stride, s.stride, total, TILE.min(outputs - t * TILE));
            }
        }
    }
}

/// A tile callback that emits each of the tile's outputs (the accumulator kernels' form).
#[inline(always)]
fn each_output(emit: &mut impl FnMut(usize, usize, i64)) -> impl FnMut(usize, usize, usize, [i64; TILE], usize) + '_ {
    move |o, first, step, sums, n| {
        for (q, &acc) in sums.iter().enumerate().take(n) {
            emit(o, first + q * step, acc);
        }
    }
}

/// The encoder's 2-D convolution straight into this backend's tile columns: per tile of four
/// output positions, each tap's four sources in the input plane (zero in the padding) written
/// once in the `smlad` loop's pair layout ([`fill_columns`] over the `h·w` plane, `k·k` taps per
/// channel), then every output channel's row through [`tile_row`], its four sums handed to
/// `tile(o, p0, 1, sums, n)` (`n` of them real, as the 1-D tile loops hand them over): no
/// intermediate columns, no second unrolling.
#[inline(always)]
fn conv2d_tiles<A: Activation>(
    s: &Conv2dShape,
    x: &[A],
    weight: &[i8],
    scratch: &mut [i16],
    mut tile: impl FnMut(usize, usize, usize, [i64; TILE], usize),
) {
    let (k, (oh, ow)) = (s.kernel, s.out_size());
    let (taps, out_len, plane) = (s.cin * k * k, oh * ow, s.height * s.width);
    let (cols, rest) = scratch.split_at_mut((taps * TILE).min(scratch.len()));
    if cols.len() < taps * TILE {
        return;
    }
    // Rows of `taps` weights start on word boundaries only where `taps` is a multiple of 4 (a
    // 3-channel first layer's 75 are not): such a layer's rows are copied once, each to a
    // multiple of 4 bytes, so that every row takes the `smlad` loop's aligned path.
    let stride = taps.next_multiple_of(GROUP);
    let weight: &[i8] = if stride == taps && word_aligned(weight) {
        weight
    } else {
        let copy: &mut [i8] = bytemuck::cast_slice_mut(rest);
        let Some(copy) = copy.get_mut(..s.cout * stride) else { return };
        for (dst, src) in copy.chunks_exact_mut(stride).zip(weight.chunks_exact(taps)) {
            dst[..taps].copy_from_slice(src);
        }
        copy
    };
    for p0 in (0..out_len).step_by(TILE) {
        let at: [Option<(usize, usize)>; TILE] = core::array::from_fn(|q| {
            let p = p0 + q;
            (p < out_len).then(|| (p / ow * s.stride, p % ow * s.stride))
        });
        fill_columns(x, plane, s.cin, k * k, cols, |jj| {
            let (u, v) = (jj / k, jj % k);
            at.map(|yx| {
                let (y, xo) = yx?;
                let r = (y + u).checked_sub(s.padding).filter(|&r| r < s.height)?;
                let c = (xo + v).checked_sub(s.padding).filter(|&c| c < s.width)?;
                Some(r * s.width + c)
            })
        });
        let n = TILE.min(out_len - p0);
        for (o, w) in weight.chunks_exact(stride).enumerate().take(s.cout) {
            tile(o, p0, 1, tile_row(&w[..taps], cols, taps), n);
        }
    }
}

/// The integer output stage of a tile loop's sums (`tile(o, first, step, sums, n)`, outputs
/// `first + q·step` of channel `o` in `out`'s rows of `out_len`): in 32-bit arithmetic where
/// `rq` admits the layer, else the definition, output by output; each result through `keep`
/// (the encoder's ReLU; the identity for the resampling layers). The channel's parameters are
/// fetched once per tile.
#[inline(always)]
fn requant_tiles<'o, A: Activation>(
    rq: Option<RequantTiles<'o>>,
    (bias, requant): (&'o [i32], &'o [i32]),
    (out, out_len): (&'o mut [A], usize),
    keep: impl Fn(A) -> A + 'o,
) -> impl FnMut(usize, usize, usize, [i64; TILE], usize) + 'o {
    move |o, first, step, sums, n| {
        let Some(row) = out.get_mut(o * out_len..(o + 1) * out_len) else { return };
        let outputs = sums.iter().enumerate().take(n).map(|(q, &sum)| (first + q * step, sum));
        if let Some(params) = rq.as_ref().and_then(|rq| rq.channel(o)) {
            for (p, sum) in outputs {
                if let Some(v) = row.get_mut(p) {
                    // Each sum at most 2^30 in magnitude (`RequantTiles::new`): exact as `i32`.
                    *v = keep(requantize_sum(sum as i32, params));
                }
            }
        } else if let (Some(&b), Some(&[m, shift])) = (bias.get(o), requant.get(2 * o..2 * o + 2)) {
            for (p, sum) in outputs {
                if let Some(v) = row.get_mut(p) {
                    *v = keep(quant::requantize_accumulator(sum + b as i64, m, shift));
                }
            }
        }
    }
}

/// Most input channels [`pair_loop`] takes: `2 · 255 · 128 · 32767 < 2^31`, so its `i32`
/// accumulators are exact.
const MAX_PAIR_CHANNELS: usize = 255;

/// The UNet's upsampling, `ConvTranspose1d` with kernel 4 and stride 2, without gathering
/// weights. Each output phase (`p mod 2`) takes taps `j0` and `j0 + 2` of every `[cin, cout,
/// 4]` weight row, which are bytes `(j0, j0 + 2)` of the row's one word: `sxtb16` (`ror #8`
/// for `j0 = 1`) unpacks exactly that pair, so the weights are read where they lie. The
/// columns hold, per input channel and tile position `m`, the input pair that meets those taps
/// (`x[base + m]`, `x[base + m − 1]`) as one word, so each channel of a tile is one weight
/// load, one unpack, one `ldm` and four `smlad`. `false` (nothing emitted) where the shape
/// does not qualify.
fn upsample_k4s2<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    cols: &mut [i16],
    tile: &mut impl FnMut(usize, usize, usize, [i64; TILE], usize),
) -> bool {
    let fits = s.kernel == 4 && s.stride == 2 && (1..=MAX_PAIR_CHANNELS).contains(&s.cin) && s.cout > 0;
    let out_len = s.transpose_out_len(len);
    let per_tile = s.cin * 2 * TILE;
    let tiles = out_len.div_ceil(2).div_ceil(TILE);
    if !fits || x.len() < s.cin * len || weight.len() < s.cin * s.cout * 4 || cols.len() < per_tile * tiles {
        return false;
    }
    let row_stride = s.cout * 4;
    for r in 0..2.min(out_len) {
        let j0 = (r + s.padding) % 2;
        // Output m of the phase (p = r + 2m) reads tap t (j = j0 + 2t) at input base + m − t.
        let base = (r + s.padding - j0) / 2;
        let outputs = (out_len - r).div_ceil(2);
        let cols = &mut cols[..per_tile * outputs.div_ceil(TILE)];
        for (tile, chunk) in cols.chunks_exact_mut(per_tile).enumerate() {
            pair_columns(x, len, (base, outputs, tile), chunk);
        }
        for o in 0..s.cout {
            let w = &weight[4 * o..];
            for (t, chunk) in cols.chunks_exact(per_tile).enumerate() {
                let acc = pair_loop(w, row_stride, chunk, s.cin, j0 == 1);
                tile(o, r + 2 * TILE * t, 2, acc.map(i64::from), TILE.min(outputs - t * TILE));
            }
        }
    }
    true
}

/// [`upsample_k4s2`]'s columns for one tile of one phase: for every input channel `i` and
/// tile position `q` (output `m = 4·tile + q`), the halfwords `x[i, base + m]`, `x[i, base + m
/// − 1]` at `cols[8i + 2q]`, `cols[8i + 2q + 1]`; zero outside the input or past `outputs`.
#[inline(never)]
fn pair_columns<A: Activation>(x: &[A], len: usize, (base, outputs, tile): (usize, usize, usize), cols: &mut [i16]) {
    let m0 = tile * TILE;
    // Input l, or zero where l is outside the row (l = base + m − t may be −1).
    let at = |row: &[A], m: usize, t: usize| -> i16 {
        match (m < outputs, (base + m).checked_sub(t)) {
            (true, Some(l)) => row.get(l).map_or(0, |v| v.widen() as i16),
            _ => 0,
        }
    };
    for (row, c) in x.chunks_exact(len.max(1)).zip(cols.chunks_exact_mut(2 * TILE)) {
        for q in 0..TILE {
            c[2 * q] = at(row, m0 + q, 0);
            c[2 * q + 1] = at(row, m0 + q, 1);
        }
    }
}

/// `Σ_i (w_i[j0]·cols[8i + 2q] + w_i[j0 + 2]·cols[8i + 2q + 1])` for the tile's four positions
/// `q`, where `w_i` is the word at `w[i · stride]` and `j0` is 1 if `odd`; `cin ≤`
/// [`MAX_PAIR_CHANNELS`], so exact in `i32`. Zeros if a slice is shorter than that needs.
#[cfg(all(target_arch = "arm", target_feature = "dsp"))]
#[inline(never)]
fn pair_loop(w: &[i8], stride: usize, cols: &[i16], cin: usize, odd: bool) -> [i32; TILE] {
    let [mut a0, mut a1, mut a2, mut a3] = [0i32; TILE];
    if cin == 0 || cin > MAX_PAIR_CHANNELS || cols.len() < cin * 2 * TILE || w.len() < (cin - 1) * stride + 4 {
        return [0; TILE];
    }
    // One input channel: its weight word (r12; r0 steps by the row stride in lr), the pair of
    // this phase unpacked in place, the tile's four column words in one `ldm` (r2-r5), four
    // smlad into r8-r11.
    macro_rules! channel {
        ($unpack:literal) => {
            concat!(
                "ldr r12, [r0]\n",
                "add r0, r0, lr\n",
                $unpack,
                "\n",
                "ldm r1!, {{r2, r3, r4, r5}}\n",
                "smlad r8, r12, r2, r8\n",
                "smlad r9, r12, r3, r9\n",
                "smlad r10, r12, r4, r10\n",
                "smlad r11, r12, r5, r11\n",
            )
        };
    }
    // Two channels per iteration, then the odd one; the counter in r6 as in `group_loop`.
    macro_rules! run {
        ($unpack:literal) => {
            // SAFETY: reads the word at `w[i·stride]` for each `i < cin` (the last ends at
            // `(cin − 1)·stride + 4 ≤ w.len()`, checked above; `ldr` may be unaligned, which
            // ARMv7-M and ARMv8-M allow) and `8·cin` halfwords of `cols` (checked above; 4-byte
            // aligned, as `ldm` needs: the workspace is carved from f32 words and every tile
            // starts on a multiple of 8 halfwords). Registers: every one written is an operand,
            // except r6 (LLVM's base pointer, which cannot be one), pushed first and popped
            // last with `cin`, so the stack and r6 are left as found.
            unsafe {
                core::arch::asm!(
                    "push {{r6, r12}}",
                    "lsrs r6, r12, #1",
                    "beq 2f",
                    "1:",
                    channel!($unpack),
                    channel!($unpack),
                    "subs r6, r6, #1",
                    "bne 1b",
                    "2:",
                    "ldr r6, [sp, #4]",
                    "tst r6, #1",
                    "beq 3f",
                    channel!($unpack),
                    "3:",
                    "pop {{r6, r12}}",
                    inout("r0") w.as_ptr() => _,
                    inout("r1") cols.as_ptr() => _,
                    out("r2") _,
                    out("r3") _,
                    out("r4") _,
                    out("r5") _,
                    inout("r8") a0,
                    inout("r9") a1,
                    inout("r10") a2,
                    inout("r11") a3,
                    inout("r12") cin => _,
                    in("lr") stride,
                )
            }
        };
    }
    if odd {
        run!("sxtb16 r12, r12, ror #8");
    } else {
        run!("sxtb16 r12, r12");
    }
    [a0, a1, a2, a3]
}

/// The portable twin of [`pair_loop`]: the same pairing, in Rust.
#[cfg(not(all(target_arch = "arm", target_feature = "dsp")))]
#[inline(never)]
fn pair_loop(w: &[i8], stride: usize, cols: &[i16], cin: usize, odd: bool) -> [i32; TILE] {
    let mut acc = [0i32; TILE];
    if cin == 0 || cin > MAX_PAIR_CHANNELS || cols.len() < cin * 2 * TILE || w.len() < (cin - 1) * stride + 4 {
        return acc;
    }
    let j0 = usize::from(odd);
    for (i, c) in cols.chunks_exact(2 * TILE).take(cin).enumerate() {
        // sxtb16 (ror #8 if odd): bytes j0 and j0 + 2 of the word.
        let (lo, hi) = (w[i * stride + j0] as i32, w[i * stride + j0 + 2] as i32);
        for (a, pair) in acc.iter_mut().zip(c.chunks_exact(2)) {
            *a = a.wrapping_add(lo * pair[0] as i32 + hi * pair[1] as i32);
        }
    }
    acc
}

impl Kernels for CortexMDsp {
    type Fallback = Portable;

    /// GroupNorm's passes with `vldmia`/`vstmia` (bit-identical to the reference).
    fn group_norm_in_place(x: &mut [f32], channels: usize, groups: usize, gamma: &[f32], beta: &[f32]) {
        super::fpu::group_norm_in_place(x, channels, groups, gamma, beta);
    }

    /// The residual blocks' element-wise passes in hand-scheduled FPU loops
    /// (`fpu_elementwise`; the definition elsewhere).
    fn mish_film_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        len: usize,
        (scale, bias): (&[f32], &[f32]),
        inv_scale: f32,
        out: &mut [A],
    ) {
        fpu_elementwise::pass(mish, e, Term::Film { scale, bias, len }, inv_scale, out);
    }

    fn mish_residual_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        residual: &[f32],
        inv_scale: f32,
        out: &mut [A],
    ) {
        fpu_elementwise::pass(mish, e, Term::Residual(residual), inv_scale, out);
    }

    fn mish_identity_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        (x, in_scale): (&[A], f32),
        inv_scale: f32,
        out: &mut [A],
    ) {
        fpu_elementwise::pass(mish, e, Term::Identity(x, in_scale), inv_scale, out);
    }

    fn conv1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        cols: &mut [i16],
        mut emit: impl FnMut(usize, usize, i64),
    ) {
        conv_tiles(s, x, len, weight, cols, each_output(&mut emit));
    }

    /// The encoder's 2-D convolution (`conv2d_tiles`), each output handed to `emit`.
    fn conv2d_acc<A: Activation>(
        s: &Conv2dShape,
        x: &[A],
        weight: &[i8],
        scratch: &mut [i16],
        mut emit: impl FnMut(usize, usize, i64),
    ) {
        conv2d_tiles(s, x, weight, scratch, each_output(&mut emit));
    }

    /// `conv2d_tiles` with the resampling layers' output stage (`requant_tiles`), then the
    /// ReLU where `relu`.
    fn conv2d_requant<A: Activation>(
        s: &Conv2dShape,
        x: &[A],
        weight: &[i8],
        (bias, requant): (&[i32], &[i32]),
        relu: bool,
        out: &mut [A],
        scratch: &mut [i16],
    ) {
        let rq = RequantTiles::new(s.cout, s.cin * s.kernel * s.kernel, (bias, requant));
        let keep = move |q: A| if relu && q.widen() < 0 { A::default() } else { q };
        conv2d_tiles(s, x, weight, scratch, requant_tiles(rq, (bias, requant), (out, s.out_len()), keep));
    }

    /// As `conv1d_acc`, with whole tiles of single-run rows (every convolution of the default
    /// policy) through `dequantize_tile`.
    fn conv1d_dequant<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        (dequant, bias): (&[f32], &[f32]),
        out: &mut [f32],
        cols: &mut [i16],
    ) {
        let out_len = s.conv_out_len(len);
        let taps = s.cin * s.kernel;
        let one_run = taps <= MAX_RUN_TAPS;
        let cols = &mut cols[..taps * TILE];
        for p0 in (0..out_len).step_by(TILE) {
            columns(s, x, len, out_len, p0, cols);
            let tile = TILE.min(out_len - p0);
            if one_run && tile == TILE {
                dequantize_tile(weight, cols, (taps, s.cout), (dequant, bias), (out, out_len, p0));
                continue;
            }
            for (o, w) in weight.chunks_exact(taps).enumerate().take(s.cout) {
                let total = tile_row(w, cols, taps);
                let (Some(&d), Some(&b)) = (dequant.get(o), bias.get(o)) else { return };
                for (q, &acc) in total.iter().enumerate().take(tile) {
                    if let Some(v) = out.get_mut(o * out_len + p0 + q) {
                        *v = quant::dequantize(acc, d, b);
                    }
                }
            }
        }
    }

    /// Per phase of the output (`p mod stride`), a stride-1 correlation over the taps that
    /// reach it (`transposed_tiles`).
    fn conv_transpose1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        scratch: (&mut [i16], &mut [i8]),
        mut emit: impl FnMut(usize, usize, i64),
    ) {
        transposed_tiles(s, x, len, weight, scratch, each_output(&mut emit));
    }

    /// The output stage on each tile's four sums where `RequantTiles` admits the layer (every
    /// resampling layer of the default policy): a bias add, one rounded high multiply and the
    /// saturation per output, the channel's parameters fetched once per tile. Else the trait's
    /// definition per output.
    fn conv_requant<A: Activation>(
        s: &Conv1dShape,
        transposed: bool,
        x: &[A],
        len: usize,
        weight: &[i8],
        (bias, requant): (&[i32], &[i32]),
        out: &mut [A],
        scratch: (&mut [i16], &mut [i8]),
    ) {
        let (taps, out_len) = if transposed {
            (s.cin * s.kernel.div_ceil(s.stride.max(1)), s.transpose_out_len(len))
        } else {
            (s.cin * s.kernel, s.conv_out_len(len))
        };
        // Out of those bounds, the definition, output by output (one loop for both keeps the
        // tile loops instantiated once: flash is the smaller parts' limit).
        let rq = RequantTiles::new(s.cout, taps, (bias, requant));
        let tile = requant_tiles(rq, (bias, requant), (out, out_len), |q| q);
        if transposed {
            transposed_tiles(s, x, len, weight, scratch, tile);
        } else {
            conv_tiles(s, x, len, weight, scratch.0, tile);
        }
    }

    /// The input permuted once into `scratch` (`x0 x2 x1 x3` per group), then one `smlad`
    /// loop per row.
    fn linear_acc(weight: &[i8], x: &[i16], scratch: &mut [i16], mut emit: impl FnMut(usize, i64)) {
        let n = x.len();
        let groups = n / GROUP;
        let xp = &mut scratch[..n];
        for (dst, src) in xp.chunks_exact_mut(GROUP).zip(x.chunks_exact(GROUP)) {
            dst.copy_from_slice(&[src[0], src[2], src[1], src[3]]);
        }
        xp[groups * GROUP..].copy_from_slice(&x[groups * GROUP..]);
        let xp = &*xp;
        if n % GROUP == 0 && (1..=RUN_GROUPS).contains(&groups) {
            // Every FiLM projection of the default policy: rows two at a time, one run each.
            // Rows are whole groups: each starts on a word boundary if the first does.
            let aligned = word_aligned(weight);
            let mut pairs = weight.chunks_exact(2 * n);
            let mut o = 0;
            for pair in pairs.by_ref() {
                let (a, b) = dot2_groups(&pair[..n], &pair[n..], xp, groups, aligned);
                emit(o, a as i64);
                emit(o + 1, b as i64);
                o += 2;
            }
            if let Some(w) = pairs.remainder().get(..n) {
                emit(o, dot_groups(w, xp) as i64);
            }
            return;
        }
        for (o, w) in weight.chunks_exact(n.max(1)).enumerate() {
            let mut total = 0i64;
            let mut g = 0;
            while g < groups {
                let k = RUN_GROUPS.min(groups - g);
                total += dot_groups(&w[g * GROUP..(g + k) * GROUP], &xp[g * GROUP..(g + k) * GROUP]) as i64;
                g += k;
            }
            for (&wv, &xv) in w[groups * GROUP..].iter().zip(&x[groups * GROUP..]) {
                total += wv as i64 * xv as i64;
            }
            emit(o, total);
        }
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;
    use std::vec;

    use super::*;
    use crate::testing::integer::check_conv;

    // The kernels against the references on random shapes: the integer conformance suite
    // (`testing::integer_kernel_conformance!`, its `cortex_m_dsp` instance in `backend/mod.rs`).

    /// One case through the suite's check: every output exactly once, the reference's value.
    fn check<A: Activation>(s: &Conv1dShape, len: usize, x: &[A], w: &[i8], transpose: bool) {
        check_conv::<CortexMDsp, A>(&(*s, len, x.to_vec(), w.to_vec()), transpose).unwrap();
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(1000))]

        #[test]
        fn tap_slot_follows_the_column_layout(taps in 1usize..200) {
            let (groups, rem) = (taps / GROUP, taps % GROUP);
            for t in 0..taps {
                let step = if t < groups * GROUP { GROUP } else { rem };
                for q in 0..TILE {
                    prop_assert_eq!(tap_slot(t, groups) + q * step, column_index(t, q, taps));
                }
            }
        }
    }

    #[test]
    fn upsampling_at_the_extremes_stays_exact() {
        // The most channels one i32 run of `pair_loop` takes, at the largest products.
        let s = Conv1dShape { cin: MAX_PAIR_CHANNELS, cout: 2, kernel: 4, stride: 2, padding: 1 };
        let len = 6;
        check(&s, len, &vec![i16::MAX; s.cin * len], &vec![-128i8; s.cout * s.cin * 4], true);
        check(&s, len, &vec![-i16::MAX; s.cin * len], &vec![-128i8; s.cout * s.cin * 4], true);
        // One more takes the general path.
        let s = Conv1dShape { cin: MAX_PAIR_CHANNELS + 1, ..s };
        check(&s, len, &vec![i16::MAX; s.cin * len], &vec![-128i8; s.cout * s.cin * 4], true);
    }

    #[test]
    fn long_runs_at_the_extremes_stay_exact() {
        // 768 taps (up level 0 of the default policy) of the largest products: more than one
        // i32 run.
        let s = Conv1dShape { cin: 256, cout: 2, kernel: 3, stride: 1, padding: 1 };
        let len = 8;
        check(&s, len, &vec![i16::MAX; s.cin * len], &vec![-128i8; s.cout * s.cin * s.kernel], false);
        check(&s, len, &vec![-i16::MAX; s.cin * len], &vec![127i8; s.cout * s.cin * s.kernel], false);
    }
}
