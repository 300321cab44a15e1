//! Fused CPU kernels for the GAT models' hot path, each with a hand-written backward.
//!
//! Why this file exists: at the GAT's sizes (32 graphs × 6 nodes × 128 channels) candle's CPU
//! backend spends its time per op, not per flop, and its backward rules for broadcasts and
//! non-last-dim reductions are slow: the elementwise ops, bias adds, attention scores and masked
//! softmax of a plain-candle GAT update together cost more than its matmuls (timings in
//! `docs/performance.md`). Each function here is one custom op with a host-loop forward and
//! backward (matmuls stay candle's):
//!
//! - [`gat_attention`]: scores `a_dst·Wh_i + a_src·Wh_j`, LeakyReLU, masked softmax over the
//!   neighbours j and the weighted sum of `Wh_j`, for all heads (concatenated or averaged);
//! - [`bias_act`]: a layer's bias and the activation after it (ELU, LeakyReLU, tanh);
//! - [`masked_max_pool`]: the global embedding;
//! - [`dueling`]: `V + A − mean(A)`.
//!
//! The attention and the pool work on node rows ([`NodeRows`]: which rows of a node matrix hold
//! each graph's real nodes), so one kernel serves a padded `(B, N, ·)` batch (rows listed from
//! its mask) and the packed `(T, ·)` matrix the encoder runs on ([`gat_attention_rows`],
//! [`max_pool_rows`]), where padding costs nothing.
//!
//! Every function falls back to the equivalent composition of plain candle ops on a non-CPU
//! device. Tests check that the two paths agree in values and in every gradient, and run the
//! PyTorch Geometric reference tests (`gat.rs`, `gat_models.rs`) on both. Two deliberate
//! differences, neither visible in a real node's output: a padded node gets 0 here (in the plain
//! path it attends to the real nodes, or uniformly over the pads in a graph without any),
//! and on exact ties the max-pool's gradient goes to the first maximal node, as in PyTorch,
//! where candle's `max` backward hands the full gradient to every tied node. (Ties are common:
//! on a complete graph, whenever all scores are positive every node attends alike, so nodes
//! can have identical embeddings.)

use std::cell::Cell;

use candle_core::{bail, CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, D};

use crate::simd::{vectorized, Kernel};

/// Additive mask value for padded nodes where plain candle ops implement the masking (off-CPU):
/// large enough that `exp` underflows to exactly 0 and a max never picks a pad, small enough to
/// stay finite in f32 after additions. The fused CPU kernels skip padded nodes instead.
pub const PAD_NEG: f64 = -1e9;

thread_local! {
    /// Tests switch the fused kernels off to compare against the plain candle composition.
    static FUSED: Cell<bool> = const { Cell::new(true) };
}

/// Whether to run the fused kernel for a tensor on this device.
fn fused_on(t: &Tensor) -> bool {
    t.device().is_cpu() && FUSED.with(|f| f.get())
}

/// Runs `f` with the fused kernels off on this thread (tests: the plain-op reference path).
#[cfg(test)]
pub(crate) fn with_plain_ops<R>(f: impl FnOnce() -> R) -> R {
    FUSED.with(|c| c.set(false));
    let r = f();
    FUSED.with(|c| c.set(true));
    r
}

/// Runs `f` twice: with the fused kernels, then with the plain candle ops (tests of both paths).
#[cfg(test)]
pub(crate) fn on_both_paths(f: impl Fn(&str)) {
    f("fused");
    with_plain_ops(|| f("plain"));
}

/// The f32 slice of a contiguous CPU storage.
fn f32s<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [f32]> {
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&s.as_slice::<f32>()?[a..b]),
        None => bail!("{op}: input must be contiguous"),
    }
}

/// Dot product with eight independent accumulators, so the compiler can vectorise it (a plain
/// `.sum()` over f32 must keep the sequential order and runs at one add per cycle).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `dst[c] += Σ_t w_t · src[offset_t + c]` for every channel `c` of `dst`, the terms added one
/// after another in the order given (so each channel's sum is the plain loop's, bit for bit).
/// Channels are held in registers 32 and then 8 at a time across all the terms: four independent
/// accumulator chains instead of a load, add and store per term and channel.
#[inline(always)]
fn add_weighted_rows(dst: &mut [f32], src: &[f32], terms: &[(f32, usize)]) {
    let o = dst.len();
    let mut c0 = 0;
    while c0 + 32 <= o {
        let mut acc = [[0f32; 8]; 4];
        for (q, a) in acc.iter_mut().enumerate() {
            a.copy_from_slice(&dst[c0 + 8 * q..c0 + 8 * q + 8]);
        }
        for &(w, off) in terms {
            let row = &src[off + c0..off + c0 + 32];
            for (q, a) in acc.iter_mut().enumerate() {
                for k in 0..8 {
                    a[k] += w * row[8 * q + k];
                }
            }
        }
        for (q, a) in acc.iter().enumerate() {
            dst[c0 + 8 * q..c0 + 8 * q + 8].copy_from_slice(a);
        }
        c0 += 32;
    }
    while c0 + 8 <= o {
        let mut acc = [0f32; 8];
        acc.copy_from_slice(&dst[c0..c0 + 8]);
        for &(w, off) in terms {
            let row = &src[off + c0..off + c0 + 8];
            for k in 0..8 {
                acc[k] += w * row[k];
            }
        }
        dst[c0..c0 + 8].copy_from_slice(&acc);
        c0 += 8;
    }
    for &(w, off) in terms {
        for (d, &v) in dst[c0..].iter_mut().zip(&src[off + c0..off + o]) {
            *d += w * v;
        }
    }
}

