//! Calibration and quantisation: f32 bundle → int8-weight blob (int16 or int8 activations).
//! The arithmetic the device runs is documented in `sfp_core::quant`; this file computes
//! every constant it needs, once, here.

use std::collections::{BTreeMap, HashMap};

use sfp_core::blob::{DType, Precision};
use sfp_core::exec::Observer;
use sfp_core::program::{Layer, Op, Program, Site};
use sfp_core::quant::{fixed_point, MishTable};
use sfp_core::source::TensorSource;
use sfp_core::tensor::{BlockId, Element, NormParam, Param, ResPart, Shape, TensorPath};
use sfp_core::{GaussianNoise, Model, ModelConfig, Policy};

use crate::bundle::Bundle;
use crate::error::{ExportError, Result};
use crate::golden::{GoldenFile, NetInputs};
use crate::writer::{write_blob, BlobTensor};

/// The scale of a quantised camera policy's pixels: `p − 128` stands for `(p − 128) · 2/255`,
/// the `+1/255` of `p · 2/255 − 1` being in the first convolution's bias.
pub const PIXEL_SCALE: f32 = 2.0 / 255.0;

/// Largest |value| seen at each quantisation site of the f32 network.
#[derive(Clone, Debug, Default)]
pub struct Calibration {
    ranges: BTreeMap<Site, f32>,
    /// Network evaluations observed.
    pub evaluations: usize,
}

impl Observer for Calibration {
    fn observe(&mut self, site: Site, values: &[f32]) {
        if site == Site::Input {
            self.evaluations += 1;
        }
        let max = values.iter().fold(0.0f32, |m, v| if v.is_finite() { m.max(v.abs()) } else { m });
        let entry = self.ranges.entry(site).or_insert(0.0);
        *entry = entry.max(max);
    }
}

impl Calibration {
    /// Observes the f32 network on every item of a calibration file's `net.*` inputs.
    pub fn from_net_inputs(model: &Model<'_>, net: &NetInputs) -> Result<Self> {
        if net.batch == 0 {
            return Err(ExportError::IoFile("calibration file has no net.* items (batch is 0)".into()));
        }
        let cfg = model.config();
        let (wd, w, hc) = (cfg.window_len(), cfg.window as usize, cfg.global_cond_dim() as usize);
        let mut calib = Self::default();
        let mut scratch = vec![0.0; model.scratch_len()];
        let mut velocity = vec![0.0; wd];
        for i in 0..net.batch {
            let sample =
                sfp_core::window::RingView::contiguous(&net.sample[i * wd..(i + 1) * wd], cfg.action_dim as usize);
            let (t, gc) = (&net.timestep[i * w..(i + 1) * w], &net.global_cond[i * hc..(i + 1) * hc]);
            model.evaluate_observed(sample, t, None, gc, &mut scratch, &mut velocity, &mut calib)?;
        }
        Ok(calib)
    }

    /// Reads a calibration file (the golden I/O layout of docs/spec.md §6; only its `net.*` inputs are
    /// used, e.g. the `calib.safetensors` training writes) and observes the f32 network on it.
    pub fn from_file(model: &Model<'_>, path: &std::path::Path) -> Result<Self> {
        let file = GoldenFile::parse(&crate::read_file(path)?, model.config())?;
        let net = file
            .net
            .ok_or_else(|| ExportError::IoFile(format!("{}: a calibration file needs net.* inputs", path.display())))?;
        Self::from_net_inputs(model, &net)
    }

    /// Runs the float sampler of docs/spec.md §3 for `episodes` episodes of `steps` control steps on
    /// observations that wander inside the normaliser's range (normalised values in [-1, 1]),
    /// observing every network evaluation on the way: calibration along the sampler's own path.
    pub fn from_sampler(model: &Model<'_>, episodes: usize, steps: usize, seed: u64) -> Result<Self> {
        Self::along_sampler(model, None::<std::iter::Empty<&[u8]>>, episodes, steps, seed)
    }

