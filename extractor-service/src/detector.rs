//! A small single-shot object detector, trained from scratch (CenterNet-style heatmap).
//!
//! Why this module exists: the experts ([`crate`] stage 2) are one Attention U-Net per training
//! instance, far too slow to run at every environment step and tied to the number of masks they
//! were trained with. The detector is trained once per domain on the union of their labels and
//! then finds any number of objects in a frame in well under a millisecond. No pretrained weights
//! exist for these frames, and none are needed: the objects are small solid-colour sprites on a
//! fixed background.
//!
//! Why CenterNet rather than anchor-based YOLO: one heatmap cell per object centre gives a
//! *variable* number of detections for free (every local maximum above a threshold is one object),
//! so a detector trained on frames with at most three balls finds five or eight; there are no anchor
//! shapes to tune and no per-cell object budget. Boxes are regressed at the peak only.
//!
//! Network, for a `width`×`height` RGB frame normalised to `[-0.5, 0.5]`:
//!
//! | layer | op | output (48×48 input) |
//! |---|---|---|
//! | `conv0` | 3×3 conv, stride 2, padding 1, ReLU | (B, channels\[0\], 24, 24) |
//! | `conv{i}`, i ≥ 1 | 3×3 conv, stride 1, padding 1, ReLU | (B, channels\[i\], 24, 24) |
//! | `head` | 1×1 conv, 5·4 outputs | (B, 20, 24, 24) |
//! | depth to space | each coarse cell's 4 groups of 5 → its 2×2 pixels | (B, 5, 48, 48) |
//!
//! The heatmap is on a stride-1 grid (`grid_stride` 1), but every layer still runs at stride 2:
//! the head predicts, for each coarse cell, the five outputs of each of its 2×2 pixels (ESPCN's
//! "pixel shuffle", Shi et al. 2016), which a cell's features can tell apart because the stride-2
//! stem read every pixel. It exists for sprites drawn over one another, which a stride-2 grid with
//! a 3×3 peak suppression merges when closer than ~4 px, and which the test suites draw often.
//! A `detector.json` without `grid_stride` keeps the stride-2 grid.
//!
//! The stride-1 grid alone is not enough, because the training suites rarely draw sprites over one
//! another; copy-paste augmentation ([`paste_objects`]) shows the detector such frames. What each
//! variant recalls is measured in `docs/results/extractor.md`.
//!
//! The first layer already has stride 2 (every pixel is still read: a 3×3 window at stride 2
//! overlaps its neighbours), so all later layers run on the 24×24 grid. The receptive field of a
//! grid cell is `3 + 4·(layers − 1)` pixels (11 px for the default three convolutions), more than the
//! largest sprite of every domain (the 8-px paddle), which the heatmap peak needs to find a centre.
//!
//! Why the default is three 12-channel layers and not a wider, stride-1 stem: inference on candle's
//! CPU backend is FLOP-bound (every layer is already one fused im2col + GEMM + bias + ReLU op of
//! `orla_models::ops`, the whole forward five ops), and the narrow stack is as accurate as wider
//! ones on these sprites (widths against frames/s: `docs/performance.md`). Wider stacks are one
//! config field away (`channels`). The layers stay at stride 2 rather than the stride 4 of many
//! small CenterNets: on Navigation's 11×11 grid, adjacent objects are 4.4 px apart, which a 4-px grid
//! would merge under the 3×3 peak suppression.
//!
//! [`Detector::detect`] splits a batch into slices of 4-8 frames run on the rayon threads in parallel
//! (data parallelism): for small layers that is faster than one batch-wide forward whose every GEMM
//! is split across threads, and small slices keep the activations in cache.
//!
//! The five head outputs per grid cell (`s = grid_stride` px, 1 by default) are:
//!
//! 0. the objectness logit: `sigmoid` of it is the heatmap;
//! 1. 2. the centre's offset `(dx, dy)` inside the cell, in cells: centre = `(cell + offset) · s`;
//! 3. 4. the box's width and height divided by [`SIZE_SCALE`] (8 px).
//!
//! Targets: a Gaussian heatmap (σ = 1 cell, peak exactly 1 at the cell holding each labelled centre,
//! the maximum where objects' Gaussians overlap) trained with CenterNet's penalty-reduced focal loss
//! (α = 2, β = 4), plus L1 losses on offset and size at the centre cells only; each of the three is
//! normalised by the number of objects in the batch. The loss is one custom op with a hand-written
//! backward (checked against finite differences in the tests), so training adds no chain of small
//! candle ops after the head.
//!
//! Decoding ([`decode`]): sigmoid heatmap, 3×3 local-maximum suppression (a cell is a peak when it
//! is ≥ all 8 neighbours), peaks with score ≥ `score_threshold`, then a greedy NMS by centre
//! distance (a detection within `min_separation_px` of a higher-scoring one is dropped), then the
//! `max_objects` best.
//!
//! Weight names (the tensors in `detector.safetensors`): `conv{i}.weight`, `conv{i}.bias`,
//! `head.weight` (5·r², C, 1, 1) with r = 2 / `grid_stride`, `head.bias`. Initial weights are drawn by
//! [`orla_models::init::reseed`] from the seed (PyTorch defaults), then the objectness bias is set
//! to −2.19 (a prior of 0.1, as in CenterNet) so that the focal loss starts stable.

use std::path::Path;
use std::time::Instant;

use candle_core::{CpuStorage, CustomOp1, DType, Device, Layout, Module, Shape, Tensor};
use candle_nn::{VarBuilder, VarMap};
use orla_envs::BBox;
use orla_models::ops::{Activation, Conv2d};
use orla_models::{Adam, AdamConfig};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::ExtractorError;
use crate::types::{dominant_color, Detection};

/// Result of this module.
pub type Result<T> = std::result::Result<T, ExtractorError>;

/// Stride in pixels of the coarse features: the first convolution halves the frame.
pub const STRIDE: usize = 2;

/// Outputs per grid cell: objectness logit, offset (dx, dy), size (w, h) / [`SIZE_SCALE`].
pub const HEAD_OUTPUTS: usize = 5;

/// Box sizes are regressed divided by this many pixels, so the size targets are of order 1.
pub const SIZE_SCALE: f32 = 8.0;

/// Standard deviation, in grid cells, of each object's Gaussian in the target heatmap.
pub const HEATMAP_SIGMA_CELLS: f32 = 1.0;

/// `grid_stride` of a `detector.json` written before the field existed.
fn coarse_grid_stride() -> usize {
    STRIDE
}

/// Initial bias of the objectness logit: `logit(0.1)`, CenterNet's prior.
const OBJECTNESS_PRIOR_LOGIT: f32 = -2.19;

/// Frames per forward pass inside [`Detector::detect`]: bounds memory for long inputs.
const DETECT_CHUNK: usize = 256;

/// Batches of at least twice this many frames are split across the rayon threads, each slice run
/// through the whole network on its own thread.
const MIN_FRAMES_PER_THREAD: usize = 4;

/// Largest slice of a data-parallel batch: past this the activations of a slice fall out of
/// cache and frames/s drop (measured: 64-frame slices ran ~1.5x slower per frame than 8-frame ones).
const MAX_FRAMES_PER_SLICE: usize = 8;

/// Global gradient-norm clip of a training step (a safety net; rarely active).
const CLIP_NORM: f64 = 10.0;

/// File names inside a detector directory.
const WEIGHTS_FILE: &str = "detector.safetensors";
const CONFIG_FILE: &str = "detector.json";

/// Shape of the detector and its decoding thresholds; saved as `detector.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    /// Frame width in pixels (even).
    pub width: u32,
    /// Frame height in pixels (even).
    pub height: u32,
    /// Output channels of the 3×3 convolutions; the first has stride 2, the others stride 1.
    pub channels: Vec<usize>,
    /// Pixels per heatmap cell: 1 (the default: the head predicts each 2×2 block's four pixels
    /// from its coarse cell, see the module doc) or 2 (one cell per coarse cell; detectors saved
    /// before the choice existed read as 2).
    #[serde(default = "coarse_grid_stride")]
    pub grid_stride: usize,
    /// Minimum heatmap score (`sigmoid` of the objectness logit) of a detection.
    pub score_threshold: f32,
    /// A detection whose centre lies closer than this (px) to a higher-scoring one is dropped.
    pub min_separation_px: f32,
}