/// A tensor's values on the host (f32).
fn host(t: &Tensor) -> Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

// ---------------------------------------------------------------------------------------------
// Which rows of a node matrix hold each graph's real nodes.

/// The real nodes of a batch of graphs as rows of a node matrix of `total` rows: graph `b`'s
/// nodes are the rows `rows[starts[b]..starts[b + 1]]`, in node order. A padded `(B, N, ·)` batch
/// lists the rows its mask marks real ([`NodeRows::from_mask`]); a packed one holds the real
/// nodes only, graph after graph ([`NodeRows::packed`]). The kernels below read and write only
/// the listed rows, so a packed batch costs its real nodes and nothing for padding.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct NodeRows {
    rows: Vec<usize>,
    starts: Vec<usize>,
    total: usize,
}

impl NodeRows {
    /// The rows `b·n + i` with `mask[b·n + i] > 0` of a `(B, N)` mask.
    pub(crate) fn from_mask(mask: &[f32], b: usize, n: usize) -> Result<Self> {
        if mask.len() != b * n {
            bail!("node mask has {} values for (B, N) = ({b}, {n})", mask.len());
        }
        let mut rows = Vec::with_capacity(b * n);
        let mut starts = Vec::with_capacity(b + 1);
        for g in 0..b {
            starts.push(rows.len());
            rows.extend((g * n..(g + 1) * n).filter(|&r| mask[r] > 0.0));
        }
        starts.push(rows.len());
        Ok(Self {
            rows,
            starts,
            total: b * n,
        })
    }

    /// The same graphs with their real nodes packed: graph after graph, no padding rows.
    pub(crate) fn packed(&self) -> Self {
        let t = self.rows.len();
        Self {
            rows: (0..t).collect(),
            starts: self.starts.clone(),
            total: t,
        }
    }

    /// Number of graphs.
    pub(crate) fn graphs(&self) -> usize {
        self.starts.len() - 1
    }

    /// Rows of the node matrix.
    pub(crate) fn total(&self) -> usize {
        self.total
    }

    /// Every listed row, graph after graph.
    pub(crate) fn rows(&self) -> &[usize] {
        &self.rows
    }

    /// Whether every row is listed, in order (a batch without padding).
    pub(crate) fn is_dense(&self) -> bool {
        self.rows.len() == self.total
    }

    /// The rows of graph `b`.
    #[inline(always)]
    fn graph(&self, b: usize) -> &[usize] {
        &self.rows[self.starts[b]..self.starts[b + 1]]
    }

    /// The largest graph's node count.
    fn max_nodes(&self) -> usize {
        self.starts.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0)
    }
}

/// The real nodes of a padded batch `x (B, N, ·)` with `mask (B, N)` where the fused kernels run
/// (the CPU), else `None`.
pub(crate) fn real_nodes(x: &Tensor, mask: &Tensor) -> Result<Option<NodeRows>> {
    if !fused_on(x) {
        return Ok(None);
    }
    let (b, n, _) = x.dims3()?;
    NodeRows::from_mask(&host(mask)?, b, n).map(Some)
}

// ---------------------------------------------------------------------------------------------
// Bias + activation.

/// `exp(x)` for `x ≤ 0` (larger inputs are clamped to 0), Cephes' `expf` polynomial: relative
/// error about 2e-7, branch-free so loops over it vectorise, unlike libm's `expf`/`expm1f`
/// (which took 10% of a DQN update).
#[inline(always)]
fn exp_neg(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const ROUND: f32 = 12_582_912.0; // 1.5·2^23: adding and subtracting it rounds to an integer
    let x = x.clamp(-87.0, 0.0);
    let t = x * LOG2E + ROUND;
    let k = t - ROUND; // round(x·log2 e), an integer in [-126, 0]
    let r = x - k * 0.693_359_4 - k * -2.121_944_4e-4;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_65;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    // 2^k from t's bits (t's mantissa holds k exactly), no float→int conversion in the loop.
    let two_k = f32::from_bits(t.to_bits().wrapping_sub(ROUND.to_bits()).wrapping_add(127) << 23);
    y * two_k
}

/// The activation fused after a bias.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Act {
    /// None.
    Identity,
    /// ELU with alpha 1 (PyTorch `F.elu`).
    Elu,
    /// LeakyReLU with this slope in [0, 1] (gradient `slope` at exactly 0, as PyTorch).
    Leaky(f32),
    /// tanh.
    Tanh,
}

