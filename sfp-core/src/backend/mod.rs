//! Kernel backends: the primitive kernels the executor calls, one implementation per
//! instruction set.
//!
//! A backend is a type implementing [`Kernels`]. Every backend computes exactly what the
//! scalar references compute ([`Reference`]): bit-identical f32 results, bit-exact integer
//! accumulators. The executor is generic over the backend, so a whole network can run on
//! any of them and be compared output for output (`tests/tests/backends.rs`).
//!
//! | backend | f32 kernels | integer kernels |
//! | --- | --- | --- |
//! | [`Reference`] | `reference::conv1d`, `reference::conv_transpose1d` | `crate::backend::reference::conv1d_acc`, … (i64 sums) |
//! | [`Portable`] | tiled [`portable::conv1d_fast`] (LLVM vectorises it) | 4-position tiles with i32 runs |
//! | [`CortexMDsp`] | as `Portable`; the residual blocks' Mish/FiLM/quantise passes in hand-scheduled FPU loops | dual 16-bit MACs (`smlad`) on the Arm DSP extension; its portable twin elsewhere |
//! | [`CortexMHelium`] | as `Portable` | eight 16-bit MACs per `vmladava` (Helium/MVE, `--cfg sfp_helium`) for convolutions, the residual blocks' Mish/FiLM/quantise passes on MVE floating point, else as `CortexMDsp` |
//! | `X86Avx2` (x86-64) | AVX2 conv, Linear, GroupNorm sums, Mish, 8 channels per vector; `Portable` without AVX2 | as `Portable` |
//! | `X86Avx2Packed` (x86-64) | as `X86Avx2`, reading [`WeightLayout::Blocked8`] conv and Linear weights (no transposes) | as `X86Avx2` |
//! | `Aarch64Neon` (aarch64) | NEON conv, transposed conv and Linear over [`WeightLayout::Blocked8`] weights, 8 channels per two vectors | as `Portable` |
//!
//! [`DefaultKernels`] is the backend [`crate::Model::evaluate`] uses: chosen here, for the
//! target being compiled, and nowhere else.
//!
//! Scratch: every backend must run in the column space [`conv_scratch`] reserves (the largest
//! need of any backend), so a blob's working-memory figure holds on every target.

#[cfg(target_arch = "aarch64")]
#[allow(unsafe_code)]
// The NEON intrinsics are safe to call from Rust 1.87 on (NEON is in aarch64's base ISA);
// the blocks around them keep 1.85, the minimum supported version, building.
#[allow(unused_unsafe)]
mod aarch64;
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64", test))]
mod blocked;
#[cfg(any(target_arch = "x86_64", target_arch = "aarch64", test))]
mod columns;
mod cortex_m;
pub mod kernel_check;
pub mod layout;
pub mod portable;
pub mod reference;
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod x86_64;

#[cfg(target_arch = "aarch64")]
pub use aarch64::Aarch64Neon;
pub use cortex_m::{CortexMDsp, CortexMHelium};
pub use layout::WeightLayout;
pub use portable::Portable;
pub use reference::{Conv1dShape, Conv2dShape, Reference};
#[cfg(target_arch = "x86_64")]
pub use x86_64::{avx2_available, X86Avx2, X86Avx2Packed};

use crate::quant::{self, Activation, MishTable};

/// The primitive kernels of one instruction set. Layouts are PyTorch's: activations
/// `[channels, length]`, conv weights `[cout, cin, k]`, transposed conv weights
/// `[cin, cout, k]`, Linear weights `[out, in]`; the f32 convolution and Linear weights in
/// [`Kernels::WEIGHT_LAYOUT`]'s order.
///
/// A backend writes only what it accelerates: every primitive kernel it does not override is
/// its [`Kernels::Fallback`]'s (the portable kernels, or the backend it extends), and the fused
/// kernels (`conv1d_dequant`, `conv_requant`, `linear_dequant`) are composed from the
/// backend's own accumulator kernels unless it overrides them too. [`Reference`] defines every
/// method (its fallback is itself, so it must).
pub trait Kernels {
    /// The backend whose kernels this one uses where it has none of its own: [`Portable`] for
    /// a new instruction set, the backend it extends otherwise (Helium extends the DSP kernels,
    /// the packed AVX2 kernels the plain ones), [`Reference`] for [`Portable`].
    type Fallback: Kernels;

