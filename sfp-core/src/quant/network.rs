//! The SPEC §4 network over quantised weights (see the module docs of [`crate::quant`] for the
//! arithmetic). Same walk, same buffers as the f32 [`crate::network::Network`], so the two
//! stay easy to compare layer by layer.

use core::marker::PhantomData;

// A fixed-capacity vector: the levels live inline, nothing is allocated.
use heapless::Vec as Levels;

use super::fast::{
    conv1d_acc_fast, conv1d_fast_scratch_len, conv_transpose1d_acc_fast, conv_transpose1d_fast_scratch_len,
    dot_acc_fast,
};
use super::kernels::{acc_to_f32, MishTable};
use super::{quantize, requantize, Activation, MAX_MULTIPLIER, MAX_SHIFT};
use crate::config::{ModelConfig, FINAL_GROUPS, MAX_LEVELS};
use crate::error::Buffer;
use crate::network::{take_norm, NoObserver, Norm, Observer, ScratchPlan, Site};
use crate::ops::{self, Conv1dShape};
use crate::tensor::{Param, ResPart, Shape, Stage, TensorPath, TensorSource};
use crate::window::RingView;
use crate::Error;

/// A convolution feeding a GroupNorm: int8 weights, f32 epilogue `acc · dequant[o] + bias[o]`.
#[derive(Clone, Copy, Debug)]
pub struct QConvF<'a> {
    shape: Conv1dShape,
    weight: &'a [i8],
    dequant: &'a [f32],
    bias: &'a [f32],
}

/// A convolution whose output is stored as integers: int32 bias at the accumulator's scale,
/// per-channel fixed-point `[multiplier, shift]`.
#[derive(Clone, Copy, Debug)]
pub struct QConvQ<'a> {
    shape: Conv1dShape,
    weight: &'a [i8],
    bias: &'a [i32],
    requant: &'a [i32],
}

/// FiLM Linear over the quantised conditioning vector: `film = dequant[o] · s_cond · (W · c)[o] + bias[o]`.
#[derive(Clone, Copy, Debug)]
pub struct QFilm<'a> {
    weight: &'a [i8],
    dequant: &'a [f32],
    bias: &'a [f32],
}

/// A residual block; `scales = [1/s_film, s_in, 1/s_out]`.
#[derive(Clone, Copy, Debug)]
pub struct QResBlock<'a> {
    cout: usize,
    conv1: QConvF<'a>,
    norm1: Norm<'a>,
    conv2: QConvF<'a>,
    norm2: Norm<'a>,
    film: QFilm<'a>,
    residual: Option<QConvF<'a>>,
    scales: &'a [f32],
}

#[derive(Clone, Copy, Debug)]
struct QDown<'a> {
    blocks: [QResBlock<'a>; 2],
    downsample: Option<QConvQ<'a>>,
}

#[derive(Clone, Copy, Debug)]
struct QUp<'a> {
    /// `[[m_x, shift_x], [m_skip, shift_skip]]`: both halves onto the concatenation's scale.
    concat: &'a [i32],
    blocks: [QResBlock<'a>; 2],
    upsample: QConvQ<'a>,
}

/// The quantised network, generic over the activation type (`i16` or `i8`).
#[derive(Clone, Debug)]
pub struct QNetwork<'a, A: Activation> {
    config: ModelConfig,
    /// `[1/s_input, 1/s_final_block]`.
    io: &'a [f32],
    mish: MishTable<'a>,
    /// `Mish(time feature)` per time vector of the sampler, `[rows, dsed]`.
    time: &'a [f32],
    time_rows: u32,
    down: Levels<QDown<'a>, MAX_LEVELS>,
    mid: [QResBlock<'a>; 2],
    up: Levels<QUp<'a>, MAX_LEVELS>,
    final_conv: QConvF<'a>,
    final_norm: Norm<'a>,
    out_conv: QConvF<'a>,
    _activation: PhantomData<A>,
}

