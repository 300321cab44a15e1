//! The two ends of the normalised score: the scripted oracle and the uniform-random policy.
//!
//! Every result in orla is reported as `(R − R_random) / (R_oracle − R_random)`, so both ends are
//! measured here the same way for every instance: episodes with seeds `seed0, seed0+1, ...`.

use rand::{Rng, SeedableRng};

use crate::stats::median;
use crate::{Env, EnvError};

/// Summary statistics of a set of episode returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    /// Number of episodes.
    pub n: usize,
    /// Mean return.
    pub mean: f64,
    /// Sample standard deviation (0 for one episode).
    pub std: f64,
    /// Standard error of the mean.
    pub sem: f64,
    /// Median.
    pub median: f64,
    /// Smallest return.
    pub min: f64,
    /// Largest return.
    pub max: f64,
}

impl Stats {
    /// Statistics of `values` (all zero when empty).
    pub fn of(values: &[f64]) -> Stats {
        let n = values.len();
        let Some(median) = median(values) else {
            return Stats {
                n,
                mean: 0.0,
                std: 0.0,
                sem: 0.0,
                median: 0.0,
                min: 0.0,
                max: 0.0,
            };
        };
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = if n > 1 {
            values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64
        } else {
            0.0
        };
        Stats {
            n,
            mean,
            std: var.sqrt(),
            sem: var.sqrt() / (n as f64).sqrt(),
            median,
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

/// Which scripted policy to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Baseline {
    /// The domain's oracle (reads the gold state).
    Oracle,
    /// Uniformly random actions.
    Random,
}

/// Run one episode from `seed` with `policy`; returns the undiscounted return.
pub fn episode_return(env: &mut dyn Env, policy: Baseline, seed: u64) -> Result<f64, EnvError> {
    env.reset(seed)?;
    // The random policy's draws come from their own stream so that they do not shift the
    // environment's, and are reproducible from the same seed.
    let mut rng = rand::rngs::SmallRng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    let num_actions = env.num_actions();
    let mut total = 0.0;
    loop {
        let action = match policy {
            Baseline::Oracle => env.oracle_action().ok_or_else(|| EnvError::NoOracle {
                spec: env.spec().to_string(),
            })?,
            Baseline::Random => rng.random_range(0..num_actions),
        };
        let step = env.step(action)?;
        total += f64::from(step.reward);
        if step.done() {
            return Ok(total);
        }
    }
}

/// Returns of `episodes` episodes with seeds `seed0..seed0+episodes`.
pub fn returns(env: &mut dyn Env, policy: Baseline, episodes: usize, seed0: u64) -> Result<Vec<f64>, EnvError> {
    (0..episodes as u64)
        .map(|i| episode_return(env, policy, seed0.wrapping_add(i)))
        .collect()
}

/// The normalised score `(r − random) / (oracle − random)`; `None` when the two ends coincide.
pub fn normalised_score(r: f64, random: f64, oracle: f64) -> Option<f64> {
    let span = oracle - random;
    (span.abs() > 1e-9).then(|| (r - random) / span)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_match_hand_computed_values() {
        let s = Stats::of(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.mean, 2.5);
        assert_eq!(s.median, 2.5);
        assert!((s.std - 1.290_994_4).abs() < 1e-6);
        assert_eq!((s.min, s.max), (1.0, 4.0));
        assert_eq!(Stats::of(&[5.0]).std, 0.0);
        let u = Stats::of(&[4.0, -1.0, 9.0]);
        assert_eq!((u.median, u.min, u.max), (4.0, -1.0, 9.0));
        let empty = Stats::of(&[]);
        assert_eq!(
            (empty.n, empty.mean, empty.median, empty.min, empty.max),
            (0, 0.0, 0.0, 0.0, 0.0)
        );
    }

    #[test]
    fn normalised_score_ends() {
        assert_eq!(normalised_score(-5.0, -5.0, 15.0), Some(0.0));
        assert_eq!(normalised_score(15.0, -5.0, 15.0), Some(1.0));
        assert_eq!(normalised_score(1.0, 2.0, 2.0), None);
    }
}
