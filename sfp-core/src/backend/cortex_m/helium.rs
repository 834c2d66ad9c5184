//! Integer convolution kernels for Cortex-M cores with Helium (MVE, Armv8.1-M: Cortex-M55,
//! M85): `vmladava.s16`, eight 16-bit multiply-accumulates summed into a scalar per
//! instruction, for the convolutions and the FiLM projections (Linear); the residual blocks'
//! element-wise passes on MVE floating point. Everything else is [`CortexMDsp`]'s.
//!
//! Layout: the column buffer holds a tile of four output positions in blocks of eight taps,
//! position-interleaved — `cols[(t / 8)·32 + q·8 + t mod 8]` for tap `t` (`t = i·k + j`) of
//! tile position `q` — so one pointer walks a block's four positions, and the weights stay in
//! the blob's PyTorch order (`[cout, cin·k]`, eight taps per `vldrb.s16`). The loop takes
//! three output channels and two of the tile's positions per pass ([`pair_loop`]: per block
//! two column loads and, per channel, one weight load and two `vmladava`, 11 instructions for
//! 48 MACs; six accumulators is what the even registers hold), the last `cout mod 3` channels
//! all four positions at once ([`block_loop`]). Transposed convolutions run per phase, on
//! their weights in place ([`PairPhase`]) or gathered. Convolutions of fewer than eight taps
//! per output (the first block's, `cin = D`) have their own predicated kernel
//! ([`short_conv_dequant`]); other taps per output (`cin·k`, or `cin·taps` of a phase) that
//! are not a multiple of eight run [`CortexMDsp`]'s kernels.
//!
//! Exactness: a block's eight products are each below `128 · 32768` in magnitude, so an `i32`
//! accumulator is exact for [`RUN_BLOCKS`] blocks; longer rows are summed run by run in `i64`.
//! The result is the scalar reference's, bit for bit.
//!
//! The quantised residual block's element-wise passes (table Mish, FiLM or residual,
//! quantisation) run on MVE's floating point, four values per instruction
//! (`helium_elementwise`).
//!
//! The assembly is compiled for `--cfg sfp_helium` on Arm (what `firmware-sim/build-firmware`
//! passes for a board whose metadata asks for it; Rust has no `mve` target feature to test).
//! Elsewhere the same layout and loop run in Rust (the portable twin), which the host tests
//! check; the firmware's kernel check and golden runs check the assembly in QEMU.

use super::dsp::gather;
use super::helium_elementwise::{self as elementwise, Term};
use super::requant_tiles::RequantTiles;
use super::CortexMDsp;
use crate::backend::portable::phase_taps;
use crate::backend::Conv1dShape;
use crate::backend::{ConvScratch, Kernels};
use crate::quant::{self, Activation, MishTable};

/// Cortex-M Helium kernels: [`CortexMDsp`] with MVE convolutions.
#[derive(Clone, Copy, Debug, Default)]
pub struct CortexMHelium;

/// Output positions per tile.
const TILE: usize = 4;
/// Taps per vector (eight 16-bit lanes).
const BLOCK: usize = 8;
/// Column values of one block of one tile.
const BLOCK_VALUES: usize = BLOCK * TILE;
/// Blocks an `i32` accumulator holds exactly: `64 · 8 · 128 · 32767 < 2^31`.
const RUN_BLOCKS: usize = 64;

/// Scratch of these kernels: the DSP kernels' (the same `cin·k·4` columns, laid out
/// otherwise), and one whole block per position for a convolution of fewer than eight taps
/// ([`short_conv_dequant`]'s layout).
pub(crate) fn scratch(s: &Conv1dShape, len: usize, transposed: bool) -> ConvScratch {
    let dsp = super::dsp::scratch(s, len, transposed);
    let short = !transposed && s.cin * s.kernel < BLOCK;
    ConvScratch { columns: if short { dsp.columns.max(BLOCK_VALUES) } else { dsp.columns }, ..dsp }
}

/// Where tap `t` of tile position `q` goes in a tile's columns.
#[inline(always)]
fn column_index(t: usize, q: usize) -> usize {
    (t / BLOCK) * BLOCK_VALUES + q * BLOCK + t % BLOCK
}

/// The MVE loop over `n` whole blocks (at most [`RUN_BLOCKS`]) of `w` (`8n` weights) and
/// `cols` (`32n` column values): the four positions' sums; zeros if either is shorter.
#[cfg(all(target_arch = "arm", sfp_helium))]
#[inline(always)]
fn block_loop(w: &[i8], cols: &[i16], n: usize) -> [i32; TILE] {
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    if n == 0 || w.len() < n * BLOCK || cols.len() < n * BLOCK_VALUES {
        return [0; TILE];
    }
    // SAFETY: the loop reads exactly `8n` bytes of `w` and `32n` halfwords of `cols`, both
    // checked in bounds above; `cols` is halfword aligned (an `&[i16]`), as `vldrh` needs, and
    // `vldrb` has no alignment requirement. It writes only its operands: the four accumulators
    // (even registers, as `vmladava` requires), the two pointers (the weights' in r1: the
    // widening `vldrb.s16` takes a low register), `lr` (the low-overhead loop's counter) and
    // q0–q3 (d0–d7). No stack, no memory written.
    unsafe {
        core::arch::asm!(
            "dls lr, {n}",
            "2:",
            "vldrb.s16 q0, [r1], #8",
            "vldrh.u16 q1, [{c}], #16",
            "vldrh.u16 q2, [{c}], #16",
            "vldrh.u16 q3, [{c}], #16",
            "vmladava.s16 r0, q0, q1",
            "vldrh.u16 q1, [{c}], #16",
            "vmladava.s16 r2, q0, q2",
            "vmladava.s16 r4, q0, q3",
            "vmladava.s16 r8, q0, q1",
            "le lr, 2b",
            // The widening `vldrb.s16` takes a low register.
            inout("r1") w.as_ptr() => _,
            c = inout(reg) cols.as_ptr() => _,
            n = in(reg) n,
            inout("r0") a0,
            inout("r2") a1,
            inout("r4") a2,
            inout("r8") a3,
            out("lr") _,
            out("d0") _,
            out("d1") _,
            out("d2") _,
            out("d3") _,
            out("d4") _,
            out("d5") _,
            out("d6") _,
            out("d7") _,
            options(nostack, readonly),
        );
    }
    [a0, a1, a2, a3]
}

/// `(Σ w0[i]·x[i], Σ w1[i]·x[i])` over the first `n` blocks of eight (at most [`RUN_BLOCKS`]);
/// zeros if a slice is shorter. Per block one load of `x`, one of each row and two
/// `vmladava`.
#[cfg(all(target_arch = "arm", sfp_helium))]
#[inline(always)]
fn row_pair(w0: &[i8], w1: &[i8], x: &[i16], n: usize) -> (i32, i32) {
    let (mut a0, mut a1) = (0i32, 0i32);
    if n == 0 || w0.len() < n * BLOCK || w1.len() < n * BLOCK || x.len() < n * BLOCK {
        return (0, 0);
    }
    // SAFETY: the loop reads exactly `8n` bytes of each row and `8n` halfwords of `x`, all
    // checked in bounds above; `x` is halfword aligned (an `&[i16]`), as `vldrh` needs, and
    // `vldrb` has none. The rows' pointers are in r1 and r3 (the widening `vldrb.s16` takes a
    // low register), the sums in r0 and r2 (even, as `vmladava` requires). It writes only its
    // operands, `lr` (the loop counter) and q0–q2. No stack, no memory written.
    unsafe {
        core::arch::asm!(
            "dls lr, {n}",
            "2:",
            "vldrh.u16 q0, [{x}], #16",
            "vldrb.s16 q1, [r1], #8",
            "vldrb.s16 q2, [r3], #8",
            "vmladava.s16 r0, q1, q0",
            "vmladava.s16 r2, q2, q0",
            "le lr, 2b",
            x = inout(reg) x.as_ptr() => _,
            n = in(reg) n,
            inout("r1") w0.as_ptr() => _,
            inout("r3") w1.as_ptr() => _,
            inout("r0") a0,
            inout("r2") a1,
            out("lr") _,
            out("d0") _,
            out("d1") _,
            out("d2") _,
            out("d3") _,
            out("d4") _,
            out("d5") _,
            options(nostack, readonly),
        );
    }
    (a0, a1)
}

/// The portable twin of [`row_pair`]'s MVE loop.
#[cfg(not(all(target_arch = "arm", sfp_helium)))]
#[inline(always)]
fn row_pair(w0: &[i8], w1: &[i8], x: &[i16], n: usize) -> (i32, i32) {
    if w0.len() < n * BLOCK || w1.len() < n * BLOCK || x.len() < n * BLOCK {
        return (0, 0);
    }
    let dot = |w: &[i8]| -> i32 {
        w[..n * BLOCK].chunks_exact(BLOCK).zip(x.chunks_exact(BLOCK)).fold(0i32, |acc, (wb, xb)| {
            // vmladava: the eight products summed, added with wrap-around.
            acc.wrapping_add(wb.iter().zip(xb).map(|(&wv, &xv)| wv as i32 * xv as i32).sum::<i32>())
        })
    };
    (dot(w0), dot(w1))
}

