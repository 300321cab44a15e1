//! Evaluating a saved checkpoint outside its run: the greedy evaluation of `orla eval` on any
//! instances, and the Navigation goal-coverage map of `orla coverage` (paper Figure 4). Both read
//! a method-`orla` checkpoint through the extractor its run used.

use std::path::Path;

use orla_envs::{Env, EnvSpec};
use rand::{Rng, SeedableRng};

use crate::config::Method;
use crate::error::{LearnerError, Result};
use crate::eval::{ends, episode_returns, EVAL_SEED_BASE};
use crate::net::QNetwork;
use crate::records::{CheckpointMeta, EvalRecord, Split};
use crate::rundir::load_network;
use crate::setup::{checkpoint_extractor, instance};
use crate::state::StateSource;

/// Which instances `orla eval` plays.
#[derive(Debug, Clone, PartialEq)]
pub enum EvalSuite {
    /// These instances (split `eval`).
    Specs(Vec<EnvSpec>),
    /// The test suite of the checkpoint's domain (split `eval`).
    DomainTests,
    /// The train and test instances of the checkpoint's run, from its `config.toml` two folders
    /// above the checkpoint, with their splits: a run's final evaluation.
    RunInstances,
}

/// Greedy `episodes` episodes of the checkpoint at `checkpoint` on each instance of `suite`, with
/// the ends of the normalised score on the same seeds.
pub fn evaluate_checkpoint(
    checkpoint: &Path,
    suite: &EvalSuite,
    episodes: usize,
    extractor: Option<&Path>,
) -> Result<(CheckpointMeta, Vec<EvalRecord>)> {
    if episodes == 0 {
        return Err(LearnerError::Unsupported("--episodes must be at least 1".into()));
    }
    let (net, meta) = load_network(checkpoint)?;
    let targets: Vec<(EnvSpec, Split)> = match suite {
        EvalSuite::Specs(specs) => specs.iter().map(|s| (s.clone(), Split::Eval)).collect(),
        EvalSuite::DomainTests => orla_envs::Domain::from_name(&meta.domain)
            .ok_or_else(|| LearnerError::Unsupported(format!("checkpoint names an unknown domain `{}`", meta.domain)))?
            .test_suite()
            .into_iter()
            .map(|s| (s, Split::Eval))
            .collect(),
        EvalSuite::RunInstances => {
            let resolved = crate::setup::run_config(checkpoint)?;
            let train = resolved.train.iter().map(|s| (s.clone(), Split::Train));
            train
                .chain(resolved.test.iter().map(|s| (s.clone(), Split::Test)))
                .collect()
        }
    };
    let extractor = checkpoint_extractor(checkpoint, &meta, extractor)?;
    // Method `random` never learnt: its policy is uniform actions, not its untrained network's
    // greedy action, drawn from its run's seed so that seeds of a random cell are seeds.
    let mut rng = rand::rngs::SmallRng::seed_from_u64(random_policy_seed(checkpoint));
    let num_actions = net.spec().num_actions;
    let random = meta.method == Method::Random;
    let mut records = Vec::with_capacity(targets.len());
    for (spec, split) in &targets {
        let (mut env, mut source) = instance(spec, net.spec(), extractor.as_ref())?;
        let mut action_counts = vec![0u64; num_actions];
        let mut policy = |o: &crate::state::Obs| {
            let a = if random {
                rng.random_range(0..num_actions)
            } else {
                net.greedy(o)?
            };
            if let Some(c) = action_counts.get_mut(a) {
                *c += 1;
            }
            Ok(a)
        };
        let r = episode_returns(env.as_mut(), source.as_mut(), &mut policy, episodes, EVAL_SEED_BASE)?;
        let ends = ends(spec, episodes)?;
        let mut record = EvalRecord::new(meta.frames, meta.weights_version, spec, *split, &r, ends);
        record.action_counts = action_counts;
        records.push(record);
    }
    Ok((meta, records))
}

/// The seed of method `random`'s uniform actions in [`evaluate_checkpoint`]: its run's
/// `run.seed` (from the run's `config.toml`) offset by [`EVAL_SEED_BASE`], so that the actions
/// differ between seeds of a cell and from the ones the run played while training; a checkpoint
/// outside its run plays as seed 0.
fn random_policy_seed(checkpoint: &Path) -> u64 {
    let run_seed = crate::setup::run_config(checkpoint).map_or(0, |r| r.config.run.seed);
    EVAL_SEED_BASE.wrapping_add(run_seed)
}