    /// The order this backend reads f32 convolution and Linear weights in: PyTorch's unless it
    /// runs on a model repacked for it ([`crate::Model::packed`]).
    const WEIGHT_LAYOUT: WeightLayout = WeightLayout::Torch;

    /// `Conv1d` with bias (f32), as `reference::conv1d`; `cols` is column scratch of
    /// [`ConvScratch::f32_words`] words.
    fn conv1d(s: &Conv1dShape, x: &[f32], len: usize, weight: &[f32], bias: &[f32], out: &mut [f32], cols: &mut [f32]) {
        Self::Fallback::conv1d(s, x, len, weight, bias, out, cols)
    }

    /// `ConvTranspose1d` with bias (f32), as `reference::conv_transpose1d`.
    fn conv_transpose1d(
        s: &Conv1dShape,
        x: &[f32],
        len: usize,
        weight: &[f32],
        bias: &[f32],
        out: &mut [f32],
        cols: &mut [f32],
    ) {
        Self::Fallback::conv_transpose1d(s, x, len, weight, bias, out, cols)
    }

    /// The observation encoder's `Conv2d` with bias (f32), as `reference::conv2d`; weights
    /// in PyTorch's `[cout, cin, kh, kw]` order on every backend (a packed model keeps the
    /// encoder's weights as they are).
    fn conv2d(s: &Conv2dShape, x: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
        Self::Fallback::conv2d(s, x, weight, bias, out)
    }

    /// The observation encoder's integer `Conv2d` accumulators, handed to `emit(o, p, acc)`
    /// exactly once per output (`p` the output position, row-major), as
    /// `crate::backend::reference::conv2d_acc`; `scratch` holds [`conv2d_scratch`] elements.
    ///
    /// Composed from the backend's own 1-D kernel: [`CONV2D_POSITIONS`] output positions at a
    /// time, their receptive fields gathered into channel-major columns `[cin·k·k, positions]`
    /// (zero where the padding is), then [`Kernels::conv1d_acc`] with kernel 1 over them, whose
    /// weight `[cout, cin·k·k, 1]` is the 2-D weight's own memory. Every backend's fastest
    /// integer convolution (tiles, `smlad`, `vmladava`, AVX2) so runs the encoder too.
    fn conv2d_acc<A: Activation>(
        s: &Conv2dShape,
        x: &[A],
        weight: &[i8],
        scratch: &mut [i16],
        mut emit: impl FnMut(usize, usize, i64),
    ) {
        let taps = s.cin * s.kernel * s.kernel;
        let out_len = s.out_len();
        let chunk = CONV2D_POSITIONS.min(out_len).max(1);
        let (cols, rest) = scratch.split_at_mut((taps * chunk).min(scratch.len()));
        let cols: &mut [A] = bytemuck::cast_slice_mut(cols);
        let inner = Conv1dShape { cin: taps, cout: s.cout, kernel: 1, stride: 1, padding: 0 };
        let mut p0 = 0;
        while p0 < out_len {
            let n = chunk.min(out_len - p0);
            let Some(cols) = cols.get_mut(..taps * n) else { return };
            reference::gather_columns(s, x, p0, n, cols);
            Self::conv1d_acc(&inner, cols, n, weight, rest, |o, j, acc| emit(o, p0 + j, acc));
            p0 += n;
        }
    }

