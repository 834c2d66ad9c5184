//! A loaded policy: its layer program, sampler and normaliser, and the blob's checked tensor
//! data, all borrowing the blob.
//!
//! The numeric format and the kernel backend are chosen here and nowhere else: the format by
//! the blob's precision code (the `with_format!` macro is the one match on it), the backend by
//! the type parameter of [`Model::evaluate_with`] ([`DefaultKernels`] for [`Model::evaluate`]).
//!
//! A model is small (the program and a few slice headers: about 2 KiB on a 32-bit part)
//! because it keeps no per-tensor table: the loader checks every tensor once, and each
//! evaluation takes the tensors again from the data section, where the writer's layout puts
//! each at a place its shape determines ([`Sequential`]).

use crate::backend::layout::{pack_blocked8, pack_transposed_blocked8};
use crate::backend::{DefaultKernels, Kernels, PackedKernels, WeightLayout};
use crate::blob::{Blob, DType, Precision};
use crate::exec::{bind_all, bind_segments, Format, NoObserver, Observer, ScratchPlan, TensorStarts, Tensors, Time};
#[cfg(feature = "f32")]
use crate::format::Float;
use crate::format::Quant;
use crate::normalizer::Normalizer;
use crate::program::{Program, Segment};
use crate::schedule::tau;
use crate::source::{LoadChecks, Sequential, TensorSource};
use crate::tensor::{Element, TensorPath};
use crate::window::RingView;
use crate::{Error, ModelConfig, SamplerKind};

/// Runs `$body` with `$F` the [`Format`] of `$precision`: the one place a precision is matched.
macro_rules! with_format {
    ($precision:expr, $F:ident => $body:expr) => {
        match $precision {
            #[cfg(feature = "f32")]
            Precision::F32 => {
                type $F = Float;
                $body
            }
            // Built without the f32 format: its blobs are refused by name.
            #[cfg(not(feature = "f32"))]
            Precision::F32 => return Err(Error::UnsupportedPrecision { code: Precision::F32 as u8 }),
            Precision::Int8x16 => {
                type $F = Quant<i16>;
                $body
            }
            Precision::Int8x8 => {
                type $F = Quant<i8>;
                $body
            }
        }
    };
}

/// How a policy's working memory is divided, in f32 words.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ArenaPlan {
    /// The action window, `W·D` (a ring buffer).
    pub window: usize,
    /// The normalised observation history, `H·O` (a ring buffer).
    pub history: usize,
    /// Network output, `W·D`; also stages the incoming noise row.
    pub velocity: usize,
    /// The time vector handed to the network, `W`.
    pub timestep: usize,
    /// The flattened history handed to the network, `H·O`.
    pub global_cond: usize,
    /// Network scratch.
    pub scratch: usize,
}

impl ArenaPlan {
    /// The plan for a policy of `config` whose network needs `scratch` words.
    pub fn with_scratch(config: &ModelConfig, scratch: usize) -> Self {
        let history = config.global_cond_dim() as usize;
        Self {
            window: config.window_len(),
            history,
            velocity: config.window_len(),
            timestep: config.window as usize,
            global_cond: history,
            scratch,
        }
    }

    /// Total words.
    pub fn total(&self) -> usize {
        self.window + self.history + self.velocity + self.timestep + self.global_cond + self.scratch
    }
}

/// A policy ready to run: nothing here owns memory beyond the program and slice headers.
#[derive(Clone, Debug)]
pub struct Model<'a> {
    program: Program,
    sampler: SamplerKind,
    precision: Precision,
    normalizer: Normalizer<'a>,
    /// The blob's data section.
    data: &'a [u8],
    /// The network's tensors in it (after the normaliser's) and where each segment's start.
    tensors: Tensors<'a>,
    /// The order of its f32 convolution and Linear weights: PyTorch's, unless repacked.
    layout: WeightLayout,
}

/// Runs `$body` with `$K` the backend that reads `$layout`.
macro_rules! with_kernels {
    ($layout:expr, $K:ident => $body:expr) => {
        match $layout {
            WeightLayout::Torch => {
                type $K = DefaultKernels;
                $body
            }
            WeightLayout::Blocked8 => {
                type $K = PackedKernels;
                $body
            }
        }
    };
}

impl<'a> Model<'a> {
    /// Takes every tensor a model of `precision` driven by `sampler` needs from `source`, in
    /// blob order (normaliser first, then the network in program order), with the load-time
    /// value checks ([`LoadChecks`]). What the loader runs over a blob's table; tools run it
    /// over other sources to check, list or order a format's tensors.
    pub fn check_tensors(
        config: &ModelConfig,
        precision: Precision,
        sampler: SamplerKind,
        source: &mut impl TensorSource<'a>,
    ) -> Result<(), Error> {
        Self::check_segments(config, precision, sampler, source).map(|_| ())
    }