/// Which goal cells of a Navigation grid a checkpoint's greedy policy reaches: `coverage.json`,
/// written by `orla coverage --json` and by `orla sweep` for every Navigation job.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CoverageMap {
    /// Cells per side.
    pub grid: usize,
    /// Row-major, `grid × grid`: `Some(reached)` for every goal cell, `None` where no goal is
    /// placed (the agent's start).
    pub reached: Vec<Option<bool>>,
    /// Steps taken to each reached goal.
    pub steps_to_reached: Vec<f64>,
}

impl CoverageMap {
    /// Goal cells reached.
    pub fn reached_count(&self) -> usize {
        self.reached.iter().filter(|c| **c == Some(true)).count()
    }

    /// Goal cells tried.
    pub fn goal_count(&self) -> usize {
        self.reached.iter().filter(|c| c.is_some()).count()
    }
}

/// The coverage map of the checkpoint at `checkpoint` on every goal cell of the Navigation
/// instance `base`: one greedy episode per cell from the first evaluation seed.
pub fn coverage(checkpoint: &Path, base: &EnvSpec, extractor: Option<&Path>) -> Result<(CheckpointMeta, CoverageMap)> {
    let (net, meta) = load_network(checkpoint)?;
    let extractor = checkpoint_extractor(checkpoint, &meta, extractor)?;
    let cells = orla_envs::navigation::coverage_specs(base)?;
    let grid = orla_envs::navigation::Navigation::new(base)?.grid() as usize;
    let mut map = CoverageMap {
        grid,
        reached: vec![None; grid * grid],
        steps_to_reached: Vec::new(),
    };
    for ((x, y), spec) in &cells {
        let (mut env, mut source) = instance(spec, net.spec(), extractor.as_ref())?;
        env.reset(EVAL_SEED_BASE)?;
        let (ok, steps) = reached_goal(env.as_mut(), source.as_mut(), &net)?;
        if ok {
            map.steps_to_reached.push(f64::from(steps));
        }
        map.reached[*y as usize * grid + *x as usize] = Some(ok);
    }
    Ok((meta, map))
}

/// Run one greedy episode from the current reset; whether it ended at the goal (terminated, not
/// truncated by the step limit), and after how many steps.
fn reached_goal(env: &mut dyn Env, source: &mut dyn StateSource, net: &QNetwork) -> Result<(bool, u32)> {
    let mut obs = source.reset(env);
    loop {
        let step = env.step(net.greedy(&obs)?)?;
        if step.done() {
            return Ok((step.terminated, env.steps()));
        }
        obs = source.observe(env);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;

    fn random_run(out: &Path, seed: u64) -> std::path::PathBuf {
        let text = format!(
            r#"
[run]
name = "random-{seed}"
out_dir = "{}"
seed = {seed}
[env]
domain = "column-balls"
train = ["column-balls:balls=1"]
test = ["column-balls:balls=4,columns=random"]
[method]
kind = "random"
[train]
frames = 200
eval_every = 200
eval_episodes = 1
baseline_episodes = 1
checkpoint_every = 100000
"#,
            out.display()
        );
        let resolved = TrainConfig::from_toml(&text, "random", &[]).unwrap();
        crate::serial::run(&resolved, &crate::harness::Placement::Fresh, &mut |_| {})
            .unwrap()
            .dir
    }

    /// Two seeds of a random cell are two samples: their final evaluations differ (they were the
    /// same when the policy's seed was fixed), and one seed evaluated twice is the same.
    #[test]
    fn seeds_of_method_random_play_different_actions_in_the_final_evaluation() {
        let out = std::env::temp_dir().join(format!("orla-inspect-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        let returns = |run: &Path| -> Vec<f64> {
            let (meta, records) = evaluate_checkpoint(run, &EvalSuite::RunInstances, 8, None).unwrap();
            assert_eq!(meta.method, Method::Random);
            records.iter().map(|r| r.mean).collect()
        };
        let (a, b) = (random_run(&out, 0), random_run(&out, 1));
        assert_ne!(returns(&a), returns(&b));
        assert_eq!(returns(&a), returns(&a));
        std::fs::remove_dir_all(out).ok();
    }
}
