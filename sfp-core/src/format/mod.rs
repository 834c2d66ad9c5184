//! The numeric formats of a network: how one layer program's weights are bound from the blob
//! and run through the kernels. [`Float`] (`float.rs`, behind the `f32` feature) and
//! [`Quant<A>`](Quant) (`quant.rs`, int8 weights with `i16` or `i8` activations) implement
//! [`crate::exec::Format`]; `embed.rs` is the sinusoidal time embedding the f32 format
//! computes (the quantised one reads it as a table made at export).

pub(crate) mod embed;
pub mod float;
mod quant;

pub use embed::{sinusoidal_embedding, sinusoidal_embeddings};
pub use float::Float;
pub use quant::{QConvF, QConvQ, QFilm, QFinal, QGlobals, QResBlock, Quant, Workspace};
