//! The quantised formats as a [`Format`] for the executor: int8 weights with `A`-typed
//! activations (`i16` or `i8`). The arithmetic is the contract in the module docs of
//! [`crate::quant`].

use core::marker::PhantomData;

use super::float::{encoder_features, for_each_crop_pixel, norm_weights, resample_path, Dense, Norm};
use crate::backend::reference::{self, Conv1dShape};
use crate::backend::{conv_scratch, Kernels};
use crate::exec::{carve, channels_to_rows, words, BindContext, Bound, Format, Observer, Time};
use crate::program::{Layer, Op, Program, Segment, Site};
use crate::quant::{quantize, Activation, MishTable};
use crate::source::TensorSource;
use crate::tensor::{BlockId, Param, ResPart, Shape, TensorPath};
use crate::{EncoderConfig, Error};

/// A convolution feeding a GroupNorm: int8 weights, f32 epilogue `acc · dequant[o] + bias[o]`.
#[derive(Clone, Copy, Debug)]
pub struct QConvF<'a> {
    weight: &'a [i8],
    dequant: &'a [f32],
    bias: &'a [f32],
}

/// A convolution whose output is stored as integers: int32 bias at the accumulator's scale,
/// per-channel fixed-point `[multiplier, shift]`.
#[derive(Clone, Copy, Debug)]
pub struct QConvQ<'a> {
    weight: &'a [i8],
    bias: &'a [i32],
    requant: &'a [i32],
}

/// FiLM Linear over the quantised conditioning vector:
/// `film = dequant[o] · s_cond · (W · c)[o] + bias[o]`.
#[derive(Clone, Copy, Debug)]
pub struct QFilm<'a> {
    weight: &'a [i8],
    dequant: &'a [f32],
    bias: &'a [f32],
}

/// A residual block; `scales = [1/s_film, s_in, 1/s_out]`.
#[derive(Clone, Copy, Debug)]
pub struct QResBlock<'a> {
    conv1: QConvF<'a>,
    norm1: Norm<'a>,
    conv2: QConvF<'a>,
    norm2: Norm<'a>,
    film: QFilm<'a>,
    residual: Option<QConvF<'a>>,
    scales: &'a [f32],
}

/// The final block: its convolution (f32 epilogue) and GroupNorm.
#[derive(Clone, Copy, Debug)]
pub struct QFinal<'a> {
    conv: QConvF<'a>,
    norm: Norm<'a>,
}

/// What every layer of a quantised network may read.
#[derive(Clone, Copy, Debug)]
pub struct QGlobals<'a> {
    /// `[1/s_input, 1/s_final_block]`.
    io: &'a [f32],
    mish: MishTable<'a>,
}

/// The quantised [`Format`] with activations of type `A`.
#[derive(Clone, Copy, Debug)]
pub struct Quant<A>(PhantomData<A>);

/// The quantised workspace of one evaluation.
pub struct Workspace<'s, A> {
    /// f32 epilogue buffers (activation-sized).
    e1: &'s mut [f32],
    e2: &'s mut [f32],
    /// `Mish(g)` in f32, then quantised to `cond_q` with `cond_scale`.
    cond: &'s mut [f32],
    cond_q: &'s mut [i16],
    cond_scale: f32,
    film: &'s mut [f32],
    /// The kernels' columns (16-bit whatever `A`), also the Linear's scratch.
    cols: &'s mut [i16],
    gathered: &'s mut [i8],
    _activation: PhantomData<A>,
}

/// The workspace regions in order, in elements: the two f32 epilogue buffers, `cond` (f32),
/// `cond_q` (i16), `film` (f32), the kernels' columns (i16; the FiLM Linear's scratch too),
/// gathered weights (i8).
fn regions(program: &Program) -> [usize; 7] {
    let scratch =
        |f: fn(crate::backend::ConvScratch) -> usize| program.max_conv_scratch(|s, len, t| f(conv_scratch(s, len, t)));
    // The f32 epilogue buffers serve the denoiser's layers only.
    let (activation, cond) = (program.max_activation_in(Segment::Denoiser), program.config().cond_dim() as usize);
    let film = 2 * program.widest_block();
    // The encoder's convolutions (none in a state policy) share the kernels' columns.
    let encoder = program.layers().iter().filter(|l| matches!(l.op, Op::Conv2d { .. }));
    let encoder = encoder.map(|l| crate::backend::conv2d_scratch(&l.conv2d())).max().unwrap_or(0);
    let columns = scratch(|c| c.columns).max(cond).max(encoder);
    [activation, activation, cond, cond, film, columns, scratch(|c| c.gathered_bytes)]
}

