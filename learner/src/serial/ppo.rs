//! The serial PPO loop: rollouts on the training instances in turn, GAE, the update; around it the
//! same run directory, evaluation, metrics and checkpoints as the serial DQN loop ([`Recorder`]).
//!
//! One iteration:
//!
//! 1. Rollout: each training instance in turn plays `ppo.rollout` steps with the current policy,
//!    actions drawn from `softmax(logits)` with the run's seeded RNG. An instance's episode goes
//!    on across rollouts; a new one starts (seeded like the DQN loop's, by a run-wide episode
//!    counter) only when the last one ends. The last iteration plays fewer steps, shared evenly
//!    between the instances, so that the run stops at exactly `train.frames`.
//! 2. GAE per instance, then one update over all the instances' samples ([`crate::ppo`]).
//!
//! Checkpoints hold the policy (`model.safetensors`, actor and critic) and the optimiser, no
//! target network; [`crate::rundir::load_network`] recognises a policy by its weight names.

use std::path::Path;

use orla_envs::Env;
use rand::rngs::SmallRng;

use crate::config::{Method, Resolved};
use crate::error::{LearnerError, Result};
use crate::harness::recorder::{Recorder, Trained};
use crate::harness::{Evaluator, Placement, Progress, RunSummary};
use crate::ppo::{gae, GaeStep, Ppo, Sample, UpdateStats};
use crate::records::{CheckpointMeta, EvalRecord, MetricsLine};
use crate::setup::{episode_seed, instance, load_extractor};
use crate::state::{Obs, StateSource};

use super::dqn::loop_rng_at;

/// Train PPO serially as `resolved` says (`method.algo = "ppo"`), writing the run directory.
/// `observer` is told the progress after every episode and evaluation.
pub fn run(resolved: &Resolved, placement: &Placement, observer: &mut dyn FnMut(&Progress)) -> Result<RunSummary> {
    match resolved.config.method.kind {
        Method::Random => {
            return Err(LearnerError::Unsupported(
                "method `random` does not learn: serial::run plays it whatever the algo".into(),
            ))
        }
        Method::Ggat | Method::Orla | Method::Cnn => {}
    }
    let mut state = SerialPpo::start(resolved, placement)?;
    let total = resolved.config.train.frames;
    while state.frames < total {
        let left = total - state.frames;
        let per_instance = (resolved.config.ppo.rollout as u64).min(left.div_ceil(state.train.len() as u64));
        let mut samples = Vec::new();
        for k in 0..state.train.len() {
            let steps = per_instance.min(total - state.frames);
            state.rollout(k, steps, &mut samples, observer)?;
        }
        if !samples.is_empty() {
            let a = &mut state.agent;
            a.last_stats = Some(a.ppo.update(&samples, &mut a.rng)?);
            a.iterations += 1;
        }
    }
    let (frames, episodes) = (state.frames, state.episodes);
    state.recorder.finish(frames, episodes, &mut state.agent, observer)
}

/// The PPO agent of the loop: the policy, its optimiser and the loop's RNG.
struct Agent {
    ppo: Ppo,
    rng: SmallRng,
    iterations: u64,
    last_stats: Option<UpdateStats>,
}

impl Trained for Agent {
    fn updates(&self) -> u64 {
        self.ppo.updates()
    }

    fn epsilon(&self) -> f64 {
        0.0
    }

    fn fill_metrics(&self, line: &mut MetricsLine) {
        line.iterations = Some(self.iterations);
        if let Some(s) = self.last_stats {
            line.update = s.into();
        }
    }

    fn evaluate(&mut self, evaluator: &mut Evaluator, frames: u64) -> Result<Vec<EvalRecord>> {
        let policy = self.ppo.policy();
        let mut greedy = |o: &Obs| policy.greedy(o);
        evaluator.evaluate(frames, self.ppo.updates(), &mut greedy)
    }

    fn write_checkpoint(&self, run: &Path, meta: &CheckpointMeta) -> Result<()> {
        self.ppo.write_checkpoint(run, meta).map(|_| ())
    }
}

struct TrainInstance {
    env: Box<dyn Env>,
    source: Box<dyn StateSource>,
    /// The current observation of a running training episode, `None` between episodes.
    obs: Option<Obs>,
    /// Return of the running training episode so far.
    ep_return: f64,
}

