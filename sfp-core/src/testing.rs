//! Strategies the property tests share (proptest draws the cases and shrinks a failure to
//! its smallest shape), and the two kernel conformance suites every backend is instantiated
//! with: [`f32_kernel_conformance!`] and [`integer_kernel_conformance!`] over [`integer`].

use std::vec::Vec;

use proptest::prelude::*;

use crate::backend::Conv1dShape;
use crate::quant::Activation;

/// A convolution shape and input length with at least one output: kernels 1, 3, 5, 7 and
/// padding up to half the kernel for a plain convolution; also kernels 2 and 4 (the UNet's
/// upsampling), strides up to 3 and padding up to `kernel − 1` for a transposed one; up to
/// `max_channels` in and out, lengths up to `max_len`.
pub fn conv_shape(transpose: bool, max_channels: usize, max_len: usize) -> impl Strategy<Value = (Conv1dShape, usize)> {
    let kernels: &[usize] = if transpose { &[1, 2, 3, 4, 5, 7] } else { &[1, 3, 5, 7] };
    let strides = if transpose { 1..=3usize } else { 1..=2usize };
    (prop::sample::select(kernels), strides, 1..=max_channels, 1..=max_channels, 1..=max_len)
        .prop_flat_map(move |(kernel, stride, cin, cout, len)| {
            let max_padding = if transpose { kernel - 1 } else { kernel / 2 };
            (Just(kernel), Just(stride), Just(cin), Just(cout), Just(len), 0..=max_padding)
        })
        .prop_map(|(kernel, stride, cin, cout, len, padding)| (Conv1dShape { cin, cout, kernel, stride, padding }, len))
        .prop_filter("at least one output position", move |(s, len)| {
            if transpose {
                (len - 1) * s.stride + s.kernel > 2 * s.padding
            } else {
                len + 2 * s.padding >= s.kernel
            }
        })
}

/// `n` values in `[-1, 1)`.
pub fn values(n: usize) -> impl Strategy<Value = Vec<f32>> {
    prop::collection::vec(-1.0f32..1.0, n)
}

/// `n` int8 weights over the whole `i8` range (the exporter writes ±127; a blob may hold −128),
/// the extremes drawn often.
pub fn weights(n: usize) -> impl Strategy<Value = Vec<i8>> {
    prop::collection::vec(prop_oneof![Just(127i8), Just(-128i8), any::<i8>()], n)
}

/// `n` activations over the whole symmetric range, the extremes drawn often (where an `i32`
/// accumulator would overflow without the kernels' runs).
pub fn activations<A: Activation + 'static>(n: usize) -> impl Strategy<Value = Vec<A>> {
    let max = A::MAX as i64;
    let value = prop_oneof![Just(max), Just(-max), -max..=max];
    prop::collection::vec(value.prop_map(A::saturate), n)
}

