//! The checkpoint bundle desktop training writes (docs/spec.md §5): `config.json` + `model.safetensors`.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use sfp_core::blob::DType;
use sfp_core::blob::Precision;
use sfp_core::source::TensorSource;
use sfp_core::tensor::{Element, Shape, TensorPath};
use sfp_core::{Model, ModelConfig, SamplerKind};

use crate::error::{read_file, ExportError, Result};
use crate::tensors::{f32_values, parse_safetensors};
use crate::AlignedBytes;

/// An f32 tensor held on the host.
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    /// PyTorch shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub values: Vec<f32>,
}

/// A loaded checkpoint: its config and the tensors the runtime can use.
#[derive(Clone, Debug)]
pub struct Bundle {
    /// Hyper-parameters from `config.json`.
    pub config: ModelConfig,
    /// The sampler from `config.json`'s optional `sampler` field (`shifted` when absent).
    pub sampler: SamplerKind,
    /// Policy tensors by state-dict name (`model.*` and the normaliser's scale/offset).
    pub tensors: BTreeMap<String, HostTensor>,
    /// The observation limit the blob states (`config.json`'s optional `obs_limit`, else
    /// [`sfp_core::normalizer::DEFAULT_OBS_LIMIT`]): normalised observations beyond ±it are
    /// refused on the device.
    pub obs_limit: f32,
}

/// Whether the runtime reads a state-dict entry; other `normalizer.*` entries
/// (`input_stats`, …) are ignored, as docs/spec.md §5 says.
fn is_policy_tensor(name: &str) -> bool {
    name.starts_with("model.")
        || name.starts_with("obs_encoder.")
        || matches!(
            name,
            "normalizer.params_dict.obs.scale"
                | "normalizer.params_dict.obs.offset"
                | "normalizer.params_dict.action.scale"
                | "normalizer.params_dict.action.offset"
        )
}

impl Bundle {
    /// Loads `dir/config.json` and `dir/model.safetensors`.
    pub fn load(dir: &Path) -> Result<Self> {
        let config = read_file(&dir.join("config.json"))?;
        let weights = read_file(&dir.join("model.safetensors"))?;
        let config = std::str::from_utf8(&config).map_err(|e| ExportError::ConfigJson(e.to_string()))?;
        Self::from_parts(config, &weights)
    }

    /// Builds a bundle from the two files' contents.
    pub fn from_parts(config_json: &str, safetensors_bytes: &[u8]) -> Result<Self> {
        let file = ConfigFile::parse(config_json)?;
        let (config, sampler, obs_limit) = (file.model_config()?, file.sampler()?, file.obs_limit()?);
        file.input_features()?;
        let st = parse_safetensors("model.safetensors", safetensors_bytes)?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            if !is_policy_tensor(&name) {
                continue;
            }
            let mut shape = view.shape().to_vec();
            if shape.len() == 4 {
                // A 2-D convolution's `[cout, cin, kh, kw]`, held as `[cout, cin, kh·kw]`: the
                // same memory (docs/encoder.md).
                shape = vec![shape[0], shape[1], shape[2] * shape[3]];
            }
            if shape.is_empty() || shape.len() > 3 {
                let problem = format!("has rank {}, the network uses ranks 1 to 4", shape.len());
                return Err(ExportError::Tensor { name, problem });
            }
            let values = f32_values(&name, &view)?;
            tensors.insert(name, HostTensor { shape, values });
        }
        Ok(Self { config, sampler, tensors, obs_limit })
    }

    /// The bundle's tensors in the order an f32 blob holds them, checked exactly as the device
    /// checks a blob (names, shapes, finite values); an extra `model.*` tensor is an error.
    pub fn tensors_in_order(&self) -> Result<Vec<TakenTensor<'_>>> {
        let mut source = BundleSource { bundle: self, taken: Vec::new() };
        Model::check_tensors(&self.config, Precision::F32, self.sampler, &mut source)?;
        if let Some(name) = self.tensors.keys().find(|name| {
            let network = name.starts_with("model.") || name.starts_with("obs_encoder.");
            network && !source.taken.iter().any(|t| &t.name == *name)
        }) {
            return Err(ExportError::UnexpectedTensor { name: name.clone() });
        }
        Ok(source.taken)
    }

    /// The bundle as an f32 blob in aligned memory, loaded once by the device's loader; load
    /// a model over it with [`AlignedBytes::model`].
    pub fn f32_blob(&self) -> Result<AlignedBytes> {
        Ok(AlignedBytes::new(&crate::convert_f32(self)?))
    }
}

