//! The SPEC §4 network (`ConditionalUnet1D` with FiLM scale+bias and a vector time encoder),
//! built over borrowed weights and evaluated in caller-owned scratch memory.

// A fixed-capacity vector: the levels live inline, nothing is allocated.
use heapless::Vec as Levels;

use crate::config::{ModelConfig, FINAL_GROUPS, MAX_LEVELS};
use crate::error::Buffer;
use crate::ops::{self, Conv1dShape};
use crate::tensor::{Param, ResPart, Shape, Stage, TensorPath, TensorSource};
use crate::window::RingView;
use crate::Error;

/// A convolution's geometry and weights.
#[derive(Clone, Copy, Debug)]
pub struct Conv<'a> {
    /// Geometry.
    pub shape: Conv1dShape,
    /// `[cout, cin, k]` (`[cin, cout, k]` for a transposed convolution).
    pub weight: &'a [f32],
    /// `[cout]`.
    pub bias: &'a [f32],
}

/// GroupNorm affine parameters.
#[derive(Clone, Copy, Debug)]
pub struct Norm<'a> {
    /// Number of groups.
    pub groups: usize,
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
    /// Output channels.
    pub cout: usize,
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

/// One down level: two residual blocks, then a stride-2 convolution except at the last level.
#[derive(Clone, Copy, Debug)]
pub struct DownLevel<'a> {
    /// The two residual blocks.
    pub blocks: [ResBlock<'a>; 2],
    /// `Conv1d(c, c, 3, stride 2, padding 1)`.
    pub downsample: Option<Conv<'a>>,
}

/// One up level: two residual blocks over `[x; skip]`, then a transposed convolution.
#[derive(Clone, Copy, Debug)]
pub struct UpLevel<'a> {
    /// The two residual blocks.
    pub blocks: [ResBlock<'a>; 2],
    /// `ConvTranspose1d(c, c, 4, stride 2, padding 1)`.
    pub upsample: Conv<'a>,
}

/// The whole velocity network over borrowed weights.
#[derive(Clone, Debug)]
pub struct Network<'a> {
    config: ModelConfig,
    time_in: Dense<'a>,
    time_out: Dense<'a>,
    down: Levels<DownLevel<'a>, MAX_LEVELS>,
    mid: [ResBlock<'a>; 2],
    up: Levels<UpLevel<'a>, MAX_LEVELS>,
    final_conv: Conv<'a>,
    final_norm: Norm<'a>,
    out_conv: Conv<'a>,
}

/// Where each working buffer of one forward pass lives in the scratch slice, in f32 words.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScratchPlan {
    /// Length of each of the three ping-pong activation buffers.
    pub activation: usize,
    /// Total length of the stored skip connections (levels 1 … n-1).
    pub skips: usize,
    /// Sinusoidal embeddings of the time vector (`W·dsed`).
    pub time_embedding: usize,
    /// Time-encoder hidden layer (`4·dsed`).
    pub time_hidden: usize,
    /// `Mish(g)`, the FiLM input (`cond_dim`).
    pub cond: usize,
    /// One block's FiLM output (`2·max channels`).
    pub film: usize,
    /// Column buffer of the fast convolution kernels (largest layer's need).
    pub columns: usize,
}

