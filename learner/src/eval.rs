//! Greedy evaluation on any instance, with the oracle and random returns beside it.
//!
//! Evaluation episodes use fixed seeds (`EVAL_SEED_BASE + i`), the same for every checkpoint and for
//! the baselines, so successive evaluations and the two ends of the normalised score are paired
//! comparisons on the same episodes.

use orla_envs::baseline::{normalised_score, returns, Baseline, Stats};
use orla_envs::{Env, EnvSpec};
use serde::Serialize;

use crate::error::Result;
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
        env.reset(seed0 + i);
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

/// Oracle and random returns of an instance on the evaluation seeds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Ends {
    /// Mean oracle return.
    pub oracle: f64,
    /// Mean uniform-random return.
    pub random: f64,
}

/// Measure the two ends of the normalised score for `spec` over `episodes` evaluation seeds.
pub fn ends(spec: &EnvSpec, episodes: usize) -> Result<Ends> {
    let mut env = orla_envs::make(spec)?;
    let o = Stats::of(&returns(env.as_mut(), Baseline::Oracle, episodes, EVAL_SEED_BASE)?);
    let r = Stats::of(&returns(env.as_mut(), Baseline::Random, episodes, EVAL_SEED_BASE)?);
    Ok(Ends {
        oracle: o.mean,
        random: r.mean,
    })
}

/// One evaluation of one instance: a line of `eval.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalRecord {
    /// Training frames seen when evaluated.
    pub frames: u64,
    /// The instance.
    pub env: String,
    /// `train` or `test`.
    pub split: &'static str,
    /// Episodes.
    pub episodes: usize,
    /// Mean return.
    pub mean: f64,
    /// Standard deviation of the returns.
    pub std: f64,
    /// Standard error of the mean.
    pub sem: f64,
    /// Median return.
    pub median: f64,
    /// `(mean − random) / (oracle − random)`, if the ends differ.
    pub normalised: Option<f64>,
    /// Oracle mean on the same seeds.
    pub oracle: f64,
    /// Random mean on the same seeds.
    pub random: f64,
}

impl EvalRecord {
    /// The record of `returns` on `env`.
    pub fn new(frames: u64, env: &EnvSpec, split: &'static str, returns: &[f64], ends: Ends) -> Self {
        let s = Stats::of(returns);
        Self {
            frames,
            env: env.to_string(),
            split,
            episodes: s.n,
            mean: s.mean,
            std: s.std,
            sem: s.sem,
            median: s.median,
            normalised: normalised_score(s.mean, ends.random, ends.oracle),
            oracle: ends.oracle,
            random: ends.random,
        }
    }
}