    /// [`Model::check_tensors`], returning where the network's tensors (after the
    /// normaliser's) and each segment's begin in the source's data section (0 for a source that
    /// does not know: [`TensorSource::next_offset`]).
    fn check_segments(
        config: &ModelConfig,
        precision: Precision,
        sampler: SamplerKind,
        source: &mut impl TensorSource<'a>,
    ) -> Result<TensorStarts, Error> {
        let program = Program::new(config)?;
        sampler.validate(config.window)?;
        let source = &mut LoadChecks(source);
        Normalizer::build(config, source, crate::normalizer::OBSERVATION_LIMIT)?;
        let rows = sampler.time_vectors(config.window);
        let at = |source: &LoadChecks<_>| source.next_offset().unwrap_or(0);
        let mut starts = TensorStarts { globals: at(source), ..TensorStarts::default() };
        let mark = |segment, source: &LoadChecks<_>| match segment {
            Segment::Encoder => starts.encoder = at(source),
            Segment::Denoiser => starts.denoiser = at(source),
        };
        with_format!(precision, F => bind_segments::<F, _>(&program, rows, source, mark))?;
        Ok(starts)
    }

    /// Parses and checks a blob (see [`Blob::parse`]): every tensor's name, shape, element type
    /// and values, and the working-memory figure; then borrows its data.
    ///
    /// ```
    /// # fn demo(flash: &[u8]) -> Result<(), sfp_core::Error> {
    /// let model = sfp_core::Model::from_blob(flash)?;
    /// let words = model.arena_len(); // size the caller's working memory from this
    /// # let _ = words; Ok(()) }
    /// ```
    pub fn from_blob(bytes: &'a [u8]) -> Result<Self, Error> {
        let blob = Blob::parse(bytes)?;
        let precision = Precision::from_code(blob.header().precision)?;
        let sampler = blob.header().sampler()?;
        let config = blob.config();
        let mut tensors = blob.tensors();
        let starts = Self::check_segments(config, precision, sampler, &mut tensors)?;
        tensors.finish()?;
        // The checked table is the canonical layout, so the same tensors follow from the shapes.
        let mut data = Sequential::new(blob.data(), 0);
        let normalizer = Normalizer::build(config, &mut data, blob.header().obs_limit)?;
        let model = Self {
            program: Program::new(config)?,
            sampler,
            precision,
            normalizer,
            data: blob.data(),
            tensors: Tensors::new(blob.data(), TensorStarts { globals: data.position(), ..starts }),
            layout: WeightLayout::Torch,
        };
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

    /// The numeric format.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// The order of the f32 convolution and Linear weights ([`Model::packed`]).
    pub fn weight_layout(&self) -> WeightLayout {
        self.layout
    }

    /// f32 words of memory [`Model::packed`] copies the tensors into.
    pub fn packed_words(&self) -> usize {
        self.data.len().div_ceil(4)
    }

    /// A copy of this model in `words` ([`Model::packed_words`] long) with its f32 convolution,
    /// transposed convolution and Linear weights reordered for [`PackedKernels`], the fastest host backend: on x86-64
    /// [`WeightLayout::Blocked8`], read by the AVX2 kernels without transposes. The copy
    /// borrows `words` only (the blob may go) and evaluates bit-identically to this model; a
    /// quantised model, or one on a target whose kernels read PyTorch's order, is copied as is.
    /// Packing is for hosts (the copy needs RAM the size of the weights); a microcontroller
    /// runs the blob from flash.
    ///
    /// ```
    /// # fn demo(blob: &[u8]) -> Result<(), sfp_core::Error> {
    /// let model = sfp_core::Model::from_blob(blob)?;
    /// let mut words = vec![0.0f32; model.packed_words()];
    /// let fast = model.packed(&mut words)?;
    /// # let _ = fast; Ok(()) }
    /// ```
    pub fn packed<'b>(&self, words: &'b mut [f32]) -> Result<Model<'b>, Error> {
        let needed = self.packed_words();
        let available = words.len();
        let words = words
            .get_mut(..needed)
            .ok_or(Error::ArenaTooSmall { needed: needed as u32, available: available as u32 })?;
        bytemuck::cast_slice_mut::<f32, u8>(words)[..self.data.len()].copy_from_slice(self.data);
        let layout = if self.precision == Precision::F32 { PackedKernels::WEIGHT_LAYOUT } else { WeightLayout::Torch };
        if layout == WeightLayout::Blocked8 {
            let rows = self.sampler.time_vectors(self.config().window);
            let packer = &mut Packer { source: self.tensors.globals(), data: self.data, out: &mut *words };
            with_format!(self.precision, F => bind_all::<F>(&self.program, rows, packer))?;
        }
        let data = &bytemuck::cast_slice::<f32, u8>(words)[..self.data.len()];
        let normalizer = Normalizer::build(self.config(), &mut Sequential::new(data, 0), self.normalizer.obs_limit())?;
        let tensors = self.tensors.rebased(data);
        Ok(Model { program: self.program.clone(), normalizer, data, tensors, layout, ..*self })
    }

    /// Multiply-accumulates of one network evaluation (= one steady-state control step).
    pub fn macs(&self) -> u64 {
        self.program.macs(Self::time_tabulated(self.precision))
    }

    /// Whether `precision` tabulates the time encoder (which then costs no MACs).
    pub fn time_tabulated(precision: Precision) -> bool {
        // Only a format this build lacks gives an error, and f32 (the one that can be left
        // out) does not tabulate.
        Self::format_time_tabulated(precision).unwrap_or(false)
    }

    fn format_time_tabulated(precision: Precision) -> Result<bool, Error> {
        Ok(with_format!(precision, F => F::TIME_TABULATED))
    }

    /// Scratch words one [`Model::evaluate`] needs.
    pub fn scratch_len(&self) -> usize {
        // A model exists only in a format this build runs, so this is never the fallback.
        Self::scratch_words(&self.program, self.precision).unwrap_or(0)
    }

    /// Scratch words of `program` in `precision`, or the error for a format not built in.
    fn scratch_words(program: &Program, precision: Precision) -> Result<usize, Error> {
        Ok(with_format!(precision, F => ScratchPlan::new::<F>(program).total()))
    }

    /// f32 words of working memory a [`crate::Policy`] needs (window, history and scratch).
    pub fn arena_len(&self) -> usize {
        ArenaPlan::with_scratch(self.config(), self.scratch_len()).total()
    }

    /// [`Model::arena_len`] of a model of `config` in `precision`, without a blob (what a
    /// writer puts in the blob header, and what a board sizes its arena from).
    pub fn arena_words(config: &ModelConfig, precision: Precision) -> Result<usize, Error> {
        let program = Program::new(config)?;
        let scratch = Self::scratch_words(&program, precision)?;
        Ok(ArenaPlan::with_scratch(config, scratch).total())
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
        self.evaluate_at(sample, Time::new(timestep, schedule_index), global_cond, scratch, velocity, &mut NoObserver)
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
        self.evaluate_at(sample, Time::new(timestep, schedule_index), global_cond, scratch, velocity, observer)
    }

    /// One evaluation with this model's kernels at `time` (which [`crate::Policy`] marks as a
    /// repeat when its scratch still holds that row's time conditioning).
    pub(crate) fn evaluate_at(
        &self,
        sample: RingView<'_>,
        time: Time<'_>,
        global_cond: &[f32],
        scratch: &mut [f32],
        velocity: &mut [f32],
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        with_kernels!(self.layout, K => self.evaluate_with::<K>(sample, time, global_cond, scratch, velocity, observer))
    }

    /// One evaluation with the kernels of backend `K` (every backend gives the same result;
    /// tests run the whole network on each). An f32 model runs only on a backend that reads
    /// its weight layout ([`Error::WeightLayout`] otherwise).
    pub fn evaluate_with<K: Kernels>(
        &self,
        sample: RingView<'_>,
        time: Time<'_>,
        global_cond: &[f32],
        scratch: &mut [f32],
        velocity: &mut [f32],
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        // Only x86-64 and aarch64 have kernels, and so models, in another order than PyTorch's.
        #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
        if self.precision == Precision::F32 && K::WEIGHT_LAYOUT != self.layout {
            return Err(Error::WeightLayout { model: self.layout, kernels: K::WEIGHT_LAYOUT });
        }
        let rows = self.sampler.time_vectors(self.config().window);
        let (program, tensors) = (&self.program, &self.tensors);
        with_format!(self.precision, F => {
            let index = match time.index {
                None if F::TIME_TABULATED => Some(self.schedule_index(time.vector)?),
                index => index,
            };
            let time = Time { index, ..time };
            let segment = Segment::Denoiser;
            crate::exec::forward::<F, K, _>(program, segment, rows, tensors, sample, time, global_cond, scratch, velocity, observer)
        })
    }

    /// A camera policy's observation encoder over `frame` (`[H, W, C]` bytes) into
    /// `features` (its `features` values), with this model's kernels: what [`crate::Policy`]
    /// runs once per observation. `scratch` needs [`Model::scratch_len`] words; its
    /// activation buffers and kernel scratch are written, never a kept time conditioning
    /// ([`crate::exec::encode`]).
    #[cfg(feature = "camera")]
    pub fn encode(
        &self,
        frame: &[u8],
        scratch: &mut [f32],
        features: &mut [f32],
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        with_kernels!(self.layout, K => self.encode_with::<K>(frame, scratch, features, observer))
    }

    /// [`Model::encode`] with the kernels of backend `K`.
    #[cfg(feature = "camera")]
    pub fn encode_with<K: Kernels>(
        &self,
        frame: &[u8],
        scratch: &mut [f32],
        features: &mut [f32],
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        let (program, tensors) = (&self.program, &self.tensors);
        with_format!(self.precision, F => {
            crate::exec::encode::<F, K, _>(program, tensors, frame, scratch, features, observer)
        })
    }

    /// `Mish(time_encoder(timestep))` of an f32 model into `out` (`dsed` values): what a
    /// quantised blob tabulates. `scratch` needs [`Model::scratch_len`] words.
    #[cfg(feature = "f32")]
    pub fn time_feature(&self, timestep: &[f32], scratch: &mut [f32], out: &mut [f32]) -> Result<(), Error> {
        use crate::exec::{bind_layer, BindContext, Bound};
        use crate::program::Op;

        if self.precision != Precision::F32 {
            return Err(Error::UnsupportedPrecision { code: self.precision as u8 });
        }
        // The condition layer is the denoiser's first, its tensors the first of the segment.
        let cx = BindContext { config: self.config(), time_rows: 0 };
        Float::bind_globals(cx, &mut self.tensors.globals())?;
        let denoiser = self.program.segment(Segment::Denoiser);
        let layer = denoiser.first().filter(|l| l.op == Op::Condition).ok_or(Error::MalformedHeader)?;
        let source = &mut self.tensors.segment(Segment::Denoiser);
        let Bound::Condition(w) = bind_layer::<Float>(cx, layer, source)? else { return Err(Error::MalformedHeader) };
        let plan = ScratchPlan::new::<Float>(&self.program);
        let (needed, available) = (plan.workspace_words as u32, scratch.len() as u32);
        let words = scratch.get_mut(..plan.workspace_words).ok_or(Error::ArenaTooSmall { needed, available })?;
        let mut ws = Float::workspace(&self.program, words);
        with_kernels!(self.layout, K => Float::time_feature::<K>(&w, self.config().time_embed_scale, timestep, &mut ws));
        let feature = &Float::conditioning(&ws)[..out.len()];
        for (o, &v) in out.iter_mut().zip(feature) {
            *o = crate::backend::reference::mish(v);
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
                    SamplerKind::Ddim { steps, .. } => SamplerKind::ddim_timestep(steps, i) as f32,
                    SamplerKind::Streaming { execute, chunks } => {
                        SamplerKind::streaming_step(execute, chunks, w as u32, i) as f32
                    }
                };
                (t - expected).abs() <= 1e-6
            })
        };
        (0..self.sampler.time_vectors(window)).find(|&i| matches(i)).ok_or(Error::UnscheduledTime)
    }
}