/// `f(x_rc + b_c)` over rows of `b.len()`, monomorphised per `f` so each loop vectorises.
///
/// In place over a copy of `x`, not `Vec::extend`: `extend` is a function of its own, compiled
/// for the baseline target, so the activation ran there without the kernel's SIMD target
/// (the serial G-GAT loop ran 1.18× faster with this loop, though callgrind counted only 1.4%
/// fewer instructions: the scalar exp's latency, not its instruction count, was the cost).
#[inline(always)]
fn map_bias(x: &[f32], b: &[f32], f: impl Fn(f32) -> f32) -> Vec<f32> {
    let mut y = x.to_vec();
    for row in y.chunks_exact_mut(b.len()) {
        for (v, &bb) in row.iter_mut().zip(b) {
            *v = f(*v + bb);
        }
    }
    y
}

/// `g_i · d(y_i)` in place, monomorphised per `d`.
#[inline(always)]
fn scale_by(g: &mut [f32], y: &[f32], d: impl Fn(f32) -> f32) {
    for (g, &y) in g.iter_mut().zip(y) {
        *g *= d(y);
    }
}

impl Act {
    /// `act(x + b)`. Branch-free forms (both sides computed, then a select) so LLVM vectorises.
    #[inline(always)]
    fn apply(self, x: &[f32], b: &[f32]) -> Vec<f32> {
        match self {
            Act::Identity => map_bias(x, b, |z| z),
            Act::Elu => map_bias(x, b, |z| {
                let e = exp_neg(z) - 1.0;
                if z > 0.0 {
                    z
                } else {
                    e
                }
            }),
            Act::Leaky(s) => map_bias(x, b, |z| if z > 0.0 { z } else { z * s }),
            Act::Tanh => map_bias(x, b, f32::tanh),
        }
    }

    /// `g ← g · act'(z)`, with the derivative written in terms of the output `y = act(z)`: for
    /// these functions `z > 0 ⇔ y > 0`, ELU's derivative is `y + 1` below 0, tanh's `1 − y²`.
    #[inline(always)]
    fn backward(self, g: &mut [f32], y: &[f32]) {
        match self {
            Act::Identity => {}
            Act::Elu => scale_by(g, y, |y| if y > 0.0 { 1.0 } else { y + 1.0 }),
            Act::Leaky(s) => scale_by(g, y, |y| if y > 0.0 { 1.0 } else { s }),
            Act::Tanh => scale_by(g, y, |y| 1.0 - y * y),
        }
    }

    /// The same function with plain candle ops.
    fn plain(self, z: &Tensor) -> Result<Tensor> {
        match self {
            Act::Identity => Ok(z.clone()),
            Act::Elu => z.elu(1.0),
            Act::Leaky(s) => z.maximum(&z.affine(s as f64, 0.0)?),
            Act::Tanh => z.tanh(),
        }
    }
}

/// `act(x (..., C) + b (C))`.
struct BiasAct(Act);

/// [`BiasAct`]'s forward loop.
struct BiasActForward<'a> {
    act: Act,
    x: &'a [f32],
    b: &'a [f32],
}

impl Kernel for BiasActForward<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run(self) -> Vec<f32> {
        self.act.apply(self.x, self.b)
    }
}

/// [`BiasAct`]'s backward loops: `dz ← dz · act'` in place (given the output `y`), and the bias
/// gradient, the sum of `dz` over rows of `c`.
struct BiasActBackward<'a> {
    act: Act,
    dz: &'a mut [f32],
    y: &'a [f32],
    c: usize,
}

impl Kernel for BiasActBackward<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run(self) -> Vec<f32> {
        if self.act != Act::Identity {
            self.act.backward(self.dz, self.y);
        }
        let mut db = vec![0f32; self.c];
        for row in self.dz.chunks_exact(self.c) {
            for (d, &v) in db.iter_mut().zip(row) {
                *d += v;
            }
        }
        db
    }
}

impl CustomOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "orla-bias-act"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, b) = (f32s(s1, l1, self.name())?, f32s(s2, l2, self.name())?);
        let y = vectorized(BiasActForward { act: self.0, x, b });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, b: &Tensor, res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let c = b.elem_count();
        let mut dz = host(grad)?;
        let y = if self.0 != Act::Identity {
            host(res)?
        } else {
            Vec::new()
        };
        let db = vectorized(BiasActBackward {
            act: self.0,
            dz: &mut dz,
            y: &y,
            c,
        });
        Ok((
            Some(Tensor::from_vec(dz, x.shape(), x.device())?),
            Some(Tensor::from_vec(db, b.shape(), b.device())?),
        ))
    }
}