/// The f32 conformance suite of one backend: its convolution, transposed convolution, Linear,
/// GroupNorm and Mish against the references on random shapes (every `cout` and `cin·k`
/// remainder of 8, strides, paddings), the weights in the backend's
/// [`crate::backend::Kernels::WEIGHT_LAYOUT`] (packed for it as [`crate::Model::packed`] packs
/// them), garbage in the outputs and scratch beforehand. Convolutions and Linears equal the
/// references' values (a zero sum may differ in sign), GroupNorm and Mish bit for bit.
/// Instantiated once per backend in `backend/mod.rs` (the integer kernels' suite is
/// [`integer_kernel_conformance!`]).
macro_rules! f32_kernel_conformance {
    ($name:ident, $backend:ty, $cases:expr) => {
        mod $name {
            use proptest::prelude::*;
            use std::vec;
            use std::vec::Vec;

            use crate::backend::layout::{pack_blocked8, pack_transposed_blocked8};
            use crate::backend::{reference, Kernels, WeightLayout};
            use crate::testing::{conv_shape, values};

            type K = $backend;

            /// A `[rows, n]` weight in `K`'s layout.
            fn in_layout(w: &[f32], rows: usize, n: usize) -> Vec<f32> {
                match K::WEIGHT_LAYOUT {
                    WeightLayout::Torch => w.to_vec(),
                    WeightLayout::Blocked8 => {
                        let mut packed = vec![f32::NAN; w.len()];
                        pack_blocked8(w, rows, n, &mut packed);
                        packed
                    }
                }
            }

            proptest! {
                #![proptest_config(ProptestConfig::with_cases($cases))]

                #[test]
                fn conv1d_equals_reference((s, len, [x, w, b]) in conv_shape(false, 40, 20).prop_flat_map(|(s, len)| {
                    let parts = [s.cin * len, s.cout * s.cin * s.kernel, s.cout];
                    (Just(s), Just(len), parts.map(values))
                })) {
                    let out_len = s.conv_out_len(len);
                    let mut want = vec![0.0; s.cout * out_len];
                    reference::conv1d(&s, &x, len, &w, &b, &mut want);
                    let w = in_layout(&w, s.cout, s.cin * s.kernel);
                    let mut cols = vec![7.0; crate::backend::conv_scratch(&s, len, false).f32_words];
                    let mut got = vec![7.0; s.cout * out_len];
                    K::conv1d(&s, &x, len, &w, &b, &mut got, &mut cols);
                    prop_assert!(got == want, "{s:?} len {len}");
                }

                #[test]
                fn conv_transpose1d_equals_reference((s, len, [x, w, b]) in conv_shape(true, 40, 20).prop_flat_map(|(s, len)| {
                    let parts = [s.cin * len, s.cin * s.cout * s.kernel, s.cout];
                    (Just(s), Just(len), parts.map(values))
                })) {
                    let out_len = s.transpose_out_len(len);
                    let mut want = vec![0.0; s.cout * out_len];
                    reference::conv_transpose1d(&s, &x, len, &w, &b, &mut want);
                    let w = match K::WEIGHT_LAYOUT {
                        WeightLayout::Torch => w,
                        WeightLayout::Blocked8 => {
                            let mut packed = vec![f32::NAN; w.len()];
                            pack_transposed_blocked8(&w, (s.cin, s.cout, s.kernel), &mut packed);
                            packed
                        }
                    };
                    let mut scratch = vec![7.0; crate::backend::conv_scratch(&s, len, true).f32_words];
                    let mut got = vec![7.0; s.cout * out_len];
                    K::conv_transpose1d(&s, &x, len, &w, &b, &mut got, &mut scratch);
                    prop_assert!(got == want, "{s:?} len {len}");
                }

                #[test]
                fn linear_equals_reference((rows, x, w, b) in (1usize..40, 1usize..70).prop_flat_map(|(rows, n)| {
                    (Just(rows), values(n), values(rows * n), values(rows))
                })) {
                    let mut want = vec![0.0; rows];
                    reference::linear(&x, &w, &b, &mut want);
                    let w = in_layout(&w, rows, x.len());
                    let mut got = vec![7.0; rows];
                    K::linear(&x, &w, &b, &mut got);
                    prop_assert!(got == want);
                }

                #[test]
                fn group_norm_equals_reference((channels, x, gamma, beta) in (1usize..9, 1usize..20).prop_flat_map(|(per, len)| {
                    let channels = 8 * per;
                    (Just(channels), values(channels * len), values(channels), values(channels))
                })) {
                    let mut want = x.clone();
                    reference::group_norm_in_place(&mut want, channels, 8, &gamma, &beta);
                    let mut got = x;
                    K::group_norm_in_place(&mut got, channels, 8, &gamma, &beta);
                    prop_assert!(got.iter().zip(&want).all(|(g, w)| g.to_bits() == w.to_bits()));
                }

                #[test]
                fn mish_equals_reference(x in prop::collection::vec(-20.0f32..20.0, 0..70)) {
                    let mut want = x.clone();
                    reference::mish_in_place(&mut want);
                    let mut got = x;
                    K::mish_in_place(&mut got);
                    prop_assert!(got.iter().zip(&want).all(|(g, w)| g.to_bits() == w.to_bits()));
                }
            }
        }
    };
}
pub(crate) use f32_kernel_conformance;