    /// A camera policy's [`Calibration::from_sampler`]: the float sampler over `frames`
    /// (`[H, W, C]` bytes each, the blob's frame, taken in turn, say the demonstrations'),
    /// with states wandering inside the normaliser's range, observing the encoder's sites and
    /// every network evaluation on the way.
    pub fn from_camera_sampler(
        model: &Model<'_>,
        frames: &[u8],
        episodes: usize,
        steps: usize,
        seed: u64,
    ) -> Result<Self> {
        let encoder = model.config().encoder.ok_or(sfp_core::Error::ObservationKind { needs_frame: false })?;
        let n = encoder.frame_len();
        if frames.is_empty() || frames.len() % n != 0 {
            let problem = format!("{} bytes of calibration frames are not whole frames of {n}", frames.len());
            return Err(ExportError::IoFile(problem));
        }
        Self::along_sampler(model, Some(frames.chunks_exact(n).cycle()), episodes, steps, seed)
    }

    /// The walk of [`Calibration::from_sampler`], each step taking the next of `frames` for a
    /// camera policy.
    fn along_sampler<'f>(
        model: &Model<'_>,
        mut frames: Option<impl Iterator<Item = &'f [u8]>>,
        episodes: usize,
        steps: usize,
        seed: u64,
    ) -> Result<Self> {
        let cfg = model.config();
        let (o, d) = (cfg.normalized_obs_dim() as usize, cfg.action_dim as usize);
        let mut calib = Self::default();
        let mut arena = vec![0.0; model.arena_len()];
        let mut rng = GaussianNoise::new(seed ^ 0x0b5e_7a7e);
        let mut normalized = vec![0.0f32; o];
        let mut raw = vec![0.0f32; o];
        let mut action = vec![0.0f32; d];
        for episode in 0..episodes {
            let mut policy = Policy::new(model, &mut arena)?;
            let mut noise = GaussianNoise::new(seed.wrapping_add(episode as u64));
            for v in normalized.iter_mut() {
                *v = (rng.next_gaussian() * 0.5).clamp(-1.0, 1.0);
            }
            for _ in 0..steps {
                for v in normalized.iter_mut() {
                    *v = (*v + 0.1 * rng.next_gaussian()).clamp(-1.0, 1.0);
                }
                model.normalizer().unnormalize_obs(&normalized, &mut raw);
                match frames.as_mut().and_then(|f| f.next()) {
                    Some(frame) => policy.step_frame_observed(frame, &raw, &mut noise, &mut action, &mut calib)?,
                    None => policy.step_observed(&raw, &mut noise, &mut action, &mut calib)?,
                }
            }
        }
        Ok(calib)
    }

    /// Sites whose observed range is zero: they get the fallback scale (range ±1).
    pub fn degenerate_sites(&self) -> Vec<Site> {
        self.ranges.iter().filter(|(_, &m)| m == 0.0).map(|(&s, _)| s).collect()
    }

    /// The symmetric scale of `site` for activations of magnitude up to `qmax`, with
    /// `headroom` × the observed range so inputs a little outside the calibration set do not
    /// saturate.
    fn scale(&self, site: Site, qmax: f32, headroom: f32) -> Result<f32> {
        let max = *self
            .ranges
            .get(&site)
            .ok_or_else(|| ExportError::IoFile(format!("calibration never reached site {site:?}")))?;
        // A constant-zero activation has no range; any scale represents it, so take ±1.
        Ok(if max > 0.0 { headroom * max / qmax } else { 1.0 / qmax })
    }
}

/// A quantised tensor waiting to be written.
struct QTensor {
    dtype: DType,
    shape: Shape,
    words: Vec<u32>,
    byte_len: usize,
}

impl QTensor {
    fn new<T: Element>(shape: Shape, values: &[T]) -> Self {
        let bytes: &[u8] = bytemuck::cast_slice(values);
        let mut words = vec![0u32; bytes.len().div_ceil(4)];
        bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
        Self { dtype: T::DTYPE, shape, words, byte_len: bytes.len() }
    }

    fn bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<u32, u8>(&self.words)[..self.byte_len]
    }
}

/// Hands out the prepared tensors and records the order the architecture takes them in.
struct MapSource<'m> {
    map: &'m HashMap<TensorPath, QTensor>,
    order: Vec<TensorPath>,
}

