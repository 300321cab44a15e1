//! The Nature CNN baseline (Mnih et al., 2015) with a dueling head (DQN) or an actor and critic
//! (PPO): the paper's "CNN" method.
//!
//! Why this file exists: the paper compares ORLA against a model with an unstructured
//! representation, "a nature CNN architecture with 3 CNN layers followed by dense layers", trained
//! jointly on the training environments. It reads raw frames, so it is the one learner model whose
//! cost is dominated by convolutions; its layers use [`crate::ops::Conv2d`] (GEMM backward, bias and
//! ReLU fused) rather than candle's `conv2d`.
//!
//! Architecture, for a (B, C, H, W) frame stack:
//!
//! | layer | op | output (84×84 input) | output (48×48 input) |
//! |---|---|---|---|
//! | `conv0` | conv 32, 8×8, stride 4 (84×84 and up) or 2 (smaller frames), ReLU | (B, 32, 20, 20) | (B, 32, 21, 21) |
//! | `conv1` | conv 64, 4×4, stride 2, ReLU | (B, 64, 9, 9) | (B, 64, 9, 9) |
//! | `conv2` | conv 64, 3×3, stride 1, ReLU | (B, 64, 7, 7) | (B, 64, 7, 7) |
//! | `fc` | flatten, linear 512, ReLU | (B, 512) | (B, 512) |
//! | `head` | dueling: `Q = V + A − mean_a A` | (B, \|A\|) | (B, \|A\|) |
//!
//! [`NatureCnnPpo`] has the same torso ([`NatureCnnTorso`]) and PPO's heads instead
//! ([`crate::heads::PpoHeads`] on the 512 features: `head.actor.{0,2,4}`, `head.critic.{0,2,4}`).
//!
//! The head is [`crate::heads::DuelingHead`] on the 512 features: a value MLP (512 → 128,
//! LeakyReLU(0.01), → 1) and an advantage MLP (512 → 128, LeakyReLU(0.01), → |A|).
//!
//! "Adapted to the frame size" is the first stride: Mnih's stride 4 is for 84×84 frames. On the
//! 48×48 frames of our domains it left a 2×2 final map (flatten 256), too coarse to place a
//! 2-pixel ball against the paddle (the policy collapsed to a single action;
//! `docs/results/column-balls.md`). Stride 2 there gives Nature's own 7×7×64 map. The flatten size
//! follows the frame size; frames smaller than 22×22 would shrink a feature map below 1×1 and are
//! refused by [`NatureCnnDueling::new`].
//!
//! Variable names (under the builder's prefix; these are the names in saved safetensors):
//! `conv0.weight` (32, C, 8, 8), `conv0.bias`, `conv1.weight` (64, 32, 4, 4), `conv1.bias`,
//! `conv2.weight` (64, 64, 3, 3), `conv2.bias`, `fc.weight` (512, 64·h·w), `fc.bias`,
//! `head.value.0.weight` (128, 512), `head.value.0.bias`, `head.value.2.weight` (1, 128),
//! `head.value.2.bias`, `head.advantage.0.weight` (128, 512), `head.advantage.0.bias`,
//! `head.advantage.2.weight` (|A|, 128), `head.advantage.2.bias`. The MLP indices follow PyTorch's
//! `nn.Sequential` numbering (0 = first linear, 1 = activation, 2 = second linear). The convolutions
//! and `fc` are initialised like PyTorch's defaults (uniform ±1/√fan_in), the head with
//! `DuelingHead`'s; every name fits [`crate::init::reseed`]'s rules, which give the whole network
//! seeded PyTorch-default values.

use candle_core::{bail, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};

use crate::error::ModelError;
use crate::heads::{DuelingHead, PpoHeads};
use crate::ops::{linear_fused, Activation, Conv2d};

/// Output channels, kernel size and stride of the three convolutions (Mnih et al., 2015); the
/// first stride is for frames of 84×84 and up, see [`NatureCnnConfig::strides`].
const CONV_LAYERS: [(usize, usize, usize); 3] = [(32, 8, 4), (64, 4, 2), (64, 3, 1)];

