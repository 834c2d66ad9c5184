//! A backend's integer kernels against [`Reference`] on pseudo-random cases (and its
//! quantised element-wise passes against the trait's definitions, [`check_elementwise_passes`]), `no_std` and in
//! caller-given memory: what the `kernel-check` firmware runs on the target itself (QEMU in CI),
//! where the property tests (host only) cannot go, so that the inline assembly of
//! [`super::CortexMDsp`] is checked output for output on random shapes, not only on the
//! default policy's. The host tests run the same cases on every backend.
//!
//! Cases cycle through: the UNet's own convolutions (k 3, stride 1, padding 1, channels in
//! fours), any convolution, deep convolutions (more taps than one `i32` run holds), transposed
//! convolutions and Linear rows, each with `i16` and `i8` activations; a quarter of the values
//! are at the extremes of their range, where an accumulator without runs would overflow. Every
//! convolution case also runs the fused f32 output stage (`conv1d_dequant`) on random scales.

use core::fmt;

use super::{conv_scratch, Kernels, Reference};
use crate::backend::Conv1dShape;
use crate::noise::GaussianNoise;
use crate::quant::Activation;

/// Bytes of memory [`check_integer_kernels`] needs for any case it draws.
pub const MEMORY_BYTES: usize = 40 * 1024;
/// Most inputs of a Linear case.
const MAX_LINEAR_INPUTS: usize = 600;

/// Which kernel a case exercises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelKind {
    /// `Kernels::conv1d_acc`.
    Conv,
    /// `Kernels::conv_transpose1d_acc`.
    Transposed,
    /// `Kernels::linear_acc` (`shape.cout` rows of `shape.cin` inputs).
    Linear,
}

/// Why a check failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelCheckError {
    /// An output differs from the reference's.
    Mismatch {
        /// The case number.
        case: u32,
        /// The kernel.
        kernel: KernelKind,
        /// The case's shape.
        shape: Conv1dShape,
        /// Its input length.
        len: usize,
        /// Output channel and position.
        at: (usize, usize),
        /// The reference's accumulator.
        expected: i64,
        /// The backend's.
        found: i64,
    },
    /// An output of a fused f32 output stage (`Kernels::conv1d_dequant`, run on every
    /// convolution case, or `Kernels::linear_dequant`, on every Linear case) differs in any
    /// bit from the reference's accumulator through the stage's definition.
    OutputStage {
        /// The case number.
        case: u32,
        /// The kernel (`Conv`: `conv1d_dequant`, `Linear`: `linear_dequant`).
        kernel: KernelKind,
        /// The case's shape.
        shape: Conv1dShape,
        /// Its input length.
        len: usize,
        /// Output channel and position.
        at: (usize, usize),
        /// What the reference's accumulator gives, as f32 bits.
        expected: u32,
        /// The backend's, as f32 bits.
        found: u32,
    },
    /// An output was emitted other than exactly once (`times`).
    Emitted {
        /// The case number.
        case: u32,
        /// The kernel.
        kernel: KernelKind,
        /// Output channel and position.
        at: (usize, usize),
        /// How often it was emitted.
        times: u8,
    },
    /// An output of a quantised residual block's element-wise pass (`Kernels::
    /// mish_film_quantize` and its two residual forms) differs from the trait's definition.
    Elementwise {
        /// The case number.
        case: u32,
        /// The pass.
        pass: Pass,
        /// The output's index.
        index: usize,
        /// What the definition gives.
        expected: i32,
        /// What the backend gives.
        found: i32,
    },
    /// The memory given is smaller than the case needs (see [`MEMORY_BYTES`]).
    Memory {
        /// The case number.
        case: u32,
        /// Bytes it needs.
        needed: usize,
    },
    /// An output of the fused requantisation (`Kernels::conv_requant`, run on every
    /// convolution and transposed convolution case) differs from the reference's accumulator
    /// through `quant::requantize` and saturation.
    Requant {
        /// The case number.
        case: u32,
        /// The kernel.
        kernel: KernelKind,
        /// The case's shape.
        shape: Conv1dShape,
        /// Its input length.
        len: usize,
        /// Output channel and position.
        at: (usize, usize),
        /// What the reference's accumulator gives.
        expected: i32,
        /// The backend's.
        found: i32,
    },
}

