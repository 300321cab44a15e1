//! The GAT backbone of ORLA (paper §3.3 "Backbone Network", appendix A.1).
//!
//! A symbolic state is a set of object nodes with numeric features; ORLA runs a two-layer graph
//! attention network over the fully connected graph of the objects and max-pools the node
//! embeddings into one 128-d global embedding `ge`, which the RL heads decode.
//!
//! Batches come dense: `x` is `(B, N, F)` with every graph padded to `N` nodes and `mask` `(B, N)`
//! holding 1.0 for real nodes and 0.0 for padding. On the CPU the encoder first packs the real
//! nodes into a `(T, F)` matrix (`crate::fused::NodeRows`), so a batch of unequal graphs costs its
//! real nodes, not `B·N`; a layer is then one matmul for all heads, one fused kernel
//! (`crate::fused::gat_attention_rows`: scores, LeakyReLU, softmax and aggregation within each
//! graph) and one for bias + ELU; candle's CPU backend costs per op, not per flop, at these sizes.
//! Off-CPU the padded batch runs as plain candle ops (`(B, H, N, N)` score tensors, pads at −1e9
//! before the softmax); tests hold both paths to the same values and gradients, the packed one to
//! the padded one, and the plain one to PyTorch Geometric.
//!
//! Semantics follow PyTorch Geometric's `GATConv` on the complete graph with self loops
//! (`add_self_loops=True`, dropout 0), which is also the dense form of the PyTorch peer benchmark
//! that `orla bench learner --peer` runs:
//!
//! ```text
//! Wh_i   = W x_i                                    (per head, no bias in the linear)
//! e_ij   = LeakyReLU_0.2(a_dst · Wh_i + a_src · Wh_j)   for every real node j, i itself included
//! α_ij   = softmax_j(e_ij)                          (padded j excluded: weight exactly 0)
//! out_i  = ‖_heads Σ_j α_ij Wh_j  (concat)   or   mean_heads Σ_j α_ij Wh_j,   then + bias
//! ```
//!
//! Between layers, and after the last one, the encoder applies ELU, as the peer does
//! (`h = elu(g1(x)); h = elu(g2(h))`); the paper does not name the activation. The global
//! embedding is the feature-wise max over the real nodes only; a graph with no real node at all
//! gets an all-zero embedding (no NaN, no −1e9 leaking out).
//!
//! Variable names (under the encoder's `VarBuilder` prefix, `k` = layer index from 0):
//! `gat{k}.lin.weight` `(H·O, F_in)`, `gat{k}.att_src` `(H, O)`, `gat{k}.att_dst` `(H, O)`,
//! `gat{k}.bias` `(H·O)` with concat or `(O)` with averaging. PyG stores the attention vectors as
//! `(1, H, O)`; the values are the same.

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;

use crate::error::ModelError;
use crate::fused::{self, Act, NodeRows};

pub use crate::fused::PAD_NEG;

/// Slope of the attention LeakyReLU (PyG's `negative_slope` default).
pub const ATTENTION_SLOPE: f64 = 0.2;

/// Configuration of the GAT encoder.
#[derive(Debug, Clone, PartialEq)]
pub struct GatConfig {
    /// Node feature size F.
    pub in_dim: usize,
    /// Width of every layer's output and of the global embedding (paper: 128).
    pub hidden: usize,
    /// Attention heads per layer (default 1).
    pub heads: usize,
    /// Concatenate the heads (each then has `hidden / heads` channels) instead of averaging them
    /// (each then has `hidden` channels).
    pub concat: bool,
    /// Number of GAT layers (paper: 2).
    pub layers: usize,
}

impl Default for GatConfig {
    /// `in_dim` 0 (set it to the feature size), hidden 128, one head, concat, two layers.
    fn default() -> Self {
        Self {
            in_dim: 0,
            hidden: 128,
            heads: 1,
            concat: true,
            layers: 2,
        }
    }
}

