//! Stage 3: every instance's training frames labelled with its expert's boxes, into
//! [`Layout::labels`].

use std::path::PathBuf;

use super::{dataset, StageProgress};
use crate::dataset::{DatasetMeta, FrameSet};
use crate::expert::Expert;
use crate::label::{label_frame, save_labels};
use crate::layout::Layout;
use crate::metrics::{self, Report};
use crate::{Detection, ExtractorError};

/// Frames labelled per instance by default: the first of its training split. The experts' forward
/// pass is the pipeline's slowest stage after training, and the detector's default budget sees
/// about this many frames per instance a few times over at most.
pub const LABEL_FRAMES: usize = 8_000;

/// Options of [`label`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LabelStage {
    /// Label at most this many frames of each instance (the first of its training split; ≥ 1).
    pub max_frames: usize,
}

impl Default for LabelStage {
    /// [`LABEL_FRAMES`].
    fn default() -> Self {
        Self {
            max_frames: LABEL_FRAMES,
        }
    }
}

/// What [`label`] wrote for one instance.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelReport {
    /// The instance's slug.
    pub slug: String,
    /// The instance's spec.
    pub spec: String,
    /// Frames labelled.
    pub frames: usize,
    /// The label file.
    pub path: PathBuf,
    /// The labels against gold.
    pub against_gold: Report,
}

/// Label the first frames of every instance's training split with its expert, reporting one
/// [`StageProgress::Labelled`] per instance.
pub fn label(
    layout: &Layout,
    stage: &LabelStage,
    on: &mut dyn FnMut(StageProgress<'_>),
) -> Result<Vec<LabelReport>, ExtractorError> {
    if stage.max_frames == 0 {
        return Err(ExtractorError::invalid("max_frames", "0: label at least 1 frame"));
    }
    let data = layout.data();
    let meta = dataset(layout)?;
    let mut reports = Vec::new();
    for instance in &meta.instances {
        let expert = Expert::load(&layout.expert(&instance.slug)).map_err(|e| {
            e.needs(format!(
                "no expert for {} ({}): run `orla extractor train-expert --instance {}`",
                instance.slug, instance.spec, instance.slug
            ))
        })?;
        let train = FrameSet::load(&DatasetMeta::instance_dir(&data, &instance.slug), "train")?;
        let train = train.slice(0..train.len().min(stage.max_frames));
        let centres = expert.centres(&train)?;
        let (threshold, radius) = (expert.config().fg_threshold, expert.config().object_radius_px);
        let labels: Vec<Vec<Detection>> = centres
            .iter()
            .enumerate()
            .map(|(i, c)| label_frame(train.frame(i), train.size, expert.background(), c, threshold, radius))
            .collect();
        let path = layout.labels(&instance.slug);
        save_labels(&path, &labels)?;
        let report = LabelReport {
            slug: instance.slug.clone(),
            spec: instance.spec.clone(),
            frames: labels.len(),
            against_gold: metrics::evaluate(&labels, &train.gold, 2.0)?,
            path,
        };
        on(StageProgress::Labelled(&report));
        reports.push(report);
    }
    Ok(reports)
}
