//! # orla-models: the networks of ORLA on candle
//!
//! See each module's doc. Read `../shared/notes/candle-cpu.md` before adding an op: several candle
//! ops silently lose gradients, and every model here has a test that each trainable variable
//! receives a non-zero gradient.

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

pub use error::ModelError;
pub use gat::{GatConfig, GatEncoder, GatLayer};
pub use gat_models::{GatDuelingDqn, GatPpo};
pub use heads::{DuelingHead, PpoHeads};
pub use init::{reseed, sorted_vars};
pub use io::{copy_varmap, load_safetensors, to_safetensors};
pub use optim::{clip_grad_norm, Adam, AdamConfig, AdamState};
