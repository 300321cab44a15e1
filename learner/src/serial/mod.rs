//! Serial mode: every component in one loop, in one thread, deterministic for a seed. The
//! reference the distributed runtime must match.
//!
//! - [`dqn`]: the DQN loop (and method `random`, which plays through it without learning).
//! - [`ppo`]: the PPO loop.
//!
//! A run stopped part-way continues from its latest checkpoint ([`Placement::Resume`]): the
//! networks, optimiser, counters (and DQN's ε) come back; what checkpoints do not hold starts
//! afresh — DQN's replay buffers refill, PPO starts a new iteration and new episodes — and the
//! loop's RNG is reseeded from the seed and the checkpoint's frames, so the continuation is
//! reproducible but not the trajectory an uninterrupted run would have taken.

pub mod dqn;
pub mod ppo;

use crate::config::{Algo, Method, Resolved};
use crate::error::Result;
use crate::harness::{Placement, Progress, RunSummary};

/// Train serially as `resolved` says, writing the run directory where `placement` says (a
/// resumed run continues its own): the PPO loop for `method.algo = "ppo"`, else the DQN loop.
/// `observer` is told the progress.
pub fn run(resolved: &Resolved, placement: &Placement, observer: &mut dyn FnMut(&Progress)) -> Result<RunSummary> {
    let cfg = &resolved.config;
    if cfg.method.algo == Algo::Ppo && cfg.method.kind != Method::Random {
        ppo::run(resolved, placement, observer)
    } else {
        dqn::run(resolved, placement, observer)
    }
}
