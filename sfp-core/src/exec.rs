//! The executor: one walk over the [`Program`], for every numeric format and every kernel
//! backend.
//!
//! A numeric format ([`Format`]: f32 in [`crate::format::Float`], int8 weights with int16 or
//! int8 activations in [`crate::format::Quant`]) says what each layer's tensors are and how each op is
//! computed in that format; a backend ([`Kernels`]) supplies the convolution and dot-product
//! kernels the format's ops call. The executor owns what is common: binding every layer's
//! tensors in program order, the activation buffers and their ping-pong, the skip store, and
//! showing each site to an [`Observer`]. It is the only code that walks the network.

use crate::backend::Kernels;
use crate::error::Buffer;
use crate::program::{Layer, Op, Program, Segment, Site};
use crate::source::{Sequential, TensorSource};
use crate::tensor::BlockId;
use crate::window::RingView;
use crate::{EncoderConfig, Error, ModelConfig};

/// Sees every [`Site`]'s values during a forward pass (calibration, error reports);
/// [`NoObserver`] compiles to nothing.
pub trait Observer {
    /// Called once per site per evaluation with the site's `[channels, length]` values
    /// (f32 networks).
    fn observe(&mut self, site: Site, values: &[f32]);

    /// Called by quantised networks with the integers stored at `site` and their scale
    /// (`real = q · scale`), for per-layer error reports. Ignored by default.
    fn observe_quantized<A: crate::quant::Activation>(&mut self, site: Site, values: &[A], scale: f32) {
        let _ = (site, values, scale);
    }

    /// Called when an evaluation starts, before its first layer (per-layer profiles).
    /// Ignored by default.
    fn evaluation_begin(&mut self) {}

    /// Called after layer `index` of the program has run (per-layer profiles). Ignored by
    /// default.
    fn layer_done(&mut self, index: usize) {
        let _ = index;
    }
}

/// The observer of ordinary evaluation: does nothing.
pub struct NoObserver;

impl Observer for NoObserver {
    #[inline(always)]
    fn observe(&mut self, _: Site, _: &[f32]) {}
}

/// The time input of one evaluation: the time vector, and its index among the sampler's
/// time vectors when it is one of them (quantised formats tabulate time and need the index).
#[derive(Clone, Copy, Debug)]
pub struct Time<'t> {
    /// One flow time per window position.
    pub vector: &'t [f32],
    /// Its row in the sampler's time table, if known.
    pub index: Option<u32>,
    /// The scratch still holds the time conditioning of an evaluation of the same model at
    /// this same row, so a format may keep it instead of recomputing it (bit-identical either
    /// way). Only [`crate::Policy`], which owns its scratch, can know that; [`Time::new`]
    /// says `false`.
    pub(crate) repeat: bool,
}

impl<'t> Time<'t> {
    /// The time vector `vector`, row `index` of the sampler's time table if known.
    pub fn new(vector: &'t [f32], index: Option<u32>) -> Self {
        Self { vector, index, repeat: false }
    }

    /// This time again, on a scratch that still holds the evaluation before it: one of the
    /// same model at the same time (equal `vector` and `index`), the scratch untouched since.
    /// A format may then keep that evaluation's time conditioning (the f32 format keeps
    /// `Mish(time feature)`, an MLP over `W·dsed` sinusoids). When the promise holds the
    /// result is bit-identical to a fresh evaluation; when it does not, the velocity is
    /// wrong (never unsafe). [`crate::Policy`] evaluates its steady state this way.
    pub fn repeated(self) -> Self {
        Self { repeat: true, ..self }
    }
}

/// What binding a layer needs besides its tensor source.
#[derive(Clone, Copy, Debug)]
pub struct BindContext<'c> {
    /// The policy's configuration.
    pub config: &'c ModelConfig,
    /// Rows of the time table: the number of time vectors the sampler uses.
    pub time_rows: u32,
}