    /// The encoder's integer convolution with its output stage fused: `out[o, p] =
    /// quant::requantize_accumulator(acc + bias[o], requant[2o], requant[2o + 1])` for the
    /// accumulators of [`Kernels::conv2d_acc`], then `max(·, 0)` where `relu` (`out` is
    /// `[cout, out_len]`). Backends that compute tiles of positions override it, so the output
    /// stage runs on sums still in registers.
    #[allow(clippy::too_many_arguments)]
    fn conv2d_requant<A: Activation>(
        s: &Conv2dShape,
        x: &[A],
        weight: &[i8],
        (bias, requant): (&[i32], &[i32]),
        relu: bool,
        out: &mut [A],
        scratch: &mut [i16],
    ) {
        let out_len = s.out_len();
        Self::conv2d_acc(s, x, weight, scratch, |o, p, acc| {
            if let (Some(v), Some(&b), Some(rq)) =
                (out.get_mut(o * out_len + p), bias.get(o), requant.get(2 * o..2 * o + 2))
            {
                let q: A = quant::requantize_accumulator(acc + b as i64, rq[0], rq[1]);
                *v = if relu && q.widen() < 0 { A::default() } else { q };
            }
        });
    }

    /// `Linear` (f32), as `reference::linear`.
    fn linear(input: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
        Self::Fallback::linear(input, weight, bias, out)
    }

    /// GroupNorm in place (f32, every format), as `reference::group_norm_in_place`.
    fn group_norm_in_place(x: &mut [f32], channels: usize, groups: usize, gamma: &[f32], beta: &[f32]) {
        Self::Fallback::group_norm_in_place(x, channels, groups, gamma, beta)
    }

    /// Mish of every element (f32), as `reference::mish_in_place`.
    fn mish_in_place(values: &mut [f32]) {
        Self::Fallback::mish_in_place(values)
    }

    /// Integer `Conv1d` accumulators, handed to `emit(o, p, acc)` exactly once per output, as
    /// `crate::backend::reference::conv1d_acc`. `cols` is column scratch of [`ConvScratch::columns`] 16-bit
    /// elements (whatever the activation type).
    fn conv1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        cols: &mut [i16],
        emit: impl FnMut(usize, usize, i64),
    ) {
        Self::Fallback::conv1d_acc(s, x, len, weight, cols, emit)
    }

    /// Integer `Conv1d` with its f32 output stage fused: `out[o, p] = quant::dequantize(acc,
    /// dequant[o], bias[o])` for the accumulator `acc` of [`Kernels::conv1d_acc`] (`out` is
    /// `[cout, out_len]`). Backends that compute tiles of positions override it, so the output
    /// stage runs on accumulators still in registers.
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
        Self::conv1d_acc(s, x, len, weight, cols, |o, p, acc| {
            if let (Some(v), Some(&d), Some(&b)) = (out.get_mut(o * out_len + p), dequant.get(o), bias.get(o)) {
                *v = quant::dequantize(acc, d, b);
            }
        });
    }

    /// Integer `ConvTranspose1d` accumulators, as `crate::backend::reference::conv_transpose1d_acc`; scratch is
    /// `(columns, gathered weights)`.
    fn conv_transpose1d_acc<A: Activation>(
        s: &Conv1dShape,
        x: &[A],
        len: usize,
        weight: &[i8],
        scratch: (&mut [i16], &mut [i8]),
        emit: impl FnMut(usize, usize, i64),
    ) {
        Self::Fallback::conv_transpose1d_acc(s, x, len, weight, scratch, emit)
    }

    /// An integer convolution (transposed where `transposed`) with its fixed-point output
    /// stage fused, the UNet's down- and upsampling: `out[o, p] =
    /// quant::requantize_accumulator(acc + bias[o], requant[2o], requant[2o + 1])` for the
    /// accumulators of [`Kernels::conv1d_acc`] or [`Kernels::conv_transpose1d_acc`] (`out` is
    /// `[cout, out_len]`); scratch as theirs.
    #[allow(clippy::too_many_arguments)]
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
        conv_requant_by_outputs::<Self, A>(s, transposed, (x, len), weight, (bias, requant), out, scratch);
    }

    /// `v = quant::requantize_activation(v, multiplier, shift)` for every value: the
    /// requantisation of both halves of a skip concatenation to the common scale.
    fn requantize_activations<A: Activation>(values: &mut [A], multiplier: i32, shift: i32) {
        Self::Fallback::requantize_activations(values, multiplier, shift)
    }

    /// The FiLM stage of a quantised residual block: `out[i] = quantize(scale[c] · mish(e[i]) +
    /// bias[c], inv_scale)` with `c = i / len` (`e` is `[channels, len]`).
    fn mish_film_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        len: usize,
        (scale, bias): (&[f32], &[f32]),
        inv_scale: f32,
        out: &mut [A],
    ) {
        Self::Fallback::mish_film_quantize(mish, e, len, (scale, bias), inv_scale, out)
    }

    /// The output stage of a quantised residual block with a 1×1 residual convolution:
    /// `out[i] = quantize(mish(e[i]) + residual[i], inv_scale)`.
    fn mish_residual_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        residual: &[f32],
        inv_scale: f32,
        out: &mut [A],
    ) {
        Self::Fallback::mish_residual_quantize(mish, e, residual, inv_scale, out)
    }

    /// The output stage of a quantised residual block with the identity residual, dequantised
    /// in the same pass: `out[i] = quantize(mish(e[i]) + x[i] · in_scale, inv_scale)`.
    fn mish_identity_quantize<A: Activation>(
        mish: &MishTable<'_>,
        e: &[f32],
        (x, in_scale): (&[A], f32),
        inv_scale: f32,
        out: &mut [A],
    ) {
        Self::Fallback::mish_identity_quantize(mish, e, (x, in_scale), inv_scale, out)
    }

    /// An integer Linear without bias: `emit(o, Σ_i w[o, i]·x[i])` exactly for every row `o` of
    /// `weight` (`[rows, x.len()]`), as `crate::backend::reference::dot_acc` per row. `scratch` holds at least
    /// `x.len()` elements.
    fn linear_acc(weight: &[i8], x: &[i16], scratch: &mut [i16], emit: impl FnMut(usize, i64)) {
        Self::Fallback::linear_acc(weight, x, scratch, emit)
    }

    /// The integer FiLM projection with its f32 output stage fused: `out[o] =
    /// quant::film_dequantize(acc, dequant[o], scale, bias[o])` for the
    /// accumulator `acc` of [`Kernels::linear_acc`]'s row `o`, for every row that `out`,
    /// `dequant` and `bias` all hold. Backends that compute several rows per pass override
    /// it, so the output stage runs on accumulators still in registers.
    fn linear_dequant(
        weight: &[i8],
        x: &[i16],
        scratch: &mut [i16],
        (dequant, bias): (&[f32], &[f32]),
        scale: f32,
        out: &mut [f32],
    ) {
        linear_dequant_by_rows::<Self>(weight, x, scratch, (dequant, bias), scale, out);
    }
}