/// `Σ w_r[i]·x[i]` for four rows over the first `n` blocks of eight (at most
/// [`RUN_BLOCKS`]); zeros if a slice is shorter. Per block one load of `x` and, per row, one
/// weight load and one `vmladava`: 9 instructions for 32 MACs where [`row_pair`] takes 5 for
/// 16.
#[cfg(all(target_arch = "arm", sfp_helium))]
#[inline(always)]
fn row_quad(w: [&[i8]; 4], x: &[i16], n: usize) -> [i32; 4] {
    let mut a = [0i32; 4];
    if n == 0 || w.iter().any(|r| r.len() < n * BLOCK) || x.len() < n * BLOCK {
        return a;
    }
    // SAFETY: the loop reads exactly `8n` bytes of each row and `8n` halfwords of `x`, all
    // checked in bounds above; `x` is halfword aligned (an `&[i16]`), as `vldrh` needs, and
    // `vldrb` has none. The rows' pointers are in low registers (r1–r4: the widening
    // `vldrb.s16` takes one), the sums in even ones (r0, r8, r10, r12, as `vmladava`
    // requires). It writes only its operands, `lr` (the loop counter) and q0, q1. No stack,
    // no memory written.
    unsafe {
        core::arch::asm!(
            "dls lr, {n}",
            "2:",
            "vldrh.u16 q0, [{x}], #16",
            "vldrb.s16 q1, [r1], #8",
            "vmladava.s16 r0, q1, q0",
            "vldrb.s16 q1, [r2], #8",
            "vmladava.s16 r8, q1, q0",
            "vldrb.s16 q1, [r3], #8",
            "vmladava.s16 r10, q1, q0",
            "vldrb.s16 q1, [r4], #8",
            "vmladava.s16 r12, q1, q0",
            "le lr, 2b",
            x = inout(reg) x.as_ptr() => _,
            n = in(reg) n,
            inout("r1") w[0].as_ptr() => _,
            inout("r2") w[1].as_ptr() => _,
            inout("r3") w[2].as_ptr() => _,
            inout("r4") w[3].as_ptr() => _,
            inout("r0") a[0],
            inout("r8") a[1],
            inout("r10") a[2],
            inout("r12") a[3],
            out("lr") _,
            out("d0") _, out("d1") _, out("d2") _, out("d3") _,
            options(nostack, readonly),
        );
    }
    a
}

/// The portable twin of [`row_quad`]: the same block sums, in Rust.
#[cfg(not(all(target_arch = "arm", sfp_helium)))]
#[inline(always)]
fn row_quad(w: [&[i8]; 4], x: &[i16], n: usize) -> [i32; 4] {
    let (a, b) = row_pair(w[0], w[1], x, n);
    let (c, d) = row_pair(w[2], w[3], x, n);
    [a, b, c, d]
}

/// The portable twin of the MVE loop: the same layout and block sums, in Rust.
#[cfg(not(all(target_arch = "arm", sfp_helium)))]
#[inline(always)]
fn block_loop(w: &[i8], cols: &[i16], n: usize) -> [i32; TILE] {
    let mut acc = [0i32; TILE];
    if w.len() < n * BLOCK || cols.len() < n * BLOCK_VALUES {
        return acc;
    }
    for (wb, cb) in w.chunks_exact(BLOCK).zip(cols.chunks_exact(BLOCK_VALUES)).take(n) {
        for (a, c) in acc.iter_mut().zip(cb.chunks_exact(BLOCK)) {
            // vmladava: the eight products summed, added with wrap-around.
            let dot: i32 = wb.iter().zip(c).map(|(&wv, &cv)| wv as i32 * cv as i32).sum();
            *a = a.wrapping_add(dot);
        }
    }
    acc
}

/// `Σ_t w[t] · cols(t, q)` for the tile's four positions, exactly, over `blocks` blocks.
#[inline(never)]
fn tile_row(w: &[i8], cols: &[i16], blocks: usize) -> [i64; TILE] {
    if blocks <= RUN_BLOCKS {
        return block_loop(w, cols, blocks).map(i64::from);
    }
    let mut total = [0i64; TILE];
    let mut b = 0;
    while b < blocks {
        let n = RUN_BLOCKS.min(blocks - b);
        let acc = block_loop(&w[b * BLOCK..], &cols[b * BLOCK_VALUES..], n);
        for (t, a) in total.iter_mut().zip(acc) {
            *t += a as i64;
        }
        b += n;
    }
    total
}

/// Output channels per pass of [`rows_block_loop`].
const ROWS: usize = 3;

/// The MVE loop over `n` whole blocks (at most [`RUN_BLOCKS`]) for three rows of weights and
/// one pair of a tile's positions (`cols` starts at the pair's first position: the tile's
/// columns, or 16 halfwords into them): `[row 0 at the pair's first position, row 0 at its
/// second, row 1 …, row 2 …]`; zeros if a slice is shorter. Per block two column loads and,
/// per row, one weight load and two `vmladava`: 11 instructions for 48 MACs where
/// [`block_loop`] takes 9 for 32. Six accumulators is what the even registers hold (`r6`
/// and `r7` are LLVM's, `lr` counts the loop).
#[cfg(all(target_arch = "arm", sfp_helium))]
#[inline(always)]
fn pair_loop(w: [&[i8]; ROWS], cols: &[i16], n: usize) -> [i32; 2 * ROWS] {
    let mut a = [0i32; 2 * ROWS];
    if n == 0 || w.iter().any(|r| r.len() < n * BLOCK) || cols.len() < (n - 1) * BLOCK_VALUES + 2 * BLOCK {
        return a;
    }
    macro_rules! block {
        () => {
            concat!(
                "vldrh.u16 q1, [{c}, #16]\n",
                "vldrh.u16 q2, [{c}], #64\n",
                "vldrb.s16 q0, [r1], #8\n",
                "vmladava.s16 r0, q0, q2\n",
                "vmladava.s16 r2, q0, q1\n",
                "vldrb.s16 q0, [r3], #8\n",
                "vmladava.s16 r4, q0, q2\n",
                "vmladava.s16 r8, q0, q1\n",
                "vldrb.s16 q0, [r5], #8\n",
                "vmladava.s16 r10, q0, q2\n",
                "vmladava.s16 r12, q0, q1\n",
            )
        };
    }
    macro_rules! run {
        ($count:expr, $($body:expr),+) => {
            core::arch::asm!(
                "dls lr, {n}",
                "2:",
                $($body,)+
                "le lr, 2b",
                n = in(reg) $count,
                c = inout(reg) cols.as_ptr() => _,
                // The widening `vldrb.s16` takes a low register.
                inout("r1") w[0].as_ptr() => _,
                inout("r3") w[1].as_ptr() => _,
                inout("r5") w[2].as_ptr() => _,
                // `vmladava` accumulates into even registers.
                inout("r0") a[0],
                inout("r2") a[1],
                inout("r4") a[2],
                inout("r8") a[3],
                inout("r10") a[4],
                inout("r12") a[5],
                out("lr") _,
                out("d0") _, out("d1") _, out("d2") _, out("d3") _, out("d4") _, out("d5") _,
                options(nostack, readonly),
            )
        };
    }
    // SAFETY: the loop reads `8n` bytes of each row and, per block `b < n`, halfwords
    // `32b … 32b + 15` of `cols`, all checked in bounds above; `cols` is halfword aligned (an
    // `&[i16]`), as `vldrh` needs, and `vldrb` has no alignment requirement. It writes only
    // its operands, `lr` (the low-overhead loop's counter) and q0–q2 (d0–d5). No stack, no
    // memory written.
    unsafe {
        if n % 2 == 0 {
            // Two blocks per iteration: one `le` per 96 MACs.
            run!(n / 2, block!(), block!());
        } else {
            run!(n, block!());
        }
    }
    a
}

/// The portable twin of [`pair_loop`]: the same sums, in Rust.
#[cfg(not(all(target_arch = "arm", sfp_helium)))]
#[inline(always)]
fn pair_loop(w: [&[i8]; ROWS], cols: &[i16], n: usize) -> [i32; 2 * ROWS] {
    let mut a = [0i32; 2 * ROWS];
    if n == 0 || w.iter().any(|r| r.len() < n * BLOCK) || cols.len() < (n - 1) * BLOCK_VALUES + 2 * BLOCK {
        return a;
    }
    for b in 0..n {
        for (r, row) in w.iter().enumerate() {
            let wb = &row[b * BLOCK..(b + 1) * BLOCK];
            for q in 0..2 {
                let c = &cols[b * BLOCK_VALUES + q * BLOCK..][..BLOCK];
                // vmladava: the eight products summed, added with wrap-around.
                let dot: i32 = wb.iter().zip(c).map(|(&wv, &cv)| wv as i32 * cv as i32).sum();
                a[2 * r + q] = a[2 * r + q].wrapping_add(dot);
            }
        }
    }
    a
}

