//! The Cortex-M kernels: [`CortexMDsp`] (the DSP extension's dual 16-bit MACs, `dsp.rs`) and
//! [`CortexMHelium`] (Helium/MVE, `helium.rs`), with what they share: the single-precision FPU
//! loops of GroupNorm's statistics (`fpu.rs`), the residual blocks' element-wise passes in
//! hand-scheduled FPU (`fpu_elementwise.rs`) and MVE (`helium_elementwise.rs`) loops, and the
//! fixed-point output stage of tiles of accumulators (`requant_tiles.rs`).
//!
//! Every inline-assembly block here has a plain-Rust twin that runs on other targets (so the
//! host tests check the layouts and loops), and a `// SAFETY:` note.

#[allow(unsafe_code)]
pub(super) mod dsp;
#[allow(unsafe_code)]
mod fpu;
#[allow(unsafe_code)]
mod fpu_elementwise;
#[allow(unsafe_code)]
pub(super) mod helium;
#[allow(unsafe_code)]
mod helium_elementwise;
mod requant_tiles;

pub use dsp::CortexMDsp;
pub use helium::CortexMHelium;
