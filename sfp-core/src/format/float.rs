//! The f32 format: the docs/spec.md §4 network in f32 over borrowed f32 weights, as a [`Format`] for
//! the executor. This is the arithmetic the PyTorch goldens check.

use crate::backend::Conv1dShape;
use crate::backend::Kernels;
use crate::exec::{carve, channels_to_rows, BindContext, Bound, Format, Observer, Time};
use crate::program::{Layer, Op, Program, Site};
use crate::source::TensorSource;
use crate::tensor::{BlockId, Param, ResPart, Shape, TensorPath};
use crate::EncoderConfig;
use crate::Error;

/// A convolution's weights: `[cout, cin, k]` (`[cin, cout, k]` when transposed) and `[cout]`.
#[derive(Clone, Copy, Debug)]
pub struct Conv<'a> {
    /// The weight.
    pub weight: &'a [f32],
    /// The bias.
    pub bias: &'a [f32],
}

/// GroupNorm affine parameters.
#[derive(Clone, Copy, Debug)]
pub struct Norm<'a> {
    /// Per-channel scale.
    pub gamma: &'a [f32],
    /// Per-channel shift.
    pub beta: &'a [f32],
}

/// A Linear layer: `[out, in]` weight, `[out]` bias.
#[derive(Clone, Copy, Debug)]
pub struct Dense<'a> {
    /// `[out, in]`.
    pub weight: &'a [f32],
    /// `[out]`.
    pub bias: &'a [f32],
}

/// `ConditionalResidualBlock1D` with FiLM scale and bias.
#[derive(Clone, Copy, Debug)]
pub struct ResBlock<'a> {
    /// First convolution (`blocks.0`).
    pub conv1: Conv<'a>,
    /// First GroupNorm.
    pub norm1: Norm<'a>,
    /// FiLM Linear: `Mish(g)` → `[scale; bias]`.
    pub film: Dense<'a>,
    /// Second convolution (`blocks.1`).
    pub conv2: Conv<'a>,
    /// Second GroupNorm.
    pub norm2: Norm<'a>,
    /// 1×1 residual convolution when in ≠ out channels; identity otherwise.
    pub residual: Option<Conv<'a>>,
}

/// The time encoder's two Linears.
#[derive(Clone, Copy, Debug)]
pub struct TimeEncoder<'a> {
    /// `diffusion_step_encoder.1`: `W·dsed → 4·dsed`.
    pub hidden: Dense<'a>,
    /// `diffusion_step_encoder.3`: `4·dsed → dsed`.
    pub out: Dense<'a>,
}

/// The final block: convolution and GroupNorm (8 groups).
#[derive(Clone, Copy, Debug)]
pub struct FinalBlock<'a> {
    /// The convolution.
    pub conv: Conv<'a>,
    /// The GroupNorm.
    pub norm: Norm<'a>,
}

/// The f32 [`Format`].
#[derive(Clone, Copy, Debug)]
pub struct Float;

/// The f32 workspace of one evaluation.
pub struct Workspace<'s> {
    embedding: &'s mut [f32],
    hidden: &'s mut [f32],
    /// `Mish(g)`: the FiLM input.
    cond: &'s mut [f32],
    film: &'s mut [f32],
    cols: &'s mut [f32],
}

/// The workspace regions in order, in f32 words: embedding, hidden, cond, film, columns.
fn regions(program: &Program) -> [usize; 5] {
    let cfg = program.config();
    let dsed = cfg.diffusion_step_embed_dim as usize;
    let columns = program.max_conv_scratch(|s, len, t| crate::backend::conv_scratch(s, len, t).f32_words);
    [cfg.window as usize * dsed, 4 * dsed, cfg.cond_dim() as usize, 2 * program.widest_block(), columns]
}