impl<'m> TensorSource<'m> for MapSource<'m> {
    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> std::result::Result<&'m [T], sfp_core::Error> {
        let t = self.map.get(&path).ok_or(sfp_core::Error::MissingTensor { path })?;
        if t.shape != shape {
            return Err(sfp_core::Error::TensorShape { path, expected: shape, found: t.shape });
        }
        if t.dtype != T::DTYPE {
            return Err(sfp_core::Error::TensorDtype { path, code: t.dtype as u8 });
        }
        self.order.push(path);
        bytemuck::try_cast_slice(t.bytes()).map_err(|_| sfp_core::Error::Misaligned)
    }
}

/// Per-output-channel symmetric int8: `(q, scale)` with `w ≈ q · scale[o]`. `channel_of(i)`
/// maps a flat index to its output channel.
fn quantize_weights(w: &[f32], channels: usize, channel_of: impl Fn(usize) -> usize) -> (Vec<i8>, Vec<f32>) {
    let mut max = vec![0.0f32; channels];
    for (i, v) in w.iter().enumerate() {
        let c = channel_of(i);
        max[c] = max[c].max(v.abs());
    }
    let scale: Vec<f32> = max.iter().map(|&m| if m > 0.0 { m / 127.0 } else { 1.0 }).collect();
    let q = w.iter().enumerate().map(|(i, v)| (v / scale[channel_of(i)]).round().clamp(-127.0, 127.0) as i8).collect();
    (q, scale)
}

/// A convolution's int32 bias at each channel's accumulator scale `s_in · s_w[o]` (of `b[o] +
/// offset(o)`) and its `[multiplier, shift]` pairs to `s_out`: the integer output stage of the
/// resampling layers and the encoder's convolutions.
fn integer_bias_and_requant(
    path: &impl Fn(Param) -> TensorPath,
    b: &[f32],
    offset: impl Fn(usize) -> f64,
    (s_in, s_w, s_out): (f32, &[f32], f32),
) -> Result<(Vec<i32>, Vec<i32>)> {
    let (mut bias, mut requant) = (Vec::with_capacity(s_w.len()), Vec::with_capacity(2 * s_w.len()));
    for (o, (&b, &s_w)) in b.iter().zip(s_w).enumerate() {
        let acc_scale = s_in as f64 * s_w as f64;
        let bq = ((b as f64 + offset(o)) / acc_scale).round();
        if bq.abs() > i32::MAX as f64 {
            let problem = format!("bias {b} overflows int32 at scale {acc_scale:e}");
            return Err(ExportError::Tensor { name: path(Param::Bias).to_string(), problem });
        }
        bias.push(bq as i32);
        let (m, shift) = fixed_point(acc_scale / s_out as f64).ok_or_else(|| ExportError::Tensor {
            name: path(Param::Requant).to_string(),
            problem: format!("requantisation factor {} cannot be represented", acc_scale / s_out as f64),
        })?;
        requant.extend([m, shift]);
    }
    Ok((bias, requant))
}

struct Quantizer<'b> {
    bundle: &'b Bundle,
    calib: &'b Calibration,
    qmax: f32,
    headroom: f32,
    out: HashMap<TensorPath, QTensor>,
    /// `Mish(time feature)` of each schedule vector τ^i, `[W, dsed]`.
    time_features: Vec<f32>,
}