impl fmt::Display for KernelCheckError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            KernelCheckError::Mismatch { case, kernel, shape, len, at, expected, found } => write!(
                f,
                "case {case} ({kernel:?}, {shape:?}, len {len}): output {at:?} is {found}, the reference gives {expected}"
            ),
            KernelCheckError::OutputStage { case, kernel, shape, len, at, expected, found } => write!(
                f,
                "case {case} ({} output stage, {shape:?}, len {len}): output {at:?} is {:e}, the reference gives {:e}",
                if *kernel == KernelKind::Linear { "linear_dequant" } else { "conv1d_dequant" },
                f32::from_bits(*found),
                f32::from_bits(*expected)
            ),
            KernelCheckError::Requant { case, kernel, shape, len, at, expected, found } => write!(
                f,
                "case {case} (conv_requant, {kernel:?}, {shape:?}, len {len}): output {at:?} is {found}, the reference gives {expected}"
            ),
            KernelCheckError::Emitted { case, kernel, at, times } => {
                write!(f, "case {case} ({kernel:?}): output {at:?} emitted {times} times")
            }
            KernelCheckError::Elementwise { case, pass, index, expected, found } => write!(
                f,
                "case {case} ({pass:?}): output {index} is {found}, the definition gives {expected}"
            ),
            KernelCheckError::Memory { case, needed } => write!(f, "case {case} needs {needed} bytes of memory"),
        }
    }
}

/// Runs `cases` cases drawn from `seed` on backend `K`, each against [`Reference`]; `memory`
/// holds at least [`MEMORY_BYTES`] bytes. Returns the number of outputs compared.
pub fn check_integer_kernels<K: Kernels>(seed: u64, cases: u32, memory: &mut [u64]) -> Result<u64, KernelCheckError> {
    let mut rng = GaussianNoise::new(seed);
    let mut compared = 0;
    for case in 0..cases {
        let (kernel, shape, len) = draw_case(&mut rng, case);
        compared += if case % 2 == 0 {
            run_case::<K, i16>(&mut rng, case, kernel, &shape, len, memory)?
        } else {
            run_case::<K, i8>(&mut rng, case, kernel, &shape, len, memory)?
        };
    }
    Ok(compared)
}

/// Which element-wise pass of a quantised residual block a case exercises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pass {
    /// `Kernels::mish_film_quantize`.
    Film,
    /// `Kernels::mish_residual_quantize`.
    Residual,
    /// `Kernels::mish_identity_quantize`.
    Identity,
    /// `Kernels::requantize_activations` (the skip concatenation's), on the case's
    /// activations.
    Requantize,
}

/// Most values of an element-wise case.
const MAX_PASS_VALUES: usize = 480;

/// Runs `cases` cases of the quantised residual block's element-wise passes on backend `K`,
/// each against the `Kernels` trait's definitions ([`Portable`](super::Portable) keeps them):
/// rows of 4, 8, 16 and odd lengths, Mish inputs across the table and at its ends, NaN,
/// infinities, zeros and subnormals, FiLM coefficients and scales from tiny to huge (where a
/// vector backend must fall back), `i16` and `i8` outputs; the Mish table is the exporter's.
/// `memory` holds at least [`MEMORY_BYTES`] bytes. Returns the number of outputs compared.
pub fn check_elementwise_passes<K: Kernels>(
    seed: u64,
    cases: u32,
    mut memory: &mut [u64],
) -> Result<u64, KernelCheckError> {
    use crate::quant::MishTable;
    let n = MAX_PASS_VALUES;
    let memory = &mut memory;
    let (Some(table), Some(e), Some(r), Some(film)) = (
        carve::<f32>(memory, MishTable::LEN),
        carve::<f32>(memory, n),
        carve::<f32>(memory, n),
        carve::<f32>(memory, n),
    ) else {
        return Err(KernelCheckError::Memory { case: 0, needed: MEMORY_BYTES });
    };
    let (Some(x16), Some(got16), Some(want16), Some(x8), Some(got8), Some(want8)) = (
        carve::<i16>(memory, n),
        carve::<i16>(memory, n),
        carve::<i16>(memory, n),
        carve::<i8>(memory, n),
        carve::<i8>(memory, n),
        carve::<i8>(memory, n),
    ) else {
        return Err(KernelCheckError::Memory { case: 0, needed: MEMORY_BYTES });
    };
    for (j, v) in table.iter_mut().enumerate() {
        *v = MishTable::entry(j);
    }
    let Ok(table) = <&[f32; MishTable::LEN]>::try_from(&*table) else {
        return Err(KernelCheckError::Memory { case: 0, needed: MEMORY_BYTES });
    };
    let mish = MishTable::new(table);
    let mut rng = GaussianNoise::new(seed);
    let mut compared = 0;
    for case in 0..cases {
        let len = [4, 4, 8, 16, between(&mut rng, 1, 20)][below(&mut rng, 5)];
        let rows = between(&mut rng, 1, n / 20);
        let count = len * rows;
        for v in e[..count].iter_mut() {
            *v = mish_input(&mut rng);
        }
        for v in r[..count].iter_mut().chain(film[..2 * rows].iter_mut()) {
            *v = coefficient(&mut rng);
        }
        let (inv, in_scale) = (coefficient(&mut rng).abs(), coefficient(&mut rng).abs());
        let pass = [Pass::Film, Pass::Residual, Pass::Identity][case as usize % 3];
        let (film, e, r) = (film[..2 * rows].split_at(rows), &e[..count], &r[..count]);
        let mismatch = if case % 2 == 0 {
            for v in x16[..count].iter_mut() {
                *v = value(&mut rng, i16::MAX as i32) as i16;
            }
            let outs = (&mut got16[..count], &mut want16[..count]);
            run_pass::<K, super::Portable, i16>(&mish, pass, (e, len, film, r, (&x16[..count], in_scale)), inv, outs)
        } else {
            for v in x8[..count].iter_mut() {
                *v = value(&mut rng, i8::MAX as i32) as i8;
            }
            let outs = (&mut got8[..count], &mut want8[..count]);
            run_pass::<K, super::Portable, i8>(&mish, pass, (e, len, film, r, (&x8[..count], in_scale)), inv, outs)
        };
        if let Some((index, expected, found)) = mismatch {
            return Err(KernelCheckError::Elementwise { case, pass, index, expected, found });
        }
        // The same activations requantised, as a skip concatenation does.
        let pair = requant_pair(&mut rng);
        let mismatch = if case % 2 == 0 {
            if below(&mut rng, 4) == 0 {
                x16[0] = i16::MIN;
                x16[count - 1] = i16::MAX;
            }
            requantize_case::<K, i16>(&x16[..count], pair, &mut got16[..count])
        } else {
            requantize_case::<K, i8>(&x8[..count], pair, &mut got8[..count])
        };
        if let Some((index, expected, found)) = mismatch {
            return Err(KernelCheckError::Elementwise { case, pass: Pass::Requantize, index, expected, found });
        }
        compared += 2 * count as u64;
    }
    Ok(compared)
}

