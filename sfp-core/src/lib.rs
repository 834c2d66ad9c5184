//! `sfp-core`: the on-device runtime of a Shifted Flow Policy.
//!
//! A Shifted Flow Policy keeps a window of `W` future actions at staggered flow times, so each
//! control step costs **one** network evaluation and always sees the newest observation.
//! This crate runs that policy on a microcontroller:
//!
//! - `#![no_std]`, no `alloc`: weights are borrowed from the blob in flash ([`Model::from_blob`]),
//!   and all working memory is one caller-owned `&mut [f32]` whose size the blob states
//!   ([`Model::arena_len`]). Nothing else is allocated, on any path.
//! - Bounded time: a [`Policy::step`] after the warm-up runs exactly one forward pass whose
//!   work depends only on the shapes; there are no data-dependent loops.
//! - Bad input never panics: every failure is an [`Error`] naming what is wrong.
//!
//! The maths is `docs/spec.md` of the repository; module docs cite its sections.
//!
//! ```no_run
//! use sfp_core::{GaussianNoise, Model, Policy};
//! # fn flash() -> &'static [u8] { &[] }
//! let model = Model::from_blob(flash())?;           // checks magic, version, CRC, shapes
//! let mut arena = [0.0f32; 16 * 1024];              // sized from model.arena_len()
//! let mut policy = Policy::new(&model, &mut arena)?;
//! let mut noise = GaussianNoise::new(1);
//! let mut action = [0.0f32; 2];
//! policy.step(&[0.0; 20], &mut noise, &mut action)?;
//! # Ok::<(), sfp_core::Error>(())
//! ```
#![no_std]
// `unsafe` is denied everywhere but the instruction-set trees of `backend/` (a directory of
// `backend/` other than `reference/` and `portable/`), where `backend/mod.rs` and
// `backend/cortex_m/mod.rs` allow it module by module: the Cortex-M inline assembly
// (`backend/cortex_m/`: `dsp.rs`, `fpu.rs`, `fpu_elementwise.rs`, `helium.rs`,
// `helium_elementwise.rs`), the x86-64 AVX2 intrinsics (`backend/x86_64/`, all five files) and
// the aarch64 NEON intrinsics (`backend/aarch64/mod.rs`); one `// SAFETY:` note per block. The
// shared kernels (`blocked.rs`, `columns.rs`, the references, the portable kernels), the
// formats and the executor have none; `tests/tests/docs.rs` checks where it is.
#![deny(unsafe_code)]

#[cfg(target_endian = "big")]
compile_error!("sfp-core borrows little-endian weights in place; big-endian targets are not supported");

pub mod backend;
pub mod blob;
pub mod config;
mod error;
pub mod exec;
pub mod format;
pub mod model;
pub mod noise;
pub mod normalizer;
mod policy;
pub mod program;
pub mod quant;
pub mod schedule;
pub mod source;
pub mod tensor;
#[cfg(test)]
mod testing;
pub mod window;

#[cfg(test)]
extern crate std;

pub use config::{EncoderConfig, EncoderConv, ModelConfig, MAX_LEVELS};
pub use error::{Buffer, ConfigError, EncoderRule, Error};
pub use model::ArenaPlan;
pub use model::Model;
pub use noise::{check_noise, GaussianNoise, NoiseSource, StreamNoise};
pub use normalizer::Normalizer;
pub use policy::Policy;
pub use schedule::{alphas_cumprod, SamplerKind, DDPM_STEPS};