/// One tensor in the order the architecture consumed it.
#[derive(Clone, Debug)]
pub struct TakenTensor<'a> {
    /// Its identity.
    pub path: TensorPath,
    /// Its state-dict name.
    pub name: String,
    /// Its shape.
    pub shape: Shape,
    /// Its values.
    pub values: &'a [f32],
}

struct BundleSource<'a> {
    bundle: &'a Bundle,
    taken: Vec<TakenTensor<'a>>,
}

impl<'a> TensorSource<'a> for BundleSource<'a> {
    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> std::result::Result<&'a [T], sfp_core::Error> {
        if T::DTYPE != DType::F32 {
            // A checkpoint holds f32 only; asking for anything else is a bug in the caller.
            return Err(sfp_core::Error::TensorDtype { path, code: DType::F32 as u8 });
        }
        let name = path.to_string();
        let tensor = self.bundle.tensors.get(&name).ok_or(sfp_core::Error::MissingTensor { path })?;
        let dims: Vec<u32> = tensor.shape.iter().map(|&d| d as u32).collect();
        // Ranks outside 1..=3 were refused at load time.
        let found = Shape::from_dims(&dims).ok_or(sfp_core::Error::MissingTensor { path })?;
        if found != shape {
            return Err(sfp_core::Error::TensorShape { path, expected: shape, found });
        }
        self.taken.push(TakenTensor { path, name, shape, values: &tensor.values });
        Ok(bytemuck::cast_slice(&tensor.values))
    }
}

/// The sampler named by `config.json`'s optional `sampler` field.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplerName {
    /// docs/spec.md §3 (the default when the field is absent).
    Shifted,
    /// The chunked flow-matching baseline; needs `execute` and `euler_steps`.
    Chunked,
    /// Diffusion Policy with DDIM sampling (`sfp_train.dp`); needs `execute` and `ddim_steps`,
    /// and `time_embed_scale` 1 (the network embeds the raw diffusion step).
    Ddim,
    /// Streaming Diffusion Policy (`sfp_train.sdp`); needs `execute` (`window / execute`
    /// must divide 100) and `time_embed_scale` 1.
    Streaming,
}

/// docs/spec.md §5 `config.json`, plus the optional sampler fields training writes (`sampler`, and
/// for the chunked baseline `execute` and `euler_steps`, for DP `execute` and `ddim_steps`, for SDP `execute`). The one Rust type of the file:
/// [`ConfigFile::parse`] names the field at fault in every error, and
/// [`ConfigFile::model_config`] and [`ConfigFile::sampler`] check it against the runtime's
/// rules. An unknown field (a typo such as `"samplr"`) is refused, naming it, as the Python
/// reader refuses it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct ConfigFile {
    /// Must be `"sfp-policy"`.
    pub format: String,
    /// Must be 1.
    pub version: u32,
    pub action_dim: u32,
    pub obs_dim: u32,
    pub n_obs_steps: u32,
    pub window: u32,
    pub down_dims: Vec<u32>,
    pub kernel_size: u32,
    pub n_groups: u32,
    pub diffusion_step_embed_dim: u32,
    pub time_embed_scale: f32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sampler: Option<SamplerName>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub execute: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub euler_steps: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ddim_steps: Option<u32>,
    /// The largest magnitude a normalised observation may have on the device (training data
    /// spans ±1); absent: [`sfp_core::normalizer::DEFAULT_OBS_LIMIT`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obs_limit: Option<f32>,
    /// The observation's parts in the order the vector concatenates them, LeRobot's
    /// `input_features` convention (`{key: {"type": "STATE", "shape": [n]}, ...}`): for clients
    /// that build the observation from a simulator's or a dataset's dict. Not in the blob; checked
    /// against `obs_dim` ([`ConfigFile::input_features`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input_features: Option<serde_json::Map<String, serde_json::Value>>,
    /// A camera policy's observation encoder (docs/encoder.md); absent for a state policy.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub obs_encoder: Option<EncoderFile>,
}