impl Default for DetectorConfig {
    /// 48×48 frames, three 12-channel convolutions, a stride-1 heatmap, threshold 0.3, separation
    /// 1.5 px (two peaks of the stride-1 grid are at least 2 px apart).
    fn default() -> Self {
        Self {
            width: 48,
            height: 48,
            channels: vec![12, 12, 12],
            grid_stride: 1,
            score_threshold: 0.3,
            min_separation_px: 1.5,
        }
    }
}

impl DetectorConfig {
    /// Checks every field; the error names the field and value.
    pub fn validate(&self) -> Result<()> {
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if v == 0 || v % STRIDE as u32 != 0 || v > 4096 {
                return Err(ExtractorError::invalid(
                    field,
                    format!("{v}: must be even and in 2..=4096"),
                ));
            }
        }
        if !matches!(self.grid_stride, 1 | STRIDE) {
            return Err(ExtractorError::invalid(
                "grid_stride",
                format!("{}: must be 1 or {STRIDE}", self.grid_stride),
            ));
        }
        if self.channels.is_empty() || self.channels.iter().any(|&c| c == 0 || c > 1024) {
            return Err(ExtractorError::invalid(
                "channels",
                format!(
                    "{:?}: need at least one layer, each of 1..=1024 channels",
                    self.channels
                ),
            ));
        }
        if !(self.score_threshold.is_finite() && (0.0..=1.0).contains(&self.score_threshold)) {
            return Err(ExtractorError::invalid(
                "score_threshold",
                format!("{}: must be in [0, 1]", self.score_threshold),
            ));
        }
        if !(self.min_separation_px.is_finite() && self.min_separation_px >= 0.0) {
            return Err(ExtractorError::invalid(
                "min_separation_px",
                format!("{}: must be finite and >= 0", self.min_separation_px),
            ));
        }
        Ok(())
    }

    /// Heatmap cells per coarse cell along each side: `STRIDE / grid_stride`.
    fn cells_per_coarse_cell(&self) -> usize {
        STRIDE / self.grid_stride
    }

    /// The detection grid `(width, height)` in cells.
    pub fn grid(&self) -> (usize, usize) {
        (
            self.width as usize / self.grid_stride,
            self.height as usize / self.grid_stride,
        )
    }

    /// Bytes of one RGB u8 frame.
    pub fn frame_len(&self) -> usize {
        self.width as usize * self.height as usize * 3
    }
}

/// Frames and their labels for [`Detector::train`].
#[derive(Debug, Clone, Default)]
pub struct TrainSet {
    /// Frames, RGB u8 row-major HWC, back to back, each of the detector's size.
    pub frames: Vec<u8>,
    /// The objects of each frame (only `center` and `bbox` are used).
    pub labels: Vec<Vec<Detection>>,
}

impl TrainSet {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// Appends one frame and its labels.
    pub fn push(&mut self, frame: &[u8], labels: Vec<Detection>) {
        self.frames.extend_from_slice(frame);
        self.labels.push(labels);
    }
}

/// Hyperparameters of [`Detector::train`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainOptions {
    /// Frames per step.
    pub batch: usize,
    /// Adam's learning rate.
    pub lr: f64,
    /// Stop after this many steps.
    pub max_steps: usize,
    /// Stop after this many seconds (checked after each step).
    pub max_seconds: f64,
    /// Seed of batch sampling and augmentation.
    pub seed: u64,
    /// Random horizontal flips and translations by up to `shift_px` (background fill).
    pub augment: bool,
    /// Largest translation, in pixels, on each axis when `augment` is on.
    pub shift_px: u32,
    /// Copy-paste augmentation (with `augment` on): half the frames get 1..=`paste` labelled
    /// objects cut from other training frames pasted over them, half of those next to an object
    /// already there (see [`paste_objects`]). 0 turns it off.
    pub paste: usize,
}

impl Default for TrainOptions {
    /// Batch 16, lr 1e-3, 2000 steps or 60 s, seed 0, augmentation on with shifts up to 6 px and up
    /// to 4 pasted objects.
    fn default() -> Self {
        Self {
            batch: 16,
            lr: 1e-3,
            max_steps: 2000,
            max_seconds: 60.0,
            seed: 0,
            augment: true,
            shift_px: 6,
            paste: 4,
        }
    }
}

/// The three parts of the training loss, each normalised by the batch's number of objects.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Losses {
    /// Focal loss of the heatmap.
    pub heatmap: f32,
    /// L1 of the centre offset (cells), at centre cells.
    pub offset: f32,
    /// L1 of the box size (units of 8 px), at centre cells.
    pub size: f32,
}

impl Losses {
    /// The sum that is minimised.
    pub fn total(&self) -> f32 {
        self.heatmap + self.offset + self.size
    }
}

/// What [`Detector::train`] reports after each step.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Steps done so far (1 after the first).
    pub step: usize,
    /// Seconds since training started.
    pub seconds: f64,
    /// The losses of this step's batch.
    pub losses: Losses,
}

/// Summary of a finished training run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// Steps taken.
    pub steps: usize,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Mean losses over the last (up to) 20 steps.
    pub final_losses: Losses,
}

/// The detector: network, variables and configuration (see the module doc).
pub struct Detector {
    cfg: DetectorConfig,
    varmap: VarMap,
    convs: Vec<Conv2d>,
    head: Conv2d,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("cfg", &self.cfg)
            .finish_non_exhaustive()
    }
}