/// Calls `f(shape, input length, transposed)` for every convolution of the architecture.
pub(crate) fn for_each_conv(config: &ModelConfig, mut f: impl FnMut(&Conv1dShape, usize, bool)) {
    let n = config.levels as usize;
    let k = config.kernel_size as usize;
    let block = |cin: usize, cout: usize, len: usize, f: &mut dyn FnMut(&Conv1dShape, usize, bool)| {
        f(&Conv1dShape { cin, cout, kernel: k, stride: 1, padding: k / 2 }, len, false);
        f(&Conv1dShape { cin: cout, cout, kernel: k, stride: 1, padding: k / 2 }, len, false);
        if cin != cout {
            f(&Conv1dShape { cin, cout, kernel: 1, stride: 1, padding: 0 }, len, false);
        }
    };
    for l in 0..n {
        let (cin, cout, len) = (config.dim(l) as usize, config.dim(l + 1) as usize, config.length_at(l) as usize);
        block(cin, cout, len, &mut f);
        block(cout, cout, len, &mut f);
        if l + 1 < n {
            f(&Conv1dShape { cin: cout, cout, kernel: 3, stride: 2, padding: 1 }, len, false);
        }
    }
    let (c, len) = (config.dim(n) as usize, config.length_at(n - 1) as usize);
    block(c, c, len, &mut f);
    block(c, c, len, &mut f);
    for u in 0..n.saturating_sub(1) {
        let len = config.length_at(n - 1 - u) as usize;
        let (cin, cout) = (2 * config.dim(n - u) as usize, config.dim(n - u - 1) as usize);
        block(cin, cout, len, &mut f);
        block(cout, cout, len, &mut f);
        f(&Conv1dShape { cin: cout, cout, kernel: 4, stride: 2, padding: 1 }, len, true);
    }
    let (d0, w) = (config.dim(1) as usize, config.window as usize);
    f(&Conv1dShape { cin: d0, cout: d0, kernel: k, stride: 1, padding: k / 2 }, w, false);
    f(&Conv1dShape { cin: d0, cout: config.action_dim as usize, kernel: 1, stride: 1, padding: 0 }, w, false);
}

impl ScratchPlan {
    /// Computes the buffer sizes for `config` by walking the architecture's shapes.
    pub fn new(config: &ModelConfig) -> Self {
        let n = config.levels as usize;
        let mut activation = config.window_len();
        let mut skips = 0;
        let mut widest = 0;
        for l in 0..n {
            let len = config.length_at(l) as usize;
            let c = config.dim(l + 1) as usize;
            widest = widest.max(c);
            activation = activation.max(c * len).max(config.dim(l) as usize * len);
            if l >= 1 {
                skips += c * len;
            }
        }
        for u in 0..n.saturating_sub(1) {
            // Concatenated input of up level u: 2·dims[n-u] channels at the skip's length.
            let len = config.length_at(n - 1 - u) as usize;
            activation = activation.max(2 * config.dim(n - u) as usize * len);
            // Its transposed convolution doubles the length.
            activation = activation.max(config.dim(n - u - 1) as usize * 2 * len);
        }
        let dsed = config.diffusion_step_embed_dim as usize;
        let mut columns = 0;
        for_each_conv(config, |s, len, transposed| {
            let need =
                if transposed { ops::conv_transpose1d_scratch_len(s, len) } else { ops::conv1d_scratch_len(s, len) };
            columns = columns.max(need);
        });
        Self {
            activation,
            skips,
            time_embedding: config.window as usize * dsed,
            time_hidden: 4 * dsed,
            cond: config.cond_dim() as usize,
            film: 2 * widest,
            columns,
        }
    }

    /// Total scratch words.
    pub fn total(&self) -> usize {
        3 * self.activation + self.skips + self.time_embedding + self.time_hidden + self.cond + self.film + self.columns
    }
}

/// A place in the forward pass whose activation a quantised blob stores as integers; the
/// exporter calibrates one scale per site by observing the f32 forward there.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Site {
    /// The window handed to the network (`[D, W]`).
    Input,
    /// Residual block `k` (walk order: down, mid, up) after its first conv block and FiLM.
    ResFilm(u16),
    /// Residual block `k`'s output.
    ResOut(u16),
    /// Down level `l`'s Downsample output.
    Downsample(u8),
    /// Up level `u`'s `[x; skip]` concatenation.
    Concat(u8),
    /// Up level `u`'s Upsample output.
    Upsample(u8),
    /// The final `Conv1dBlock`'s output.
    FinalBlock,
}