/// A numeric format: the tensors of each op and how each op is computed.
///
/// Implementations take their tensors from a [`TensorSource`] in the order they appear in a
/// blob (the `bind_*` functions, called in program order), so the binding code *is* the blob
/// layout of the format. Op functions get the layer's shapes from the [`Layer`].
pub trait Format {
    /// Element stored in activation buffers between layers.
    type Act: bytemuck::Pod + Default;
    /// Tensors every layer may use (lookup tables, global scales).
    type Globals<'a>: Copy + core::fmt::Debug;
    /// [`Op::Condition`]'s tensors.
    type Condition<'a>: Copy + core::fmt::Debug;
    /// [`Op::ResBlock`]'s tensors.
    type Res<'a>: Copy + core::fmt::Debug;
    /// [`Op::Downsample`]'s and [`Op::Upsample`]'s tensors.
    type Resample<'a>: Copy + core::fmt::Debug;
    /// [`Op::Concat`]'s tensors.
    type Concat<'a>: Copy + core::fmt::Debug;
    /// [`Op::FinalBlock`]'s tensors.
    type Final<'a>: Copy + core::fmt::Debug;
    /// [`Op::Output`]'s tensors.
    type Output<'a>: Copy + core::fmt::Debug;
    /// An encoder [`Op::Conv2d`]'s tensors.
    type Conv2d<'a>: Copy + core::fmt::Debug;
    /// The encoder's [`Op::SpatialSoftmax`] tensors (a quantised format's map scale).
    type Softmax<'a>: Copy + core::fmt::Debug;
    /// The encoder's [`Op::Features`] Linear.
    type Features<'a>: Copy + core::fmt::Debug;
    /// The format's own working memory for one evaluation, carved from the scratch words.
    type Workspace<'s>;