/// [`block_loop`] for three rows: each row's four positions' sums over `n` whole blocks (at
/// most [`RUN_BLOCKS`]), by [`pair_loop`] on the tile's first and second pair of positions.
#[inline(always)]
fn rows_block_loop(w: [&[i8]; ROWS], cols: &[i16], n: usize) -> [[i32; TILE]; ROWS] {
    let first = pair_loop(w, cols, n);
    let second = pair_loop(w, cols.get(2 * BLOCK..).unwrap_or(&[]), n);
    core::array::from_fn(|r| [first[2 * r], first[2 * r + 1], second[2 * r], second[2 * r + 1]])
}

/// [`tile_row`] for three rows: their four positions' sums, exactly, over `blocks` blocks.
#[inline(never)]
fn tile_rows(w: [&[i8]; ROWS], cols: &[i16], blocks: usize) -> [[i64; TILE]; ROWS] {
    let mut total = [[0i64; TILE]; ROWS];
    let mut b = 0;
    while b < blocks {
        let n = RUN_BLOCKS.min(blocks - b);
        let run = w.map(|r| r.get(b * BLOCK..).unwrap_or(&[]));
        let acc = rows_block_loop(run, cols.get(b * BLOCK_VALUES..).unwrap_or(&[]), n);
        for (row, sums) in total.iter_mut().zip(acc) {
            for (t, a) in row.iter_mut().zip(sums) {
                *t += a as i64;
            }
        }
        b += n;
    }
    total
}

/// The four sums as `i32`, if each fits.
#[inline(always)]
fn narrow(total: [i64; TILE]) -> Option<[i32; TILE]> {
    let [a, b, c, d] = total.map(|t| i32::try_from(t).ok());
    Some([a?, b?, c?, d?])
}

/// A two-tap phase of a transposed convolution (the UNet's k 4, stride 2 upsampling) for
/// output channel `o`, read where the weights lie: block `b` of the phase's taps is input
/// channels `4b … 4b + 3`, taps `(j0, j0 + stride)` each, at byte offsets
/// `4b·P + o·k + j0 + [0, s, P, P + s, 2P, 2P + s, 3P, 3P + s]` of the `[cin, cout, k]`
/// weight (`P = cout·k`, `s` the stride), which one MVE byte gather (`vldrb.s16 q, [r, q]`)
/// loads; no gathered copy. `None` where the shape does not qualify (the caller gathers).
struct PairPhase<'w> {
    weight: &'w [i8],
    /// Byte offset of block 0 for this channel and phase: `o·k + j0`.
    first: usize,
    /// `4P`: from one block to the next.
    step: usize,
    /// The lane offsets of one block.
    offsets: [u16; BLOCK],
    blocks: usize,
}

impl<'w> PairPhase<'w> {
    fn new(s: &Conv1dShape, weight: &'w [i8], o: usize, (j0, taps): (usize, usize)) -> Option<Self> {
        let per_input = s.cout * s.kernel;
        let blocks = s.cin * taps / BLOCK;
        let last = 3 * per_input + s.stride;
        let fits = taps == 2
            && s.cin % 4 == 0
            && (1..=RUN_BLOCKS).contains(&blocks)
            && last <= u16::MAX as usize
            && o < s.cout
            && j0 + s.stride < s.kernel
            && weight.len() >= s.cin * per_input;
        if !fits {
            return None;
        }
        let mut offsets = [0u16; BLOCK];
        for (l, v) in offsets.iter_mut().enumerate() {
            *v = ((l / 2) * per_input + (l % 2) * s.stride) as u16;
        }
        Some(Self { weight, first: o * s.kernel + j0, step: 4 * per_input, offsets, blocks })
    }
}

/// [`tile_row`] of a [`PairPhase`]: the four positions' sums over its blocks, in one `i32`
/// run. Per block one gather of the weights, four column loads and four `vmladava`.
#[cfg(all(target_arch = "arm", sfp_helium))]
#[inline(never)]
fn pair_phase_row(ph: &PairPhase<'_>, cols: &[i16]) -> [i64; TILE] {
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    if cols.len() < ph.blocks * BLOCK_VALUES {
        return [0; TILE];
    }
    // SAFETY: the gathers read bytes `first + b·step + offsets[l]` for `b < blocks`, all
    // below `cin·cout·k ≤ weight.len()` (`PairPhase::new` checks the shape: the largest is
    // `(cin − 1)·P + (cout − 1)·k + j0 + stride`); the column loads read `32·blocks`
    // halfwords of `cols`, checked above, halfword aligned as `vldrh` needs. It writes only
    // its operands, `lr` and q0–q4. No stack, no memory written.
    unsafe {
        core::arch::asm!(
            "vldrh.u16 q4, [{offsets}]",
            "dls lr, {n}",
            "2:",
            "vldrb.s16 q0, [{w}, q4]",
            "add {w}, {step}",
            "vldrh.u16 q1, [{c}], #16",
            "vldrh.u16 q2, [{c}], #16",
            "vldrh.u16 q3, [{c}], #16",
            "vmladava.s16 r0, q0, q1",
            "vldrh.u16 q1, [{c}], #16",
            "vmladava.s16 r2, q0, q2",
            "vmladava.s16 r4, q0, q3",
            "vmladava.s16 r8, q0, q1",
            "le lr, 2b",
            offsets = in(reg) ph.offsets.as_ptr(),
            w = inout(reg) ph.weight.as_ptr().add(ph.first) => _,
            step = in(reg) ph.step,
            c = inout(reg) cols.as_ptr() => _,
            n = in(reg) ph.blocks,
            inout("r0") a0,
            inout("r2") a1,
            inout("r4") a2,
            inout("r8") a3,
            out("lr") _,
            out("d0") _, out("d1") _, out("d2") _, out("d3") _,
            out("d4") _, out("d5") _, out("d6") _, out("d7") _,
            out("d8") _, out("d9") _,
            options(nostack, readonly),
        );
    }
    [a0, a1, a2, a3].map(i64::from)
}

/// The portable twin of [`pair_phase_row`]: the same offsets and block sums, in Rust.
#[cfg(not(all(target_arch = "arm", sfp_helium)))]
fn pair_phase_row(ph: &PairPhase<'_>, cols: &[i16]) -> [i64; TILE] {
    let mut acc = [0i32; TILE];
    for (b, cb) in cols.chunks_exact(BLOCK_VALUES).take(ph.blocks).enumerate() {
        let at = ph.first + b * ph.step;
        for (a, c) in acc.iter_mut().zip(cb.chunks_exact(BLOCK)) {
            let dot: i32 =
                ph.offsets.iter().zip(c).map(|(&off, &cv)| ph.weight[at + off as usize] as i32 * cv as i32).sum();
            *a = a.wrapping_add(dot);
        }
    }
    acc.map(i64::from)
}

/// Unrolls the input for output positions `p0 … p0 + 3` into `cols` (zero for taps in the
/// padding or past the output).
#[inline(never)]
fn im2col<A: Activation>(s: &Conv1dShape, x: &[A], len: usize, out_len: usize, p0: usize, cols: &mut [i16]) {
    for i in 0..s.cin {
        let row = &x[i * len..(i + 1) * len];
        for j in 0..s.kernel {
            let t = i * s.kernel + j;
            let base = column_index(t, 0);
            for q in 0..TILE {
                let p = p0 + q;
                let at = (p * s.stride + j).checked_sub(s.padding).filter(|&a| a < len && p < out_len);
                cols[base + q * BLOCK] = at.map_or(0, |a| row[a].widen() as i16);
            }
        }
    }
}

/// [`im2col`] for a 1×1 convolution (`k 1, stride 1, padding 0`: the residual convolutions
/// and the output layer) on a tile inside the input: each channel's four values copied to their
/// slots, no bounds arithmetic per value. `false` (nothing written) where the shape or tile
/// does not qualify.
#[inline(never)]
fn im2col_k1<A: Activation>(s: &Conv1dShape, x: &[A], len: usize, p0: usize, cols: &mut [i16]) -> bool {
    let fits = s.kernel == 1 && s.stride == 1 && s.padding == 0;
    if !fits || p0 + TILE > len || x.len() < s.cin * len || cols.len() < s.cin.div_ceil(BLOCK) * BLOCK_VALUES {
        return false;
    }
    #[cfg(all(target_arch = "arm", sfp_helium))]
    if s.cin % BLOCK == 0 && (BLOCK - 1) * len <= u16::MAX as usize {
        // Per block of eight channels one gather per position: lane `l` is channel `8b + l`.
        let size = core::mem::size_of::<A>();
        let offsets: [u16; BLOCK] = core::array::from_fn(|l| (l * len) as u16);
        let start = x.as_ptr().cast::<u8>().wrapping_add(p0 * size);
        for (b, block) in cols.chunks_exact_mut(BLOCK_VALUES).take(s.cin / BLOCK).enumerate() {
            // SAFETY: lane `l` at position `q` reads element `(8b + l)·len + p0 + q` of `x`,
            // inside it: the channel is below `cin` and `p0 + q < len` (both checked above).
            unsafe {
                gather_block::<A, true>(start.wrapping_add(b * BLOCK * len * size), &offsets, size, [!0; TILE], block)
            };
        }
        return true;
    }
    for (c, row) in x.chunks_exact(len).take(s.cin).enumerate() {
        let base = column_index(c, 0);
        for q in 0..TILE {
            cols[base + q * BLOCK] = row[p0 + q].widen() as i16;
        }
    }
    true
}

