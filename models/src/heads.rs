//! The RL-specific decoders on top of the global embedding (paper §3.3, appendix A.1).
//!
//! - [`DuelingHead`]: value MLP `(hidden, LeakyReLU, 1)` and advantage MLP `(hidden, LeakyReLU, |A|)`,
//!   `Q = V + A − mean_a(A)` (Wang et al. 2016). LeakyReLU uses PyTorch's default slope 0.01, as
//!   the peer's `nn.LeakyReLU()`.
//! - [`PpoHeads`]: actor `64-tanh-64-tanh-|A|` → logits, critic `64-tanh-64-tanh-1` → value.
//!
//! Names follow PyTorch `nn.Sequential` indices (activations take an index, have no weights):
//! `value.0`, `value.2`, `advantage.0`, `advantage.2`; `actor.0`, `actor.2`, `actor.4`,
//! `critic.0`, `critic.2`, `critic.4`, each with `.weight` `(out, in)` and `.bias` `(out)`.

use candle_core::{Result, Tensor, D};
use candle_nn::VarBuilder;

use crate::fused::{self, Act};

/// Negative slope of the dueling MLPs' LeakyReLU (PyTorch's `nn.LeakyReLU()` default).
pub const DUELING_SLOPE: f64 = 0.01;

/// Width of the PPO actor and critic hidden layers (paper A.1).
pub const PPO_HIDDEN: usize = 64;

/// `y = x Wᵀ + b` for `x` `(B, in)`; PyTorch `nn.Linear` layout and names (`weight` `(out, in)`,
/// `bias` `(out)`). Not `candle_nn::Linear`: its bias `broadcast_add` has a slow backward on CPU.
#[derive(Debug, Clone)]
struct Linear {
    weight: Tensor,
    bias: Tensor,
}

impl Linear {
    /// `act(x Wᵀ + b)`.
    fn forward(&self, x: &Tensor, act: Act) -> Result<Tensor> {
        fused::bias_act(&x.matmul(&self.weight.t()?)?, &self.bias, act)
    }
}

/// A [`Linear`] named `vb.weight`, `vb.bias` (candle's default init; `crate::reseed` replaces it).
fn linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let l = candle_nn::linear(in_dim, out_dim, vb)?;
    let bias = l
        .bias()
        .cloned()
        .ok_or_else(|| candle_core::Error::msg("linear without bias"))?;
    Ok(Linear {
        weight: l.weight().clone(),
        bias,
    })
}

/// Dueling Q decoder.
#[derive(Debug, Clone)]
pub struct DuelingHead {
    value: [Linear; 2],
    advantage: [Linear; 2],
}

impl DuelingHead {
    /// Value and advantage MLPs from `in_dim` through `hidden` units (paper: 128) to 1 and `num_actions`.
    pub fn new(in_dim: usize, hidden: usize, num_actions: usize, vb: VarBuilder) -> Result<Self> {
        let (vv, va) = (vb.pp("value"), vb.pp("advantage"));
        Ok(Self {
            value: [linear(in_dim, hidden, vv.pp("0"))?, linear(hidden, 1, vv.pp("2"))?],
            advantage: [
                linear(in_dim, hidden, va.pp("0"))?,
                linear(hidden, num_actions, va.pp("2"))?,
            ],
        })
    }

    /// `ge` `(B, in_dim)` → `Q` `(B, |A|)`.
    pub fn forward(&self, ge: &Tensor) -> Result<Tensor> {
        let leaky = Act::Leaky(DUELING_SLOPE as f32);
        let v = self.value[1].forward(&self.value[0].forward(ge, leaky)?, Act::Identity)?; // (B, 1)
        let a = self.advantage[1].forward(&self.advantage[0].forward(ge, leaky)?, Act::Identity)?; // (B, A)
        fused::dueling(&v, &a) // (B, A): V + A − mean(A)
    }
}

/// PPO actor and critic decoders.
#[derive(Debug, Clone)]
pub struct PpoHeads {
    actor: [Linear; 3],
    critic: [Linear; 3],
}