    /// Takes the globals (before any layer's tensors).
    fn bind_globals<'a>(cx: BindContext<'_>, src: &mut impl TensorSource<'a>) -> Result<Self::Globals<'a>, Error>;
    /// Takes [`Op::Condition`]'s tensors.
    fn bind_condition<'a>(cx: BindContext<'_>, src: &mut impl TensorSource<'a>) -> Result<Self::Condition<'a>, Error>;
    /// Takes a residual block's tensors.
    fn bind_res<'a>(
        cx: BindContext<'_>,
        layer: &Layer,
        block: BlockId,
        src: &mut impl TensorSource<'a>,
    ) -> Result<Self::Res<'a>, Error>;
    /// Takes a Downsample's or Upsample's tensors.
    fn bind_resample<'a>(
        cx: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<Self::Resample<'a>, Error>;
    /// Takes a concatenation's tensors.
    fn bind_concat<'a>(
        cx: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<Self::Concat<'a>, Error>;
    /// Takes the final block's tensors.
    fn bind_final<'a>(
        cx: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<Self::Final<'a>, Error>;
    /// Takes the output convolution's tensors.
    fn bind_output<'a>(
        cx: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<Self::Output<'a>, Error>;

    /// Takes an encoder convolution's tensors.
    fn bind_conv2d<'a>(
        cx: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<Self::Conv2d<'a>, Error>;
    /// Takes the spatial softmax's tensors.
    fn bind_softmax<'a>(
        cx: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<Self::Softmax<'a>, Error>;
    /// Takes the encoder's features Linear.
    fn bind_features<'a>(
        cx: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<Self::Features<'a>, Error>;

    /// Whether the time encoder is a table in this format (it then costs no MACs).
    const TIME_TABULATED: bool;
    /// f32 words of the workspace for `program`.
    fn workspace_words(program: &Program) -> usize;
    /// Lays the workspace out in `words` ([`Format::workspace_words`] of them).
    fn workspace<'s>(program: &Program, words: &'s mut [f32]) -> Self::Workspace<'s>;

    /// Computes the conditioning every residual block reads, into the workspace.
    fn condition<K: Kernels>(
        g: &Self::Globals<'_>,
        w: &Self::Condition<'_>,
        time: Time<'_>,
        global_cond: &[f32],
        ws: &mut Self::Workspace<'_>,
    ) -> Result<(), Error>;
    /// One value of the window as the network's input stores it.
    fn input(g: &Self::Globals<'_>, value: f32) -> Self::Act;
    /// A residual block from `x` into `out`; `h` is an activation-sized scratch buffer.
    /// Shows its FiLM output ([`Site::ResFilm`]) to `observer`.
    #[allow(clippy::too_many_arguments)]
    fn res_block<K: Kernels, O: Observer>(
        g: &Self::Globals<'_>,
        layer: &Layer,
        w: &Self::Res<'_>,
        x: &[Self::Act],
        out: &mut [Self::Act],
        h: &mut [Self::Act],
        ws: &mut Self::Workspace<'_>,
        observer: &mut O,
    );
    /// A Downsample or Upsample from `x` into `out`.
    fn resample<K: Kernels>(
        layer: &Layer,
        w: &Self::Resample<'_>,
        x: &[Self::Act],
        out: &mut [Self::Act],
        ws: &mut Self::Workspace<'_>,
    );
    /// Appends `skip` to `x` (which holds the layer's input in its first `cin·len` elements).
    fn concat<K: Kernels>(layer: &Layer, w: &Self::Concat<'_>, x: &mut [Self::Act], skip: &[Self::Act]);
    /// The final block from `x` into `out`.
    fn final_block<K: Kernels>(
        g: &Self::Globals<'_>,
        layer: &Layer,
        w: &Self::Final<'_>,
        x: &[Self::Act],
        out: &mut [Self::Act],
        ws: &mut Self::Workspace<'_>,
    );
    /// The output convolution from `x` into `velocity` (`[W, D]` rows); `h` is an
    /// activation-sized scratch buffer.
    fn output<K: Kernels>(
        layer: &Layer,
        w: &Self::Output<'_>,
        x: &[Self::Act],
        h: &mut [Self::Act],
        velocity: &mut [f32],
        ws: &mut Self::Workspace<'_>,
    );
    /// [`Op::Pixels`]: the centre crop of `frame` (`[H, W, C]` bytes, `encoder`'s frame) into
    /// `out` (`[C, crop_h·crop_w]`), each pixel as the format stores `p · 2/255 − 1`.
    fn pixels(g: &Self::Globals<'_>, layer: &Layer, encoder: &EncoderConfig, frame: &[u8], out: &mut [Self::Act]);
    /// An encoder convolution (with its ReLU unless it is the keypoint one) from `x` into `out`;
    /// it may use the workspace's kernel scratch (the columns), never its conditioning.
    fn conv2d<K: Kernels>(
        layer: &Layer,
        w: &Self::Conv2d<'_>,
        x: &[Self::Act],
        out: &mut [Self::Act],
        ws: &mut Self::Workspace<'_>,
    );
    /// The spatial softmax of `x`'s keypoint maps into `keypoints` (`2·keypoints` f32
    /// coordinates in every format: they are bounded, and the Linear after them is small).
    fn spatial_softmax<K: Kernels>(layer: &Layer, w: &Self::Softmax<'_>, x: &[Self::Act], keypoints: &mut [f32]);
    /// The features Linear from `keypoints` into `features` (f32, the denoiser's observation
    /// space).
    fn features<K: Kernels>(layer: &Layer, w: &Self::Features<'_>, keypoints: &[f32], features: &mut [f32]);
    /// Shows a layer's output at `site` to `observer`.
    fn observe<O: Observer>(
        observer: &mut O,
        site: Site,
        values: &[Self::Act],
        g: &Self::Globals<'_>,
        layer: &Bound<'_, Self>,
    ) where
        Self: Sized;
}

/// One layer's tensors, bound in its format.
pub enum Bound<'a, F: Format> {
    /// [`Op::Condition`].
    Condition(F::Condition<'a>),
    /// [`Op::Input`] (no tensors).
    Input,
    /// [`Op::ResBlock`].
    Res(F::Res<'a>),
    /// [`Op::SaveSkip`] (no tensors).
    SaveSkip,
    /// [`Op::Downsample`] or [`Op::Upsample`].
    Resample(F::Resample<'a>),
    /// [`Op::Concat`].
    Concat(F::Concat<'a>),
    /// [`Op::FinalBlock`].
    Final(F::Final<'a>),
    /// [`Op::Output`].
    Output(F::Output<'a>),
    /// [`Op::Pixels`] (no tensors).
    Pixels,
    /// [`Op::Conv2d`].
    Conv2d(F::Conv2d<'a>),
    /// [`Op::SpatialSoftmax`].
    SpatialSoftmax(F::Softmax<'a>),
    /// [`Op::Features`].
    Features(F::Features<'a>),
}

impl<F: Format> Clone for Bound<'_, F> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<F: Format> Copy for Bound<'_, F> {}

impl<F: Format> core::fmt::Debug for Bound<'_, F> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Bound::Condition(w) => f.debug_tuple("Condition").field(w).finish(),
            Bound::Input => f.write_str("Input"),
            Bound::Res(w) => f.debug_tuple("Res").field(w).finish(),
            Bound::SaveSkip => f.write_str("SaveSkip"),
            Bound::Resample(w) => f.debug_tuple("Resample").field(w).finish(),
            Bound::Concat(w) => f.debug_tuple("Concat").field(w).finish(),
            Bound::Final(w) => f.debug_tuple("Final").field(w).finish(),
            Bound::Output(w) => f.debug_tuple("Output").field(w).finish(),
            Bound::Pixels => f.write_str("Pixels"),
            Bound::Conv2d(w) => f.debug_tuple("Conv2d").field(w).finish(),
            Bound::SpatialSoftmax(w) => f.debug_tuple("SpatialSoftmax").field(w).finish(),
            Bound::Features(w) => f.debug_tuple("Features").field(w).finish(),
        }
    }
}

/// How the scratch words of one evaluation are divided.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScratchPlan {
    /// Words of each of the three activation buffers.
    pub activation_words: usize,
    /// Words of the skip store.
    pub skip_words: usize,
    /// Words of the format's workspace.
    pub workspace_words: usize,
}

impl ScratchPlan {
    /// The plan of format `F` for `program`.
    pub fn new<F: Format>(program: &Program) -> Self {
        Self {
            activation_words: words::<F::Act>(program.max_activation()),
            skip_words: words::<F::Act>(program.skip_len()),
            workspace_words: F::workspace_words(program),
        }
    }

    /// Total words.
    pub fn total(&self) -> usize {
        3 * self.activation_words + self.skip_words + self.workspace_words
    }

    /// The plan's regions of `scratch` (at least [`ScratchPlan::total`] words): the three
    /// activation buffers, the skip store and the format's workspace words.
    #[allow(clippy::type_complexity)]
    fn regions<'s>(&self, scratch: &'s mut [f32]) -> Result<([&'s mut [f32]; 3], &'s mut [f32], &'s mut [f32]), Error> {
        if scratch.len() < self.total() {
            return Err(Error::ArenaTooSmall { needed: self.total() as u32, available: scratch.len() as u32 });
        }
        let (a, rest) = scratch.split_at_mut(self.activation_words);
        let (b, rest) = rest.split_at_mut(self.activation_words);
        let (c, rest) = rest.split_at_mut(self.activation_words);
        let (skips, rest) = rest.split_at_mut(self.skip_words);
        Ok(([a, b, c], skips, &mut rest[..self.workspace_words]))
    }
}

/// Takes layer `layer`'s tensors from `source` in format `F`.
pub fn bind_layer<'a, F: Format>(
    cx: BindContext<'_>,
    layer: &Layer,
    source: &mut impl TensorSource<'a>,
) -> Result<Bound<'a, F>, Error> {
    Ok(match layer.op {
        Op::Condition => Bound::Condition(F::bind_condition(cx, source)?),
        Op::Input => Bound::Input,
        Op::ResBlock { block, .. } => Bound::Res(F::bind_res(cx, layer, block, source)?),
        Op::SaveSkip { .. } => Bound::SaveSkip,
        Op::Downsample { .. } | Op::Upsample { .. } => Bound::Resample(F::bind_resample(cx, layer, source)?),
        Op::Concat { .. } => Bound::Concat(F::bind_concat(cx, layer, source)?),
        Op::FinalBlock => Bound::Final(F::bind_final(cx, layer, source)?),
        Op::Output => Bound::Output(F::bind_output(cx, layer, source)?),
        #[cfg(feature = "camera")]
        Op::Pixels { .. } => Bound::Pixels,
        #[cfg(feature = "camera")]
        Op::Conv2d { .. } => Bound::Conv2d(F::bind_conv2d(cx, layer, source)?),
        #[cfg(feature = "camera")]
        Op::SpatialSoftmax { .. } => Bound::SpatialSoftmax(F::bind_softmax(cx, layer, source)?),
        #[cfg(feature = "camera")]
        Op::Features => Bound::Features(F::bind_features(cx, layer, source)?),
        // Built without camera policies, no program has these layers (the blob is refused
        // first); the arm keeps the encoder's binding code out of a state-only firmware.
        #[cfg(not(feature = "camera"))]
        Op::Pixels { .. } | Op::Conv2d { .. } | Op::SpatialSoftmax { .. } | Op::Features => {
            return Err(Error::CameraNotBuilt)
        }
    })
}

/// Takes every tensor of `program` in format `F` from `source` (the globals, then each layer
/// in program order): what a blob of the format holds after its normaliser. Used at load time
/// to check a blob, and by tools that list, write or check a format's tensors.
pub fn bind_all<'a, F: Format>(
    program: &Program,
    time_rows: u32,
    source: &mut impl TensorSource<'a>,
) -> Result<(), Error> {
    bind_segments::<F, _>(program, time_rows, source, |_, _| {})
}

/// [`bind_all`], showing `source` to `at_segment` before each [`Segment`]'s first tensor (the
/// loader records where each starts: [`TensorSource::next_offset`]).
pub fn bind_segments<'a, F: Format, S: TensorSource<'a>>(
    program: &Program,
    time_rows: u32,
    source: &mut S,
    mut at_segment: impl FnMut(Segment, &S),
) -> Result<(), Error> {
    let cx = BindContext { config: program.config(), time_rows };
    F::bind_globals(cx, source)?;
    for segment in [Segment::Encoder, Segment::Denoiser] {
        at_segment(segment, source);
        for layer in program.segment(segment) {
            bind_layer::<F>(cx, layer, source)?;
        }
    }
    Ok(())
}

/// Where the network's tensors begin in a data section the writer laid out, in bytes: the
/// globals' first and each [`Segment`]'s first; the loader records them with
/// [`bind_segments`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TensorStarts {
    /// The globals' first tensor (the network's first, after the normaliser's).
    pub globals: usize,
    /// [`Segment::Encoder`]'s first tensor (the end of the globals).
    pub encoder: usize,
    /// [`Segment::Denoiser`]'s first tensor (the end of the encoder's).
    pub denoiser: usize,
}

impl TensorStarts {
    /// Where `segment`'s first tensor is.
    pub fn segment(&self, segment: Segment) -> usize {
        match segment {
            Segment::Encoder => self.encoder,
            Segment::Denoiser => self.denoiser,
        }
    }
}

/// A checked data section's network tensors and where they begin: the globals and each
/// [`Segment`]'s first tensor, recorded once (at load time, from the [`bind_all`] walk that
/// checks them), so that [`forward`] binds a segment's layers from its own first tensor.
#[derive(Clone, Copy, Debug)]
pub struct Tensors<'a> {
    data: &'a [u8],
    starts: TensorStarts,
}

impl<'a> Tensors<'a> {
    /// The network tensors in the data section `data`, beginning at `starts`.
    pub fn new(data: &'a [u8], starts: TensorStarts) -> Self {
        Self { data, starts }
    }

    /// Where `segment`'s first tensor is, in bytes into the data section.
    pub fn start(&self, segment: Segment) -> usize {
        self.starts.segment(segment)
    }

    /// The globals, in order.
    pub fn globals(&self) -> Sequential<'a> {
        Sequential::new(self.data, self.starts.globals)
    }

    /// `segment`'s layers' tensors, in order.
    pub fn segment(&self, segment: Segment) -> Sequential<'a> {
        Sequential::new(self.data, self.start(segment))
    }

    /// The same tensors at the same places in `data`, a copy of this data section.
    pub(crate) fn rebased<'b>(&self, data: &'b [u8]) -> Tensors<'b> {
        Tensors { data, starts: self.starts }
    }
}