/// [`im2col`] for the UNet's own convolutions (`k 3, padding 1`, stride `S`: 1 in the
/// residual blocks, 2 in the downsampling) on a tile inside the output: each channel's
/// `3S + 3` input values (`p0·S − 1 … (p0 + 3)·S + 1`) are loaded once and stored to their
/// twelve slots. `false` (nothing written) where the shape or tile does not qualify.
#[inline(never)]
fn im2col_k3<A: Activation, const S: usize>(s: &Conv1dShape, x: &[A], len: usize, p0: usize, cols: &mut [i16]) -> bool {
    // The window: inputs p0·S − 1 … (p0 + 3)·S + 1.
    const MAX_WINDOW: usize = 3 * 2 + 3;
    let width = 3 * S + 3;
    let fits = s.kernel == 3 && s.stride == S && s.padding == 1 && width <= MAX_WINDOW;
    // Every window value but the first and last is inside the input.
    if !fits || (p0 + TILE - 1) * S >= len || x.len() < s.cin * len || cols.len() < s.cin * 3 * TILE {
        return false;
    }
    // The padding at either end: read an in-bounds value and mask it away.
    let (left, left_keep) = if p0 > 0 { (p0 * S - 1, -1i16) } else { (0, 0) };
    let last = (p0 + TILE - 1) * S + 1;
    let (right, right_keep) = if last < len { (last, -1i16) } else { (0, 0) };
    let window = |row: &[A]| -> [i16; MAX_WINDOW] {
        let mut v = [0i16; MAX_WINDOW];
        // SAFETY: `row` is one channel's `len` values, and every index is below `len`:
        // `left` is `p0·S − 1` or 0, the inner ones run from `p0·S` to `(p0 + 3)·S < len`
        // (checked above), `right` is `last < len` or 0.
        unsafe {
            v[0] = row.get_unchecked(left).widen() as i16 & left_keep;
            for (k, slot) in v.iter_mut().enumerate().take(width - 1).skip(1) {
                *slot = row.get_unchecked(p0 * S + k - 1).widen() as i16;
            }
            v[width - 1] = row.get_unchecked(right).widen() as i16 & right_keep;
        }
        v
    };
    // Eight channels' 24 taps are three whole blocks, so each of their 96 slots is a constant
    // offset from the group's first: the loops below unroll to plain stores.
    let groups = s.cin / GROUP_CHANNELS;
    let (grouped, rest) = x[..s.cin * len].split_at(groups * GROUP_CHANNELS * len);
    #[cfg(all(target_arch = "arm", sfp_helium))]
    let gathered = k3_gathers::<A, S>(grouped, len, p0, (left_keep != 0, right_keep != 0), cols);
    #[cfg(not(all(target_arch = "arm", sfp_helium)))]
    let gathered = false;
    let scalar_groups = if gathered { 0 } else { groups };
    for (dst, rows) in
        cols.chunks_exact_mut(GROUP_SLOTS).zip(grouped.chunks_exact(GROUP_CHANNELS * len)).take(scalar_groups)
    {
        let Ok(dst) = <&mut [i16; GROUP_SLOTS]>::try_from(dst) else { return false };
        for (c, row) in rows.chunks_exact(len).enumerate().take(GROUP_CHANNELS) {
            let v = window(row);
            for jj in 0..3 {
                let base = column_index(3 * c + jj, 0);
                for q in 0..TILE {
                    dst[base + q * BLOCK] = v[q * S + jj];
                }
            }
        }
    }
    for (k, row) in rest.chunks_exact(len).enumerate() {
        let c = groups * GROUP_CHANNELS + k;
        let v = window(row);
        for jj in 0..3 {
            let base = column_index(3 * c + jj, 0);
            for q in 0..TILE {
                cols[base + q * BLOCK] = v[q * S + jj];
            }
        }
    }
    true
}

/// Channels per group of [`im2col_k3`]: their 24 taps are three whole blocks.
const GROUP_CHANNELS: usize = 8;
/// Column slots of one group of [`im2col_k3`].
const GROUP_SLOTS: usize = 3 * BLOCK_VALUES;

/// `K3_LANES_BUT[j][b]`: the predicate (two bits per 16-bit lane) of block `b`'s lanes whose
/// tap `t mod 3` (for group tap `t = 8b + lane`) is not `j`.
#[cfg(all(target_arch = "arm", sfp_helium))]
const K3_LANES_BUT: [[u32; 3]; 3] = {
    let mut masks = [[0u32; 3]; 3];
    let mut t = 0;
    while t < 3 * BLOCK {
        let mut j = 0;
        while j < 3 {
            if t % 3 != j {
                masks[j][t / BLOCK] |= 0b11 << (2 * (t % BLOCK));
            }
            j += 1;
        }
        t += 1;
    }
    masks
};

/// [`im2col_k3`]'s whole groups of eight channels on MVE: per group, block of eight taps and
/// position, one gather of the block's eight inputs and one store of the slots they fill.
/// Lane `l` of block `b` is tap `t = 8b + l` of the group, input `(t mod 3) − 1 + position·S`
/// of its channel `t / 3`. Where the tile touches the padding (`left_in`/`right_in` false),
/// the first position's `t mod 3 = 0` lanes and the last one's `t mod 3 = 2` lanes are
/// predicated off, and a predicated MVE load writes zero to its inactive lanes: exactly the
/// zero padding. `false` (nothing written) where the offsets would not fit 16 bits.
#[cfg(all(target_arch = "arm", sfp_helium))]
#[inline(always)]
fn k3_gathers<A: Activation, const S: usize>(
    grouped: &[A],
    len: usize,
    p0: usize,
    (left_in, right_in): (bool, bool),
    cols: &mut [i16],
) -> bool {
    let size = core::mem::size_of::<A>();
    let groups = grouped.len() / (GROUP_CHANNELS * len).max(1);
    if (size != 1 && size != 2)
        || (GROUP_CHANNELS - 1) * len + 2 > u16::MAX as usize
        || cols.len() < groups * GROUP_SLOTS
    {
        return false;
    }
    // Each block's input offsets from the group's window start, and its predicates: every
    // lane, or (at the padding) the lanes of taps 1 and 2 first, of taps 0 and 1 last.
    let offsets: [u16; 3 * BLOCK] = core::array::from_fn(|t| ((t / 3) * len + t % 3) as u16);
    let first = if left_in { [!0; 3] } else { K3_LANES_BUT[0] };
    let last = if right_in { [!0; 3] } else { K3_LANES_BUT[2] };
    // The window's first input, `p0·S − 1`, of the group's first channel: one element before
    // `grouped` for the first tile, which only predicated-off lanes address.
    let start = grouped.as_ptr().cast::<u8>().wrapping_add(p0 * S * size).wrapping_sub(size);
    let (step, group_bytes) = (S * size, GROUP_CHANNELS * len * size);
    for (g, dst) in cols.chunks_exact_mut(GROUP_SLOTS).take(groups).enumerate() {
        let window = start.wrapping_add(g * group_bytes);
        for (b, block) in dst.chunks_exact_mut(BLOCK_VALUES).enumerate() {
            let offsets = &offsets[b * BLOCK..(b + 1) * BLOCK];
            // SAFETY: every active lane reads input `e = (p0 + q)·S + t mod 3 − 1` of channel
            // `8g + t / 3 < 8·groups`, and `0 ≤ e < len` there: `e < 0` only for `q = 0`,
            // `t mod 3 = 0`, `p0 = 0`, and `e ≥ len` only for `q = 3`, `t mod 3 = 2` (as
            // `im2col_k3` checked `(p0 + 3)·S < len`), lanes the predicates turn off; so every
            // read is inside `grouped`.
            unsafe { gather_block::<A, true>(window, offsets, step, [first[b], !0, !0, last[b]], block) };
        }
    }
    true
}