/// A fixed-point `(multiplier, shift)`: mostly what the exporter writes for a concatenation
/// (shift `1 ..= 30`), sometimes the largest multiplier, 0 or 1, or a shift past 30 (the
/// 64-bit definition's range).
fn requant_pair(rng: &mut GaussianNoise) -> (i32, i32) {
    let m = between(rng, 0, crate::quant::MAX_MULTIPLIER as usize) as i32;
    let shift = between(rng, 1, 30) as i32;
    if below(rng, 4) != 0 {
        return (m, shift);
    }
    const MULTIPLIERS: [i32; 3] = [0, 1, crate::quant::MAX_MULTIPLIER];
    const SHIFTS: [i32; 5] = [1, 30, 31, 40, crate::quant::MAX_SHIFT];
    (
        [MULTIPLIERS[below(rng, MULTIPLIERS.len())], m][below(rng, 2)],
        [SHIFTS[below(rng, SHIFTS.len())], shift][below(rng, 2)],
    )
}

/// `K::requantize_activations` of a copy of `x` in `got` against `quant::requantize_activation`;
/// the first output that differs, as `(index, expected, found)`.
fn requantize_case<K: Kernels, A: Activation>(
    x: &[A],
    (m, shift): (i32, i32),
    got: &mut [A],
) -> Option<(usize, i32, i32)> {
    got.copy_from_slice(x);
    K::requantize_activations(got, m, shift);
    x.iter().zip(got.iter()).enumerate().find_map(|(i, (&v, &found))| {
        let expected = crate::quant::requantize_activation(v, m, shift);
        (expected.widen() != found.widen()).then(|| (i, expected.widen(), found.widen()))
    })
}

/// The inputs of one element-wise case: values, row length, FiLM (scales, biases), the
/// residual convolution's outputs, the identity residual's input and scale.
type PassInputs<'a, A> = (&'a [f32], usize, (&'a [f32], &'a [f32]), &'a [f32], (&'a [A], f32));

/// Runs `pass` with backend `K` into `got` and with `D` (the definitions) into `want`; the
/// first output that differs, as `(index, want, got)`.
fn run_pass<K: Kernels, D: Kernels, A: Activation>(
    mish: &crate::quant::MishTable<'_>,
    pass: Pass,
    (e, len, film, r, x): PassInputs<'_, A>,
    inv: f32,
    (got, want): (&mut [A], &mut [A]),
) -> Option<(usize, i32, i32)> {
    match pass {
        Pass::Film => {
            K::mish_film_quantize(mish, e, len, film, inv, got);
            D::mish_film_quantize(mish, e, len, film, inv, want);
        }
        Pass::Residual => {
            K::mish_residual_quantize(mish, e, r, inv, got);
            D::mish_residual_quantize(mish, e, r, inv, want);
        }
        Pass::Identity => {
            K::mish_identity_quantize(mish, e, x, inv, got);
            D::mish_identity_quantize(mish, e, x, inv, want);
        }
        // Checked on its own by `requantize_case`.
        Pass::Requantize => return None,
    }
    let first = got.iter().zip(&*want).position(|(g, w)| g.widen() != w.widen())?;
    Some((first, want[first].widen(), got[first].widen()))
}

