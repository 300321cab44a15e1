//! The expert object extractor of one training instance: an Attention U-Net whose K masks are pulled
//! toward Gaussians around their centres, trained without labels to recompose the frame (§3.1.1).
//!
//! Why this file exists: the experts are where objects come from. Nothing here sees a gold object;
//! [`crate::metrics`] measures the experts' centres against gold afterwards.
//!
//! ## Network (Oktay et al. 2018, the paper's appendix A.1)
//!
//! | stage | op | output (48×48, K masks) |
//! |---|---|---|
//! | `down0` | 2 × (conv 3×3, ReLU), 32 ch | (B, 32, 48, 48) |
//! | `down1..3` | max-pool 2×2, then 2 × (conv 3×3, ReLU), 64 / 128 / 256 ch | (B, 256, 6, 6) |
//! | `upconv{i}` | nearest 2× upsample, conv 3×3 + ReLU to the skip's channels | (B, 128, 12, 12) ... |
//! | `gate{i}` | attention gate: `skip · σ(ψ(ReLU(W_g·up + W_x·skip)))` | same as the skip |
//! | `up{i}` | concat [gated skip, up], 2 × (conv 3×3, ReLU) | (B, 128 / 64 / 32, ...) |
//! | `out` | conv 1×1 to K mask logits | (B, K, 48, 48) |
//!
//! `W_g·up + W_x·skip` is computed as one 1×1 convolution over the concatenation `[up, skip]`
//! (`gate{i}.wgx`): the same function with one op instead of three. There is no batch norm: every
//! convolution is one fused conv+bias+ReLU op (`orla_models::ops::Conv2d`), which on candle's CPU
//! backend is worth more than the normalisation (each norm layer costs ~8 full-size passes).
//!
//! ## Gaussian module and decoder
//!
//! Each mask's centre is its soft-argmax: `p_k = softmax(β·m_k + λ(t)·prior_k)` over the pixels and
//! `μ_k = Σ_j p_k(j)·pos_j`, with pixel `j`'s position at its centre (`x + 0.5`, `y + 0.5`), the
//! convention of gold centres. The Gaussian is `g_k(j) = exp(−‖pos_j − μ_k‖² / 2σ²)`. The decoder
//! recomposes the frame from the objects' contents on the background: with `bg` the instance's
//! background (the per-pixel median of its training frames, an unsupervised statistic),
//! `x̂ = bg + Σ_k g_k ⊙ (x − bg)`, i.e. each object's content `g_k ⊙ x` laid over the background
//! where its Gaussian is.
//!
//! ## The scope: one mask after another
//!
//! With `scope_sharpness` τ > 0 (the default, 4), the centres are found one mask after another,
//! each over the foreground the earlier ones left uncovered (the stick-breaking "scope" of MONet,
//! Burgess et al. 2019, applied to soft-argmax centres):
//!
//! `scope_1 = fg`, `p_k = softmax(β·m_k + λ(t)·prior_k + τ·ln(scope_k + ε))`,
//! `scope_{k+1} = scope_k ⊙ (1 − g_k)` (g_k detached, ε = 1e-4).
//!
//! A mask cannot settle on an object an earlier mask holds (its pixels sit τ·ln ε ≈ −37 below the
//! uncovered foreground), so K masks go to K distinct objects from the first step, and the network
//! only has to learn which object each mask takes. Without it the masks share objects and an expert
//! labels about half of them (measured in `docs/results/extractor.md`). The scope needs the
//! foreground, hence the background, at inference as well; both come with the expert.
//!
//! ## Loss, and what makes it bind in minutes
//!
//! `L = L_rec + w_mask · Σ_k mse(σ(m_k), g_k) + w_fg · L_fg`, where
//!
//! - `L_rec = Σ_j ‖x_j − x̂_j‖² / (3 · #foreground)` is the reconstruction error averaged over the
//!   foreground pixels (those farther than `fg_threshold` from the background colour) rather than
//!   all pixels: objects cover ~3% of a frame, and a plain mean lets the loss ignore them. It equals
//!   `Σ_j ‖x_j − bg_j‖² (Σ_k g_k(j) − 1)²`, so it punishes an object left uncovered and one covered
//!   twice alike: masks are pushed apart, onto distinct objects.
//! - `L_fg = mean_k Σ_j p_k(j) · [j is background]`: each mask's softmax mass should sit on
//!   foreground pixels. This gives every mask a gradient toward objects however far they are, which
//!   the reconstruction term alone lacks (a Gaussian feels only the objects within ~3σ). It is the
//!   plain term on purpose: a variant weighted by the foreground the *other* masks leave uncovered
//!   labelled fewer objects (`docs/results/extractor.md`).
//! - Two annealed aids, both gone by `anneal_fraction` of the budget: σ starts at `sigma_start_px`
//!   and shrinks linearly to `sigma_px`, and each mask's logits get a prior
//!   `prior_k(j) = −‖pos_j − a_k‖² / 2s²` toward its own anchor `a_k` (anchors spread on a grid,
//!   `s` a quarter of the frame), weighted by `λ(t)` going from 1 to 0. Without the prior, all K
//!   masks start at the frame's centre with identical gradients and collapse onto one object.
//!
//! The checkpoint kept is the one with the least validation reconstruction MSE after annealing
//! ends (before that the loss is not comparable from one evaluation to the next).

use std::path::Path;
use std::time::Instant;

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Module, Tensor, Var, D};
use candle_nn::{VarBuilder, VarMap};
use orla_models::ops::{max_pool2x2, upsample_nearest2x, Activation, Conv2d};
use orla_models::{Adam, AdamConfig};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::dataset::FrameSet;
use crate::label::LabelRules;
use crate::ExtractorError;

/// Version of `expert.json`.
pub const EXPERT_VERSION: u32 = 1;