impl Quantizer<'_> {
    fn f32_tensor(&self, path: TensorPath) -> Result<&[f32]> {
        let name = path.to_string();
        self.bundle
            .tensors
            .get(&name)
            .map(|t| t.values.as_slice())
            .ok_or(ExportError::Core(sfp_core::Error::MissingTensor { path }))
    }

    fn put<T: Element>(&mut self, path: TensorPath, shape: Shape, values: &[T]) {
        self.out.insert(path, QTensor::new(shape, values));
    }

    fn copy_f32(&mut self, path: TensorPath, shape: Shape) -> Result<()> {
        let values = self.f32_tensor(path)?.to_vec();
        self.put(path, shape, &values);
        Ok(())
    }

    fn scale(&self, site: Site) -> Result<f32> {
        self.calib.scale(site, self.qmax, self.headroom)
    }

    /// A convolution feeding GroupNorm: int8 weights, f32 dequant and bias.
    fn conv_f(
        &mut self,
        path: impl Fn(Param) -> TensorPath,
        conv: &sfp_core::backend::Conv1dShape,
        s_in: f32,
    ) -> Result<()> {
        let (cout, cin, k) = (conv.cout, conv.cin, conv.kernel);
        let w = self.f32_tensor(path(Param::Weight))?;
        let (q, s_w) = quantize_weights(w, cout, |i| i / (cin * k));
        let dequant: Vec<f32> = s_w.iter().map(|s| s_in * s).collect();
        let bias = self.f32_tensor(path(Param::Bias))?.to_vec();
        self.put(path(Param::Weight), Shape::conv_weight(conv, false), &q);
        self.put(path(Param::Dequant), Shape::d1(cout as u32), &dequant);
        self.put(path(Param::Bias), Shape::d1(cout as u32), &bias);
        Ok(())
    }

    /// A Downsample or Upsample with fixed-point requantisation from `s_in` to `s_out`.
    fn conv_q(&mut self, layer: &Layer, path: impl Fn(Param) -> TensorPath, (s_in, s_out): (f32, f32)) -> Result<()> {
        let (conv, transposed) = (layer.conv(), layer.transposed());
        let (cout, cin, k) = (conv.cout, conv.cin, conv.kernel);
        let w = self.f32_tensor(path(Param::Weight))?;
        let (q, s_w) = if transposed {
            quantize_weights(w, cout, |i| (i / k) % cout)
        } else {
            quantize_weights(w, cout, |i| i / (cin * k))
        };
        let b = self.f32_tensor(path(Param::Bias))?;
        let (bias, requant) = integer_bias_and_requant(&path, b, |_| 0.0, (s_in, &s_w, s_out))?;
        self.put(path(Param::Weight), Shape::conv_weight(&conv, transposed), &q);
        self.put(path(Param::Bias), Shape::d1(cout as u32), &bias);
        self.put(path(Param::Requant), Shape::d2(cout as u32, 2), &requant);
        Ok(())
    }

    /// An encoder convolution with fixed-point requantisation to `s_out`. The first one reads
    /// the pixels as `p − 128` at scale `2/255` ([`PIXEL_SCALE`]): the `+1/255` that
    /// `p · 2/255 − 1` adds to every pixel goes into its bias, `Σ w · 1/255` per output channel
    /// (exact inside the frame; at the zero-padded border the taps outside add what a pixel of
    /// `−1 + 1/255` would, docs/encoder.md).
    fn conv2d_q(&mut self, layer: &Layer, s_out: f32) -> Result<()> {
        let s = layer.conv2d();
        let (cout, per_channel) = (s.cout, s.cin * s.kernel * s.kernel);
        let pixels = layer.input_site == Site::Pixels;
        let s_in = if pixels { PIXEL_SCALE } else { self.scale(layer.input_site)? };
        let path = |p| layer.encoder_path(p);
        let w = self.f32_tensor(path(Param::Weight))?.to_vec();
        let (q, s_w) = quantize_weights(&w, cout, |i| i / per_channel);
        let b = self.f32_tensor(path(Param::Bias))?;
        let offset = |o: usize| {
            if pixels {
                w[o * per_channel..][..per_channel].iter().sum::<f32>() as f64 / 255.0
            } else {
                0.0
            }
        };
        let (bias, requant) = integer_bias_and_requant(&path, b, offset, (s_in, &s_w, s_out))?;
        self.put(path(Param::Weight), Shape::conv2d_weight(&s), &q);
        self.put(path(Param::Bias), Shape::d1(cout as u32), &bias);
        self.put(path(Param::Requant), Shape::d2(cout as u32, 2), &requant);
        Ok(())
    }

    fn copy_norm(&mut self, path: impl Fn(Param) -> TensorPath, channels: u32) -> Result<()> {
        for p in [Param::Weight, Param::Bias] {
            self.copy_f32(path(p), Shape::d1(channels))?;
        }
        Ok(())
    }

    /// One residual block whose input carries scale `s_in`.
    fn res_block(&mut self, layer: &Layer, block: BlockId, index: u16, s_in: f32) -> Result<()> {
        let cfg = self.bundle.config;
        let path = |part| move |param| block.path(part, param);
        let (s_film, s_out) = (self.scale(Site::ResFilm(index))?, self.scale(Site::ResOut(index))?);
        self.conv_f(path(ResPart::Conv(0)), &layer.conv(), s_in)?;
        self.copy_norm(path(ResPart::Norm(0)), layer.cout)?;
        self.copy_norm(path(ResPart::Norm(1)), layer.cout)?;
        self.conv_f(path(ResPart::Conv(1)), &layer.conv2(), s_film)?;

        // FiLM: one int8 Linear over [Mish(time feature); Mish(obs)] (time half from a table).
        let cond_dim = cfg.cond_dim() as usize;
        let film = path(ResPart::Film);
        let w = self.f32_tensor(film(Param::Weight))?;
        let rows = 2 * layer.cout as usize;
        let (q, s_w) = quantize_weights(w, rows, |i| i / cond_dim);
        let bias = self.f32_tensor(film(Param::Bias))?.to_vec();
        self.put(film(Param::Weight), Shape::d2(rows as u32, cond_dim as u32), &q);
        self.put(film(Param::Dequant), Shape::d1(rows as u32), &s_w);
        self.put(film(Param::Bias), Shape::d1(rows as u32), &bias);
        if let Some(residual) = layer.residual() {
            self.conv_f(path(ResPart::Residual), &residual, s_in)?;
        }
        self.put(block.scales(), Shape::d1(3), &[1.0 / s_film, s_in, 1.0 / s_out]);
        Ok(())
    }

    /// Every tensor of the quantised blob, layer by layer: each layer's input scale is the
    /// scale of the site the program says its input comes from.
    fn run(&mut self, program: &Program) -> Result<()> {
        let cfg = self.bundle.config;
        for p in [NormParam::ObsScale, NormParam::ObsOffset, NormParam::ActionScale, NormParam::ActionOffset] {
            let values = self.f32_tensor(TensorPath::Normalizer(p))?.to_vec();
            self.put(TensorPath::Normalizer(p), Shape::d1(values.len() as u32), &values);
        }
        let (s_input, s_final) = (self.scale(Site::Input)?, self.scale(Site::FinalBlock)?);
        self.put(TensorPath::QuantIo, Shape::d1(2), &[1.0 / s_input, 1.0 / s_final]);
        let table: Vec<f32> = (0..MishTable::LEN).map(MishTable::entry).collect();
        self.put(TensorPath::MishTable, Shape::d1(MishTable::LEN as u32), &table);

        for layer in program.layers() {
            let s_in = self.scale(layer.input_site)?;
            let s_out = || layer.output_site().map_or(Ok(1.0), |site| self.scale(site));
            match layer.op {
                Op::Condition => {
                    let time = std::mem::take(&mut self.time_features);
                    let rows = self.bundle.sampler.time_vectors(cfg.window);
                    self.put(TensorPath::TimeTable, Shape::d2(rows, cfg.diffusion_step_embed_dim), &time);
                }
                Op::Input | Op::SaveSkip { .. } => {}
                Op::ResBlock { block, index } => self.res_block(layer, block, index, s_in)?,
                Op::Downsample { level } => {
                    let scales = (s_in, s_out()?);
                    self.conv_q(layer, |p| TensorPath::Downsample(level, p), scales)?
                }
                Op::Upsample { level } => {
                    let scales = (s_in, s_out()?);
                    self.conv_q(layer, |p| TensorPath::Upsample(level, p), scales)?
                }
                Op::Concat { level, skip_site, .. } => {
                    let s_cat = s_out()?;
                    let mut concat = Vec::new();
                    for ratio in [s_in / s_cat, self.scale(skip_site)? / s_cat] {
                        let (m, sh) = fixed_point(ratio as f64).ok_or_else(|| ExportError::Tensor {
                            name: TensorPath::Concat(level).to_string(),
                            problem: format!("rescale factor {ratio} cannot be represented"),
                        })?;
                        concat.extend([m, sh]);
                    }
                    self.put(TensorPath::Concat(level), Shape::d2(2, 2), &concat);
                }
                Op::FinalBlock => {
                    self.conv_f(TensorPath::FinalBlockConv, &layer.conv(), s_in)?;
                    self.copy_norm(TensorPath::FinalBlockNorm, layer.cout)?;
                }
                Op::Output => self.conv_f(TensorPath::FinalConv, &layer.conv(), s_in)?,
                // The camera policy's encoder (docs/encoder.md).
                Op::Pixels { .. } => {}
                Op::Conv2d { .. } => self.conv2d_q(layer, s_out()?)?,
                Op::SpatialSoftmax { .. } => {
                    let s_maps = self.scale(layer.input_site)?;
                    self.put(layer.encoder_path(Param::Dequant), Shape::d1(1), &[s_maps]);
                }
                Op::Features => {
                    self.copy_f32(layer.encoder_path(Param::Weight), Shape::d2(layer.cout, layer.cin))?;
                    self.copy_f32(layer.encoder_path(Param::Bias), Shape::d1(layer.cout))?;
                }
            }
        }
        Ok(())
    }
}

