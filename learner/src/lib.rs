//! # orla-learner: the learning core
//!
//! Double Dueling DQN over one replay buffer per training instance, taken round-robin, and PPO
//! (paper §3.3), on either state source (symbolic graphs for G-GAT/ORLA, stacked pixels for the
//! CNN baseline); the serial loops and the distributed learner role around them; the run records.
//!
//! Read it bottom-up; each layer uses only the ones above it in this list:
//!
//! - [`config`]: the TOML configuration, every hyperparameter documented where it is declared.
//! - [`state`]: observations and the state sources (gold graph, extractor graph, pixel stack).
//! - [`net`]: the Q-networks and policy networks, observation batching.
//! - [`replay`]: n-step accumulation, per-instance ring buffers and the round-robin.
//! - [`records`]: the run records (metrics lines, eval records, checkpoint metadata) as types.
//! - [`tensorboard`]: TensorBoard event files beside metrics.jsonl.
//! - [`rundir`]: the run directory and checkpoints.
//! - [`dqn`], [`ppo`]: the algorithms' updates, top to bottom, without any loop.
//! - [`eval`]: fixed-seed evaluation episodes and the normalised score's ends.
//! - [`setup`]: network spec, state sources, extractor handle, episode seeds — shared by every
//!   loop and role.
//! - [`wire`]: observations to and from their wire form.
//! - [`harness`]: what every loop does around its algorithm (run directory preamble, evaluator,
//!   update schedule, intervals, recent returns, progress).
//! - [`inspect`]: a saved checkpoint evaluated outside its run (`orla eval`, `orla coverage`).
//! - [`serial`]: the serial DQN and PPO loops.
//! - [`distributed`]: the learner role of the distributed runtime (replay fed over Zenoh).

pub mod config;
pub mod distributed;
pub mod dqn;
mod error;
pub mod eval;
pub mod harness;
pub mod inspect;
pub mod net;
pub mod ppo;
pub mod records;
pub mod replay;
pub mod rundir;
pub mod serial;
pub mod setup;
pub mod state;
pub mod tensorboard;
pub mod wire;

pub use error::{LearnerError, Result};