fn take_conv_f<'a>(
    src: &mut impl TensorSource<'a>,
    path: impl Fn(Param) -> TensorPath,
    s: &Conv1dShape,
) -> Result<QConvF<'a>, Error> {
    let cout = s.cout as u32;
    let conv = QConvF {
        weight: src.take::<i8>(path(Param::Weight), Shape::conv_weight(s, false))?,
        dequant: src.take::<f32>(path(Param::Dequant), Shape::d1(cout))?,
        bias: src.take::<f32>(path(Param::Bias), Shape::d1(cout))?,
    };
    Ok(conv)
}

fn take_conv_q<'a>(
    src: &mut impl TensorSource<'a>,
    path: impl Fn(Param) -> TensorPath,
    s: &Conv1dShape,
    transposed: bool,
) -> Result<QConvQ<'a>, Error> {
    let cout = s.cout as u32;
    let conv = QConvQ {
        weight: src.take::<i8>(path(Param::Weight), Shape::conv_weight(s, transposed))?,
        bias: src.take::<i32>(path(Param::Bias), Shape::d1(cout))?,
        requant: src.take::<i32>(path(Param::Requant), Shape::d2(cout, 2))?,
    };
    Ok(conv)
}

/// Integer convolution `s` with the f32 epilogue, into `out` `[cout, out_len]`.
fn conv_f32<K: Kernels, A: Activation>(
    s: &Conv1dShape,
    conv: &QConvF<'_>,
    x: &[A],
    len: usize,
    out: &mut [f32],
    cols: &mut [i16],
) {
    K::conv1d_dequant(s, x, len, conv.weight, (conv.dequant, conv.bias), out, cols);
}

impl<A: Activation> Format for Quant<A> {
    type Act = A;
    type Globals<'a> = QGlobals<'a>;
    /// `Mish(time feature)` per time vector of the sampler, `[rows, dsed]`.
    type Condition<'a> = &'a [f32];
    type Res<'a> = QResBlock<'a>;
    type Resample<'a> = QConvQ<'a>;
    /// `[[m_x, shift_x], [m_skip, shift_skip]]`: both halves onto the concatenation's scale.
    type Concat<'a> = &'a [i32];
    type Final<'a> = QFinal<'a>;
    type Output<'a> = QConvF<'a>;
    type Conv2d<'a> = QConvQ<'a>;
    type Softmax<'a> = &'a [f32];
    type Features<'a> = Dense<'a>;
    type Workspace<'s> = Workspace<'s, A>;

    const TIME_TABULATED: bool = true;

    fn bind_globals<'a>(_: BindContext<'_>, src: &mut impl TensorSource<'a>) -> Result<QGlobals<'a>, Error> {
        let io = src.take::<f32>(TensorPath::QuantIo, Shape::d1(2))?;
        let shape = Shape::d1(MishTable::LEN as u32);
        let values = src.take::<f32>(TensorPath::MishTable, shape)?;
        // `take` checked the shape, so the conversion cannot fail; it is still an error, not
        // a panic, should a source ever break that promise.
        let values = values.try_into().map_err(|_| Error::TensorShape {
            path: TensorPath::MishTable,
            expected: shape,
            found: Shape::d1(values.len() as u32),
        })?;
        let mish = MishTable::new(values);
        Ok(QGlobals { io, mish })
    }

    fn bind_condition<'a>(cx: BindContext<'_>, src: &mut impl TensorSource<'a>) -> Result<&'a [f32], Error> {
        let shape = Shape::d2(cx.time_rows, cx.config.diffusion_step_embed_dim);
        src.take::<f32>(TensorPath::TimeTable, shape)
    }