/// The expert's shape and loss weights (saved in `expert.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExpertConfig {
    /// Frame width (a multiple of 8).
    pub width: u32,
    /// Frame height (a multiple of 8).
    pub height: u32,
    /// K: the number of masks, the instance's maximum number of objects.
    pub objects: usize,
    /// Channels of the four down blocks (the up blocks mirror the first three).
    pub channels: [usize; 4],
    /// The Gaussian's σ in pixels once annealed: the paper's 2.5 px at 50 px, scaled to the frame (raised to
    /// the objects' radius by [`ExpertConfig::with_object_radius`] when that is larger).
    pub sigma_px: f32,
    /// σ at the start of training.
    pub sigma_start_px: f32,
    /// Fraction of the step or time budget over which σ and the anchor prior anneal.
    pub anneal_fraction: f32,
    /// Weight of the mask-matches-Gaussian term.
    pub mask_weight: f32,
    /// Weight of the masks-on-foreground term.
    pub fg_weight: f32,
    /// Colour distance (0..1 per channel, Euclidean over RGB) above which a pixel is foreground.
    pub fg_threshold: f32,
    /// Inverse temperature of the spatial softmax: `p_k = softmax(scale · m_k + λ·prior_k)`.
    /// Measured on Column-Balls (4-minute budgets, 2 cores): at 10 the softmax saturates on single
    /// pixels early and its gradient vanishes (mass on the background stayed at 0.98-1.0 on two of
    /// three instances); at 1 the mass moved onto the foreground within 150 steps (0.96 → 0.001).
    pub softmax_scale: f32,
    /// τ of the scope (see the module doc): mask k's softmax gets `τ · ln(scope_k + ε)`, where the
    /// scope is the foreground not yet covered by masks 1..k−1. 0 turns it off (the plain paper
    /// module); files written before it existed read as 0.
    #[serde(default)]
    pub scope_sharpness: f32,
    /// Half the typical object side in pixels, estimated from the training frames without gold
    /// ([`crate::label::typical_object_radius`]; 0 when unknown, as in files written before it
    /// existed). [`ExpertConfig::with_object_radius`] raises σ to it, and labelling uses it to
    /// tell two touching objects from two masks on one ([`crate::label::min_separation`]).
    #[serde(default)]
    pub object_radius_px: f32,
}

impl ExpertConfig {
    /// The paper's network for `objects` masks on `width`×`height` frames, with orla's loss.
    pub fn new(width: u32, height: u32, objects: usize) -> Self {
        Self {
            width,
            height,
            objects,
            channels: [32, 64, 128, 256],
            sigma_px: 2.5 * width as f32 / 50.0,
            sigma_start_px: 8.0 * width as f32 / 48.0,
            anneal_fraction: 0.4,
            mask_weight: 1.0,
            fg_weight: 1.0,
            fg_threshold: 0.1,
            softmax_scale: 1.0,
            scope_sharpness: 4.0,
            object_radius_px: 0.0,
        }
    }

    /// The same config for objects of `radius` px: σ becomes `max(σ, radius)` (and σ's starting
    /// value at least that). The paper's fixed σ (2.4 px at 48 px) covers only the middle of a
    /// larger sprite, so `x̂` cannot recompose it and the scope leaves its rim uncovered for the
    /// next mask. On Pizza 1 (8-px discs, radius 4 px; K = 3, batch 8, 2 cores, ~600 steps in 6
    /// minutes, `examples/expert_probe.rs`) the expert with σ = 2.4 px had a validation
    /// reconstruction error of 0.086 and put a centre within 2 px of 0.68 of the gold objects,
    /// never on the goal; with σ = 4 px, 0.0084 and 1.000 (median 0.09 px). Balls and Navigation's cells
    /// (radius ≤ 2 px) keep the paper's σ.
    pub fn with_object_radius(mut self, radius: f32) -> Self {
        self.object_radius_px = radius;
        self.sigma_px = self.sigma_px.max(radius);
        self.sigma_start_px = self.sigma_start_px.max(self.sigma_px);
        self
    }

    fn validate(&self) -> Result<(), ExtractorError> {
        if self.width == 0 || self.height == 0 || !self.width.is_multiple_of(8) || !self.height.is_multiple_of(8) {
            return Err(ExtractorError::invalid(
                "frame size",
                format!(
                    "{}x{}: the U-Net halves it three times, so both sides must be positive multiples of 8",
                    self.width, self.height
                ),
            ));
        }
        if self.objects == 0 || self.objects > 64 {
            return Err(ExtractorError::invalid(
                "objects",
                format!("{} masks: expected 1..=64", self.objects),
            ));
        }
        if self.channels.contains(&0) {
            return Err(ExtractorError::invalid(
                "channels",
                format!("{:?}: every block needs channels", self.channels),
            ));
        }
        if !(self.sigma_px > 0.0 && self.sigma_start_px >= self.sigma_px) {
            return Err(ExtractorError::invalid(
                "sigma_px",
                format!(
                    "σ {} px, start {} px: need 0 < σ ≤ start",
                    self.sigma_px, self.sigma_start_px
                ),
            ));
        }
        if !(self.softmax_scale.is_finite() && self.softmax_scale > 0.0) {
            return Err(ExtractorError::invalid(
                "softmax_scale",
                format!("{} must be positive", self.softmax_scale),
            ));
        }
        if !(self.scope_sharpness.is_finite() && self.scope_sharpness >= 0.0) {
            return Err(ExtractorError::invalid(
                "scope_sharpness",
                format!("{} must be 0 (off) or positive", self.scope_sharpness),
            ));
        }
        if !(self.object_radius_px.is_finite()
            && (0.0..=self.width.max(self.height) as f32).contains(&self.object_radius_px))
        {
            return Err(ExtractorError::invalid(
                "object_radius_px",
                format!("{} must be 0 (σ) or a radius inside the frame", self.object_radius_px),
            ));
        }
        if !(0.0..=1.0).contains(&self.anneal_fraction) {
            return Err(ExtractorError::invalid(
                "anneal_fraction",
                format!("{} is not in 0..=1", self.anneal_fraction),
            ));
        }
        Ok(())
    }
}

/// Two 3×3 convolutions with ReLU.
#[derive(Debug, Clone)]
struct Block {
    a: Conv2d,
    b: Conv2d,
}

impl Block {
    fn new(cin: usize, cout: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(Self {
            a: Conv2d::new(cin, cout, 3, 1, 1, vb.pp("a"))?.with_activation(Activation::Relu),
            b: Conv2d::new(cout, cout, 3, 1, 1, vb.pp("b"))?.with_activation(Activation::Relu),
        })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.b.forward(&self.a.forward(x)?)
    }
}

/// An additive attention gate (Oktay et al. 2018) over a skip connection.
#[derive(Debug, Clone)]
struct Gate {
    wgx: Conv2d,
    psi: Conv2d,
}

impl Gate {
    fn new(channels: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let mid = (channels / 2).max(1);
        Ok(Self {
            wgx: Conv2d::new(2 * channels, mid, 1, 1, 0, vb.pp("wgx"))?.with_activation(Activation::Relu),
            psi: Conv2d::new(mid, 1, 1, 1, 0, vb.pp("psi"))?,
        })
    }