/// The integer conformance suite: every integer kernel of [`crate::backend::Kernels`] (the
/// convolution and transposed convolution accumulators, the fused output stages
/// `conv1d_dequant`, `conv_requant` and `linear_dequant`, `linear_acc`, the skip
/// requantisation and the residual blocks' three Mish/FiLM/quantise passes) against
/// [`Reference`](crate::backend::Reference), bit for bit, on proptest inputs: every output
/// exactly once, `i16` and `i8` activations over their whole range (the extremes drawn often),
/// any convolution, the UNet's own (k 3, padding 1, channels in fours) and its upsampling
/// (k 4, stride 2), output-stage coefficients from the exporter's kinds to the extremes.
///
/// Each property is a function `fn(cases) -> Result<(), String>` (the shrunk failing input in
/// the error), so the deliberately broken backends of `backend::kernel_check`'s tests can show
/// that the suite catches them; [`integer_kernel_conformance!`] runs every property, and the
/// on-target [`crate::backend::kernel_check`] too, as tests of one backend.
pub mod integer {
    use core::fmt::Debug;
    use std::boxed::Box;
    use std::string::{String, ToString};
    use std::vec;
    use std::vec::Vec;

    use proptest::prelude::*;
    use proptest::test_runner::{Config, TestCaseError, TestRunner};

    use super::{activations, conv_shape, weights};
    use crate::backend::{conv_scratch, Conv1dShape, Kernels, Reference};
    use crate::quant::{Activation, MishTable, MAX_MULTIPLIER, MAX_SHIFT};

    /// A convolution case: shape, input length, `[cin, len]` activations, the weights (PyTorch's
    /// order: `[cout, cin, k]`, or `[cin, cout, k]` transposed).
    pub type ConvCase<A> = (Conv1dShape, usize, Vec<A>, Vec<i8>);

    /// Runs `test` on `cases` inputs drawn from `strategy` (a fifth of them in a debug build,
    /// where drawing and the reference's `i64` sums are slow; CI runs the tests in release);
    /// the shrunk failing input, if any.
    fn run<S: Strategy>(
        cases: u32,
        strategy: S,
        test: impl Fn(S::Value) -> Result<(), TestCaseError>,
    ) -> Result<(), String>
    where
        S::Value: Debug,
    {
        let cases = if cfg!(debug_assertions) { cases.div_ceil(5) } else { cases };
        let config = Config { cases, failure_persistence: None, ..Config::default() };
        TestRunner::new(config).run(&strategy, test).map_err(|e| e.to_string())
    }