    fn bind_res<'a>(
        cx: BindContext<'_>,
        layer: &Layer,
        block: BlockId,
        src: &mut impl TensorSource<'a>,
    ) -> Result<QResBlock<'a>, Error> {
        let path = |part| move |param| block.path(part, param);
        let film_path = path(ResPart::Film);
        let (cout, cond_dim) = (layer.cout, cx.config.cond_dim());
        let blk = QResBlock {
            conv1: take_conv_f(src, path(ResPart::Conv(0)), &layer.conv())?,
            norm1: norm_weights(src, path(ResPart::Norm(0)), cout)?,
            conv2: take_conv_f(src, path(ResPart::Conv(1)), &layer.conv2())?,
            norm2: norm_weights(src, path(ResPart::Norm(1)), cout)?,
            film: QFilm {
                weight: src.take::<i8>(film_path(Param::Weight), Shape::d2(2 * cout, cond_dim))?,
                dequant: src.take::<f32>(film_path(Param::Dequant), Shape::d1(2 * cout))?,
                bias: src.take::<f32>(film_path(Param::Bias), Shape::d1(2 * cout))?,
            },
            residual: match layer.residual() {
                Some(s) => Some(take_conv_f(src, path(ResPart::Residual), &s)?),
                None => None,
            },
            scales: src.take::<f32>(block.scales(), Shape::d1(3))?,
        };
        Ok(blk)
    }

    fn bind_resample<'a>(
        _: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<QConvQ<'a>, Error> {
        take_conv_q(src, resample_path(layer), &layer.conv(), layer.transposed())
    }

    fn bind_concat<'a>(_: BindContext<'_>, layer: &Layer, src: &mut impl TensorSource<'a>) -> Result<&'a [i32], Error> {
        let crate::program::Op::Concat { level, .. } = layer.op else { return Err(Error::MalformedHeader) };
        src.take::<i32>(TensorPath::Concat(level), Shape::d2(2, 2))
    }

    fn bind_final<'a>(_: BindContext<'_>, layer: &Layer, src: &mut impl TensorSource<'a>) -> Result<QFinal<'a>, Error> {
        Ok(QFinal {
            conv: take_conv_f(src, TensorPath::FinalBlockConv, &layer.conv())?,
            norm: norm_weights(src, TensorPath::FinalBlockNorm, layer.cout)?,
        })
    }

    fn bind_output<'a>(
        _: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<QConvF<'a>, Error> {
        take_conv_f(src, TensorPath::FinalConv, &layer.conv())
    }

    /// An encoder convolution: int8 weights `[cout, cin, k·k]`, its int32 bias at the
    /// accumulator's scale and per-channel `[multiplier, shift]` to its output's scale.
    fn bind_conv2d<'a>(
        _: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<QConvQ<'a>, Error> {
        let cout = layer.cout;
        Ok(QConvQ {
            weight: src.take::<i8>(layer.encoder_path(Param::Weight), Shape::conv2d_weight(&layer.conv2d()))?,
            bias: src.take::<i32>(layer.encoder_path(Param::Bias), Shape::d1(cout))?,
            requant: src.take::<i32>(layer.encoder_path(Param::Requant), Shape::d2(cout, 2))?,
        })
    }

    /// The keypoint maps' scale (`real = q · scale`), one value.
    fn bind_softmax<'a>(
        _: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<&'a [f32], Error> {
        src.take::<f32>(layer.encoder_path(Param::Dequant), Shape::d1(1))
    }

    fn bind_features<'a>(
        _: BindContext<'_>,
        layer: &Layer,
        src: &mut impl TensorSource<'a>,
    ) -> Result<Dense<'a>, Error> {
        encoder_features(layer, src)
    }

    fn workspace_words(program: &Program) -> usize {
        let [e1, e2, cond, cond_q, film, cols, gathered] = regions(program);
        words::<f32>(e1 + e2 + cond + film) + words::<i16>(cond_q) + words::<i16>(cols) + words::<i8>(gathered)
    }

    fn workspace<'s>(program: &Program, mut words: &'s mut [f32]) -> Workspace<'s, A> {
        let [e1, e2, cond, cond_q, film, cols, gathered] = regions(program);
        Workspace {
            e1: carve(&mut words, e1),
            e2: carve(&mut words, e2),
            cond: carve(&mut words, cond),
            cond_q: carve(&mut words, cond_q),
            cond_scale: 1.0,
            film: carve(&mut words, film),
            cols: carve(&mut words, cols),
            gathered: carve(&mut words, gathered),
            _activation: PhantomData,
        }
    }

    /// `Mish(g)`, `g = [time feature of the time vector (tabulated, already through Mish);
    /// global_cond]`, quantised on the fly to int16 with its own max-abs scale.
    fn condition<K: Kernels>(
        _: &QGlobals<'_>,
        time: &&[f32],
        t: Time<'_>,
        global_cond: &[f32],
        ws: &mut Workspace<'_, A>,
    ) -> Result<(), Error> {
        let dsed = ws.cond.len() - global_cond.len();
        let i = t.index.ok_or(Error::UnscheduledTime)? as usize;
        let row = time.get(i * dsed..(i + 1) * dsed).ok_or(Error::UnscheduledTime)?;
        let (time_part, obs_part) = ws.cond.split_at_mut(dsed);
        time_part.copy_from_slice(row);
        for (m, &g) in obs_part.iter_mut().zip(global_cond) {
            *m = reference::mish(g);
        }
        let max_abs = ws.cond.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        ws.cond_scale = if max_abs > 0.0 { max_abs / i16::MAX as f32 } else { 1.0 };
        let inv_cond_scale = 1.0 / ws.cond_scale;
        for (q, &m) in ws.cond_q.iter_mut().zip(ws.cond.iter()) {
            *q = quantize::<i16>(m, inv_cond_scale);
        }
        Ok(())
    }

    fn input(g: &QGlobals<'_>, value: f32) -> A {
        quantize(value, g.io[0])
    }

    fn res_block<K: Kernels, O: Observer>(
        g: &QGlobals<'_>,
        layer: &Layer,
        blk: &QResBlock<'_>,
        x: &[A],
        out: &mut [A],
        h: &mut [A],
        ws: &mut Workspace<'_, A>,
        observer: &mut O,
    ) {
        let (cout, len, groups) = (layer.cout as usize, layer.len_in as usize, layer.groups as usize);
        let n = cout * len;
        let (e1, e2, h) = (&mut ws.e1[..n], &mut ws.e2[..n], &mut h[..n]);
        let [inv_film, in_scale, inv_out] = [blk.scales[0], blk.scales[1], blk.scales[2]];

        conv_f32::<K, A>(&layer.conv(), &blk.conv1, x, len, e1, ws.cols);
        K::group_norm_in_place(e1, cout, groups, blk.norm1.gamma, blk.norm1.beta);
        let film = &mut ws.film[..2 * cout];
        let film_params = (blk.film.dequant, blk.film.bias);
        K::linear_dequant(blk.film.weight, ws.cond_q, ws.cols, film_params, ws.cond_scale, film);
        K::mish_film_quantize(&g.mish, e1, len, film.split_at(cout), inv_film, h);
        if let Some(site) = layer.film_site() {
            observer.observe_quantized(site, h, 1.0 / inv_film);
        }
        let residual_conv = match (&blk.residual, layer.residual()) {
            (Some(r), Some(s)) => {
                conv_f32::<K, A>(&s, r, x, len, e2, ws.cols);
                true
            }
            _ => false,
        };
        conv_f32::<K, A>(&layer.conv2(), &blk.conv2, h, len, e1, ws.cols);
        K::group_norm_in_place(e1, cout, groups, blk.norm2.gamma, blk.norm2.beta);
        if residual_conv {
            K::mish_residual_quantize(&g.mish, e1, e2, inv_out, out);
        } else {
            // The identity residual, dequantised in the same pass (the same operations).
            K::mish_identity_quantize(&g.mish, e1, (x, in_scale), inv_out, out);
        }
    }

    /// Integer (transposed) convolution with fixed-point requantisation, into `out`.
    fn resample<K: Kernels>(layer: &Layer, conv: &QConvQ<'_>, x: &[A], out: &mut [A], ws: &mut Workspace<'_, A>) {
        let (s, len) = (layer.conv(), layer.len_in as usize);
        let params = (conv.bias, conv.requant);
        K::conv_requant(&s, layer.transposed(), x, len, conv.weight, params, out, (&mut *ws.cols, &mut *ws.gathered));
    }

    /// Both halves requantised onto the concatenation's scale.
    fn concat<K: Kernels>(layer: &Layer, requant: &&[i32], x: &mut [A], skip: &[A]) {
        let (head, tail) = x.split_at_mut(layer.input_len());
        K::requantize_activations(head, requant[0], requant[1]);
        let n = tail.len().min(skip.len());
        let tail = &mut tail[..n];
        tail.copy_from_slice(&skip[..n]);
        K::requantize_activations(tail, requant[2], requant[3]);
    }

    fn final_block<K: Kernels>(
        g: &QGlobals<'_>,
        layer: &Layer,
        w: &QFinal<'_>,
        x: &[A],
        out: &mut [A],
        ws: &mut Workspace<'_, A>,
    ) {
        let (channels, len) = (layer.cout as usize, layer.len_in as usize);
        let e = &mut ws.e1[..channels * len];
        conv_f32::<K, A>(&layer.conv(), &w.conv, x, len, e, ws.cols);
        K::group_norm_in_place(e, channels, layer.groups as usize, w.norm.gamma, w.norm.beta);
        let inv_final = g.io[1];
        for (q, &v) in out.iter_mut().zip(e.iter()) {
            *q = quantize(g.mish.eval(v), inv_final);
        }
    }

    fn output<K: Kernels>(
        layer: &Layer,
        w: &QConvF<'_>,
        x: &[A],
        _: &mut [A],
        velocity: &mut [f32],
        ws: &mut Workspace<'_, A>,
    ) {
        let (d, len) = (layer.cout as usize, layer.len_in as usize);
        let out = &mut ws.e2[..d * len];
        conv_f32::<K, A>(&layer.conv(), w, x, len, out, ws.cols);
        channels_to_rows(out, len, velocity);
    }

    /// `p − 128` at scale `2/255` (the `+1/255` of `p · 2/255 − 1` is in the first
    /// convolution's bias; docs/encoder.md), saturated to the symmetric range: `p = 0` reads as
    /// `−127` in int8 activations.
    fn pixels(_: &QGlobals<'_>, _: &Layer, e: &EncoderConfig, frame: &[u8], out: &mut [A]) {
        for_each_crop_pixel(e, frame, out, |p| A::saturate(p as i64 - 128));
    }

    /// Exact integer accumulators, requantised per channel, then the ReLU (`max(q, 0)`) but
    /// for the keypoint convolution (`Kernels::conv2d_requant`).
    fn conv2d<K: Kernels>(layer: &Layer, w: &QConvQ<'_>, x: &[A], out: &mut [A], ws: &mut Workspace<'_, A>) {
        let relu = !matches!(layer.op, Op::Conv2d { keypoints: true, .. });
        K::conv2d_requant(&layer.conv2d(), x, w.weight, (w.bias, w.requant), relu, out, ws.cols);
    }

    /// The f32 spatial softmax over the dequantised maps (`q · scale`).
    fn spatial_softmax<K: Kernels>(layer: &Layer, scale: &&[f32], x: &[A], keypoints: &mut [f32]) {
        let s = layer.conv2d();
        let scale = scale.first().copied().unwrap_or(0.0);
        reference::spatial_softmax_of(x, s.height, s.width, |q| q.widen() as f32 * scale, keypoints);
    }

    fn features<K: Kernels>(_: &Layer, w: &Dense<'_>, keypoints: &[f32], features: &mut [f32]) {
        K::linear(keypoints, w.weight, w.bias, features);
    }

    /// The input, every residual block's output and the final block carry a scale the blob
    /// records; those are shown (resampled and concatenated values are not).
    fn observe<O: Observer>(observer: &mut O, site: Site, values: &[A], g: &QGlobals<'_>, layer: &Bound<'_, Self>) {
        let scale = match (site, layer) {
            (Site::Input, _) => 1.0 / g.io[0],
            (Site::FinalBlock, _) => 1.0 / g.io[1],
            (Site::ResOut(_), Bound::Res(b)) => 1.0 / b.scales[2],
            _ => return,
        };
        observer.observe_quantized(site, values, scale);
    }
}
