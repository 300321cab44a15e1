//! The two ORLA policy networks: GAT encoder + dueling head (DQN) and GAT encoder + actor/critic (PPO).
//!
//! Both take a padded batch of symbolic-state graphs, `x` `(B, N, F)` and `mask` `(B, N)`, and
//! share [`GatEncoder`]. The variable names below are the stable weight names: they are the keys
//! of checkpoints and of the weights the learner broadcasts (`crate::io`), so renaming one is a
//! format change. With the default config (2 layers, 1 head, concat), `k` ∈ {0, 1}:
//!
//! | name | shape |
//! |---|---|
//! | `encoder.gat{k}.lin.weight` | `(hidden, F)` for k = 0, `(hidden, hidden)` after |
//! | `encoder.gat{k}.att_src`, `encoder.gat{k}.att_dst` | `(heads, hidden/heads)` |
//! | `encoder.gat{k}.bias` | `(hidden)` |
//! | DQN: `head.value.0.weight` / `.bias` | `(128, hidden)` / `(128)` |
//! | DQN: `head.value.2.weight` / `.bias` | `(1, 128)` / `(1)` |
//! | DQN: `head.advantage.0.weight` / `.bias` | `(128, hidden)` / `(128)` |
//! | DQN: `head.advantage.2.weight` / `.bias` | `(A, 128)` / `(A)` |
//! | PPO: `head.actor.{0,2,4}.weight` / `.bias` | `(64, hidden)`, `(64, 64)`, `(A, 64)` |
//! | PPO: `head.critic.{0,2,4}.weight` / `.bias` | `(64, hidden)`, `(64, 64)`, `(1, 64)` |
//!
//! Building a model draws candle's unseeded initial values; call [`crate::reseed`] on its
//! `VarMap` right after for reproducible, PyTorch/PyG-style initial weights.

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

use crate::gat::{GatConfig, GatEncoder};
use crate::heads::{DuelingHead, PpoHeads};

/// Hidden width of the dueling value and advantage MLPs (paper A.1: 128 units).
pub const DUELING_HIDDEN: usize = 128;

/// GAT encoder + dueling Q head.
#[derive(Debug, Clone)]
pub struct GatDuelingDqn {
    /// The GAT backbone (`encoder.*`).
    pub encoder: GatEncoder,
    /// The dueling decoder (`head.*`).
    pub head: DuelingHead,
}

impl GatDuelingDqn {
    /// Builds the network under `vb` (`encoder.*`, `head.*`).
    pub fn new(cfg: &GatConfig, num_actions: usize, vb: VarBuilder) -> Result<Self> {
        let encoder = GatEncoder::new(cfg, vb.pp("encoder"))?;
        let head = DuelingHead::new(cfg.hidden, DUELING_HIDDEN, num_actions, vb.pp("head"))?;
        Ok(Self { encoder, head })
    }

    /// `x` `(B, N, F)`, `mask` `(B, N)` → `Q` `(B, |A|)`.
    pub fn forward(&self, x: &Tensor, mask: &Tensor) -> Result<Tensor> {
        self.head.forward(&self.encoder.forward(x, mask)?)
    }
}

/// GAT encoder + PPO actor and critic.
#[derive(Debug, Clone)]
pub struct GatPpo {
    /// The GAT backbone (`encoder.*`).
    pub encoder: GatEncoder,
    /// Actor and critic (`head.*`).
    pub head: PpoHeads,
}

impl GatPpo {
    /// Builds the network under `vb` (`encoder.*`, `head.*`).
    pub fn new(cfg: &GatConfig, num_actions: usize, vb: VarBuilder) -> Result<Self> {
        let encoder = GatEncoder::new(cfg, vb.pp("encoder"))?;
        let head = PpoHeads::new(cfg.hidden, num_actions, vb.pp("head"))?;
        Ok(Self { encoder, head })
    }