    /// Any convolution (transposed where `transpose`) of up to 48 channels and 24 positions.
    pub fn any_conv<A: Activation + 'static>(transpose: bool) -> impl Strategy<Value = ConvCase<A>> {
        conv_shape(transpose, 48, 24).prop_flat_map(|(s, len)| {
            (Just(s), Just(len), activations::<A>(s.cin * len), weights(s.cout * s.cin * s.kernel))
        })
    }

    /// The UNet's convolutions and downsampling (k 3, padding 1, stride 1 or 2, channels in
    /// fours up to 188, so in eights too), at lengths with and without partial tiles.
    pub fn unet_conv<A: Activation + 'static>() -> impl Strategy<Value = ConvCase<A>> {
        (1usize..48, 1usize..9, 1usize..21, 1usize..=2).prop_flat_map(|(fours, cout, len, stride)| {
            let s = Conv1dShape { cin: 4 * fours, cout, kernel: 3, stride, padding: 1 };
            (Just(s), Just(len), activations::<A>(s.cin * len), weights(cout * s.cin * 3))
        })
    }

    /// The UNet's upsampling (`ConvTranspose1d`, kernel 4, stride 2), any padding that leaves
    /// an output.
    pub fn upsample<A: Activation + 'static>() -> impl Strategy<Value = ConvCase<A>> {
        (1usize..80, 1usize..9, 0usize..3, 1usize..20)
            .prop_filter("an output", |&(_, _, padding, len)| 2 * (len - 1) + 4 > 2 * padding)
            .prop_flat_map(|(cin, cout, padding, len)| {
                let s = Conv1dShape { cin, cout, kernel: 4, stride: 2, padding };
                (Just(s), Just(len), activations::<A>(cin * len), weights(cin * cout * 4))
            })
    }

    /// A plain and a transposed case of every kind, `i16` and `i8`.
    fn conv_cases<A: Activation + 'static>(transposed: bool) -> BoxedStrategy<ConvCase<A>> {
        if transposed {
            prop_oneof![any_conv::<A>(true), upsample::<A>()].boxed()
        } else {
            prop_oneof![any_conv::<A>(false), unet_conv::<A>()].boxed()
        }
    }

    /// The output length of a case.
    fn out_len(s: &Conv1dShape, len: usize, transposed: bool) -> usize {
        if transposed {
            s.transpose_out_len(len)
        } else {
            s.conv_out_len(len)
        }
    }

    /// `K`'s accumulators of one case (transposed where `transposed`) against the reference's:
    /// every output exactly once, with the reference's value.
    pub fn check_conv<K: Kernels, A: Activation>(
        (s, len, x, w): &ConvCase<A>,
        transposed: bool,
    ) -> Result<(), TestCaseError> {
        let (s, len) = (*s, *len);
        let n = s.cout * out_len(&s, len, transposed);
        let out_len = n / s.cout;
        let mut want = vec![0i64; n];
        let mut got = vec![(0i64, 0u32); n];
        let need = conv_scratch(&s, len, transposed);
        let (mut cols, mut gathered) = (vec![7i16; need.columns], vec![7i8; need.gathered_bytes]);
        let mut emit = |o: usize, p: usize, acc: i64| {
            if let Some(g) = got.get_mut(o * out_len + p).filter(|_| o < s.cout && p < out_len) {
                *g = (acc, g.1 + 1);
            } else {
                got[0].1 += 1000;
            }
        };
        if transposed {
            Reference::conv_transpose1d_acc(&s, x, len, w, (&mut [], &mut []), |o, p, a| want[o * out_len + p] = a);
            K::conv_transpose1d_acc(&s, x, len, w, (&mut cols, &mut gathered), &mut emit);
        } else {
            Reference::conv1d_acc(&s, x, len, w, &mut [], |o, p, a| want[o * out_len + p] = a);
            K::conv1d_acc(&s, x, len, w, &mut cols, &mut emit);
        }
        for (at, (&want, &(found, times))) in want.iter().zip(&got).enumerate() {
            let (o, p) = (at / out_len, at % out_len);
            prop_assert_eq!(times, 1, "{:?} len {}: output ({}, {}) emitted {} times", s, len, o, p, times);
            prop_assert_eq!(found, want, "{:?} len {}: output ({}, {})", s, len, o, p);
        }
        Ok(())
    }

    /// Per-row output-stage coefficients: mostly what the exporter writes, sometimes zero,
    /// subnormal, tiny or huge (the Helium stages' scalar path), or −0.
    fn coefficient() -> impl Strategy<Value = f32> + Clone {
        prop_oneof![
            6 => -1e-3f32..1e-3,
            3 => -2.0f32..2.0,
            1 => prop::sample::select(vec![0.0f32, -0.0, 1e-40, -1e-40, 8.673_617e-19, -1.152_921_5e18, 1e30, 3.1e-7]),
        ]
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|f| f.to_bits()).collect()
    }

    /// `K::conv1d_dequant` against the reference's (its accumulators through
    /// `quant::dequantize`), bit for bit, garbage in the output and scratch beforehand.
    pub fn check_conv_dequant<K: Kernels, A: Activation>(
        (s, len, x, w): &ConvCase<A>,
        coefficients: &[(f32, f32)],
    ) -> Result<(), TestCaseError> {
        let (dequant, bias): (Vec<f32>, Vec<f32>) = coefficients.iter().copied().unzip();
        let n = s.cout * s.conv_out_len(*len);
        let mut want = vec![f32::NAN; n];
        Reference::conv1d_dequant(s, x, *len, w, (&dequant, &bias), &mut want, &mut []);
        let mut cols = vec![7i16; conv_scratch(s, *len, false).columns];
        let mut got = vec![f32::NAN; n];
        K::conv1d_dequant(s, x, *len, w, (&dequant, &bias), &mut got, &mut cols);
        prop_assert_eq!(bits(&got), bits(&want), "{:?} len {}", s, len);
        Ok(())
    }

    /// `K::conv_requant` against the reference's, bit for bit.
    pub fn check_conv_requant<K: Kernels, A: Activation>(
        (s, len, x, w): &ConvCase<A>,
        transposed: bool,
        params: &[(i32, (i32, i32))],
    ) -> Result<(), TestCaseError> {
        let bias: Vec<i32> = params.iter().map(|p| p.0).collect();
        let requant: Vec<i32> = params.iter().flat_map(|p| [p.1 .0, p.1 .1]).collect();
        let n = s.cout * out_len(s, *len, transposed);
        let mut want = vec![A::saturate(3); n];
        Reference::conv_requant(s, transposed, x, *len, w, (&bias, &requant), &mut want, (&mut [], &mut []));
        let need = conv_scratch(s, *len, transposed);
        let (mut cols, mut gathered) = (vec![7i16; need.columns], vec![7i8; need.gathered_bytes]);
        let mut got = vec![A::saturate(-5); n];
        K::conv_requant(s, transposed, x, *len, w, (&bias, &requant), &mut got, (&mut cols, &mut gathered));
        let widen = |v: &[A]| v.iter().map(|a| a.widen()).collect::<Vec<_>>();
        prop_assert_eq!(widen(&got), widen(&want), "{:?} len {} transposed {}", s, len, transposed);
        Ok(())
    }

    /// A fixed-point pair `(multiplier, shift)` and an `i32` bias: mostly the exporter's kinds
    /// (shift 17 to 31), sometimes the extremes of the 64-bit definition.
    fn requant_param() -> impl Strategy<Value = (i32, (i32, i32))> + Clone {
        let bias = prop_oneof![4 => -(1i32 << 20)..(1 << 20), 1 => prop::sample::select(vec![(1 << 30) - 1, -(1 << 30) + 1, 1 << 30, i32::MAX, i32::MIN])];
        let multiplier = prop_oneof![4 => 0..=MAX_MULTIPLIER, 1 => prop::sample::select(vec![0, 1, MAX_MULTIPLIER])];
        let shift = prop_oneof![4 => 17..=31i32, 1 => 1..=MAX_SHIFT];
        (bias, (multiplier, shift))
    }

    /// The rows of a Linear case: `[rows, n]` weights and `n` activations (the FiLM
    /// projection's inputs are 16-bit whatever the format).
    fn linear_case() -> impl Strategy<Value = (usize, Vec<i8>, Vec<i16>)> {
        (1usize..13, 1usize..1600).prop_flat_map(|(rows, n)| (Just(rows), weights(rows * n), activations::<i16>(n)))
    }

    /// The residual blocks' Mish inputs: over the table and past both ends, the specials mixed in.
    fn mish_input() -> impl Strategy<Value = f32> {
        prop_oneof![
            8 => -17.0f32..10.0,
            1 => prop::sample::select(vec![
                f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 0.0, -0.0, 1e-40, MishTable::LOW, MishTable::HIGH,
                MishTable::LOW + 1.0 / 64.0, MishTable::HIGH - 1.0 / 64.0, 7.99, -15.99,
            ]),
        ]
    }

    /// One element-wise case: row length, `[rows, len]` Mish inputs, FiLM scales and biases per
    /// row, the residual convolution's outputs, the output scale's reciprocal.
    type PassCase = (usize, Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, f32);

    fn pass_case() -> impl Strategy<Value = PassCase> {
        (prop::sample::select(vec![1usize, 3, 4, 5, 8, 16]), 1usize..12).prop_flat_map(|(len, rows)| {
            (
                Just(len),
                prop::collection::vec(mish_input(), len * rows),
                prop::collection::vec(prop_oneof![9 => -3.0f32..3.0, 1 => coefficient()], rows),
                prop::collection::vec(prop_oneof![9 => -3.0f32..3.0, 1 => coefficient()], rows),
                prop::collection::vec(-20.0f32..20.0, len * rows),
                prop_oneof![0.1f32..50.0, 1000.0f32..1e5, Just(1e30f32), Just(1e-30f32)],
            )
        })
    }

    /// The exporter's Mish table.
    fn mish_table() -> Box<[f32; MishTable::LEN]> {
        let values: Vec<f32> = (0..MishTable::LEN).map(MishTable::entry).collect();
        values.into_boxed_slice().try_into().expect("MishTable::LEN entries")
    }

    /// Which residual-block pass [`check_pass`] runs.
    #[derive(Clone, Copy, Debug)]
    pub enum Pass {
        /// `Kernels::mish_film_quantize`.
        Film,
        /// `Kernels::mish_residual_quantize`.
        Residual,
        /// `Kernels::mish_identity_quantize` (the input dequantised in the same pass).
        Identity,
    }

    /// One of the residual block's passes on `A` against the reference's, bit for bit.
    fn check_pass<K: Kernels, A: Activation>(
        pass: Pass,
        (len, e, scale, bias, other, inv): &PassCase,
    ) -> Result<(), TestCaseError> {
        let table = mish_table();
        let mish = MishTable::new(&table);
        let n = e.len();
        let x: Vec<A> = other.iter().map(|v| A::saturate((v * 3000.0) as i64)).collect();
        let (mut want, mut got) = (vec![A::default(); n], vec![A::saturate(7); n]);
        match pass {
            Pass::Film => {
                Reference::mish_film_quantize(&mish, e, *len, (scale, bias), *inv, &mut want);
                K::mish_film_quantize(&mish, e, *len, (scale, bias), *inv, &mut got);
            }
            Pass::Residual => {
                Reference::mish_residual_quantize(&mish, e, other, *inv, &mut want);
                K::mish_residual_quantize(&mish, e, other, *inv, &mut got);
            }
            Pass::Identity => {
                Reference::mish_identity_quantize(&mish, e, (&x, 0.013), *inv, &mut want);
                K::mish_identity_quantize(&mish, e, (&x, 0.013), *inv, &mut got);
            }
        }
        let widen = |v: &[A]| v.iter().map(|a| a.widen()).collect::<Vec<_>>();
        prop_assert_eq!(widen(&got), widen(&want), "{:?}, len {}", pass, len);
        Ok(())
    }

    /// `Kernels::conv1d_acc`: any convolution and the UNet's, `i16` and `i8`.
    pub fn conv1d_acc<K: Kernels>(cases: u32) -> Result<(), String> {
        run(cases, conv_cases::<i16>(false), |c| check_conv::<K, _>(&c, false))?;
        run(cases, conv_cases::<i8>(false), |c| check_conv::<K, _>(&c, false))
    }

    /// `Kernels::conv_transpose1d_acc`: any transposed convolution and the UNet's upsampling,
    /// `i16` and `i8`.
    pub fn conv_transpose1d_acc<K: Kernels>(cases: u32) -> Result<(), String> {
        run(cases, conv_cases::<i16>(true), |c| check_conv::<K, _>(&c, true))?;
        run(cases, conv_cases::<i8>(true), |c| check_conv::<K, _>(&c, true))
    }

    /// A convolution case with `cout` values from `each` beside it.
    fn with_rows<A: Activation + 'static, T: Debug, S: Strategy<Value = T> + Clone + 'static>(
        cases: BoxedStrategy<ConvCase<A>>,
        each: S,
    ) -> impl Strategy<Value = (ConvCase<A>, Vec<T>)> {
        cases.prop_flat_map(move |c| {
            let cout = c.0.cout;
            (Just(c), prop::collection::vec(each.clone(), cout))
        })
    }

    /// `Kernels::conv1d_dequant` (the convolution's f32 output stage), `i16` and `i8`.
    pub fn conv1d_dequant<K: Kernels>(cases: u32) -> Result<(), String> {
        let rows = || (coefficient(), coefficient());
        run(cases, with_rows(conv_cases::<i16>(false), rows()), |(c, k)| check_conv_dequant::<K, _>(&c, &k))?;
        run(cases, with_rows(conv_cases::<i8>(false), rows()), |(c, k)| check_conv_dequant::<K, _>(&c, &k))
    }

    /// `Kernels::conv_requant` (the resampling's fixed-point output stage), plain and
    /// transposed, `i16` and `i8`.
    pub fn conv_requant<K: Kernels>(cases: u32) -> Result<(), String> {
        for transposed in [false, true] {
            let check16 = |(c, p): (ConvCase<i16>, Vec<_>)| check_conv_requant::<K, _>(&c, transposed, &p);
            run(cases, with_rows(conv_cases::<i16>(transposed), requant_param()), check16)?;
            let check8 = |(c, p): (ConvCase<i8>, Vec<_>)| check_conv_requant::<K, _>(&c, transposed, &p);
            run(cases, with_rows(conv_cases::<i8>(transposed), requant_param()), check8)?;
        }
        Ok(())
    }

    /// `Kernels::linear_acc`: every row exactly once, with the reference's accumulator.
    pub fn linear_acc<K: Kernels>(cases: u32) -> Result<(), String> {
        run(cases, linear_case(), |(rows, w, x)| {
            let mut want = vec![0i64; rows];
            Reference::linear_acc(&w, &x, &mut [], |o, a| want[o] = a);
            let mut scratch = vec![7i16; x.len()];
            let mut got = vec![(0i64, 0u32); rows];
            K::linear_acc(&w, &x, &mut scratch, |o, a| got[o] = (a, got[o].1 + 1));
            prop_assert_eq!(got, want.iter().map(|&a| (a, 1)).collect::<Vec<_>>(), "{} rows of {}", rows, x.len());
            Ok(())
        })
    }

    /// `Kernels::linear_dequant` (the FiLM projection's f32 output stage), bit for bit.
    pub fn linear_dequant<K: Kernels>(cases: u32) -> Result<(), String> {
        let case = linear_case().prop_flat_map(|(rows, w, x)| {
            (
                Just((w, x)),
                prop::collection::vec((coefficient(), coefficient()), rows),
                prop_oneof![4 => 1e-3f32..1.0, 1 => coefficient()],
            )
        });
        run(cases, case, |((w, x), rows, scale)| {
            let (dequant, bias): (Vec<f32>, Vec<f32>) = rows.iter().copied().unzip();
            let mut want = vec![f32::NAN; rows.len()];
            Reference::linear_dequant(&w, &x, &mut [], (&dequant, &bias), scale, &mut want);
            let mut scratch = vec![7i16; x.len()];
            let mut got = vec![f32::NAN; rows.len()];
            K::linear_dequant(&w, &x, &mut scratch, (&dequant, &bias), scale, &mut got);
            prop_assert_eq!(bits(&got), bits(&want), "{} rows of {}", rows.len(), x.len());
            Ok(())
        })
    }

    /// `Kernels::requantize_activations` (the skip concatenation's), `i16` and `i8`.
    pub fn requantize_activations<K: Kernels>(cases: u32) -> Result<(), String> {
        fn check<K: Kernels, A: Activation>(
            (x, (_, (m, shift))): (Vec<A>, (i32, (i32, i32))),
        ) -> Result<(), TestCaseError> {
            let mut want = x.clone();
            Reference::requantize_activations(&mut want, m, shift);
            let mut got = x;
            K::requantize_activations(&mut got, m, shift);
            let widen = |v: &[A]| v.iter().map(|a| a.widen()).collect::<Vec<_>>();
            prop_assert_eq!(widen(&got), widen(&want), "multiplier {} shift {}", m, shift);
            Ok(())
        }
        run(cases, (0usize..480).prop_flat_map(|n| (activations::<i16>(n), requant_param())), check::<K, i16>)?;
        run(cases, (0usize..480).prop_flat_map(|n| (activations::<i8>(n), requant_param())), check::<K, i8>)
    }

    /// `Kernels::mish_film_quantize`, `i16` and `i8`.
    pub fn mish_film_quantize<K: Kernels>(cases: u32) -> Result<(), String> {
        run(cases, pass_case(), |c| check_pass::<K, i16>(Pass::Film, &c).and(check_pass::<K, i8>(Pass::Film, &c)))
    }

    /// `Kernels::mish_residual_quantize`, `i16` and `i8`.
    pub fn mish_residual_quantize<K: Kernels>(cases: u32) -> Result<(), String> {
        run(cases, pass_case(), |c| {
            check_pass::<K, i16>(Pass::Residual, &c).and(check_pass::<K, i8>(Pass::Residual, &c))
        })
    }

    /// `Kernels::mish_identity_quantize`, `i16` and `i8`.
    pub fn mish_identity_quantize<K: Kernels>(cases: u32) -> Result<(), String> {
        run(cases, pass_case(), |c| {
            check_pass::<K, i16>(Pass::Identity, &c).and(check_pass::<K, i8>(Pass::Identity, &c))
        })
    }

    /// The on-target check ([`crate::backend::kernel_check`], what every board runs) on the
    /// host: 8 seeds of 200 integer-kernel cases and 4 of 300 element-wise cases.
    pub fn kernel_check<K: Kernels>() -> Result<(), String> {
        use crate::backend::kernel_check::{check_elementwise_passes, check_integer_kernels, MEMORY_BYTES};
        let mut memory = vec![0u64; MEMORY_BYTES / 8];
        for seed in 0..8 {
            check_integer_kernels::<K>(seed, 200, &mut memory).map_err(|e| e.to_string())?;
        }
        for seed in 0..4 {
            check_elementwise_passes::<K>(seed, 300, &mut memory).map_err(|e| e.to_string())?;
        }
        Ok(())
    }
}