/// Takes a convolution's weight and bias for geometry `s`.
fn conv_weights<'a>(
    src: &mut impl TensorSource<'a>,
    path: impl Fn(Param) -> TensorPath,
    s: &Conv1dShape,
    transposed: bool,
) -> Result<Conv<'a>, Error> {
    Ok(Conv {
        weight: src.take::<f32>(path(Param::Weight), Shape::conv_weight(s, transposed))?,
        bias: src.take::<f32>(path(Param::Bias), Shape::d1(s.cout as u32))?,
    })
}

/// Takes a GroupNorm's affine parameters (shared by every format: GroupNorm runs in f32).
pub(crate) fn norm_weights<'a>(
    src: &mut impl TensorSource<'a>,
    path: impl Fn(Param) -> TensorPath,
    channels: u32,
) -> Result<Norm<'a>, Error> {
    Ok(Norm {
        gamma: src.take::<f32>(path(Param::Weight), Shape::d1(channels))?,
        beta: src.take::<f32>(path(Param::Bias), Shape::d1(channels))?,
    })
}

fn dense_weights<'a>(
    src: &mut impl TensorSource<'a>,
    path: impl Fn(Param) -> TensorPath,
    inputs: u32,
    outputs: u32,
) -> Result<Dense<'a>, Error> {
    Ok(Dense {
        weight: src.take::<f32>(path(Param::Weight), Shape::d2(outputs, inputs))?,
        bias: src.take::<f32>(path(Param::Bias), Shape::d1(outputs))?,
    })
}

/// The path of a resampling layer's tensors.
pub(crate) fn resample_path(layer: &Layer) -> impl Fn(Param) -> TensorPath {
    let op = layer.op;
    move |p| match op {
        crate::program::Op::Upsample { level } => TensorPath::Upsample(level, p),
        crate::program::Op::Downsample { level } => TensorPath::Downsample(level, p),
        // Only resampling layers ask for these paths.
        _ => TensorPath::Downsample(u8::MAX, p),
    }
}

/// `Conv1dBlock`: convolution → GroupNorm → Mish, from `x` into `out`.
#[allow(clippy::too_many_arguments)]
fn conv_norm_mish<K: Kernels>(
    s: &Conv1dShape,
    conv: &Conv<'_>,
    norm: &Norm<'_>,
    groups: usize,
    x: &[f32],
    len: usize,
    out: &mut [f32],
    cols: &mut [f32],
) {
    K::conv1d(s, x, len, conv.weight, conv.bias, out, cols);
    K::group_norm_in_place(out, s.cout, groups, norm.gamma, norm.beta);
    K::mish_in_place(out);
}

impl Float {
    /// `Mish(time_encoder(timestep))`: the time half of the FiLM input, `dsed` values
    /// (the exporter tabulates it for quantised blobs).
    pub fn time_feature<K: Kernels>(
        w: &TimeEncoder<'_>,
        time_embed_scale: f32,
        timestep: &[f32],
        ws: &mut Workspace<'_>,
    ) {
        let dsed = ws.hidden.len() / 4;
        super::embed::sinusoidal_embeddings(timestep.iter().map(|&t| t * time_embed_scale), dsed, ws.embedding);
        K::linear(ws.embedding, w.hidden.weight, w.hidden.bias, ws.hidden);
        K::mish_in_place(ws.hidden);
        K::linear(ws.hidden, w.out.weight, w.out.bias, &mut ws.cond[..dsed]);
    }

    /// The conditioning vector `Mish(g)` the last evaluation computed.
    pub fn conditioning<'w>(ws: &'w Workspace<'_>) -> &'w [f32] {
        ws.cond
    }
}

impl Format for Float {
    type Act = f32;
    type Globals<'a> = f32;
    type Condition<'a> = TimeEncoder<'a>;
    type Res<'a> = ResBlock<'a>;
    type Resample<'a> = Conv<'a>;
    type Concat<'a> = ();
    type Final<'a> = FinalBlock<'a>;
    type Output<'a> = Conv<'a>;
    type Conv2d<'a> = Conv<'a>;
    type Softmax<'a> = ();
    type Features<'a> = Dense<'a>;
    type Workspace<'s> = Workspace<'s>;