/// `obs_encoder` in `config.json` (docs/encoder.md): the frame, the crop, the convolutions
/// and the keypoint head of a camera policy's observation encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderFile {
    /// The observation key of the camera (`image`, `observation.images.top`, …): for clients.
    pub image_key: String,
    /// The frame as delivered, `[channels, height, width]`.
    pub image_shape: [u32; 3],
    /// The centre crop the network sees, `[height, width]` (random crops in training).
    pub crop: [u32; 2],
    /// The convolutions, each `[out_channels, kernel, stride]` (padding `kernel / 2`, ReLU).
    pub conv: Vec<[u32; 3]>,
    /// Keypoint maps of the 1×1 convolution before the spatial softmax.
    pub keypoints: u32,
    /// Features of the Linear after it.
    pub features: u32,
    /// Length of the state vector concatenated after the features.
    pub state_dim: u32,
}

impl EncoderFile {
    /// The runtime's [`sfp_core::EncoderConfig`], checked.
    pub fn encoder_config(&self) -> Result<sfp_core::EncoderConfig> {
        if self.image_key.is_empty() {
            return Err(field_error("obs_encoder.image_key", "must not be empty"));
        }
        let convs: Vec<sfp_core::EncoderConv> = self
            .conv
            .iter()
            .map(|&[channels, kernel, stride]| sfp_core::EncoderConv { channels, kernel, stride })
            .collect();
        let [c, h, w] = self.image_shape;
        let [ch, cw] = self.crop;
        Ok(sfp_core::EncoderConfig::new((c, h, w), (ch, cw), &convs, self.keypoints, self.features, self.state_dim)?)
    }
}

/// The `format` every bundle's `config.json` carries.
pub const CONFIG_FORMAT: &str = "sfp-policy";
/// The `config.json` version this exporter reads.
pub const CONFIG_VERSION: u32 = 1;

fn field_error(field: impl Into<String>, problem: impl Into<String>) -> ExportError {
    ExportError::ConfigField { field: field.into(), problem: problem.into() }
}

impl ConfigFile {
    /// Parses `config.json`; a missing or ill-typed field is an error naming it.
    pub fn parse(text: &str) -> Result<Self> {
        let mut de = serde_json::Deserializer::from_str(text);
        let parsed: std::result::Result<Self, _> = serde_path_to_error::deserialize(&mut de);
        let file = parsed.map_err(|e| {
            let path = e.path().to_string();
            let inner = e.into_inner();
            let message = inner.to_string();
            // serde reports a missing field at its parent, in the message.
            if let Some(name) = message.strip_prefix("missing field `").and_then(|m| m.split('`').next()) {
                return field_error(name, "is missing");
            }
            if let Some(name) = message.strip_prefix("unknown field `").and_then(|m| m.split('`').next()) {
                let known = message.split_once(", expected ").map_or("", |(_, k)| k);
                return field_error(name, format!("is unknown (expected {})", strip_position(known)));
            }
            match path.split(['.', '[']).next().filter(|f| !f.is_empty() && *f != "?") {
                Some(field) => field_error(field, format!("is invalid: {}", strip_position(&message))),
                None => ExportError::ConfigJson(message),
            }
        })?;
        de.end().map_err(|e| ExportError::ConfigJson(e.to_string()))?;
        Ok(file)
    }