/// One walk over `segment` of `program` in format `F` with kernels `K`: for
/// [`Segment::Denoiser`], one evaluation `v_θ(sample, timestep, global_cond)`. It binds the
/// globals and then the segment's layers from `tensors` as it goes (the blob's data, checked
/// when it was loaded; the segment's layers from its own first tensor on; binding a layer costs
/// a few instructions per tensor, and the model keeps no per-tensor table in RAM).
///
/// `sample` is the window as rows of `D` (row `w` = position `w`), `global_cond` has `H·O`
/// values (normalised, oldest observation first), `velocity` receives `[W, D]`; `scratch`
/// needs [`ScratchPlan::total`] words. The observer's `layer_done` gets each layer's index in
/// [`Program::layers`].
#[allow(clippy::too_many_arguments)]
pub fn forward<'a, F: Format, K: Kernels, O: Observer>(
    program: &Program,
    segment: Segment,
    time_rows: u32,
    tensors: &Tensors<'a>,
    sample: RingView<'_>,
    time: Time<'_>,
    global_cond: &[f32],
    scratch: &mut [f32],
    velocity: &mut [f32],
    observer: &mut O,
) -> Result<(), Error> {
    let cfg = program.config();
    check_len(Buffer::Sample, sample.len() * sample.dim(), cfg.window_len())?;
    check_len(Buffer::Sample, sample.dim(), cfg.action_dim as usize)?;
    check_len(Buffer::Timestep, time.vector.len(), cfg.window as usize)?;
    check_len(Buffer::GlobalCond, global_cond.len(), cfg.global_cond_dim() as usize)?;
    check_len(Buffer::Velocity, velocity.len(), cfg.window_len())?;
    let ([a, b, c], skips, ws_words) = ScratchPlan::new::<F>(program).regions(scratch)?;
    let mut ws = F::workspace(program, ws_words);
    let (mut x, h, mut y) = (acts::<F::Act>(a), acts::<F::Act>(b), acts::<F::Act>(c));
    let skips = acts::<F::Act>(skips);
    observer.evaluation_begin();
    let cx = BindContext { config: cfg, time_rows };
    let g = &F::bind_globals(cx, &mut tensors.globals())?;
    let source = &mut tensors.segment(segment);

    // One walk over the segment's layers (for the denoiser, the whole program until an
    // observation encoder, `Segment::Encoder`, is built before it).
    let first = program.segment_start(segment);
    for (index, layer) in program.segment(segment).iter().enumerate() {
        let (n_in, n_out) = (layer.input_len(), layer.output_len());
        let bound = bind_layer::<F>(cx, layer, source)?;
        match (layer.op, &bound) {
            (Op::Condition, Bound::Condition(w)) => F::condition::<K>(g, w, time, global_cond, &mut ws)?,
            (Op::Input, Bound::Input) => {
                // Channel-major: x[c, w] = sample[w, c].
                let w_len = sample.len();
                for w in 0..w_len {
                    for (ch, &v) in sample.row(w).iter().enumerate() {
                        x[ch * w_len + w] = F::input(g, v);
                    }
                }
            }
            (Op::ResBlock { .. }, Bound::Res(w)) => {
                F::res_block::<K, O>(g, layer, w, &x[..n_in], &mut y[..n_out], h, &mut ws, observer);
                core::mem::swap(&mut x, &mut y);
            }
            (Op::SaveSkip { offset, .. }, Bound::SaveSkip) => {
                skips[offset as usize..][..n_in].copy_from_slice(&x[..n_in]);
            }
            (Op::Downsample { .. } | Op::Upsample { .. }, Bound::Resample(w)) => {
                F::resample::<K>(layer, w, &x[..n_in], &mut y[..n_out], &mut ws);
                core::mem::swap(&mut x, &mut y);
            }
            (Op::Concat { skip_offset, .. }, Bound::Concat(w)) => {
                let skip = &skips[skip_offset as usize..][..n_out - n_in];
                F::concat::<K>(layer, w, &mut x[..n_out], skip);
            }
            (Op::FinalBlock, Bound::Final(w)) => {
                F::final_block::<K>(g, layer, w, &x[..n_in], &mut y[..n_out], &mut ws);
                core::mem::swap(&mut x, &mut y);
            }
            (Op::Output, Bound::Output(w)) => F::output::<K>(layer, w, &x[..n_in], h, velocity, &mut ws),
            // `bind_layer` binds each op's own kind of tensors.
            _ => return Err(Error::MalformedHeader),
        }
        if let Some(site) = layer.output_site() {
            F::observe(observer, site, &x[..n_out], g, &bound);
        }
        observer.layer_done(first + index);
    }
    Ok(())
}