    const TIME_TABULATED: bool = false;

    /// The f32 format's one global is the config's `time_embed_scale`.
    fn bind_globals<'a>(cx: BindContext<'_>, _: &mut impl TensorSource<'a>) -> Result<f32, Error> {
        Ok(cx.config.time_embed_scale)
    }

    fn bind_condition<'a>(cx: BindContext<'_>, src: &mut impl TensorSource<'a>) -> Result<TimeEncoder<'a>, Error> {
        let dsed = cx.config.diffusion_step_embed_dim;
        Ok(TimeEncoder {
            hidden: dense_weights(src, |p| TensorPath::TimeEncoder(1, p), cx.config.window * dsed, 4 * dsed)?,
            out: dense_weights(src, |p| TensorPath::TimeEncoder(3, p), 4 * dsed, dsed)?,
        })
    }

    fn bind_res<'a>(
        cx: BindContext<'_>,
        layer: &Layer,
        block: BlockId,
        src: &mut impl TensorSource<'a>,
    ) -> Result<ResBlock<'a>, Error> {
        let path = |part| move |param| block.path(part, param);
        Ok(ResBlock {
            conv1: conv_weights(src, path(ResPart::Conv(0)), &layer.conv(), false)?,
            norm1: norm_weights(src, path(ResPart::Norm(0)), layer.cout)?,
            conv2: conv_weights(src, path(ResPart::Conv(1)), &layer.conv2(), false)?,
            norm2: norm_weights(src, path(ResPart::Norm(1)), layer.cout)?,
            film: dense_weights(src, path(ResPart::Film), cx.config.cond_dim(), 2 * layer.cout)?,
            residual: match layer.residual() {
                Some(s) => Some(conv_weights(src, path(ResPart::Residual), &s, false)?),
                None => None,
            },
        })
    }

    fn bind_resample<'a>(
        _: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<Conv<'a>, Error> {
        conv_weights(src, resample_path(layer), &layer.conv(), layer.transposed())
    }

    fn bind_concat<'a>(_: BindContext<'_>, _: &Layer, _: &mut impl TensorSource<'a>) -> Result<(), Error> {
        Ok(())
    }

    fn bind_final<'a>(
        _: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<FinalBlock<'a>, Error> {
        Ok(FinalBlock {
            conv: conv_weights(src, TensorPath::FinalBlockConv, &layer.conv(), false)?,
            norm: norm_weights(src, TensorPath::FinalBlockNorm, layer.cout)?,
        })
    }

    fn bind_output<'a>(_: BindContext<'_>, layer: &Layer, src: &mut impl TensorSource<'a>) -> Result<Conv<'a>, Error> {
        conv_weights(src, TensorPath::FinalConv, &layer.conv(), false)
    }

    fn bind_conv2d<'a>(_: BindContext<'_>, layer: &Layer, src: &mut impl TensorSource<'a>) -> Result<Conv<'a>, Error> {
        let s = layer.conv2d();
        Ok(Conv {
            weight: src.take::<f32>(layer.encoder_path(Param::Weight), Shape::conv2d_weight(&s))?,
            bias: src.take::<f32>(layer.encoder_path(Param::Bias), Shape::d1(layer.cout))?,
        })
    }

    fn bind_softmax<'a>(_: BindContext<'_>, _: &Layer, _: &mut impl TensorSource<'a>) -> Result<(), Error> {
        Ok(())
    }

    fn bind_features<'a>(
        _: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<Dense<'a>, Error> {
        encoder_features(layer, src)
    }

    fn workspace_words(program: &Program) -> usize {
        regions(program).iter().sum()
    }

    fn workspace<'s>(program: &Program, mut words: &'s mut [f32]) -> Workspace<'s> {
        let [embedding, hidden, cond, film, cols] = regions(program).map(|n| carve(&mut words, n));
        Workspace { embedding, hidden, cond, film, cols }
    }

    /// `Mish(g)` with `g = [time_encoder(timestep); global_cond]`: every FiLM Linear starts
    /// with that Mish, so it is done once per evaluation. A repeated time row keeps the time
    /// half from the evaluation before (in a steady state every step has the same time
    /// vector): Mish is element-wise, so `cond[..dsed]` is what recomputing would give.
    fn condition<K: Kernels>(
        &time_embed_scale: &f32,
        w: &TimeEncoder<'_>,
        time: Time<'_>,
        global_cond: &[f32],
        ws: &mut Workspace<'_>,
    ) -> Result<(), Error> {
        let dsed = ws.hidden.len() / 4;
        if !time.repeat {
            Self::time_feature::<K>(w, time_embed_scale, time.vector, ws);
            K::mish_in_place(&mut ws.cond[..dsed]);
        }
        ws.cond[dsed..].copy_from_slice(global_cond);
        K::mish_in_place(&mut ws.cond[dsed..]);
        Ok(())
    }

    fn input(_: &f32, value: f32) -> f32 {
        value
    }

    fn res_block<K: Kernels, O: Observer>(
        _: &f32,
        layer: &Layer,
        blk: &ResBlock<'_>,
        x: &[f32],
        out: &mut [f32],
        h: &mut [f32],
        ws: &mut Workspace<'_>,
        observer: &mut O,
    ) {
        let (cout, len, groups) = (layer.cout as usize, layer.len_in as usize, layer.groups as usize);
        let h = &mut h[..cout * len];
        conv_norm_mish::<K>(&layer.conv(), &blk.conv1, &blk.norm1, groups, x, len, h, ws.cols);
        let film = &mut ws.film[..2 * cout];
        K::linear(ws.cond, blk.film.weight, blk.film.bias, film);
        let (scale, bias) = film.split_at(cout);
        for ((row, &s), &b) in h.chunks_exact_mut(len).zip(scale).zip(bias) {
            for v in row {
                *v = s * *v + b;
            }
        }
        if let Some(site) = layer.film_site() {
            observer.observe(site, h);
        }
        conv_norm_mish::<K>(&layer.conv2(), &blk.conv2, &blk.norm2, groups, h, len, out, ws.cols);
        match (&blk.residual, layer.residual()) {
            (Some(r), Some(s)) => {
                K::conv1d(&s, x, len, r.weight, r.bias, h, ws.cols);
                for (o, &v) in out.iter_mut().zip(h.iter()) {
                    *o += v;
                }
            }
            _ => {
                for (o, &v) in out.iter_mut().zip(x) {
                    *o += v;
                }
            }
        }
    }

    fn resample<K: Kernels>(layer: &Layer, w: &Conv<'_>, x: &[f32], out: &mut [f32], ws: &mut Workspace<'_>) {
        let (s, len) = (layer.conv(), layer.len_in as usize);
        if layer.transposed() {
            K::conv_transpose1d(&s, x, len, w.weight, w.bias, out, ws.cols);
        } else {
            K::conv1d(&s, x, len, w.weight, w.bias, out, ws.cols);
        }
    }

    fn concat<K: Kernels>(layer: &Layer, _: &(), x: &mut [f32], skip: &[f32]) {
        x[layer.input_len()..].copy_from_slice(skip);
    }

    fn final_block<K: Kernels>(
        _: &f32,
        layer: &Layer,
        w: &FinalBlock<'_>,
        x: &[f32],
        out: &mut [f32],
        ws: &mut Workspace<'_>,
    ) {
        let (len, groups) = (layer.len_in as usize, layer.groups as usize);
        conv_norm_mish::<K>(&layer.conv(), &w.conv, &w.norm, groups, x, len, out, ws.cols);
    }

    fn output<K: Kernels>(
        layer: &Layer,
        w: &Conv<'_>,
        x: &[f32],
        h: &mut [f32],
        velocity: &mut [f32],
        ws: &mut Workspace<'_>,
    ) {
        let (d, len) = (layer.cout as usize, layer.len_in as usize);
        let out = &mut h[..d * len];
        K::conv1d(&layer.conv(), x, len, w.weight, w.bias, out, ws.cols);
        channels_to_rows(out, len, velocity);
    }

    fn pixels(_: &f32, _: &Layer, e: &EncoderConfig, frame: &[u8], out: &mut [f32]) {
        for_each_crop_pixel(e, frame, out, |p| p as f32 * (2.0 / 255.0) - 1.0);
    }

    fn conv2d<K: Kernels>(layer: &Layer, w: &Conv<'_>, x: &[f32], out: &mut [f32], _: &mut Workspace<'_>) {
        K::conv2d(&layer.conv2d(), x, w.weight, w.bias, out);
        if !matches!(layer.op, Op::Conv2d { keypoints: true, .. }) {
            for v in out.iter_mut() {
                *v = v.max(0.0);
            }
        }
    }

    fn spatial_softmax<K: Kernels>(layer: &Layer, _: &(), x: &[f32], keypoints: &mut [f32]) {
        let s = layer.conv2d();
        crate::backend::reference::spatial_softmax(x, s.height, s.width, keypoints);
    }

    fn features<K: Kernels>(_: &Layer, w: &Dense<'_>, keypoints: &[f32], features: &mut [f32]) {
        K::linear(keypoints, w.weight, w.bias, features);
    }

    fn observe<O: Observer>(observer: &mut O, site: Site, values: &[f32], _: &f32, _: &Bound<'_, Self>) {
        observer.observe(site, values);
    }
}