    /// The runtime configuration, checked against docs/spec.md §4's shape rules.
    pub fn model_config(&self) -> Result<ModelConfig> {
        if self.format != CONFIG_FORMAT {
            return Err(field_error("format", format!("must be \"{CONFIG_FORMAT}\", got {:?}", self.format)));
        }
        if self.version != CONFIG_VERSION {
            let problem = format!("{} is not supported (expected {CONFIG_VERSION})", self.version);
            return Err(field_error("version", problem));
        }
        let config = ModelConfig::new(
            self.action_dim,
            self.obs_dim,
            self.n_obs_steps,
            self.window,
            &self.down_dims,
            self.kernel_size,
            self.n_groups,
            self.diffusion_step_embed_dim,
            self.time_embed_scale,
        )?;
        match &self.obs_encoder {
            Some(encoder) => Ok(config.with_encoder(encoder.encoder_config()?)?),
            None => Ok(config),
        }
    }

    /// The sampler: `shifted` unless `sampler` says `chunked` (which needs `execute` and
    /// `euler_steps`), `ddim` (`execute` and `ddim_steps`) or `streaming` (`execute`); a
    /// sampler field that does not apply is refused rather than ignored.
    pub fn sampler(&self) -> Result<SamplerKind> {
        let name = self.sampler.unwrap_or(SamplerName::Shifted);
        let fields = [("execute", self.execute), ("euler_steps", self.euler_steps), ("ddim_steps", self.ddim_steps)];
        let wanted: &[&str] = match name {
            SamplerName::Shifted => &[],
            SamplerName::Chunked => &["execute", "euler_steps"],
            SamplerName::Ddim => &["execute", "ddim_steps"],
            SamplerName::Streaming => &["execute"],
        };
        for (field, value) in fields {
            if value.is_some() && !wanted.contains(&field) {
                return Err(field_error(field, format!("does not apply to the {name:?} sampler").to_lowercase()));
            }
        }
        let need = |field: &str, value: Option<u32>| value.ok_or_else(|| field_error(field, "is missing"));
        let sampler = match name {
            SamplerName::Shifted => SamplerKind::Shifted,
            SamplerName::Chunked => SamplerKind::Chunked {
                execute: need("execute", self.execute)?,
                euler_steps: need("euler_steps", self.euler_steps)?,
            },
            SamplerName::Ddim => {
                let (execute, steps) = (need("execute", self.execute)?, need("ddim_steps", self.ddim_steps)?);
                self.raw_diffusion_steps("ddim")?;
                SamplerKind::Ddim { execute, steps }
            }
            SamplerName::Streaming => {
                let execute = need("execute", self.execute)?;
                self.raw_diffusion_steps("streaming")?;
                SamplerKind::streaming(self.window, execute)
            }
        };
        sampler.validate(self.window)?;
        Ok(sampler)
    }

    /// The observation limit, checked as the device checks it (1 ..= 10 000).
    pub fn obs_limit(&self) -> Result<f32> {
        let limit = self.obs_limit.unwrap_or(sfp_core::normalizer::DEFAULT_OBS_LIMIT);
        sfp_core::normalizer::check_obs_limit(limit).map_err(|_| {
            let max = sfp_core::normalizer::OBSERVATION_LIMIT;
            field_error("obs_limit", format!("is {limit}; it must be between 1 (the training range) and {max}"))
        })?;
        Ok(limit)
    }

