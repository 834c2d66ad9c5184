//! The checkpoint bundle desktop training writes (SPEC §5): `config.json` + `model.safetensors`.

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{Map, Value};
use sfp_core::blob::DType;
use sfp_core::blob::Precision;
use sfp_core::tensor::{Element, Shape, TensorPath, TensorSource};
use sfp_core::{Model, ModelConfig, SamplerKind};

use crate::error::{read_file, ExportError, Result};
use crate::tensors::{f32_values, parse_safetensors};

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
}

/// Whether the runtime reads a state-dict entry; other `normalizer.*` entries
/// (`input_stats`, …) are ignored, as SPEC §5 says.
fn is_policy_tensor(name: &str) -> bool {
    name.starts_with("model.")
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
        let config = parse_config(config_json)?;
        let sampler = parse_sampler(config_json, &config)?;
        let st = parse_safetensors("model.safetensors", safetensors_bytes)?;
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            if !is_policy_tensor(&name) {
                continue;
            }
            let shape = view.shape().to_vec();
            if shape.is_empty() || shape.len() > 3 {
                let problem = format!("has rank {}, the network uses ranks 1 to 3", shape.len());
                return Err(ExportError::Tensor { name, problem });
            }
            let values = f32_values(&name, &view)?;
            tensors.insert(name, HostTensor { shape, values });
        }
        Ok(Self { config, sampler, tensors })
    }

    /// Builds the runtime model over this bundle's tensors, checking names and shapes exactly
    /// as the device checks a blob, and returns it with the tensors in architecture order.
    pub fn model(&self) -> Result<(Model<'_>, Vec<TakenTensor<'_>>)> {
        let mut source = BundleSource { bundle: self, taken: Vec::new() };
        let model = Model::build_with(&self.config, Precision::F32, self.sampler, &mut source)?;
        if let Some(name) = self
            .tensors
            .keys()
            .find(|name| name.starts_with("model.") && !source.taken.iter().any(|t| &t.name == *name))
        {
            return Err(ExportError::UnexpectedTensor { name: name.clone() });
        }
        Ok((model, source.taken))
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

fn field<'v>(obj: &'v Map<String, Value>, field: &'static str) -> Result<&'v Value> {
    obj.get(field).ok_or(ExportError::ConfigField { field, problem: "is missing".into() })
}

fn uint(obj: &Map<String, Value>, name: &'static str) -> Result<u32> {
    let value = field(obj, name)?;
    value.as_u64().and_then(|v| u32::try_from(v).ok()).ok_or_else(|| ExportError::ConfigField {
        field: name,
        problem: format!("must be a non-negative integer, got {value}"),
    })
}

/// Parses SPEC §5 `config.json`; every missing or ill-typed field is named.
pub fn parse_config(text: &str) -> Result<ModelConfig> {
    let value: Value = serde_json::from_str(text).map_err(|e| ExportError::ConfigJson(e.to_string()))?;
    let obj = value.as_object().ok_or_else(|| ExportError::ConfigJson("top level is not an object".into()))?;
    let format = field(obj, "format")?;
    if format.as_str() != Some("sfp-policy") {
        return Err(ExportError::ConfigField {
            field: "format",
            problem: format!("must be \"sfp-policy\", got {format}"),
        });
    }
    let version = uint(obj, "version")?;
    if version != 1 {
        return Err(ExportError::ConfigField {
            field: "version",
            problem: format!("{version} is not supported (expected 1)"),
        });
    }
    let dims = field(obj, "down_dims")?;
    let down_dims: Vec<u32> = dims
        .as_array()
        .and_then(|a| a.iter().map(|d| d.as_u64().and_then(|d| u32::try_from(d).ok())).collect::<Option<Vec<_>>>())
        .ok_or_else(|| ExportError::ConfigField {
            field: "down_dims",
            problem: format!("must be a list of integers, got {dims}"),
        })?;
    let scale = field(obj, "time_embed_scale")?;
    let time_embed_scale = scale.as_f64().ok_or_else(|| ExportError::ConfigField {
        field: "time_embed_scale",
        problem: format!("must be a number, got {scale}"),
    })?;
    Ok(ModelConfig::new(
        uint(obj, "action_dim")?,
        uint(obj, "obs_dim")?,
        uint(obj, "n_obs_steps")?,
        uint(obj, "window")?,
        &down_dims,
        uint(obj, "kernel_size")?,
        uint(obj, "n_groups")?,
        uint(obj, "diffusion_step_embed_dim")?,
        time_embed_scale as f32,
    )?)
}

/// Reads the optional sampler fields of `config.json`: `"sampler": "shifted"` (the default)
/// or `"chunked"` with `"execute"` and `"euler_steps"` (the chunked flow-matching baseline).
pub fn parse_sampler(text: &str, config: &ModelConfig) -> Result<SamplerKind> {
    let value: Value = serde_json::from_str(text).map_err(|e| ExportError::ConfigJson(e.to_string()))?;
    let obj = value.as_object().ok_or_else(|| ExportError::ConfigJson("top level is not an object".into()))?;
    let sampler = match obj.get("sampler") {
        None => SamplerKind::Shifted,
        Some(v) => match v.as_str() {
            Some("shifted") => SamplerKind::Shifted,
            Some("chunked") => {
                SamplerKind::Chunked { execute: uint(obj, "execute")?, euler_steps: uint(obj, "euler_steps")? }
            }
            _ => {
                let problem = format!("must be \"shifted\" or \"chunked\", got {v}");
                return Err(ExportError::ConfigField { field: "sampler", problem });
            }
        },
    };
    sampler.validate(config.window)?;
    Ok(sampler)
}

/// Writes SPEC §5 `config.json` for `config` (used by tools that synthesise bundles).
pub fn config_json(config: &ModelConfig) -> String {
    let value = serde_json::json!({
        "format": "sfp-policy",
        "version": 1,
        "action_dim": config.action_dim,
        "obs_dim": config.obs_dim,
        "n_obs_steps": config.n_obs_steps,
        "window": config.window,
        "down_dims": config.down_dims(),
        "kernel_size": config.kernel_size,
        "n_groups": config.n_groups,
        "diffusion_step_embed_dim": config.diffusion_step_embed_dim,
        "time_embed_scale": config.time_embed_scale,
    });
    serde_json::to_string_pretty(&value).unwrap_or_default()
}