/// `act(x (..., C) + b (C))`: the bias of a linear or GAT layer and the activation after it.
pub(crate) fn bias_act(x: &Tensor, b: &Tensor, act: Act) -> Result<Tensor> {
    if fused_on(x) {
        let c = b.elem_count();
        if x.dims().last() != Some(&c) || b.rank() != 1 {
            bail!("bias_act: x {:?} and bias {:?} do not fit", x.dims(), b.dims());
        }
        x.contiguous()?.apply_op2(&b.contiguous()?, BiasAct(act))
    } else {
        act.plain(&x.broadcast_add(b)?)
    }
}

// ---------------------------------------------------------------------------------------------
// Dueling combination.

/// `q = v + a − mean(a)` for `v (B, 1)`, `a (B, A)`.
struct Dueling;

impl CustomOp2 for Dueling {
    fn name(&self) -> &'static str {
        "orla-dueling"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (v, a) = (f32s(s1, l1, self.name())?, f32s(s2, l2, self.name())?);
        let k = a.len() / v.len().max(1);
        let mut q = Vec::with_capacity(a.len());
        for (row, &vb) in a.chunks_exact(k).zip(v) {
            let mean = row.iter().sum::<f32>() / k as f32;
            q.extend(row.iter().map(|&x| vb + x - mean));
        }
        Ok((CpuStorage::F32(q), l2.shape().clone()))
    }

    fn bwd(&self, v: &Tensor, a: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let g = host(grad)?;
        let k = a.dim(1)?;
        let (mut dv, mut da) = (Vec::with_capacity(g.len() / k), Vec::with_capacity(g.len()));
        for row in g.chunks_exact(k) {
            let sum: f32 = row.iter().sum();
            dv.push(sum);
            da.extend(row.iter().map(|&x| x - sum / k as f32));
        }
        Ok((
            Some(Tensor::from_vec(dv, v.shape(), v.device())?),
            Some(Tensor::from_vec(da, a.shape(), a.device())?),
        ))
    }
}

/// The dueling Q: `v (B, 1)`, `a (B, A)` → `v + a − mean_a(a)` `(B, A)`.
pub(crate) fn dueling(v: &Tensor, a: &Tensor) -> Result<Tensor> {
    let (b, k) = a.dims2()?;
    if v.dims() != [b, 1] {
        bail!("dueling: v {:?} does not fit a {:?}", v.dims(), a.dims());
    }
    if fused_on(a) && k > 0 {
        v.contiguous()?.apply_op2(&a.contiguous()?, Dueling)
    } else {
        a.broadcast_sub(&a.mean_keepdim(D::Minus1)?)?.broadcast_add(v)
    }
}

// ---------------------------------------------------------------------------------------------
// Masked max-pool over the nodes.

/// `h (R, C)` → `(B, C)`: per graph, the max over its listed rows of `h`, 0 for a graph with none.
struct MaskedMaxPool {
    nodes: NodeRows,
    c: usize,
}

impl MaskedMaxPool {
    /// For each `(b, c)`, the row of the first node holding the maximum, or `None`.
    #[inline(always)]
    fn argmax(&self, h: &[f32]) -> Vec<Option<usize>> {
        let c = self.c;
        let mut out = Vec::with_capacity(self.nodes.graphs() * c);
        let (mut best, mut arg) = (vec![0f32; c], vec![0u32; c]);
        for b in 0..self.nodes.graphs() {
            let Some((&first, rest)) = self.nodes.graph(b).split_first() else {
                out.extend(std::iter::repeat_n(None, c));
                continue;
            };
            best.copy_from_slice(&h[first * c..(first + 1) * c]);
            arg.iter_mut().for_each(|a| *a = first as u32);
            for &r in rest {
                let row = &h[r * c..(r + 1) * c];
                for ((a, m), &v) in arg.iter_mut().zip(best.iter_mut()).zip(row) {
                    let better = v > *m;
                    *m = if better { v } else { *m };
                    *a = if better { r as u32 } else { *a };
                }
            }
            out.extend(arg.iter().map(|&a| Some(a as usize)));
        }
        out
    }
}

/// [`MaskedMaxPool::argmax`] as a [`Kernel`].
struct ArgMax<'a> {
    pool: &'a MaskedMaxPool,
    h: &'a [f32],
}

impl Kernel for ArgMax<'_> {
    type Output = Vec<Option<usize>>;

    #[inline(always)]
    fn run(self) -> Vec<Option<usize>> {
        self.pool.argmax(self.h)
    }
}

