//! Double Dueling DQN (Wang et al. 2016; van Hasselt et al. 2016) as ORLA trains it (paper §3.3).
//!
//! One update, top to bottom:
//!
//! 1. Stack the sampled `(s, a, G, γᵐ, s')` into tensors (`G` the n-step return, see
//!    `replay::NStep`; n = 1 is the plain one-step update).
//! 2. `Q(s, a)` from the online network.
//! 3. Double-DQN target: the online network picks `a* = argmax_a Q(s', a)`, the target network
//!    scores it: `y = G + γᵐ Q_target(s', a*)`, with `γᵐ = 0` after a termination (no gradient).
//! 4. Huber loss between `Q(s, a)` and `y`, averaged over the batch.
//! 5. Backward, global-norm gradient clipping, one Adam step.
//! 6. Every `target_sync` updates, copy the online weights into the target network.
//!
//! Exploration is ε-greedy with ε starting at `eps_start` and falling by `eps_decay` after every
//! episode down to `eps_min` (paper appendix A.1: from 1, by 0.01 per episode).

use candle_core::{DType, Device, Tensor, Var, D};
use orla_models::optim::{Adam, AdamConfig};
use rand::Rng;

use crate::config::DqnConfig;
use crate::error::Result;
use crate::net::{batch, NetSpec, QNetwork};
use crate::records::{CheckpointMeta, UpdateFields};
use crate::replay::Transition;
use crate::rundir::{restore_checkpoint, write_checkpoint, CheckpointFiles, NetworkFile};
use crate::state::Obs;

/// What one update measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateStats {
    /// Mean Huber loss.
    pub loss: f32,
    /// Mean `Q(s, a)` over the batch.
    pub mean_q: f32,
    /// Gradient norm before clipping.
    pub grad_norm: f32,
}

impl From<UpdateStats> for UpdateFields {
    fn from(s: UpdateStats) -> Self {
        Self {
            td_loss: Some(f64::from(s.loss)),
            mean_q: Some(f64::from(s.mean_q)),
            grad_norm: Some(f64::from(s.grad_norm)),
            ..Self::default()
        }
    }
}

/// The online and target networks, the optimiser and the update counter.
pub struct Dqn {
    cfg: DqnConfig,
    online: QNetwork,
    /// The online network's variables, in `sorted_vars` order (the ones the gradients are for).
    online_vars: Vec<Var>,
    target: QNetwork,
    adam: Adam,
    updates: u64,
    device: Device,
}

impl Dqn {
    /// Fresh networks for `spec`, weights from `seed` (the target starts as a copy).
    pub fn new(spec: NetSpec, cfg: DqnConfig, seed: u64) -> Result<Self> {
        let device = Device::Cpu;
        let online = QNetwork::new(spec, seed, &device)?;
        let target = QNetwork::new(spec, seed, &device)?;
        target.copy_from(&online)?;
        let adam = Adam::new(
            orla_models::init::sorted_vars(online.varmap()),
            AdamConfig {
                lr: cfg.lr,
                ..AdamConfig::default()
            },
        );
        let online_vars = orla_models::init::sorted_vars(online.varmap())
            .into_iter()
            .map(|(_, v)| v)
            .collect();
        Ok(Self {
            cfg,
            online,
            online_vars,
            target,
            adam,
            updates: 0,
            device,
        })
    }

    /// The online network.
    pub fn online(&self) -> &QNetwork {
        &self.online
    }

    /// The target network.
    pub fn target(&self) -> &QNetwork {
        &self.target
    }

    /// The optimiser (for checkpoints).
    pub fn adam(&self) -> &Adam {
        &self.adam
    }

    /// The optimiser, mutably (to restore a checkpoint).
    pub fn adam_mut(&mut self) -> &mut Adam {
        &mut self.adam
    }

    /// Updates done so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// Restore the update counter (from a checkpoint).
    pub fn set_updates(&mut self, n: u64) {
        self.updates = n;
    }

    /// Write a checkpoint of the networks, the optimiser and `meta`'s counters under `run`.
    pub fn write_checkpoint(&self, run: &std::path::Path, meta: &CheckpointMeta) -> Result<std::path::PathBuf> {
        let model = self.online.to_bytes()?;
        let target = self.target.to_bytes()?;
        let optimizer = self.adam.state_to_safetensors()?;
        write_checkpoint(
            run,
            meta,
            CheckpointFiles {
                model: &model,
                target: &target,
                optimizer: &optimizer,
            },
        )
    }