impl Detector {
    /// A freshly initialised detector; weights are a pure function of `seed`.
    pub fn new(cfg: DetectorConfig, seed: u64) -> Result<Self> {
        cfg.validate()?;
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let mut convs = Vec::with_capacity(cfg.channels.len());
        let mut cin = 3;
        for (i, &cout) in cfg.channels.iter().enumerate() {
            let stride = if i == 0 { STRIDE } else { 1 };
            convs.push(
                Conv2d::new(cin, cout, 3, stride, 1, vb.pp(format!("conv{i}")))?.with_activation(Activation::Relu),
            );
            cin = cout;
        }
        let r = cfg.cells_per_coarse_cell();
        let head = Conv2d::new(cin, HEAD_OUTPUTS * r * r, 1, 1, 0, vb.pp("head"))?;
        orla_models::reseed(&varmap, seed)?;
        // Objectness prior: set the first head bias, keep the seeded others.
        {
            let data = varmap
                .data()
                .lock()
                .map_err(|_| ExtractorError::invalid("varmap", "mutex poisoned"))?;
            if let Some(bias) = data.get("head.bias") {
                let mut b = bias.as_tensor().to_vec1::<f32>()?;
                // Head channel `o·r² + j` is output o at sub-cell j (see `forward`).
                let n = b.len();
                b[..n / HEAD_OUTPUTS].fill(OBJECTNESS_PRIOR_LOGIT);
                bias.set(&Tensor::from_vec(b, n, &Device::Cpu)?)?;
            }
        }
        Ok(Self {
            cfg,
            varmap,
            convs,
            head,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DetectorConfig {
        &self.cfg
    }

    /// Changes the decoding thresholds (the network is unchanged).
    pub fn set_thresholds(&mut self, score_threshold: f32, min_separation_px: f32) -> Result<()> {
        let cfg = DetectorConfig {
            score_threshold,
            min_separation_px,
            ..self.cfg.clone()
        };
        cfg.validate()?;
        self.cfg = cfg;
        Ok(())
    }

    /// The variables (for saving, optimisers and tests).
    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// Head maps (B, 5, gh, gw) of normalised frames (B, 3, H, W), on the grid of
    /// [`DetectorConfig::grid`].
    ///
    /// With `r = STRIDE / grid_stride` sub-cells a side, the head's `5·r²` channels at coarse cell
    /// `(cy, cx)` are rearranged ("depth to space", as in ESPCN's pixel shuffle) so that channel
    /// `o·r² + sy·r + sx` becomes output `o` at grid cell `(cy·r + sy, cx·r + sx)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let maps = self.forward_coarse(x)?;
        let r = self.cfg.cells_per_coarse_cell();
        if r == 1 {
            return Ok(maps);
        }
        let (b, _, ch, cw) = maps.dims4()?;
        Ok(maps
            .reshape((b, HEAD_OUTPUTS, r, r, ch, cw))?
            .permute((0, 1, 4, 2, 5, 3))?
            .reshape((b, HEAD_OUTPUTS, ch * r, cw * r))?)
    }

    /// The head's output before the depth-to-space rearrangement: `(B, 5·r², H/2, W/2)`, channel
    /// `(k·r + i)·r + j` holding output `k` of sub-cell `(i, j)` (row, column) of each coarse cell.
    fn forward_coarse(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for conv in &self.convs {
            h = conv.forward(&h)?; // conv + bias + ReLU, one op
        }
        Ok(self.head.forward(&h)?)
    }

    /// Checks `pixels` holds `count` frames of this detector's size.
    fn check_pixels(&self, pixels: &[u8], count: usize) -> Result<()> {
        let need = count.checked_mul(self.cfg.frame_len());
        if need != Some(pixels.len()) {
            return Err(ExtractorError::invalid(
                "pixels",
                format!(
                    "{} bytes for {count} frames of {}x{}x3 (expected {})",
                    pixels.len(),
                    self.cfg.width,
                    self.cfg.height,
                    need.map_or("overflow".to_string(), |n| n.to_string())
                ),
            ));
        }
        Ok(())
    }

    /// The objects in each of `count` frames of `pixels` (RGB u8 HWC, back to back), at most
    /// `max_objects` per frame, best first; `type_id` is `None`.
    pub fn detect(&self, pixels: &[u8], count: usize, max_objects: usize) -> Result<Vec<Vec<Detection>>> {
        self.check_pixels(pixels, count)?;
        let frame_len = self.cfg.frame_len();
        let threads = rayon::current_num_threads();
        if count >= 2 * MIN_FRAMES_PER_THREAD && threads > 1 {
            // Data-parallel: one slice of the batch per thread (see `MIN_FRAMES_PER_THREAD`).
            let per_thread = count
                .div_ceil(threads)
                .clamp(MIN_FRAMES_PER_THREAD, MAX_FRAMES_PER_SLICE);
            let parts: Vec<Result<Vec<Vec<Detection>>>> = pixels
                .par_chunks(per_thread * frame_len)
                .map(|chunk| self.detect_serial(chunk, max_objects))
                .collect();
            let mut out = Vec::with_capacity(count);
            for p in parts {
                out.extend(p?);
            }
            return Ok(out);
        }
        self.detect_serial(pixels, max_objects)
    }

    /// [`Detector::detect`] on the calling thread, in chunks of [`DETECT_CHUNK`] frames.
    fn detect_serial(&self, pixels: &[u8], max_objects: usize) -> Result<Vec<Vec<Detection>>> {
        let (gw, gh) = self.cfg.grid();
        let per = HEAD_OUTPUTS * gw * gh;
        let mut out = Vec::with_capacity(pixels.len() / self.cfg.frame_len());
        for chunk in pixels.chunks(DETECT_CHUNK * self.cfg.frame_len()) {
            let n = chunk.len() / self.cfg.frame_len();
            let x = to_input(chunk, n, &self.cfg)?;
            // The rearrangement `forward` does with tensor ops, done here on the frame's values.
            let coarse = self.forward_coarse(&x)?.flatten_all()?.to_vec1::<f32>()?;
            let r = self.cfg.cells_per_coarse_cell();
            let mut m = vec![0f32; per];
            for c in coarse.chunks(per) {
                depth_to_space(c, r, (gw / r, gh / r), &mut m);
                out.push(decode(
                    &m,
                    (gw, gh),
                    self.cfg.grid_stride,
                    (self.cfg.width as f32, self.cfg.height as f32),
                    self.cfg.score_threshold,
                    self.cfg.min_separation_px,
                    max_objects,
                )?);
            }
        }
        Ok(out)
    }

    /// Trains on `data` with Adam until `opts.max_steps` or `opts.max_seconds`, calling
    /// `on_progress` after every step.
    pub fn train(
        &mut self,
        data: &TrainSet,
        opts: &TrainOptions,
        mut on_progress: impl FnMut(&Progress),
    ) -> Result<TrainReport> {
        validate_train(&self.cfg, data, opts)?;
        let frame_len = self.cfg.frame_len();
        let backgrounds: Vec<[u8; 3]> = data.frames.chunks(frame_len).map(dominant_color).collect();
        let mut rng = StdRng::seed_from_u64(opts.seed);
        let mut adam = Adam::new(
            orla_models::sorted_vars(&self.varmap),
            AdamConfig {
                lr: opts.lr,
                ..AdamConfig::default()
            },
        );
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        let mut batch_px = vec![0u8; opts.batch * frame_len];
        let mut batch_labels: Vec<Vec<Detection>> = Vec::with_capacity(opts.batch);
        let start = Instant::now();
        let mut recent: Vec<Losses> = Vec::new();
        let mut step = 0;
        while step < opts.max_steps && start.elapsed().as_secs_f64() < opts.max_seconds {
            batch_labels.clear();
            for dst in batch_px.chunks_mut(frame_len) {
                let i = rng.random_range(0..data.len());
                let src = &data.frames[i * frame_len..(i + 1) * frame_len];
                let labels = if opts.augment {
                    let flip = rng.random_bool(0.5);
                    let s = opts.shift_px as i32;
                    let (dx, dy) = (rng.random_range(-s..=s), rng.random_range(-s..=s));
                    let mut labels = augment(src, &data.labels[i], (w, h), backgrounds[i], flip, (dx, dy), dst);
                    if opts.paste > 0 && rng.random_bool(0.5) {
                        let count = rng.random_range(1..=opts.paste);
                        paste_objects(
                            dst,
                            &mut labels,
                            (data, &backgrounds),
                            (w, h),
                            backgrounds[i],
                            count,
                            &mut rng,
                        );
                    }
                    labels
                } else {
                    dst.copy_from_slice(src);
                    data.labels[i].clone()
                };
                batch_labels.push(labels);
            }
            let x = to_input(&batch_px, opts.batch, &self.cfg)?;
            let loss_op = CenterLoss::new(&batch_labels, &self.cfg);
            let parts = self.forward(&x)?.apply_op1(loss_op)?; // (3,)
            let total = parts.sum_all()?;
            let grads = total.backward()?;
            adam.step_clipped(&grads, CLIP_NORM)?;
            let v = parts.to_vec1::<f32>()?;
            let losses = Losses {
                heatmap: v[0],
                offset: v[1],
                size: v[2],
            };
            step += 1;
            if recent.len() == 20 {
                recent.remove(0);
            }
            recent.push(losses);
            on_progress(&Progress {
                step,
                seconds: start.elapsed().as_secs_f64(),
                losses,
            });
        }
        let n = recent.len().max(1) as f32;
        let final_losses = Losses {
            heatmap: recent.iter().map(|l| l.heatmap).sum::<f32>() / n,
            offset: recent.iter().map(|l| l.offset).sum::<f32>() / n,
            size: recent.iter().map(|l| l.size).sum::<f32>() / n,
        };
        Ok(TrainReport {
            steps: step,
            seconds: start.elapsed().as_secs_f64(),
            final_losses,
        })
    }

    /// Writes `detector.safetensors` and `detector.json` into `dir` (created if missing).
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        let dir = dir.as_ref();
        std::fs::create_dir_all(dir).map_err(|e| ExtractorError::io(dir, e))?;
        let weights = dir.join(WEIGHTS_FILE);
        let bytes = orla_models::to_safetensors(&self.varmap)?;
        std::fs::write(&weights, bytes).map_err(|e| ExtractorError::io(&weights, e))?;
        let config = dir.join(CONFIG_FILE);
        let json = serde_json::to_string_pretty(&self.cfg).map_err(|e| ExtractorError::Format {
            path: config.clone(),
            what: e.to_string(),
        })?;
        std::fs::write(&config, json).map_err(|e| ExtractorError::io(&config, e))?;
        Ok(())
    }

    /// Reads a detector written by [`Detector::save`]; errors name the file at fault.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let config = dir.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&config).map_err(|e| ExtractorError::io(&config, e))?;
        let format = |path: &Path, what: String| ExtractorError::Format {
            path: path.to_path_buf(),
            what,
        };
        let cfg: DetectorConfig = serde_json::from_str(&text).map_err(|e| format(&config, e.to_string()))?;
        cfg.validate().map_err(|e| format(&config, e.to_string()))?;
        let det = Self::new(cfg, 0)?;
        let weights = dir.join(WEIGHTS_FILE);
        let bytes = std::fs::read(&weights).map_err(|e| ExtractorError::io(&weights, e))?;
        orla_models::load_safetensors(&det.varmap, &bytes).map_err(|e| format(&weights, e.to_string()))?;
        Ok(det)
    }
}

