//! PPO (Schulman et al. 2017) with the clipped objective and GAE (Schulman et al. 2016), on the
//! training instances in turn (paper §3.3; the network of appendix A.1 "PPO network").
//!
//! The serial loop ([`run`]), one iteration:
//!
//! 1. Rollout: each training instance in turn plays `ppo.rollout` steps with the current policy,
//!    actions drawn from `softmax(logits)` with the run's seeded RNG. An instance's episode goes
//!    on across rollouts; a new one starts (seeded like the DQN loop's, by a run-wide episode
//!    counter) only when the last one ends. The last iteration plays fewer steps, shared evenly
//!    between the instances, so that the run stops at exactly `train.frames`.
//! 2. GAE(γ, λ) per instance ([`gae`]): `δ_t = r_t + γ (1 − terminated_t) V(s_{t+1}) − V(s_t)`,
//!    `A_t = δ_t + γλ (1 − end_t) A_{t+1}`. A truncated episode (the step limit) and a rollout
//!    that stops mid-episode bootstrap from the value of the state reached; a terminated episode
//!    bootstraps nothing. Returns `R_t = A_t + V(s_t)`.
//! 3. The update ([`Ppo::update`]): `epochs` passes over the whole rollout (all instances
//!    together) in shuffled minibatches of `minibatch` samples. Per minibatch:
//!    - advantages normalised to mean 0 and standard deviation 1 within the minibatch;
//!    - `ρ = π(a|s) / π_old(a|s)`, from a log-softmax and a one-hot product (no gather backward);
//!    - loss `= −mean(min(ρA, clip(ρ, 1−ε, 1+ε) A)) + vf_coef · mean((V(s) − R)²) − ent_coef · mean(H(π(·|s)))`
//!      ([`clipped_surrogate`]; the value loss is not clipped);
//!    - backward, global-norm clip at `grad_clip`, one Adam step at `lr`.
//!
//! Around it, as in [`crate::serial`]: greedy evaluation (argmax of the logits) on every train and
//! test instance every `train.eval_every` frames and at the end, a metrics line every
//! `train.log_every` frames, a checkpoint every `train.checkpoint_every` frames and at the end.
//! Checkpoints hold the policy (`model.safetensors`, actor and critic) and the optimiser, no
//! target network; [`crate::net::QNetwork::load_checkpoint`] recognises a policy by its weight
//! names and scores actions with the actor's logits, so `orla eval` and `orla coverage` read it.

use std::collections::VecDeque;
use std::time::Instant;

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{VarBuilder, VarMap};
use orla_envs::{Env, EnvSpec};
use orla_models::optim::{Adam, AdamConfig};
use orla_models::{GatConfig, GatPpo};
use rand::{Rng, SeedableRng};

use crate::config::{Method, PpoConfig, Resolved};
use crate::error::{LearnerError, Result};
use crate::eval::{ends, episode_returns, Ends, EvalRecord, EVAL_SEED_BASE};
use crate::net::{batch, NetInput, NetSpec, ObsBatch};
use crate::rundir::{write_checkpoint, CheckpointFiles, CheckpointMeta, RunDir};
use crate::serial::{episode_seed, net_spec, progress, Progress, RunSummary};
use crate::state::{Obs, StateSource};

/// The name of a weight that only a policy network has (the first actor layer): how a checkpoint
/// of a PPO policy is told from a Q-network's.
pub const POLICY_MARKER: &str = "head.actor.0.weight";

enum Body {
    Gat(GatPpo),
}

/// An actor-critic network: logits over the actions and a state value.
pub struct PolicyNetwork {
    spec: NetSpec,
    varmap: VarMap,
    body: Body,
}