/// One rollout of one instance: the observations, actions and GAE inputs, in order.
#[derive(Default)]
struct Rollout {
    obs: Vec<Obs>,
    actions: Vec<(usize, f32)>,
    steps: Vec<GaeStep>,
}

struct SerialPpo<'a> {
    resolved: &'a Resolved,
    recorder: Recorder<'a>,
    agent: Agent,
    train: Vec<TrainInstance>,
    frames: u64,
    /// Episodes finished.
    episodes: u64,
    episodes_started: u64,
}

impl<'a> SerialPpo<'a> {
    fn start(resolved: &'a Resolved, placement: &Placement) -> Result<Self> {
        let cfg = &resolved.config;
        let extractor = load_extractor(resolved)?;
        let recorder = Recorder::open(resolved, extractor.as_ref(), placement)?;
        let spec = recorder.start().spec;
        let train = resolved
            .train
            .iter()
            .map(|s| {
                let (env, source) = instance(s, &spec, extractor.as_ref())?;
                Ok(TrainInstance {
                    env,
                    source,
                    obs: None,
                    ep_return: 0.0,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let mut ppo = Ppo::new(spec, cfg.ppo.clone(), cfg.run.seed)?;
        let (mut frames, mut episodes) = (0, 0);
        if let Some(r) = recorder.resumed() {
            // The checkpoint may fall inside an iteration: its rollouts are not saved, so the
            // resumed run starts a new iteration and new episodes from the checkpoint's policy.
            ppo.restore(&r.checkpoint, &r.meta)?;
            (frames, episodes) = (r.meta.frames, r.meta.episodes);
            tracing::info!(checkpoint = %r.checkpoint.display(), frames, episodes, updates = ppo.updates(), "resumed");
        }
        Ok(Self {
            resolved,
            recorder,
            agent: Agent {
                ppo,
                rng: loop_rng_at(cfg.run.seed, frames),
                // Iterations are not checkpointed; a resumed run counts its own.
                iterations: 0,
                last_stats: None,
            },
            train,
            frames,
            episodes,
            episodes_started: episodes,
        })
    }

    /// Play `steps` steps on instance `k` and append their samples (with GAE advantages).
    fn rollout(
        &mut self,
        k: usize,
        steps: u64,
        samples: &mut Vec<Sample>,
        observer: &mut dyn FnMut(&Progress),
    ) -> Result<()> {
        let mut r = Rollout::default();
        for _ in 0..steps {
            self.step(k, &mut r, observer)?;
            self.recorder
                .after_frame(self.frames, self.episodes, &mut self.agent, observer)?;
        }
        // Mid-episode steps bootstrap from the next step's value, the last from the state reached.
        for t in 0..r.steps.len() {
            if !r.steps[t].episode_end {
                r.steps[t].next_value = match r.steps.get(t + 1) {
                    Some(next) => next.value,
                    None => match &self.train[k].obs {
                        Some(o) => self.agent.ppo.policy().logits_and_value(o)?.1,
                        None => 0.0,
                    },
                };
            }
        }
        let p = &self.resolved.config.ppo;
        let adv = gae(&r.steps, p.gamma, p.gae_lambda);
        for (((obs, (action, log_prob)), s), a) in r.obs.into_iter().zip(r.actions).zip(&r.steps).zip(adv) {
            samples.push(Sample {
                obs,
                action,
                log_prob,
                advantage: a,
                ret: a + s.value,
            });
        }
        Ok(())
    }

    /// One step of instance `k`'s episode (starting one if none runs).
    fn step(&mut self, k: usize, r: &mut Rollout, observer: &mut dyn FnMut(&Progress)) -> Result<()> {
        let seed = self.resolved.config.run.seed;
        let inst = &mut self.train[k];
        let obs = match inst.obs.take() {
            Some(o) => o,
            None => {
                inst.env.reset(episode_seed(seed, self.episodes_started))?;
                self.episodes_started += 1;
                inst.ep_return = 0.0;
                inst.source.reset(inst.env.as_ref())
            }
        };
        let ppo = &self.agent.ppo;
        let (action, log_prob, value) = ppo.act(&obs, &mut self.agent.rng)?;
        let step = inst.env.step(action)?;
        self.frames += 1;
        inst.ep_return += f64::from(step.reward);
        let done = step.done();
        let next_obs = inst.source.observe(inst.env.as_ref());
        let next_value = if step.terminated {
            0.0
        } else if done {
            ppo.policy().logits_and_value(&next_obs)?.1 // truncated: bootstrap
        } else {
            f32::NAN // filled in by `rollout` from the next step's value
        };
        if !done {
            inst.obs = Some(next_obs);
        }
        r.obs.push(obs);
        r.actions.push((action, log_prob));
        r.steps.push(GaeStep {
            reward: step.reward,
            value,
            next_value,
            terminated: step.terminated,
            episode_end: done,
        });
        if done {
            let ep_return = inst.ep_return;
            self.recorder.recent.push(k, ep_return);
            self.episodes += 1;
            observer(&self.recorder.progress(self.frames, 0.0));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;
    use crate::net::PolicyNetwork;
    use candle_core::Device;

    fn tiny(out: &std::path::Path, name: &str, frames: u64) -> Resolved {
        let text = format!(
            r#"
[run]
name = "{name}"
out_dir = "{}"
seed = 3
[env]
domain = "column-balls"
train = ["column-balls:balls=1", "column-balls:balls=2"]
test = ["column-balls:balls=4,columns=random"]
[method]
kind = "ggat"
algo = "ppo"
[train]
frames = {frames}
eval_every = 300
eval_episodes = 1
baseline_episodes = 1
log_every = 150
checkpoint_every = 100000
[model]
hidden = 16
[ppo]
rollout = 64
minibatch = 32
epochs = 2
"#,
            out.display()
        );
        TrainConfig::from_toml(&text, "tiny", &[]).unwrap()
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("orla-ppo-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    /// Loads the run's latest checkpoint as `orla eval` does and as a [`PolicyNetwork`], checks
    /// that both act alike for `steps` steps of Column-Balls 2, and returns the checkpoint's meta.
    fn the_checkpoint_plays_as_its_policy(
        run: &std::path::Path,
        ckpt: &std::path::Path,
        steps: usize,
    ) -> CheckpointMeta {
        let (net, meta) = crate::rundir::load_network(run).unwrap();
        let policy = PolicyNetwork::new(meta.net, 0, &Device::Cpu).unwrap();
        policy
            .load_bytes(&std::fs::read(ckpt.join("model.safetensors")).unwrap())
            .unwrap();
        let mut env = orla_envs::make_str("column-balls:balls=2").unwrap();
        let mut src = crate::setup::source_for(net.spec(), env.as_ref()).unwrap();
        env.reset(5).unwrap();
        let mut obs = src.reset(env.as_ref());
        for _ in 0..steps {
            let action = policy.greedy(&obs).unwrap();
            assert_eq!(net.greedy(&obs).unwrap(), action);
            env.step(action).unwrap();
            obs = src.observe(env.as_ref());
        }
        meta
    }

    #[test]
    fn a_tiny_run_writes_metrics_eval_and_a_checkpoint_that_loads() {
        let out = scratch("run");
        let mut seen = 0;
        let summary = run(&tiny(&out, "r", 600), &Placement::Fresh, &mut |_| seen += 1).unwrap();
        assert_eq!(summary.frames, 600);
        assert!(seen > 0);
        let read = |f: &str| std::fs::read_to_string(summary.dir.join(f)).unwrap();
        let metrics: Vec<serde_json::Value> = read("metrics.jsonl")
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(metrics.len(), 4);
        let last = metrics.last().unwrap();
        assert_eq!(last["frames"], 600);
        assert!(last["updates"].as_u64().unwrap() > 0, "{last}");
        for key in [
            "losses/policy",
            "losses/value",
            "losses/entropy",
            "charts/approx_kl",
            "charts/clipfrac",
        ] {
            assert!(last[key].as_f64().unwrap().is_finite(), "{key}: {last}");
        }
        let evals: Vec<serde_json::Value> = read("eval.jsonl")
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(
            evals.len(),
            2 * 3,
            "evaluations at 300 and 600 frames of 2 train + 1 test"
        );
        assert_eq!(evals[3]["frames"], 600);
        let ckpt = summary.dir.join("checkpoints/frames-600");
        assert!(ckpt.join("model.safetensors").is_file());
        assert!(ckpt.join("optimizer.safetensors").is_file());
        assert!(!ckpt.join("target.safetensors").exists());
        let meta = the_checkpoint_plays_as_its_policy(&summary.dir, &ckpt, 1);
        assert_eq!((meta.frames, meta.method), (600, Method::Ggat));
        std::fs::remove_dir_all(out).ok();
    }

    #[test]
    fn tiny_runs_are_deterministic_and_end_on_the_frame_budget() {
        let out = scratch("det");
        // 260 frames on 2 instances, rollout 64: iterations of 128, 128, then 2 + 2 frames.
        let a = run(&tiny(&out, "a", 260), &Placement::Fresh, &mut |_| {}).unwrap();
        let b = run(&tiny(&out, "b", 260), &Placement::Fresh, &mut |_| {}).unwrap();
        assert_eq!(a.frames, 260);
        let read = |d: &std::path::Path, f: &str| std::fs::read(d.join(f)).unwrap();
        assert_eq!(read(&a.dir, "eval.jsonl"), read(&b.dir, "eval.jsonl"));
        let w = "checkpoints/frames-260/model.safetensors";
        assert_eq!(read(&a.dir, w), read(&b.dir, w), "identical weights");
        std::fs::remove_dir_all(out).ok();
    }

    #[test]
    fn a_budget_below_one_rollout_is_shared_between_the_instances_and_learns() {
        // 50 frames, 2 instances of rollout 64: one iteration of 25 + 25 steps, then the end.
        let out = scratch("short");
        let s = run(&tiny(&out, "s", 50), &Placement::Fresh, &mut |_| {}).unwrap();
        assert_eq!(s.frames, 50);
        let meta = crate::rundir::read_meta(&s.dir.join("checkpoints/frames-50")).unwrap();
        assert_eq!(meta.updates, 2 * 2, "2 epochs of 2 minibatches of 32 + 18");
        std::fs::remove_dir_all(out).ok();
    }

    #[test]
    fn cnn_ppo_trains_and_its_checkpoint_loads_as_the_same_policy() {
        let out = scratch("cnn");
        let mut r = tiny(&out, "c", 130);
        r.config.method.kind = Method::Cnn;
        let summary = run(&r, &Placement::Fresh, &mut |_| {}).unwrap();
        assert_eq!(summary.frames, 130);
        let ckpt = summary.dir.join("checkpoints/frames-130");
        let meta = crate::rundir::read_meta(&ckpt).unwrap();
        assert!(meta.updates > 0, "the CNN policy was updated");
        let meta = the_checkpoint_plays_as_its_policy(&summary.dir, &ckpt, 5);
        assert_eq!(meta.method, Method::Cnn);
        std::fs::remove_dir_all(out).ok();
    }

    #[test]
    fn a_ppo_run_resumed_from_a_checkpoint_goes_on_from_its_policy_and_counters() {
        let out = scratch("resume");
        let mut r = tiny(&out, "p", 600);
        r.config.train.checkpoint_every = 300;
        let summary = run(&r, &Placement::Fresh, &mut |_| {}).unwrap();
        // As if stopped between 300 and 600 frames: only the first checkpoint is left.
        let checkpoints = summary.dir.join("checkpoints");
        let at_300 = crate::rundir::read_meta(&checkpoints.join("frames-300")).unwrap();
        std::fs::remove_dir_all(checkpoints.join("frames-600")).unwrap();
        std::fs::write(checkpoints.join("latest"), "frames-300").unwrap();

        let resumed = run(&r, &Placement::Resume(summary.dir.clone()), &mut |_| {}).unwrap();
        assert_eq!((resumed.frames, resumed.resumed_from), (600, 300));
        let end = crate::rundir::read_meta(&checkpoints.join("frames-600")).unwrap();
        assert!(end.updates > at_300.updates, "{} then {}", at_300.updates, end.updates);
        assert!(end.episodes >= at_300.episodes);
        let frames: Vec<u64> = crate::records::read_jsonl::<MetricsLine>(&summary.dir.join("metrics.jsonl"))
            .unwrap()
            .iter()
            .map(|m| m.frames)
            .collect();
        assert!(
            frames.windows(2).all(|w| w[0] < w[1]) && frames.last() == Some(&600),
            "{frames:?}"
        );

        // A checkpoint of another network is refused, naming it.
        let mut other = r.clone();
        other.config.model.hidden += 8;
        std::fs::remove_dir_all(checkpoints.join("frames-600")).unwrap();
        std::fs::write(checkpoints.join("latest"), "frames-300").unwrap();
        let err = run(&other, &Placement::Resume(summary.dir.clone()), &mut |_| {}).unwrap_err();
        assert!(err.to_string().contains("differs from the configuration"), "{err}");
        std::fs::remove_dir_all(out).ok();
    }
}