    /// `input_features`, when present: each entry a `type` string and a `shape` of positive
    /// integers, the STATE entries' sizes adding up to `obs_dim` (a camera policy's: to its
    /// encoder's `state_dim`, and its `VISUAL` entry is the encoder's `image_key` with its
    /// `image_shape`).
    pub fn input_features(&self) -> Result<()> {
        let Some(features) = &self.input_features else { return Ok(()) };
        let mut state = 0u64;
        for (key, feature) in features {
            let field = format!("input_features.{key}");
            let kind = feature.get("type").and_then(|t| t.as_str());
            let shape: Option<Vec<u64>> =
                feature.get("shape").and_then(|s| s.as_array()).and_then(|s| s.iter().map(|d| d.as_u64()).collect());
            let (Some(kind), Some(shape)) = (kind, shape) else {
                return Err(field_error(field, "needs a \"type\" string and a \"shape\" list of integers"));
            };
            if shape.is_empty() || shape.contains(&0) {
                return Err(field_error(field, format!("has shape {shape:?}; every dimension must be at least 1")));
            }
            if kind == "STATE" {
                state += shape.iter().product::<u64>();
            }
            if kind == "VISUAL" {
                let expected = self.obs_encoder.as_ref().filter(|e| &e.image_key == key).map(|e| e.image_shape);
                match expected {
                    Some(image) if shape == image.map(u64::from) => {}
                    Some(image) => {
                        let problem = format!("has shape {shape:?}; obs_encoder.image_shape is {image:?}");
                        return Err(field_error(field, problem));
                    }
                    None => return Err(field_error(field, "is VISUAL, but obs_encoder does not name it")),
                }
            }
        }
        let state_dim = self.obs_encoder.as_ref().map_or(self.obs_dim, |e| e.state_dim);
        if state != u64::from(state_dim) {
            return Err(field_error(
                "input_features",
                match self.obs_encoder {
                    None => format!("STATE features add up to {state} values, but obs_dim is {}", self.obs_dim),
                    Some(_) => {
                        format!("STATE features add up to {state} values, but obs_encoder.state_dim is {state_dim}")
                    }
                },
            ));
        }
        Ok(())
    }

    /// DP and SDP networks embed the raw diffusion step: `time_embed_scale` must be 1.
    fn raw_diffusion_steps(&self, sampler: &str) -> Result<()> {
        if self.time_embed_scale == 1.0 {
            return Ok(());
        }
        let problem =
            format!("must be 1 for the {sampler} sampler (the raw diffusion step), got {}", self.time_embed_scale);
        Err(field_error("time_embed_scale", problem))
    }

    /// The file describing `config` driven by `sampler` (for tools that write bundles).
    pub fn new(config: &ModelConfig, sampler: SamplerKind) -> Self {
        let (sampler, execute, euler_steps, ddim_steps) = match sampler {
            SamplerKind::Shifted => (SamplerName::Shifted, None, None, None),
            SamplerKind::Chunked { execute, euler_steps } => {
                (SamplerName::Chunked, Some(execute), Some(euler_steps), None)
            }
            SamplerKind::Ddim { execute, steps } => (SamplerName::Ddim, Some(execute), None, Some(steps)),
            SamplerKind::Streaming { execute, .. } => (SamplerName::Streaming, Some(execute), None, None),
        };
        Self {
            format: CONFIG_FORMAT.into(),
            version: CONFIG_VERSION,
            action_dim: config.action_dim,
            obs_dim: config.obs_dim,
            n_obs_steps: config.n_obs_steps,
            window: config.window,
            down_dims: config.down_dims().to_vec(),
            kernel_size: config.kernel_size,
            n_groups: config.n_groups,
            diffusion_step_embed_dim: config.diffusion_step_embed_dim,
            time_embed_scale: config.time_embed_scale,
            sampler: Some(sampler),
            execute,
            euler_steps,
            ddim_steps,
            obs_limit: None,
            input_features: None,
            obs_encoder: config.encoder.as_ref().map(|e| EncoderFile {
                image_key: "image".into(),
                image_shape: [e.channels, e.height, e.width],
                crop: [e.crop_height, e.crop_width],
                conv: (0..e.convs as usize).map(|i| e.conv(i)).map(|c| [c.channels, c.kernel, c.stride]).collect(),
                keypoints: e.keypoints,
                features: e.features,
                state_dim: e.state_dim,
            }),
        }
    }
}