/// The backend of [`crate::Model::evaluate`] on this target: the DSP kernels where the core
/// has the DSP extension (Cortex-M4/M7/M33), the Helium ones on an MVE core built with
/// `--cfg sfp_helium` (Cortex-M55), else the portable ones.
#[cfg(all(target_arch = "arm", target_feature = "dsp", not(sfp_helium)))]
pub type DefaultKernels = CortexMDsp;
/// The backend of [`crate::Model::evaluate`] on an MVE core built with `--cfg sfp_helium`.
#[cfg(all(target_arch = "arm", sfp_helium))]
pub type DefaultKernels = CortexMHelium;
/// The backend of [`crate::Model::evaluate`] on this target: AVX2 where the x86-64 CPU has
/// it (detected at run time), else the portable kernels.
#[cfg(all(target_arch = "x86_64", not(sfp_portable_kernels)))]
pub type DefaultKernels = X86Avx2;
/// The backend of [`crate::Model::evaluate`] on this target: the DSP kernels where the core
/// has the DSP extension (Cortex-M4/M7/M33/M55), else the portable ones (also on x86-64
/// built with `--cfg sfp_portable_kernels`, which CI uses to run the golden tests through the
/// fallback a CPU without AVX2 takes).
#[cfg(not(any(
    all(target_arch = "arm", target_feature = "dsp"),
    all(target_arch = "arm", sfp_helium),
    all(target_arch = "x86_64", not(sfp_portable_kernels))
)))]
pub type DefaultKernels = Portable;

