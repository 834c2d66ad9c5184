//! Bundle → blob in one call, at any precision: what `sfp-export convert` and the Python
//! package (`sfp.Blob.convert`) both run.

use std::path::Path;

use sfp_core::blob::Precision;
use sfp_core::program::Site;

use crate::quantize::{quantize_bundle, Calibration};
use crate::{convert_f32, Bundle, ExportError, Result};

/// Where a quantised blob's activation ranges came from.
#[derive(Clone, Debug, PartialEq)]
pub enum CalibrationSource {
    /// Not quantised.
    None,
    /// A docs/spec.md §6 file of network inputs (`--calib`).
    File,
    /// A camera policy's sampler path over `frames` calibration frames (`calib.frames` of
    /// `--calib`), `episodes` × `steps`.
    Frames {
        /// Frames in the file.
        frames: usize,
        /// Episodes run.
        episodes: usize,
        /// Control steps per episode.
        steps: usize,
    },
    /// The float sampler's own path: `episodes` × `steps` over observations inside the
    /// normaliser's range (no `--calib`).
    Sampler {
        /// Episodes run.
        episodes: usize,
        /// Control steps per episode.
        steps: usize,
    },
}

/// A converted blob and what its calibration saw.
#[derive(Clone, Debug)]
pub struct Converted {
    /// The blob's bytes (loaded once more with the device's loader before they are returned).
    pub blob: Vec<u8>,
    /// Where the activation ranges came from.
    pub calibration: CalibrationSource,
    /// Network evaluations the calibration observed (0 for f32).
    pub evaluations: usize,
    /// Activations that were constantly zero during calibration (given the fallback scale).
    pub degenerate_sites: Vec<Site>,
}

/// The name of a calibration file's camera frames.
pub const CALIBRATION_FRAMES: &str = "calib.frames";

/// `calib.frames` of the safetensors file at `path`: u8 `[N, H, W, C]` frames of `encoder`'s
/// shape, as one byte run.
pub fn calibration_frames(path: &Path, encoder: &sfp_core::EncoderConfig) -> Result<Vec<u8>> {
    let bytes = crate::read_file(path)?;
    let file = path.display().to_string();
    let st = crate::tensors::parse_safetensors(&file, &bytes)?;
    let view = st.tensor(CALIBRATION_FRAMES).map_err(|_| {
        ExportError::IoFile(format!("{file}: a camera policy's calibration file needs {CALIBRATION_FRAMES}"))
    })?;
    let want = [encoder.height as usize, encoder.width as usize, encoder.channels as usize];
    if view.dtype() != safetensors::Dtype::U8
        || view.shape().len() != 4
        || view.shape()[1..] != want
        || view.shape()[0] == 0
    {
        let problem = format!(
            "has dtype {:?} and shape {:?}; expected U8 [N >= 1, {}, {}, {}]",
            view.dtype(),
            view.shape(),
            want[0],
            want[1],
            want[2]
        );
        return Err(ExportError::Tensor { name: CALIBRATION_FRAMES.into(), problem });
    }
    Ok(view.data().to_vec())
}

/// Seed of the sampler-path calibration (fixed, so a conversion is reproducible).
const CALIBRATION_SEED: u64 = 0x5fb;

/// Converts the bundle at `dir` to a blob of `precision`, calibrating a quantised one on
/// `calib` (a docs/spec.md §6 file) or, without it, on the float sampler's own path.
pub fn convert_bundle(dir: &Path, precision: Precision, calib: Option<&Path>) -> Result<Converted> {
    let bundle = Bundle::load(dir)?;
    if precision == Precision::F32 {
        let blob = convert_f32(&bundle)?;
        return Ok(Converted { blob, calibration: CalibrationSource::None, evaluations: 0, degenerate_sites: vec![] });
    }
    let f32_blob = bundle.f32_blob()?;
    let model = f32_blob.model()?;
    let (calibration, source) = match (calib, bundle.config.encoder) {
        // A camera policy calibrates along its own sampler path over the file's frames.
        (Some(path), Some(encoder)) => {
            let frames = calibration_frames(path, &encoder)?;
            let (episodes, steps) = (8, 2 * bundle.config.window as usize);
            let calibration = Calibration::from_camera_sampler(&model, &frames, episodes, steps, CALIBRATION_SEED)?;
            (calibration, CalibrationSource::Frames { frames: frames.len() / encoder.frame_len(), episodes, steps })
        }
        (None, Some(_)) => {
            let problem = "a camera policy's int8 export needs --calib FILE holding calib.frames (u8 [N, H, W, C])";
            return Err(ExportError::IoFile(problem.into()));
        }
        (Some(path), None) => {
            let calibration = Calibration::from_file(&model, path)
                .map_err(|e| ExportError::Calib { path: path.to_path_buf(), error: Box::new(e) })?;
            (calibration, CalibrationSource::File)
        }
        (None, None) => {
            let (episodes, steps) = (8, 2 * bundle.config.window as usize);
            let calibration = Calibration::from_sampler(&model, episodes, steps, CALIBRATION_SEED)?;
            (calibration, CalibrationSource::Sampler { episodes, steps })
        }
    };
    let blob = quantize_bundle(&bundle, &calibration, precision)?;
    Ok(Converted {
        blob,
        calibration: source,
        evaluations: calibration.evaluations,
        degenerate_sites: calibration.degenerate_sites(),
    })
}