/// `Mish(time_encoder(t))` for every time vector the sampler uses (`τ^i` for the shifted
/// sampler), `[rows, dsed]`, from the f32 model.
fn schedule_time_features(model: &Model<'_>) -> Result<Vec<f32>> {
    let cfg = model.config();
    let (w, dsed) = (cfg.window as usize, cfg.diffusion_step_embed_dim as usize);
    let mut t = vec![0.0; w];
    let mut scratch = vec![0.0; model.scratch_len()];
    let mut feature = vec![0.0; dsed];
    let mut out = Vec::with_capacity(w * dsed);
    let sampler = model.sampler();
    for i in 0..sampler.time_vectors(cfg.window) {
        sampler.time_vector(i, &mut t);
        model.time_feature(&t, &mut scratch, &mut feature)?;
        out.extend_from_slice(&feature);
    }
    Ok(out)
}

/// Quantises `bundle` with `calib` into a blob of `precision` (`Int8x16` or `Int8x8`) and
/// proves it loads with the device's own checks.
pub fn quantize_bundle(bundle: &Bundle, calib: &Calibration, precision: Precision) -> Result<Vec<u8>> {
    let qmax = match precision {
        Precision::Int8x16 => i16::MAX as f32,
        Precision::Int8x8 => i8::MAX as f32,
        Precision::F32 => return Err(ExportError::IoFile("quantize_bundle needs an integer precision".into())),
    };
    let blob = bundle.f32_blob()?;
    let model = blob.model()?;
    let time_features = schedule_time_features(&model)?;
    // 16-bit activations have resolution to spare: 1.25× the calibrated range costs 0.3 bit
    // and keeps inputs slightly outside the calibration set from saturating (measured on the
    // fixtures: int8x16 error 1.9–2.3 % → 0.8–1.5 %). 8-bit activations need every bit.
    let headroom = if precision == Precision::Int8x16 { 1.25 } else { 1.0 };
    let mut q = Quantizer { bundle, calib, qmax, headroom, out: HashMap::new(), time_features };
    q.run(model.program())?;
    let config: ModelConfig = bundle.config;
    let mut source = MapSource { map: &q.out, order: Vec::new() };
    Model::check_tensors(&config, precision, bundle.sampler, &mut source)?;
    let arena_words = Model::arena_words(&config, precision)? as u32;
    debug_assert_eq!(source.order.len(), q.out.len(), "every prepared tensor is used");
    let entries: Vec<BlobTensor<'_>> = source
        .order
        .iter()
        .map(|p| {
            let t = &q.out[p];
            BlobTensor { dtype: t.dtype, shape: t.shape, bytes: t.bytes() }
        })
        .collect();
    let blob = write_blob(precision, bundle.sampler, &config, bundle.obs_limit, arena_words, &entries)?;
    crate::act_check::check_policy_acts(&Model::from_blob(crate::AlignedBytes::new(&blob).as_bytes())?)?;
    Ok(blob)
}