/// Passes a model's tensors through from `source` (over `data`) and writes its f32
/// convolution, transposed convolution and Linear weights into `out`, a copy of `data`, in
/// [`WeightLayout::Blocked8`] at their own offsets.
struct Packer<'a, 'o> {
    source: Sequential<'a>,
    data: &'a [u8],
    out: &'o mut [f32],
}

impl<'a> TensorSource<'a> for Packer<'a, '_> {
    fn take<T: Element>(&mut self, path: TensorPath, shape: crate::tensor::Shape) -> Result<&'a [T], Error> {
        let values = self.source.take::<T>(path, shape)?;
        if T::DTYPE != DType::F32 || !matches!(shape.dims().len(), 2 | 3) {
            return Ok(values);
        }
        // The encoder's 2-D convolutions read PyTorch's order on every backend
        // ([`Kernels::conv2d`]); its features Linear is packed like every Linear.
        if matches!(path, TensorPath::Op { .. }) && shape.dims().len() == 3 {
            return Ok(values);
        }
        let at = (values.as_ptr() as usize - self.data.as_ptr() as usize) / 4;
        let out = self.out.get_mut(at..at + values.len()).ok_or(Error::TensorBounds { path })?;
        let torch = bytemuck::cast_slice(values);
        // Convolutions are [cout, cin, k], transposed ones [cin, cout, k], Linears [out, in].
        match *shape.dims() {
            [cin, cout, k] if matches!(path, TensorPath::Upsample(..)) => {
                pack_transposed_blocked8(torch, (cin as usize, cout as usize, k as usize), out)
            }
            [cout, cin, k] => pack_blocked8(torch, cout as usize, (cin * k) as usize, out),
            [rows, n] => pack_blocked8(torch, rows as usize, n as usize, out),
            _ => {}
        }
        Ok(values)
    }
}