/// The backend a model repacked by [`crate::Model::packed`] runs on, whose
/// [`Kernels::WEIGHT_LAYOUT`] is the layout it is packed in: on x86-64 the AVX2 kernels over
/// [`WeightLayout::Blocked8`] weights; on aarch64 the NEON ones; elsewhere [`DefaultKernels`]
/// (a packed model is then a plain copy).
#[cfg(all(target_arch = "x86_64", not(sfp_portable_kernels)))]
pub type PackedKernels = X86Avx2Packed;
/// The backend a model repacked by [`crate::Model::packed`] runs on: the NEON kernels over
/// [`WeightLayout::Blocked8`] weights.
#[cfg(all(target_arch = "aarch64", not(sfp_portable_kernels)))]
pub type PackedKernels = Aarch64Neon;
/// The backend a model repacked by [`crate::Model::packed`] runs on: [`DefaultKernels`] on
/// this target (a packed model is a plain copy).
#[cfg(not(all(any(target_arch = "x86_64", target_arch = "aarch64"), not(sfp_portable_kernels))))]
pub type PackedKernels = DefaultKernels;

/// Kernel scratch one convolution needs, in the units of the buffers that hold it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ConvScratch {
    /// f32 words of the f32 kernels' columns.
    pub f32_words: usize,
    /// 16-bit elements of the integer kernels' columns (each holds one activation, widened).
    pub columns: usize,
    /// Bytes of the integer transposed kernel's gathered weights.
    pub gathered_bytes: usize,
}

impl ConvScratch {
    /// The larger need in every field.
    pub fn max(self, other: Self) -> Self {
        Self {
            f32_words: self.f32_words.max(other.f32_words),
            columns: self.columns.max(other.columns),
            gathered_bytes: self.gathered_bytes.max(other.gathered_bytes),
        }
    }
}

/// [`Kernels::linear_dequant`] through `K`'s [`Kernels::linear_acc`] and the definition, row by
/// row (its default, and the fallback of backends that override it).
pub(crate) fn linear_dequant_by_rows<K: Kernels + ?Sized>(
    weight: &[i8],
    x: &[i16],
    scratch: &mut [i16],
    (dequant, bias): (&[f32], &[f32]),
    scale: f32,
    out: &mut [f32],
) {
    K::linear_acc(weight, x, scratch, |o, acc| {
        if let (Some(v), Some(&d), Some(&b)) = (out.get_mut(o), dequant.get(o), bias.get(o)) {
            *v = quant::film_dequantize(acc, d, scale, b);
        }
    });
}

/// [`Kernels::conv_requant`] one output at a time through `K`'s accumulator kernels (its
/// default, and the fallback of backends that override it).
pub(crate) fn conv_requant_by_outputs<K: Kernels + ?Sized, A: Activation>(
    s: &Conv1dShape,
    transposed: bool,
    (x, len): (&[A], usize),
    weight: &[i8],
    (bias, requant): (&[i32], &[i32]),
    out: &mut [A],
    scratch: (&mut [i16], &mut [i8]),
) {
    let out_len = if transposed { s.transpose_out_len(len) } else { s.conv_out_len(len) };
    let emit = |o: usize, p: usize, acc: i64| {
        let params = (bias.get(o), requant.get(2 * o..2 * o + 2));
        if let (Some(v), (Some(&b), Some(&[m, shift]))) = (out.get_mut(o * out_len + p), params) {
            *v = quant::requantize_accumulator(acc + b as i64, m, shift);
        }
    };
    if transposed {
        K::conv_transpose1d_acc(s, x, len, weight, scratch, emit);
    } else {
        K::conv1d_acc(s, x, len, weight, scratch.0, emit);
    }
}

/// Output positions the default [`Kernels::conv2d_acc`] gathers per pass: enough for the 1-D
/// kernels' position tiles, few enough that the columns stay small (3·5·5 taps × 64 positions
/// is 9.6 KB of 16-bit columns).
pub const CONV2D_POSITIONS: usize = 64;