/// One block of a tile's columns by MVE gathers: slot `q·8 + l` of `block` gets the element
/// at byte `window + q·step + offsets[l]·size_of::<A>()` (widened), for positions `q < 4`;
/// lanes outside position `q`'s predicate `masks[q]` (two bits per lane) get zero, as a
/// predicated MVE load writes zero to its inactive lanes. With `EDGES` only the first and last
/// positions are predicated (the middle ones read every lane).
///
/// # Safety
/// Every address an active lane reads must be an element of one live `[A]` slice.
#[cfg(all(target_arch = "arm", sfp_helium))]
#[inline(always)]
unsafe fn gather_block<A: Activation, const EDGES: bool>(
    window: *const u8,
    offsets: &[u16],
    step: usize,
    masks: [u32; TILE],
    block: &mut [i16],
) {
    if offsets.len() < BLOCK || block.len() < BLOCK_VALUES {
        return;
    }
    // SAFETY: the caller vouches for the reads; `offsets` holds 8 halfwords and the stores
    // write the block's 32 slots (halfword aligned). It writes q0, q1 (d0–d3), P0 and `p`.
    unsafe {
        macro_rules! block_asm {
            ($load:literal, $load_t:literal, $scale:literal, $mid_pst:literal, $mid_load:literal) => {
                core::arch::asm!(
                    "vldrh.u16 q1, [{offsets}]",
                    "vmsr p0, {m0}",
                    "mov {p}, {x}",
                    "vpst",
                    concat!($load_t, " q0, [{p}, q1", $scale, "]"),
                    "vstrh.16 q0, [{dst}]",
                    "add {p}, {step}",
                    concat!($mid_pst, "{m1}\n", $mid_load, " q0, [{p}, q1", $scale, "]"),
                    "vstrh.16 q0, [{dst}, #16]",
                    "add {p}, {step}",
                    concat!($mid_pst, "{m2}\n", $mid_load, " q0, [{p}, q1", $scale, "]"),
                    "vstrh.16 q0, [{dst}, #32]",
                    "add {p}, {step}",
                    "vmsr p0, {m3}",
                    "vpst",
                    concat!($load_t, " q0, [{p}, q1", $scale, "]"),
                    "vstrh.16 q0, [{dst}, #48]",
                    offsets = in(reg) offsets.as_ptr(),
                    m0 = in(reg) masks[0],
                    m1 = in(reg) masks[1],
                    m2 = in(reg) masks[2],
                    m3 = in(reg) masks[3],
                    x = in(reg) window,
                    step = in(reg) step,
                    dst = in(reg) block.as_mut_ptr(),
                    p = out(reg) _,
                    out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                    options(nostack),
                )
            };
        }
        // The middle positions: `vmsr`/`vpst` before a predicated load, or a plain load (the
        // mask operand then only appears in a comment).
        match (core::mem::size_of::<A>() == 2, EDGES) {
            (true, false) => block_asm!("vldrh.u16", "vldrht.u16", ", uxtw #1", "vmsr p0, ", "vpst\nvldrht.u16"),
            (true, true) => block_asm!("vldrh.u16", "vldrht.u16", ", uxtw #1", "@ ", "vldrh.u16"),
            (false, false) => block_asm!("vldrb.s16", "vldrbt.s16", "", "vmsr p0, ", "vpst\nvldrbt.s16"),
            (false, true) => block_asm!("vldrb.s16", "vldrbt.s16", "", "@ ", "vldrb.s16"),
        }
    }
}

/// A tile's columns for one phase of a transposed convolution: tap `t = i·taps + tt` of tile
/// position `q` (phase output `m = tile·4 + q`) reads input `base + m − tt` of channel `i`, or
/// zero outside the input or past the phase's `outputs`.
#[inline(never)]
fn transposed_columns<A: Activation>(
    x: &[A],
    len: usize,
    cin: usize,
    (taps, base, outputs, tile): (usize, usize, usize, usize),
    cols: &mut [i16],
) {
    #[cfg(all(target_arch = "arm", sfp_helium))]
    if transposed_gathers(x, len, cin, (taps, base, outputs, tile), cols) {
        return;
    }
    for (i, row) in x.chunks_exact(len).take(cin).enumerate() {
        for tt in 0..taps {
            let slot = column_index(i * taps + tt, 0);
            for q in 0..TILE {
                let m = tile * TILE + q;
                let at = (base + m).checked_sub(tt).filter(|&l| l < len && m < outputs);
                cols[slot + q * BLOCK] = at.map_or(0, |l| row[l].widen() as i16);
            }
        }
    }
}

/// Whether every phase of the transposed convolution `s` on `len` inputs has whole blocks
/// of taps (a phase without taps too), as [`transposed_tiles`] needs.
fn phases_in_blocks(s: &Conv1dShape, len: usize) -> bool {
    let phases = s.stride.min(s.transpose_out_len(len));
    (0..phases).all(|r| (s.cin * phase_taps(s, r).1) % BLOCK == 0)
}

/// The columns of the tile at `p0`: the UNet's 1×1 and k3 shapes by their own copies, any
/// other by [`im2col`].
#[inline(always)]
fn columns<A: Activation>(s: &Conv1dShape, x: &[A], len: usize, out_len: usize, p0: usize, cols: &mut [i16]) {
    if !im2col_k1(s, x, len, p0, cols)
        && !im2col_k3::<A, 1>(s, x, len, p0, cols)
        && !im2col_k3::<A, 2>(s, x, len, p0, cols)
    {
        im2col(s, x, len, out_len, p0, cols);
    }
}

/// [`transposed_columns`] on MVE where a block of eight taps is whole channels (`taps`
/// divides 8): per block and position one gather, its out-of-range lanes (before or past the
/// input, or past the phase's outputs) predicated off, so zero. Lane `l` is tap `tt = l mod
/// taps` of the block's channel `l / taps`. `false` (nothing written) where it does not apply.
#[cfg(all(target_arch = "arm", sfp_helium))]
#[inline(always)]
fn transposed_gathers<A: Activation>(
    x: &[A],
    len: usize,
    cin: usize,
    (taps, base, outputs, tile): (usize, usize, usize, usize),
    cols: &mut [i16],
) -> bool {
    let blocks = (cin * taps) / BLOCK;
    if taps == 0
        || BLOCK % taps != 0
        || (cin * taps) % BLOCK != 0
        || BLOCK * len > u16::MAX as usize
        || x.len() < cin * len
        || cols.len() < blocks * BLOCK_VALUES
    {
        return false;
    }
    let size = core::mem::size_of::<A>();
    let channels = BLOCK / taps;
    // Lane l reads element `(l / taps)·len + base + m − tt` of the block's first channel,
    // `m = 4·tile + q`: from a window `taps − 1` elements before `base + m`.
    let offsets: [u16; BLOCK] = core::array::from_fn(|l| ((l / taps) * len + taps - 1 - l % taps) as u16);
    let masks: [u32; TILE] = core::array::from_fn(|q| {
        let m = tile * TILE + q;
        (0..BLOCK)
            .filter(|&l| m < outputs && base + m >= l % taps && base + m - l % taps < len)
            .fold(0, |bits, l| bits | 0b11 << (2 * l))
    });
    let start = x.as_ptr().cast::<u8>().wrapping_add((base + tile * TILE) * size).wrapping_sub((taps - 1) * size);
    for (b, block) in cols.chunks_exact_mut(BLOCK_VALUES).take(blocks).enumerate() {
        let window = start.wrapping_add(b * channels * len * size);
        // SAFETY: an active lane at position q reads element `e = base + m − tt` of channel
        // `b·8/taps + l/taps < cin`, with `0 ≤ e < len` (the masks keep only those lanes),
        // inside `x`.
        unsafe { gather_block::<A, false>(window, &offsets, size, masks, block) };
    }
    true
}

/// The convolutions' tile loop (whole blocks of taps): per tile of four positions and output
/// channel, `tile(o, p0, 1, sums, n)`, the sums of positions `p0 …` of which the first `n`
/// are outputs.
fn conv_tiles<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    cols: &mut [i16],
    mut tile: impl FnMut(usize, usize, usize, [i64; TILE], usize),
) {
    let taps = s.cin * s.kernel;
    let out_len = s.conv_out_len(len);
    let blocks = taps / BLOCK;
    let cols = &mut cols[..taps * TILE];
    for p0 in (0..out_len).step_by(TILE) {
        columns(s, x, len, out_len, p0, cols);
        let n = TILE.min(out_len - p0);
        let rows = s.cout.min(weight.len() / taps);
        let row = |o: usize| &weight[o * taps..(o + 1) * taps];
        let mut o = 0;
        while o + ROWS <= rows {
            let sums = tile_rows([row(o), row(o + 1), row(o + 2)], cols, blocks);
            for (r, total) in sums.into_iter().enumerate() {
                tile(o + r, p0, 1, total, n);
            }
            o += ROWS;
        }
        for o in o..rows {
            tile(o, p0, 1, tile_row(row(o), cols, blocks), n);
        }
    }
}