/// Checks a training call's inputs against the detector's configuration.
fn validate_train(cfg: &DetectorConfig, data: &TrainSet, opts: &TrainOptions) -> Result<()> {
    if data.is_empty() {
        return Err(ExtractorError::invalid("data", "no frames"));
    }
    if data.frames.len() != data.len() * cfg.frame_len() {
        return Err(ExtractorError::invalid(
            "data.frames",
            format!(
                "{} bytes for {} labelled frames of {}x{}x3",
                data.frames.len(),
                data.len(),
                cfg.width,
                cfg.height
            ),
        ));
    }
    for (i, labels) in data.labels.iter().enumerate() {
        for d in labels {
            let ok = d
                .center
                .iter()
                .chain(&[d.bbox.x0, d.bbox.y0, d.bbox.x1, d.bbox.y1])
                .all(|v| v.is_finite());
            if !ok {
                return Err(ExtractorError::invalid(
                    "data.labels",
                    format!("frame {i}: non-finite {d:?}"),
                ));
            }
        }
    }
    if opts.batch == 0 || opts.batch > 4096 {
        return Err(ExtractorError::invalid(
            "batch",
            format!("{}: must be in 1..=4096", opts.batch),
        ));
    }
    if !(opts.lr.is_finite() && opts.lr > 0.0) {
        return Err(ExtractorError::invalid("lr", format!("{}: must be > 0", opts.lr)));
    }
    if opts.max_seconds.is_nan() {
        return Err(ExtractorError::invalid("max_seconds", "NaN"));
    }
    if opts.shift_px > cfg.width.min(cfg.height) / 2 {
        return Err(ExtractorError::invalid(
            "shift_px",
            format!("{}: at most half the frame side", opts.shift_px),
        ));
    }
    Ok(())
}

/// `count` u8 HWC frames → a (count, 3, H, W) f32 tensor in `[-0.5, 0.5]`.
fn to_input(pixels: &[u8], count: usize, cfg: &DetectorConfig) -> Result<Tensor> {
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    let hw = w * h;
    let mut x = vec![0f32; count * 3 * hw];
    for (src, dst) in pixels.chunks(3 * hw).zip(x.chunks_mut(3 * hw)) {
        let (r, rest) = dst.split_at_mut(hw);
        let (g, b) = rest.split_at_mut(hw);
        for (i, px) in src.chunks_exact(3).enumerate() {
            r[i] = px[0] as f32 * (1.0 / 255.0) - 0.5;
            g[i] = px[1] as f32 * (1.0 / 255.0) - 0.5;
            b[i] = px[2] as f32 * (1.0 / 255.0) - 0.5;
        }
    }
    Ok(Tensor::from_vec(x, (count, 3, h, w), &Device::Cpu)?)
}

/// Writes into `dst` the frame `src` flipped (optional) then shifted by `shift` px with
/// `background` fill, and returns the labels moved alike (objects whose centre leaves the frame
/// are dropped, boxes are clipped).
fn augment(
    src: &[u8],
    labels: &[Detection],
    (w, h): (usize, usize),
    background: [u8; 3],
    flip: bool,
    (dx, dy): (i32, i32),
    dst: &mut [u8],
) -> Vec<Detection> {
    for px in dst.chunks_exact_mut(3) {
        px.copy_from_slice(&background);
    }
    for y in 0..h {
        let ty = y as i32 + dy;
        if ty < 0 || ty >= h as i32 {
            continue;
        }
        for x in 0..w {
            let sx = if flip { w - 1 - x } else { x };
            let tx = x as i32 + dx;
            if tx < 0 || tx >= w as i32 {
                continue;
            }
            let (s, t) = ((y * w + sx) * 3, (ty as usize * w + tx as usize) * 3);
            dst[t..t + 3].copy_from_slice(&src[s..s + 3]);
        }
    }
    let (wf, hf) = (w as f32, h as f32);
    labels
        .iter()
        .filter_map(|d| {
            let mx = |x: f32| if flip { wf - x } else { x };
            let (x0, x1) = if flip {
                (mx(d.bbox.x1), mx(d.bbox.x0))
            } else {
                (d.bbox.x0, d.bbox.x1)
            };
            let cx = mx(d.center[0]) + dx as f32;
            let cy = d.center[1] + dy as f32;
            if !(0.0..wf).contains(&cx) || !(0.0..hf).contains(&cy) {
                return None;
            }
            let bbox = BBox {
                x0: (x0 + dx as f32).clamp(0.0, wf),
                y0: (d.bbox.y0 + dy as f32).clamp(0.0, hf),
                x1: (x1 + dx as f32).clamp(0.0, wf),
                y1: (d.bbox.y1 + dy as f32).clamp(0.0, hf),
            };
            Some(Detection {
                center: [cx, cy],
                bbox,
                ..*d
            })
        })
        .collect()
}

/// Copy-paste augmentation (after Ghiasi et al. 2021, and YOLOv5's): pastes `count` objects, each
/// a random label of a random training frame cut out as the pixels of its box that differ from
/// that frame's background colour, onto `dst` (background `background`), and adds their labels.
///
/// Why: the training suites rarely draw sprites over one another (Column-Balls 1-3 in fixed
/// columns: 0.3% of balls have another within 4 px) while the test suites often do (Column-Balls
/// 5 with random columns: 17%), so without it the detector never learns to split two overlapping
/// sprites. Half the pastes therefore land next to an object already in the frame (centre offset
/// up to one object size on each axis, at least 1.5 px away), the others anywhere. A label whose
/// box no longer shows a pixel of its own (covered, or background) is removed: it could not be
/// found. Pastes closer than 1.5 px to a label already there are skipped.
fn paste_objects(
    dst: &mut [u8],
    labels: &mut Vec<Detection>,
    (data, backgrounds): (&TrainSet, &[[u8; 3]]),
    (w, h): (usize, usize),
    background: [u8; 3],
    count: usize,
    rng: &mut StdRng,
) {
    let frame_len = w * h * 3;
    let mut covered = vec![false; w * h];
    for _ in 0..count {
        let j = rng.random_range(0..data.len());
        let Some(d) = (!data.labels[j].is_empty()).then(|| data.labels[j][rng.random_range(0..data.labels[j].len())])
        else {
            continue;
        };
        let (x0, y0) = (d.bbox.x0.floor().max(0.0) as usize, d.bbox.y0.floor().max(0.0) as usize);
        let (x1, y1) = (
            d.bbox.x1.ceil().min(w as f32) as usize,
            d.bbox.y1.ceil().min(h as f32) as usize,
        );
        let (bw, bh) = (x1.saturating_sub(x0), y1.saturating_sub(y0));
        if bw == 0 || bh == 0 || bw >= w || bh >= h {
            continue;
        }
        // Where the box's top-left corner goes.
        let (tx, ty) = if !labels.is_empty() && rng.random_bool(0.5) {
            let e = labels[rng.random_range(0..labels.len())];
            let ox = rng.random_range(-(bw as f32)..=bw as f32);
            let oy = rng.random_range(-(bh as f32)..=bh as f32);
            let (cx, cy) = (e.center[0] + ox, e.center[1] + oy);
            let (tx, ty) = (
                (cx - (d.center[0] - x0 as f32)).round(),
                (cy - (d.center[1] - y0 as f32)).round(),
            );
            (
                tx.clamp(0.0, (w - bw) as f32) as usize,
                ty.clamp(0.0, (h - bh) as f32) as usize,
            )
        } else {
            (rng.random_range(0..=w - bw), rng.random_range(0..=h - bh))
        };
        let (sx, sy) = (tx as f32 - x0 as f32, ty as f32 - y0 as f32);
        let center = [d.center[0] + sx, d.center[1] + sy];
        if labels
            .iter()
            .any(|e| (e.center[0] - center[0]).hypot(e.center[1] - center[1]) < 1.5)
        {
            continue;
        }
        let src = &data.frames[j * frame_len..(j + 1) * frame_len];
        let bg = backgrounds[j];
        for y in 0..bh {
            for x in 0..bw {
                let s = ((y0 + y) * w + x0 + x) * 3;
                if src[s..s + 3] == bg {
                    continue;
                }
                let t = (ty + y) * w + tx + x;
                dst[t * 3..t * 3 + 3].copy_from_slice(&src[s..s + 3]);
                covered[t] = true;
            }
        }
        labels.retain(|e| {
            let (ex0, ey0) = (e.bbox.x0.floor().max(0.0) as usize, e.bbox.y0.floor().max(0.0) as usize);
            let (ex1, ey1) = (
                e.bbox.x1.ceil().min(w as f32) as usize,
                e.bbox.y1.ceil().min(h as f32) as usize,
            );
            (ey0..ey1).any(|y| (ex0..ex1).any(|x| !covered[y * w + x] && dst[(y * w + x) * 3..][..3] != background))
        });
        covered.fill(false);
        labels.push(Detection {
            center,
            bbox: BBox {
                x0: d.bbox.x0 + sx,
                y0: d.bbox.y0 + sy,
                x1: d.bbox.x1 + sx,
                y1: d.bbox.y1 + sy,
            },
            ..d
        });
    }
}