/// The 16-bit scratch elements [`Kernels::conv2d_acc`] needs for `s` on every backend: the
/// gathered columns and the 1-D kernel's own scratch over them.
pub fn conv2d_scratch(s: &Conv2dShape) -> usize {
    let taps = s.cin * s.kernel * s.kernel;
    let chunk = CONV2D_POSITIONS.min(s.out_len()).max(1);
    let inner = Conv1dShape { cin: taps, cout: s.cout, kernel: 1, stride: 1, padding: 0 };
    // The default composition's (every backend without its own 2-D kernel), then the
    // Cortex-M DSP kernel's own, as `conv_scratch` asks each backend.
    (taps * chunk + conv_scratch(&inner, chunk, false).columns).max(cortex_m::dsp::conv2d_scratch(s))
}

/// The scratch that covers every backend for one convolution of shape `s` over `len` inputs.
pub fn conv_scratch(s: &Conv1dShape, len: usize, transposed: bool) -> ConvScratch {
    // The references need none.
    portable::scratch(s, len, transposed)
        .max(cortex_m::dsp::scratch(s, len, transposed))
        .max(cortex_m::helium::scratch(s, len, transposed))
}

/// The conformance suites, instantiated for every backend this target builds: the f32 one
/// (`testing::f32_kernel_conformance!`) and the integer one
/// (`testing::integer_kernel_conformance!`, which also runs `kernel_check`, the on-target
/// check, on the host). A new backend adds its line to each.
#[cfg(test)]
mod conformance {
    use crate::testing::{f32_kernel_conformance, integer_kernel_conformance};

    f32_kernel_conformance!(portable, crate::backend::Portable, 300);
    f32_kernel_conformance!(cortex_m_dsp, crate::backend::CortexMDsp, 300);
    f32_kernel_conformance!(cortex_m_helium, crate::backend::CortexMHelium, 300);
    #[cfg(target_arch = "x86_64")]
    f32_kernel_conformance!(x86_avx2, crate::backend::X86Avx2, 500);
    #[cfg(target_arch = "x86_64")]
    f32_kernel_conformance!(x86_avx2_packed, crate::backend::X86Avx2Packed, 500);
    #[cfg(target_arch = "aarch64")]
    f32_kernel_conformance!(aarch64_neon, crate::backend::Aarch64Neon, 300);

    /// The integer kernels' suite, by backend.
    mod integer {
        use super::integer_kernel_conformance;

        // The reference against itself: a check of the suite, few cases.
        integer_kernel_conformance!(reference, crate::backend::Reference, 50);
        integer_kernel_conformance!(portable, crate::backend::Portable, 500);
        integer_kernel_conformance!(cortex_m_dsp, crate::backend::CortexMDsp, 1000);
        integer_kernel_conformance!(cortex_m_helium, crate::backend::CortexMHelium, 500);
        #[cfg(target_arch = "x86_64")]
        integer_kernel_conformance!(x86_avx2, crate::backend::X86Avx2, 500);
        #[cfg(target_arch = "x86_64")]
        // Its integer kernels are `X86Avx2`'s (its fallback): a check of the forwarding.
        integer_kernel_conformance!(x86_avx2_packed, crate::backend::X86Avx2Packed, 100);
        #[cfg(target_arch = "aarch64")]
        integer_kernel_conformance!(aarch64_neon, crate::backend::Aarch64Neon, 100);
    }
    /// The encoder's integer `Conv2d` (`Kernels::conv2d_acc`: gathered columns through each
    /// backend's own 1-D kernel) against the reference's direct loop, every output exactly
    /// once and equal, on random shapes (odd kernels 1 to 7, strides 1 to 4, non-square
    /// inputs, 1 to 9 channels), `i16` and `i8` activations with a quarter of the values at
    /// the range's ends.
    mod conv2d {
        use std::vec;
        use std::vec::Vec;

        use crate::backend::{conv2d_scratch, Conv2dShape, Kernels, Reference};
        use crate::noise::GaussianNoise;
        use crate::quant::Activation;

        fn pick(rng: &mut GaussianNoise, n: u32) -> usize {
            (rng.next_u32() % n) as usize
        }