/// Where each buffer of one quantised forward pass lives in the scratch slice (f32 words).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct QScratchPlan {
    /// Elements of each integer activation buffer (three ping-pong buffers).
    pub activation: usize,
    /// Elements of the stored skips.
    pub skips: usize,
    /// Bytes per activation element.
    pub element_bytes: usize,
    /// `dsed + H·O` (the conditioning vector).
    pub cond: usize,
    /// `2·max channels` (one block's FiLM).
    pub film: usize,
    /// Elements of the fast convolutions' column buffer.
    pub columns: usize,
    /// Bytes of the transposed convolution's gathered weights.
    pub gathered: usize,
}

impl QScratchPlan {
    /// The plan for `config` with `element_bytes`-wide activations.
    pub fn new(config: &ModelConfig, element_bytes: usize) -> Self {
        let f = ScratchPlan::new(config);
        let (mut columns, mut gathered) = (0, 0);
        crate::network::for_each_conv(config, |s, len, transposed| {
            if transposed {
                let (c, g) = conv_transpose1d_fast_scratch_len(s, len);
                columns = columns.max(c);
                gathered = gathered.max(g);
            } else {
                columns = columns.max(conv1d_fast_scratch_len(s));
            }
        });
        Self {
            activation: f.activation,
            skips: f.skips,
            element_bytes,
            cond: config.cond_dim() as usize,
            film: f.film,
            columns,
            gathered,
        }
    }

    fn words(&self, elements: usize) -> usize {
        (elements * self.element_bytes).div_ceil(4)
    }

    /// Total f32 words.
    pub fn total(&self) -> usize {
        3 * self.words(self.activation)
            + self.words(self.skips)
            + 2 * self.activation
            + self.cond
            + self.cond.div_ceil(2)
            + self.film
            + self.words(self.columns)
            + self.gathered.div_ceil(4)
    }
}

fn check_finite(path: TensorPath, values: &[f32]) -> Result<(), Error> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::QuantParam { path })
    }
}

fn check_requant(path: TensorPath, pairs: &[i32]) -> Result<(), Error> {
    let valid = pairs.chunks_exact(2).all(|p| (0..=MAX_MULTIPLIER).contains(&p[0]) && (1..=MAX_SHIFT).contains(&p[1]));
    if valid {
        Ok(())
    } else {
        Err(Error::QuantParam { path })
    }
}

fn take_conv_f<'a>(
    src: &mut impl TensorSource<'a>,
    path: impl Fn(Param) -> TensorPath,
    shape: Conv1dShape,
) -> Result<QConvF<'a>, Error> {
    let (cin, cout, k) = (shape.cin as u32, shape.cout as u32, shape.kernel as u32);
    let conv = QConvF {
        shape,
        weight: src.take::<i8>(path(Param::Weight), Shape::d3(cout, cin, k))?,
        dequant: src.take::<f32>(path(Param::Dequant), Shape::d1(cout))?,
        bias: src.take::<f32>(path(Param::Bias), Shape::d1(cout))?,
    };
    check_finite(path(Param::Dequant), conv.dequant)?;
    Ok(conv)
}

fn take_conv_q<'a>(
    src: &mut impl TensorSource<'a>,
    path: impl Fn(Param) -> TensorPath,
    shape: Conv1dShape,
    transposed: bool,
) -> Result<QConvQ<'a>, Error> {
    let (cin, cout, k) = (shape.cin as u32, shape.cout as u32, shape.kernel as u32);
    let w_shape = if transposed { Shape::d3(cin, cout, k) } else { Shape::d3(cout, cin, k) };
    let conv = QConvQ {
        shape,
        weight: src.take::<i8>(path(Param::Weight), w_shape)?,
        bias: src.take::<i32>(path(Param::Bias), Shape::d1(cout))?,
        requant: src.take::<i32>(path(Param::Requant), Shape::d2(cout, 2))?,
    };
    check_requant(path(Param::Requant), conv.requant)?;
    Ok(conv)
}

