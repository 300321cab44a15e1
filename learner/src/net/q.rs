//! The dueling Q-networks of DQN behind one interface: the GAT over graphs, the Nature CNN over
//! stacked pixels, or a PPO policy read from a checkpoint standing in for one.

use candle_core::{DType, Device, Tensor};
use candle_nn::{Module, VarBuilder, VarMap};
use orla_models::cnn::NatureCnnDueling;
use orla_models::GatDuelingDqn;

use super::{argmax, batch, Architecture, NetSpec, ObsBatch, PolicyNetwork};
use crate::error::{LearnerError, Result};
use crate::state::Obs;

enum Body {
    Gat(GatDuelingDqn),
    Cnn(NatureCnnDueling),
    /// A PPO policy read from a checkpoint: its logits stand in for Q-values (same argmax).
    Policy(Box<PolicyNetwork>),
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
        let body = match spec.architecture() {
            Architecture::Gat(cfg) => Body::Gat(GatDuelingDqn::new(&cfg, spec.num_actions, vb)?),
            Architecture::Cnn(cfg) => Body::Cnn(NatureCnnDueling::new(&cfg, vb)?),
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
        Ok(argmax(&self.q_values(obs)?))
    }

    /// A PPO policy standing in for a Q-network: its logits are the Q-values (same argmax), so
    /// `orla eval` and `orla coverage` read PPO checkpoints too.
    pub fn from_policy(policy: PolicyNetwork) -> Self {
        Self {
            spec: *policy.spec(),
            varmap: policy.varmap().clone(),
            body: Body::Policy(Box::new(policy)),
        }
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
