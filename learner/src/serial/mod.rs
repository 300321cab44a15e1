//! Serial mode: every component in one loop, in one thread, deterministic for a seed. The
//! reference the distributed runtime must match.
//!
//! - [`dqn`]: the DQN loop (and method `random`, which plays through it without learning).
//! - [`ppo`]: the PPO loop.

pub mod dqn;
pub mod ppo;

use crate::config::{Algo, Method, Resolved};
use crate::error::Result;
use crate::harness::{Progress, RunSummary};

/// Train serially as `resolved` says, writing the run directory: the PPO loop for
/// `method.algo = "ppo"`, else the DQN loop. `observer` is told the progress.
pub fn run(resolved: &Resolved, observer: &mut dyn FnMut(&Progress)) -> Result<RunSummary> {
    let cfg = &resolved.config;
    if cfg.method.algo == Algo::Ppo && cfg.method.kind != Method::Random {
        ppo::run(resolved, observer)
    } else {
        dqn::run(resolved, observer)
    }
}
