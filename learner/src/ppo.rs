//! PPO (Schulman et al. 2017) with the clipped objective and GAE (Schulman et al. 2016), as ORLA
//! trains it (paper §3.3; the network of appendix A.1 "PPO network"). The serial loop that
//! gathers rollouts around it is `serial::ppo`.
//!
//! 1. GAE(γ, λ) per instance ([`gae`]): `δ_t = r_t + γ (1 − terminated_t) V(s_{t+1}) − V(s_t)`,
//!    `A_t = δ_t + γλ (1 − end_t) A_{t+1}`. A truncated episode (the step limit) and a rollout
//!    that stops mid-episode bootstrap from the value of the state reached; a terminated episode
//!    bootstraps nothing. Returns `R_t = A_t + V(s_t)`.
//! 2. The update ([`Ppo::update`]): `epochs` passes over the whole rollout (all instances
//!    together) in shuffled minibatches of `minibatch` samples. Per minibatch:
//!    - advantages normalised to mean 0 and standard deviation 1 within the minibatch;
//!    - `ρ = π(a|s) / π_old(a|s)`, from a log-softmax and a one-hot product (no gather backward);
//!    - loss `= −mean(min(ρA, clip(ρ, 1−ε, 1+ε) A)) + vf_coef · mean((V(s) − R)²) − ent_coef · mean(H(π(·|s)))`
//!      ([`clipped_surrogate`]; the value loss is not clipped);
//!    - backward, global-norm clip at `grad_clip`, one Adam step at `lr`.
//!
//! Actions are drawn from `softmax(logits)` ([`sample`]); evaluation is greedy (argmax of the
//! logits, [`crate::net::PolicyNetwork::greedy`]).

use candle_core::{Device, Tensor, D};
use orla_models::optim::{Adam, AdamConfig};
use rand::Rng;

use crate::config::PpoConfig;
use crate::error::{LearnerError, Result};
use crate::net::{batch, NetSpec, PolicyNetwork};
use crate::records::{CheckpointMeta, UpdateFields};
use crate::rundir::{restore_checkpoint, write_checkpoint, CheckpointFiles, NetworkFile};
use crate::state::Obs;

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

impl From<UpdateStats> for UpdateFields {
    fn from(s: UpdateStats) -> Self {
        Self {
            policy_loss: Some(f64::from(s.policy_loss)),
            value_loss: Some(f64::from(s.value_loss)),
            entropy: Some(f64::from(s.entropy)),
            approx_kl: Some(f64::from(s.approx_kl)),
            clipfrac: Some(f64::from(s.clipfrac)),
            grad_norm: Some(f64::from(s.grad_norm)),
            ..Self::default()
        }
    }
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

    /// Restore the policy, the optimiser and the update counter from the checkpoint folder `dir`
    /// (written by [`Ppo::write_checkpoint`] for the same network spec).
    pub fn restore(&mut self, dir: &std::path::Path, meta: &CheckpointMeta) -> Result<()> {
        let policy = &self.policy;
        let networks: [NetworkFile; 1] = [("model.safetensors", &|b| policy.load_bytes(b))];
        restore_checkpoint(dir, meta, policy.spec(), &networks, &mut self.adam)?;
        self.updates = meta.updates;
        Ok(())
    }

    /// Write a checkpoint of the policy and the optimiser (no target network) into run directory
    /// `run`.
    pub fn write_checkpoint(&self, run: &std::path::Path, meta: &CheckpointMeta) -> Result<std::path::PathBuf> {
        let model = self.policy.to_bytes()?;
        let optimizer = self.adam.state_to_safetensors()?;
        write_checkpoint(
            run,
            meta,
            CheckpointFiles {
                model: &model,
                target: &[],
                optimizer: &optimizer,
            },
        )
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TrainConfig;
    use candle_core::Var;
    use rand::SeedableRng;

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

    #[test]
    fn an_update_makes_the_advantaged_action_likelier() {
        let toml = "[run]\nname = \"u\"\n[env]\ndomain = \"column-balls\"\n[method]\nkind = \"ggat\"\nalgo = \"ppo\"\n[model]\nhidden = 16\n";
        let r = TrainConfig::from_toml(toml, "u", &[]).unwrap();
        let env = orla_envs::make_str("column-balls:balls=2").unwrap();
        let spec = crate::setup::net_spec(&r, env.as_ref()).unwrap();
        let cfg = PpoConfig {
            lr: 1e-2,
            minibatch: 4,
            ..PpoConfig::default()
        };
        let mut ppo = Ppo::new(spec, cfg, 1).unwrap();
        let mut env = env;
        let mut src = crate::setup::source_for(&spec, env.as_ref()).unwrap();
        env.reset(2).unwrap();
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
}