impl PolicyNetwork {
    /// Build a network for `spec` with weights drawn from `seed`. Graph inputs only: pixels give
    /// [`LearnerError::Unsupported`] (`orla_models::cnn` has no actor-critic variant yet).
    pub fn new(spec: NetSpec, seed: u64, device: &Device) -> Result<Self> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let body = match spec.input {
            NetInput::Graph {
                feature_dim,
                hidden,
                heads,
                layers,
                ..
            } => {
                let cfg = GatConfig {
                    in_dim: feature_dim,
                    hidden,
                    heads,
                    layers,
                    ..GatConfig::default()
                };
                Body::Gat(GatPpo::new(&cfg, spec.num_actions, vb)?)
            }
            NetInput::Pixels { .. } => return Err(cnn_unsupported()),
        };
        orla_models::init::reseed(&varmap, seed)?;
        Ok(Self { spec, varmap, body })
    }

    /// What the network reads and scores.
    pub fn spec(&self) -> &NetSpec {
        &self.spec
    }

    /// The variables (names are the safetensors names).
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// `(logits (B, A), value (B,))`.
    pub fn forward(&self, batch: &ObsBatch) -> Result<(Tensor, Tensor)> {
        match (&self.body, batch) {
            (Body::Gat(m), ObsBatch::Graph { x, mask }) => Ok(m.forward(x, mask)?),
            _ => Err(LearnerError::Unsupported(
                "the graph policy network was given pixels".into(),
            )),
        }
    }

    /// Logits and value of one observation.
    pub fn logits_and_value(&self, obs: &Obs) -> Result<(Vec<f32>, f32)> {
        let (logits, value) = self.forward(&batch(&[obs], &Device::Cpu)?)?;
        Ok((
            logits.squeeze(0)?.to_vec1::<f32>()?,
            value.squeeze(0)?.to_scalar::<f32>()?,
        ))
    }

    /// The most probable action (the first on ties): the greedy policy of evaluation.
    pub fn greedy(&self, obs: &Obs) -> Result<usize> {
        Ok(crate::dqn::argmax(&self.logits_and_value(obs)?.0))
    }

    /// The weights as safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        Ok(orla_models::io::to_safetensors(&self.varmap)?)
    }

    /// Load weights from safetensors bytes (every name and shape must match).
    pub fn load_bytes(&self, bytes: &[u8]) -> Result<()> {
        Ok(orla_models::io::load_safetensors(&self.varmap, bytes)?)
    }
}

fn cnn_unsupported() -> LearnerError {
    LearnerError::Unsupported(
        "cnn with ppo is not in this build yet: orla_models::cnn has no actor-critic network; \
         use method.kind = \"ggat\" with algo = \"ppo\", or algo = \"dqn\" with cnn"
            .into(),
    )
}

/// Whether safetensors `bytes` hold a policy network's weights (they contain [`POLICY_MARKER`]).
pub fn is_policy_weights(bytes: &[u8]) -> Result<bool> {
    let tensors = candle_core::safetensors::load_buffer(bytes, &Device::Cpu)?;
    Ok(tensors.contains_key(POLICY_MARKER))
}

/// One step of one instance's rollout, as GAE reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaeStep {
    /// `r_t`.
    pub reward: f32,
    /// `V(s_t)`.
    pub value: f32,
    /// `V(s_{t+1})` of the state the step reached (ignored when `terminated`).
    pub next_value: f32,
    /// The episode ended by the domain's rules: nothing to bootstrap.
    pub terminated: bool,
    /// The episode ended after this step (terminated or truncated): the advantage does not run
    /// on into the next episode.
    pub episode_end: bool,
}

/// GAE(γ, λ) advantages of one instance's consecutive steps, oldest first (see the module doc).
/// The last step is always cut there: its advantage is its one-step `δ` plus nothing.
pub fn gae(steps: &[GaeStep], gamma: f64, lambda: f64) -> Vec<f32> {
    let mut adv = vec![0f32; steps.len()];
    let mut carry = 0f64; // A_{t+1}, zero past an episode's end or the rollout's
    for (t, s) in steps.iter().enumerate().rev() {
        let bootstrap = if s.terminated { 0.0 } else { f64::from(s.next_value) };
        let delta = f64::from(s.reward) + gamma * bootstrap - f64::from(s.value);
        if s.episode_end {
            carry = 0.0;
        }
        carry = delta + gamma * lambda * carry;
        adv[t] = carry as f32;
    }
    adv
}

/// The clipped surrogate loss `−mean(min(ρA, clip(ρ, 1−ε, 1+ε) A))` of ratios `ρ` (B,) and
/// advantages `A` (B,), with `ε = clip`. Its gradient is `−A/B` where the unclipped term is the
/// smaller, zero where the clipped one is.
pub fn clipped_surrogate(ratio: &Tensor, advantages: &Tensor, clip: f64) -> Result<Tensor> {
    let unclipped = (ratio * advantages)?;
    let clipped = (ratio.clamp(1.0 - clip, 1.0 + clip)? * advantages)?;
    Ok(unclipped.minimum(&clipped)?.mean_all()?.neg()?)
}

/// Log-softmax over the last axis, the max shift held constant (exact gradient, fewer nodes).
fn log_softmax(logits: &Tensor) -> Result<Tensor> {
    let shifted = logits.broadcast_sub(&logits.max_keepdim(D::Minus1)?.detach())?;
    let log_sum = shifted.exp()?.sum_keepdim(D::Minus1)?.log()?;
    Ok(shifted.broadcast_sub(&log_sum)?)
}