fn take_res_block<'a>(
    src: &mut impl TensorSource<'a>,
    config: &ModelConfig,
    (stage, level, block): (Stage, u8, u8),
    cin: u32,
    cout: u32,
) -> Result<QResBlock<'a>, Error> {
    let path = |part| move |param| TensorPath::Res { stage, level, block, part, param };
    let k = config.kernel_size as usize;
    let same = |cin: u32| Conv1dShape { cin: cin as usize, cout: cout as usize, kernel: k, stride: 1, padding: k / 2 };
    let groups = config.n_groups;
    let film_path = path(ResPart::Film);
    let cond_dim = config.cond_dim();
    let blk = QResBlock {
        cout: cout as usize,
        conv1: take_conv_f(src, path(ResPart::Conv(0)), same(cin))?,
        norm1: take_norm(src, path(ResPart::Norm(0)), cout, groups)?,
        conv2: take_conv_f(src, path(ResPart::Conv(1)), same(cout))?,
        norm2: take_norm(src, path(ResPart::Norm(1)), cout, groups)?,
        film: QFilm {
            weight: src.take::<i8>(film_path(Param::Weight), Shape::d2(2 * cout, cond_dim))?,
            dequant: src.take::<f32>(film_path(Param::Dequant), Shape::d1(2 * cout))?,
            bias: src.take::<f32>(film_path(Param::Bias), Shape::d1(2 * cout))?,
        },
        residual: if cin != cout {
            let one = Conv1dShape { cin: cin as usize, cout: cout as usize, kernel: 1, stride: 1, padding: 0 };
            Some(take_conv_f(src, path(ResPart::Residual), one)?)
        } else {
            None
        },
        scales: src.take::<f32>(TensorPath::ResScales { stage, level, block }, Shape::d1(3))?,
    };
    check_finite(film_path(Param::Dequant), blk.film.dequant)?;
    check_finite(TensorPath::ResScales { stage, level, block }, blk.scales)?;
    Ok(blk)
}

impl<'a, A: Activation> QNetwork<'a, A> {
    /// Takes every quantised tensor from `source` in architecture order, checking shapes,
    /// element types and the range of every quantisation parameter. `time_rows` is the number
    /// of time vectors the sampler uses (the time table's rows).
    pub fn build(config: &ModelConfig, time_rows: u32, source: &mut impl TensorSource<'a>) -> Result<Self, Error> {
        config.validate()?;
        let n = config.levels as usize;
        let io = source.take::<f32>(TensorPath::QuantIo, Shape::d1(2))?;
        check_finite(TensorPath::QuantIo, io)?;
        let mish = MishTable::new(source.take::<f32>(TensorPath::MishTable, Shape::d1(MishTable::LEN as u32))?);
        let time = source.take::<f32>(TensorPath::TimeTable, Shape::d2(time_rows, config.diffusion_step_embed_dim))?;
        check_finite(TensorPath::TimeTable, time)?;

        let mut down = Levels::new();
        for l in 0..n {
            let (cin, cout) = (config.dim(l), config.dim(l + 1));
            let level = l as u8;
            let blocks = [
                take_res_block(source, config, (Stage::Down, level, 0), cin, cout)?,
                take_res_block(source, config, (Stage::Down, level, 1), cout, cout)?,
            ];
            let downsample = if l + 1 < n {
                let c = cout as usize;
                let s = Conv1dShape { cin: c, cout: c, kernel: 3, stride: 2, padding: 1 };
                Some(take_conv_q(source, |p| TensorPath::Downsample(level, p), s, false)?)
            } else {
                None
            };
            // Cannot overflow: n <= MAX_LEVELS was validated.
            let _ = down.push(QDown { blocks, downsample });
        }
        let c = config.dim(n);
        let mid = [
            take_res_block(source, config, (Stage::Mid, 0, 0), c, c)?,
            take_res_block(source, config, (Stage::Mid, 0, 1), c, c)?,
        ];
        let mut up = Levels::new();
        for u in 0..n - 1 {
            let (cin, cout) = (2 * config.dim(n - u), config.dim(n - u - 1));
            let level = u as u8;
            let concat = source.take::<i32>(TensorPath::Concat(level), Shape::d2(2, 2))?;
            check_requant(TensorPath::Concat(level), concat)?;
            let blocks = [
                take_res_block(source, config, (Stage::Up, level, 0), cin, cout)?,
                take_res_block(source, config, (Stage::Up, level, 1), cout, cout)?,
            ];
            let c = cout as usize;
            let s = Conv1dShape { cin: c, cout: c, kernel: 4, stride: 2, padding: 1 };
            let upsample = take_conv_q(source, |p| TensorPath::Upsample(level, p), s, true)?;
            let _ = up.push(QUp { concat, blocks, upsample });
        }
        let d0 = config.dim(1) as usize;
        let k = config.kernel_size as usize;
        let s = Conv1dShape { cin: d0, cout: d0, kernel: k, stride: 1, padding: k / 2 };
        let final_conv = take_conv_f(source, TensorPath::FinalBlockConv, s)?;
        let final_norm = take_norm(source, TensorPath::FinalBlockNorm, d0 as u32, FINAL_GROUPS)?;
        let s = Conv1dShape { cin: d0, cout: config.action_dim as usize, kernel: 1, stride: 1, padding: 0 };
        let out_conv = take_conv_f(source, TensorPath::FinalConv, s)?;
        Ok(Self {
            config: *config,
            io,
            mish,
            time,
            time_rows,
            down,
            mid,
            up,
            final_conv,
            final_norm,
            out_conv,
            _activation: PhantomData,
        })
    }