/// A Mish input: mostly across the table, one in four at its ends, a special or a subnormal.
fn mish_input(rng: &mut GaussianNoise) -> f32 {
    use crate::quant::MishTable;
    let step = 1.0 / MishTable::PER_UNIT;
    match below(rng, 16) {
        0 => [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.0, 1e-40, -1e-40, 1e30][below(rng, 8)],
        1 => MishTable::LOW + [0.0, step, -1e-6, 1e-6, step - 1e-6][below(rng, 5)],
        2 => MishTable::HIGH - [0.0, step, 1e-6, -1e-6, step + 1e-6][below(rng, 5)],
        3 => 20.0 * rng.next_gaussian(),
        _ => 3.0 * rng.next_gaussian(),
    }
}

/// A coefficient or scale: mostly of order one, sometimes 0, tiny, huge or subnormal.
fn coefficient(rng: &mut GaussianNoise) -> f32 {
    match below(rng, 12) {
        0 => 0.0,
        1 => [1e-30, -1e-25, 1e30, 3e20, 1e-42, 2.0e-19][below(rng, 6)],
        2 => 300.0 * rng.next_gaussian(),
        _ => rng.next_gaussian(),
    }
}

/// A value in `0..n`.
fn below(rng: &mut GaussianNoise, n: usize) -> usize {
    ((rng.next_u32() as u64 * n as u64) >> 32) as usize
}

/// A value in `lo..=hi`.
fn between(rng: &mut GaussianNoise, lo: usize, hi: usize) -> usize {
    lo + below(rng, hi - lo + 1)
}

/// Case `case`'s kernel, shape and input length (the kind cycles with the case number).
fn draw_case(rng: &mut GaussianNoise, case: u32) -> (KernelKind, Conv1dShape, usize) {
    match (case / 2) % 5 {
        0 => {
            let shape = Conv1dShape {
                cin: 4 * between(rng, 1, 8),
                cout: between(rng, 1, 12),
                kernel: 3,
                // The residual blocks' stride 1 and the downsampling's 2.
                stride: between(rng, 1, 2),
                padding: 1,
            };
            (KernelKind::Conv, shape, between(rng, 1, 24))
        }
        1 => loop {
            let kernel = [1, 2, 3, 5][below(rng, 4)];
            let (stride, padding) = (between(rng, 1, 2), below(rng, kernel / 2 + 1));
            let shape = Conv1dShape { cin: between(rng, 1, 24), cout: between(rng, 1, 12), kernel, stride, padding };
            let len = between(rng, 1, 24);
            if len + 2 * padding >= kernel {
                break (KernelKind::Conv, shape, len);
            }
        },
        // More than 127 groups of taps: the i32 runs split.
        2 => {
            let shape =
                Conv1dShape { cin: between(rng, 100, 160), cout: between(rng, 1, 3), kernel: 5, stride: 1, padding: 2 };
            (KernelKind::Conv, shape, between(rng, 1, 8))
        }
        // The UNet's upsampling (kernel 4, stride 2: a kernel of its own on some backends).
        3 if below(rng, 2) == 0 => {
            let shape =
                Conv1dShape { cin: between(rng, 1, 40), cout: between(rng, 1, 12), kernel: 4, stride: 2, padding: 1 };
            (KernelKind::Transposed, shape, between(rng, 1, 12))
        }
        3 => loop {
            let kernel = between(rng, 1, 5);
            let (stride, padding) = (between(rng, 1, 3), below(rng, kernel));
            let shape = Conv1dShape { cin: between(rng, 1, 20), cout: between(rng, 1, 12), kernel, stride, padding };
            let len = between(rng, 1, 16);
            if (len - 1) * stride + kernel > 2 * padding {
                break (KernelKind::Transposed, shape, len);
            }
        },
        _ => {
            let shape = Conv1dShape {
                cin: between(rng, 1, MAX_LINEAR_INPUTS),
                cout: between(rng, 1, 9),
                kernel: 1,
                stride: 1,
                padding: 0,
            };
            (KernelKind::Linear, shape, 1)
        }
    }
}

/// A value over `[-max, max]`, at an extreme one time in four.
fn value(rng: &mut GaussianNoise, max: i32) -> i32 {
    match below(rng, 8) {
        0 => max,
        1 => -max,
        _ => between(rng, 0, 2 * max as usize) as i32 - max,
    }
}

/// Carves `n` elements of `T` off the front of `memory` (in whole `u64`s).
fn carve<'m, T: bytemuck::Pod>(memory: &mut &'m mut [u64], n: usize) -> Option<&'m mut [T]> {
    let words = (n * core::mem::size_of::<T>()).div_ceil(8);
    if memory.len() < words {
        return None;
    }
    let (head, tail) = core::mem::take(memory).split_at_mut(words);
    *memory = tail;
    bytemuck::cast_slice_mut::<u64, T>(head).get_mut(..n)
}