/// The first convolution's stride on frames smaller than 84×84 (module doc).
const SMALL_FRAME_STRIDE: usize = 2;

/// Width of the dense layer after the convolutions.
pub const FC_HIDDEN: usize = 512;

/// Width of the hidden layer of each dueling MLP.
pub const HEAD_HIDDEN: usize = 128;

/// Shape of the network's input and output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NatureCnnConfig {
    /// Channels of the input frame stack (e.g. 4 grey frames, or 4 × 3 colour channels = 12).
    pub in_channels: usize,
    /// Frame height in pixels; at least 22.
    pub height: usize,
    /// Frame width in pixels; at least 22.
    pub width: usize,
    /// Number of discrete actions |A|: the width of the Q output.
    pub num_actions: usize,
}

impl NatureCnnConfig {
    /// The three convolutions' strides: Mnih's `[4, 2, 1]` on frames of at least 84×84, `[2, 2, 1]`
    /// on smaller ones (module doc).
    pub fn strides(&self) -> [usize; 3] {
        let first = if self.height >= 84 && self.width >= 84 {
            CONV_LAYERS[0].2
        } else {
            SMALL_FRAME_STRIDE
        };
        [first, CONV_LAYERS[1].2, CONV_LAYERS[2].2]
    }

    /// The (height, width) of each convolution's output, or why the frame is too small.
    pub fn feature_sizes(&self) -> std::result::Result<[(usize, usize); 3], ModelError> {
        if self.in_channels == 0 || self.num_actions == 0 {
            return Err(ModelError::InvalidConfig(format!(
                "Nature CNN needs at least one input channel and one action, got {} and {}",
                self.in_channels, self.num_actions
            )));
        }
        let (mut h, mut w) = (self.height, self.width);
        let mut sizes = [(0, 0); 3];
        for (i, (&(_, k, _), s)) in CONV_LAYERS.iter().zip(self.strides()).enumerate() {
            if h < k || w < k {
                return Err(ModelError::InvalidConfig(format!(
                    "Nature CNN: a {}x{} frame shrinks to {h}x{w} before conv{i}, smaller than its \
                     {k}x{k} kernel; frames must be at least 22x22",
                    self.height, self.width
                )));
            }
            (h, w) = ((h - k) / s + 1, (w - k) / s + 1);
            sizes[i] = (h, w);
        }
        Ok(sizes)
    }

    /// Input width of the `fc` layer: 64 · h · w of the last feature map (3136 for 84×84 and for
    /// 48×48).
    pub fn flatten_size(&self) -> std::result::Result<usize, ModelError> {
        let (h, w) = self.feature_sizes()?[2];
        Ok(CONV_LAYERS[2].0 * h * w)
    }
}

/// Weight (out, in) and bias (out) of a dense layer, initialised like PyTorch's `nn.Linear`
/// (uniform ±1/√in).
fn dense_params(input: usize, output: usize, vb: VarBuilder) -> Result<(Tensor, Tensor)> {
    let bound = 1.0 / (input as f64).sqrt();
    let init = Init::Uniform { lo: -bound, up: bound };
    Ok((
        vb.get_with_hints((output, input), "weight", init)?,
        vb.get_with_hints(output, "bias", init)?,
    ))
}

/// The Nature CNN torso: three convolutions and the dense layer, `(B, C, H, W)` frames to
/// `(B, 512)` features (`conv0..2`, `fc`; module doc). Shared by the DQN and the PPO networks.
#[derive(Clone, Debug)]
pub struct NatureCnnTorso {
    cfg: NatureCnnConfig,
    convs: [Conv2d; 3],
    /// `fc.weight` (512, flatten) and `fc.bias` (512).
    fc: (Tensor, Tensor),
}