    /// Scratch words one [`QNetwork::forward`] needs.
    pub fn scratch_len(&self) -> usize {
        QScratchPlan::new(&self.config, core::mem::size_of::<A>()).total()
    }

    /// Multiply-accumulates of one evaluation (integer MACs of convolutions and FiLM).
    pub fn macs(&self) -> u64 {
        let hc = self.config.cond_dim() as u64;
        let conv = |s: &Conv1dShape, out_len: u64| (s.cout * s.cin * s.kernel) as u64 * out_len;
        let block = |b: &QResBlock<'_>, len: u64| {
            conv(&b.conv1.shape, len)
                + conv(&b.conv2.shape, len)
                + 2 * b.cout as u64 * hc
                + b.residual.as_ref().map_or(0, |r| conv(&r.shape, len))
        };
        let mut len = self.config.window as u64;
        let mut total = 0;
        for level in &self.down {
            total += level.blocks.iter().map(|b| block(b, len)).sum::<u64>();
            if let Some(ds) = &level.downsample {
                len /= 2;
                total += conv(&ds.shape, len);
            }
        }
        total += self.mid.iter().map(|b| block(b, len)).sum::<u64>();
        for level in &self.up {
            total += level.blocks.iter().map(|b| block(b, len)).sum::<u64>();
            total += conv(&level.upsample.shape, len);
            len *= 2;
        }
        total + conv(&self.final_conv.shape, len) + conv(&self.out_conv.shape, len)
    }

    /// One evaluation at the sampler's time vector `schedule_index` (`τ^i` for the shifted
    /// sampler). Arguments as in [`crate::network::Network::forward`]; the time vector is
    /// implied by the index.
    pub fn forward(
        &self,
        sample: RingView<'_>,
        schedule_index: u32,
        global_cond: &[f32],
        scratch: &mut [f32],
        velocity: &mut [f32],
    ) -> Result<(), Error> {
        self.forward_observed(sample, schedule_index, global_cond, scratch, velocity, &mut NoObserver)
    }

    /// [`QNetwork::forward`], showing the integers stored at each site whose scale the blob
    /// records (input, every residual block's FiLM output and output, the final block) to
    /// `observer`.
    pub fn forward_observed(
        &self,
        sample: RingView<'_>,
        schedule_index: u32,
        global_cond: &[f32],
        scratch: &mut [f32],
        velocity: &mut [f32],
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        let cfg = &self.config;
        let (w_len, d) = (cfg.window as usize, cfg.action_dim as usize);
        if sample.len() * sample.dim() != cfg.window_len() || sample.dim() != d {
            let found = (sample.len() * sample.dim()) as u32;
            return Err(Error::BufferLength { buffer: Buffer::Sample, expected: cfg.window_len() as u32, found });
        }
        if schedule_index >= self.time_rows {
            return Err(Error::UnscheduledTime);
        }
        let hc = cfg.global_cond_dim() as usize;
        if global_cond.len() != hc {
            let (expected, found) = (hc as u32, global_cond.len() as u32);
            return Err(Error::BufferLength { buffer: Buffer::GlobalCond, expected, found });
        }
        if velocity.len() != cfg.window_len() {
            let (expected, found) = (cfg.window_len() as u32, velocity.len() as u32);
            return Err(Error::BufferLength { buffer: Buffer::Velocity, expected, found });
        }
        let plan = QScratchPlan::new(cfg, core::mem::size_of::<A>());
        if scratch.len() < plan.total() {
            return Err(Error::ArenaTooSmall { needed: plan.total() as u32, available: scratch.len() as u32 });
        }
        let act_words = plan.words(plan.activation);
        let (a, rest) = scratch.split_at_mut(act_words);
        let (b, rest) = rest.split_at_mut(act_words);
        let (c, rest) = rest.split_at_mut(act_words);
        let (skips, rest) = rest.split_at_mut(plan.words(plan.skips));
        let (e1, rest) = rest.split_at_mut(plan.activation);
        let (e2, rest) = rest.split_at_mut(plan.activation);
        let (cond, rest) = rest.split_at_mut(plan.cond);
        let (cond_q, rest) = rest.split_at_mut(plan.cond.div_ceil(2));
        let (film, rest) = rest.split_at_mut(plan.film);
        let (cols, rest) = rest.split_at_mut(plan.words(plan.columns));
        let cols: &mut [A] = &mut ints(cols)[..plan.columns];
        let gathered: &mut [i8] =
            &mut bytemuck::cast_slice_mut(&mut rest[..plan.gathered.div_ceil(4)])[..plan.gathered];
        let (mut x, h, mut y) = (ints::<A>(a), ints::<A>(b), ints::<A>(c));
        let skips: &mut [A] = ints(skips);
        let cond_q: &mut [i16] = &mut bytemuck::cast_slice_mut(cond_q)[..plan.cond];

        // Mish(g), g = [time feature of τ^i (tabulated, already through Mish); global_cond],
        // quantised on the fly to int16 with its own max-abs scale.
        let dsed = cfg.diffusion_step_embed_dim as usize;
        let i = schedule_index as usize;
        let (time_part, obs_part) = cond.split_at_mut(dsed);
        time_part.copy_from_slice(&self.time[i * dsed..(i + 1) * dsed]);
        for (m, &g) in obs_part.iter_mut().zip(global_cond) {
            *m = ops::mish(g);
        }
        let max_abs = cond.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let cond_scale = if max_abs > 0.0 { max_abs / i16::MAX as f32 } else { 1.0 };
        let inv_cond_scale = 1.0 / cond_scale;
        for (q, &m) in cond_q.iter_mut().zip(cond.iter()) {
            *q = quantize::<i16>(m, inv_cond_scale);
        }
        let ctx = Ctx { mish: self.mish, cond_q, cond_scale };

        let inv_in = self.io[0];
        for w in 0..w_len {
            for (ch, &v) in sample.row(w).iter().enumerate() {
                x[ch * w_len + w] = quantize(v, inv_in);
            }
        }
        let mut channels = d;
        let mut len = w_len;
        observer.observe_quantized(Site::Input, &x[..channels * len], 1.0 / inv_in);
        let mut k = 0u16;
        let mut skip_ends = [0usize; MAX_LEVELS];
        let mut skip_end = 0;
        for (l, level) in self.down.iter().enumerate() {
            for blk in &level.blocks {
                ctx.res_block(blk, &x[..channels * len], len, (e1, e2, film, cols), h, y);
                observe_block(observer, k, blk, len, h, y);
                k += 1;
                core::mem::swap(&mut x, &mut y);
                channels = blk.cout;
            }
            if l >= 1 {
                skips[skip_end..skip_end + channels * len].copy_from_slice(&x[..channels * len]);
                skip_end += channels * len;
            }
            skip_ends[l] = skip_end;
            if let Some(ds) = &level.downsample {
                let out_len = ds.shape.conv_out_len(len);
                conv_requant(ds, &x[..channels * len], len, &mut y[..channels * out_len], cols);
                core::mem::swap(&mut x, &mut y);
                len = out_len;
            }
        }
        for blk in &self.mid {
            ctx.res_block(blk, &x[..channels * len], len, (e1, e2, film, cols), h, y);
            observe_block(observer, k, blk, len, h, y);
            k += 1;
            core::mem::swap(&mut x, &mut y);
        }
        let n = self.down.len();
        for (u, level) in self.up.iter().enumerate() {
            let l = n - 1 - u;
            let skip = &skips[skip_ends[l - 1]..skip_ends[l]];
            let (head, tail) = x.split_at_mut(channels * len);
            for v in head.iter_mut() {
                *v = A::saturate(requantize(v.widen() as i64, level.concat[0], level.concat[1]));
            }
            for (t, s) in tail.iter_mut().zip(skip) {
                *t = A::saturate(requantize(s.widen() as i64, level.concat[2], level.concat[3]));
            }
            channels += skip.len() / len;
            for blk in &level.blocks {
                ctx.res_block(blk, &x[..channels * len], len, (e1, e2, film, cols), h, y);
                observe_block(observer, k, blk, len, h, y);
                k += 1;
                core::mem::swap(&mut x, &mut y);
                channels = blk.cout;
            }
            let us = &level.upsample;
            let out_len = us.shape.transpose_out_len(len);
            conv_transpose_requant(us, &x[..channels * len], len, &mut y[..channels * out_len], (cols, gathered));
            core::mem::swap(&mut x, &mut y);
            len = out_len;
        }
        let e = &mut e1[..channels * len];
        conv_f32(&self.final_conv, &x[..channels * len], len, e, cols);
        ops::group_norm_in_place(e, channels, self.final_norm.groups, self.final_norm.gamma, self.final_norm.beta);
        let inv_final = self.io[1];
        for (q, &v) in y.iter_mut().zip(e.iter()) {
            *q = quantize(self.mish.eval(v), inv_final);
        }
        observer.observe_quantized(Site::FinalBlock, &y[..channels * len], 1.0 / inv_final);
        let out = &mut e2[..d * len];
        conv_f32(&self.out_conv, &y[..channels * len], len, out, cols);
        for (w, row) in velocity.chunks_exact_mut(d).enumerate() {
            for (ch, v) in row.iter_mut().enumerate() {
                *v = out[ch * len + w];
            }
        }
        Ok(())
    }
}