fn run_case<K: Kernels, A: Activation>(
    rng: &mut GaussianNoise,
    case: u32,
    kernel: KernelKind,
    s: &Conv1dShape,
    len: usize,
    memory: &mut [u64],
) -> Result<u64, KernelCheckError> {
    let (inputs, weights, out_len, scratch) = match kernel {
        KernelKind::Conv => (s.cin * len, s.cout * s.cin * s.kernel, s.conv_out_len(len), conv_scratch(s, len, false)),
        KernelKind::Transposed => {
            (s.cin * len, s.cout * s.cin * s.kernel, s.transpose_out_len(len), conv_scratch(s, len, true))
        }
        KernelKind::Linear => {
            (s.cin, s.cout * s.cin, 1, super::ConvScratch { f32_words: 0, columns: s.cin, gathered_bytes: 0 })
        }
    };
    let outputs = s.cout * out_len;
    let sizes = [
        inputs * core::mem::size_of::<A>(),
        weights + 3,
        8 * outputs,
        outputs,
        2 * scratch.columns,
        scratch.gathered_bytes,
        4 * outputs,
        outputs * core::mem::size_of::<A>(),
    ];
    let needed = sizes.iter().map(|b| b.div_ceil(8) * 8).sum();
    let available = 8 * memory.len();
    let too_small = KernelCheckError::Memory { case, needed };
    if needed > available {
        return Err(too_small);
    }
    let mut rest = memory;
    let x = carve::<A>(&mut rest, inputs).ok_or(too_small)?;
    // One case in four with the weights 1 to 3 bytes off a word boundary: the paths of kernels
    // that load aligned weight words where they can and unaligned ones elsewhere.
    let offset = if below(rng, 4) == 0 { between(rng, 1, 3) } else { 0 };
    let w = carve::<i8>(&mut rest, weights + 3).ok_or(too_small)?;
    let w = w.get_mut(offset..offset + weights).ok_or(too_small)?;
    let expected = carve::<i64>(&mut rest, outputs).ok_or(too_small)?;
    let seen = carve::<u8>(&mut rest, outputs).ok_or(too_small)?;
    let cols = carve::<i16>(&mut rest, scratch.columns).ok_or(too_small)?;
    let gathered = carve::<i8>(&mut rest, scratch.gathered_bytes).ok_or(too_small)?;
    let dequantized = carve::<f32>(&mut rest, outputs).ok_or(too_small)?;
    let requantized = carve::<A>(&mut rest, outputs).ok_or(too_small)?;
    for v in x.iter_mut() {
        *v = A::saturate(value(rng, A::MAX) as i64);
    }
    for v in w.iter_mut() {
        // The exporter writes ±127; a blob may hold −128.
        *v = match below(rng, 8) {
            0 => -128,
            _ => value(rng, 127) as i8,
        };
    }
    seen.fill(0);
    // The linear kernels take 16-bit inputs.
    let mut wide = [0i16; MAX_LINEAR_INPUTS];
    let wide = wide.get_mut(..s.cin).ok_or(too_small)?;
    for (d, v) in wide.iter_mut().zip(x.iter()) {
        *d = v.widen() as i16;
    }
    match kernel {
        KernelKind::Conv => Reference::conv1d_acc(s, x, len, w, &mut [], |o, p, a| expected[o * out_len + p] = a),
        KernelKind::Transposed => {
            Reference::conv_transpose1d_acc(s, x, len, w, (&mut [], &mut []), |o, p, a| expected[o * out_len + p] = a)
        }
        KernelKind::Linear => Reference::linear_acc(w, wide, &mut [], |o, a| expected[o] = a),
    }
    let mut mismatch = None;
    let mut check = |o: usize, p: usize, acc: i64| {
        let at = o * out_len + p;
        if let (Some(e), Some(n)) = (expected.get(at), seen.get_mut(at)) {
            *n = n.saturating_add(1);
            if *e != acc && mismatch.is_none() {
                mismatch = Some(KernelCheckError::Mismatch {
                    case,
                    kernel,
                    shape: *s,
                    len,
                    at: (o, p),
                    expected: *e,
                    found: acc,
                });
            }
        }
    };
    match kernel {
        KernelKind::Conv => K::conv1d_acc(s, x, len, w, cols, &mut check),
        KernelKind::Transposed => K::conv_transpose1d_acc(s, x, len, w, (cols, gathered), &mut check),
        KernelKind::Linear => K::linear_acc(w, wide, cols, |o, a| check(o, 0, a)),
    }
    if let Some(e) = mismatch {
        return Err(e);
    }
    if let Some(at) = seen.iter().position(|&n| n != 1) {
        return Err(KernelCheckError::Emitted { case, kernel, at: (at / out_len, at % out_len), times: seen[at] });
    }
    if kernel == KernelKind::Linear {
        check_film::<K>(rng, (case, s), (w, wide), (expected, dequantized), cols)?;
        return Ok(2 * outputs as u64);
    }
    check_requant::<K, A>(rng, (case, kernel), (s, len), (x, w), (expected, requantized), (cols, gathered))?;
    if kernel == KernelKind::Conv {
        check_dequant::<K, A>(rng, case, (s, len), (x, w), (expected, dequantized), cols)?;
        return Ok(3 * outputs as u64);
    }
    Ok(2 * outputs as u64)
}