impl GatConfig {
    /// Checks the sizes: everything positive, and `hidden` divisible by `heads` when concatenating.
    pub fn validate(&self) -> std::result::Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::InvalidConfig(m));
        if self.in_dim == 0 || self.hidden == 0 || self.heads == 0 || self.layers == 0 {
            return bad(format!("in_dim, hidden, heads and layers must be positive: {self:?}"));
        }
        if self.concat && !self.hidden.is_multiple_of(self.heads) {
            return bad(format!(
                "hidden {} is not divisible by heads {} (concat)",
                self.hidden, self.heads
            ));
        }
        Ok(())
    }

    /// Channels per head.
    pub fn head_dim(&self) -> usize {
        if self.concat {
            self.hidden / self.heads
        } else {
            self.hidden
        }
    }
}

/// One dense, batched GAT layer with PyG `GATConv` semantics (see the module doc).
#[derive(Debug, Clone)]
pub struct GatLayer {
    /// `(H·O, F_in)`, PyTorch `Linear` layout.
    lin: Tensor,
    /// `(H, O)`.
    att_src: Tensor,
    /// `(H, O)`.
    att_dst: Tensor,
    /// `(H·O)` or `(O)`.
    bias: Tensor,
    heads: usize,
    head_dim: usize,
    concat: bool,
}

impl GatLayer {
    /// A layer from `in_dim` features to `heads` heads of `head_dim` channels, concatenated
    /// (`heads·head_dim` outputs) or averaged (`head_dim` outputs).
    pub fn new(in_dim: usize, head_dim: usize, heads: usize, concat: bool, vb: VarBuilder) -> Result<Self> {
        let init = candle_nn::init::DEFAULT_KAIMING_UNIFORM;
        let lin = vb
            .pp("lin")
            .get_with_hints((heads * head_dim, in_dim), "weight", init)?;
        let att_src = vb.get_with_hints((heads, head_dim), "att_src", init)?;
        let att_dst = vb.get_with_hints((heads, head_dim), "att_dst", init)?;
        let out = if concat { heads * head_dim } else { head_dim };
        let bias = vb.get_with_hints(out, "bias", candle_nn::Init::Const(0.0))?;
        Ok(Self {
            lin,
            att_src,
            att_dst,
            bias,
            heads,
            head_dim,
            concat,
        })
    }

    /// Output width: `heads·head_dim` with concat, `head_dim` when averaging.
    pub fn out_dim(&self) -> usize {
        if self.concat {
            self.heads * self.head_dim
        } else {
            self.head_dim
        }
    }

    /// `x` `(B, N, F_in)`, `mask` `(B, N)` (1.0 real, 0.0 pad) → `(B, N, out_dim)`.
    ///
    /// Padded nodes get outputs too (they attend to the real nodes) but never act as neighbours,
    /// so they cannot change a real node's output.
    pub fn forward(&self, x: &Tensor, mask: &Tensor) -> Result<Tensor> {
        self.forward_act(x, mask, Act::Identity)
    }

    /// [`GatLayer::forward`] followed by `act`, fused with the bias.
    fn forward_act(&self, x: &Tensor, mask: &Tensor, act: Act) -> Result<Tensor> {
        let (b, n, f) = x.dims3()?;
        let (h, o) = (self.heads, self.head_dim);
        // All heads in one matmul.
        let wh = x.reshape((b * n, f))?.matmul(&self.lin.t()?)?.reshape((b, n, h, o))?; // (B, N, H, O)
        let out = fused::gat_attention(&wh, &self.att_src, &self.att_dst, mask, self.concat, ATTENTION_SLOPE)?; // (B, N, out_dim)
        fused::bias_act(&out, &self.bias, act)
    }

    /// The layer and `act` on packed node rows (CPU): `x (T, F_in)`, the graphs of `nodes` →
    /// `(T, out_dim)`. The matmul and the attention cost the real nodes only.
    fn forward_rows(&self, x: &Tensor, nodes: &NodeRows, act: Act) -> Result<Tensor> {
        let t = x.dim(0)?;
        let wh = x.matmul(&self.lin.t()?)?.reshape((t, self.heads, self.head_dim))?; // (T, H, O)
        let out = fused::gat_attention_rows(&wh, &self.att_src, &self.att_dst, nodes, self.concat, ATTENTION_SLOPE)?;
        fused::bias_act(&out, &self.bias, act)
    }
}