/// One walk over the observation encoder ([`Segment::Encoder`]) of `program` in format `F`
/// with kernels `K`: `frame` (`[H, W, C]` bytes, the encoder config's frame) to `features`
/// (the encoder's `features` values, the first part of the newest observation the denoiser
/// sees). It uses the activation buffers of `scratch` and the kernels' scratch of the format's
/// workspace (a quantised format's columns), never its conditioning, so a time conditioning
/// the f32 format keeps for [`Time::repeated`] stays valid.
#[cfg(feature = "camera")]
pub fn encode<'a, F: Format, K: Kernels, O: Observer>(
    program: &Program,
    tensors: &Tensors<'a>,
    frame: &[u8],
    scratch: &mut [f32],
    features: &mut [f32],
    observer: &mut O,
) -> Result<(), Error> {
    let cfg = program.config();
    let encoder = cfg.encoder.as_ref().ok_or(Error::ObservationKind { needs_frame: false })?;
    check_len(Buffer::Frame, frame.len(), encoder.frame_len())?;
    check_len(Buffer::Features, features.len(), encoder.features as usize)?;
    // The spatial softmax's f32 coordinates go in the third activation buffer.
    let ([a, b, keypoints], _, ws_words) = ScratchPlan::new::<F>(program).regions(scratch)?;
    let (mut x, mut y) = (acts::<F::Act>(a), acts::<F::Act>(b));
    let mut ws = F::workspace(program, ws_words);
    observer.evaluation_begin();
    // The encoder's layers never read the time rows (only the denoiser's condition does).
    let cx = BindContext { config: cfg, time_rows: 0 };
    let g = &F::bind_globals(cx, &mut tensors.globals())?;
    let source = &mut tensors.segment(Segment::Encoder);
    for (index, layer) in program.segment(Segment::Encoder).iter().enumerate() {
        let (n_in, n_out) = (layer.input_len(), layer.output_len());
        let bound = bind_layer::<F>(cx, layer, source)?;
        match (layer.op, &bound) {
            (Op::Pixels { .. }, Bound::Pixels) => F::pixels(g, layer, encoder, frame, &mut x[..n_out]),
            (Op::Conv2d { .. }, Bound::Conv2d(w)) => {
                F::conv2d::<K>(layer, w, &x[..n_in], &mut y[..n_out], &mut ws);
                core::mem::swap(&mut x, &mut y);
            }
            (Op::SpatialSoftmax { .. }, Bound::SpatialSoftmax(w)) => {
                F::spatial_softmax::<K>(layer, w, &x[..n_in], &mut keypoints[..n_out]);
                observer.observe(Site::Keypoints, &keypoints[..n_out]);
            }
            (Op::Features, Bound::Features(w)) => F::features::<K>(layer, w, &keypoints[..n_in], features),
            // Only encoder ops are built into the encoder segment.
            _ => return Err(Error::MalformedHeader),
        }
        if let (Some(site), false) = (layer.output_site(), matches!(layer.op, Op::SpatialSoftmax { .. })) {
            F::observe(observer, site, &x[..n_out], g, &bound);
        }
        observer.layer_done(index);
    }
    Ok(())
}