        fn value<A: Activation>(rng: &mut GaussianNoise) -> A {
            let max = A::MAX as i64;
            match pick(rng, 8) {
                0 => A::saturate(max),
                1 => A::saturate(-max),
                _ => A::saturate((rng.next_u32() as i64 % (2 * max + 1)) - max),
            }
        }

        fn case<K: Kernels, A: Activation>(rng: &mut GaussianNoise) {
            let kernel = 2 * pick(rng, 4) + 1;
            let (height, width) = (1 + pick(rng, 13), 1 + pick(rng, 17));
            let s = Conv2dShape {
                cin: 1 + pick(rng, 9),
                cout: 1 + pick(rng, 19),
                kernel,
                stride: 1 + pick(rng, 4),
                padding: kernel / 2,
                height,
                width,
            };
            let x: Vec<A> = (0..s.cin * height * width).map(|_| value::<A>(rng)).collect();
            let weight: Vec<i8> = (0..s.cout * s.cin * kernel * kernel).map(|_| value::<i8>(rng)).collect();
            let out_len = s.out_len();
            let mut want = vec![0i64; s.cout * out_len];
            Reference::conv2d_acc(&s, &x, &weight, &mut [], |o, p, acc| want[o * out_len + p] = acc);
            let mut got = vec![None; s.cout * out_len];
            let mut scratch = vec![0i16; conv2d_scratch(&s)];
            K::conv2d_acc(&s, &x, &weight, &mut scratch, |o, p, acc| {
                assert!(got[o * out_len + p].replace(acc).is_none(), "{s:?}: ({o}, {p}) emitted twice");
            });
            for (i, (g, w)) in got.iter().zip(&want).enumerate() {
                assert_eq!(
                    *g,
                    Some(*w),
                    "{s:?} {}: output ({}, {})",
                    core::any::type_name::<A>(),
                    i / out_len,
                    i % out_len
                );
            }
            // The fused output stage against the trait's definition over the reference's sums,
            // with and without the ReLU, on parameters as the exporter writes them.
            let bias: Vec<i32> = (0..s.cout).map(|_| (rng.next_u32() % (1 << 21)) as i32 - (1 << 20)).collect();
            let requant: Vec<i32> = (0..s.cout)
                .flat_map(|_| [(rng.next_u32() % (1 << 15)) as i32, 17 + (rng.next_u32() % 15) as i32])
                .collect();
            for relu in [false, true] {
                let mut want = vec![A::default(); s.cout * out_len];
                Reference::conv2d_requant(&s, &x, &weight, (&bias, &requant), relu, &mut want, &mut []);
                let mut ours = vec![A::default(); s.cout * out_len];
                K::conv2d_requant(&s, &x, &weight, (&bias, &requant), relu, &mut ours, &mut scratch);
                let widen = |v: &[A]| v.iter().map(|q| q.widen()).collect::<Vec<i32>>();
                assert_eq!(widen(&ours), widen(&want), "{s:?} conv2d_requant (relu {relu})");
            }
        }

        fn suite<K: Kernels>(seed: u64, cases: u32) {
            let mut rng = GaussianNoise::new(seed);
            for c in 0..cases {
                if c % 2 == 0 {
                    case::<K, i16>(&mut rng);
                } else {
                    case::<K, i8>(&mut rng);
                }
            }
        }

        #[test]
        fn portable() {
            suite::<crate::backend::Portable>(1, 200);
        }

        #[test]
        fn cortex_m_dsp() {
            suite::<crate::backend::CortexMDsp>(2, 200);
        }

        #[test]
        fn cortex_m_helium() {
            suite::<crate::backend::CortexMHelium>(3, 200);
        }

        #[cfg(target_arch = "x86_64")]
        #[test]
        fn x86_avx2() {
            suite::<crate::backend::X86Avx2>(4, 200);
        }

        #[cfg(target_arch = "aarch64")]
        #[test]
        fn aarch64_neon() {
            suite::<crate::backend::Aarch64Neon>(5, 200);
        }
    }
}
