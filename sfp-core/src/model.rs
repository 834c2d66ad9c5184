//! A loaded policy: configuration, normaliser and network, all borrowing the blob.

use crate::blob::{Blob, Precision};
use crate::network::{Network, Observer};
use crate::normalizer::Normalizer;
use crate::quant::QNetwork;
use crate::sampler::ArenaPlan;
use crate::schedule::tau;
use crate::tensor::TensorSource;
use crate::window::RingView;
use crate::{Error, ModelConfig, SamplerKind};

/// The velocity network in one of the blob precisions.
#[derive(Clone, Debug)]
pub enum Backbone<'a> {
    /// f32 weights and activations.
    F32(Network<'a>),
    /// int8 weights, int16 activations.
    Int8x16(QNetwork<'a, i16>),
    /// int8 weights, int8 activations.
    Int8x8(QNetwork<'a, i8>),
}

/// A policy ready to run: nothing here owns memory beyond a few slice headers.
#[derive(Clone, Debug)]
pub struct Model<'a> {
    config: ModelConfig,
    sampler: SamplerKind,
    normalizer: Normalizer<'a>,
    backbone: Backbone<'a>,
}

impl<'a> Model<'a> {
    /// Builds an f32 model from any tensor source (normaliser first, then the network in
    /// architecture order). The caller checks that the source has nothing left over.
    pub fn build(config: &ModelConfig, source: &mut impl TensorSource<'a>) -> Result<Self, Error> {
        Self::build_with(config, Precision::F32, SamplerKind::Shifted, source)
    }

    /// Builds a model of `precision` driven by `sampler` from any tensor source.
    pub fn build_with(
        config: &ModelConfig,
        precision: Precision,
        sampler: SamplerKind,
        source: &mut impl TensorSource<'a>,
    ) -> Result<Self, Error> {
        config.validate()?;
        sampler.validate(config.window)?;
        let normalizer = Normalizer::build(config, source)?;
        let rows = sampler.time_vectors(config.window);
        let backbone = match precision {
            Precision::F32 => Backbone::F32(Network::build(config, source)?),
            Precision::Int8x16 => Backbone::Int8x16(QNetwork::build(config, rows, source)?),
            Precision::Int8x8 => Backbone::Int8x8(QNetwork::build(config, rows, source)?),
        };
        Ok(Self { config: *config, sampler, normalizer, backbone })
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
        &self.config
    }

    /// The sampler that drives the network.
    pub fn sampler(&self) -> SamplerKind {
        self.sampler
    }

    /// The normaliser.
    pub fn normalizer(&self) -> &Normalizer<'a> {
        &self.normalizer
    }

    /// The velocity network.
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
        match &self.backbone {
            Backbone::F32(n) => n.macs(),
            Backbone::Int8x16(n) => n.macs(),
            Backbone::Int8x8(n) => n.macs(),
        }
    }

    /// Scratch words one [`Model::evaluate`] needs.
    pub fn scratch_len(&self) -> usize {
        match &self.backbone {
            Backbone::F32(n) => n.scratch_len(),
            Backbone::Int8x16(n) => n.scratch_len(),
            Backbone::Int8x8(n) => n.scratch_len(),
        }
    }

    /// f32 words of working memory a [`crate::Policy`] needs (window, history and scratch).
    pub fn arena_len(&self) -> usize {
        ArenaPlan::with_scratch(&self.config, self.scratch_len()).total()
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
        self.evaluate_observed(
            sample,
            timestep,
            schedule_index,
            global_cond,
            scratch,
            velocity,
            &mut crate::network::NoObserver,
        )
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
        let index = || schedule_index.map_or_else(|| self.schedule_index(timestep), Ok);
        match &self.backbone {
            Backbone::F32(n) => n.forward_observed(sample, timestep, global_cond, scratch, velocity, observer),
            Backbone::Int8x16(n) => n.forward_observed(sample, index()?, global_cond, scratch, velocity, observer),
            Backbone::Int8x8(n) => n.forward_observed(sample, index()?, global_cond, scratch, velocity, observer),
        }
    }

    /// The index of the sampler's time vector equal to `timestep` (to within 1e-6), if any.
    pub fn schedule_index(&self, timestep: &[f32]) -> Result<u32, Error> {
        let window = self.config.window;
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