/// The transposed convolutions' loop (every phase in whole blocks: [`phases_in_blocks`]):
/// per phase `r`, output channel and tile of four of the phase's outputs,
/// `tile(o, first, stride, sums, n)` for positions `first + q·stride`, the first `n` outputs.
fn transposed_tiles<A: Activation>(
    s: &Conv1dShape,
    x: &[A],
    len: usize,
    weight: &[i8],
    (cols, gathered): (&mut [i16], &mut [i8]),
    mut tile: impl FnMut(usize, usize, usize, [i64; TILE], usize),
) {
    let out_len = s.transpose_out_len(len);
    for r in 0..s.stride.min(out_len) {
        let (j0, taps) = phase_taps(s, r);
        let outputs = (out_len - r).div_ceil(s.stride);
        let tiles = outputs.div_ceil(TILE);
        let width = s.cin * taps;
        if width == 0 {
            // A phase without taps: zeros.
            for o in 0..s.cout {
                for t in 0..tiles {
                    tile(o, r + t * TILE * s.stride, s.stride, [0; TILE], TILE.min(outputs - t * TILE));
                }
            }
            continue;
        }
        let cols = &mut cols[..width * TILE * tiles];
        // Phase output m reads input base + m − tt for its tap tt.
        let base = (r + s.padding - j0) / s.stride;
        for (t, chunk) in cols.chunks_exact_mut(width * TILE).enumerate() {
            transposed_columns(x, len, s.cin, (taps, base, outputs, t), chunk);
        }
        let gathered = &mut gathered[..width];
        for o in 0..s.cout {
            // The upsampling reads its weights in place; other shapes gather them first.
            let in_place = PairPhase::new(s, weight, o, (j0, taps));
            if in_place.is_none() {
                gather(s, weight, o, (j0, taps), gathered);
            }
            for (t, chunk) in cols.chunks_exact(width * TILE).enumerate() {
                let total = match &in_place {
                    Some(ph) => pair_phase_row(ph, chunk),
                    None => tile_row(gathered, chunk, width / BLOCK),
                };
                tile(o, r + t * TILE * s.stride, s.stride, total, TILE.min(outputs - t * TILE));
            }
        }
    }
}

/// `quant::requantize_activation` of every value: on MVE, where `shift` is in `1 ..= 30` and
/// the multiplier in `0 ..= 2^15` (the definition's 32-bit form, as the scalar path has it:
/// `|v · m| ≤ 2^30`), four values per step: a widening load, `vmul.i32` by the multiplier,
/// `vrshl.s32` by `−shift` (`(x + 2^(shift−1)) >> shift`, the definition's rounding), the
/// clamp to the activation's range and a narrowing store. The last `len mod 4` values, and
/// any other parameters, by the definition.
fn requantize_activations<A: Activation>(values: &mut [A], multiplier: i32, shift: i32) {
    #[allow(unused_mut)]
    let mut done = 0;
    #[cfg(all(target_arch = "arm", sfp_helium))]
    if quant::activation_requant_fits_i32(multiplier, shift) {
        let n = values.len() / 4;
        if n > 0 {
            // SAFETY: reads and writes back `4n ≤ values.len()` elements of `values` in place,
            // at their alignment (`vldrh`/`vstrh` need halfwords, `vldrb`/`vstrb` none). It
            // writes q0–q2 (d0–d5), `lr` (the low-overhead loop's counter) besides.
            unsafe {
                macro_rules! requant_asm {
                    ($load:literal, $store:literal) => {
                        core::arch::asm!(
                            "vdup.32 q1, {max}",
                            "vneg.s32 q2, q1",
                            "dls lr, {n}",
                            "2:",
                            $load,
                            "vmul.i32 q0, q0, {m}",
                            "vrshl.s32 q0, {neg_shift}",
                            "vmin.s32 q0, q0, q1",
                            "vmax.s32 q0, q0, q2",
                            $store,
                            "le lr, 2b",
                            max = in(reg) A::MAX,
                            m = in(reg) multiplier,
                            neg_shift = in(reg) -shift,
                            n = in(reg) n,
                            p = inout(reg) values.as_mut_ptr() => _,
                            out("lr") _,
                            out("d0") _, out("d1") _, out("d2") _, out("d3") _, out("d4") _, out("d5") _,
                            options(nostack),
                        )
                    };
                }
                if core::mem::size_of::<A>() == 2 {
                    requant_asm!("vldrh.s32 q0, [{p}]", "vstrh.32 q0, [{p}], #8");
                } else {
                    requant_asm!("vldrb.s32 q0, [{p}]", "vstrb.32 q0, [{p}], #4");
                }
            }
            done = 4 * n;
        }
    }
    CortexMDsp::requantize_activations(&mut values[done..], multiplier, shift);
}

/// `row[first + offsets[q]] = A::saturate(requantize(sums[q] + b, m, shift))` for a tile of
/// four, given `half = m · 2^(31 − shift)` and [`RequantTiles`]' bounds: `vadd` of the bias
/// (no overflow), `vqrdmulh` by `half` — `(2 · a · half + 2^31) >> 32 = ⌊(a · m +
/// 2^(shift − 1)) / 2^shift⌋`, the definition, and it saturates only for two `i32::MIN`
/// operands, which `half ≥ 0` rules out — the clamp to `[−MAX, MAX]`, one scatter store.
#[inline(always)]
fn requantize_tile<A: Activation>(
    sums: [i32; TILE],
    (b, half): (i32, i32),
    (row, first, offsets): (&mut [A], usize, &[u32; TILE]),
) {
    let last = first + offsets[TILE - 1] as usize;
    if last >= row.len() {
        return;
    }
    #[cfg(all(target_arch = "arm", sfp_helium))]
    // SAFETY: the scatter store writes `row[first + offsets[q]]`, each at most `last`, checked
    // inside `row` above (offsets are increasing); `offsets` is a `[u32; 4]` (word aligned, as
    // `vldrw` needs). The block writes q0, q1 (d0–d3) besides, and reads only its operands.
    unsafe {
        let dst = row.as_mut_ptr().add(first);
        macro_rules! tile_asm {
            ($store:literal) => {
                core::arch::asm!(
                    "vmov d0, {a0}, {a1}",
                    "vmov d1, {a2}, {a3}",
                    "vadd.i32 q0, q0, {b}",
                    "vqrdmulh.s32 q0, q0, {half}",
                    "vdup.32 q1, {max}",
                    "vmin.s32 q0, q0, q1",
                    "vneg.s32 q1, q1",
                    "vmax.s32 q0, q0, q1",
                    "vldrw.u32 q1, [{offsets}]",
                    $store,
                    a0 = in(reg) sums[0],
                    a1 = in(reg) sums[1],
                    a2 = in(reg) sums[2],
                    a3 = in(reg) sums[3],
                    b = in(reg) b,
                    half = in(reg) half,
                    max = in(reg) A::MAX,
                    offsets = in(reg) offsets.as_ptr(),
                    dst = in(reg) dst,
                    out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                    options(nostack),
                )
            };
        }
        if core::mem::size_of::<A>() == 2 {
            tile_asm!("vstrh.32 q0, [{dst}, q1, uxtw #1]");
        } else {
            tile_asm!("vstrb.32 q0, [{dst}, q1]");
        }
    }
    #[cfg(not(all(target_arch = "arm", sfp_helium)))]
    for (&acc, &off) in sums.iter().zip(offsets) {
        // vadd, then vqrdmulh: `(2 · a · half + 2^31) >> 32`, then the clamp.
        let a = acc.wrapping_add(b) as i64;
        let high = ((2 * a * half as i64 + (1 << 31)) >> 32) as i32;
        row[first + off as usize] = A::saturate_i32(high);
    }
}

/// [`Kernels::conv1d_dequant`] for a convolution of fewer than eight taps per output (the
/// first residual block's, `cin = D`) in whole tiles: each position's taps in a block of its
/// own (`cols[q·8 + t]`, which [`columns`] writes for `t < 8`), the tile's four loaded once,
/// predicated to `taps` lanes (`vctp`: inactive lanes read nothing and are zero); then per
/// output channel a predicated weight load (`taps` bytes), four `vmladav` and the output
/// stage on one vector. `false` (nothing written) where the shape, the coefficients
/// ([`elementwise::dequant_ok`]) or a slice do not qualify. Exact: `taps · 128 · 32768 < 2^31`.
fn short_conv_dequant<A: Activation>(
    s: &Conv1dShape,
    (x, len): (&[A], usize),
    weight: &[i8],
    (dequant, bias): (&[f32], &[f32]),
    out: &mut [f32],
    cols: &mut [i16],
) -> bool {
    let (taps, cout, out_len) = (s.cin * s.kernel, s.cout, s.conv_out_len(len));
    let fits = (1..BLOCK).contains(&taps)
        && cout > 0
        && out_len % TILE == 0
        && cols.len() >= BLOCK_VALUES
        && weight.len() >= cout * taps
        && out.len() >= cout * out_len
        && dequant.len() >= cout
        && bias.len() >= cout;
    if !fits || !elementwise::dequant_ok(&dequant[..cout], &bias[..cout]) {
        return false;
    }
    let cols = &mut cols[..BLOCK_VALUES];
    for p0 in (0..out_len).step_by(TILE) {
        columns(s, x, len, out_len, p0, cols);
        short_tile(&weight[..cout * taps], taps, cols, (&dequant[..cout], &bias[..cout]), (out, out_len, p0));
    }
    true
}

