//! Measuring an extractor against gold objects on fresh random-policy frames of chosen instances.

use std::path::PathBuf;

use orla_envs::EnvSpec;

use super::StageProgress;
use crate::dataset::{collect_frames, FrameSet};
use crate::metrics::{self, Report};
use crate::model::Model;
use crate::ExtractorError;

/// Seed offset of evaluation episodes, far from collection's seeds.
pub const EVAL_SEED: u64 = 0xE7A1_0000;

/// Options of [`evaluate`].
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluateStage {
    /// An extractor directory: `<root>/model` or an expert's `<root>/experts/<slug>`.
    pub model: PathBuf,
    /// Instances to measure on, as spec strings.
    pub envs: Vec<String>,
    /// Random-policy episodes per instance (seeds unseen by collection).
    pub episodes: u32,
    /// At most this many frames per instance.
    pub frames: usize,
    /// A detection counts when its centre is within this many pixels of a gold centre.
    pub tolerance: f32,
}

impl Default for EvaluateStage {
    /// No model nor instances; 10 episodes, at most 2,000 frames, 2 px.
    fn default() -> Self {
        Self {
            model: PathBuf::new(),
            envs: Vec::new(),
            episodes: 10,
            frames: 2000,
            tolerance: 2.0,
        }
    }
}

/// One instance's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvReport {
    /// The instance's spec, as given.
    pub env: String,
    /// The extractor's figures on it.
    pub report: Report,
}

/// Fresh random-policy frames of `spec` on evaluation seeds.
pub fn eval_frames(spec: &str, episodes: u32, frames: usize) -> Result<FrameSet, ExtractorError> {
    let spec = EnvSpec::parse(spec).map_err(|e| ExtractorError::invalid("env spec", e.to_string()))?;
    collect_frames(&spec, episodes, frames, EVAL_SEED)
}

/// Measure the extractor in `stage.model` on each instance, reporting
/// [`StageProgress::Evaluating`] and then one [`StageProgress::Evaluated`] per instance.
pub fn evaluate(
    stage: &EvaluateStage,
    on: &mut dyn FnMut(StageProgress<'_>),
) -> Result<Vec<EnvReport>, ExtractorError> {
    let model = Model::load(&stage.model)?;
    on(StageProgress::Evaluating {
        kind: model.kind(),
        model: &stage.model,
        tolerance: stage.tolerance,
    });
    let mut reports = Vec::new();
    for spec in &stage.envs {
        let set = eval_frames(spec, stage.episodes, stage.frames)?;
        let pred = model.detect(&set)?;
        let report = EnvReport {
            env: spec.clone(),
            report: metrics::evaluate(&pred, &set.gold, stage.tolerance)?,
        };
        on(StageProgress::Evaluated(&report));
        reports.push(report);
    }
    Ok(reports)
}
