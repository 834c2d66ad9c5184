//! `sfp.Blob`: a blob's bytes in aligned memory, checked with the device's own loader.

use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use sfp_core::blob::Precision;
use sfp_core::{Model, SamplerKind};
use sfp_export::{convert_bundle, eval_golden, AlignedBytes, GoldenFile};

use crate::errors::{core_error, export_error, InputError};

/// A loaded, validated blob (what `sfp-export convert` writes and the firmware runs).
#[pyclass(module = "sfp._native", frozen)]
pub struct Blob {
    pub(crate) bytes: AlignedBytes,
}

impl Blob {
    /// Validates `bytes` with `Model::from_blob`; errors are `sfp.BlobError`.
    pub(crate) fn checked(bytes: AlignedBytes) -> PyResult<Self> {
        Model::from_blob(bytes.as_bytes()).map_err(core_error)?;
        Ok(Blob { bytes })
    }

    pub(crate) fn model(&self) -> Model<'_> {
        Model::from_blob(self.bytes.as_bytes()).expect("checked when the Blob was made")
    }
}

fn parse_precision(quantize: Option<&str>) -> PyResult<Precision> {
    Ok(match quantize {
        None | Some("f32") => Precision::F32,
        Some("int8") | Some("int8x16") => Precision::Int8x16,
        Some("int8x8") => Precision::Int8x8,
        Some(other) => {
            return Err(pyo3::exceptions::PyValueError::new_err(format!(
                "quantize must be None, 'f32', 'int8' (int8 weights, 16-bit activations) or 'int8x8', not {other:?}"
            )))
        }
    })
}

#[pymethods]
impl Blob {
    /// Reads a blob file.
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        Self::checked(AlignedBytes::new(&std::fs::read(&path)?))
    }

    /// A blob from its bytes.
    #[staticmethod]
    fn from_bytes(data: &[u8]) -> PyResult<Self> {
        Self::checked(AlignedBytes::new(data))
    }

    /// Converts a training bundle (config.json + model.safetensors) to a blob: f32, or
    /// quantised (`"int8"`: int8 weights with 16-bit activations, `"int8x8"`) and calibrated on
    /// `calib` (a docs/spec.md §6 file, e.g. the bundle's calib.safetensors) or, without it, on the
    /// float sampler's own path. Errors are `sfp.ExportError`.
    #[staticmethod]
    #[pyo3(signature = (bundle, quantize = None, calib = None))]
    fn convert(bundle: PathBuf, quantize: Option<&str>, calib: Option<PathBuf>) -> PyResult<Self> {
        let precision = parse_precision(quantize)?;
        let converted = convert_bundle(&bundle, precision, calib.as_deref()).map_err(export_error)?;
        Self::checked(AlignedBytes::new(&converted.blob))
    }

    /// Writes the blob to `path`.
    fn save(&self, path: PathBuf) -> PyResult<()> {
        Ok(std::fs::write(path, self.bytes.as_bytes())?)
    }

    /// The blob's bytes.
    fn to_bytes<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(py, self.bytes.as_bytes())
    }

    /// Runs the blob on the inputs of a docs/spec.md §6 golden file (`net.*` and/or `roll.*`), as
    /// `sfp-export eval` does: `{"net.velocity": (items, flat values), "roll.action": (steps,
    /// flat values)}` for whichever inputs the file holds.
    fn eval_golden<'py>(&self, py: Python<'py>, io: PathBuf) -> PyResult<Bound<'py, PyDict>> {
        let model = self.model();
        let bytes = std::fs::read(&io)?;
        let file = GoldenFile::parse_for(&bytes, model.config(), model.sampler())
            .map_err(|e| InputError::new_err(format!("{}: {e}", io.display())))?;
        let outputs = eval_golden(&model, &file).map_err(export_error)?;
        let d = PyDict::new(py);
        if let Some(v) = outputs.net_velocity {
            d.set_item("net.velocity", v)?;
        }
        if let Some(a) = outputs.roll_action {
            d.set_item("roll.action", a)?;
        }
        Ok(d)
    }

    fn __len__(&self) -> usize {
        self.bytes.as_bytes().len()
    }

    /// The policy's shape and cost: dims, window, network, precision, sampler, MACs per
    /// evaluation and the working memory (f32 words) a policy needs.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let model = self.model();
        let c = model.config();
        let d = PyDict::new(py);
        d.set_item("action_dim", c.action_dim)?;
        d.set_item("obs_dim", c.obs_dim)?;
        d.set_item("n_obs_steps", c.n_obs_steps)?;
        d.set_item("window", c.window)?;
        d.set_item("down_dims", c.down_dims[..c.levels as usize].to_vec())?;
        d.set_item("kernel_size", c.kernel_size)?;
        d.set_item("n_groups", c.n_groups)?;
        d.set_item("diffusion_step_embed_dim", c.diffusion_step_embed_dim)?;
        d.set_item("time_embed_scale", c.time_embed_scale)?;
        let precision = match model.precision() {
            Precision::F32 => "f32",
            Precision::Int8x16 => "int8x16",
            Precision::Int8x8 => "int8x8",
        };
        d.set_item("precision", precision)?;
        match model.sampler() {
            SamplerKind::Shifted => d.set_item("sampler", "shifted")?,
            SamplerKind::Chunked { execute, euler_steps } => {
                d.set_item("sampler", "chunked")?;
                d.set_item("execute", execute)?;
                d.set_item("euler_steps", euler_steps)?;
            }
            SamplerKind::Ddim { execute, steps } => {
                d.set_item("sampler", "ddim")?;
                d.set_item("execute", execute)?;
                d.set_item("ddim_steps", steps)?;
            }
            SamplerKind::Streaming { execute, .. } => {
                d.set_item("sampler", "streaming")?;
                d.set_item("execute", execute)?;
            }
        }
        d.set_item("macs", model.macs())?;
        d.set_item("arena_words", model.arena_len())?;
        if let Some(e) = &c.encoder {
            // A camera policy (docs/encoder.md): its frame and the state that follows.
            let enc = PyDict::new(py);
            enc.set_item("image_shape", vec![e.channels, e.height, e.width])?;
            enc.set_item("crop", vec![e.crop_height, e.crop_width])?;
            enc.set_item("keypoints", e.keypoints)?;
            enc.set_item("features", e.features)?;
            enc.set_item("state_dim", e.state_dim)?;
            d.set_item("obs_encoder", enc)?;
        }
        Ok(d)
    }
}