impl CustomOp1 for MaskedMaxPool {
    fn name(&self) -> &'static str {
        "orla-masked-max-pool"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let h = f32s(s, l, self.name())?;
        let c = self.c;
        let y = vectorized(ArgMax { pool: self, h })
            .iter()
            .enumerate()
            .map(|(bk, r)| r.map_or(0.0, |r| h[r * c + bk % c]))
            .collect();
        Ok((CpuStorage::F32(y), Shape::from((self.nodes.graphs(), c))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (h, g) = (host(arg)?, host(grad)?);
        let c = self.c;
        let mut dh = vec![0f32; h.len()];
        for (bk, r) in vectorized(ArgMax { pool: self, h: &h }).into_iter().enumerate() {
            if let Some(r) = r {
                dh[r * c + bk % c] = g[bk];
            }
        }
        Ok(Some(Tensor::from_vec(dh, arg.shape(), arg.device())?))
    }
}

/// `h (B, N, C)`, `mask (B, N)` (1 real, 0 pad) → `(B, C)`: the feature-wise max over the real
/// nodes; a graph without real nodes gets zeros. The gradient goes to the first maximal node.
pub(crate) fn masked_max_pool(h: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let (b, n, c) = h.dims3()?;
    if fused_on(h) {
        let nodes = NodeRows::from_mask(&host(mask)?, b, n)?;
        return max_pool_rows(&h.reshape((b * n, c))?, &nodes);
    }
    let pad = mask.affine(-PAD_NEG, PAD_NEG)?.reshape((b, n, 1))?; // (B, N, 1)
    let pooled = h.broadcast_add(&pad)?.max(1)?; // (B, C)
    pooled.broadcast_mul(&mask.max_keepdim(1)?) // rows without real nodes: 0
}

/// `h (R, C)` → `(B, C)`: per graph of `nodes`, the feature-wise max over its rows (zeros for a
/// graph without nodes), on the CPU. The gradient goes to the first maximal node.
pub(crate) fn max_pool_rows(h: &Tensor, nodes: &NodeRows) -> Result<Tensor> {
    let (r, c) = h.dims2()?;
    if r != nodes.total() {
        bail!("max_pool_rows: {r} node rows, the batch lists {}", nodes.total());
    }
    h.contiguous()?.apply_op1(MaskedMaxPool {
        nodes: nodes.clone(),
        c,
    })
}

// ---------------------------------------------------------------------------------------------
// GAT attention and aggregation.

/// Multi-head GAT attention for `wh (R, H, O)` (one row per node slot), `att_src`, `att_dst`
/// `(H, O)`, over the graphs of `nodes`: each listed row attends to the rows of its own graph.
struct GatAttention {
    nodes: NodeRows,
    heads: usize,
    head_dim: usize,
    concat: bool,
    slope: f32,
}

/// Per `(graph, head)`, for the graph's `n` nodes: the attention weights `alpha (n, n)` and the
/// pre-activation scores `z (n, n)`.
struct HeadAttention {
    alpha: Vec<f32>,
    z: Vec<f32>,
}

impl GatAttention {
    /// Index of `wh[row, h, 0]`.
    #[inline(always)]
    fn at(&self, row: usize, h: usize) -> usize {
        (row * self.heads + h) * self.head_dim
    }

    /// The attention of head `h` among the nodes `rows` of one graph.
    #[inline(always)]
    fn head(&self, wh: &[f32], a_src: &[f32], a_dst: &[f32], rows: &[usize], h: usize) -> HeadAttention {
        let (n, o) = (rows.len(), self.head_dim);
        // Plain loops, not an iterator closure: a closure would be compiled apart, without the
        // kernel's SIMD target (see `simd.rs`).
        let (mut s_src, mut s_dst) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let (a_src, a_dst) = (&a_src[h * o..(h + 1) * o], &a_dst[h * o..(h + 1) * o]);
        for &r in rows {
            let row = &wh[self.at(r, h)..self.at(r, h) + o];
            s_src.push(dot(row, a_src));
            s_dst.push(dot(row, a_dst));
        }
        let mut alpha = vec![0f32; n * n];
        let mut z = vec![0f32; n * n];
        for i in 0..n {
            let mut max = f32::NEG_INFINITY;
            for j in 0..n {
                let zij = s_dst[i] + s_src[j];
                z[i * n + j] = zij;
                let e = if zij > 0.0 { zij } else { zij * self.slope };
                alpha[i * n + j] = e;
                max = max.max(e);
            }
            for w in &mut alpha[i * n..(i + 1) * n] {
                *w -= max;
            }
        }
        // The exponentials of the whole (n, n) block in one branch-free loop, which vectorises
        // even when a row is shorter than the SIMD width (a few nodes a graph); then each row's
        // sum in j order.
        for w in alpha.iter_mut() {
            *w = exp_neg(*w);
        }
        for row in alpha.chunks_exact_mut(n.max(1)) {
            let mut sum = 0f32;
            for &w in row.iter() {
                sum += w;
            }
            for w in row.iter_mut() {
                *w /= sum;
            }
        }
        HeadAttention { alpha, z }
    }