    /// Restore the networks, the optimiser and the update counter from the checkpoint folder `dir`
    /// (written by [`Dqn::write_checkpoint`] for the same network spec).
    pub fn restore(&mut self, dir: &std::path::Path, meta: &CheckpointMeta) -> Result<()> {
        let (online, target) = (&self.online, &self.target);
        let networks: [NetworkFile; 2] = [
            ("model.safetensors", &|b| online.load_bytes(b)),
            ("target.safetensors", &|b| target.load_bytes(b)),
        ];
        restore_checkpoint(dir, meta, online.spec(), &networks, &mut self.adam)?;
        self.updates = meta.updates;
        Ok(())
    }

    /// The greedy action of the online network.
    pub fn greedy(&self, obs: &Obs) -> Result<usize> {
        self.online.greedy(obs)
    }

    /// ε-greedy: a uniformly random action with probability `eps`, else the greedy one.
    pub fn act(&self, obs: &Obs, eps: f64, rng: &mut impl Rng) -> Result<usize> {
        if rng.random::<f64>() < eps {
            Ok(rng.random_range(0..self.online.spec().num_actions))
        } else {
            self.greedy(obs)
        }
    }

    /// Steps 1-4 of an update for `transitions`, a shard of a batch of `total`: the shard's share
    /// of the batch's mean Huber loss (its sum over `total`, to backpropagate), that share's value
    /// and the shard's Σ Q(s, a).
    fn shard_loss(&self, transitions: &[&Transition], total: usize) -> Result<(Tensor, (f32, f32))> {
        let dev = &self.device;
        let b = transitions.len();
        let num_actions = self.online.spec().num_actions;

        // 1. The batch.
        let obs: Vec<&Obs> = transitions.iter().map(|t| &t.obs).collect();
        let next_obs: Vec<&Obs> = transitions.iter().map(|t| &t.next_obs).collect();
        let (s, s_next) = (batch(&obs, dev)?, batch(&next_obs, dev)?);
        let mut one_hot = vec![0f32; b * num_actions];
        for (i, t) in transitions.iter().enumerate() {
            one_hot[i * num_actions + t.action] = 1.0;
        }
        let one_hot = Tensor::from_vec(one_hot, (b, num_actions), dev)?;
        let reward = Tensor::from_iter(transitions.iter().map(|t| t.reward), dev)?;
        let discount = Tensor::from_iter(transitions.iter().map(|t| t.discount), dev)?;

        // 2. Q(s, a): a one-hot product keeps the gradient exact (no gather backward needed).
        let q = self.online.forward(&s)?; // (B, A)
        let q_sa = (&q * &one_hot)?.sum(D::Minus1)?; // (B,)

        // 3. The Double-DQN target, without gradient.
        let a_star = self.online.forward(&s_next)?.detach().argmax(D::Minus1)?; // (B,) u32
        let a_star_one_hot = one_hot_of(&a_star, num_actions, dev)?;
        let q_next = (self.target.forward(&s_next)?.detach() * a_star_one_hot)?.sum(D::Minus1)?;
        let y = (reward + (discount * q_next)?)?.detach();

        // 4. Huber loss, this shard's share of the batch mean.
        let loss = (huber(&(q_sa.clone() - y)?, self.cfg.huber_delta)?.sum_all()? / total as f64)?;
        let stats = (loss.to_scalar::<f32>()?, q_sa.sum_all()?.to_scalar::<f32>()?);
        Ok((loss, stats))
    }

    /// One Double-DQN update on `transitions` (see the module doc).
    ///
    /// The batch is split into one shard per thread (`orla_models::shards`: steps 1-4 and the
    /// backward pass of each shard on a thread of its own, the gradients summed), the same gradient
    /// as one pass over the whole batch. Measured on 2 threads, against letting each op fork: the
    /// Nature-CNN update 14.9 vs 11.4 updates/s, the GAT update (batch 32, 6 nodes) 509-592 vs
    /// 375-435.
    pub fn update(&mut self, transitions: &[&Transition]) -> Result<UpdateStats> {
        let b = transitions.len();
        let shards = orla_models::shards::default_shards(b);
        let (grads, parts) = orla_models::shards::sharded_gradients(&self.online_vars, &shards, |r| {
            self.shard_loss(&transitions[r], b)
        })?;
        let (mut loss, mut q_sum) = (0f32, 0f32);
        for (l, q) in parts {
            loss += l;
            q_sum += q;
        }

        // 5. (The backward pass ran in the shards.) Clip, Adam.
        let grad_norm = if self.cfg.grad_clip > 0.0 {
            // One pass over the gradients: global-norm clip and Adam together.
            self.adam.step_clipped(&grads, self.cfg.grad_clip)?
        } else {
            self.adam.step(&grads)?;
            0.0
        };
        self.updates += 1;

        // 6. Target sync.
        if self.updates.is_multiple_of(self.cfg.target_sync) {
            self.target.copy_from(&self.online)?;
        }
        Ok(UpdateStats {
            loss,
            mean_q: q_sum / b.max(1) as f32,
            grad_norm: grad_norm as f32,
        })
    }
}

