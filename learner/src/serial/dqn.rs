//! The serial DQN loop: every component in one thread, deterministic for a seed — the reference
//! the distributed runtime must match.
//!
//! - episodes are generated on the training instances in turn (episode `k` on instance
//!   `k mod n`, paper §3.3), each with the state source of the method;
//! - every transition goes through its instance's n-step accumulator into its replay buffer;
//! - each frame the [`UpdateSchedule`] asks for one update draws a batch from the buffers in
//!   round-robin order;
//! - ε falls by `eps_decay` per finished episode;
//! - every `eval_every` frames (and at the end) the greedy policy is evaluated on every train and
//!   test instance with fixed seeds, and every `checkpoint_every` frames (and at the end) a
//!   checkpoint is written ([`Recorder`]).
//!
//! Method `random` runs through the same loop without learning: uniform actions, no updates.

use std::path::Path;

use orla_envs::Env;
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};

use crate::config::{Method, Resolved};
use crate::dqn::{Dqn, UpdateStats};
use crate::error::Result;
use crate::harness::recorder::{Recorder, Trained};
use crate::harness::{Evaluator, Placement, Progress, RunSummary, UpdateSchedule};
use crate::records::{CheckpointMeta, EvalRecord, MetricsLine};
use crate::replay::{InstanceReplays, NStep, Transition};
use crate::setup::{episode_seed, instance, load_extractor};
use crate::state::{Obs, StateSource};

/// The seed of the loop's RNG (exploration and replay sampling) for a run seeded `seed`.
pub(crate) fn loop_rng(seed: u64) -> SmallRng {
    loop_rng_at(seed, 0)
}

/// The loop's RNG for a run seeded `seed` that starts at `frames` (a resumed run: the generator's
/// state at the checkpoint is not saved, so it is reseeded, reproducibly, from where it resumes).
pub(crate) fn loop_rng_at(seed: u64, frames: u64) -> SmallRng {
    SmallRng::seed_from_u64(seed ^ 0x00c0_ffee ^ frames.rotate_left(32))
}

/// Train serially with DQN (or play method `random`) as `resolved` says, writing the run
/// directory where `placement` says; a resumed run continues from its latest checkpoint (see the
/// module doc of `serial`). `observer` is told the progress after every episode and evaluation.
pub fn run(resolved: &Resolved, placement: &Placement, observer: &mut dyn FnMut(&Progress)) -> Result<RunSummary> {
    let mut state = SerialDqn::start(resolved, placement)?;
    while state.frames < resolved.config.train.frames {
        state.episode(observer)?;
    }
    let (frames, episodes) = (state.frames, state.episodes);
    state.recorder.finish(frames, episodes, &mut state.agent, observer)
}

/// The DQN agent of the loop: networks, ε, and the loop's RNG (exploration, replay sampling and
/// the random method's evaluation all draw from it, in that order of the loop).
struct Agent {
    dqn: Dqn,
    rng: SmallRng,
    eps: f64,
    learn: bool,
    num_actions: usize,
    last_stats: Option<UpdateStats>,
}

impl Agent {
    fn act(&mut self, obs: &Obs) -> Result<usize> {
        if self.learn {
            self.dqn.act(obs, self.eps, &mut self.rng)
        } else {
            Ok(self.rng.random_range(0..self.num_actions))
        }
    }
}

impl Trained for Agent {
    fn updates(&self) -> u64 {
        self.dqn.updates()
    }

    fn epsilon(&self) -> f64 {
        self.eps
    }

    fn fill_metrics(&self, line: &mut MetricsLine) {
        line.epsilon = Some(self.eps);
        if let Some(s) = self.last_stats {
            line.update = s.into();
        }
    }

    /// The greedy policy; uniform actions (from the loop's RNG) for method `random`.
    fn evaluate(&mut self, evaluator: &mut Evaluator, frames: u64) -> Result<Vec<EvalRecord>> {
        let Self {
            dqn,
            rng,
            learn,
            num_actions,
            ..
        } = self;
        let mut policy = |o: &Obs| -> Result<usize> {
            if *learn {
                dqn.greedy(o)
            } else {
                Ok(rng.random_range(0..*num_actions))
            }
        };
        evaluator.evaluate(frames, dqn.updates(), &mut policy)
    }

