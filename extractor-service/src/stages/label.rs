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

/// Label the first frames of every instance's training split with its expert, reporting
/// [`StageProgress::Labelling`] as the expert's batches finish and one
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
        let total = train.len();
        let centres = expert.centres_reporting(&train, &mut |done| {
            on(StageProgress::Labelling {
                slug: &instance.slug,
                done,
                total,
            })
        })?;
        let rules = expert.label_rules(&train);
        let labels: Vec<Vec<Detection>> = centres
            .iter()
            .enumerate()
            .map(|(i, c)| label_frame(train.frame(i), train.size, &rules, c))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::expert::{estimate_background, ExpertConfig};
    use crate::stages::collect;
    use crate::stages::collect::tests::{scratch, tiny};
    use crate::suite::Suite;

    /// Labelling reports its progress as the expert's batches finish (a count that rises to the
    /// instance's total), then the instance's labels, for every instance in turn.
    #[test]
    fn labelling_reports_each_batch_then_the_instance() {
        let layout = scratch("label");
        let meta = collect(
            &Suite::of_domain(orla_envs::Domain::ColumnBalls),
            &layout,
            &tiny(150, 2),
            &mut |_| {},
        )
        .unwrap();
        for i in &meta.instances {
            let set = FrameSet::load(&DatasetMeta::instance_dir(&layout.data(), &i.slug), "train").unwrap();
            let cfg = ExpertConfig {
                channels: [4, 8, 8, 8],
                ..ExpertConfig::new(48, 48, 3)
            };
            let expert = Expert::new(cfg, estimate_background(&set).unwrap(), 1).unwrap();
            expert.save(&layout.expert(&i.slug)).unwrap();
        }
        let mut events: Vec<(String, usize, usize, bool)> = Vec::new();
        let reports = label(&layout, &LabelStage { max_frames: 100 }, &mut |p| match p {
            StageProgress::Labelling { slug, done, total } => events.push((slug.to_string(), done, total, false)),
            StageProgress::Labelled(r) => events.push((r.slug.clone(), r.frames, r.frames, true)),
            other => panic!("unexpected {other:?}"),
        })
        .unwrap();
        assert_eq!(reports.len(), meta.instances.len());
        for (i, r) in meta.instances.iter().zip(&reports) {
            let total = i.train_frames.min(100);
            let mine: Vec<_> = events.iter().filter(|e| e.0 == i.slug).collect();
            let (last, progress) = mine.split_last().unwrap();
            assert_eq!((last.1, last.3, r.frames), (total, true, total), "{mine:?}");
            assert!(
                !progress.is_empty() && progress.iter().all(|e| !e.3 && e.2 == total),
                "{mine:?}"
            );
            assert!(progress.windows(2).all(|w| w[0].1 < w[1].1), "{mine:?}");
            assert_eq!(progress.last().unwrap().1, total, "{mine:?}");
        }
        let _ = std::fs::remove_dir_all(layout.root());
    }
}