/// The integer conformance suite of one backend ([`integer`]): one test per integer kernel of
/// [`crate::backend::Kernels`], each against the reference backend on `$cases` proptest inputs
/// per kind of case (a fifth in a debug build), and `kernel_check`, the on-target check every board runs. Instantiated
/// once per backend the host runs in `backend/mod.rs`, beside the f32 suite.
macro_rules! integer_kernel_conformance {
    ($name:ident, $backend:ty, $cases:expr) => {
        mod $name {
            use crate::testing::integer as suite;

            type K = $backend;

            #[test]
            fn conv1d_acc() {
                suite::conv1d_acc::<K>($cases).unwrap()
            }

            #[test]
            fn conv_transpose1d_acc() {
                suite::conv_transpose1d_acc::<K>($cases).unwrap()
            }

            #[test]
            fn conv1d_dequant() {
                suite::conv1d_dequant::<K>($cases).unwrap()
            }

            #[test]
            fn conv_requant() {
                suite::conv_requant::<K>($cases).unwrap()
            }

            #[test]
            fn linear_acc() {
                suite::linear_acc::<K>($cases).unwrap()
            }

            #[test]
            fn linear_dequant() {
                suite::linear_dequant::<K>($cases).unwrap()
            }

            #[test]
            fn requantize_activations() {
                suite::requantize_activations::<K>($cases).unwrap()
            }

            #[test]
            fn mish_film_quantize() {
                suite::mish_film_quantize::<K>($cases).unwrap()
            }

            #[test]
            fn mish_residual_quantize() {
                suite::mish_residual_quantize::<K>($cases).unwrap()
            }

            #[test]
            fn mish_identity_quantize() {
                suite::mish_identity_quantize::<K>($cases).unwrap()
            }

            #[test]
            fn kernel_check() {
                suite::kernel_check::<K>().unwrap()
            }
        }
    };
}
pub(crate) use integer_kernel_conformance;
