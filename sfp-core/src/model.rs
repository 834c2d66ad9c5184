//! A loaded policy: its layer program, sampler, normaliser and network tensors, all borrowing
//! the blob.
//!
//! The numeric format and the kernel backend are chosen here and nowhere else: the format by
//! the blob's precision code ([`Backbone`]), the backend by the type parameter of
//! [`Model::evaluate_with`] ([`DefaultKernels`] for [`Model::evaluate`]).

use crate::backend::{DefaultKernels, Kernels};
use crate::blob::{Blob, Precision};
use crate::exec::{Format, Net, NoObserver, Observer, ScratchPlan, Time};
use crate::float::Float;
use crate::normalizer::Normalizer;
use crate::program::{Op, Program};
use crate::quant::Quant;
use crate::sampler::ArenaPlan;
use crate::schedule::tau;
use crate::tensor::{FiniteSource, TensorSource};
use crate::window::RingView;
use crate::{Error, ModelConfig, SamplerKind};

/// The velocity network's tensors in one of the blob precisions.
#[derive(Clone, Debug)]
pub enum Backbone<'a> {
    /// f32 weights and activations.
    F32(Net<'a, Float>),
    /// int8 weights, int16 activations.
    Int8x16(Net<'a, Quant<i16>>),
    /// int8 weights, int8 activations.
    Int8x8(Net<'a, Quant<i8>>),
}

/// Runs `$body` with `$net` bound to the backbone's network and `$F` to its [`Format`]: the
/// one place a precision is matched.
macro_rules! with_format {
    ($backbone:expr, $net:pat, $F:ident => $body:expr) => {
        match $backbone {
            Backbone::F32($net) => {
                type $F = Float;
                $body
            }
            Backbone::Int8x16($net) => {
                type $F = Quant<i16>;
                $body
            }
            Backbone::Int8x8($net) => {
                type $F = Quant<i8>;
                $body
            }
        }
    };
}

/// A policy ready to run: nothing here owns memory beyond slice headers and the program.
#[derive(Clone, Debug)]
pub struct Model<'a> {
    program: Program,
    sampler: SamplerKind,
    normalizer: Normalizer<'a>,
    backbone: Backbone<'a>,
}

impl<'a> Model<'a> {
    /// Builds an f32 model from any tensor source (normaliser first, then the network in
    /// program order). The caller checks that the source has nothing left over.
    pub fn build(config: &ModelConfig, source: &mut impl TensorSource<'a>) -> Result<Self, Error> {
        Self::build_with(config, Precision::F32, SamplerKind::Shifted, source)
    }

    /// Builds a model of `precision` driven by `sampler` from any tensor source. Every f32
    /// value is checked to be finite on the way in ([`FiniteSource`]).
    pub fn build_with(
        config: &ModelConfig,
        precision: Precision,
        sampler: SamplerKind,
        source: &mut impl TensorSource<'a>,
    ) -> Result<Self, Error> {
        let source = &mut FiniteSource(source);
        let program = Program::new(config)?;
        sampler.validate(config.window)?;
        let normalizer = Normalizer::build(config, source)?;
        let rows = sampler.time_vectors(config.window);
        let backbone = match precision {
            Precision::F32 => Backbone::F32(Net::bind(&program, rows, source)?),
            Precision::Int8x16 => Backbone::Int8x16(Net::bind(&program, rows, source)?),
            Precision::Int8x8 => Backbone::Int8x8(Net::bind(&program, rows, source)?),
        };
        Ok(Self { program, sampler, normalizer, backbone })
    }

    /// Parses and checks a blob (see [`Blob::parse`]) and borrows its weights.
    ///
    /// ```
    /// # fn demo(flash: &[u8]) -> Result<(), sfp_core::Error> {
    /// let model = sfp_core::Model::from_blob(flash)?;
    /// let words = model.arena_len(); // size the caller's working memory from this
    /// # let _ = words; Ok(()) }
    /// ```
    pub fn from_blob(bytes: &'a [u8]) -> Result<Self, Error> {
        let blob = Blob::parse(bytes)?;
        let mut tensors = blob.tensors();
        let precision = Precision::from_code(blob.header().precision)?;
        let sampler = blob.header().sampler()?;
        let model = Self::build_with(blob.config(), precision, sampler, &mut tensors)?;
        tensors.finish()?;
        let needed = model.arena_len() as u32;
        let stated = blob.header().arena_words;
        if stated != needed {
            return Err(Error::ArenaMismatch { stated, needed });
        }
        Ok(model)
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        self.program.config()
    }

    /// The layer program.
    pub fn program(&self) -> &Program {
        &self.program
    }

    /// The sampler that drives the network.
    pub fn sampler(&self) -> SamplerKind {
        self.sampler
    }

    /// The normaliser.
    pub fn normalizer(&self) -> &Normalizer<'a> {
        &self.normalizer
    }

    /// The network's tensors.
    pub fn backbone(&self) -> &Backbone<'a> {
        &self.backbone
    }

    /// The numeric format.
    pub fn precision(&self) -> Precision {
        match self.backbone {
            Backbone::F32(_) => Precision::F32,
            Backbone::Int8x16(_) => Precision::Int8x16,
            Backbone::Int8x8(_) => Precision::Int8x8,
        }
    }

    /// Multiply-accumulates of one network evaluation (= one steady-state control step).
    pub fn macs(&self) -> u64 {
        with_format!(&self.backbone, _, F => self.program.macs(F::TIME_TABULATED))
    }

    /// Scratch words one [`Model::evaluate`] needs.
    pub fn scratch_len(&self) -> usize {
        with_format!(&self.backbone, _, F => ScratchPlan::new::<F>(&self.program).total())
    }

    /// f32 words of working memory a [`crate::Policy`] needs (window, history and scratch).
    pub fn arena_len(&self) -> usize {
        ArenaPlan::with_scratch(self.config(), self.scratch_len()).total()
    }

    /// One network evaluation. `timestep` is the time vector; quantised backbones evaluate
    /// only their sampler's time vectors (their time conditioning is a table) and find the
    /// vector's index from it, or take it from `schedule_index` when the caller knows it.
    pub fn evaluate(
        &self,
        sample: RingView<'_>,
        timestep: &[f32],
        schedule_index: Option<u32>,
        global_cond: &[f32],
        scratch: &mut [f32],
        velocity: &mut [f32],
    ) -> Result<(), Error> {
        let time = Time { vector: timestep, index: schedule_index };
        self.evaluate_with::<DefaultKernels>(sample, time, global_cond, scratch, velocity, &mut NoObserver)
    }

    /// [`Model::evaluate`] with an observer of the quantisation sites (f32 values for f32
    /// backbones, integers and scales for quantised ones).
    #[allow(clippy::too_many_arguments)]
    pub fn evaluate_observed(
        &self,
        sample: RingView<'_>,
        timestep: &[f32],
        schedule_index: Option<u32>,
        global_cond: &[f32],
        scratch: &mut [f32],
        velocity: &mut [f32],
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        let time = Time { vector: timestep, index: schedule_index };
        self.evaluate_with::<DefaultKernels>(sample, time, global_cond, scratch, velocity, observer)
    }

    /// One evaluation with the kernels of backend `K` (every backend gives the same result;
    /// tests run the whole network on each).
    pub fn evaluate_with<K: Kernels>(
        &self,
        sample: RingView<'_>,
        time: Time<'_>,
        global_cond: &[f32],
        scratch: &mut [f32],
        velocity: &mut [f32],
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        with_format!(&self.backbone, net, F => {
            let index = match time.index {
                None if F::TIME_TABULATED => Some(self.schedule_index(time.vector)?),
                index => index,
            };
            let time = Time { index, ..time };
            net.forward::<K, _>(&self.program, sample, time, global_cond, scratch, velocity, observer)
        })
    }

    /// `Mish(time_encoder(timestep))` of an f32 model into `out` (`dsed` values): what a
    /// quantised blob tabulates. `scratch` needs [`Model::scratch_len`] words.
    pub fn time_feature(&self, timestep: &[f32], scratch: &mut [f32], out: &mut [f32]) -> Result<(), Error> {
        let Backbone::F32(net) = &self.backbone else {
            return Err(Error::UnsupportedPrecision { code: self.precision() as u8 });
        };
        let condition = self.program.layers().iter().zip(net.layers()).find(|(l, _)| l.op == Op::Condition);
        let Some((_, crate::exec::Bound::Condition(w))) = condition else { return Err(Error::MalformedHeader) };
        let plan = ScratchPlan::new::<Float>(&self.program);
        let (needed, available) = (plan.workspace_words as u32, scratch.len() as u32);
        let words = scratch.get_mut(..plan.workspace_words).ok_or(Error::ArenaTooSmall { needed, available })?;
        let mut ws = Float::workspace(&self.program, words);
        Float::time_feature::<DefaultKernels>(w, self.config().time_embed_scale, timestep, &mut ws);
        let feature = &Float::conditioning(&ws)[..out.len()];
        for (o, &v) in out.iter_mut().zip(feature) {
            *o = crate::ops::mish(v);
        }
        Ok(())
    }

    /// The index of the sampler's time vector equal to `timestep` (to within 1e-6), if any.
    pub fn schedule_index(&self, timestep: &[f32]) -> Result<u32, Error> {
        let window = self.config().window;
        if timestep.len() != window as usize {
            let (expected, found) = (window, timestep.len() as u32);
            return Err(Error::BufferLength { buffer: crate::Buffer::Timestep, expected, found });
        }
        let matches = |i: u32| {
            timestep.iter().enumerate().all(|(w, &t)| {
                let expected = match self.sampler {
                    SamplerKind::Shifted => tau(i, w as u32, window),
                    SamplerKind::Chunked { euler_steps, .. } => i as f32 / euler_steps as f32,
                };
                (t - expected).abs() <= 1e-6
            })
        };
        (0..self.sampler.time_vectors(window)).find(|&i| matches(i)).ok_or(Error::UnscheduledTime)
    }
}