fn check_len(buffer: Buffer, found: usize, expected: usize) -> Result<(), Error> {
    if found == expected {
        Ok(())
    } else {
        Err(Error::BufferLength { buffer, expected: expected as u32, found: found as u32 })
    }
}

/// Writes channel-major `[D, W]` network output as window rows `[W, D]`.
pub(crate) fn channels_to_rows(out: &[f32], len: usize, velocity: &mut [f32]) {
    let d = out.len() / len;
    for (w, row) in velocity.chunks_exact_mut(d).enumerate() {
        for (ch, v) in row.iter_mut().enumerate() {
            *v = out[ch * len + w];
        }
    }
}

/// Views f32 scratch words as activation storage (every activation type packs evenly into
/// 4-byte words).
fn acts<A: bytemuck::Pod>(words: &mut [f32]) -> &mut [A] {
    bytemuck::cast_slice_mut(words)
}

/// f32 words that hold `n` elements of `T`.
pub(crate) fn words<T>(n: usize) -> usize {
    (n * core::mem::size_of::<T>()).div_ceil(4)
}

/// Splits `n` elements of `T` off the front of `words`, which it views as `T`; the rest
/// stays words. Formats lay out their workspace with it.
pub(crate) fn carve<'s, T: bytemuck::Pod>(words: &mut &'s mut [f32], n: usize) -> &'s mut [T] {
    let (head, tail) = core::mem::take(words).split_at_mut(self::words::<T>(n));
    *words = tail;
    &mut bytemuck::cast_slice_mut(head)[..n]
}

