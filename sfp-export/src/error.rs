//! Host-side errors: each names the file, field or tensor at fault.

use std::path::PathBuf;

/// Everything that can go wrong while exporting or evaluating a policy.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// A file could not be read or written.
    // The OS error is part of the message, not a `source`: an error chain (`{:#}`) would
    // print it twice.
    #[error("{}: {error}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        error: std::io::Error,
    },
    /// `config.json` is not valid JSON or not an object.
    #[error("config.json: {0}")]
    ConfigJson(String),
    /// A `config.json` field is missing or has the wrong type or value.
    #[error("config.json: field `{field}` {problem}")]
    ConfigField {
        /// The field.
        field: String,
        /// What is wrong with it.
        problem: String,
    },
    /// A safetensors file could not be parsed.
    #[error("{file}: {message}")]
    Safetensors {
        /// Which file.
        file: String,
        /// The parser's message.
        message: String,
    },
    /// A tensor the policy needs has the wrong element type or rank.
    #[error("tensor {name} {problem}")]
    Tensor {
        /// The tensor's name.
        name: String,
        /// What is wrong with it.
        problem: String,
    },
    /// The checkpoint has a `model.*` tensor the architecture of `config.json` does not use.
    #[error("unexpected tensor {name}: config.json's architecture has no such parameter")]
    UnexpectedTensor {
        /// The tensor's name.
        name: String,
    },
    /// A golden I/O tensor has the wrong shape for the blob's config.
    #[error("io file: {name} has shape {found:?}, expected {expected:?}")]
    IoShape {
        /// The tensor's name.
        name: String,
        /// Shape the blob's config implies.
        expected: Vec<usize>,
        /// Shape found.
        found: Vec<usize>,
    },
    /// A golden I/O file is unusable for another reason.
    #[error("io file: {0}")]
    IoFile(String),
    /// The blob loads, but its network overflows f32: the export check rollout
    /// (`act_check`) got a non-finite action, as every such step on the device would.
    #[error(
        "the policy cannot act: step {step} of the export check ({observations}) gave a non-finite action, \
         so its network overflows f32 (weights or normaliser scales far too large?); the checkpoint is refused"
    )]
    CannotAct {
        /// The rollout step that failed.
        step: u32,
        /// What the rollout fed.
        observations: &'static str,
    },
    /// The calibration file (`--calib`) is unusable: unreadable, or not network inputs of
    /// this policy's shapes.
    #[error("--calib {}: {}", path.display(), calib_cause(error))]
    Calib {
        /// The file.
        path: PathBuf,
        /// What is wrong with it (part of the message, not a `source`).
        error: Box<ExportError>,
    },
    /// The runtime rejected the blob or an input.
    #[error(transparent)]
    Core(#[from] sfp_core::Error),
}

/// A calibration error without the file name it already carries (an I/O error names it).
fn calib_cause(error: &ExportError) -> String {
    match error {
        ExportError::Io { error, .. } => error.to_string(),
        ExportError::IoShape { name, expected, found } => {
            format!("{name} has shape {found:?}, this policy's network inputs are {expected:?}")
        }
        ExportError::IoFile(message) => message.clone(),
        other => other.to_string(),
    }
}

/// Result alias for the exporter.
pub type Result<T> = std::result::Result<T, ExportError>;

/// Reads a whole file, naming it on failure.
pub fn read_file(path: &std::path::Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|error| ExportError::Io { path: path.to_path_buf(), error })
}

/// Writes a whole file, naming it on failure.
pub fn write_file(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).map_err(|error| ExportError::Io { path: path.to_path_buf(), error })
}
