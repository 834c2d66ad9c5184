//! `sfp-export`: the host side of sfp. Reads the checkpoint bundle desktop training wrote
//! (docs/spec.md §5), checks it with the device's own loader, writes the flash blob, summarises blobs
//! and evaluates them on docs/spec.md §6 golden files.

pub mod act_check;
pub mod boards;
pub mod bundle;
pub mod convert;
mod error;
pub mod golden;
pub mod inspect;
pub mod quantize;
pub mod report;
pub mod stdout;
pub mod synthetic;
mod tensors;
pub mod writer;

pub use bundle::{Bundle, ConfigFile};
pub use convert::{convert_bundle, CalibrationSource, Converted};
pub use error::{read_file, write_file, ExportError, Result};
pub use golden::{eval_golden, GoldenFile, GoldenOutputs};
pub use inspect::BlobSummary;
pub use tensors::serialize_f32;
pub use writer::{convert_f32, AlignedBytes};