#[cfg(test)]
mod tests {
    use std::vec;
    use std::vec::Vec;

    use super::*;
    use crate::backend::Reference;
    use crate::format::Float;
    use crate::noise::GaussianNoise;

    fn program() -> Program {
        let config = ModelConfig::new(2, 3, 2, 8, &[8, 16], 3, 8, 16, 100.0).unwrap();
        Program::new(&config).unwrap()
    }

    /// `n` f32 words of small pseudo-random values, as a data section's bytes.
    fn data(seed: u64, n: usize) -> Vec<f32> {
        let mut noise = GaussianNoise::new(seed);
        (0..n).map(|_| 0.1 * noise.next_gaussian()).collect()
    }

    /// Where the tensors of `program` in format `F` begin in `data` from `at` on, as the loader
    /// records them (`bind_segments`, the source's positions).
    fn starts<F: Format>(program: &Program, data: &[u8], at: usize) -> TensorStarts {
        let mut source = Sequential::new(data, at);
        let mut starts = TensorStarts { globals: at, ..TensorStarts::default() };
        bind_segments::<F, _>(program, 1, &mut source, |segment, s| match segment {
            Segment::Encoder => starts.encoder = s.position(),
            Segment::Denoiser => starts.denoiser = s.position(),
        })
        .unwrap();
        starts
    }