/// `sigmoid(x)`.
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// `ln(1 + e^z)` without overflow.
fn softplus(z: f32) -> f32 {
    z.max(0.0) + (-z.abs()).exp().ln_1p()
}

/// One frame's coarse head output (`5·r²` planes of `cw × ch`, see `Detector::forward_coarse`)
/// rearranged into the `5` planes of `(cw·r) × (ch·r)` that [`decode`] reads.
fn depth_to_space(coarse: &[f32], r: usize, (cw, ch): (usize, usize), out: &mut [f32]) {
    let (w, plane) = (cw * r, cw * ch);
    for k in 0..HEAD_OUTPUTS {
        for i in 0..r {
            for j in 0..r {
                let src = &coarse[((k * r + i) * r + j) * plane..][..plane];
                for (y, row) in src.chunks(cw).enumerate() {
                    let dst = &mut out[k * plane * r * r + (y * r + i) * w..][..w];
                    for (x, v) in row.iter().enumerate() {
                        dst[x * r + j] = *v;
                    }
                }
            }
        }
    }
}

/// Decodes one frame's head maps (5, gh, gw), channel-major as the network emits them, into at
/// most `max_objects` detections, best first (see the module doc). `frame` is the frame's
/// `(width, height)` in pixels; centres and boxes are clipped to it.
pub fn decode(
    maps: &[f32],
    (gw, gh): (usize, usize),
    stride: usize,
    frame: (f32, f32),
    score_threshold: f32,
    min_separation_px: f32,
    max_objects: usize,
) -> Result<Vec<Detection>> {
    let cells = gw * gh;
    if maps.len() != HEAD_OUTPUTS * cells {
        return Err(ExtractorError::invalid(
            "maps",
            format!(
                "{} values for a {gw}x{gh} grid (expected {})",
                maps.len(),
                HEAD_OUTPUTS * cells
            ),
        ));
    }
    let (fw, fh) = frame;
    if !(fw.is_finite() && fh.is_finite() && fw >= 1.0 && fh >= 1.0) {
        return Err(ExtractorError::invalid(
            "frame",
            format!("{fw}x{fh}: sides must be finite and >= 1"),
        ));
    }
    let heat = &maps[..cells];
    // Most cells are background: a logit below the threshold's (less a margin for rounding, the
    // exact test on the score follows) cannot score, so its neighbourhood is not read.
    let min_logit = if score_threshold > 0.0 {
        let t = score_threshold.min(1.0 - 1e-6);
        (t / (1.0 - t)).ln() - 1e-3
    } else {
        f32::NEG_INFINITY
    };
    let mut peaks: Vec<(f32, usize)> = Vec::new();
    for gy in 0..gh {
        for gx in 0..gw {
            let v = heat[gy * gw + gx];
            if v.is_nan() || v < min_logit {
                continue;
            }
            let mut is_peak = v.is_finite();
            for ny in gy.saturating_sub(1)..(gy + 2).min(gh) {
                for nx in gx.saturating_sub(1)..(gx + 2).min(gw) {
                    if heat[ny * gw + nx] > v {
                        is_peak = false;
                    }
                }
            }
            if is_peak {
                let score = sigmoid(v);
                if score >= score_threshold {
                    peaks.push((score, gy * gw + gx));
                }
            }
        }
    }
    peaks.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let s = stride as f32;
    let sep2 = min_separation_px * min_separation_px;
    let mut out: Vec<Detection> = Vec::new();
    for (score, c) in peaks {
        if out.len() >= max_objects {
            break;
        }
        let (gx, gy) = ((c % gw) as f32, (c / gw) as f32);
        let cx = ((gx + maps[cells + c]) * s).clamp(0.0, fw);
        let cy = ((gy + maps[2 * cells + c]) * s).clamp(0.0, fh);
        let too_close = out.iter().any(|d| {
            let (ex, ey) = (d.center[0] - cx, d.center[1] - cy);
            ex * ex + ey * ey < sep2
        });
        if too_close {
            continue;
        }
        let bw = (maps[3 * cells + c] * SIZE_SCALE).clamp(1.0, fw);
        let bh = (maps[4 * cells + c] * SIZE_SCALE).clamp(1.0, fh);
        out.push(Detection {
            center: [cx, cy],
            bbox: BBox {
                x0: (cx - bw * 0.5).max(0.0),
                y0: (cy - bh * 0.5).max(0.0),
                x1: (cx + bw * 0.5).min(fw),
                y1: (cy + bh * 0.5).min(fh),
            },
            type_id: None,
            score,
        });
    }
    Ok(out)
}

/// One labelled centre: its cell (flat index within the batch's grid planes) and regression targets.
#[derive(Debug, Clone, Copy)]
struct CentreTarget {
    /// Image in the batch.
    b: usize,
    /// Cell index `gy · gw + gx`.
    cell: usize,
    /// Offset `(dx, dy)` in cells.
    offset: [f32; 2],
    /// Size `(w, h)` / [`SIZE_SCALE`].
    size: [f32; 2],
}

/// The detector's training loss as one custom op: head maps (B, 5, gh, gw) → `[focal, offset L1,
/// size L1]`, each divided by the number of objects (at least 1), with an exact hand-written
/// backward.
struct CenterLoss {
    /// Target heatmap (B, gh, gw).
    heat: Vec<f32>,
    centres: Vec<CentreTarget>,
    grid: (usize, usize),
}

impl CenterLoss {
    /// Targets for `labels` (one list per image) on `cfg`'s grid.
    fn new(labels: &[Vec<Detection>], cfg: &DetectorConfig) -> Self {
        let (gw, gh) = cfg.grid();
        let mut heat = vec![0f32; labels.len() * gw * gh];
        let mut centres = Vec::new();
        let s = cfg.grid_stride as f32;
        let radius = (3.0 * HEATMAP_SIGMA_CELLS).ceil() as i64;
        let inv2s2 = 1.0 / (2.0 * HEATMAP_SIGMA_CELLS * HEATMAP_SIGMA_CELLS);
        for (b, objs) in labels.iter().enumerate() {
            let plane = &mut heat[b * gw * gh..(b + 1) * gw * gh];
            for d in objs {
                let (fx, fy) = (d.center[0] / s, d.center[1] / s);
                let (cx, cy) = (fx.floor() as i64, fy.floor() as i64);
                if cx < 0 || cy < 0 || cx >= gw as i64 || cy >= gh as i64 {
                    continue;
                }
                for y in (cy - radius).max(0)..=(cy + radius).min(gh as i64 - 1) {
                    for x in (cx - radius).max(0)..=(cx + radius).min(gw as i64 - 1) {
                        let d2 = ((x - cx).pow(2) + (y - cy).pow(2)) as f32;
                        let v = (-d2 * inv2s2).exp();
                        let t = &mut plane[y as usize * gw + x as usize];
                        *t = t.max(v);
                    }
                }
                centres.push(CentreTarget {
                    b,
                    cell: cy as usize * gw + cx as usize,
                    offset: [fx - cx as f32, fy - cy as f32],
                    size: [
                        (d.bbox.x1 - d.bbox.x0).max(0.0) / SIZE_SCALE,
                        (d.bbox.y1 - d.bbox.y0).max(0.0) / SIZE_SCALE,
                    ],
                });
            }
        }
        Self {
            heat,
            centres,
            grid: (gw, gh),
        }
    }