/// One tile of [`short_conv_dequant`]: `out[o·out_len + p0 + q]` for every row `o` of
/// `weight` (`taps` each, as many as `dequant` and `bias` hold) and position `q < 4`.
#[cfg(all(target_arch = "arm", sfp_helium))]
#[inline(never)]
fn short_tile(
    weight: &[i8],
    taps: usize,
    cols: &[i16],
    (dequant, bias): (&[f32], &[f32]),
    (out, out_len, p0): (&mut [f32], usize, usize),
) {
    let rows = dequant.len();
    let fits = (1..BLOCK).contains(&taps)
        && rows > 0
        && bias.len() == rows
        && weight.len() == rows * taps
        && cols.len() >= BLOCK_VALUES
        && p0 + TILE <= out_len
        && out.len() >= rows * out_len;
    if !fits {
        return;
    }
    // SAFETY: the four column loads read halfwords `8q … 8q + taps − 1` of `cols` (32 held,
    // checked above; halfword aligned as `vldrh` needs), the predicated weight loads
    // `taps` bytes of row `o` (`rows·taps = weight.len()`), the coefficient loads `rows`
    // floats of `dequant` and of `bias`; the stores write four floats at `o·out_len + p0`,
    // inside `out` (`p0 + 4 ≤ out_len`, `rows·out_len ≤ out.len()`), word aligned (an
    // `&mut [f32]`) as `vstrw` needs. It writes only its operands, `lr`, q0–q4 (d0–d9) and
    // the predicate, which the AAPCS does not preserve. No stack.
    unsafe {
        core::arch::asm!(
            "vctp.16 {taps}",
            "vpstttt",
            "vldrht.u16 q1, [{t}]",
            "vldrht.u16 q2, [{t}, #16]",
            "vldrht.u16 q3, [{t}, #32]",
            "vldrht.u16 q4, [{t}, #48]",
            "dls lr, lr",
            "2:",
            "vpst",
            "vldrbt.s16 q0, [r1]",
            "add r1, {taps}",
            "vmladav.s16 r0, q0, q1",
            "vmladav.s16 r2, q0, q2",
            "vmladav.s16 r4, q0, q3",
            "vmladav.s16 r8, q0, q4",
            // The FPU's doubleword moves, as in `dequantize4`.
            "vmov d0, r0, r2",
            "vmov d1, r4, r8",
            "ldr {t}, [{d}], #4",
            "vcvt.f32.s32 q0, q0",
            "vmul.f32 q0, q0, {t}",
            "ldr {t}, [{b}], #4",
            "vadd.f32 q0, q0, {t}",
            "vstrw.32 q0, [{o}]",
            "add {o}, {stride}",
            "le lr, 2b",
            taps = in(reg) taps,
            t = inout(reg) cols.as_ptr() => _,
            d = inout(reg) dequant.as_ptr() => _,
            b = inout(reg) bias.as_ptr() => _,
            o = inout(reg) out.as_mut_ptr().add(p0) => _,
            stride = in(reg) out_len * 4,
            // The widening `vldrb.s16` takes a low register; `vmladav` writes even ones.
            inout("r1") weight.as_ptr() => _,
            inout("lr") rows => _,
            out("r0") _,
            out("r2") _,
            out("r4") _,
            out("r8") _,
            out("d0") _, out("d1") _, out("d2") _, out("d3") _, out("d4") _,
            out("d5") _, out("d6") _, out("d7") _, out("d8") _, out("d9") _,
            options(nostack),
        );
    }
}

/// The portable twin of [`short_tile`]: the same sums and output stage, in Rust.
#[cfg(not(all(target_arch = "arm", sfp_helium)))]
fn short_tile(
    weight: &[i8],
    taps: usize,
    cols: &[i16],
    (dequant, bias): (&[f32], &[f32]),
    (out, out_len, p0): (&mut [f32], usize, usize),
) {
    let rows = weight.chunks_exact(taps).zip(dequant).zip(bias);
    for (o, ((w, &d), &b)) in rows.enumerate() {
        let acc: [i32; TILE] =
            core::array::from_fn(|q| w.iter().zip(&cols[q * BLOCK..]).map(|(&wv, &cv)| wv as i32 * cv as i32).sum());
        if let Some(Ok(dst)) = out.get_mut(o * out_len + p0..o * out_len + p0 + TILE).map(<&mut [f32; TILE]>::try_from)
        {
            elementwise::dequantize4(acc, (d, b), dst);
        }
    }
}

/// `dst[q] = quant::dequantize(total[q], d, b)` for one row's tile (`dst` its outputs): one
/// MVE vector where `vector` ([`elementwise::dequant_ok`]), the tile is whole and every sum
/// fits 32 bits.
#[inline(always)]
fn dequantize_sums(total: [i64; TILE], (d, b): (f32, f32), vector: bool, dst: &mut [f32]) {
    if let (true, Some(acc), Ok(dst)) = (vector, narrow(total), <&mut [f32; TILE]>::try_from(&mut *dst)) {
        return elementwise::dequantize4(acc, (d, b), dst);
    }
    for (v, &acc) in dst.iter_mut().zip(&total) {
        *v = quant::dequantize(acc, d, b);
    }
}

impl Kernels for CortexMHelium {
    type Fallback = CortexMDsp;

