//! The Q-networks and policy networks behind one interface, and observation batching.
//!
//! A [`NetSpec`] says what the network takes (graphs with `feature_dim` features, or stacked
//! pixels) and how many actions it scores; it is saved in every checkpoint so that `orla eval` can
//! rebuild the network without the training config.

use candle_core::{DType, Device, Tensor};
use candle_nn::{Module, VarBuilder, VarMap};
use orla_models::cnn::{NatureCnnConfig, NatureCnnDueling};
use orla_models::{GatConfig, GatDuelingDqn};
use serde::{Deserialize, Serialize};

use crate::error::{LearnerError, Result};
use crate::state::Obs;

/// The input side of a network.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "input", rename_all = "kebab-case")]
pub enum NetInput {
    /// Symbolic graphs.
    Graph {
        /// Features per node.
        feature_dim: usize,
        /// Object types (the one-hot part of the features).
        num_types: usize,
        /// GAT width.
        hidden: usize,
        /// Attention heads.
        heads: usize,
        /// GAT layers.
        layers: usize,
        /// Factor on velocities in node features.
        velocity_scale: f32,
        /// The type id of the agent's objects when nodes also carry their offset from it
        /// (`orla_envs::symbolic::GraphConfig::relative_to`); absent (`None`) in checkpoints
        /// written before it existed.
        #[serde(default)]
        relative_to: Option<u8>,
    },
    /// Stacked frames.
    Pixels {
        /// Planes (3 × frames stacked).
        channels: usize,
        /// Frame height.
        height: usize,
        /// Frame width.
        width: usize,
    },
}

/// Everything needed to rebuild a network.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NetSpec {
    /// What the network reads.
    pub input: NetInput,
    /// Number of actions.
    pub num_actions: usize,
}

impl NetSpec {
    /// The model name carried in weights messages (`gat-dueling` or `cnn-dueling`).
    pub fn model_name(&self) -> &'static str {
        match self.input {
            NetInput::Graph { .. } => "gat-dueling",
            NetInput::Pixels { .. } => "cnn-dueling",
        }
    }
}

/// A batch of observations as tensors.
pub enum ObsBatch {
    /// Padded graphs.
    Graph {
        /// (B, N, F) node features, zero rows for padding.
        x: Tensor,
        /// (B, N) 1.0 for real nodes, 0.0 for padding.
        mask: Tensor,
    },
    /// (B, C, H, W) pixels scaled to [0, 1].
    Pixels(Tensor),
}

/// Stack observations into tensors (graphs padded to the largest node count in the batch).
pub fn batch(obs: &[&Obs], device: &Device) -> Result<ObsBatch> {
    let b = obs.len();
    match obs.first() {
        None => Err(LearnerError::Unsupported("empty batch".into())),
        Some(Obs::Graph(g0)) => {
            let f = g0.feature_dim;
            let n = obs
                .iter()
                .map(|o| match o {
                    Obs::Graph(g) => g.num_nodes,
                    Obs::Pixels(_) => 0,
                })
                .max()
                .unwrap_or(0)
                .max(1);
            let mut x = vec![0f32; b * n * f];
            let mut mask = vec![0f32; b * n];
            for (i, o) in obs.iter().enumerate() {
                let Obs::Graph(g) = o else {
                    return Err(LearnerError::Unsupported("a batch mixes graphs and pixels".into()));
                };
                if g.feature_dim != f {
                    return Err(LearnerError::Unsupported(format!(
                        "graphs with {} and {} features in one batch",
                        f, g.feature_dim
                    )));
                }
                x[i * n * f..i * n * f + g.features.len()].copy_from_slice(&g.features);
                mask[i * n..i * n + g.num_nodes].fill(1.0);
            }
            Ok(ObsBatch::Graph {
                x: Tensor::from_vec(x, (b, n, f), device)?,
                mask: Tensor::from_vec(mask, (b, n), device)?,
            })
        }
        Some(Obs::Pixels(p0)) => {
            let (c, h, w) = (p0.channels(), p0.size.height as usize, p0.size.width as usize);
            let mut x = Vec::with_capacity(b * c * h * w);
            for o in obs {
                match o {
                    Obs::Pixels(p) if p.channels() == c && p.size == p0.size => p.extend_chw(&mut x),
                    _ => {
                        return Err(LearnerError::Unsupported(
                            "a batch mixes observation kinds or sizes".into(),
                        ))
                    }
                }
            }
            Ok(ObsBatch::Pixels(Tensor::from_vec(x, (b, c, h, w), device)?))
        }
    }
}