/// Sees every [`Site`]'s values during a forward pass (calibration); [`NoObserver`] compiles
/// to nothing.
pub trait Observer {
    /// Called once per site per evaluation with the site's `[channels, length]` values.
    fn observe(&mut self, site: Site, values: &[f32]);

    /// Called by quantised networks with the integers stored at `site` and their scale
    /// (`real = q · scale`), for per-layer error reports. Ignored by default.
    fn observe_quantized<A: crate::quant::Activation>(&mut self, site: Site, values: &[A], scale: f32) {
        let _ = (site, values, scale);
    }
}

/// The observer of ordinary evaluation: does nothing.
pub struct NoObserver;

impl Observer for NoObserver {
    #[inline(always)]
    fn observe(&mut self, _: Site, _: &[f32]) {}
}

/// Pulls one convolution's weight and bias.
fn take_conv<'a>(
    src: &mut impl TensorSource<'a>,
    path: impl Fn(Param) -> TensorPath,
    shape: Conv1dShape,
    transposed: bool,
) -> Result<Conv<'a>, Error> {
    let (cin, cout, k) = (shape.cin as u32, shape.cout as u32, shape.kernel as u32);
    let w_shape = if transposed { Shape::d3(cin, cout, k) } else { Shape::d3(cout, cin, k) };
    Ok(Conv {
        shape,
        weight: src.take::<f32>(path(Param::Weight), w_shape)?,
        bias: src.take::<f32>(path(Param::Bias), Shape::d1(cout))?,
    })
}

pub(crate) fn take_norm<'a>(
    src: &mut impl TensorSource<'a>,
    path: impl Fn(Param) -> TensorPath,
    channels: u32,
    groups: u32,
) -> Result<Norm<'a>, Error> {
    Ok(Norm {
        groups: groups as usize,
        gamma: src.take::<f32>(path(Param::Weight), Shape::d1(channels))?,
        beta: src.take::<f32>(path(Param::Bias), Shape::d1(channels))?,
    })
}

pub(crate) fn take_dense<'a>(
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

fn take_res_block<'a>(
    src: &mut impl TensorSource<'a>,
    config: &ModelConfig,
    (stage, level, block): (Stage, u8, u8),
    cin: u32,
    cout: u32,
) -> Result<ResBlock<'a>, Error> {
    let path = |part| move |param| TensorPath::Res { stage, level, block, part, param };
    let k = config.kernel_size as usize;
    let same = |cin: u32| Conv1dShape { cin: cin as usize, cout: cout as usize, kernel: k, stride: 1, padding: k / 2 };
    let groups = config.n_groups;
    Ok(ResBlock {
        cout: cout as usize,
        conv1: take_conv(src, path(ResPart::Conv(0)), same(cin), false)?,
        norm1: take_norm(src, path(ResPart::Norm(0)), cout, groups)?,
        conv2: take_conv(src, path(ResPart::Conv(1)), same(cout), false)?,
        norm2: take_norm(src, path(ResPart::Norm(1)), cout, groups)?,
        film: take_dense(src, path(ResPart::Film), config.cond_dim(), 2 * cout)?,
        residual: if cin != cout {
            let one = Conv1dShape { cin: cin as usize, cout: cout as usize, kernel: 1, stride: 1, padding: 0 };
            Some(take_conv(src, path(ResPart::Residual), one, false)?)
        } else {
            None
        },
    })
}