    /// The forward output `(R, out_dim)`: each listed node's attention-weighted sum of its
    /// graph's `wh`, times `scale` (1, or 1/H when heads are averaged); unlisted rows are 0.
    #[inline(always)]
    fn aggregate(&self, wh: &[f32], a_src: &[f32], a_dst: &[f32], scale: f32) -> Vec<f32> {
        let o = self.head_dim;
        let od = self.out_dim();
        let mut out = vec![0f32; self.nodes.total() * od];
        let mut terms = Vec::with_capacity(self.nodes.max_nodes());
        for b in 0..self.nodes.graphs() {
            let rows = self.nodes.graph(b);
            let n = rows.len();
            for h in 0..self.heads {
                let att = self.head(wh, a_src, a_dst, rows, h);
                let col = if self.concat { h * o } else { 0 };
                for (i, &ri) in rows.iter().enumerate() {
                    let dst = &mut out[ri * od + col..ri * od + col + o];
                    terms.clear();
                    for (&a, &rj) in att.alpha[i * n..(i + 1) * n].iter().zip(rows) {
                        let w = a * scale;
                        if w != 0.0 {
                            terms.push((w, self.at(rj, h)));
                        }
                    }
                    add_weighted_rows(dst, wh, &terms);
                }
            }
        }
        out
    }

    fn out_dim(&self) -> usize {
        if self.concat {
            self.heads * self.head_dim
        } else {
            self.head_dim
        }
    }
}

/// [`GatAttention`]'s backward loops as a [`Kernel`]: given the host values of `wh`, both
/// attention vectors and the output gradient `g`, adds the gradients into `dwh`, `da_src` and
/// `da_dst` (zeroed by the caller).
struct AttentionBackward<'a> {
    op: &'a GatAttention,
    wh: &'a [f32],
    a_src: &'a [f32],
    a_dst: &'a [f32],
    g: &'a [f32],
    dwh: &'a mut [f32],
    da_src: &'a mut [f32],
    da_dst: &'a mut [f32],
}

impl Kernel for AttentionBackward<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let AttentionBackward {
            op,
            wh,
            a_src,
            a_dst,
            g,
            dwh,
            da_src,
            da_dst,
        } = self;
        let (hh, o) = (op.heads, op.head_dim);
        let od = op.out_dim();
        let scale = if op.concat { 1.0 } else { 1.0 / hh as f32 };
        let most = op.nodes.max_nodes();
        let mut dalpha = vec![0f32; most * most];
        let (mut ds_src, mut ds_dst) = (vec![0f32; most], vec![0f32; most]);
        let mut terms = Vec::with_capacity(most);
        for b in 0..op.nodes.graphs() {
            let rows = op.nodes.graph(b);
            let n = rows.len();
            for h in 0..hh {
                let att = op.head(wh, a_src, a_dst, rows, h);
                let col = if op.concat { h * o } else { 0 };
                // out_i = scale · Σ_j α_ij Wh_j  ⇒  dα_ij = scale · G_i·Wh_j,  dWh_j += scale · α_ij G_i.
                let g_row = |i: usize| rows[i] * od + col;
                for i in 0..n {
                    let gi = &g[g_row(i)..g_row(i) + o];
                    for (j, &rj) in rows.iter().enumerate() {
                        let jo = op.at(rj, h);
                        dalpha[i * n + j] = if att.alpha[i * n + j] == 0.0 {
                            0.0
                        } else {
                            scale * dot(gi, &wh[jo..jo + o])
                        };
                    }
                }
                // dWh_j = Σ_i scale·α_ij G_i, in i order (this head's rows of dwh are zero here).
                for (j, &rj) in rows.iter().enumerate() {
                    terms.clear();
                    for i in 0..n {
                        let w = att.alpha[i * n + j];
                        if w != 0.0 {
                            terms.push((scale * w, g_row(i)));
                        }
                    }
                    let jo = op.at(rj, h);
                    add_weighted_rows(&mut dwh[jo..jo + o], g, &terms);
                }
                // Softmax and LeakyReLU backward, then the two score sums.
                ds_src[..n].iter_mut().for_each(|v| *v = 0.0);
                ds_dst[..n].iter_mut().for_each(|v| *v = 0.0);
                for i in 0..n {
                    let row = i * n..(i + 1) * n;
                    let s: f32 = att.alpha[row.clone()]
                        .iter()
                        .zip(&dalpha[row])
                        .map(|(a, d)| a * d)
                        .sum();
                    for j in 0..n {
                        let a = att.alpha[i * n + j];
                        if a == 0.0 {
                            continue;
                        }
                        let de = a * (dalpha[i * n + j] - s);
                        let dz = if att.z[i * n + j] > 0.0 { de } else { de * op.slope };
                        ds_dst[i] += dz;
                        ds_src[j] += dz;
                    }
                }
                // s_src_j = a_src·Wh_j, s_dst_i = a_dst·Wh_i.
                let (asrc, adst) = (&a_src[h * o..(h + 1) * o], &a_dst[h * o..(h + 1) * o]);
                for (k, &rk) in rows.iter().enumerate() {
                    let ko = op.at(rk, h);
                    let (gs, gd) = (ds_src[k], ds_dst[k]);
                    if gs == 0.0 && gd == 0.0 {
                        continue;
                    }
                    let row = &wh[ko..ko + o];
                    for c in 0..o {
                        dwh[ko + c] += gs * asrc[c] + gd * adst[c];
                        da_src[h * o + c] += gs * row[c];
                        da_dst[h * o + c] += gd * row[c];
                    }
                }
            }
        }
    }
}

