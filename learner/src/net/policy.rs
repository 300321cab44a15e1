//! The actor-critic networks of PPO: logits over the actions and a state value.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use orla_models::cnn::NatureCnnPpo;
use orla_models::GatPpo;

use super::{argmax, batch, Architecture, NetSpec, ObsBatch};
use crate::error::{LearnerError, Result};
use crate::state::Obs;

/// The name of a weight that only a policy network has (the first actor layer): how a checkpoint
/// of a PPO policy is told from a Q-network's.
pub const POLICY_MARKER: &str = "head.actor.0.weight";

enum Body {
    Gat(GatPpo),
    Cnn(NatureCnnPpo),
}

/// An actor-critic network: logits over the actions and a state value.
pub struct PolicyNetwork {
    spec: NetSpec,
    varmap: VarMap,
    body: Body,
}

impl PolicyNetwork {
    /// Build a network for `spec` with weights drawn from `seed`: the GAT's actor-critic for
    /// graphs, the Nature CNN's for pixels.
    pub fn new(spec: NetSpec, seed: u64, device: &Device) -> Result<Self> {
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let body = match spec.architecture() {
            Architecture::Gat(cfg) => Body::Gat(GatPpo::new(&cfg, spec.num_actions, vb)?),
            Architecture::Cnn(cfg) => Body::Cnn(NatureCnnPpo::new(&cfg, vb)?),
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
            (Body::Cnn(m), ObsBatch::Pixels(x)) => Ok(m.forward(x)?),
            (Body::Gat(_), ObsBatch::Pixels(_)) => Err(LearnerError::Unsupported(
                "the graph policy network was given pixels".into(),
            )),
            (Body::Cnn(_), ObsBatch::Graph { .. }) => Err(LearnerError::Unsupported(
                "the pixel policy network was given graphs".into(),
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
        Ok(argmax(&self.logits_and_value(obs)?.0))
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

/// Whether safetensors `bytes` hold a policy network's weights (they contain [`POLICY_MARKER`]).
pub fn is_policy_weights(bytes: &[u8]) -> Result<bool> {
    let tensors = candle_core::safetensors::load_buffer(bytes, &Device::Cpu)?;
    Ok(tensors.contains_key(POLICY_MARKER))
}