/// `K::conv_requant` against the reference's accumulators (in `accs`) through
/// `quant::requantize` and saturation, with random biases and fixed-point pairs: mostly of
/// the kinds the exporter writes, in some rows extremes (biases at ±2^30 and `i32`'s ends,
/// shifts outside `17 ..= 31`, the largest multiplier) that take other paths on some
/// backends; `out` is scratch.
fn check_requant<K: Kernels, A: Activation>(
    rng: &mut GaussianNoise,
    (case, kernel): (u32, KernelKind),
    (s, len): (&Conv1dShape, usize),
    (x, w): (&[A], &[i8]),
    (accs, out): (&[i64], &mut [A]),
    scratch: (&mut [i16], &mut [i8]),
) -> Result<(), KernelCheckError> {
    let (mut bias, mut requant) = ([0i32; MAX_CONV_COUT], [0i32; 2 * MAX_CONV_COUT]);
    let cout = s.cout;
    if cout > MAX_CONV_COUT {
        return Err(KernelCheckError::Memory { case, needed: 12 * cout });
    }
    for (b, pair) in bias.iter_mut().zip(requant.chunks_exact_mut(2)).take(cout) {
        *b = value(rng, 1 << 20);
        pair[0] = between(rng, 0, crate::quant::MAX_MULTIPLIER as usize) as i32;
        pair[1] = between(rng, 17, 31) as i32;
        if below(rng, 6) == 0 {
            const BIASES: [i32; 5] = [(1 << 30) - 1, -(1 << 30) + 1, 1 << 30, i32::MAX, i32::MIN];
            const SHIFTS: [i32; 6] = [1, 15, 16, 32, 40, crate::quant::MAX_SHIFT];
            *b = BIASES[below(rng, BIASES.len())];
            pair[0] = [crate::quant::MAX_MULTIPLIER, pair[0]][below(rng, 2)];
            pair[1] = [SHIFTS[below(rng, SHIFTS.len())], pair[1]][below(rng, 2)];
        }
    }
    let transposed = kernel == KernelKind::Transposed;
    let params = (&bias[..cout], &requant[..2 * cout]);
    // A value an output not written would keep (most likely not the expected one).
    let stale = A::saturate(value(rng, A::MAX) as i64);
    out.fill(stale);
    K::conv_requant(s, transposed, x, len, w, params, out, scratch);
    let out_len = accs.len() / cout.max(1);
    for (at, (&acc, &found)) in accs.iter().zip(out.iter()).enumerate() {
        let o = at / out_len.max(1);
        let (m, shift) = (requant[2 * o], requant[2 * o + 1]);
        let expected = A::saturate(crate::quant::requantize(acc + bias[o] as i64, m, shift));
        let (expected, found) = (expected.widen(), found.widen());
        if expected != found {
            let at = (o, at % out_len.max(1));
            return Err(KernelCheckError::Requant { case, kernel, shape: *s, len, at, expected, found });
        }
    }
    Ok(())
}

/// Coefficients at the edges: the ends of the Helium output stages' tame range (2^−60 and
/// 2^60), a subnormal and −0.
const EDGE_COEFFICIENTS: [f32; 4] = [8.673_617e-19, -1.152_921_5e18, 1e-40, -0.0];

/// Each row's output-stage coefficients (a scale and a bias) of the kinds the exporter writes;
/// with `extremes` (one case in four) some rows instead get extremes (zero, subnormal, tiny,
/// huge, [`EDGE_COEFFICIENTS`]), which take the scalar path on Helium.
fn draw_row_coefficients(rng: &mut GaussianNoise, extremes: bool, (dequant, bias): (&mut [f32], &mut [f32])) {
    for (d, b) in dequant.iter_mut().zip(bias.iter_mut()) {
        *d = between(rng, 1, 4000) as f32 * 3.1e-7;
        *b = value(rng, 2000) as f32 * 1e-3;
        if extremes && below(rng, 3) == 0 {
            *d = if below(rng, 2) == 0 { coefficient(rng) } else { EDGE_COEFFICIENTS[below(rng, 4)] };
            *b = if below(rng, 2) == 0 { coefficient(rng) } else { -EDGE_COEFFICIENTS[below(rng, 4)] };
        }
    }
}

/// Most output channels of a convolution case.
const MAX_CONV_COUT: usize = 12;