/// Reports block `k`'s FiLM output (`h`) and output (`y`) with their scales.
fn observe_block<A: Activation>(
    observer: &mut impl Observer,
    k: u16,
    blk: &QResBlock<'_>,
    len: usize,
    h: &[A],
    y: &[A],
) {
    let n = blk.cout * len;
    observer.observe_quantized(Site::ResFilm(k), &h[..n], 1.0 / blk.scales[0]);
    observer.observe_quantized(Site::ResOut(k), &y[..n], 1.0 / blk.scales[2]);
}

/// Views f32 scratch words as activation storage (any `A` packs evenly into 4-byte words).
fn ints<A: Activation>(words: &mut [f32]) -> &mut [A] {
    bytemuck::cast_slice_mut(words)
}

/// Per-evaluation context shared by every residual block.
struct Ctx<'t, 'a> {
    mish: MishTable<'a>,
    cond_q: &'t [i16],
    cond_scale: f32,
}

impl Ctx<'_, '_> {
    /// One residual block from `x` into `out`: `h` is integer scratch; `e1`, `e2`, `film`
    /// f32 scratch; `cols` the fast convolution's column buffer.
    fn res_block<A: Activation>(
        &self,
        blk: &QResBlock<'_>,
        x: &[A],
        len: usize,
        (e1, e2, film, cols): (&mut [f32], &mut [f32], &mut [f32], &mut [A]),
        h: &mut [A],
        out: &mut [A],
    ) {
        let cout = blk.cout;
        let n = cout * len;
        let (e1, e2, h, out) = (&mut e1[..n], &mut e2[..n], &mut h[..n], &mut out[..n]);
        let [inv_film, in_scale, inv_out] = [blk.scales[0], blk.scales[1], blk.scales[2]];

        conv_f32(&blk.conv1, x, len, e1, cols);
        ops::group_norm_in_place(e1, cout, blk.norm1.groups, blk.norm1.gamma, blk.norm1.beta);
        let film = &mut film[..2 * cout];
        let n_cond = self.cond_q.len();
        for (o, f) in film.iter_mut().enumerate() {
            let acc = dot_acc_fast(&blk.film.weight[o * n_cond..(o + 1) * n_cond], self.cond_q);
            *f = acc_to_f32(acc) * blk.film.dequant[o] * self.cond_scale + blk.film.bias[o];
        }
        let (scale, bias) = film.split_at(cout);
        for (((q_row, e_row), &s), &b) in h.chunks_exact_mut(len).zip(e1.chunks_exact(len)).zip(scale).zip(bias) {
            for (q, &v) in q_row.iter_mut().zip(e_row) {
                *q = quantize(s * self.mish.eval(v) + b, inv_film);
            }
        }
        match &blk.residual {
            Some(r) => conv_f32(r, x, len, e2, cols),
            None => {
                for (e, v) in e2.iter_mut().zip(x) {
                    *e = v.widen() as f32 * in_scale;
                }
            }
        }
        conv_f32(&blk.conv2, h, len, e1, cols);
        ops::group_norm_in_place(e1, cout, blk.norm2.groups, blk.norm2.gamma, blk.norm2.beta);
        for ((q, &v), &r) in out.iter_mut().zip(e1.iter()).zip(e2.iter()) {
            *q = quantize(self.mish.eval(v) + r, inv_out);
        }
    }
}

