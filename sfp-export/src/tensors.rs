//! safetensors helpers shared by the bundle and golden-file readers.

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use crate::error::{ExportError, Result};

/// Parses a safetensors buffer, naming `file` on failure.
pub fn parse_safetensors<'a>(file: &str, bytes: &'a [u8]) -> Result<SafeTensors<'a>> {
    SafeTensors::deserialize(bytes).map_err(|e| ExportError::Safetensors { file: file.into(), message: e.to_string() })
}

/// Copies an f32 tensor out (safetensors data carries no alignment guarantee).
pub fn f32_values(name: &str, view: &TensorView<'_>) -> Result<Vec<f32>> {
    if view.dtype() != Dtype::F32 {
        return Err(ExportError::Tensor {
            name: name.into(),
            problem: format!("has dtype {:?}, expected F32", view.dtype()),
        });
    }
    Ok(view.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

/// Serialises named f32 tensors to safetensors bytes.
pub fn serialize_f32(tensors: &[(&str, Vec<usize>, &[f32])]) -> Result<Vec<u8>> {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(name, shape, values)| {
            (name.to_string(), shape.clone(), values.iter().flat_map(|v| v.to_le_bytes()).collect())
        })
        .collect();
    let views: Vec<(String, TensorView<'_>)> = bytes
        .iter()
        .map(|(name, shape, data)| {
            TensorView::new(Dtype::F32, shape.clone(), data)
                .map(|v| (name.clone(), v))
                .map_err(|e| ExportError::Tensor { name: name.clone(), problem: e.to_string() })
        })
        .collect::<Result<_>>()?;
    safetensors::serialize(views, None)
        .map_err(|e| ExportError::Safetensors { file: "output".into(), message: e.to_string() })
}