/// `K::conv1d_dequant` against the reference's accumulators (in `accs`) through
/// `quant::dequantize`, with random per-channel scales and biases; `out` is scratch.
fn check_dequant<K: Kernels, A: Activation>(
    rng: &mut GaussianNoise,
    case: u32,
    (s, len): (&Conv1dShape, usize),
    (x, w): (&[A], &[i8]),
    (accs, out): (&[i64], &mut [f32]),
    cols: &mut [i16],
) -> Result<(), KernelCheckError> {
    let (mut dequant, mut bias) = ([0f32; MAX_CONV_COUT], [0f32; MAX_CONV_COUT]);
    let cout = s.cout;
    if cout > MAX_CONV_COUT {
        return Err(KernelCheckError::Memory { case, needed: 8 * cout });
    }
    draw_row_coefficients(rng, case % 4 == 3, (&mut dequant[..cout], &mut bias[..cout]));
    out.fill(f32::NAN);
    K::conv1d_dequant(s, x, len, w, (&dequant[..cout], &bias[..cout]), out, cols);
    let out_len = s.conv_out_len(len);
    for (at, (&acc, &found)) in accs.iter().zip(out.iter()).enumerate() {
        let o = at / out_len.max(1);
        let expected = crate::quant::dequantize(acc, dequant[o], bias[o]);
        if expected.to_bits() != found.to_bits() {
            let at = (o, at % out_len.max(1));
            let (expected, found) = (expected.to_bits(), found.to_bits());
            return Err(KernelCheckError::OutputStage {
                case,
                kernel: KernelKind::Conv,
                shape: *s,
                len,
                at,
                expected,
                found,
            });
        }
    }
    Ok(())
}

/// Most rows of a Linear case.
const MAX_LINEAR_ROWS: usize = 12;