/// serde_json's message without its "at line L column C" suffix (the field is named instead).
fn strip_position(message: &str) -> String {
    match message.rfind(" at line ") {
        Some(at) => message[..at].to_string(),
        None => message.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_config_parses_back_to_the_same_policy() {
        let config = ModelConfig::new(2, 20, 2, 16, &[32, 64, 128], 3, 8, 32, 100.0).unwrap();
        for sampler in [SamplerKind::Shifted, SamplerKind::Chunked { execute: 8, euler_steps: 10 }] {
            let text = serde_json::to_string_pretty(&ConfigFile::new(&config, sampler)).unwrap();
            let file = ConfigFile::parse(&text).unwrap();
            assert_eq!((file.model_config().unwrap(), file.sampler().unwrap()), (config, sampler), "{text}");
        }
    }

    /// A typo'd key is refused naming it; every config.json the repository ships still parses.
    #[test]
    fn input_features_must_describe_the_observation() {
        let config = ModelConfig::new(7, 19, 2, 16, &[32, 64, 128], 3, 8, 32, 100.0).unwrap();
        let base = serde_json::to_value(ConfigFile::new(&config, SamplerKind::Shifted)).unwrap();
        let with = |features: serde_json::Value| {
            let mut value = base.clone();
            value.as_object_mut().unwrap().insert("input_features".into(), features);
            ConfigFile::parse(&value.to_string()).and_then(|f| f.input_features())
        };
        let state = |n: u64| serde_json::json!({"type": "STATE", "shape": [n]});
        with(serde_json::json!({"robot0_eef_pos": state(3), "robot0_eef_quat": state(4), "object-state": state(12)}))
            .unwrap();
        let refusals = [
            (serde_json::json!({"robot0_eef_pos": state(3)}), "input_features", "add up to 3"),
            (serde_json::json!({"a": {"type": "STATE"}}), "input_features.a", "shape"),
            (serde_json::json!({"a": {"type": "STATE", "shape": [0]}}), "input_features.a", "at least 1"),
        ];
        for (features, want_field, want_problem) in refusals {
            match with(features) {
                Err(ExportError::ConfigField { field, problem }) => {
                    assert_eq!(field, want_field);
                    assert!(problem.contains(want_problem), "{problem}");
                }
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn an_unknown_key_is_refused_naming_it() {
        let config = ModelConfig::new(2, 20, 2, 16, &[32, 64, 128], 3, 8, 32, 100.0).unwrap();
        let mut value = serde_json::to_value(ConfigFile::new(&config, SamplerKind::Shifted)).unwrap();
        value.as_object_mut().unwrap().insert("samplr".into(), "chunked".into());
        let err = ConfigFile::parse(&value.to_string()).unwrap_err();
        match &err {
            ExportError::ConfigField { field, problem } => {
                assert_eq!(field, "samplr");
                assert!(problem.contains("`sampler`"), "{problem}");
            }
            other => panic!("{other:?}"),
        }
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut checked = 0;
        for top in ["policies", "tests/fixtures"] {
            let mut stack = vec![root.join(top)];
            while let Some(dir) = stack.pop() {
                for entry in std::fs::read_dir(&dir).unwrap() {
                    let path = entry.unwrap().path();
                    if path.is_dir() {
                        stack.push(path);
                    } else if path.file_name().is_some_and(|n| n == "config.json") {
                        let text = std::fs::read_to_string(&path).unwrap();
                        let file = ConfigFile::parse(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                        file.model_config().unwrap();
                        file.sampler().unwrap();
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked >= 15, "only {checked} config.json files found");
    }
}