/// One training sample of a rollout, with what the update needs.
#[derive(Debug, Clone)]
pub struct Sample {
    /// `s_t`.
    pub obs: Obs,
    /// `a_t`.
    pub action: usize,
    /// `log π_old(a_t | s_t)` when the action was drawn.
    pub log_prob: f32,
    /// GAE advantage `A_t`.
    pub advantage: f32,
    /// Value target `R_t = A_t + V_old(s_t)`.
    pub ret: f32,
}

/// What one update (all epochs over one rollout) measured: means over its minibatches.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateStats {
    /// Clipped surrogate loss.
    pub policy_loss: f32,
    /// Mean squared error of the value.
    pub value_loss: f32,
    /// Mean entropy of the policy.
    pub entropy: f32,
    /// Estimated KL(π_old ‖ π): `mean((ρ − 1) − log ρ)`.
    pub approx_kl: f32,
    /// Share of samples whose ratio lies outside `[1 − ε, 1 + ε]`.
    pub clipfrac: f32,
    /// Gradient norm before clipping.
    pub grad_norm: f32,
}

/// The policy network, its optimiser and the update counter.
pub struct Ppo {
    cfg: PpoConfig,
    policy: PolicyNetwork,
    adam: Adam,
    updates: u64,
    device: Device,
}

impl Ppo {
    /// A fresh policy for `spec`, weights from `seed`.
    pub fn new(spec: NetSpec, cfg: PpoConfig, seed: u64) -> Result<Self> {
        let device = Device::Cpu;
        let policy = PolicyNetwork::new(spec, seed, &device)?;
        let adam = Adam::new(
            orla_models::init::sorted_vars(policy.varmap()),
            AdamConfig {
                lr: cfg.lr,
                ..AdamConfig::default()
            },
        );
        Ok(Self {
            cfg,
            policy,
            adam,
            updates: 0,
            device,
        })
    }

    /// The policy network.
    pub fn policy(&self) -> &PolicyNetwork {
        &self.policy
    }

    /// The optimiser (for checkpoints).
    pub fn adam(&self) -> &Adam {
        &self.adam
    }

    /// The optimiser, mutably (to restore a checkpoint).
    pub fn adam_mut(&mut self) -> &mut Adam {
        &mut self.adam
    }

    /// Optimiser steps (minibatches) done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Restore the update counter (from a checkpoint).
    pub fn set_updates(&mut self, n: u64) {
        self.updates = n;
    }

    /// Draw an action from `softmax(logits)`: `(action, log π(action | obs), V(obs))`.
    pub fn act(&self, obs: &Obs, rng: &mut impl Rng) -> Result<(usize, f32, f32)> {
        let (logits, value) = self.policy.logits_and_value(obs)?;
        let (action, log_prob) = sample(&logits, rng);
        Ok((action, log_prob, value))
    }

    /// `epochs` passes over `samples` in minibatches shuffled with `rng` (see the module doc).
    pub fn update(&mut self, samples: &[Sample], rng: &mut impl Rng) -> Result<UpdateStats> {
        let n = samples.len();
        if n == 0 {
            return Err(LearnerError::Unsupported("PPO update on an empty rollout".into()));
        }
        let size = self.cfg.minibatch.min(n);
        let mut order: Vec<usize> = (0..n).collect();
        let mut sum = [0f64; 6];
        let mut count = 0usize;
        for _ in 0..self.cfg.epochs {
            shuffle(&mut order, rng);
            for chunk in order.chunks(size) {
                let minibatch: Vec<&Sample> = chunk.iter().map(|&i| &samples[i]).collect();
                let s = self.minibatch_step(&minibatch)?;
                for (acc, v) in sum.iter_mut().zip([
                    s.policy_loss,
                    s.value_loss,
                    s.entropy,
                    s.approx_kl,
                    s.clipfrac,
                    s.grad_norm,
                ]) {
                    *acc += f64::from(v);
                }
                count += 1;
            }
        }
        let mean = |i: usize| (sum[i] / count as f64) as f32;
        Ok(UpdateStats {
            policy_loss: mean(0),
            value_loss: mean(1),
            entropy: mean(2),
            approx_kl: mean(3),
            clipfrac: mean(4),
            grad_norm: mean(5),
        })
    }