    /// `skip` weighted by the gate computed from `up` and `skip`, and the concatenation the up
    /// block reads.
    fn forward(&self, up: &Tensor, skip: &Tensor) -> candle_core::Result<Tensor> {
        let both = Tensor::cat(&[up, skip], 1)?;
        let alpha = candle_nn::ops::sigmoid(&self.psi.forward(&self.wgx.forward(&both)?)?)?; // (B, 1, H, W)
        let gated = skip.broadcast_mul(&alpha)?;
        Tensor::cat(&[&gated, up], 1)
    }
}

/// The Attention U-Net: frames `(B, 3, H, W)` in `[−0.5, 0.5]` to K mask logits `(B, K, H, W)`.
#[derive(Debug, Clone)]
struct AttentionUNet {
    down: Vec<Block>,
    upconv: Vec<Conv2d>,
    gates: Vec<Gate>,
    up: Vec<Block>,
    out: Conv2d,
}

impl AttentionUNet {
    fn new(cfg: &ExpertConfig, vb: VarBuilder) -> candle_core::Result<Self> {
        let c = cfg.channels;
        let mut down = Vec::new();
        let mut cin = 3;
        for (i, &ch) in c.iter().enumerate() {
            down.push(Block::new(cin, ch, vb.pp(format!("down{i}")))?);
            cin = ch;
        }
        let (mut upconv, mut gates, mut up) = (Vec::new(), Vec::new(), Vec::new());
        for (n, level) in [2usize, 1, 0].into_iter().enumerate() {
            upconv.push(
                Conv2d::new(c[level + 1], c[level], 3, 1, 1, vb.pp(format!("upconv{n}")))?
                    .with_activation(Activation::Relu),
            );
            gates.push(Gate::new(c[level], vb.pp(format!("gate{n}")))?);
            up.push(Block::new(2 * c[level], c[level], vb.pp(format!("up{n}")))?);
        }
        let out = Conv2d::new(c[0], cfg.objects, 1, 1, 0, vb.pp("out"))?;
        Ok(Self {
            down,
            upconv,
            gates,
            up,
            out,
        })
    }

    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut skips = Vec::with_capacity(4);
        let mut h = x.clone();
        for (i, block) in self.down.iter().enumerate() {
            if i > 0 {
                h = max_pool2x2(&h)?;
            }
            h = block.forward(&h)?;
            skips.push(h.clone());
        }
        let mut h = skips.pop().expect("four levels");
        for ((upconv, gate), block) in self.upconv.iter().zip(&self.gates).zip(&self.up) {
            let u = upconv.forward(&upsample_nearest2x(&h)?)?;
            let skip = skips.pop().expect("a skip per up level");
            h = block.forward(&gate.forward(&u, &skip)?)?;
        }
        self.out.forward(&h)
    }
}

/// Pixel-centre coordinates and anchor priors of one frame size, as tensors.
#[derive(Debug, Clone)]
struct Grid {
    /// `(H·W, 2)`: `[x + 0.5, y + 0.5]` of each pixel.
    coords: Tensor,
    /// `(1, 1, H·W)` x and y coordinates.
    xs: Tensor,
    ys: Tensor,
    /// `(1, K, H·W)`: each mask's anchor prior (log-density up to a constant).
    prior: Tensor,
    /// The softmax's inverse temperature.
    scale: f32,
    /// `(K, 2)` anchor positions.
    anchors: Vec<[f32; 2]>,
}

impl Grid {
    fn new(cfg: &ExpertConfig, device: &Device) -> candle_core::Result<Self> {
        let (w, h) = (cfg.width as usize, cfg.height as usize);
        let mut coords = Vec::with_capacity(w * h * 2);
        for y in 0..h {
            for x in 0..w {
                coords.push(x as f32 + 0.5);
                coords.push(y as f32 + 0.5);
            }
        }
        let xs: Vec<f32> = coords.iter().step_by(2).copied().collect();
        let ys: Vec<f32> = coords.iter().skip(1).step_by(2).copied().collect();
        let k = cfg.objects;
        let cols = (k as f32).sqrt().ceil() as usize;
        let rows = k.div_ceil(cols);
        let anchors: Vec<[f32; 2]> = (0..k)
            .map(|i| {
                let (r, c) = (i / cols, i % cols);
                [
                    (c as f32 + 0.5) * w as f32 / cols as f32,
                    (r as f32 + 0.5) * h as f32 / rows as f32,
                ]
            })
            .collect();
        let s = w.min(h) as f32 / 4.0;
        let mut prior = Vec::with_capacity(k * w * h);
        for a in &anchors {
            for (x, y) in xs.iter().zip(&ys) {
                prior.push(-((x - a[0]).powi(2) + (y - a[1]).powi(2)) / (2.0 * s * s));
            }
        }
        Ok(Self {
            coords: Tensor::from_vec(coords, (w * h, 2), device)?,
            xs: Tensor::from_vec(xs, (1, 1, w * h), device)?,
            ys: Tensor::from_vec(ys, (1, 1, w * h), device)?,
            prior: Tensor::from_vec(prior, (1, k, w * h), device)?,
            anchors,
            scale: cfg.softmax_scale,
        })
    }

    /// Soft-argmax of each mask: the softmax `(B, K, H·W)` and the centres `(B, K, 2)`.
    ///
    /// With a scope (`(foreground (B, 1, H·W), σ, τ)`), the masks are placed one after another:
    /// mask k's logits get `τ · ln(scope + ε)`, then the scope loses mask k's Gaussian
    /// (`scope ← scope ⊙ (1 − g_k)`, the Gaussian detached), so mask k+1 looks at foreground that
    /// masks 1..k left uncovered.
    fn soft_argmax(
        &self,
        logits: &Tensor,
        prior_weight: f32,
        scope: Option<(&Tensor, f32, f32)>,
    ) -> candle_core::Result<(Tensor, Tensor)> {
        let (b, k, h, w) = logits.dims4()?;
        let mut flat = (logits.reshape((b, k, h * w))? * self.scale as f64)?;
        if prior_weight > 0.0 {
            flat = flat.broadcast_add(&(&self.prior * prior_weight as f64)?)?;
        }
        let Some((foreground, sigma, tau)) = scope.filter(|s| s.2 > 0.0) else {
            let p = candle_nn::ops::softmax(&flat, D::Minus1)?;
            let mu = p.reshape((b * k, h * w))?.matmul(&self.coords)?.reshape((b, k, 2))?;
            return Ok((p, mu));
        };
        let mut left = foreground.clone(); // (B, 1, HW)
        let (mut ps, mut mus) = (Vec::with_capacity(k), Vec::with_capacity(k));
        for i in 0..k {
            let bias = ((&left + SCOPE_EPSILON)?.log()? * tau as f64)?;
            let p = candle_nn::ops::softmax(&(flat.narrow(1, i, 1)? + bias)?, D::Minus1)?; // (B, 1, HW)
            let mu = p.reshape((b, h * w))?.matmul(&self.coords)?.reshape((b, 1, 2))?;
            if i + 1 < k {
                let g = self.gaussians(&mu.detach(), sigma)?;
                left = (left * (1.0 - g)?)?;
            }
            ps.push(p);
            mus.push(mu);
        }
        Ok((Tensor::cat(&ps, 1)?, Tensor::cat(&mus, 1)?))
    }