    /// Loss parts and, when `weights` is given, the gradient of `Σ weights[i] · part[i]`.
    fn eval(&self, maps: &[f32], weights: Option<[f32; 3]>) -> ([f32; 3], Vec<f32>) {
        let (gw, gh) = self.grid;
        let cells = gw * gh;
        let norm = 1.0 / self.centres.len().max(1) as f32;
        let mut grad = if weights.is_some() {
            vec![0f32; maps.len()]
        } else {
            Vec::new()
        };
        let [w_heat, w_off, w_size] = weights.unwrap_or([0.0; 3]);
        let mut focal = 0f64;
        for (i, &y) in self.heat.iter().enumerate() {
            let (b, c) = (i / cells, i % cells);
            let idx = b * HEAD_OUTPUTS * cells + c;
            let x = maps[idx];
            let p = sigmoid(x);
            let (loss, dldx) = if y >= 1.0 {
                // -(1-p)^2 log p
                let logp = -softplus(-x);
                let q = 1.0 - p;
                (-q * q * logp, 2.0 * p * q * q * logp - q * q * q)
            } else {
                // -(1-y)^4 p^2 log(1-p)
                let log1mp = -softplus(x);
                let wgt = (1.0 - y).powi(4);
                (
                    -wgt * p * p * log1mp,
                    -wgt * (2.0 * p * p * (1.0 - p) * log1mp - p * p * p),
                )
            };
            focal += loss as f64;
            if weights.is_some() {
                grad[idx] = w_heat * norm * dldx;
            }
        }
        let (mut off, mut size) = (0f32, 0f32);
        for t in &self.centres {
            let base = t.b * HEAD_OUTPUTS * cells + t.cell;
            for k in 0..2 {
                let io = base + (1 + k) * cells;
                let is = base + (3 + k) * cells;
                let (eo, es) = (maps[io] - t.offset[k], maps[is] - t.size[k]);
                off += eo.abs();
                size += es.abs();
                if weights.is_some() {
                    grad[io] += w_off * norm * eo.signum() * (eo != 0.0) as u8 as f32;
                    grad[is] += w_size * norm * es.signum() * (es != 0.0) as u8 as f32;
                }
            }
        }
        ([focal as f32 * norm, off * norm, size * norm], grad)
    }

    /// Checks the head maps' shape against the targets.
    fn check(&self, dims: &[usize]) -> candle_core::Result<()> {
        let (gw, gh) = self.grid;
        let b = self.heat.len() / (gw * gh);
        if dims != [b, HEAD_OUTPUTS, gh, gw] {
            candle_core::bail!("detector loss: maps {dims:?} do not fit targets ({b}, {HEAD_OUTPUTS}, {gh}, {gw})")
        }
        Ok(())
    }
}

