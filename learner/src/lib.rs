//! # orla-learner: the learning core
//!
//! Double Dueling DQN over one replay buffer per training instance, taken round-robin (paper §3.3),
//! on either state source (symbolic graphs for G-GAT/ORLA, stacked pixels for the CNN baseline);
//! greedy evaluation with the normalised score; the serial training loop that the distributed
//! runtime must match; the run directory and checkpoints.
//!
//! - [`config`]: the TOML configuration, every hyperparameter documented where it is declared.
//! - [`state`]: observations and the state sources (gold graph, pixel stack).
//! - [`net`]: networks behind one interface, observation batching.
//! - [`replay`]: per-instance ring buffers and the round-robin.
//! - [`dqn`]: the update, top to bottom.
//! - [`ppo`]: PPO (clipped objective, GAE): the policy network, the update and its serial loop.
//! - [`eval`]: evaluation episodes and records.
//! - [`rundir`]: run directory layout and checkpoints.
//! - [`serial`]: the serial training loop.
//! - [`distributed`]: the learner role of the distributed runtime (replay fed over Zenoh).
//! - [`wire`]: observations to and from their wire form.

pub mod config;
pub mod distributed;
pub mod dqn;
mod error;
pub mod eval;
pub mod net;
pub mod ppo;
pub mod replay;
pub mod rundir;
pub mod serial;
pub mod state;
pub mod wire;

pub use error::{LearnerError, Result};