impl<'a> Network<'a> {
    /// Takes every weight from `source` in architecture order, checking each shape.
    pub fn build(config: &ModelConfig, source: &mut impl TensorSource<'a>) -> Result<Self, Error> {
        config.validate()?;
        let n = config.levels as usize;
        let dsed = config.diffusion_step_embed_dim;
        let time_in = take_dense(source, |p| TensorPath::TimeEncoder(1, p), config.window * dsed, 4 * dsed)?;
        let time_out = take_dense(source, |p| TensorPath::TimeEncoder(3, p), 4 * dsed, dsed)?;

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
                Some(take_conv(source, |p| TensorPath::Downsample(level, p), s, false)?)
            } else {
                None
            };
            // Cannot overflow: n <= MAX_LEVELS was validated.
            let _ = down.push(DownLevel { blocks, downsample });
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
            let blocks = [
                take_res_block(source, config, (Stage::Up, level, 0), cin, cout)?,
                take_res_block(source, config, (Stage::Up, level, 1), cout, cout)?,
            ];
            let c = cout as usize;
            let s = Conv1dShape { cin: c, cout: c, kernel: 4, stride: 2, padding: 1 };
            let upsample = take_conv(source, |p| TensorPath::Upsample(level, p), s, true)?;
            let _ = up.push(UpLevel { blocks, upsample });
        }

        let d0 = config.dim(1);
        let k = config.kernel_size as usize;
        let s = Conv1dShape { cin: d0 as usize, cout: d0 as usize, kernel: k, stride: 1, padding: k / 2 };
        let final_conv = take_conv(source, TensorPath::FinalBlockConv, s, false)?;
        let final_norm = take_norm(source, TensorPath::FinalBlockNorm, d0, FINAL_GROUPS)?;
        let s = Conv1dShape { cin: d0 as usize, cout: config.action_dim as usize, kernel: 1, stride: 1, padding: 0 };
        let out_conv = take_conv(source, TensorPath::FinalConv, s, false)?;

        Ok(Self { config: *config, time_in, time_out, down, mid, up, final_conv, final_norm, out_conv })
    }

    /// The configuration the network was built for.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Scratch words one [`Network::forward`] needs.
    pub fn scratch_len(&self) -> usize {
        ScratchPlan::new(&self.config).total()
    }

    /// Multiply-accumulates of one forward pass (convolutions and Linears).
    pub fn macs(&self) -> u64 {
        let w = self.config.window as u64;
        let conv = |c: &Conv<'_>, out_len: u64| (c.shape.cout * c.shape.cin * c.shape.kernel) as u64 * out_len;
        let dense = |d: &Dense<'_>| d.weight.len() as u64;
        let block = |b: &ResBlock<'_>, len: u64| {
            conv(&b.conv1, len) + conv(&b.conv2, len) + dense(&b.film) + b.residual.as_ref().map_or(0, |r| conv(r, len))
        };
        let mut total = dense(&self.time_in) + dense(&self.time_out);
        let mut len = w;
        for level in &self.down {
            total += level.blocks.iter().map(|b| block(b, len)).sum::<u64>();
            if let Some(ds) = &level.downsample {
                len /= 2;
                total += conv(ds, len);
            }
        }
        total += self.mid.iter().map(|b| block(b, len)).sum::<u64>();
        for level in &self.up {
            total += level.blocks.iter().map(|b| block(b, len)).sum::<u64>();
            // A transposed convolution does cin·cout·k MACs per input position.
            total += conv(&level.upsample, len);
            len *= 2;
        }
        total + conv(&self.final_conv, len) + conv(&self.out_conv, len)
    }

    /// One evaluation `v_θ(sample, timestep, global_cond)`.
    ///
    /// `sample` is the window as rows of `D` (row `w` = position `w`), `timestep` has `W`
    /// entries, `global_cond` `H·O` (normalised, oldest observation first), `velocity`
    /// receives `[W, D]`. `scratch` needs [`Network::scratch_len`] words.
    pub fn forward(
        &self,
        sample: RingView<'_>,
        timestep: &[f32],
        global_cond: &[f32],
        scratch: &mut [f32],
        velocity: &mut [f32],
    ) -> Result<(), Error> {
        self.forward_observed(sample, timestep, global_cond, scratch, velocity, &mut NoObserver)
    }

    /// [`Network::forward`], showing each quantisation [`Site`]'s values to `observer`.
    pub fn forward_observed(
        &self,
        sample: RingView<'_>,
        timestep: &[f32],
        global_cond: &[f32],
        scratch: &mut [f32],
        velocity: &mut [f32],
        observer: &mut impl Observer,
    ) -> Result<(), Error> {
        let cfg = &self.config;
        let (w_len, d) = (cfg.window as usize, cfg.action_dim as usize);
        check_len(Buffer::Sample, sample.len() * sample.dim(), cfg.window_len())?;
        check_len(Buffer::Sample, sample.dim(), d)?;
        check_len(Buffer::Timestep, timestep.len(), w_len)?;
        check_len(Buffer::GlobalCond, global_cond.len(), cfg.global_cond_dim() as usize)?;
        check_len(Buffer::Velocity, velocity.len(), cfg.window_len())?;
        let plan = ScratchPlan::new(cfg);
        if scratch.len() < plan.total() {
            return Err(Error::ArenaTooSmall { needed: plan.total() as u32, available: scratch.len() as u32 });
        }
        let (a, rest) = scratch.split_at_mut(plan.activation);
        let (b, rest) = rest.split_at_mut(plan.activation);
        let (c, rest) = rest.split_at_mut(plan.activation);
        let (skips, rest) = rest.split_at_mut(plan.skips);
        let (embedding, rest) = rest.split_at_mut(plan.time_embedding);
        let (hidden, rest) = rest.split_at_mut(plan.time_hidden);
        let (cond, rest) = rest.split_at_mut(plan.cond);
        let (film, rest) = rest.split_at_mut(plan.film);
        let cols = &mut rest[..plan.columns];

        self.condition(timestep, global_cond, embedding, hidden, cond);

        // Channel-major input: x[c, w] = sample[w, c].
        let (mut x, h, mut y) = (a, b, c);
        for w in 0..w_len {
            for (ch, &v) in sample.row(w).iter().enumerate() {
                x[ch * w_len + w] = v;
            }
        }
        let mut channels = d;
        let mut len = w_len;
        observer.observe(Site::Input, &x[..channels * len]);
        let mut k = 0u16;
        let mut skip_ends = [0usize; MAX_LEVELS];
        let mut skip_end = 0;
        for (l, level) in self.down.iter().enumerate() {
            for blk in &level.blocks {
                res_block(blk, &x[..channels * len], len, cond, film, h, y, observer, k, cols);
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
                let out = &mut y[..channels * out_len];
                ops::conv1d_fast(&ds.shape, &x[..channels * len], len, ds.weight, ds.bias, out, cols);
                core::mem::swap(&mut x, &mut y);
                len = out_len;
                observer.observe(Site::Downsample(l as u8), &x[..channels * len]);
            }
        }
        for blk in &self.mid {
            res_block(blk, &x[..channels * len], len, cond, film, h, y, observer, k, cols);
            k += 1;
            core::mem::swap(&mut x, &mut y);
        }
        let n = self.down.len();
        for (u, level) in self.up.iter().enumerate() {
            let l = n - 1 - u;
            let skip = &skips[skip_ends[l - 1]..skip_ends[l]];
            x[channels * len..channels * len + skip.len()].copy_from_slice(skip);
            channels += skip.len() / len;
            observer.observe(Site::Concat(u as u8), &x[..channels * len]);
            for blk in &level.blocks {
                res_block(blk, &x[..channels * len], len, cond, film, h, y, observer, k, cols);
                k += 1;
                core::mem::swap(&mut x, &mut y);
                channels = blk.cout;
            }
            let us = &level.upsample;
            let out_len = us.shape.transpose_out_len(len);
            ops::conv_transpose1d_fast(
                &us.shape,
                &x[..channels * len],
                len,
                us.weight,
                us.bias,
                &mut y[..channels * out_len],
                cols,
            );
            core::mem::swap(&mut x, &mut y);
            len = out_len;
            observer.observe(Site::Upsample(u as u8), &x[..channels * len]);
        }
        conv_norm_mish(&self.final_conv, &self.final_norm, &x[..channels * len], len, &mut y[..channels * len], cols);
        observer.observe(Site::FinalBlock, &y[..channels * len]);
        let out = &mut h[..d * len];
        let oc = &self.out_conv;
        ops::conv1d_fast(&oc.shape, &y[..channels * len], len, oc.weight, oc.bias, out, cols);
        for (w, row) in velocity.chunks_exact_mut(d).enumerate() {
            for (ch, v) in row.iter_mut().enumerate() {
                *v = out[ch * len + w];
            }
        }
        Ok(())
    }

    /// Computes `Mish(g)` with `g = concat(time_encoder(timestep), global_cond)`: every FiLM
    /// Linear starts with that Mish, so it is done once per evaluation.
    ///
    /// `embedding` needs `W·dsed` words, `hidden` `4·dsed`, `cond` `dsed + H·O`. Public so the
    /// exporter can tabulate the time half for quantised blobs.
    pub fn condition(
        &self,
        timestep: &[f32],
        global_cond: &[f32],
        embedding: &mut [f32],
        hidden: &mut [f32],
        cond: &mut [f32],
    ) {
        let dsed = self.config.diffusion_step_embed_dim as usize;
        for (&t, e) in timestep.iter().zip(embedding.chunks_exact_mut(dsed)) {
            ops::sinusoidal_embedding(t * self.config.time_embed_scale, e);
        }
        ops::linear(embedding, self.time_in.weight, self.time_in.bias, hidden);
        ops::mish_in_place(hidden);
        let (time_feature, obs) = cond.split_at_mut(dsed);
        ops::linear(hidden, self.time_out.weight, self.time_out.bias, time_feature);
        obs.copy_from_slice(global_cond);
        ops::mish_in_place(cond);
    }
}

