//! # orla-models: the networks of ORLA on candle
//!
//! See each module's doc. Before adding an op, know that several candle 0.11 CPU ops lose or
//! misplace gradients while `backward()` still succeeds: `candle_nn::ops::softmax_last_dim` and the
//! fast paths of `layer_norm` / `rms_norm` have no backward, `max_pool2d` scales its gradient by
//! 1/(k·k) and misplaces it on odd sizes, `upsample_nearest2d`'s backward is partial and slow,
//! `upsample_bilinear2d` and `conv_transpose1d` have none; `scatter_add`'s backward errors unless
//! the index has the destination's shape, `unfold`'s on overlapping windows. [`ops`] has exact
//! replacements for the ones the models need, and every model here has a test that each trainable
//! variable receives a non-zero gradient.

pub mod cnn;
pub mod error;
mod fused;
pub mod gat;
pub mod gat_models;
pub mod heads;
pub mod init;
pub mod io;
pub mod ops;
pub mod optim;
pub mod shards;
mod simd;
#[cfg(test)]
pub(crate) mod test_utils;

pub use error::ModelError;
pub use gat::{GatConfig, GatEncoder, GatLayer};
pub use gat_models::{GatDuelingDqn, GatPpo};
pub use heads::{DuelingHead, PpoHeads};
pub use init::{reseed, sorted_vars};
pub use io::{copy_varmap, load_safetensors, to_safetensors};
pub use optim::{clip_grad_norm, Adam, AdamConfig, AdamState};