impl NatureCnnTorso {
    /// Builds the torso for `cfg` under `vb`, or says why the frame is too small (below 22×22)
    /// or `cfg` has no channels or actions ([`ModelError::InvalidConfig`]).
    pub fn new(cfg: &NatureCnnConfig, vb: VarBuilder) -> std::result::Result<Self, ModelError> {
        let flat = cfg.flatten_size()?;
        let mut cin = cfg.in_channels;
        let mut convs = Vec::with_capacity(CONV_LAYERS.len());
        for (i, (&(cout, k, _), s)) in CONV_LAYERS.iter().zip(cfg.strides()).enumerate() {
            convs.push(Conv2d::new(cin, cout, k, s, 0, vb.pp(format!("conv{i}")))?.with_activation(Activation::Relu));
            cin = cout;
        }
        let convs: [Conv2d; 3] = convs
            .try_into()
            .map_err(|_| ModelError::InvalidConfig("Nature CNN: expected three convolutions".into()))?;
        Ok(Self {
            cfg: *cfg,
            convs,
            fc: dense_params(flat, FC_HIDDEN, vb.pp("fc"))?,
        })
    }

    /// The configuration the torso was built for.
    pub fn config(&self) -> &NatureCnnConfig {
        &self.cfg
    }

    /// Features (B, 512) of a batch of frame stacks (B, C, H, W), f32.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let c = &self.cfg;
        let (b, ch, h, w) = x.dims4()?;
        if (ch, h, w) != (c.in_channels, c.height, c.width) {
            bail!(
                "Nature CNN: expected (B, {}, {}, {}) frames, got {:?}",
                c.in_channels,
                c.height,
                c.width,
                x.dims()
            )
        }
        let mut h = x.clone();
        for conv in &self.convs {
            h = conv.forward(&h)?; // conv + bias + ReLU, fused
        }
        let h = h.reshape((b, ()))?; // (B, 64·h·w)
                                     // fc + ReLU as one op whose weight gradient comes out contiguous (see `ops::linear`).
        linear_fused(&h, &self.fc.0, &self.fc.1, Activation::Relu) // (B, 512)
    }
}

/// The Nature CNN torso with a dueling Q head; see the module doc for layers and weight names.
#[derive(Clone, Debug)]
pub struct NatureCnnDueling {
    torso: NatureCnnTorso,
    head: DuelingHead,
}

impl NatureCnnDueling {
    /// Builds the network for `cfg`, creating (or loading) its variables through `vb`.
    ///
    /// Errors with [`ModelError::InvalidConfig`] when the frame is too small for the three
    /// convolutions (below 22×22) or `cfg` has no channels or actions.
    pub fn new(cfg: &NatureCnnConfig, vb: VarBuilder) -> std::result::Result<Self, ModelError> {
        Ok(Self {
            torso: NatureCnnTorso::new(cfg, vb.clone())?,
            head: DuelingHead::new(FC_HIDDEN, HEAD_HIDDEN, cfg.num_actions, vb.pp("head"))?,
        })
    }

    /// The configuration the network was built for.
    pub fn config(&self) -> &NatureCnnConfig {
        self.torso.config()
    }
}

impl Module for NatureCnnDueling {
    /// Q-values (B, |A|) of a batch of frame stacks (B, C, H, W), f32.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.head.forward(&self.torso.forward(x)?) // (B, A)
    }
}

/// The Nature CNN torso with PPO's actor and critic ([`PpoHeads`] on the 512 features: two tanh
/// layers of 64 each, as the GAT's PPO network has): the paper's CNN baseline trained with PPO.
/// Weight names: the torso's, then `head.actor.{0,2,4}` and `head.critic.{0,2,4}`.
#[derive(Clone, Debug)]
pub struct NatureCnnPpo {
    torso: NatureCnnTorso,
    head: PpoHeads,
}

impl NatureCnnPpo {
    /// Builds the network for `cfg` under `vb` (errors as [`NatureCnnDueling::new`]).
    pub fn new(cfg: &NatureCnnConfig, vb: VarBuilder) -> std::result::Result<Self, ModelError> {
        Ok(Self {
            torso: NatureCnnTorso::new(cfg, vb.clone())?,
            head: PpoHeads::new(FC_HIDDEN, cfg.num_actions, vb.pp("head"))?,
        })
    }