/// `l2(tanh(l1(tanh(l0(x)))))`.
fn mlp3(layers: &[Linear; 3], x: &Tensor) -> Result<Tensor> {
    let h = layers[0].forward(x, Act::Tanh)?;
    let h = layers[1].forward(&h, Act::Tanh)?;
    layers[2].forward(&h, Act::Identity)
}

impl PpoHeads {
    /// Actor and critic MLPs from `in_dim` through two layers of [`PPO_HIDDEN`] units.
    pub fn new(in_dim: usize, num_actions: usize, vb: VarBuilder) -> Result<Self> {
        let mlp = |out: usize, vb: VarBuilder| -> Result<[Linear; 3]> {
            Ok([
                linear(in_dim, PPO_HIDDEN, vb.pp("0"))?,
                linear(PPO_HIDDEN, PPO_HIDDEN, vb.pp("2"))?,
                linear(PPO_HIDDEN, out, vb.pp("4"))?,
            ])
        };
        Ok(Self {
            actor: mlp(num_actions, vb.pp("actor"))?,
            critic: mlp(1, vb.pp("critic"))?,
        })
    }

    /// `ge` `(B, in_dim)` → (`logits` `(B, |A|)`, `value` `(B,)`).
    pub fn forward(&self, ge: &Tensor) -> Result<(Tensor, Tensor)> {
        let logits = mlp3(&self.actor, ge)?; // (B, A)
        let value = mlp3(&self.critic, ge)?.squeeze(D::Minus1)?; // (B,)
        Ok((logits, value))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::set_var;
    use candle_core::{DType, Device};
    use candle_nn::VarMap;

    #[test]
    fn dueling_head_matches_hand_computation() {
        // in 2, hidden 2, 3 actions; ge = [1, -2].
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let head = DuelingHead::new(2, 2, 3, vb).unwrap();
        set_var(&vm, "value.0.weight", &[1.0, 0.0, 0.0, 1.0]); // h = [1, -2]
        set_var(&vm, "value.0.bias", &[0.0, 0.0]);
        set_var(&vm, "value.2.weight", &[2.0, 1.0]); // leaky h = [1, -0.02] -> 2 - 0.02 + 0.5
        set_var(&vm, "value.2.bias", &[0.5]);
        set_var(&vm, "advantage.0.weight", &[1.0, 1.0, -1.0, 0.0]); // h = [-1, -1] + b
        set_var(&vm, "advantage.0.bias", &[2.0, 0.0]); // h = [1, -1] -> leaky [1, -0.01]
        set_var(&vm, "advantage.2.weight", &[1.0, 0.0, 0.0, 1.0, 1.0, 1.0]); // A = [1, -0.01, 0.99] + b
        set_var(&vm, "advantage.2.bias", &[0.0, 0.0, 1.0]); // A = [1, -0.01, 1.99]
        let ge = Tensor::from_slice(&[1f32, -2.0], (1, 2), &Device::Cpu).unwrap();
        let q = head.forward(&ge).unwrap().to_vec2::<f32>().unwrap();
        let v = 2.0 - 0.02 + 0.5;
        let a = [1.0f32, -0.01, 1.99];
        let mean = a.iter().sum::<f32>() / 3.0;
        for (k, qk) in q[0].iter().enumerate() {
            assert!((qk - (v + a[k] - mean)).abs() < 1e-6, "{k}: {qk}");
        }
    }

    #[test]
    fn ppo_heads_shapes_and_value_squeeze() {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let heads = PpoHeads::new(8, 5, vb).unwrap();
        let ge = Tensor::ones((3, 8), DType::F32, &Device::Cpu).unwrap();
        let (logits, value) = heads.forward(&ge).unwrap();
        assert_eq!(logits.dims(), &[3, 5]);
        assert_eq!(value.dims(), &[3]);
        let names: Vec<String> = crate::init::sorted_vars(&vm).into_iter().map(|(n, _)| n).collect();
        assert_eq!(names.len(), 12);
        assert!(names.contains(&"actor.4.weight".to_string()) && names.contains(&"critic.4.bias".to_string()));
    }
}