    /// The Gaussians `(B, K, H·W)` of σ around the centres `(B, K, 2)`.
    fn gaussians(&self, mu: &Tensor, sigma: f32) -> candle_core::Result<Tensor> {
        let mx = mu.narrow(2, 0, 1)?; // (B, K, 1)
        let my = mu.narrow(2, 1, 1)?;
        let dx = self.xs.broadcast_sub(&mx)?;
        let dy = self.ys.broadcast_sub(&my)?;
        let d2 = (dx.sqr()? + dy.sqr()?)?;
        (d2 * (-1.0 / (2.0 * sigma as f64 * sigma as f64)))?.exp()
    }
}

/// The ε in the scope's `ln(scope + ε)`: how far below the uncovered foreground the background
/// and covered pixels sit (ln 1e-4 ≈ −9.2, times τ).
const SCOPE_EPSILON: f64 = 1e-4;

/// The loss terms of one batch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LossParts {
    /// Reconstruction MSE over foreground pixels.
    pub reconstruction: f32,
    /// Σ_k mse(σ(m_k), g_k).
    pub mask: f32,
    /// Mean softmax mass on background pixels.
    pub foreground: f32,
}

/// A batch prepared for the network: normalised frames, residual to the background, foreground.
struct Batch {
    /// `(B, 3, H, W)` in `[−0.5, 0.5]`.
    input: Tensor,
    /// `(B, 3, H·W)`: `x − bg` in `[−1, 1]`.
    residual: Tensor,
    /// `(B, 1, H·W)`: 1 on foreground pixels.
    foreground: Tensor,
    /// Number of foreground pixels in the batch (at least 1).
    foreground_count: f32,
    /// Frames the loss is normalised by: this batch's, or the whole batch's for a shard of it.
    frames: usize,
}

impl Batch {
    /// Frames `r` of this batch, normalised as a share of the whole (see `orla_models::shards`).
    fn shard(&self, r: std::ops::Range<usize>) -> candle_core::Result<Batch> {
        let part = |t: &Tensor| t.narrow(0, r.start, r.len())?.contiguous();
        Ok(Batch {
            input: part(&self.input)?,
            residual: part(&self.residual)?,
            foreground: part(&self.foreground)?,
            foreground_count: self.foreground_count,
            frames: self.frames,
        })
    }
}

/// One trained (or training) expert.
pub struct Expert {
    cfg: ExpertConfig,
    varmap: VarMap,
    /// The variables of `varmap`, in `sorted_vars` order (the ones the gradients are for).
    vars: Vec<Var>,
    net: AttentionUNet,
    grid: Grid,
    /// The instance's background, `H·W·3` bytes (per-pixel median of its training frames).
    background: Vec<u8>,
}

/// `expert.json`: everything but the weights.
#[derive(Debug, Serialize, Deserialize)]
struct ExpertFile {
    version: u32,
    config: ExpertConfig,
    background: Vec<u8>,
}

/// Budget and cadence of [`Expert::train`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainOptions {
    /// Frames per step.
    pub batch: usize,
    /// Adam's learning rate (the paper's 5e-4).
    pub lr: f64,
    /// Stop after this many steps ...
    pub max_steps: u64,
    /// ... or this many seconds, whichever comes first; annealing follows the tighter of the two.
    pub max_seconds: f64,
    /// Evaluate on the validation frames every this many steps.
    pub eval_every: u64,
    /// At most this many validation frames per evaluation.
    pub val_frames: usize,
    /// Seed of the initial weights and of batch sampling.
    pub seed: u64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            batch: 16,
            lr: 5e-4,
            max_steps: u64::MAX,
            max_seconds: 600.0,
            eval_every: 50,
            val_frames: 256,
            seed: 4,
        }
    }
}

/// What [`Expert::train`] reports after each step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Progress {
    /// Steps taken.
    pub step: u64,
    /// Fraction of the budget used, 0..=1.
    pub fraction: f64,
    /// This step's loss terms.
    pub loss: LossParts,
    /// The latest validation reconstruction MSE, if any evaluation ran yet.
    pub val_reconstruction: Option<f32>,
    /// Seconds per step, averaged since the start.
    pub seconds_per_step: f64,
}

/// The outcome of a training run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainReport {
    /// Steps taken.
    pub steps: u64,
    /// Seconds spent.
    pub seconds: f64,
    /// The step whose weights were kept.
    pub best_step: u64,
    /// Validation reconstruction MSE of the kept weights.
    pub best_val_reconstruction: f32,
    /// The last step's loss terms.
    pub last_loss: LossParts,
}

/// Where one training step's time goes (seconds).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepTimes {
    /// Forward pass, loss and backward pass, of all shards (they overlap on their threads).
    pub gradients: f64,
    /// Adam.
    pub optimiser: f64,
    /// Both.
    pub total: f64,
    /// Shards the batch was split into (one per thread).
    pub shards: usize,
}

/// The per-pixel median of up to 2,000 frames of `set` (frames evenly spaced): the background of an
/// instance whose objects move, without knowing where they are.
pub fn estimate_background(set: &FrameSet) -> Result<Vec<u8>, ExtractorError> {
    if set.is_empty() {
        return Err(ExtractorError::invalid(
            "frames",
            "no frames to estimate a background from",
        ));
    }
    let n = set.size.rgb_len();
    let stride = set.len().div_ceil(2000).max(1);
    let picked: Vec<usize> = (0..set.len()).step_by(stride).collect();
    let mut hist = vec![0u32; n * 256];
    for &i in &picked {
        for (v, &byte) in set.frame(i).iter().enumerate() {
            hist[v * 256 + byte as usize] += 1;
        }
    }
    let half = picked.len() as u32 / 2;
    Ok((0..n)
        .map(|v| {
            let mut seen = 0;
            for (value, &count) in hist[v * 256..(v + 1) * 256].iter().enumerate() {
                seen += count;
                if seen > half {
                    return value as u8;
                }
            }
            255
        })
        .collect())
}

