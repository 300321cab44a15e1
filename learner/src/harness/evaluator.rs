//! The evaluation targets of a run (every train and test instance with the ends of its normalised
//! score) and the in-process evaluator of the serial loops, which plays each target's fixed-seed
//! episodes with a given policy.

use orla_envs::{Env, EnvSpec};

use crate::config::Resolved;
use crate::error::Result;
use crate::eval::{ends, episode_returns, EVAL_SEED_BASE};
use crate::net::NetSpec;
use crate::records::{Baselines, Ends, EvalRecord, Split};
use crate::setup::{instance, ExtractorHandle};
use crate::state::{Obs, StateSource};

/// One instance a run evaluates.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalTarget {
    /// The instance.
    pub spec: EnvSpec,
    /// Trained on, or tested zero-shot.
    pub split: Split,
    /// Oracle and random returns on the evaluation seeds.
    pub ends: Ends,
}

impl EvalTarget {
    /// The train instances, then the test instances, of `resolved`, with their ends measured
    /// over `train.baseline_episodes`.
    pub fn of_run(resolved: &Resolved) -> Result<Vec<Self>> {
        let episodes = resolved.config.train.baseline_episodes.max(1);
        resolved
            .train
            .iter()
            .map(|s| (s, Split::Train))
            .chain(resolved.test.iter().map(|s| (s, Split::Test)))
            .map(|(spec, split)| {
                Ok(Self {
                    spec: spec.clone(),
                    split,
                    ends: ends(spec, episodes)?,
                })
            })
            .collect()
    }

    /// The record of an evaluation of this target.
    pub fn record(&self, frames: u64, weights_version: u64, returns: &[f64]) -> EvalRecord {
        EvalRecord::new(frames, weights_version, &self.spec, self.split, returns, self.ends)
    }
}

/// `baselines.json` of `targets`.
pub fn baselines(targets: &[EvalTarget]) -> Baselines {
    targets.iter().map(|t| (t.spec.to_string(), t.ends)).collect()
}

struct Instance {
    target: EvalTarget,
    env: Box<dyn Env>,
    source: Box<dyn StateSource>,
}

/// Plays every target's evaluation episodes in this process.
pub struct Evaluator {
    instances: Vec<Instance>,
    episodes: usize,
}

impl Evaluator {
    /// An evaluator of `targets` for a network `spec` (graphs from `extractor` for method `orla`),
    /// `episodes` episodes per target.
    pub fn new(
        targets: &[EvalTarget],
        spec: &NetSpec,
        extractor: Option<&ExtractorHandle>,
        episodes: usize,
    ) -> Result<Self> {
        let instances = targets
            .iter()
            .map(|t| {
                let (env, source) = instance(&t.spec, spec, extractor)?;
                Ok(Instance {
                    target: t.clone(),
                    env,
                    source,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self { instances, episodes })
    }

    /// Evaluate `policy` (weights version `weights_version`, after `frames`) on every target, in
    /// order, on the fixed evaluation seeds.
    pub fn evaluate(
        &mut self,
        frames: u64,
        weights_version: u64,
        policy: &mut dyn FnMut(&Obs) -> Result<usize>,
    ) -> Result<Vec<EvalRecord>> {
        let mut out = Vec::with_capacity(self.instances.len());
        for inst in &mut self.instances {
            let returns = episode_returns(
                inst.env.as_mut(),
                inst.source.as_mut(),
                policy,
                self.episodes,
                EVAL_SEED_BASE,
            )?;
            out.push(inst.target.record(frames, weights_version, &returns));
        }
        Ok(out)
    }
}