/// `K::linear_dequant` against the reference's accumulators (in `accs`) through the FiLM
/// output stage, with random per-row scales and biases and a random input scale (in one case
/// in four some extremes, as in [`check_dequant`]); `out` is scratch.
fn check_film<K: Kernels>(
    rng: &mut GaussianNoise,
    (case, s): (u32, &Conv1dShape),
    (w, x): (&[i8], &[i16]),
    (accs, out): (&[i64], &mut [f32]),
    scratch: &mut [i16],
) -> Result<(), KernelCheckError> {
    let (mut dequant, mut bias) = ([0f32; MAX_LINEAR_ROWS], [0f32; MAX_LINEAR_ROWS]);
    let rows = s.cout;
    if rows > MAX_LINEAR_ROWS {
        return Err(KernelCheckError::Memory { case, needed: 8 * rows });
    }
    let extremes = case % 4 == 3;
    draw_row_coefficients(rng, extremes, (&mut dequant[..rows], &mut bias[..rows]));
    let scale = if extremes && below(rng, 2) == 0 {
        EDGE_COEFFICIENTS[below(rng, 4)]
    } else {
        between(rng, 1, 999) as f32 * 1e-3
    };
    out.fill(f32::NAN);
    K::linear_dequant(w, x, scratch, (&dequant[..rows], &bias[..rows]), scale, out);
    for (o, (&acc, &found)) in accs.iter().zip(out.iter()).enumerate() {
        let expected = crate::quant::film_dequantize(acc, dequant[o], scale, bias[o]);
        if expected.to_bits() != found.to_bits() {
            let (expected, found) = (expected.to_bits(), found.to_bits());
            let (kernel, at) = (KernelKind::Linear, (o, 0));
            return Err(KernelCheckError::OutputStage { case, kernel, shape: *s, len: 1, at, expected, found });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::string::ToString;
    use std::vec;

    use super::*;
    use crate::backend::Portable;

    fn memory() -> std::vec::Vec<u64> {
        vec![0u64; MEMORY_BYTES / 8]
    }

    // Every backend passing: the `kernel_check` test of each backend's integer conformance
    // suite (`testing::integer_kernel_conformance!`, instantiated in `backend/mod.rs`).

    /// Where [`OffByOne`] is off: in an accumulator, or in the last bit of the f32 of a fused
    /// output stage (the convolution's, the FiLM projection's).
    const ACCUMULATOR: u8 = 0;
    const CONV_STAGE: u8 = 1;
    const FILM_STAGE: u8 = 2;

    /// A backend that is off by one somewhere (`WHERE`). The check must say so.
    struct OffByOne<const WHERE: u8>;

    impl<const WHERE: u8> Kernels for OffByOne<WHERE> {
        type Fallback = Reference;

        fn conv1d_acc<A: Activation>(
            s: &Conv1dShape,
            x: &[A],
            len: usize,
            weight: &[i8],
            cols: &mut [i16],
            mut emit: impl FnMut(usize, usize, i64),
        ) {
            let off = WHERE == ACCUMULATOR;
            Reference::conv1d_acc(s, x, len, weight, cols, |o, p, a| emit(o, p, a + i64::from(off && o + p == 1)));
        }
        fn conv1d_dequant<A: Activation>(
            s: &Conv1dShape,
            x: &[A],
            len: usize,
            weight: &[i8],
            scales: (&[f32], &[f32]),
            out: &mut [f32],
            cols: &mut [i16],
        ) {
            Reference::conv1d_dequant(s, x, len, weight, scales, out, cols);
            if let (true, Some(v)) = (WHERE == CONV_STAGE, out.last_mut()) {
                *v = f32::from_bits(v.to_bits() ^ 1);
            }
        }
        fn linear_dequant(
            weight: &[i8],
            x: &[i16],
            scratch: &mut [i16],
            coefficients: (&[f32], &[f32]),
            scale: f32,
            out: &mut [f32],
        ) {
            Reference::linear_dequant(weight, x, scratch, coefficients, scale, out);
            if let (true, Some(v)) = (WHERE == FILM_STAGE, out.last_mut()) {
                *v = f32::from_bits(v.to_bits() ^ 1);
            }
        }
    }

    #[test]
    fn a_wrong_backend_is_caught_and_named() {
        let err = check_integer_kernels::<OffByOne<ACCUMULATOR>>(1, 50, &mut memory()).unwrap_err();
        assert!(matches!(err, KernelCheckError::Mismatch { kernel: KernelKind::Conv, .. }), "{err}");
        assert!(err.to_string().contains("the reference gives"), "{err}");
        let err = check_integer_kernels::<OffByOne<CONV_STAGE>>(1, 50, &mut memory()).unwrap_err();
        assert!(matches!(err, KernelCheckError::OutputStage { kernel: KernelKind::Conv, .. }), "{err}");
        let err = check_integer_kernels::<OffByOne<FILM_STAGE>>(1, 50, &mut memory()).unwrap_err();
        assert!(matches!(err, KernelCheckError::OutputStage { kernel: KernelKind::Linear, .. }), "{err}");
        assert!(err.to_string().contains("linear_dequant"), "{err}");
    }

    /// A backend whose FiLM pass is one off in its last output: the check names it.
    struct FilmOffByOne;

    impl Kernels for FilmOffByOne {
        type Fallback = Reference;

        fn mish_film_quantize<A: Activation>(
            mish: &crate::quant::MishTable<'_>,
            e: &[f32],
            len: usize,
            film: (&[f32], &[f32]),
            inv_scale: f32,
            out: &mut [A],
        ) {
            Portable::mish_film_quantize(mish, e, len, film, inv_scale, out);
            if let Some(v) = out.last_mut() {
                *v = A::saturate(v.widen() as i64 ^ 1);
            }
        }
    }

    #[test]
    fn a_wrong_elementwise_pass_is_caught_and_named() {
        let err = check_elementwise_passes::<FilmOffByOne>(3, 30, &mut memory()).unwrap_err();
        assert!(matches!(err, KernelCheckError::Elementwise { pass: Pass::Film, .. }), "{err}");
        assert!(err.to_string().contains("the definition gives"), "{err}");
    }

    /// The host's integer conformance suite (`testing::integer`) fails each broken backend in
    /// the kernel it breaks, and only there: the suite is as sharp as the on-target check.
    #[test]
    fn the_conformance_suite_catches_every_wrong_backend() {
        use crate::testing::integer as suite;
        assert!(suite::conv1d_acc::<OffByOne<ACCUMULATOR>>(50).is_err());
        assert!(suite::linear_acc::<OffByOne<ACCUMULATOR>>(50).is_ok());
        assert!(suite::conv1d_acc::<OffByOne<CONV_STAGE>>(50).is_ok());
        let err = suite::conv1d_dequant::<OffByOne<CONV_STAGE>>(50).unwrap_err();
        assert!(err.contains("minimal failing input"), "{err}");
        assert!(suite::linear_dequant::<OffByOne<CONV_STAGE>>(50).is_ok());
        assert!(suite::linear_dequant::<OffByOne<FILM_STAGE>>(50).is_err());
        assert!(suite::conv1d_dequant::<OffByOne<FILM_STAGE>>(50).is_ok());
        assert!(suite::mish_film_quantize::<FilmOffByOne>(50).is_err());
        assert!(suite::mish_residual_quantize::<FilmOffByOne>(50).is_ok());
        for broken in [
            suite::kernel_check::<OffByOne<ACCUMULATOR>>(),
            suite::kernel_check::<OffByOne<CONV_STAGE>>(),
            suite::kernel_check::<OffByOne<FILM_STAGE>>(),
            suite::kernel_check::<FilmOffByOne>(),
        ] {
            assert!(broken.is_err());
        }
    }

    #[test]
    fn too_little_memory_is_an_error_not_a_panic() {
        let mut small = vec![0u64; 16];
        assert!(matches!(check_integer_kernels::<Portable>(0, 4, &mut small), Err(KernelCheckError::Memory { .. })));
        assert!(matches!(check_elementwise_passes::<Portable>(0, 4, &mut small), Err(KernelCheckError::Memory { .. })));
    }
}
