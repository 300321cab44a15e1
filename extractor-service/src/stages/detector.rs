//! Stage 4: the domain's detector, trained from scratch on the union of every instance's labels
//! (§3.1.2), saved in [`Layout::model`].

use std::path::PathBuf;

use orla_envs::FrameSize;

use super::{dataset, StageProgress};
use crate::dataset::{DatasetMeta, FrameSet};
use crate::detector::{Detector, DetectorConfig, TrainOptions, TrainReport, TrainSet};
use crate::label::load_labels;
use crate::layout::Layout;
use crate::ExtractorError;

/// Options of [`train_detector`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorStage {
    /// Time budget in seconds.
    pub seconds: f64,
    /// Step budget (whichever budget ends first).
    pub steps: usize,
    /// Seed of the weights, batches and augmentation.
    pub seed: u64,
}

impl Default for DetectorStage {
    /// 90 s or 5,000 steps, seed 4.
    fn default() -> Self {
        Self {
            seconds: 90.0,
            steps: 5000,
            seed: 4,
        }
    }
}

/// What [`train_detector`] trained and where it saved it.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectorTrained {
    /// The training run.
    pub train: TrainReport,
    /// The model directory.
    pub dir: PathBuf,
}

/// Every instance's labelled training frames (the first ones of its split, as many as it has label
/// lines) with their expert labels, as one detector training set.
pub fn labelled_frames(layout: &Layout, meta: &DatasetMeta) -> Result<(TrainSet, FrameSize), ExtractorError> {
    let mut set = TrainSet::default();
    let size = FrameSize {
        width: meta.width,
        height: meta.height,
    };
    for instance in &meta.instances {
        let frames = FrameSet::load(&DatasetMeta::instance_dir(&layout.data(), &instance.slug), "train")?;
        let path = layout.labels(&instance.slug);
        let labels = load_labels(&path)?;
        // Labels cover the first frames of the split (`orla extractor label --max-frames`).
        if labels.is_empty() || labels.len() > frames.len() {
            return Err(ExtractorError::Format {
                path,
                what: format!(
                    "{} label lines for {} frames of {}: relabel with `orla extractor label`",
                    labels.len(),
                    frames.len(),
                    instance.slug
                ),
            });
        }
        for (i, l) in labels.into_iter().enumerate() {
            set.push(frames.frame(i), l);
        }
    }
    Ok((set, size))
}

/// Train the domain's detector from scratch on the experts' labels and save it in
/// [`Layout::model`], reporting one [`StageProgress::DetectorStep`] a step and
/// [`StageProgress::DetectorTrained`].
pub fn train_detector(
    layout: &Layout,
    stage: &DetectorStage,
    on: &mut dyn FnMut(StageProgress<'_>),
) -> Result<DetectorTrained, ExtractorError> {
    let meta = dataset(layout)?;
    let opts = TrainOptions {
        max_seconds: stage.seconds,
        max_steps: stage.steps,
        seed: stage.seed,
        ..Default::default()
    };
    let (set, size) = labelled_frames(layout, &meta)?;
    let cfg = DetectorConfig {
        width: size.width,
        height: size.height,
        ..DetectorConfig::default()
    };
    let mut det = Detector::new(cfg, opts.seed)?;
    let train = det.train(&set, &opts, |p| {
        let fraction = (p.step as f64 / opts.max_steps as f64).max(p.seconds / opts.max_seconds);
        on(StageProgress::DetectorStep {
            progress: p,
            fraction: fraction.min(1.0),
        });
    })?;
    det.save(layout.model())?;
    let trained = DetectorTrained {
        train,
        dir: layout.model(),
    };
    on(StageProgress::DetectorTrained(&trained));
    Ok(trained)
}
