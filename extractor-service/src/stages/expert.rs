//! Stage 2: one instance's unsupervised expert, trained on its frames, saved in
//! [`Layout::expert`] with a `report.json` of its training and of its labels measured against gold.

use std::path::PathBuf;

use serde::Serialize;

use super::{dataset, StageProgress};
use crate::dataset::{DatasetMeta, FrameSet};
use crate::expert::{estimate_background, Expert, ExpertConfig, TrainOptions, TrainReport};
use crate::label::typical_object_radius;
use crate::layout::Layout;
use crate::metrics::{self, Report};
use crate::model::Model;
use crate::ExtractorError;

/// At most this many validation frames measure a trained expert against gold.
const GOLD_FRAMES: usize = 2_000;

/// Options of [`train_expert`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExpertStage {
    /// Time budget in seconds.
    pub seconds: f64,
    /// Step budget (whichever budget ends first; `None`: time only).
    pub steps: Option<u64>,
    /// Frames per step.
    pub batch: usize,
    /// Channels of the four down blocks of the Attention U-Net.
    pub channels: [usize; 4],
    /// Seed of the weights and batches.
    pub seed: u64,
    /// Masks (K) of each expert; `None`: the most objects the instance's gold lists in a frame.
    /// More masks than objects leave room for what is drawn but not listed (an Atari score).
    pub slots: Option<usize>,
}

impl Default for ExpertStage {
    /// 600 s, batch 8, the paper's channels 32, 64, 128, 256, seed 4.
    fn default() -> Self {
        Self {
            seconds: 600.0,
            steps: None,
            batch: 8,
            channels: [32, 64, 128, 256],
            seed: 4,
            slots: None,
        }
    }
}

/// What an expert looks like when its training begins.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpertStart {
    /// The instance's slug.
    pub slug: String,
    /// The instance's spec.
    pub spec: String,
    /// Training frames.
    pub train_frames: usize,
    /// Validation frames.
    pub val_frames: usize,
    /// K, the expert's masks.
    pub objects: usize,
    /// The typical object radius measured on the training frames.
    pub object_radius_px: f32,
    /// Parameters of the network.
    pub parameters: usize,
    /// Time budget in seconds.
    pub seconds: f64,
}

/// What [`train_expert`] saved and measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExpertReport {
    /// The expert's directory.
    pub dir: PathBuf,
    /// The instance's spec.
    pub instance: String,
    /// The training run.
    pub train: TrainReport,
    /// The expert's labels of (at most 2,000) validation frames against gold.
    pub validation_against_gold: Report,
}

/// Train the expert of `instance` (a slug, index or spec of the dataset), save it in
/// [`Layout::expert`] with its `report.json`, reporting [`StageProgress::ExpertStarted`], one
/// [`StageProgress::ExpertStep`] a step and [`StageProgress::ExpertTrained`].
pub fn train_expert(
    layout: &Layout,
    instance: &str,
    stage: &ExpertStage,
    on: &mut dyn FnMut(StageProgress<'_>),
) -> Result<ExpertReport, ExtractorError> {
    let data = layout.data();
    let meta = dataset(layout)?;
    let instance = meta.instance(instance)?.clone();
    let dir = DatasetMeta::instance_dir(&data, &instance.slug);
    let train = FrameSet::load(&dir, "train")?;
    let val = FrameSet::load(&dir, "val")?;
    let background = estimate_background(&train)?;
    let slots = stage.slots.unwrap_or(instance.max_objects.max(1));
    let base = ExpertConfig::new(meta.width, meta.height, slots);
    let frames = (0..train.len()).map(|i| train.frame(i));
    let object_radius_px = typical_object_radius(frames, train.size, &background, base.fg_threshold).unwrap_or(0.0);
    let cfg = ExpertConfig {
        channels: stage.channels,
        ..base.with_object_radius(object_radius_px)
    };
    let mut expert = Expert::new(cfg, background, stage.seed)?;
    on(StageProgress::ExpertStarted(&ExpertStart {
        slug: instance.slug.clone(),
        spec: instance.spec.clone(),
        train_frames: train.len(),
        val_frames: val.len(),
        objects: expert.config().objects,
        object_radius_px: expert.config().object_radius_px,
        parameters: expert.parameter_count(),
        seconds: stage.seconds,
    }));
    let opts = TrainOptions {
        batch: stage.batch,
        max_steps: stage.steps.unwrap_or(u64::MAX),
        max_seconds: stage.seconds,
        seed: stage.seed,
        ..TrainOptions::default()
    };
    let train_report = expert.train(&train, &val, &opts, |p| on(StageProgress::ExpertStep(p)))?;
    let out = layout.expert(&instance.slug);
    expert.save(&out)?;
    // Gold is read here, to measure, and nowhere in training.
    let val = val.slice(0..val.len().min(GOLD_FRAMES));
    let pred = Model::Expert(expert).detect(&val)?;
    let binding = metrics::evaluate(&pred, &val.gold, 2.0)?;
    let report_json = serde_json::json!({
        "instance": instance.spec,
        "train": train_report,
        "validation_against_gold": binding,
    });
    let path = out.join("report.json");
    let text = serde_json::to_string_pretty(&report_json).expect("plain data serialises");
    std::fs::write(&path, text).map_err(|e| ExtractorError::io(&path, e))?;
    let report = ExpertReport {
        dir: out,
        instance: instance.spec,
        train: train_report,
        validation_against_gold: binding,
    };
    on(StageProgress::ExpertTrained(&report));
    Ok(report)
}
