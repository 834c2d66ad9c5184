//! f32 kernels, one file per operation. Each is the plain scalar reference: channel-major
//! activations (`[channels, length]`, PyTorch's layout) and PyTorch's weight layouts, so
//! every kernel can be checked against PyTorch directly. Faster variants, when they come,
//! are tested against these.

mod activation;
mod conv;
pub(crate) mod conv_fast;
mod embed;
mod linear;
mod norm;

pub use activation::{mish, mish_in_place};
pub use conv::{conv1d, conv_transpose1d, Conv1dShape};
pub use conv_fast::{conv1d_fast, conv1d_scratch_len, conv_transpose1d_fast, conv_transpose1d_scratch_len};
pub use embed::{sinusoidal_embedding, sinusoidal_embeddings};
pub use linear::linear;
pub use norm::{group_norm_in_place, GROUP_NORM_EPS};