    /// `(logits (B, |A|), value (B,))` of a batch of frame stacks (B, C, H, W).
    pub fn forward(&self, x: &Tensor) -> Result<(Tensor, Tensor)> {
        self.head.forward(&self.torso.forward(x)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::max_abs_diff;
    use candle_core::{DType, Device, Var};
    use candle_nn::VarMap;

    fn cfg(c: usize, hw: usize, a: usize) -> NatureCnnConfig {
        NatureCnnConfig {
            in_channels: c,
            height: hw,
            width: hw,
            num_actions: a,
        }
    }

    /// Deterministic values in [0, 1), like normalised pixels.
    fn frames(shape: &[usize]) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|i| ((i * 2_654_435_761) % 1000) as f32 / 1000.0).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn build(cfg: &NatureCnnConfig) -> (VarMap, NatureCnnDueling) {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let net = NatureCnnDueling::new(cfg, vb).unwrap();
        (vm, net)
    }

    #[test]
    fn flatten_sizes_follow_the_frame() {
        assert_eq!(cfg(4, 84, 3).feature_sizes().unwrap(), [(20, 20), (9, 9), (7, 7)]);
        assert_eq!(cfg(4, 84, 3).flatten_size().unwrap(), 3136);
        assert_eq!(cfg(4, 84, 3).strides(), [4, 2, 1]);
        // Smaller frames: first stride 2, so 48×48 ends on Nature's own 7×7 map.
        assert_eq!(cfg(12, 48, 3).strides(), [2, 2, 1]);
        assert_eq!(cfg(12, 48, 3).feature_sizes().unwrap(), [(21, 21), (9, 9), (7, 7)]);
        assert_eq!(cfg(12, 48, 3).flatten_size().unwrap(), 3136);
        assert_eq!(cfg(1, 36, 2).flatten_size().unwrap(), 64 * 4 * 4);
        for bad in [cfg(4, 21, 3), cfg(4, 7, 3), cfg(0, 84, 3), cfg(4, 84, 0)] {
            let err = bad.flatten_size().unwrap_err();
            assert!(matches!(err, ModelError::InvalidConfig(_)), "{err}");
        }
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let err = NatureCnnDueling::new(&cfg(4, 21, 3), vb).unwrap_err().to_string();
        assert!(err.contains("at least 22x22"), "{err}");
    }

    #[test]
    fn output_shapes_and_weight_names() {
        let (vm, net) = build(&cfg(4, 84, 5));
        assert_eq!(net.forward(&frames(&[2, 4, 84, 84])).unwrap().dims(), &[2, 5]);
        assert!(net.forward(&frames(&[2, 3, 84, 84])).is_err());
        let mut names: Vec<String> = vm.data().lock().unwrap().keys().cloned().collect();
        names.sort();
        let mut expected: Vec<String> = ["conv0", "conv1", "conv2", "fc"]
            .iter()
            .chain(&["head.advantage.0", "head.advantage.2", "head.value.0", "head.value.2"])
            .flat_map(|p| [format!("{p}.bias"), format!("{p}.weight")])
            .collect();
        expected.sort();
        assert_eq!(names, expected);
        let fc = vm.data().lock().unwrap()["fc.weight"].dims().to_vec();
        assert_eq!(fc, [512, 3136]);

        let (_, net) = build(&cfg(12, 48, 3));
        assert_eq!(net.forward(&frames(&[3, 12, 48, 48])).unwrap().dims(), &[3, 3]);
    }

    #[test]
    fn forward_matches_a_reference_built_on_candle_ops() {
        let (vm, net) = build(&cfg(3, 48, 4));
        let x = frames(&[2, 3, 48, 48]);
        let q = net.forward(&x).unwrap();
        // The same network from the named variables, with candle's conv2d and the dueling formula.
        let var = |n: &str| vm.data().lock().unwrap()[n].as_tensor().clone();
        let lin = |h: &Tensor, p: &str| {
            h.matmul(&var(&format!("{p}.weight")).t().unwrap())
                .unwrap()
                .broadcast_add(&var(&format!("{p}.bias")))
                .unwrap()
        };
        let leaky = |h: Tensor| h.maximum(&h.affine(0.01, 0.0).unwrap()).unwrap();
        let mut h = x.clone();
        for (i, (&(cout, _, _), stride)) in CONV_LAYERS.iter().zip(net.config().strides()).enumerate() {
            let (w, b) = (var(&format!("conv{i}.weight")), var(&format!("conv{i}.bias")));
            h = h.conv2d(&w, 0, stride, 1, 1).unwrap();
            h = h
                .broadcast_add(&b.reshape((1, cout, 1, 1)).unwrap())
                .unwrap()
                .relu()
                .unwrap();
        }
        let h = lin(&h.reshape((2, ())).unwrap(), "fc").relu().unwrap();
        let v = lin(&leaky(lin(&h, "head.value.0")), "head.value.2");
        let a = lin(&leaky(lin(&h, "head.advantage.0")), "head.advantage.2");
        let reference = a
            .broadcast_sub(&a.mean_keepdim(1).unwrap())
            .unwrap()
            .broadcast_add(&v)
            .unwrap();
        assert!(max_abs_diff(&q, &reference) < 1e-4);
    }

    #[test]
    fn every_variable_gets_a_nonzero_gradient() {
        let (vm, net) = build(&cfg(4, 48, 3));
        let q = net.forward(&frames(&[4, 4, 48, 48])).unwrap();
        // A DQN-like loss: one action's Q per sample (a plain sum would cancel the advantage).
        let pick = Tensor::new(
            &[[1f32, 0., 0.], [0., 1., 0.], [0., 0., 1.], [1., 0., 0.]],
            &Device::Cpu,
        )
        .unwrap();
        let loss = q.mul(&pick).unwrap().sum_all().unwrap().sqr().unwrap();
        let grads = loss.backward().unwrap();
        let vars: Vec<(String, Var)> = vm
            .data()
            .lock()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        assert_eq!(vars.len(), 16);
        for (name, var) in vars {
            let g = grads.get(&var).unwrap_or_else(|| panic!("{name}: no gradient"));
            let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(norm > 0.0, "{name}: zero gradient");
        }
    }

    #[test]
    fn the_ppo_network_shares_the_torso_and_every_variable_learns() {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let net = NatureCnnPpo::new(&cfg(12, 48, 3), vb).unwrap();
        crate::init::reseed(&vm, 7).unwrap();
        let (logits, value) = net.forward(&frames(&[4, 12, 48, 48])).unwrap();
        assert_eq!((logits.dims(), value.dims()), (&[4, 3][..], &[4][..]));
        assert!(
            net.forward(&frames(&[1, 4, 48, 48])).is_err(),
            "wrong channel count refused"
        );
        let mut names: Vec<String> = vm.data().lock().unwrap().keys().cloned().collect();
        names.sort();
        let mut expected: Vec<String> = ["conv0", "conv1", "conv2", "fc"]
            .iter()
            .map(|p| p.to_string())
            .chain(
                ["actor", "critic"]
                    .iter()
                    .flat_map(|h| (0..3).map(move |k| format!("head.{h}.{}", 2 * k))),
            )
            .flat_map(|p| [format!("{p}.bias"), format!("{p}.weight")])
            .collect();
        expected.sort();
        assert_eq!(names, expected);
        // Log-likelihood of one action per sample plus the values: every variable gets a gradient.
        let pick = Tensor::new(
            &[[1f32, 0., 0.], [0., 1., 0.], [0., 0., 1.], [1., 0., 0.]],
            &Device::Cpu,
        )
        .unwrap();
        let log_p = candle_nn::ops::log_softmax(&logits, 1).unwrap();
        let loss = (log_p.mul(&pick).unwrap().sum_all().unwrap() + value.sqr().unwrap().sum_all().unwrap()).unwrap();
        let grads = loss.backward().unwrap();
        for (name, var) in vm.data().lock().unwrap().iter() {
            let g = grads.get(var).unwrap_or_else(|| panic!("{name}: no gradient"));
            let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(norm > 0.0, "{name}: zero gradient");
        }
    }
}