/// Integer convolution with the f32 epilogue, into `out` `[cout, out_len]`.
fn conv_f32<A: Activation>(conv: &QConvF<'_>, x: &[A], len: usize, out: &mut [f32], cols: &mut [A]) {
    let out_len = conv.shape.conv_out_len(len);
    conv1d_acc_fast(&conv.shape, x, len, conv.weight, cols, |o, p, acc| {
        out[o * out_len + p] = acc_to_f32(acc) * conv.dequant[o] + conv.bias[o];
    });
}

/// Integer convolution with fixed-point requantisation, into `out`.
fn conv_requant<A: Activation>(conv: &QConvQ<'_>, x: &[A], len: usize, out: &mut [A], cols: &mut [A]) {
    let out_len = conv.shape.conv_out_len(len);
    conv1d_acc_fast(&conv.shape, x, len, conv.weight, cols, |o, p, acc| {
        out[o * out_len + p] = requantized(conv, o, acc);
    });
}

/// Integer transposed convolution with fixed-point requantisation, into `out`.
fn conv_transpose_requant<A: Activation>(
    conv: &QConvQ<'_>,
    x: &[A],
    len: usize,
    out: &mut [A],
    scratch: (&mut [A], &mut [i8]),
) {
    let out_len = conv.shape.transpose_out_len(len);
    conv_transpose1d_acc_fast(&conv.shape, x, len, conv.weight, scratch, |o, p, acc| {
        out[o * out_len + p] = requantized(conv, o, acc);
    });
}

/// `sat(requantize(acc + bias[o]))` with channel `o`'s multiplier and shift.
#[inline(always)]
fn requantized<A: Activation>(conv: &QConvQ<'_>, o: usize, acc: i64) -> A {
    let (m, s) = (conv.requant[2 * o], conv.requant[2 * o + 1]);
    A::saturate(requantize(acc + conv.bias[o] as i64, m, s))
}