    /// One optimiser step on one minibatch.
    fn minibatch_step(&mut self, samples: &[&Sample]) -> Result<UpdateStats> {
        let dev = &self.device;
        let b = samples.len();
        let num_actions = self.policy.spec().num_actions;

        // Advantages normalised within the minibatch (not for a single sample: no spread).
        let adv: Vec<f32> = samples.iter().map(|s| s.advantage).collect();
        let adv = if b > 1 {
            let mean = adv.iter().map(|&a| f64::from(a)).sum::<f64>() / b as f64;
            let var = adv.iter().map(|&a| (f64::from(a) - mean).powi(2)).sum::<f64>() / (b - 1) as f64;
            let scale = 1.0 / (var.sqrt() + 1e-8);
            adv.iter().map(|&a| ((f64::from(a) - mean) * scale) as f32).collect()
        } else {
            adv
        };
        let adv = Tensor::from_vec(adv, b, dev)?;
        let old_log_prob = Tensor::from_iter(samples.iter().map(|s| s.log_prob), dev)?;
        let ret = Tensor::from_iter(samples.iter().map(|s| s.ret), dev)?;
        let mut one_hot = vec![0f32; b * num_actions];
        for (i, s) in samples.iter().enumerate() {
            one_hot[i * num_actions + s.action] = 1.0;
        }
        let one_hot = Tensor::from_vec(one_hot, (b, num_actions), dev)?;

        // The policy and value now.
        let obs: Vec<&Obs> = samples.iter().map(|s| &s.obs).collect();
        let (logits, value) = self.policy.forward(&batch(&obs, dev)?)?;
        let log_p = log_softmax(&logits)?; // (B, A)
        let log_prob = (&log_p * &one_hot)?.sum(D::Minus1)?; // (B,)
        let log_ratio = (log_prob - old_log_prob)?;
        let ratio = log_ratio.exp()?;

        // The three losses.
        let policy_loss = clipped_surrogate(&ratio, &adv, self.cfg.clip)?;
        let value_loss = (value - ret)?.sqr()?.mean_all()?;
        let entropy = (log_p.exp()? * &log_p)?.sum(D::Minus1)?.mean_all()?.neg()?;
        let loss =
            ((&policy_loss + value_loss.affine(self.cfg.vf_coef, 0.0)?)? - entropy.affine(self.cfg.ent_coef, 0.0)?)?;

        // Backward, clip, Adam.
        let grads = loss.backward()?;
        let grad_norm = if self.cfg.grad_clip > 0.0 {
            self.adam.step_clipped(&grads, self.cfg.grad_clip)?
        } else {
            self.adam.step(&grads)?;
            0.0
        };
        self.updates += 1;

        let log_ratio: Vec<f32> = log_ratio.to_vec1()?;
        let approx_kl = log_ratio
            .iter()
            .map(|&l| f64::from(l).exp_m1() - f64::from(l))
            .sum::<f64>()
            / b as f64;
        let clipped = log_ratio
            .iter()
            .filter(|&&l| (f64::from(l).exp() - 1.0).abs() > self.cfg.clip)
            .count();
        Ok(UpdateStats {
            policy_loss: policy_loss.to_scalar()?,
            value_loss: value_loss.to_scalar()?,
            entropy: entropy.to_scalar()?,
            approx_kl: approx_kl as f32,
            clipfrac: clipped as f32 / b as f32,
            grad_norm: grad_norm as f32,
        })
    }
}

/// Draw an action from `softmax(logits)` with one uniform draw of `rng` (inverse CDF, in f64):
/// `(action, log π(action))`.
pub fn sample(logits: &[f32], rng: &mut impl Rng) -> (usize, f32) {
    let max = logits.iter().fold(f64::NEG_INFINITY, |m, &l| m.max(f64::from(l)));
    let weights: Vec<f64> = logits.iter().map(|&l| (f64::from(l) - max).exp()).collect();
    let total: f64 = weights.iter().sum();
    let mut u = rng.random::<f64>() * total;
    let mut action = weights.len() - 1;
    for (a, w) in weights.iter().enumerate() {
        if u < *w {
            action = a;
            break;
        }
        u -= w;
    }
    let log_prob = f64::from(logits[action]) - max - total.ln();
    (action, log_prob as f32)
}

/// Fisher–Yates with `rng` (independent of `rand`'s `seq` helpers, so the order is ours to keep).
fn shuffle(v: &mut [usize], rng: &mut impl Rng) {
    for i in (1..v.len()).rev() {
        v.swap(i, rng.random_range(0..=i));
    }
}

struct Instance {
    spec: EnvSpec,
    split: &'static str,
    env: Box<dyn Env>,
    source: Box<dyn StateSource>,
    ends: Ends,
    /// The current observation of a running training episode, `None` between episodes.
    obs: Option<Obs>,
    /// Return of the running training episode so far.
    ep_return: f64,
}