impl std::fmt::Debug for Expert {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Expert").field("cfg", &self.cfg).finish_non_exhaustive()
    }
}

impl Expert {
    /// A new expert with seeded initial weights and the given background (`H·W·3` bytes).
    pub fn new(cfg: ExpertConfig, background: Vec<u8>, seed: u64) -> Result<Self, ExtractorError> {
        cfg.validate()?;
        let expected = cfg.width as usize * cfg.height as usize * 3;
        if background.len() != expected {
            return Err(ExtractorError::invalid(
                "background",
                format!(
                    "{} bytes for a {}x{} frame (expected {expected})",
                    background.len(),
                    cfg.width,
                    cfg.height
                ),
            ));
        }
        let device = Device::Cpu;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &device);
        let net = AttentionUNet::new(&cfg, vb)?;
        orla_models::reseed(&varmap, seed)?;
        let grid = Grid::new(&cfg, &device)?;
        let vars = orla_models::sorted_vars(&varmap).into_iter().map(|(_, v)| v).collect();
        Ok(Self {
            cfg,
            varmap,
            vars,
            net,
            grid,
            background,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ExpertConfig {
        &self.cfg
    }

    /// The background the decoder composes on.
    pub fn background(&self) -> &[u8] {
        &self.background
    }

    /// How this expert's centres on `frames` become labels: its background, threshold and object
    /// radius, with the recurring shapes of `frames`.
    pub fn label_rules(&self, frames: &FrameSet) -> LabelRules<'_> {
        let shown = (0..frames.len()).map(|i| frames.frame(i));
        LabelRules::new(
            &self.background,
            self.config().fg_threshold,
            self.config().object_radius_px,
            shown,
            frames.size,
        )
    }

    /// Number of trainable parameters.
    pub fn parameter_count(&self) -> usize {
        orla_models::sorted_vars(&self.varmap)
            .iter()
            .map(|(_, v)| v.elem_count())
            .sum()
    }

    /// Frames `idx` of `set` as a network batch.
    fn batch(&self, set: &FrameSet, idx: &[usize]) -> Result<Batch, ExtractorError> {
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        if set.size.width as usize != w || set.size.height as usize != h {
            return Err(ExtractorError::invalid(
                "frame size",
                format!("{}x{} frames for an expert of {w}x{h}", set.size.width, set.size.height),
            ));
        }
        let hw = w * h;
        let b = idx.len();
        let mut input = vec![0f32; b * 3 * hw];
        let mut residual = vec![0f32; b * 3 * hw];
        let mut foreground = vec![0f32; b * hw];
        let thr2 = self.cfg.fg_threshold * self.cfg.fg_threshold;
        for (n, &i) in idx.iter().enumerate() {
            let frame = set.frame(i);
            for j in 0..hw {
                let mut d2 = 0.0;
                for c in 0..3 {
                    let x = frame[j * 3 + c] as f32 / 255.0;
                    let r = x - self.background[j * 3 + c] as f32 / 255.0;
                    input[(n * 3 + c) * hw + j] = x - 0.5;
                    residual[(n * 3 + c) * hw + j] = r;
                    d2 += r * r;
                }
                if d2 > thr2 {
                    foreground[n * hw + j] = 1.0;
                }
            }
        }
        let foreground_count = foreground.iter().sum::<f32>().max(1.0);
        let device = Device::Cpu;
        Ok(Batch {
            input: Tensor::from_vec(input, (b, 3, h, w), &device)?,
            residual: Tensor::from_vec(residual, (b, 3, hw), &device)?,
            foreground: Tensor::from_vec(foreground, (b, 1, hw), &device)?,
            foreground_count,
            frames: b,
        })
    }

    /// The loss of a batch at σ and prior weight λ: the total (for backward) and its parts.
    fn loss(&self, batch: &Batch, sigma: f32, prior_weight: f32) -> Result<(Tensor, LossParts), ExtractorError> {
        let logits = self.net.forward(&batch.input)?; // (B, K, H, W)
        let (b, k, h, w) = logits.dims4()?;
        let scope = (&batch.foreground, sigma, self.cfg.scope_sharpness);
        let (p, mu) = self.grid.soft_argmax(&logits, prior_weight, Some(scope))?;
        let g = self.grid.gaussians(&mu, sigma)?; // (B, K, HW)
                                                  // Reconstruction over the foreground: ‖r‖² (Σ_k g_k − 1)².
        let cover = (g.sum_keepdim(1)? - 1.0)?.sqr()?; // (B, 1, HW)
        let r2 = batch.residual.sqr()?.sum_keepdim(1)?; // (B, 1, HW)
        let rec = ((r2 * cover)?.sum_all()? / (3.0 * batch.foreground_count as f64))?;
        // Masks look like their Gaussians.
        let masks = candle_nn::ops::sigmoid(&logits.reshape((b, k, h * w))?)?;
        let mask = ((masks - &g)?.sqr()?.sum_all()? / (batch.frames * h * w) as f64)?;
        // Softmax mass on the background.
        let background = (1.0 - &batch.foreground)?; // (B, 1, HW)
        let fg = (p.broadcast_mul(&background)?.sum_all()? / (batch.frames * k) as f64)?;
        let total = ((&rec + (&mask * self.cfg.mask_weight as f64)?)? + (&fg * self.cfg.fg_weight as f64)?)?;
        let parts = LossParts {
            reconstruction: rec.to_scalar::<f32>()?,
            mask: mask.to_scalar::<f32>()?,
            foreground: fg.to_scalar::<f32>()?,
        };
        Ok((total, parts))
    }

    /// The gradients of the loss of `batch` and its parts, the batch split into one shard per
    /// thread (`orla_models::shards`): the same gradient as one backward pass over the whole batch.
    fn gradients(
        &self,
        batch: &Batch,
        sigma: f32,
        prior_weight: f32,
    ) -> Result<(GradStore, LossParts), ExtractorError> {
        let shards = orla_models::shards::default_shards(batch.frames);
        self.sharded_gradients(batch, sigma, prior_weight, &shards)
    }

    /// [`Expert::gradients`] over the given shards of the batch.
    fn sharded_gradients(
        &self,
        batch: &Batch,
        sigma: f32,
        prior_weight: f32,
        shards: &[std::ops::Range<usize>],
    ) -> Result<(GradStore, LossParts), ExtractorError> {
        let (grads, parts) = orla_models::shards::sharded_gradients(&self.vars, shards, |r| {
            self.loss(&batch.shard(r)?, sigma, prior_weight)
        })?;
        let mut sum = LossParts::default();
        for p in parts {
            sum.reconstruction += p.reconstruction;
            sum.mask += p.mask;
            sum.foreground += p.foreground;
        }
        Ok((grads, sum))
    }

    /// σ and the prior weight at `fraction` of the budget.
    fn schedule(&self, fraction: f64) -> (f32, f32) {
        let a = self.cfg.anneal_fraction as f64;
        let left = if a > 0.0 {
            (1.0 - fraction / a).clamp(0.0, 1.0) as f32
        } else {
            0.0
        };
        let sigma = self.cfg.sigma_px + (self.cfg.sigma_start_px - self.cfg.sigma_px) * left;
        (sigma, left)
    }

    /// Validation reconstruction MSE (final σ, no prior) over the first `limit` frames of `val`.
    pub fn validation_loss(&self, val: &FrameSet, limit: usize) -> Result<LossParts, ExtractorError> {
        let n = val.len().min(limit);
        if n == 0 {
            return Err(ExtractorError::invalid("validation frames", "none"));
        }
        let mut sum = LossParts::default();
        let chunk = 32;
        for start in (0..n).step_by(chunk) {
            let idx: Vec<usize> = (start..(start + chunk).min(n)).collect();
            let batch = self.batch(val, &idx)?;
            let (_, parts) = self.loss(&batch, self.cfg.sigma_px, 0.0)?;
            let wgt = idx.len() as f32 / n as f32;
            sum.reconstruction += parts.reconstruction * wgt;
            sum.mask += parts.mask * wgt;
            sum.foreground += parts.foreground * wgt;
        }
        Ok(sum)
    }

    /// Train on `train`, evaluating on `val`; the weights left are those of the best validation
    /// evaluation after annealing (or the last ones if none ran after it).
    pub fn train(
        &mut self,
        train: &FrameSet,
        val: &FrameSet,
        opts: &TrainOptions,
        mut on_progress: impl FnMut(&Progress),
    ) -> Result<TrainReport, ExtractorError> {
        if train.is_empty() || val.is_empty() {
            return Err(ExtractorError::invalid(
                "frames",
                format!(
                    "{} training and {} validation frames: both splits are needed",
                    train.len(),
                    val.len()
                ),
            ));
        }
        if opts.batch == 0 || opts.eval_every == 0 {
            return Err(ExtractorError::invalid(
                "batch",
                "batch and eval_every must be at least 1",
            ));
        }
        let mut adam = Adam::new(
            orla_models::sorted_vars(&self.varmap),
            AdamConfig {
                lr: opts.lr,
                ..AdamConfig::default()
            },
        );
        let mut rng = StdRng::seed_from_u64(opts.seed ^ 0xE8E7);
        let start = Instant::now();
        let fraction = |step: u64, secs: f64| {
            let by_steps = if opts.max_steps == u64::MAX {
                0.0
            } else {
                step as f64 / opts.max_steps as f64
            };
            let by_time = if opts.max_seconds.is_finite() {
                secs / opts.max_seconds
            } else {
                0.0
            };
            by_steps.max(by_time).min(1.0)
        };
        let mut best: Option<(u64, f32, Vec<u8>)> = None;
        let mut last_val = None;
        let mut last_loss = LossParts::default();
        let mut step = 0u64;
        loop {
            let f = fraction(step, start.elapsed().as_secs_f64());
            if step >= opts.max_steps || f >= 1.0 {
                break;
            }
            let (sigma, prior) = self.schedule(f);
            let idx: Vec<usize> = (0..opts.batch).map(|_| rng.random_range(0..train.len())).collect();
            let batch = self.batch(train, &idx)?;
            let (grads, parts) = self.gradients(&batch, sigma, prior)?;
            adam.step(&grads)?;
            last_loss = parts;
            step += 1;
            let annealed = f >= self.cfg.anneal_fraction as f64;
            if step.is_multiple_of(opts.eval_every) && annealed {
                let v = self.validation_loss(val, opts.val_frames)?.reconstruction;
                last_val = Some(v);
                if best.as_ref().is_none_or(|(_, b, _)| v < *b) {
                    best = Some((step, v, orla_models::to_safetensors(&self.varmap)?));
                }
            }
            let secs = start.elapsed().as_secs_f64();
            on_progress(&Progress {
                step,
                fraction: fraction(step, secs),
                loss: parts,
                val_reconstruction: last_val,
                seconds_per_step: secs / step as f64,
            });
        }
        // The final weights compete too.
        let v = self.validation_loss(val, opts.val_frames)?.reconstruction;
        let (best_step, best_val) = match best {
            Some((s, b, bytes)) if b < v => {
                orla_models::load_safetensors(&self.varmap, &bytes)?;
                (s, b)
            }
            _ => (step, v),
        };
        Ok(TrainReport {
            steps: step,
            seconds: start.elapsed().as_secs_f64(),
            best_step,
            best_val_reconstruction: best_val,
            last_loss,
        })
    }

    /// The K centres `[x, y]` of each frame of `set`, in pixels.
    pub fn centres(&self, set: &FrameSet) -> Result<Vec<Vec<[f32; 2]>>, ExtractorError> {
        self.centres_reporting(set, &mut |_| {})
    }

    /// [`Expert::centres`], calling `done` with the frames finished so far after each batch (a
    /// large Atari set takes the better part of an hour on one core).
    pub fn centres_reporting(
        &self,
        set: &FrameSet,
        done: &mut dyn FnMut(usize),
    ) -> Result<Vec<Vec<[f32; 2]>>, ExtractorError> {
        let mut out = Vec::with_capacity(set.len());
        let chunk = 64;
        for start in (0..set.len()).step_by(chunk) {
            let idx: Vec<usize> = (start..(start + chunk).min(set.len())).collect();
            let batch = self.batch(set, &idx)?;
            let logits = self.net.forward(&batch.input)?;
            let scope = (&batch.foreground, self.cfg.sigma_px, self.cfg.scope_sharpness);
            let (_, mu) = self.grid.soft_argmax(&logits, 0.0, Some(scope))?;
            for frame in mu.to_vec3::<f32>()? {
                out.push(frame.into_iter().map(|c| [c[0], c[1]]).collect());
            }
            done(out.len());
        }
        Ok(out)
    }

    /// The anchors the masks start from (for display).
    pub fn anchors(&self) -> &[[f32; 2]] {
        &self.grid.anchors
    }

    /// Write `expert.safetensors` and `expert.json` into `dir`.
    pub fn save(&self, dir: &Path) -> Result<(), ExtractorError> {
        std::fs::create_dir_all(dir).map_err(|e| ExtractorError::io(dir, e))?;
        let path = dir.join("expert.safetensors");
        std::fs::write(&path, orla_models::to_safetensors(&self.varmap)?).map_err(|e| ExtractorError::io(&path, e))?;
        let path = dir.join("expert.json");
        let file = ExpertFile {
            version: EXPERT_VERSION,
            config: self.cfg.clone(),
            background: self.background.clone(),
        };
        std::fs::write(&path, serde_json::to_string(&file).expect("plain data serialises"))
            .map_err(|e| ExtractorError::io(&path, e))
    }

    /// Read what [`Expert::save`] wrote.
    pub fn load(dir: &Path) -> Result<Self, ExtractorError> {
        let path = dir.join("expert.json");
        let text = std::fs::read_to_string(&path).map_err(|e| ExtractorError::io(&path, e))?;
        let file: ExpertFile = serde_json::from_str(&text).map_err(|e| ExtractorError::Format {
            path: path.clone(),
            what: e.to_string(),
        })?;
        if file.version != EXPERT_VERSION {
            return Err(ExtractorError::Format {
                path,
                what: format!("version {} (this build reads {EXPERT_VERSION})", file.version),
            });
        }
        let expert = Expert::new(file.config, file.background, 0)?;
        let path = dir.join("expert.safetensors");
        let bytes = std::fs::read(&path).map_err(|e| ExtractorError::io(&path, e))?;
        orla_models::load_safetensors(&expert.varmap, &bytes)?;
        Ok(expert)
    }

    /// One forward+backward+Adam step on `batch` frames of `set` (for benchmarks): the seconds of
    /// the (sharded) gradient computation and of the optimiser step.
    pub fn timed_step(&self, set: &FrameSet, batch: usize, adam: &mut Adam) -> Result<StepTimes, ExtractorError> {
        let idx: Vec<usize> = (0..batch).map(|i| i % set.len()).collect();
        let b = self.batch(set, &idx)?;
        let t = Instant::now();
        let (grads, _) = self.gradients(&b, self.cfg.sigma_px, 0.0)?;
        let gradients = t.elapsed().as_secs_f64();
        adam.step(&grads)?;
        let total = t.elapsed().as_secs_f64();
        Ok(StepTimes {
            gradients,
            optimiser: total - gradients,
            total,
            shards: orla_models::shards::default_shards(batch).len(),
        })
    }

    /// A fresh optimiser over this expert's variables.
    pub fn optimiser(&self, lr: f64) -> Adam {
        Adam::new(
            orla_models::sorted_vars(&self.varmap),
            AdamConfig {
                lr,
                ..AdamConfig::default()
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::collect_frames;
    use orla_envs::EnvSpec;

    fn small(objects: usize) -> ExpertConfig {
        ExpertConfig {
            channels: [4, 8, 8, 8],
            ..ExpertConfig::new(48, 48, objects)
        }
    }

    fn frames(spec: &str, n: usize) -> FrameSet {
        collect_frames(&EnvSpec::parse(spec).unwrap(), 3, n, 1).unwrap()
    }

    #[test]
    fn background_is_the_domain_colour_where_objects_pass() {
        let set = frames("column-balls:balls=2", 200);
        let bg = estimate_background(&set).unwrap();
        let colour = orla_envs::Domain::ColumnBalls.info().background.0;
        let matching = bg.chunks(3).filter(|p| *p == colour).count();
        assert!(
            matching as f32 > 0.98 * (48 * 48) as f32,
            "{matching} background pixels"
        );
    }

    #[test]
    fn soft_argmax_and_gaussian_match_hand_values() {
        let cfg = small(2);
        let grid = Grid::new(&cfg, &Device::Cpu).unwrap();
        // Mask 0 peaked at pixel (10, 20), mask 1 at (30, 5): centres at the pixel centres.
        let mut logits = vec![-50f32; 2 * 48 * 48];
        logits[20 * 48 + 10] = 50.0;
        logits[48 * 48 + 5 * 48 + 30] = 50.0;
        let logits = Tensor::from_vec(logits, (1, 2, 48, 48), &Device::Cpu).unwrap();
        let (_, mu) = grid.soft_argmax(&logits, 0.0, None).unwrap();
        let mu = mu.to_vec3::<f32>().unwrap();
        assert!(
            (mu[0][0][0] - 10.5).abs() < 1e-3 && (mu[0][0][1] - 20.5).abs() < 1e-3,
            "{mu:?}"
        );
        assert!(
            (mu[0][1][0] - 30.5).abs() < 1e-3 && (mu[0][1][1] - 5.5).abs() < 1e-3,
            "{mu:?}"
        );
        let g = grid
            .gaussians(&Tensor::new(&[[[10.5f32, 20.5]]], &Device::Cpu).unwrap(), 2.0)
            .unwrap();
        let g = g.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!((g[20 * 48 + 10] - 1.0).abs() < 1e-6);
        // Two pixels right: exp(−4 / 8).
        assert!((g[20 * 48 + 12] - (-0.5f32).exp()).abs() < 1e-6);
    }

    #[test]
    fn the_scope_sends_the_second_mask_to_the_object_the_first_left() {
        let cfg = small(2);
        let grid = Grid::new(&cfg, &Device::Cpu).unwrap();
        // Two 4×4 objects, A around (10, 10) and B around (34, 30); both masks' logits prefer A.
        let mut fg = vec![0f32; 48 * 48];
        let mut logits = vec![0f32; 2 * 48 * 48];
        for y in 8..12 {
            for x in 8..12 {
                logits[y * 48 + x] = 6.0;
                logits[48 * 48 + y * 48 + x] = 2.0;
            }
        }
        for (x0, y0) in [(8usize, 8usize), (32, 28)] {
            for y in y0..y0 + 4 {
                for x in x0..x0 + 4 {
                    fg[y * 48 + x] = 1.0;
                }
            }
        }
        let fg = Tensor::from_vec(fg, (1, 1, 48 * 48), &Device::Cpu).unwrap();
        let logits = Tensor::from_vec(logits, (1, 2, 48, 48), &Device::Cpu).unwrap();
        let dist = |mu: &[f32], x: f32, y: f32| (mu[0] - x).hypot(mu[1] - y);
        let (_, mu) = grid.soft_argmax(&logits, 0.0, Some((&fg, 2.5, 4.0))).unwrap();
        let mu = mu.to_vec3::<f32>().unwrap();
        assert!(dist(&mu[0][0], 10.0, 10.0) < 0.5, "mask 0 on A: {mu:?}");
        assert!(dist(&mu[0][1], 34.0, 30.0) < 1.0, "mask 1 on B: {mu:?}");
        // Without the scope (the plain softmax over every pixel) mask 1 is nowhere near B.
        let (_, mu) = grid.soft_argmax(&logits, 0.0, Some((&fg, 2.5, 0.0))).unwrap();
        let mu = mu.to_vec3::<f32>().unwrap();
        assert!(dist(&mu[0][1], 34.0, 30.0) > 5.0, "{mu:?}");
    }

    #[test]
    fn every_variable_gets_a_gradient() {
        let set = frames("column-balls:balls=2", 20);
        let bg = estimate_background(&set).unwrap();
        let expert = Expert::new(small(3), bg, 1).unwrap();
        let batch = expert.batch(&set, &[0, 5, 10]).unwrap();
        let (loss, _) = expert.loss(&batch, 4.0, 0.5).unwrap();
        let grads = loss.backward().unwrap();
        for (name, var) in orla_models::sorted_vars(&expert.varmap) {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{name}: no gradient"));
            let norm = g.sqr().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(norm > 0.0, "{name}: zero gradient");
        }
    }

    #[test]
    fn centre_gradient_points_to_the_uncovered_object() {
        // One ball, one mask: the reconstruction term pulls the Gaussian's centre toward it.
        let cfg = small(1);
        let grid = Grid::new(&cfg, &Device::Cpu).unwrap();
        let mu = candle_core::Var::from_tensor(&Tensor::new(&[[[20.0f32, 24.0]]], &Device::Cpu).unwrap()).unwrap();
        let mut r2 = vec![0f32; 48 * 48];
        for y in 22..26 {
            for x in 24..28 {
                r2[y * 48 + x] = 1.0; // a ball centred at (26, 24)
            }
        }
        let r2 = Tensor::from_vec(r2, (1, 1, 48 * 48), &Device::Cpu).unwrap();
        let g = grid.gaussians(mu.as_tensor(), 3.0).unwrap();
        let loss = (r2 * (g.sum_keepdim(1).unwrap() - 1.0).unwrap().sqr().unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
        let grad = loss
            .backward()
            .unwrap()
            .get(mu.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert!(grad[0] < 0.0, "moving right lowers the loss: {grad:?}");
        assert!(
            grad[1].abs() < 1e-4 * grad[0].abs().max(1.0),
            "no vertical pull: {grad:?}"
        );
    }

    #[test]
    fn sharded_gradients_and_loss_equal_the_whole_batch_ones() {
        let set = frames("column-balls:balls=2", 20);
        let expert = Expert::new(small(3), estimate_background(&set).unwrap(), 1).unwrap();
        let batch = expert.batch(&set, &[0, 5, 10, 15, 19]).unwrap();
        let (whole, whole_parts) = expert
            .sharded_gradients(&batch, 4.0, 0.5, &orla_models::shards::shard_ranges(5, 1))
            .unwrap();
        let (split, split_parts) = expert.sharded_gradients(&batch, 4.0, 0.5, &[0..2, 2..5]).unwrap();
        let close = |a: f32, b: f32| (a - b).abs() <= 1e-4 * a.abs().max(b.abs()).max(1e-3);
        assert!(close(whole_parts.reconstruction, split_parts.reconstruction));
        assert!(close(whole_parts.mask, split_parts.mask));
        assert!(close(whole_parts.foreground, split_parts.foreground));
        let vars = orla_models::sorted_vars(&expert.varmap);
        let mut nonzero = 0;
        for (name, v) in &vars {
            let grad =
                |g: &GradStore| -> Vec<f32> { g.get(v.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap() };
            let (a, b) = (grad(&whole), grad(&split));
            let largest = a.iter().fold(0f32, |m, x| m.max(x.abs()));
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= 1e-3 * largest.max(1e-12), "{name}: {x} vs {y}");
            }
            nonzero += usize::from(largest > 0.0);
        }
        assert_eq!(nonzero, vars.len(), "every variable has a gradient");
    }

    #[test]
    fn save_load_round_trip_gives_the_same_centres() {
        let set = frames("column-balls:balls=1", 10);
        let bg = estimate_background(&set).unwrap();
        let expert = Expert::new(small(2), bg, 3).unwrap();
        let dir = std::env::temp_dir().join(format!("orla-expert-rt-{}", std::process::id()));
        expert.save(&dir).unwrap();
        let back = Expert::load(&dir).unwrap();
        assert_eq!(expert.centres(&set).unwrap(), back.centres(&set).unwrap());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_configs_are_named() {
        let err = Expert::new(ExpertConfig::new(50, 48, 2), vec![0; 50 * 48 * 3], 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("50x48"), "{err}");
        let err = Expert::new(ExpertConfig::new(48, 48, 0), vec![0; 48 * 48 * 3], 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("objects"), "{err}");
        let err = Expert::new(ExpertConfig::new(48, 48, 2), vec![0; 10], 0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("background"), "{err}");
    }

    #[test]
    fn a_short_training_lowers_the_loss() {
        let set = frames("column-balls:balls=1", 120);
        let bg = estimate_background(&set).unwrap();
        let mut expert = Expert::new(small(2), bg, 5).unwrap();
        let (train, val) = (set.slice(0..100), set.slice(100..120));
        let before = expert.validation_loss(&val, 20).unwrap();
        let opts = TrainOptions {
            batch: 8,
            lr: 3e-3,
            max_steps: 30,
            max_seconds: f64::INFINITY,
            eval_every: 10,
            val_frames: 20,
            seed: 1,
        };
        let report = expert.train(&train, &val, &opts, |_| {}).unwrap();
        assert_eq!(report.steps, 30);
        let after = expert.validation_loss(&val, 20).unwrap();
        let total = |p: LossParts| p.reconstruction + p.mask + p.foreground;
        assert!(total(after) < total(before), "{before:?} -> {after:?}");
    }
}
