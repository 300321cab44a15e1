//! Greedy evaluation episodes on any instance, and the oracle and random returns beside them.
//!
//! Evaluation episodes use fixed seeds (`EVAL_SEED_BASE + i`), the same for every checkpoint and for
//! the baselines, so successive evaluations and the two ends of the normalised score are paired
//! comparisons on the same episodes.

use orla_envs::baseline::{returns, Baseline, Stats};
use orla_envs::{Env, EnvSpec};

use crate::error::Result;
use crate::records::Ends;
use crate::state::{Obs, StateSource};

/// Seed of the first evaluation episode (far from the training seeds).
pub const EVAL_SEED_BASE: u64 = 1 << 40;

/// Undiscounted returns of `episodes` episodes on `env`, acting with `policy`.
pub fn episode_returns(
    env: &mut dyn Env,
    source: &mut dyn StateSource,
    policy: &mut dyn FnMut(&Obs) -> Result<usize>,
    episodes: usize,
    seed0: u64,
) -> Result<Vec<f64>> {
    let mut out = Vec::with_capacity(episodes);
    for i in 0..episodes as u64 {
        env.reset(seed0 + i)?;
        let mut obs = source.reset(env);
        let mut total = 0.0;
        loop {
            let a = policy(&obs)?;
            let step = env.step(a)?;
            total += f64::from(step.reward);
            if step.done() {
                break;
            }
            obs = source.observe(env);
        }
        out.push(total);
    }
    Ok(out)
}

/// Measure the two ends of the normalised score for `spec` over `episodes` evaluation seeds (the
/// upper end of an external environment is its spec's `best_return`).
pub fn ends(spec: &EnvSpec, episodes: usize) -> Result<Ends> {
    let mut env = orla_envs::make(spec)?;
    // An external environment has no oracle to run: its spec declares the upper end.
    let oracle = match env.best_return() {
        Some(best) => best,
        None => Stats::of(&returns(env.as_mut(), Baseline::Oracle, episodes, EVAL_SEED_BASE)?).mean,
    };
    let r = Stats::of(&returns(env.as_mut(), Baseline::Random, episodes, EVAL_SEED_BASE)?);
    Ok(Ends { oracle, random: r.mean })
}