/// The encoder's features Linear (f32 in every format).
pub(crate) fn encoder_features<'a>(layer: &Layer, src: &mut impl TensorSource<'a>) -> Result<Dense<'a>, Error> {
    dense_weights(src, |p| layer.encoder_path(p), layer.cin, layer.cout)
}

/// Writes `map(p)` of every pixel value `p` of the centre crop of `frame` (`[H, W, C]` bytes,
/// rows top to bottom, channels interleaved as a camera delivers them) into `out`
/// (channel-major `[C, crop_h, crop_w]`, as the convolutions read it): the crop every format's
/// [`Format::pixels`] takes (at evaluation, diffusion_policy's `eval_fixed_crop`).
pub(crate) fn for_each_crop_pixel<T>(e: &EncoderConfig, frame: &[u8], out: &mut [T], map: impl Fn(u8) -> T) {
    let (w, c) = (e.width as usize, e.channels as usize);
    let (ch, cw) = (e.crop_height as usize, e.crop_width as usize);
    // torchvision's CenterCrop: the top-left corner at round((H - h) / 2).
    let (top, left) = (crop_start(e.height as usize, ch), crop_start(w, cw));
    for (channel, plane) in out.chunks_exact_mut(ch * cw).enumerate() {
        for (y, dst_row) in plane.chunks_exact_mut(cw).enumerate() {
            let row = &frame[((top + y) * w + left) * c..][..cw * c];
            for (o, pixel) in dst_row.iter_mut().zip(row.chunks_exact(c)) {
                *o = map(pixel[channel]);
            }
        }
    }
}

/// The first row (or column) of a centre crop of `crop` out of `n`: torchvision's
/// `int(round((n - crop) / 2.0))`, Python's round halving to even.
pub(crate) fn crop_start(n: usize, crop: usize) -> usize {
    let twice = n - crop; // (n - crop) / 2 rounds to even: exact halves go to the even neighbour
    let (half, odd) = (twice / 2, twice % 2 == 1);
    if odd && half % 2 == 1 {
        half + 1
    } else {
        half
    }
}