impl CustomOp1 for CenterLoss {
    fn name(&self) -> &'static str {
        "orla-detector-loss"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        self.check(layout.dims())?;
        let CpuStorage::F32(v) = storage else {
            candle_core::bail!("detector loss: maps must be f32")
        };
        let Some((start, end)) = layout.contiguous_offsets() else {
            candle_core::bail!("detector loss: maps must be contiguous")
        };
        let (parts, _) = self.eval(&v[start..end], None);
        Ok((CpuStorage::F32(parts.to_vec()), Shape::from(3)))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> candle_core::Result<Option<Tensor>> {
        self.check(arg.dims())?;
        let maps = arg.flatten_all()?.to_vec1::<f32>()?;
        let g = grad_res.to_vec1::<f32>()?;
        let (_, grad) = self.eval(&maps, Some([g[0], g[1], g[2]]));
        Ok(Some(Tensor::from_vec(grad, arg.shape(), arg.device())?))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use orla_envs::{Frame, FrameSize, Rgb, Shape as SpriteShape, Sprite};

    /// Synthetic frame colours: background, disc colour, rect colour.
    pub(crate) const BG: Rgb = Rgb([24, 24, 24]);
    pub(crate) const COLORS: [Rgb; 2] = [Rgb([230, 50, 50]), Rgb([40, 200, 80])];

    /// `n` frames of 48×48, each with between `lo` and `hi` objects (random 4×4 discs of colour 0
    /// or 8×2/3×6 rects of colour 1), centres at least 7 px apart; labels carry the true type.
    pub(crate) fn synthetic(n: usize, lo: usize, hi: usize, seed: u64) -> (TrainSet, Vec<Vec<u8>>) {
        let mut rng = StdRng::seed_from_u64(seed);
        let size = FrameSize::DEFAULT;
        let mut set = TrainSet::default();
        let mut types = Vec::new();
        for _ in 0..n {
            let mut frame = Frame::new(size);
            frame.fill(BG);
            let k = rng.random_range(lo..=hi);
            let mut labels: Vec<Detection> = Vec::new();
            let mut ts = Vec::new();
            let mut tries = 0;
            while labels.len() < k && tries < 1000 {
                tries += 1;
                let t = rng.random_range(0..2u8);
                let (bw, bh) = match (t, rng.random_bool(0.5)) {
                    (0, _) => (4.0, 4.0),
                    (_, true) => (8.0, 2.0),
                    (_, false) => (3.0, 6.0),
                };
                let x0 = rng.random_range(1..(48 - bw as i32)) as f32;
                let y0 = rng.random_range(1..(48 - bh as i32)) as f32;
                let bbox = BBox {
                    x0,
                    y0,
                    x1: x0 + bw,
                    y1: y0 + bh,
                };
                let c = bbox.center();
                if labels
                    .iter()
                    .any(|d| (d.center[0] - c[0]).hypot(d.center[1] - c[1]) < 7.0)
                {
                    continue;
                }
                let shape = if t == 0 { SpriteShape::Disc } else { SpriteShape::Rect };
                frame.draw(
                    &bbox,
                    Sprite {
                        color: COLORS[t as usize],
                        shape,
                    },
                );
                labels.push(Detection {
                    center: c,
                    bbox,
                    type_id: Some(t),
                    score: 1.0,
                });
                ts.push(t);
            }
            set.push(frame.data(), labels);
            types.push(ts);
        }
        (set, types)
    }

    fn logit(p: f32) -> f32 {
        (p / (1.0 - p)).ln()
    }

    #[test]
    fn config_validation_and_defaults() {
        DetectorConfig::default().validate().unwrap();
        assert_eq!(DetectorConfig::default().grid(), (48, 48));
        let coarse = DetectorConfig {
            grid_stride: 2,
            ..DetectorConfig::default()
        };
        assert_eq!(coarse.grid(), (24, 24));
        let bad = DetectorConfig {
            grid_stride: 3,
            ..DetectorConfig::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("grid_stride"));
        let bad = [
            DetectorConfig {
                width: 47,
                ..Default::default()
            },
            DetectorConfig {
                channels: vec![],
                ..Default::default()
            },
            DetectorConfig {
                score_threshold: 1.5,
                ..Default::default()
            },
            DetectorConfig {
                min_separation_px: f32::NAN,
                ..Default::default()
            },
        ];
        for cfg in bad {
            assert!(matches!(Detector::new(cfg, 0), Err(ExtractorError::Invalid { .. })));
        }
        let det = Detector::new(DetectorConfig::default(), 0).unwrap();
        let err = det.detect(&[0u8; 100], 1, 5).unwrap_err().to_string();
        assert!(err.contains("pixels"), "{err}");
        assert!(det.detect(&[], 0, 5).unwrap().is_empty());
        let err = Detector::new(DetectorConfig::default(), 0)
            .unwrap()
            .train(&TrainSet::default(), &TrainOptions::default(), |_| {})
            .unwrap_err();
        assert!(matches!(err, ExtractorError::Invalid { field: "data", .. }));
    }

    #[test]
    fn depth_to_space_matches_the_tensor_rearrangement() {
        let (r, cw, ch) = (2, 3, 2);
        let n = HEAD_OUTPUTS * r * r * cw * ch;
        let coarse: Vec<f32> = (0..n).map(|i| i as f32).collect();
        let t = Tensor::from_vec(coarse.clone(), (1, HEAD_OUTPUTS * r * r, ch, cw), &Device::Cpu).unwrap();
        let expected: Vec<f32> = t
            .reshape((1, HEAD_OUTPUTS, r, r, ch, cw))
            .unwrap()
            .permute((0, 1, 4, 2, 5, 3))
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let mut out = vec![0f32; n];
        depth_to_space(&coarse, r, (cw, ch), &mut out);
        assert_eq!(out, expected);
    }

    #[test]
    fn decoder_picks_local_maxima_with_separation_and_budget() {
        let (gw, gh) = (8, 6);
        let cells = gw * gh;
        let mut maps = vec![0f32; HEAD_OUTPUTS * cells];
        maps[..cells].fill(logit(0.01));
        let mut put = |x: usize, y: usize, p: f32, off: [f32; 2], size: [f32; 2]| {
            let c = y * gw + x;
            maps[c] = logit(p);
            maps[cells + c] = off[0];
            maps[2 * cells + c] = off[1];
            maps[3 * cells + c] = size[0];
            maps[4 * cells + c] = size[1];
        };
        put(1, 1, 0.9, [0.5, 0.25], [0.5, 0.5]); // peak A at (3, 2.5) px
        put(2, 1, 0.6, [0.5, 0.5], [0.5, 0.5]); // neighbour of A: not a local maximum
        put(5, 1, 0.8, [0.0, 0.0], [1.0, 0.25]); // peak B at (10, 2)
        put(6, 3, 0.7, [0.5, 0.5], [0.5, 0.5]); // peak C at (13, 7)
        put(7, 4, 0.75, [0.5, 0.5], [0.5, 0.5]); // neighbour of C, higher: C is suppressed
        put(3, 5, 0.2, [0.5, 0.5], [0.5, 0.5]); // peak below threshold
        put(1, 3, 0.5, [0.5, 0.5], [0.5, 0.5]); // peak D at (3, 7): 4.5 px from A
        let dets = decode(&maps, (gw, gh), 2, (16.0, 12.0), 0.3, 3.0, 10).unwrap();
        let centres: Vec<[f32; 2]> = dets.iter().map(|d| d.center).collect();
        assert_eq!(centres, vec![[3.0, 2.5], [10.0, 2.0], [15.0, 9.0], [3.0, 7.0]]);
        assert!((dets[0].score - 0.9).abs() < 1e-5);
        assert_eq!(
            dets[1].bbox,
            BBox {
                x0: 6.0,
                y0: 1.0,
                x1: 14.0,
                y1: 3.0
            }
        );
        assert!(dets.iter().all(|d| d.type_id.is_none()));
        assert!(dets.windows(2).all(|w| w[0].score >= w[1].score));
        // A wider separation drops D (4.5 px from A); the budget keeps the best.
        let dets = decode(&maps, (gw, gh), 2, (16.0, 12.0), 0.3, 5.0, 10).unwrap();
        assert_eq!(dets.len(), 3);
        let dets = decode(&maps, (gw, gh), 2, (16.0, 12.0), 0.3, 3.0, 2).unwrap();
        assert_eq!(
            dets.iter().map(|d| d.center).collect::<Vec<_>>(),
            vec![[3.0, 2.5], [10.0, 2.0]]
        );
        // A plateau of two equal cells yields one detection when they are closer than the separation.
        let mut flat = vec![logit(0.01); HEAD_OUTPUTS * cells];
        flat[cells..].fill(0.5);
        flat[2 * gw + 2] = logit(0.9);
        flat[2 * gw + 3] = logit(0.9);
        assert_eq!(decode(&flat, (gw, gh), 2, (16.0, 12.0), 0.3, 3.0, 10).unwrap().len(), 1);
        // The threshold holds at its edges: a score equal to it counts; at 0 every peak does, even
        // the faint background ones the logit pre-filter would otherwise skip.
        let at = |thr: f32, m: &[f32]| decode(m, (gw, gh), 2, (16.0, 12.0), thr, 3.0, 100).unwrap().len();
        assert_eq!(at(0.2, &maps), 5, "the 0.2 peak counts at threshold 0.2");
        assert_eq!(at(0.21, &maps), 4);
        let mut faint = vec![-30f32; HEAD_OUTPUTS * cells];
        faint[gw + 1] = -20.0;
        assert_eq!(at(0.0, &faint), 1);
        assert_eq!(at(1e-9, &faint), 1, "σ(−20) = 2.1e-9");
        assert_eq!(at(1e-8, &faint), 0);
        assert!(decode(&flat[1..], (gw, gh), 2, (16.0, 12.0), 0.3, 3.0, 10).is_err());
        assert!(decode(&flat, (gw, gh), 2, (0.5, f32::NAN), 0.3, 3.0, 10).is_err());
        assert!(decode(&[], (0, 0), 2, (16.0, 12.0), 0.3, 3.0, 10).unwrap().is_empty());
        // On the stride-1 grid of the full-resolution head, cells are pixels: two peaks two cells
        // apart are two objects 2 px apart (stride 2 would put them 4 px apart).
        let (gw, gh) = (16, 12);
        let cells = gw * gh;
        let mut fine = vec![logit(0.01); HEAD_OUTPUTS * cells];
        fine[cells..].fill(0.5);
        fine[5 * gw + 4] = logit(0.9);
        fine[5 * gw + 6] = logit(0.8);
        let dets = decode(&fine, (gw, gh), 1, (16.0, 12.0), 0.3, 1.5, 10).unwrap();
        let centres: Vec<[f32; 2]> = dets.iter().map(|d| d.center).collect();
        assert_eq!(centres, vec![[4.5, 5.5], [6.5, 5.5]]);
    }

    #[test]
    fn a_detector_saved_before_the_stride_1_grid_loads_on_the_stride_2_grid() {
        let json = r#"{"width":48,"height":48,"channels":[12,12,12],"score_threshold":0.3,"min_separation_px":3.0}"#;
        let cfg: DetectorConfig = serde_json::from_str(json).unwrap();
        assert_eq!((cfg.grid_stride, cfg.grid()), (2, (24, 24)));
        let det = Detector::new(cfg, 0).unwrap();
        let x = to_input(&vec![0u8; 48 * 48 * 3], 1, det.config()).unwrap();
        assert_eq!(det.forward(&x).unwrap().dims(), [1, HEAD_OUTPUTS, 24, 24]);
    }

    #[test]
    fn the_stride_1_head_rearranges_each_coarse_cell_into_its_pixels() {
        let det = Detector::new(DetectorConfig::default(), 0).unwrap();
        let x = to_input(&vec![7u8; 48 * 48 * 3], 2, det.config()).unwrap();
        let maps = det.forward(&x).unwrap();
        assert_eq!(maps.dims(), [2, HEAD_OUTPUTS, 48, 48]);
        // A uniform frame: every coarse cell away from the border has the same head outputs, so
        // pixel (y, x) of output o equals the raw head channel o·4 + (y % 2)·2 + x % 2.
        let mut h = x.clone();
        for conv in &det.convs {
            h = conv.forward(&h).unwrap();
        }
        let raw = det
            .head
            .forward(&h)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let maps = maps.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // Frame 1 of 2: (B, 20, 24, 24) raw, (B, 5, 48, 48) rearranged.
        let raw_at = |c: usize, y: usize, x: usize| raw[((HEAD_OUTPUTS * 4 + c) * 24 + y) * 24 + x];
        let map_at = |o: usize, y: usize, x: usize| maps[((HEAD_OUTPUTS + o) * 48 + y) * 48 + x];
        for o in 0..HEAD_OUTPUTS {
            for (y, x) in [(20, 20), (21, 20), (20, 21), (21, 21), (30, 17)] {
                let c = o * 4 + (y % 2) * 2 + x % 2;
                assert_eq!(map_at(o, y, x), raw_at(c, y / 2, x / 2), "output {o} at ({y}, {x})");
            }
        }
    }

    #[test]
    fn loss_gradient_matches_finite_differences() {
        // The stride-2 grid: offsets are then fractions of a 2-px cell.
        let cfg = DetectorConfig {
            width: 16,
            height: 12,
            grid_stride: 2,
            ..Default::default()
        };
        let labels = vec![
            vec![Detection {
                center: [5.0, 4.5],
                bbox: BBox {
                    x0: 3.0,
                    y0: 2.5,
                    x1: 7.0,
                    y1: 6.5,
                },
                type_id: None,
                score: 1.0,
            }],
            vec![],
        ];
        let op = CenterLoss::new(&labels, &cfg);
        let (gw, gh) = cfg.grid();
        let n = 2 * HEAD_OUTPUTS * gw * gh;
        let maps: Vec<f32> = (0..n).map(|i| ((i * 7919) % 200) as f32 / 50.0 - 2.0).collect();
        let w = [1.0, 0.7, 0.3];
        let (_, grad) = op.eval(&maps, Some(w));
        let f = |m: &[f32]| {
            let (p, _) = op.eval(m, None);
            p[0] as f64 * w[0] as f64 + p[1] as f64 * w[1] as f64 + p[2] as f64 * w[2] as f64
        };
        let eps = 1e-2;
        for i in 0..n {
            let (mut a, mut b) = (maps.clone(), maps.clone());
            a[i] += eps;
            b[i] -= eps;
            let num = (f(&a) - f(&b)) / (2.0 * eps as f64);
            assert!(
                (num - grad[i] as f64).abs() < 2e-3,
                "index {i}: numeric {num} vs {}",
                grad[i]
            );
        }
        // Target heatmap: exactly 1 at the centre cell (2, 2), Gaussian around it.
        assert_eq!(op.heat[2 * gw + 2], 1.0);
        assert!((op.heat[2 * gw + 3] - (-0.5f32).exp()).abs() < 1e-6);
        assert_eq!(op.centres.len(), 1);
        assert_eq!(op.centres[0].offset, [0.5, 0.25]);
        assert_eq!(op.centres[0].size, [0.5, 0.5]);
    }

    #[test]
    fn every_variable_gets_a_gradient() {
        let det = Detector::new(DetectorConfig::default(), 3).unwrap();
        let (set, _) = synthetic(4, 2, 4, 1);
        let x = to_input(&set.frames, 4, &det.cfg).unwrap();
        let loss = det
            .forward(&x)
            .unwrap()
            .apply_op1(CenterLoss::new(&set.labels, &det.cfg))
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = loss.backward().unwrap();
        let vars = orla_models::sorted_vars(det.varmap());
        assert_eq!(vars.len(), 2 * (det.cfg.channels.len() + 1));
        for (name, var) in vars {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{name}: no gradient"));
            let s = g.abs().unwrap().sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(s > 0.0 && s.is_finite(), "{name}: gradient sum {s}");
        }
    }

    #[test]
    fn same_seed_same_weights_and_augment_moves_labels() {
        let a = Detector::new(DetectorConfig::default(), 9).unwrap();
        let b = Detector::new(DetectorConfig::default(), 9).unwrap();
        assert_eq!(
            orla_models::to_safetensors(a.varmap()).unwrap(),
            orla_models::to_safetensors(b.varmap()).unwrap()
        );
        let (set, _) = synthetic(1, 3, 3, 5);
        let mut dst = vec![0u8; set.frames.len()];
        let labels = augment(&set.frames, &set.labels[0], (48, 48), [24; 3], true, (2, -1), &mut dst);
        assert_eq!(labels.len(), set.labels[0].len());
        let px = |f: &[u8], x: f32, y: f32| {
            let i = (y.floor() as usize * 48 + x.floor() as usize) * 3;
            f[i..i + 3].to_vec()
        };
        for (d, o) in labels.iter().zip(&set.labels[0]) {
            assert_eq!(d.center, [48.0 - o.center[0] + 2.0, o.center[1] - 1.0]);
            assert_eq!(d.bbox.x1 - d.bbox.x0, o.bbox.x1 - o.bbox.x0);
            // The pixel at the moved centre has the object's colour, not the background's.
            assert_eq!(
                px(&dst, d.center[0], d.center[1]),
                px(&set.frames, o.center[0], o.center[1])
            );
            assert_ne!(px(&dst, d.center[0], d.center[1]), BG.0.to_vec());
        }
    }

    #[test]
    fn learns_synthetic_objects_and_finds_more_than_trained_on() {
        let (train, _) = synthetic(256, 1, 3, 11);
        let (test, _) = synthetic(24, 5, 6, 12);
        let mut det = Detector::new(DetectorConfig::default(), 1).unwrap();
        let opts = TrainOptions {
            // A step budget, not a time budget, so the outcome does not depend on machine load.
            max_steps: 200,
            max_seconds: 120.0,
            ..TrainOptions::default()
        };
        let mut last = None;
        let report = det.train(&train, &opts, |p| last = Some(p.losses)).unwrap();
        assert_eq!(report.steps, 200, "{report:?}");
        assert!(last.is_some());
        let pred = det.detect(&test.frames, test.len(), 16).unwrap();
        let gold: Vec<Vec<orla_envs::GoldObject>> = test
            .labels
            .iter()
            .map(|l| {
                l.iter()
                    .map(|d| orla_envs::GoldObject::new(d.type_id.unwrap_or(0), d.bbox))
                    .collect()
            })
            .collect();
        let r = crate::metrics::evaluate(&pred, &gold, 1.5).unwrap();
        eprintln!("synthetic: {report:?}\n{r}");
        assert!(r.recall >= 0.9 && r.precision >= 0.9, "{r}");
        assert!(r.mean_center_error_px.unwrap() < 0.75, "{r}");
        assert!(test.labels.iter().all(|l| l.len() >= 5));
    }

    #[test]
    fn batched_detection_equals_frame_by_frame() {
        let mut det = Detector::new(DetectorConfig::default(), 4).unwrap();
        let (set, _) = synthetic(19, 1, 4, 8);
        det.train(
            &set,
            &TrainOptions {
                max_steps: 5,
                ..TrainOptions::default()
            },
            |_| {},
        )
        .unwrap();
        det.set_thresholds(0.05, 3.0).unwrap();
        // 19 frames: data-parallel slices with a ragged last one; frame order must be kept.
        let all = det.detect(&set.frames, set.len(), 6).unwrap();
        assert_eq!(all.len(), set.len());
        assert!(
            all.iter().map(Vec::len).sum::<usize>() > set.len(),
            "too few detections to compare"
        );
        for (i, frame) in set.frames.chunks(det.config().frame_len()).enumerate() {
            let one = det.detect(frame, 1, 6).unwrap().remove(0);
            assert_eq!(one.len(), all[i].len(), "frame {i}");
            for (a, b) in one.iter().zip(&all[i]) {
                assert!(
                    (a.center[0] - b.center[0]).abs() < 1e-3 && (a.score - b.score).abs() < 1e-4,
                    "frame {i}"
                );
            }
        }
    }

    #[test]
    fn save_load_round_trip_gives_identical_detections() {
        let mut det = Detector::new(DetectorConfig::default(), 2).unwrap();
        let (train, _) = synthetic(16, 1, 3, 3);
        det.train(
            &train,
            &TrainOptions {
                max_steps: 5,
                ..TrainOptions::default()
            },
            |_| {},
        )
        .unwrap();
        det.set_thresholds(0.05, 3.0).unwrap();
        let dir = std::env::temp_dir().join(format!("orla-detector-test-{}", std::process::id()));
        det.save(&dir).unwrap();
        let back = Detector::load(&dir).unwrap();
        assert_eq!(back.config(), det.config());
        let a = det.detect(&train.frames, train.len(), 8).unwrap();
        let b = back.detect(&train.frames, train.len(), 8).unwrap();
        assert_eq!(a, b);
        // Errors name the file.
        std::fs::write(dir.join(WEIGHTS_FILE), b"garbage").unwrap();
        let err = Detector::load(&dir).unwrap_err().to_string();
        assert!(err.contains(WEIGHTS_FILE), "{err}");
        std::fs::write(dir.join(CONFIG_FILE), b"{").unwrap();
        let err = Detector::load(&dir).unwrap_err().to_string();
        assert!(err.contains(CONFIG_FILE), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
        let err = Detector::load(&dir).unwrap_err().to_string();
        assert!(err.contains(CONFIG_FILE), "{err}");
    }
}