/// Elementwise Huber loss: `½d²` for `|d| ≤ δ`, `δ(|d| − ½δ)` beyond.
pub fn huber(d: &Tensor, delta: f64) -> Result<Tensor> {
    let abs = d.abs()?;
    let quadratic = abs.clamp(0.0, delta)?;
    let linear = (abs - &quadratic)?;
    Ok(((quadratic.sqr()? * 0.5)? + linear.affine(delta, 0.0)?)?)
}

fn one_hot_of(idx: &Tensor, n: usize, dev: &Device) -> Result<Tensor> {
    let idx: Vec<u32> = idx.to_vec1()?;
    let mut v = vec![0f32; idx.len() * n];
    for (i, &a) in idx.iter().enumerate() {
        v[i * n + a as usize] = 1.0;
    }
    Ok(Tensor::from_vec(v, (idx.len(), n), dev)?.to_dtype(DType::F32)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::NetInput;

    #[test]
    fn huber_matches_its_definition() {
        let d = Tensor::new(&[-3.0f32, -0.5, 0.0, 0.5, 2.0], &Device::Cpu).unwrap();
        let h: Vec<f32> = huber(&d, 1.0).unwrap().to_vec1().unwrap();
        assert_eq!(h, [2.5, 0.125, 0.0, 0.125, 1.5]);
    }

    /// Six transitions, the first three from `specs[0]` and the rest from `specs[1]`.
    fn transitions(specs: [&str; 2], mut src: impl crate::state::StateSource) -> Vec<Transition> {
        let mut out = Vec::new();
        for (half, spec) in specs.iter().enumerate() {
            let mut env = orla_envs::make_str(spec).unwrap();
            env.reset(3).unwrap();
            let mut obs = src.reset(env.as_ref());
            for i in 0..3 {
                let action = (i + half) % 3;
                env.step(action).unwrap();
                let next_obs = src.observe(env.as_ref());
                out.push(Transition {
                    obs: obs.clone(),
                    action,
                    reward: i as f32 * 0.1 - 0.2,
                    discount: 0.99,
                    next_obs: next_obs.clone(),
                });
                obs = next_obs;
            }
        }
        out
    }

    /// The same update from the same weights with one shard and with two: equal statistics and Q
    /// values after it.
    fn assert_sharding_is_exact(spec: NetSpec, transitions: &[Transition]) {
        let batch: Vec<&Transition> = transitions.iter().collect();
        // The shards are one per thread of the pool the update runs in.
        let update_on = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| {
                let mut dqn = Dqn::new(spec, DqnConfig::default(), 7).unwrap();
                let stats = dqn.update(&batch).unwrap();
                let q: Vec<Vec<f32>> = transitions
                    .iter()
                    .map(|t| dqn.online.q_values(&t.obs).unwrap())
                    .collect();
                (stats, q)
            })
        };
        let ((one, q_one), (two, q_two)) = (update_on(1), update_on(2));
        let close = |a: f32, b: f32| (a - b).abs() <= 1e-4 * a.abs().max(b.abs()).max(1e-2);
        assert!(
            close(one.loss, two.loss) && close(one.mean_q, two.mean_q),
            "{one:?} vs {two:?}"
        );
        assert!(close(one.grad_norm, two.grad_norm), "{one:?} vs {two:?}");
        assert!(one.grad_norm > 0.0);
        for (a, b) in q_one.iter().flatten().zip(q_two.iter().flatten()) {
            assert!(close(*a, *b), "Q after the update: {q_one:?} vs {q_two:?}");
        }
    }

    #[test]
    fn a_pixel_update_on_two_shards_equals_one_on_a_single_shard() {
        let ts = transitions(
            ["column-balls:balls=2", "column-balls:balls=3"],
            crate::state::PixelSource::new(2),
        );
        let input = NetInput::Pixels {
            channels: 6,
            height: 48,
            width: 48,
        };
        assert_sharding_is_exact(NetSpec { input, num_actions: 3 }, &ts);
    }

    #[test]
    fn a_graph_update_on_two_shards_equals_one_on_a_single_shard() {
        // 2 nodes in the first shard's graphs, 4 in the second's: each shard pads to its own.
        let size = orla_envs::make_str("column-balls:balls=1").unwrap().frame_size();
        let ts = transitions(
            ["column-balls:balls=1", "column-balls:balls=3"],
            crate::state::GoldGraphSource::new(2, size, 10.0, None),
        );
        let input = NetInput::Graph {
            feature_dim: 7,
            num_types: 2,
            hidden: 32,
            heads: 2,
            layers: 2,
            velocity_scale: 10.0,
            relative_to: None,
        };
        assert_sharding_is_exact(NetSpec { input, num_actions: 3 }, &ts);
    }
}