enum Body {
    Gat(GatDuelingDqn),
    Cnn(NatureCnnDueling),
    /// A PPO policy read from a checkpoint: its logits stand in for Q-values (same argmax).
    Policy(Box<crate::ppo::PolicyNetwork>),
}

/// A Q-network with its variables.
pub struct QNetwork {
    spec: NetSpec,
    varmap: VarMap,
    body: Body,
}

impl QNetwork {
    /// Build a network for `spec` with weights drawn from `seed`.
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
                Body::Gat(GatDuelingDqn::new(&cfg, spec.num_actions, vb)?)
            }
            NetInput::Pixels {
                channels,
                height,
                width,
            } => {
                let cfg = NatureCnnConfig {
                    in_channels: channels,
                    height,
                    width,
                    num_actions: spec.num_actions,
                };
                Body::Cnn(NatureCnnDueling::new(&cfg, vb)?)
            }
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

    /// Q-values (B, A).
    pub fn forward(&self, batch: &ObsBatch) -> Result<Tensor> {
        Ok(match (&self.body, batch) {
            (Body::Gat(m), ObsBatch::Graph { x, mask }) => m.forward(x, mask)?,
            (Body::Cnn(m), ObsBatch::Pixels(x)) => m.forward(x)?,
            (Body::Policy(p), b) => p.forward(b)?.0,
            _ => {
                return Err(LearnerError::Unsupported(format!(
                    "{} network given the other kind of observation",
                    self.spec.model_name()
                )))
            }
        })
    }

    /// Q-values of one observation.
    pub fn q_values(&self, obs: &Obs) -> Result<Vec<f32>> {
        let q = self.forward(&batch(&[obs], &Device::Cpu)?)?;
        Ok(q.squeeze(0)?.to_vec1::<f32>()?)
    }

    /// The greedy action (lowest index on ties).
    pub fn greedy(&self, obs: &Obs) -> Result<usize> {
        Ok(crate::dqn::argmax(&self.q_values(obs)?))
    }

    /// Rebuild the online network of a checkpoint (a checkpoint folder or a run directory). A PPO
    /// checkpoint (told by its weight names, see [`crate::ppo::is_policy_weights`]) loads as its
    /// policy, whose logits then stand for the Q-values: `greedy` is the policy's greedy action.
    pub fn load_checkpoint(path: &std::path::Path) -> Result<(Self, crate::rundir::CheckpointMeta)> {
        let dir = crate::rundir::find_checkpoint(path)?;
        let meta = crate::rundir::read_meta(&dir)?;
        let bytes = crate::rundir::read_file(&dir, "model.safetensors")?;
        let bad = |e: LearnerError| LearnerError::Checkpoint {
            path: dir.clone(),
            reason: e.to_string(),
        };
        let net = if crate::ppo::is_policy_weights(&bytes).map_err(bad)? {
            let policy = crate::ppo::PolicyNetwork::new(meta.net, 0, &Device::Cpu)?;
            Self {
                spec: meta.net,
                varmap: policy.varmap().clone(),
                body: Body::Policy(Box::new(policy)),
            }
        } else {
            Self::new(meta.net, 0, &Device::Cpu)?
        };
        net.load_bytes(&bytes).map_err(bad)?;
        Ok((net, meta))
    }

    /// The weights as safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        Ok(orla_models::io::to_safetensors(&self.varmap)?)
    }

    /// Load weights from safetensors bytes (every name and shape must match).
    pub fn load_bytes(&self, bytes: &[u8]) -> Result<()> {
        Ok(orla_models::io::load_safetensors(&self.varmap, bytes)?)
    }

    /// Copy `other`'s weights into this network (same spec).
    pub fn copy_from(&self, other: &QNetwork) -> Result<()> {
        Ok(orla_models::io::copy_varmap(&other.varmap, &self.varmap)?)
    }
}
