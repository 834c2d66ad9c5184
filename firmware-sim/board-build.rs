//! The build script of every board crate (`build = "../../board-build.rs"`): puts the board's
//! `memory.x` where the linker finds it (cortex-m-rt's `link.x` includes it) and relinks when
//! it changes; adds defmt's linker script when the `defmt` feature is on.

use std::path::PathBuf;
use std::{env, fs};

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    fs::copy("memory.x", out.join("memory.x")).expect("memory.x is readable");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    // defmt keeps its format strings in an ELF section its own linker script places.
    if env::var_os("CARGO_FEATURE_DEFMT").is_some() {
        println!("cargo:rustc-link-arg=-Tdefmt.x");
    }
    println!("cargo:rerun-if-changed=../../board-build.rs");
}