/// The GAT encoder: `layers` GAT layers with ELU, then a max-pool over the real nodes.
#[derive(Debug, Clone)]
pub struct GatEncoder {
    layers: Vec<GatLayer>,
    cfg: GatConfig,
}

impl GatEncoder {
    /// Builds the layers `gat0`, `gat1`, ... under `vb`; errors on an invalid config.
    pub fn new(cfg: &GatConfig, vb: VarBuilder) -> Result<Self> {
        cfg.validate()?;
        let layers = (0..cfg.layers)
            .map(|k| {
                let in_dim = if k == 0 { cfg.in_dim } else { cfg.hidden };
                GatLayer::new(in_dim, cfg.head_dim(), cfg.heads, cfg.concat, vb.pp(format!("gat{k}")))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            layers,
            cfg: cfg.clone(),
        })
    }

    /// The configuration it was built with.
    pub fn config(&self) -> &GatConfig {
        &self.cfg
    }

    /// Node embeddings: `x` `(B, N, F)`, `mask` `(B, N)` → `(B, N, hidden)` after the last ELU.
    pub fn node_embeddings(&self, x: &Tensor, mask: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for layer in &self.layers {
            h = layer.forward_act(&h, mask, Act::Elu)?;
        }
        Ok(h)
    }

    /// The global embedding `ge`: `x` `(B, N, F)` f32, `mask` `(B, N)` (1.0 real, 0.0 pad) → `(B, hidden)`.
    ///
    /// On the CPU the real nodes are packed first (`fused::NodeRows`), so a padded batch costs
    /// its real nodes only; elsewhere the padded batch runs as plain candle ops.
    pub fn forward(&self, x: &Tensor, mask: &Tensor) -> Result<Tensor> {
        let Some(nodes) = fused::real_nodes(x, mask)? else {
            let h = self.node_embeddings(x, mask)?; // (B, N, hidden)
            return fused::masked_max_pool(&h, mask); // (B, hidden)
        };
        let (b, n, f) = x.dims3()?;
        let mut h = x.reshape((b * n, f))?;
        if !nodes.is_dense() {
            let rows: Vec<u32> = nodes.rows().iter().map(|&r| r as u32).collect();
            let rows = Tensor::from_vec(rows, nodes.rows().len(), x.device())?;
            h = h.index_select(&rows, 0)?; // (T, F): the real nodes, graph after graph
        }
        let packed = nodes.packed();
        for layer in &self.layers {
            h = layer.forward_rows(&h, &packed, Act::Elu)?;
        }
        fused::max_pool_rows(&h, &packed) // (B, hidden)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::set_var;
    use candle_core::{DType, Device};
    use candle_nn::VarMap;

    // Printed by `models/reference/gat_reference.py` (PyG 2.8.1 `GATConv`, torch 2.15): one layer,
    // 3 nodes x 4 features, complete graph + self loops, 2 heads of 3 channels.
    const X: [f32; 12] = [
        1.541, -0.2934, -2.1788, 0.5684, -1.0845, -1.3986, 0.4033, 0.838, -0.7193, -0.4033, -0.5966, 0.182,
    ];
    const CAT_LIN: [f32; 24] = [
        0.4209, -0.2, 0.5197, 0.1791, -0.0017, -0.2672, 0.5843, 0.1973, -0.4012, -0.6476, -0.3751, -0.656, -0.1094,
        -1.2175, -0.0365, -0.017, 0.3984, -0.0924, -0.1851, -0.6051, -0.3113, -0.2319, 0.9609, -0.2013,
    ];
    const CAT_ATT_SRC: [f32; 6] = [0.9465, 1.5555, -0.2292, -0.168, -0.785, 0.6158];
    const CAT_ATT_DST: [f32; 6] = [0.6973, 0.5856, 0.2168, -0.8671, -0.668, 0.4435];
    const CAT_BIAS: [f32; 6] = [0.0768, 0.0057, 0.0224, 0.0552, -0.0579, 0.0018];
    const CAT_OUT: [f32; 18] = [
        -0.02045673,
        0.1442095,
        0.5364109,
        1.08126,
        -0.3618651,
        -0.3196919,
        0.1409217,
        0.5116851,
        0.6088767,
        1.177377,
        -0.4346783,
        -0.1689127,
        0.04151024,
        0.2853148,
        0.5642368,
        1.203837,
        -0.454723,
        -0.1274049,
    ];
    const MEAN_LIN: [f32; 24] = [
        -0.2759, -1.4445, -0.755, 0.5121, -0.1717, 0.7856, 0.0958, 0.19, 0.7202, -0.0553, 0.2884, -0.0846, 0.5943,
        -0.0788, -0.0228, 0.3242, -0.4354, 0.0724, 0.9514, 0.1952, 0.0165, -0.5117, 0.3668, 0.5589,
    ];
    const MEAN_ATT_SRC: [f32; 6] = [-0.0841, -0.2364, -0.9853, 0.314, -0.0566, 0.2316];
    const MEAN_ATT_DST: [f32; 6] = [0.1669, 0.8222, -0.6267, -0.0296, 0.5939, 0.6124];
    const MEAN_BIAS: [f32; 3] = [-0.0852, -0.1194, 0.1108];
    const MEAN_OUT: [f32; 9] = [
        0.9731737,
        -0.7220033,
        0.0984631,
        1.025966,
        -0.8114445,
        0.02651119,
        1.014432,
        -0.7989931,
        0.008803472,
    ];

    #[test]
    fn layer_matches_pyg_gatconv() {
        type Case<'a> = (bool, [&'a [f32]; 4], &'a [f32]);
        let cases: [Case; 2] = [
            (true, [&CAT_LIN, &CAT_ATT_SRC, &CAT_ATT_DST, &CAT_BIAS], &CAT_OUT),
            (false, [&MEAN_LIN, &MEAN_ATT_SRC, &MEAN_ATT_DST, &MEAN_BIAS], &MEAN_OUT),
        ];
        crate::fused::on_both_paths(|path| {
            for (concat, [lin, att_src, att_dst, bias], want) in cases {
                let vm = VarMap::new();
                let layer =
                    GatLayer::new(4, 3, 2, concat, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
                set_var(&vm, "lin.weight", lin);
                set_var(&vm, "att_src", att_src);
                set_var(&vm, "att_dst", att_dst);
                set_var(&vm, "bias", bias);
                // The 3 real nodes plus one padded node of garbage, which must not change anything.
                let mut x = X.to_vec();
                x.extend([9.0, -7.0, 5.0, 3.0]);
                let x = Tensor::from_vec(x, (1, 4, 4), &Device::Cpu).unwrap();
                let mask = Tensor::from_slice(&[1f32, 1.0, 1.0, 0.0], (1, 4), &Device::Cpu).unwrap();
                let out = layer.forward(&x, &mask).unwrap();
                assert_eq!(out.dims(), &[1, 4, layer.out_dim()]);
                let got = out
                    .narrow(1, 0, 3)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap();
                assert_eq!(got.len(), want.len());
                for (k, (g, w)) in got.iter().zip(want).enumerate() {
                    assert!((g - w).abs() < 1e-5, "{path}: concat {concat}, element {k}: {g} vs {w}");
                }
            }
        });
    }

    #[test]
    fn config_validation() {
        assert!(GatConfig {
            in_dim: 7,
            ..Default::default()
        }
        .validate()
        .is_ok());
        assert!(GatConfig::default().validate().is_err());
        let three_heads = GatConfig {
            in_dim: 7,
            heads: 3,
            ..Default::default()
        };
        assert!(matches!(three_heads.validate(), Err(ModelError::InvalidConfig(_))));
        assert!(GatConfig {
            concat: false,
            ..three_heads.clone()
        }
        .validate()
        .is_ok());
        assert_eq!(
            GatConfig {
                concat: false,
                ..three_heads
            }
            .head_dim(),
            128
        );
    }
}