fn check_len(buffer: Buffer, found: usize, expected: usize) -> Result<(), Error> {
    if found == expected {
        Ok(())
    } else {
        Err(Error::BufferLength { buffer, expected: expected as u32, found: found as u32 })
    }
}

/// `Conv1dBlock`: convolution → GroupNorm → Mish, from `x` into `out`.
fn conv_norm_mish(conv: &Conv<'_>, norm: &Norm<'_>, x: &[f32], len: usize, out: &mut [f32], cols: &mut [f32]) {
    ops::conv1d_fast(&conv.shape, x, len, conv.weight, conv.bias, out, cols);
    ops::group_norm_in_place(out, conv.shape.cout, norm.groups, norm.gamma, norm.beta);
    ops::mish_in_place(out);
}

/// One residual block (number `k` in walk order) from `x` (`[cin, len]`) into `out`; `h` is
/// scratch of the same size.
#[allow(clippy::too_many_arguments)]
fn res_block(
    blk: &ResBlock<'_>,
    x: &[f32],
    len: usize,
    cond: &[f32],
    film: &mut [f32],
    h: &mut [f32],
    out: &mut [f32],
    observer: &mut impl Observer,
    k: u16,
    cols: &mut [f32],
) {
    let n = blk.cout * len;
    let (h, out) = (&mut h[..n], &mut out[..n]);
    conv_norm_mish(&blk.conv1, &blk.norm1, x, len, h, cols);
    let film = &mut film[..2 * blk.cout];
    ops::linear(cond, blk.film.weight, blk.film.bias, film);
    let (scale, bias) = film.split_at(blk.cout);
    for ((row, &s), &b) in h.chunks_exact_mut(len).zip(scale).zip(bias) {
        for v in row {
            *v = s * *v + b;
        }
    }
    observer.observe(Site::ResFilm(k), h);
    conv_norm_mish(&blk.conv2, &blk.norm2, h, len, out, cols);
    match &blk.residual {
        Some(r) => {
            ops::conv1d_fast(&r.shape, x, len, r.weight, r.bias, h, cols);
            for (o, &v) in out.iter_mut().zip(h.iter()) {
                *o += v;
            }
        }
        None => {
            for (o, &v) in out.iter_mut().zip(x) {
                *o += v;
            }
        }
    }
    observer.observe(Site::ResOut(k), out);
}