    fn write_checkpoint(&self, run: &Path, meta: &CheckpointMeta) -> Result<()> {
        self.dqn.write_checkpoint(run, meta).map(|_| ())
    }
}

struct TrainInstance {
    env: Box<dyn Env>,
    source: Box<dyn StateSource>,
    nstep: NStep,
}

struct SerialDqn<'a> {
    resolved: &'a Resolved,
    recorder: Recorder<'a>,
    agent: Agent,
    train: Vec<TrainInstance>,
    replays: InstanceReplays,
    ready: Vec<Transition>,
    schedule: UpdateSchedule,
    frames: u64,
    episodes: u64,
}

impl<'a> SerialDqn<'a> {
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
                    nstep: NStep::new(cfg.dqn.n_step, cfg.dqn.gamma),
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let learn = cfg.method.kind != Method::Random;
        let mut dqn = Dqn::new(spec, cfg.dqn.clone(), cfg.run.seed)?;
        let (mut frames, mut episodes, mut eps) = (0, 0, cfg.dqn.eps_start);
        if let Some(r) = recorder.resumed() {
            dqn.restore(&r.checkpoint, &r.meta)?;
            (frames, episodes, eps) = (r.meta.frames, r.meta.episodes, r.meta.epsilon);
            tracing::info!(checkpoint = %r.checkpoint.display(), frames, episodes, updates = dqn.updates(), "resumed");
        }
        let schedule = UpdateSchedule::new(&cfg.dqn, learn).resumed(frames, dqn.updates());
        Ok(Self {
            resolved,
            recorder,
            agent: Agent {
                dqn,
                rng: loop_rng_at(cfg.run.seed, frames),
                eps,
                learn,
                num_actions: spec.num_actions,
                last_stats: None,
            },
            replays: InstanceReplays::new(train.len(), cfg.dqn.buffer_size),
            train,
            ready: Vec::new(),
            schedule,
            frames,
            episodes,
        })
    }

    /// One training episode on the next instance in turn, or its first part if the frame budget
    /// runs out first (then the episode is not counted).
    fn episode(&mut self, observer: &mut dyn FnMut(&Progress)) -> Result<()> {
        let total = self.resolved.config.train.frames;
        let k = (self.episodes % self.train.len() as u64) as usize;
        let inst = &mut self.train[k];
        inst.env
            .reset(episode_seed(self.resolved.config.run.seed, self.episodes))?;
        let mut obs = inst.source.reset(inst.env.as_ref());
        let mut ep_return = 0.0;
        loop {
            let action = self.agent.act(&obs)?;
            let inst = &mut self.train[k];
            let step = inst.env.step(action)?;
            let next_obs = inst.source.observe(inst.env.as_ref());
            ep_return += f64::from(step.reward);
            self.frames += 1;
            let done = step.done();
            if self.agent.learn {
                let prev = std::mem::replace(&mut obs, next_obs);
                let t = (prev, action, step.reward);
                inst.nstep
                    .push(t, &obs, step.terminated, step.truncated, &mut self.ready);
                for t in self.ready.drain(..) {
                    self.replays.push(k, t);
                }
                self.update_if_due()?;
            } else {
                obs = next_obs;
            }
            self.recorder
                .after_frame(self.frames, self.episodes, &mut self.agent, observer)?;
            if self.frames >= total && !done {
                return Ok(());
            }
            if done {
                break;
            }
        }
        self.recorder.recent.push(k, ep_return);
        self.episodes += 1;
        let d = &self.resolved.config.dqn;
        self.agent.eps = (self.agent.eps - d.eps_decay).max(d.eps_min);
        observer(&self.recorder.progress(self.frames, self.agent.eps));
        Ok(())
    }

    fn update_if_due(&mut self) -> Result<()> {
        if !self.schedule.update_at(self.frames) {
            return Ok(());
        }
        let batch_size = self.resolved.config.dqn.batch_size;
        if let Some(i) = self.replays.next_instance(batch_size, |_| true) {
            let batch = self.replays.buffer(i).sample(batch_size, &mut self.agent.rng);
            self.agent.last_stats = Some(self.agent.dqn.update(&batch)?);
        }
        Ok(())
    }
}
