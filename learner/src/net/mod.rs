//! The networks the algorithms train, and observation batching.
//!
//! A [`NetSpec`] says what the network takes (graphs with `feature_dim` features, or stacked
//! pixels) and how many actions it scores; it is saved in every checkpoint so that `orla eval` can
//! rebuild the network without the training config.
//!
//! - [`QNetwork`] (`q.rs`): the dueling Q-networks of DQN (GAT or Nature CNN).
//! - [`PolicyNetwork`] (`policy.rs`): the actor-critic networks of PPO.

mod policy;
mod q;

pub use policy::{is_policy_weights, PolicyNetwork, POLICY_MARKER};
pub use q::QNetwork;

use candle_core::{Device, Tensor};
use orla_models::cnn::NatureCnnConfig;
use orla_models::GatConfig;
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

/// The model a spec builds, with its configuration.
#[derive(Debug, Clone)]
pub enum Architecture {
    /// The GAT over graphs.
    Gat(GatConfig),
    /// The Nature CNN over stacked frames.
    Cnn(NatureCnnConfig),
}

impl NetSpec {
    /// The model this spec builds.
    pub fn architecture(&self) -> Architecture {
        match self.input {
            NetInput::Graph {
                feature_dim,
                hidden,
                heads,
                layers,
                ..
            } => Architecture::Gat(GatConfig {
                in_dim: feature_dim,
                hidden,
                heads,
                layers,
                ..GatConfig::default()
            }),
            NetInput::Pixels {
                channels,
                height,
                width,
            } => Architecture::Cnn(NatureCnnConfig {
                in_channels: channels,
                height,
                width,
                num_actions: self.num_actions,
            }),
        }
    }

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

/// Index of the largest value (the first on ties).
pub fn argmax(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_takes_the_first_of_ties() {
        assert_eq!(argmax(&[1.0, 3.0, 3.0, -1.0]), 1);
        assert_eq!(argmax(&[0.0]), 0);
    }
}