    /// `x` `(B, N, F)`, `mask` `(B, N)` → (`logits` `(B, |A|)`, `value` `(B,)`).
    pub fn forward(&self, x: &Tensor, mask: &Tensor) -> Result<(Tensor, Tensor)> {
        self.head.forward(&self.encoder.forward(x, mask)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gat::GatEncoder;
    use crate::init::{reseed, sorted_vars};
    use candle_core::{DType, Device};
    use candle_nn::VarMap;
    use rand::{rngs::SmallRng, Rng, SeedableRng};

    const F: usize = 7;

    fn cfg() -> GatConfig {
        GatConfig {
            in_dim: F,
            hidden: 16,
            ..Default::default()
        }
    }

    fn dqn(cfg: &GatConfig, seed: u64) -> (VarMap, GatDuelingDqn) {
        let vm = VarMap::new();
        let net = GatDuelingDqn::new(cfg, 3, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
        reseed(&vm, seed).unwrap();
        (vm, net)
    }

    /// `counts[b]` real nodes of random features in graph b, padded to `n` with garbage (not zeros,
    /// so a masking bug shows).
    fn batch(counts: &[usize], n: usize, seed: u64) -> (Tensor, Tensor, Vec<Vec<f32>>) {
        let mut rng = SmallRng::seed_from_u64(seed);
        let mut x = Vec::new();
        let mut m = Vec::new();
        let mut real = Vec::new();
        for &c in counts {
            for i in 0..n {
                let row: Vec<f32> = (0..F).map(|_| rng.random_range(-1.0..1.0)).collect();
                if i < c {
                    real.push(row.clone());
                    x.extend(row);
                } else {
                    x.extend(row.iter().map(|v| 50.0 * v));
                }
                m.push(if i < c { 1f32 } else { 0.0 });
            }
        }
        let b = counts.len();
        (
            Tensor::from_vec(x, (b, n, F), &Device::Cpu).unwrap(),
            Tensor::from_vec(m, (b, n), &Device::Cpu).unwrap(),
            real,
        )
    }

    fn assert_all_vars_get_gradients(vm: &VarMap, loss: &Tensor) {
        let grads = loss.backward().unwrap();
        for (name, var) in sorted_vars(vm) {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{name}: no gradient"));
            let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(norm > 0.0 && norm.is_finite(), "{name}: gradient norm {norm}");
        }
    }

    // Printed by `models/reference/gat_reference.py`: two PyG `GATConv` layers (3 -> 4 -> 4, one
    // head) with ELU, a per-graph max-pool (graphs of 3 and 2 nodes, PyG batching), then the
    // dueling MLPs (hidden 5, LeakyReLU 0.01), 2 actions.
    const DQN_X: [f32; 15] = [
        0.6578, -0.0423, 0.458, 0.1448, -1.4195, 2.0439, 0.9638, 0.3278, -1.4442, -1.3835, -0.7987, -0.9276, 0.7749,
        1.2369, -0.7699,
    ];
    #[allow(clippy::approx_constant)] // -0.7071 is a rounded random draw, not 1/sqrt(2)
    const G0_LIN: [f32; 12] = [
        -0.0343, -1.1291, 0.4223, -0.6322, -0.2271, -0.0866, -0.6174, -0.7071, -0.778, -0.2104, -0.2437, 0.1856,
    ];
    const G0_ATT_SRC: [f32; 4] = [0.4216, -0.2521, 0.0756, 0.3301];
    const G0_ATT_DST: [f32; 4] = [0.4069, -0.0406, -0.0791, 0.2839];
    const G0_BIAS: [f32; 4] = [-0.0713, 0.0552, 0.2068, -0.2109];
    const G1_LIN: [f32; 16] = [
        -0.0978, 0.0805, 0.4334, 0.1146, 0.1164, 0.0182, 0.2035, 0.6258, -0.0141, 0.0257, -0.2576, -0.9442, -0.0022,
        -1.1116, 0.37, -0.358,
    ];
    const G1_ATT_SRC: [f32; 4] = [0.1936, 0.8656, 0.8952, 0.4385];
    const G1_ATT_DST: [f32; 4] = [-0.1001, 0.6304, 0.6753, -0.499];
    const G1_BIAS: [f32; 4] = [-0.0314, 0.0965, -0.1409, -0.0816];
    const V0_W: [f32; 20] = [
        -0.1408, -0.515, -0.3442, -0.0167, 0.3114, 0.9175, -0.4768, -0.409, 0.1802, -0.8073, -1.2367, 0.0181, 0.2106,
        0.8726, 0.0072, 0.4218, 0.3414, 1.6972, -0.8344, 0.2554,
    ];
    const V0_B: [f32; 5] = [0.027, -0.0234, -0.0156, 0.0622, 0.0536];
    const V2_W: [f32; 5] = [-0.1361, 0.2576, 0.6652, 0.8566, 0.0694];
    const V2_B: [f32; 1] = [-0.0029];
    const A0_W: [f32; 20] = [
        -0.0409, -0.1747, 0.1012, -0.1442, -0.5228, 0.3505, 1.055, -0.562, 0.3804, -1.3177, 0.2716, -0.0536, 0.6513,
        0.5478, -0.4302, 0.3209, 0.1085, 0.2637, -0.6386, -0.057,
    ];
    const A0_B: [f32; 5] = [0.0142, -0.0108, 0.1158, -0.2469, 0.1593];
    const A2_W: [f32; 10] = [
        -0.4567, 0.5509, -0.1317, -0.1733, 1.1902, -0.0211, -0.4872, 0.2488, 0.0301, -0.2629,
    ];
    const A2_B: [f32; 2] = [-0.0381, 0.1241];
    const DQN_Q: [f32; 4] = [0.4492804, 0.07169664, 0.6170564, 0.3349035];

    #[test]
    fn dueling_dqn_matches_pyg_reference() {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let cfg = GatConfig {
            in_dim: 3,
            hidden: 4,
            ..Default::default()
        };
        let net = GatDuelingDqn {
            encoder: GatEncoder::new(&cfg, vb.pp("encoder")).unwrap(),
            head: DuelingHead::new(4, 5, 2, vb.pp("head")).unwrap(),
        };
        let params: [(&str, &[f32]); 16] = [
            ("encoder.gat0.lin.weight", &G0_LIN),
            ("encoder.gat0.att_src", &G0_ATT_SRC),
            ("encoder.gat0.att_dst", &G0_ATT_DST),
            ("encoder.gat0.bias", &G0_BIAS),
            ("encoder.gat1.lin.weight", &G1_LIN),
            ("encoder.gat1.att_src", &G1_ATT_SRC),
            ("encoder.gat1.att_dst", &G1_ATT_DST),
            ("encoder.gat1.bias", &G1_BIAS),
            ("head.value.0.weight", &V0_W),
            ("head.value.0.bias", &V0_B),
            ("head.value.2.weight", &V2_W),
            ("head.value.2.bias", &V2_B),
            ("head.advantage.0.weight", &A0_W),
            ("head.advantage.0.bias", &A0_B),
            ("head.advantage.2.weight", &A2_W),
            ("head.advantage.2.bias", &A2_B),
        ];
        let vars = sorted_vars(&vm);
        assert_eq!(vars.len(), params.len());
        for (name, values) in params {
            let (_, var) = vars.iter().find(|(n, _)| n == name).unwrap();
            var.set(&Tensor::from_slice(values, var.shape(), &Device::Cpu).unwrap())
                .unwrap();
        }
        // Graph 0: nodes 0-2; graph 1: nodes 3-4 and a pad; N = 3.
        let mut x = DQN_X[..9].to_vec();
        x.extend_from_slice(&DQN_X[9..]);
        x.extend([4.0, -4.0, 4.0]);
        let x = Tensor::from_vec(x, (2, 3, 3), &Device::Cpu).unwrap();
        let m = Tensor::from_slice(&[1f32, 1., 1., 1., 1., 0.], (2, 3), &Device::Cpu).unwrap();
        crate::fused::on_both_paths(|path| {
            let q = net
                .forward(&x, &m)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            for (k, (g, w)) in q.iter().zip(DQN_Q).enumerate() {
                assert!((g - w).abs() < 1e-5, "{path}: q[{k}]: {g} vs {w}");
            }
        });
    }

    /// Values and every variable's gradient of `loss(x, mask)`, as flat vectors.
    fn values_and_grads(vm: &VarMap, out: &Tensor, loss: &Tensor) -> Vec<(String, Vec<f32>)> {
        let grads = loss.backward().unwrap();
        let mut all = vec![(
            "output".to_string(),
            out.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        )];
        for (name, var) in sorted_vars(vm) {
            if let Some(g) = grads.get(var.as_tensor()) {
                all.push((name, g.flatten_all().unwrap().to_vec1::<f32>().unwrap()));
            }
        }
        all
    }

    fn assert_close(fused: &[(String, Vec<f32>)], plain: &[(String, Vec<f32>)]) {
        for ((name, a), (_, b)) in fused.iter().zip(plain) {
            let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-3);
            for (k, (x, y)) in a.iter().zip(b).enumerate() {
                assert!((x - y).abs() <= 1e-4 * scale, "{name}[{k}]: fused {x} vs plain {y}");
            }
        }
    }

    /// The encoder's packed forward (real nodes only) gives the padded layers' global embedding
    /// and the same gradient to every variable (bit for bit without padding, where the ops are the
    /// same; to rounding with it, the matmuls running on fewer rows): padding costs nothing and
    /// changes nothing. Graphs of 3, 6, 1, 4 and 0 nodes padded to 6 with garbage, a mask with a hole
    /// (real nodes need not come first), and a batch without any padding.
    #[test]
    fn packed_encoder_equals_the_padded_layers_in_values_and_every_gradient() {
        let (x, m, _) = batch(&[3, 6, 1, 4, 0], 6, 31);
        let holed = Tensor::from_slice(&[1f32, 0., 1., 0., 0., 1.], (1, 6), &Device::Cpu).unwrap();
        let x_holed = x.narrow(0, 1, 1).unwrap();
        let (x_full, m_full, _) = batch(&[4; 3], 4, 32);
        for (heads, concat) in [(1, true), (2, true), (2, false)] {
            let (vm, net) = dqn(&GatConfig { heads, concat, ..cfg() }, 33);
            for (x, m) in [(&x, &m), (&x_holed, &holed), (&x_full, &m_full)] {
                let w = Tensor::rand(-1f32, 1., (m.dim(0).unwrap(), 16), &Device::Cpu).unwrap();
                let run = |ge: Tensor| {
                    let loss = ge.broadcast_mul(&w).unwrap().sum_all().unwrap();
                    values_and_grads(&vm, &ge, &loss)
                };
                let packed = run(net.encoder.forward(x, m).unwrap());
                let padded =
                    run(crate::fused::masked_max_pool(&net.encoder.node_embeddings(x, m).unwrap(), m).unwrap());
                assert_eq!(packed.len(), padded.len());
                assert!(packed.len() > 1, "the encoder's variables get gradients");
                if std::ptr::eq(m, &m_full) {
                    assert_eq!(
                        packed, padded,
                        "heads {heads}, concat {concat}: no padding, the same ops"
                    );
                } else {
                    // The matmuls run on fewer rows, which can round the last bit differently.
                    assert_close(&packed, &padded);
                }
            }
        }
    }

    /// The fused CPU kernels against the plain candle composition, values and every gradient.
    ///
    /// Through the encoder's node embeddings (real rows, random weighting) and, separately, through
    /// the heads: the max-pool is left out because a GAT on a complete graph often gives several
    /// nodes identical embeddings (when every score is positive, all nodes attend alike), and on
    /// such ties candle's `max` backward hands the full gradient to every tied node while the
    /// fused pool (like PyTorch) hands it to one. The pool itself is checked in `fused.rs`.
    #[test]
    fn fused_kernels_match_plain_candle_ops_end_to_end() {
        let (x, m, _) = batch(&[3, 6, 1, 4, 0], 6, 22);
        let w = batch(&[6; 5], 6, 23)
            .0
            .narrow(2, 0, 1)
            .unwrap()
            .broadcast_mul(&m.unsqueeze(2).unwrap())
            .unwrap();
        for (heads, concat) in [(1, true), (2, true), (2, false)] {
            let (vm, net) = dqn(&GatConfig { heads, concat, ..cfg() }, 21);
            let run = || {
                let h = net.encoder.node_embeddings(&x, &m).unwrap(); // (B, N, hidden)
                let loss = h.broadcast_mul(&w).unwrap().sqr().unwrap().sum_all().unwrap();
                let real = h.broadcast_mul(&m.unsqueeze(2).unwrap()).unwrap(); // pads differ on purpose
                let mut all = values_and_grads(&vm, &real, &loss);
                all.retain(|(n, _)| !n.starts_with("head."));
                all
            };
            let fused = run();
            assert_close(&fused, &crate::fused::with_plain_ops(run));
        }
        let ge = batch(&[4; 3], 16, 24).0.narrow(2, 0, 1).unwrap().squeeze(2).unwrap(); // (3, 16)
        let (vm, net) = dqn(&cfg(), 25);
        let run = || {
            let q = net.head.forward(&ge).unwrap();
            let mut all = values_and_grads(&vm, &q, &q.sqr().unwrap().sum_all().unwrap());
            all.retain(|(n, _)| !n.starts_with("encoder."));
            all
        };
        let fused = run();
        assert_close(&fused, &crate::fused::with_plain_ops(run));
        let vm = VarMap::new();
        let net = GatPpo::new(&cfg(), 3, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
        reseed(&vm, 26).unwrap();
        let run = || {
            let (logits, value) = net.head.forward(&ge).unwrap();
            let loss = (logits.sqr().unwrap().sum_all().unwrap() + value.sqr().unwrap().sum_all().unwrap()).unwrap();
            let mut all = values_and_grads(&vm, &logits, &loss);
            all.retain(|(n, _)| !n.starts_with("encoder."));
            all
        };
        let fused = run();
        assert_close(&fused, &crate::fused::with_plain_ops(run));
    }

    #[test]
    fn every_dqn_variable_gets_a_gradient() {
        for heads in [1, 2] {
            let cfg = GatConfig { heads, ..cfg() };
            let (vm, net) = dqn(&cfg, 0);
            assert_eq!(sorted_vars(&vm).len(), 16);
            let (x, m, _) = batch(&[3, 6, 1, 4], 6, 1);
            let q = net.forward(&x, &m).unwrap();
            assert_eq!(q.dims(), &[4, 3]);
            assert_all_vars_get_gradients(&vm, &q.sqr().unwrap().sum_all().unwrap());
        }
    }

    #[test]
    fn every_ppo_variable_gets_a_gradient() {
        let vm = VarMap::new();
        let net = GatPpo::new(&cfg(), 3, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
        reseed(&vm, 0).unwrap();
        let (x, m, _) = batch(&[3, 6, 2], 6, 2);
        let (logits, value) = net.forward(&x, &m).unwrap();
        assert_eq!((logits.dims(), value.dims()), (&[3, 3][..], &[3][..]));
        let loss = (logits.sqr().unwrap().sum_all().unwrap() + value.sqr().unwrap().sum_all().unwrap()).unwrap();
        assert_all_vars_get_gradients(&vm, &loss);
    }

    #[test]
    fn padding_does_not_change_the_output() {
        for concat in [true, false] {
            let cfg = GatConfig {
                heads: 2,
                concat,
                ..cfg()
            };
            let (_, net) = dqn(&cfg, 3);
            let counts = [2, 5, 6, 1];
            let (x6, m6, real6) = batch(&counts, 6, 4);
            // The same real nodes padded to 9 with different garbage.
            let (x9, m9, _) = batch(&counts, 9, 5);
            let x9 = {
                let mut v = x9.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                let mut it = real6.iter();
                for (b, &c) in counts.iter().enumerate() {
                    for i in 0..c {
                        v[(b * 9 + i) * F..(b * 9 + i + 1) * F].copy_from_slice(it.next().unwrap());
                    }
                }
                Tensor::from_vec(v, (4, 9, F), &Device::Cpu).unwrap()
            };
            let q6 = net.forward(&x6, &m6).unwrap().to_vec2::<f32>().unwrap();
            let q9 = net.forward(&x9, &m9).unwrap().to_vec2::<f32>().unwrap();
            for (a, b) in q6.iter().flatten().zip(q9.iter().flatten()) {
                assert!((a - b).abs() < 1e-5, "concat {concat}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn permuting_real_nodes_does_not_change_the_output() {
        let (_, net) = dqn(&GatConfig { heads: 2, ..cfg() }, 6);
        let (x, m, _) = batch(&[5], 6, 7);
        let perm = [3usize, 0, 4, 1, 2, 5]; // the pad stays last
        let idx = Tensor::from_vec(perm.iter().map(|&p| p as u32).collect::<Vec<_>>(), 6, &Device::Cpu).unwrap();
        let xp = x.index_select(&idx, 1).unwrap();
        let mp = m.index_select(&idx, 1).unwrap();
        let q = net.forward(&x, &m).unwrap().to_vec2::<f32>().unwrap();
        let qp = net.forward(&xp, &mp).unwrap().to_vec2::<f32>().unwrap();
        for (a, b) in q[0].iter().zip(&qp[0]) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }

    #[test]
    fn empty_graph_gives_zero_embedding_and_finite_q() {
        let (vm, net) = dqn(&cfg(), 8);
        let (x, _, _) = batch(&[0, 3], 4, 9);
        let m = Tensor::from_slice(&[0f32, 0., 0., 0., 1., 1., 1., 0.], (2, 4), &Device::Cpu).unwrap();
        let ge = net.encoder.forward(&x, &m).unwrap().to_vec2::<f32>().unwrap();
        assert!(ge[0].iter().all(|&v| v == 0.0), "{:?}", ge[0]);
        assert!(ge[1].iter().all(|v| v.is_finite()) && ge[1].iter().any(|&v| v != 0.0));
        let q = net.forward(&x, &m).unwrap();
        assert!(q
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .all(|v| v.is_finite()));
        // Gradients stay finite too.
        let grads = q.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        for (name, var) in sorted_vars(&vm) {
            let g = grads
                .get(var.as_tensor())
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            assert!(g.iter().all(|v| v.is_finite()), "{name}");
        }
    }

    #[test]
    fn same_seed_same_outputs_different_seed_different() {
        let (x, m, _) = batch(&[3, 4], 5, 10);
        let q = |seed| {
            dqn(&cfg(), seed)
                .1
                .forward(&x, &m)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
        };
        assert_eq!(q(11), q(11));
        assert_ne!(q(11), q(12));
    }

    #[test]
    fn weight_names_are_the_documented_ones() {
        let (vm, _) = dqn(
            &GatConfig {
                in_dim: F,
                ..Default::default()
            },
            0,
        );
        let got: Vec<(String, Vec<usize>)> = sorted_vars(&vm)
            .into_iter()
            .map(|(n, v)| (n, v.dims().to_vec()))
            .collect();
        let want: Vec<(String, Vec<usize>)> = [
            ("encoder.gat0.att_dst", vec![1, 128]),
            ("encoder.gat0.att_src", vec![1, 128]),
            ("encoder.gat0.bias", vec![128]),
            ("encoder.gat0.lin.weight", vec![128, F]),
            ("encoder.gat1.att_dst", vec![1, 128]),
            ("encoder.gat1.att_src", vec![1, 128]),
            ("encoder.gat1.bias", vec![128]),
            ("encoder.gat1.lin.weight", vec![128, 128]),
            ("head.advantage.0.bias", vec![128]),
            ("head.advantage.0.weight", vec![128, 128]),
            ("head.advantage.2.bias", vec![3]),
            ("head.advantage.2.weight", vec![3, 128]),
            ("head.value.0.bias", vec![128]),
            ("head.value.0.weight", vec![128, 128]),
            ("head.value.2.bias", vec![1]),
            ("head.value.2.weight", vec![1, 128]),
        ]
        .into_iter()
        .map(|(n, s)| (n.to_string(), s))
        .collect();
        assert_eq!(got, want);
    }
}