/// Train PPO serially as `resolved` says (`method.algo = "ppo"`), writing the run directory like
/// [`crate::serial::run`]. `observer` is told the progress after every episode and evaluation.
pub fn run(resolved: &Resolved, observer: &mut dyn FnMut(&Progress)) -> Result<RunSummary> {
    let cfg = &resolved.config;
    let p = &cfg.ppo;
    match cfg.method.kind {
        Method::Cnn => return Err(cnn_unsupported()),
        Method::Random => {
            return Err(LearnerError::Unsupported(
                "method `random` does not learn: serial::run plays it whatever the algo".into(),
            ))
        }
        Method::Ggat | Method::Orla => {}
    }
    let started = Instant::now();
    let first = orla_envs::make(&resolved.train[0])?;
    let spec = net_spec(resolved, first.as_ref())?;
    let mut dir = RunDir::create(&cfg.run.out_dir, &cfg.run.name)?;
    dir.write("config.toml", cfg.to_toml().as_bytes())?;
    tracing::info!(dir = %dir.path().display(), method = ?cfg.method.kind, "serial PPO run");

    let extractor = crate::serial::load_extractor(resolved)?;
    let make_instance = |s: &EnvSpec, split: &'static str| -> Result<Instance> {
        let env = orla_envs::make(s)?;
        let source = crate::serial::source_with(&spec, env.as_ref(), extractor.as_ref())?;
        Ok(Instance {
            spec: s.clone(),
            split,
            env,
            source,
            ends: ends(s, cfg.train.baseline_episodes.max(1))?,
            obs: None,
            ep_return: 0.0,
        })
    };
    let mut train: Vec<Instance> = resolved
        .train
        .iter()
        .map(|s| make_instance(s, "train"))
        .collect::<Result<_>>()?;
    let train_names: Vec<String> = resolved.train.iter().map(ToString::to_string).collect();
    let mut evals: Vec<Instance> = resolved
        .train
        .iter()
        .map(|s| make_instance(s, "train"))
        .chain(resolved.test.iter().map(|s| make_instance(s, "test")))
        .collect::<Result<_>>()?;
    let baselines: serde_json::Map<String, serde_json::Value> = evals
        .iter()
        .map(|i| (i.spec.to_string(), serde_json::json!(i.ends)))
        .collect();
    dir.write(
        "baselines.json",
        serde_json::to_string_pretty(&baselines).unwrap_or_default().as_bytes(),
    )?;

    let mut ppo = Ppo::new(spec, p.clone(), cfg.run.seed)?;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(cfg.run.seed ^ 0x00c0_ffee);

    let mut frames: u64 = 0;
    let mut episodes: u64 = 0; // finished
    let mut episodes_started: u64 = 0;
    let mut iterations: u64 = 0;
    let mut recent: Vec<VecDeque<f64>> = vec![VecDeque::new(); train.len()];
    let mut last_stats: Option<UpdateStats> = None;
    let mut last_eval: Vec<EvalRecord> = Vec::new();
    let mut next_log = cfg.train.log_every;
    let mut next_eval = cfg.train.eval_every;
    let mut next_ckpt = cfg.train.checkpoint_every;
    let mut log_clock = (Instant::now(), 0u64);

    let evaluate = |policy: &PolicyNetwork, evals: &mut [Instance], frames: u64| -> Result<Vec<EvalRecord>> {
        let mut out = Vec::new();
        for inst in evals.iter_mut() {
            let mut greedy = |o: &Obs| policy.greedy(o);
            let r = episode_returns(
                inst.env.as_mut(),
                inst.source.as_mut(),
                &mut greedy,
                cfg.train.eval_episodes,
                EVAL_SEED_BASE,
            )?;
            out.push(EvalRecord::new(frames, &inst.spec, inst.split, &r, inst.ends));
        }
        Ok(out)
    };
    let checkpoint = |ppo: &Ppo, frames: u64, episodes: u64, path: &std::path::Path| -> Result<()> {
        let meta = CheckpointMeta {
            net: spec,
            method: format!("{:?}", cfg.method.kind).to_lowercase(),
            domain: resolved.domain.name().to_string(),
            frames,
            episodes,
            updates: ppo.updates(),
            epsilon: 0.0,
            weights_version: 0,
        };
        let model = ppo.policy().to_bytes()?;
        let optimizer = ppo.adam().state_to_safetensors()?;
        write_checkpoint(
            path,
            &meta,
            CheckpointFiles {
                model: &model,
                target: &[],
                optimizer: &optimizer,
            },
        )?;
        Ok(())
    };

    while frames < cfg.train.frames {
        // 1. Rollout: each instance in turn; the last iteration shares what is left evenly.
        let left = cfg.train.frames - frames;
        let per_instance = (p.rollout as u64).min(left.div_ceil(train.len() as u64));
        let mut samples: Vec<Sample> = Vec::new();
        for (k, inst) in train.iter_mut().enumerate() {
            let steps = per_instance.min(cfg.train.frames - frames);
            let mut obs_seq: Vec<Obs> = Vec::with_capacity(steps as usize);
            let mut acts: Vec<(usize, f32)> = Vec::with_capacity(steps as usize);
            let mut seq: Vec<GaeStep> = Vec::with_capacity(steps as usize);
            for _ in 0..steps {
                let obs = match inst.obs.take() {
                    Some(o) => o,
                    None => {
                        inst.env.reset(episode_seed(cfg.run.seed, episodes_started));
                        episodes_started += 1;
                        inst.ep_return = 0.0;
                        inst.source.reset(inst.env.as_ref())
                    }
                };
                let (action, log_prob, value) = ppo.act(&obs, &mut rng)?;
                let step = inst.env.step(action)?;
                frames += 1;
                inst.ep_return += f64::from(step.reward);
                let done = step.done();
                let next_obs = inst.source.observe(inst.env.as_ref());
                let next_value = if step.terminated {
                    0.0
                } else if done {
                    ppo.policy().logits_and_value(&next_obs)?.1 // truncated: bootstrap
                } else {
                    f32::NAN // filled below from the next step's value
                };
                if !done {
                    inst.obs = Some(next_obs);
                }
                obs_seq.push(obs);
                acts.push((action, log_prob));
                seq.push(GaeStep {
                    reward: step.reward,
                    value,
                    next_value,
                    terminated: step.terminated,
                    episode_end: done,
                });
                if done {
                    let r = &mut recent[k];
                    r.push_back(inst.ep_return);
                    if r.len() > 10 {
                        r.pop_front();
                    }
                    episodes += 1;
                    observer(&progress(
                        frames,
                        cfg.train.frames,
                        0.0,
                        &train_names,
                        &recent,
                        &last_eval,
                    ));
                }

                if frames >= next_log {
                    next_log += cfg.train.log_every;
                    let (t0, f0) = log_clock;
                    let fps = (frames - f0) as f64 / t0.elapsed().as_secs_f64().max(1e-9);
                    log_clock = (Instant::now(), frames);
                    let mut line = serde_json::json!({
                        "frames": frames, "episodes": episodes, "updates": ppo.updates(),
                        "iterations": iterations, "charts/fps": fps,
                    });
                    if let Some(s) = last_stats {
                        line["losses/policy"] = s.policy_loss.into();
                        line["losses/value"] = s.value_loss.into();
                        line["losses/entropy"] = s.entropy.into();
                        line["charts/approx_kl"] = s.approx_kl.into();
                        line["charts/clipfrac"] = s.clipfrac.into();
                        line["charts/grad_norm"] = s.grad_norm.into();
                    }
                    for (i, r) in recent.iter().enumerate() {
                        if !r.is_empty() {
                            line[format!("charts/return/{}", train_names[i])] =
                                (r.iter().sum::<f64>() / r.len() as f64).into();
                        }
                    }
                    dir.metrics(&line)?;
                }
                if frames >= next_eval {
                    next_eval += cfg.train.eval_every;
                    last_eval = evaluate(ppo.policy(), &mut evals, frames)?;
                    for r in &last_eval {
                        dir.eval(r)?;
                    }
                    observer(&progress(
                        frames,
                        cfg.train.frames,
                        0.0,
                        &train_names,
                        &recent,
                        &last_eval,
                    ));
                }
                if frames >= next_ckpt {
                    next_ckpt += cfg.train.checkpoint_every;
                    checkpoint(&ppo, frames, episodes, dir.path())?;
                }
            }
            // Mid-episode steps bootstrap from the next step's value, the last from the state reached.
            for t in 0..seq.len() {
                if !seq[t].episode_end {
                    seq[t].next_value = match seq.get(t + 1) {
                        Some(next) => next.value,
                        None => match &inst.obs {
                            Some(o) => ppo.policy().logits_and_value(o)?.1,
                            None => 0.0,
                        },
                    };
                }
            }

            // 2. GAE on this instance's steps.
            let adv = gae(&seq, p.gamma, p.gae_lambda);
            for (((obs, (action, log_prob)), s), a) in obs_seq.into_iter().zip(acts).zip(&seq).zip(adv) {
                samples.push(Sample {
                    obs,
                    action,
                    log_prob,
                    advantage: a,
                    ret: a + s.value,
                });
            }
        }

        // 3. The update.
        if !samples.is_empty() {
            last_stats = Some(ppo.update(&samples, &mut rng)?);
            iterations += 1;
        }
    }

    if last_eval.first().map(|r| r.frames) != Some(frames) {
        last_eval = evaluate(ppo.policy(), &mut evals, frames)?;
        for r in &last_eval {
            dir.eval(r)?;
        }
    }
    checkpoint(&ppo, frames, episodes, dir.path())?;
    observer(&progress(
        frames,
        cfg.train.frames,
        0.0,
        &train_names,
        &recent,
        &last_eval,
    ));
    Ok(RunSummary {
        dir: dir.path().to_path_buf(),
        final_eval: last_eval,
        frames,
        resumed_from: 0,
        seconds: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;
    use candle_core::Var;

    fn step(reward: f32, value: f32, next_value: f32, terminated: bool, episode_end: bool) -> GaeStep {
        GaeStep {
            reward,
            value,
            next_value,
            terminated,
            episode_end,
        }
    }

    #[test]
    fn gae_matches_a_hand_computation_with_a_termination_and_a_truncation() {
        // γ = 0.5, λ = 0.5 (γλ = 0.25). Steps 0-1 end in a termination, 2-3 in a truncation whose
        // final state is worth 8, step 4 is cut by the rollout's end with the state reached worth 4.
        let steps = [
            step(1.0, 2.0, 3.0, false, false),  // δ0 = 1 + 0.5·3 − 2 = 0.5
            step(2.0, 3.0, 99.0, true, true),   // δ1 = 2 − 3 = −1 (no bootstrap)
            step(0.0, 1.0, 2.0, false, false),  // δ2 = 0 + 0.5·2 − 1 = 0
            step(1.0, 2.0, 8.0, false, true),   // δ3 = 1 + 0.5·8 − 2 = 3 (truncated: bootstrap)
            step(-1.0, 0.5, 4.0, false, false), // δ4 = −1 + 0.5·4 − 0.5 = 0.5
        ];
        let adv = gae(&steps, 0.5, 0.5);
        // A4 = 0.5; A3 = 3 (cut); A2 = 0 + 0.25·3 = 0.75; A1 = −1 (cut); A0 = 0.5 + 0.25·(−1) = 0.25.
        assert_eq!(adv, vec![0.25, -1.0, 0.75, 3.0, 0.5]);
        // λ = 1, γ = 1: Monte-Carlo returns minus values within each episode.
        let adv = gae(&steps, 1.0, 1.0);
        // δ = [2, -1, 1, 7, 2.5]; A1 = −1, A0 = 2 − 1; A3 = 7, A2 = 1 + 7; A4 = 2.5.
        assert_eq!(adv, vec![1.0, -1.0, 8.0, 7.0, 2.5]);
    }

    #[test]
    fn clipped_surrogate_matches_a_hand_computation_and_its_gradient() {
        let dev = Device::Cpu;
        let ratio = Var::from_slice(&[0.5f32, 1.0, 1.5, 1.5, 0.5], 5, &dev).unwrap();
        let adv = Tensor::from_slice(&[1f32, 1.0, 1.0, -1.0, -1.0], 5, &dev).unwrap();
        let loss = clipped_surrogate(ratio.as_tensor(), &adv, 0.2).unwrap();
        // min(ρA, clip(ρ)A) = [0.5, 1, 1.2, −1.5, −0.8]: mean 0.08.
        let l = loss.to_scalar::<f32>().unwrap();
        assert!((l + 0.08).abs() < 1e-6, "{l}");
        // d/dρ: −A/5 where the unclipped term is the minimum (samples 0, 1, 3), 0 where clipped.
        let g: Vec<f32> = loss
            .backward()
            .unwrap()
            .get(ratio.as_tensor())
            .unwrap()
            .to_vec1()
            .unwrap();
        let want = [-0.2f32, -0.2, 0.0, 0.2, 0.0];
        for (a, b) in g.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{g:?} vs {want:?}");
        }
    }

    #[test]
    fn log_softmax_and_sampling_agree_with_the_probabilities() {
        let logits = [1f32, 2.0, 3.0];
        let z = (1f64.exp() + 2f64.exp() + 3f64.exp()).ln();
        let t = Tensor::from_slice(&logits, (1, 3), &Device::Cpu).unwrap();
        let lp: Vec<f32> = log_softmax(&t).unwrap().squeeze(0).unwrap().to_vec1().unwrap();
        for (i, v) in lp.iter().enumerate() {
            assert!((f64::from(*v) - (f64::from(logits[i]) - z)).abs() < 1e-6);
        }
        let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
        let mut counts = [0usize; 3];
        for _ in 0..20_000 {
            let (a, log_prob) = sample(&logits, &mut rng);
            assert!((log_prob - lp[a]).abs() < 1e-6);
            counts[a] += 1;
        }
        for (c, l) in counts.iter().zip(&lp) {
            let want = f64::from(*l).exp();
            assert!((*c as f64 / 20_000.0 - want).abs() < 0.015, "{counts:?}");
        }
    }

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

    #[test]
    fn a_tiny_run_writes_metrics_eval_and_a_checkpoint_that_loads() {
        let out = scratch("run");
        let mut seen = 0;
        let summary = run(&tiny(&out, "r", 600), &mut |_| seen += 1).unwrap();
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
        let (net, meta) = crate::net::QNetwork::load_checkpoint(&summary.dir).unwrap();
        assert_eq!((meta.frames, meta.method.as_str()), (600, "ggat"));
        let policy = PolicyNetwork::new(meta.net, 0, &Device::Cpu).unwrap();
        policy
            .load_bytes(&std::fs::read(ckpt.join("model.safetensors")).unwrap())
            .unwrap();
        let mut env = orla_envs::make_str("column-balls:balls=2").unwrap();
        let mut src = crate::serial::source_for(net.spec(), env.as_ref()).unwrap();
        env.reset(5);
        let obs = src.reset(env.as_ref());
        assert_eq!(net.greedy(&obs).unwrap(), policy.greedy(&obs).unwrap());
        std::fs::remove_dir_all(out).ok();
    }

    #[test]
    fn tiny_runs_are_deterministic_and_end_on_the_frame_budget() {
        let out = scratch("det");
        // 260 frames on 2 instances, rollout 64: iterations of 128, 128, then 2 + 2 frames.
        let a = run(&tiny(&out, "a", 260), &mut |_| {}).unwrap();
        let b = run(&tiny(&out, "b", 260), &mut |_| {}).unwrap();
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
        let s = run(&tiny(&out, "s", 50), &mut |_| {}).unwrap();
        assert_eq!(s.frames, 50);
        let meta = crate::rundir::read_meta(&s.dir.join("checkpoints/frames-50")).unwrap();
        assert_eq!(meta.updates, 2 * 2, "2 epochs of 2 minibatches of 32 + 18");
        std::fs::remove_dir_all(out).ok();
    }

    #[test]
    fn an_update_makes_the_advantaged_action_likelier() {
        let r = tiny(&scratch("unused"), "u", 100);
        let env = orla_envs::make_str("column-balls:balls=2").unwrap();
        let spec = net_spec(&r, env.as_ref()).unwrap();
        let cfg = PpoConfig {
            lr: 1e-2,
            minibatch: 4,
            ..PpoConfig::default()
        };
        let mut ppo = Ppo::new(spec, cfg, 1).unwrap();
        let mut env = env;
        let mut src = crate::serial::source_for(&spec, env.as_ref()).unwrap();
        env.reset(2);
        let obs = src.reset(env.as_ref());
        let prob = |ppo: &Ppo, a: usize| {
            let (logits, _) = ppo.policy().logits_and_value(&obs).unwrap();
            let t = Tensor::from_slice(&logits, (1, 3), &Device::Cpu).unwrap();
            let lp: Vec<f32> = log_softmax(&t).unwrap().squeeze(0).unwrap().to_vec1().unwrap();
            lp[a].exp()
        };
        let (p0, p1) = (prob(&ppo, 0), prob(&ppo, 1));
        let samples: Vec<Sample> = (0..8)
            .map(|i| {
                let action = i % 2;
                Sample {
                    obs: obs.clone(),
                    action,
                    log_prob: prob(&ppo, action).ln(),
                    advantage: if action == 0 { 1.0 } else { -1.0 },
                    ret: 0.0,
                }
            })
            .collect();
        let stats = ppo
            .update(&samples, &mut rand::rngs::SmallRng::seed_from_u64(0))
            .unwrap();
        assert_eq!(ppo.updates(), 4 * 2);
        assert!(prob(&ppo, 0) > p0 && prob(&ppo, 1) < p1, "{stats:?}");
        assert!(stats.approx_kl >= 0.0 && (0.0..=1.0).contains(&stats.clipfrac));
    }

    #[test]
    fn cnn_is_refused_with_a_clear_message() {
        let out = scratch("cnn");
        let mut r = tiny(&out, "c", 100);
        r.config.method.kind = Method::Cnn;
        let e = run(&r, &mut |_| {}).err().unwrap();
        assert!(e.to_string().contains("cnn with ppo"), "{e}");
        assert!(!out.exists(), "nothing written");
    }
}