/// [`GatAttention::aggregate`] as a [`Kernel`].
struct Aggregate<'a> {
    op: &'a GatAttention,
    wh: &'a [f32],
    a_src: &'a [f32],
    a_dst: &'a [f32],
    scale: f32,
}

impl Kernel for Aggregate<'_> {
    type Output = Vec<f32>;

    #[inline(always)]
    fn run(self) -> Vec<f32> {
        self.op.aggregate(self.wh, self.a_src, self.a_dst, self.scale)
    }
}

impl CustomOp3 for GatAttention {
    fn name(&self) -> &'static str {
        "orla-gat-attention"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (wh, a_src, a_dst) = (
            f32s(s1, l1, self.name())?,
            f32s(s2, l2, self.name())?,
            f32s(s3, l3, self.name())?,
        );
        let scale = if self.concat { 1.0 } else { 1.0 / self.heads as f32 };
        let out = vectorized(Aggregate {
            op: self,
            wh,
            a_src,
            a_dst,
            scale,
        });
        Ok((CpuStorage::F32(out), Shape::from((self.nodes.total(), self.out_dim()))))
    }

    fn bwd(
        &self,
        wh_t: &Tensor,
        a_src_t: &Tensor,
        a_dst_t: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (wh, a_src, a_dst, g) = (host(wh_t)?, host(a_src_t)?, host(a_dst_t)?, host(grad)?);
        let mut dwh = vec![0f32; wh.len()];
        let mut da_src = vec![0f32; a_src.len()];
        let mut da_dst = vec![0f32; a_dst.len()];
        vectorized(AttentionBackward {
            op: self,
            wh: &wh,
            a_src: &a_src,
            a_dst: &a_dst,
            g: &g,
            dwh: &mut dwh,
            da_src: &mut da_src,
            da_dst: &mut da_dst,
        });
        let dev = wh_t.device();
        Ok((
            Some(Tensor::from_vec(dwh, wh_t.shape(), dev)?),
            Some(Tensor::from_vec(da_src, a_src_t.shape(), dev)?),
            Some(Tensor::from_vec(da_dst, a_dst_t.shape(), dev)?),
        ))
    }
}

/// Dense GAT attention and aggregation (before the bias): `wh (B, N, H, O)`, `att_src` and
/// `att_dst` `(H, O)`, `mask (B, N)` → `(B, N, H·O)` (concat) or `(B, N, O)` (mean over heads).
///
/// `e_ij = LeakyReLU_slope(att_dst·wh_i + att_src·wh_j)`, softmax over the real j (i itself
/// included), `out_i = Σ_j α_ij wh_j`. A padded node gets 0 (plain path: it attends to the real
/// nodes, or uniformly over the pads in a graph without real nodes; either way it is never a
/// neighbour nor pooled).
pub(crate) fn gat_attention(
    wh: &Tensor,
    att_src: &Tensor,
    att_dst: &Tensor,
    mask: &Tensor,
    concat: bool,
    slope: f64,
) -> Result<Tensor> {
    let (b, n, h, o) = wh.dims4()?;
    if fused_on(wh) {
        let nodes = NodeRows::from_mask(&host(mask)?, b, n)?;
        let out = gat_attention_rows(&wh.reshape((b * n, h, o))?, att_src, att_dst, &nodes, concat, slope)?;
        let od = out.dim(1)?;
        return out.reshape((b, n, od));
    }
    let s_src = wh.broadcast_mul(att_src)?.sum(D::Minus1)?; // (B, N, H)
    let s_dst = wh.broadcast_mul(att_dst)?.sum(D::Minus1)?; // (B, N, H)
    let s_src = s_src.transpose(1, 2)?.unsqueeze(2)?; // (B, H, 1, Nj)
    let s_dst = s_dst.transpose(1, 2)?.unsqueeze(3)?; // (B, H, Ni, 1)
    let e = s_dst.broadcast_add(&s_src)?; // (B, H, Ni, Nj)
    let e = e.maximum(&e.affine(slope, 0.0)?)?; // LeakyReLU
    let pad = mask.affine(-PAD_NEG, PAD_NEG)?.reshape((b, 1, 1, n))?; // (B, 1, 1, Nj)
    let alpha = candle_nn::ops::softmax(&e.broadcast_add(&pad)?, D::Minus1)?; // (B, H, Ni, Nj)
    let v = wh.transpose(1, 2)?.contiguous()?; // (B, H, Nj, O)
    let out = alpha.matmul(&v)?; // (B, H, Ni, O)
    if concat {
        out.transpose(1, 2)?.reshape((b, n, h * o)) // (B, N, H·O)
    } else {
        out.mean(1) // (B, N, O)
    }
}