    /// The f32 tensors of `program` in `data`, as the loader records them.
    fn tensors<'a>(program: &Program, data: &'a [u8]) -> Tensors<'a> {
        Tensors::new(data, starts::<Float>(program, data, 0))
    }

    /// One denoiser evaluation of `program` over the f32 tensors in `data`.
    fn velocity(program: &Program, data: &[u8]) -> Vec<u32> {
        let cfg = *program.config();
        let tensors = tensors(program, data);
        let window: Vec<f32> = (0..cfg.window_len()).map(|i| (i as f32 * 0.37).sin()).collect();
        let time = vec![0.25; cfg.window as usize];
        let cond: Vec<f32> = (0..cfg.global_cond_dim()).map(|i| i as f32 * 0.1 - 0.2).collect();
        let mut scratch = vec![0.0; ScratchPlan::new::<Float>(program).total()];
        let mut out = vec![0.0; cfg.window_len()];
        let sample = RingView::contiguous(&window, cfg.action_dim as usize);
        let time = Time::new(&time, None);
        forward::<Float, Reference, _>(
            program,
            Segment::Denoiser,
            1,
            &tensors,
            sample,
            time,
            &cond,
            &mut scratch,
            &mut out,
            &mut NoObserver,
        )
        .unwrap();
        out.iter().map(|v| v.to_bits()).collect()
    }

    #[test]
    fn a_program_without_an_encoder_starts_its_denoiser_at_the_first_layer_tensor() {
        let p = program();
        let words = data(1, 200_000);
        let bytes: &[u8] = bytemuck::cast_slice(&words);
        // The f32 format has no global tensors: the denoiser's are the network's first.
        let start = |s: TensorStarts| (s.globals, s.encoder, s.denoiser);
        assert_eq!(start(starts::<Float>(&p, bytes, 0)), (0, 0, 0));
        // After a normaliser of 48 bytes the network (and both segments) start at 48.
        assert_eq!(start(starts::<Float>(&p, bytes, 48)), (48, 48, 48));
        // A quantised format's globals (io scales, Mish table) come before the segments.
        let zeros = [0.0f32; 2048];
        let mut source = Sequential::new(bytemuck::cast_slice(&zeros), 0);
        let cx = BindContext { config: p.config(), time_rows: 1 };
        crate::format::Quant::<i16>::bind_globals(cx, &mut source).unwrap();
        let globals = (16 + crate::quant::MishTable::LEN * 4).next_multiple_of(16);
        assert_eq!(source.position(), globals);
    }

    /// An encoder before the denoiser (here two copies of the denoiser's first residual block,
    /// whose tensors the f32 format binds by shape) moves the denoiser's first tensor past the
    /// encoder's, and the denoiser's walk over the same tensors there gives the same velocity,
    /// bit for bit, as without the encoder.
    #[test]
    fn the_denoiser_walk_starts_after_the_encoders_tensors() {
        let p = program();
        let block = *p.layers().iter().find(|l| matches!(l.op, Op::ResBlock { .. })).unwrap();
        let with_encoder = p.with_encoder(&[block, block]);
        assert_eq!(with_encoder.segment(Segment::Encoder).len(), 2);
        assert_eq!(with_encoder.segment(Segment::Denoiser), p.layers());

        let words = data(2, 200_000);
        let bytes: &[u8] = bytemuck::cast_slice(&words);
        let want = velocity(&p, bytes);
        // The encoder's tensors, as many bytes as binding its two blocks takes.
        let encoder_bytes = {
            let cx = BindContext { config: p.config(), time_rows: 1 };
            let mut source = Sequential::new(bytes, 0);
            for layer in with_encoder.segment(Segment::Encoder) {
                bind_layer::<Float>(cx, layer, &mut source).unwrap();
            }
            source.position()
        };
        assert!(encoder_bytes > 0 && encoder_bytes % 16 == 0);
        let mut shifted = data(3, encoder_bytes / 4);
        shifted.extend_from_slice(&words);
        let shifted_bytes: &[u8] = bytemuck::cast_slice(&shifted);
        let t = tensors(&with_encoder, shifted_bytes);
        assert_eq!((t.start(Segment::Encoder), t.start(Segment::Denoiser)), (0, encoder_bytes));
        assert_eq!(velocity(&with_encoder, shifted_bytes), want);
        // Started at the encoder's tensors instead, the walk would read other weights.
        assert_ne!(velocity(&p, shifted_bytes), want);
    }
}
