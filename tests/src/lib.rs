//! Shared helpers of the golden tests: where the fixtures are and how outputs are compared.

use std::path::{Path, PathBuf};

use sfp_core::Model;
use sfp_export::{AlignedBytes, Bundle, GoldenFile};

/// `tests/fixtures` of this repository.
pub fn fixtures_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures")
}

/// Every fixture directory (one with a `config.json`), sorted by name.
pub fn fixture_dirs() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(fixtures_dir())
        .expect("tests/fixtures exists")
        .map(|e| e.expect("readable fixtures dir").path())
        .filter(|p| p.join("config.json").is_file())
        .collect();
    dirs.sort();
    dirs
}

/// A fixture converted to a blob, with its golden file.
pub struct Fixture {
    /// Directory name.
    pub name: String,
    /// The f32 blob, aligned as it is in flash.
    pub blob: AlignedBytes,
    /// Parsed `io.safetensors`.
    pub golden: GoldenFile,
}

impl Fixture {
    /// Converts `dir`'s bundle and parses its golden file.
    pub fn load(dir: &Path) -> Fixture {
        let bundle = Bundle::load(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        let blob = sfp_export::convert_f32(&bundle).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
        let io = sfp_export::read_file(&dir.join("io.safetensors")).expect("io.safetensors");
        let golden = GoldenFile::parse(&io, &bundle.config).expect("valid golden file");
        Fixture { name: dir.file_name().unwrap().to_string_lossy().into(), blob: AlignedBytes::new(&blob), golden }
    }

    /// The model, borrowing the blob.
    pub fn model(&self) -> Model<'_> {
        Model::from_blob(self.blob.as_bytes()).expect("blob loads")
    }
}

/// Largest absolute difference between two equally long slices.
pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Largest absolute value.
pub fn max_abs(a: &[f32]) -> f32 {
    a.iter().fold(0.0f32, |m, v| m.max(v.abs()))
}