/// [`gat_attention`] on node rows, on the CPU: `wh (R, H, O)` with the graphs of `nodes` →
/// `(R, H·O)` or `(R, O)`, each listed row attending to its own graph's rows, unlisted rows 0.
pub(crate) fn gat_attention_rows(
    wh: &Tensor,
    att_src: &Tensor,
    att_dst: &Tensor,
    nodes: &NodeRows,
    concat: bool,
    slope: f64,
) -> Result<Tensor> {
    let (r, h, o) = wh.dims3()?;
    if r != nodes.total() || att_src.dims() != [h, o] || att_dst.dims() != [h, o] {
        bail!(
            "gat_attention: wh {:?}, att {:?}, {} node rows listed",
            wh.dims(),
            att_src.dims(),
            nodes.total()
        );
    }
    let op = GatAttention {
        nodes: nodes.clone(),
        heads: h,
        head_dim: o,
        concat,
        slope: slope as f32,
    };
    wh.contiguous()?
        .apply_op3(&att_src.contiguous()?, &att_dst.contiguous()?, op)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};
    use rand::{rngs::SmallRng, Rng, SeedableRng};

    fn rand_var(shape: &[usize], rng: &mut SmallRng) -> Var {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        Var::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    /// Values of `f(vars)` and the gradients of `sum(f · w)` for a fixed random `w`, fused vs plain.
    fn compare(vars: &[Var], f: impl Fn() -> Result<Tensor>) {
        let run = || {
            let y = f().unwrap();
            let mut rng = SmallRng::seed_from_u64(99);
            let w = rand_var(y.dims(), &mut rng);
            let g = (&y * w.as_tensor()).unwrap().sum_all().unwrap().backward().unwrap();
            let grads: Vec<Vec<f32>> = vars
                .iter()
                .map(|v| host(g.get(v.as_tensor()).unwrap()).unwrap())
                .collect();
            (host(&y).unwrap(), grads)
        };
        let (y1, g1) = run();
        let (y2, g2) = with_plain_ops(run);
        let close = |a: &[f32], b: &[f32], what: &str| {
            assert_eq!(a.len(), b.len());
            for (k, (x, y)) in a.iter().zip(b).enumerate() {
                assert!(
                    (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                    "{what}[{k}]: fused {x} vs plain {y}"
                );
            }
        };
        close(&y1, &y2, "value");
        for (i, (a, b)) in g1.iter().zip(&g2).enumerate() {
            close(a, b, &format!("grad {i}"));
        }
    }

    fn mask(rows: &[&[f32]]) -> Tensor {
        let n = rows[0].len();
        Tensor::from_vec(rows.concat(), (rows.len(), n), &Device::Cpu).unwrap()
    }

    #[test]
    fn gat_attention_matches_plain_ops() {
        let mut rng = SmallRng::seed_from_u64(1);
        let m = mask(&[&[1., 1., 1., 0., 0.], &[1., 1., 1., 1., 1.], &[1., 0., 0., 0., 0.]]);
        for (h, concat) in [(1, true), (2, true), (3, false)] {
            let wh = rand_var(&[3, 5, h, 4], &mut rng);
            let (a_src, a_dst) = (rand_var(&[h, 4], &mut rng), rand_var(&[h, 4], &mut rng));
            compare(&[wh.clone(), a_src.clone(), a_dst.clone()], || {
                let out = gat_attention(wh.as_tensor(), a_src.as_tensor(), a_dst.as_tensor(), &m, concat, 0.2)?;
                // Compare real nodes only: the two paths differ (on purpose) on padded rows.
                out.broadcast_mul(&m.unsqueeze(2)?)
            });
        }
    }

    #[test]
    fn exp_neg_is_accurate() {
        for i in 0..=2000 {
            let x = -90.0 * i as f32 / 2000.0;
            let (got, want) = (exp_neg(x), (x as f64).exp());
            assert!(
                (got as f64 - want).abs() <= 3e-7 * want + 1e-37,
                "exp({x}) = {got}, want {want}"
            );
        }
        assert_eq!(exp_neg(0.0), 1.0);
        assert_eq!(exp_neg(5.0), 1.0);
    }

    #[test]
    fn elementwise_bias_and_pool_match_plain_ops() {
        let mut rng = SmallRng::seed_from_u64(2);
        let x = rand_var(&[3, 4, 6], &mut rng);
        let b = rand_var(&[6], &mut rng);
        for act in [Act::Identity, Act::Elu, Act::Leaky(0.01), Act::Tanh] {
            compare(&[x.clone(), b.clone()], || bias_act(x.as_tensor(), b.as_tensor(), act));
        }
        let (v, a) = (rand_var(&[5, 1], &mut rng), rand_var(&[5, 3], &mut rng));
        compare(&[v.clone(), a.clone()], || dueling(v.as_tensor(), a.as_tensor()));
        let m = mask(&[&[1., 0., 1., 0.], &[1., 1., 1., 1.], &[0., 0., 0., 0.]]);
        compare(std::slice::from_ref(&x), || masked_max_pool(x.as_tensor(), &m));
        let pooled = masked_max_pool(x.as_tensor(), &m).unwrap().to_vec2::<f32>().unwrap();
        assert!(pooled[2].iter().all(|&v| v == 0.0));
    }
}