    fn conv1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        cols: &mut [i16],
        mut emit: impl FnMut(usize, usize, i64),
    ) {
        if (s.cin * s.kernel) % BLOCK != 0 {
            return CortexMDsp::conv1d_acc(s, x, len, weight, cols, emit);
        }
        conv_tiles(s, x, len, weight, cols, |o, p0, _, total, n| {
            for (q, &acc) in total.iter().enumerate().take(n) {
                emit(o, p0 + q, acc);
            }
        });
    }

    /// The output stage fused into the tile loop: each tile's four sums straight to
    /// `quant::dequantize`, one row's scale and bias at a time (no per-output closure).
    fn conv1d_dequant<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        (dequant, bias): (&[f32], &[f32]),
        out: &mut [f32],
        cols: &mut [i16],
    ) {
        let taps = s.cin * s.kernel;
        if taps < BLOCK && short_conv_dequant(s, (x, len), weight, (dequant, bias), out, cols) {
            return;
        }
        if taps % BLOCK != 0 {
            return CortexMDsp::conv1d_dequant(s, x, len, weight, (dequant, bias), out, cols);
        }
        let out_len = s.conv_out_len(len);
        let blocks = taps / BLOCK;
        let cols = &mut cols[..taps * TILE];
        let vector = elementwise::dequant_ok(&dequant[..s.cout.min(dequant.len())], &bias[..s.cout.min(bias.len())]);
        let rows = s.cout.min(weight.len() / taps).min(dequant.len()).min(bias.len());
        let row = |o: usize| &weight[o * taps..(o + 1) * taps];
        for p0 in (0..out_len).step_by(TILE) {
            columns(s, x, len, out_len, p0, cols);
            let tile = TILE.min(out_len - p0);
            let span = |o: usize| o * out_len + p0..o * out_len + p0 + tile;
            let mut o = 0;
            // Three rows per pass; a whole tile of sums that fit 32 bits is one MVE vector.
            while o + ROWS <= rows {
                let w = [row(o), row(o + 1), row(o + 2)];
                if vector && tile == TILE && blocks <= RUN_BLOCKS {
                    for (r, acc) in rows_block_loop(w, cols, blocks).into_iter().enumerate() {
                        if let Some(Ok(d)) = out.get_mut(span(o + r)).map(<&mut [f32; TILE]>::try_from) {
                            elementwise::dequantize4(acc, (dequant[o + r], bias[o + r]), d);
                        }
                    }
                } else {
                    for (r, total) in tile_rows(w, cols, blocks).into_iter().enumerate() {
                        if let Some(d) = out.get_mut(span(o + r)) {
                            dequantize_sums(total, (dequant[o + r], bias[o + r]), vector, d);
                        }
                    }
                }
                o += ROWS;
            }
            for o in o..rows {
                if let Some(d) = out.get_mut(span(o)) {
                    dequantize_sums(tile_row(row(o), cols, blocks), (dequant[o], bias[o]), vector, d);
                }
            }
        }
    }

    fn conv_transpose1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        (cols, gathered): (&mut [i16], &mut [i8]),
        mut emit: impl FnMut(usize, usize, i64),
    ) {
        if !phases_in_blocks(s, len) {
            return CortexMDsp::conv_transpose1d_acc(s, x, len, weight, (cols, gathered), emit);
        }
        transposed_tiles(s, x, len, weight, (cols, gathered), |o, first, step, total, n| {
            for (q, &acc) in total.iter().enumerate().take(n) {
                emit(o, first + q * step, acc);
            }
        });
    }

    /// The tile loops with the requantisation on MVE (`requantize_tile`) where
    /// `RequantTiles::new` allows it, else one output at a time.
    fn conv_requant<A: Activation>(
        s: &Conv1dShape,
        transposed: bool,
        x: &[A],
        len: usize,
        weight: &[i8],
        (bias, requant): (&[i32], &[i32]),
        out: &mut [A],
        (cols, gathered): (&mut [i16], &mut [i8]),
    ) {
        let (in_blocks, taps, out_len) = if transposed {
            let widest = (0..s.stride).map(|r| phase_taps(s, r).1).max().unwrap_or(0);
            (phases_in_blocks(s, len), s.cin * widest, s.transpose_out_len(len))
        } else {
            (s.cin * s.kernel % BLOCK == 0, s.cin * s.kernel, s.conv_out_len(len))
        };
        let Some(rq) = RequantTiles::new(s.cout, taps, (bias, requant)).filter(|_| in_blocks) else {
            let scratch = (cols, gathered);
            return crate::backend::conv_requant_by_outputs::<Self, A>(
                s,
                transposed,
                (x, len),
                weight,
                (bias, requant),
                out,
                scratch,
            );
        };
        let step = if transposed { s.stride } else { 1 };
        let offsets = [0, step, 2 * step, 3 * step].map(|v| v as u32);
        let tile = |o: usize, first: usize, _: usize, total: [i64; TILE], n: usize| {
            let Some(row) = out.get_mut(o * out_len..(o + 1) * out_len) else { return };
            let (b, m, shift) = (rq.bias[o], rq.requant[2 * o], rq.requant[2 * o + 1]);
            if n == TILE {
                // Each sum at most 2^30 in magnitude (`RequantTiles::new`): exact as `i32`.
                let sums = total.map(|t| t as i32);
                requantize_tile(sums, (b, m << (31 - shift)), (row, first, &offsets));
                return;
            }
            for (q, &acc) in total.iter().enumerate().take(n) {
                if let Some(v) = row.get_mut(first + q * step) {
                    *v = quant::requantize_accumulator(acc + b as i64, m, shift);
                }
            }
        };
        if transposed {
            transposed_tiles(s, x, len, weight, (cols, gathered), tile);
        } else {
            conv_tiles(s, x, len, weight, cols, tile);
        }
    }

    fn linear_acc(weight: &[i8], x: &[i16], scratch: &mut [i16], mut emit: impl FnMut(usize, i64)) {
        let n = x.len();
        let blocks = n / BLOCK;
        if n % BLOCK != 0 || !(1..=RUN_BLOCKS).contains(&blocks) {
            // Rows that are not whole blocks, or longer than one run: the DSP kernel.
            return CortexMDsp::linear_acc(weight, x, scratch, emit);
        }
        // Every FiLM projection of the default policy: two rows per pass over `x`, one run.
        let mut pairs = weight.chunks_exact(2 * n);
        let mut o = 0;
        for pair in pairs.by_ref() {
            let (a, b) = row_pair(&pair[..n], &pair[n..], x, blocks);
            emit(o, a as i64);
            emit(o + 1, b as i64);
            o += 2;
        }
        if let Some(w) = pairs.remainder().get(..n) {
            emit(o, row_pair(w, w, x, blocks).0 as i64);
        }
    }

    /// Four rows per pass (`row_quad`) and their output stage on one MVE vector
    /// (`elementwise::film4`) where the rows are one run of whole blocks and the
    /// coefficients tame; else the default.
    fn linear_dequant(
        weight: &[i8],
        x: &[i16],
        scratch: &mut [i16],
        (dequant, bias): (&[f32], &[f32]),
        scale: f32,
        out: &mut [f32],
    ) {
        let n = x.len();
        let blocks = n / BLOCK;
        let rows = out.len().min(dequant.len()).min(bias.len()).min(weight.len() / n.max(1));
        let vector = n % BLOCK == 0
            && (1..=RUN_BLOCKS).contains(&blocks)
            && elementwise::dequant_ok(&dequant[..rows], &bias[..rows])
            && elementwise::dequant_ok(&[scale], &[]);
        if !vector {
            return crate::backend::linear_dequant_by_rows::<Self>(weight, x, scratch, (dequant, bias), scale, out);
        }
        let row = |o: usize| &weight[o * n..(o + 1) * n];
        let mut o = 0;
        while o + 4 <= rows {
            let sums = row_quad([row(o), row(o + 1), row(o + 2), row(o + 3)], x, blocks);
            let coefficients = (&dequant[o..o + 4], &bias[o..o + 4]);
            if let (Ok(d), Ok(b), Ok(v)) =
                (coefficients.0.try_into(), coefficients.1.try_into(), (&mut out[o..o + 4]).try_into())
            {
                elementwise::film4(sums, (d, b), scale, v);
            }
            o += 4;
        }
        for o in o..rows {
            let acc = row_pair(row(o), row(o), x, blocks).0;
            out[o] = quant::film_dequantize(acc as i64, dequant[o], scale, bias[o]);
        }
    }

    /// Four values per step on MVE where the 32-bit form is exact (see the module's
    /// `requantize_activations`).
    fn requantize_activations<A: Activation>(values: &mut [A], multiplier: i32, shift: i32) {
        requantize_activations(values, multiplier, shift);
    }

    fn mish_film_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        len: usize,
        (scale, bias): (&[f32], &[f32]),
        inv_scale: f32,
        out: &mut [A],
    ) {
        if len == elementwise::LANES {
            // One row per vector (the 128-channel blocks): one pass over every row.
            let rows = (out.len().min(e.len()) / len).min(scale.len()).min(bias.len());
            let n = rows * len;
            let term = Term::FilmRows4(&scale[..rows], &bias[..rows]);
            return elementwise::pass(mish, &e[..n], term, inv_scale, &mut out[..n]);
        }
        if len == 0 {
            return;
        }
        for (((q_row, e_row), &s), &b) in out.chunks_exact_mut(len).zip(e.chunks_exact(len)).zip(scale).zip(bias) {
            elementwise::pass(mish, e_row, Term::Film(s, b), inv_scale, q_row);
        }
    }

    fn mish_residual_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        residual: &[f32],
        inv_scale: f32,
        out: &mut [A],
    ) {
        elementwise::pass(mish, e, Term::Residual(residual), inv_scale, out);
    }

    fn mish_identity_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        (x, in_scale): (&[A], f32),
        inv_scale: f32,
        out: &mut [A],
    ) {
        elementwise::pass(mish, e, Term::Identity(x, in_scale), inv_scale, out);
    }
}

#[cfg(test)]
mod tests {
    use std::vec;
    use std::vec::Vec;

    use super::*;
    use crate::testing::integer::check_conv;

    // The kernels against the references on random shapes: the integer conformance suite
    // (`testing::integer_kernel_conformance!`, its `cortex_m_helium` instance in `backend/mod.rs`).

    /// One case through the suite's check: every output exactly once, the reference's value.
    fn check<A: Activation>(s: &Conv1dShape, len: usize, x: &[A], w: &[i8], transpose: bool) {
        check_conv::<CortexMHelium, A>(&(*s, len, x.to_vec(), w.to_vec()), transpose).unwrap();
    }

    #[test]
    fn the_layout_puts_every_tap_of_every_position_in_its_own_slot() {
        let taps = 24;
        let mut slots: Vec<usize> = (0..taps).flat_map(|t| (0..TILE).map(move |q| column_index(t, q))).collect();
        slots.sort_unstable();
        assert_eq!(slots, (0..taps * TILE).collect::<Vec<_>>());
    }

    #[test]
    fn rows_longer_than_one_run_at_the_extremes_stay_exact() {
        // cin·k = 3·256 = 768 taps: twelve runs' worth of blocks at -128 · -32767.
        let s = Conv1dShape { cin: 256, cout: 2, kernel: 3, stride: 1, padding: 1 };
        let len = 6;
        check(&s, len, &vec![-32767i16; s.cin * len], &vec![-128i8; s.cout * s.cin * 3], false);
    }

    #[test]
    fn the_unets_upsampling_takes_the_vector_path_and_stays_exact() {
        // ConvTranspose1d(c, c, 4, stride 2, padding 1): two taps per phase, 2c taps per output.
        for (c, len) in [(64usize, 4usize), (32, 8), (8, 5)] {
            let s = Conv1dShape { cin: c, cout: c, kernel: 4, stride: 2, padding: 1 };
            assert_eq!((s.cin * phase_taps(&s, 0).1) % BLOCK, 0);
            let x: Vec<i16> = (0..c * len).map(|i| ((i * 7919) % 65535) as i16).collect();
            let w: Vec<i8> = (0..c * c * 4).map(|i| ((i * 31) % 255) as i8).collect();
            check(&s, len, &x, &w, true);
        }
    }
}
