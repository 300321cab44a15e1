//! Measuring an extractor against gold objects on fresh random-policy frames of chosen instances,
//! and the record of it the pipeline keeps beside the model ([`Evaluation`], `evaluation.json`),
//! which `orla sweep` copies into every method-`orla` job's records so its report can show the
//! extractor a policy read.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use orla_envs::EnvSpec;

use super::StageProgress;
use crate::dataset::{collect_frames, FrameSet};
use crate::metrics::{self, Report, TypePairs};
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
    /// The first this many of `envs` are training instances: their matched pairs fit one
    /// cluster → type map that scores every instance (`type_accuracy_train_map`). 0: none.
    pub train_instances: usize,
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
            train_instances: 0,
            episodes: 10,
            frames: 2000,
            tolerance: 2.0,
        }
    }
}

/// One instance's figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvReport {
    /// The instance's spec, as given.
    pub env: String,
    /// The extractor's figures on it.
    pub report: Report,
}

/// The file of an extractor directory that holds its [`Evaluation`].
pub const EVALUATION_FILE: &str = "evaluation.json";

/// An extractor measured on its suite's instances: what the pipeline writes as
/// `<model>/evaluation.json` after its last stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evaluation {
    /// The extractor directory, as the pipeline named it.
    pub model: String,
    /// A detection counted within this many pixels of a gold centre.
    pub tolerance: f32,
    /// The figures on the suite's training instances.
    pub train: Vec<EnvReport>,
    /// The figures on its test instances.
    pub test: Vec<EnvReport>,
    /// The cluster → gold type map fit on the training instances' matched pairs, which scores
    /// `type_accuracy_train_map` (absent from records written before it).
    #[serde(default)]
    pub train_type_mapping: Vec<(u8, u8)>,
}

impl Evaluation {
    /// Write it as `dir/evaluation.json`.
    pub fn write(&self, dir: &Path) -> Result<(), ExtractorError> {
        let path = dir.join(EVALUATION_FILE);
        let json =
            serde_json::to_string_pretty(self).map_err(|e| ExtractorError::invalid("evaluation", e.to_string()))?;
        std::fs::write(&path, json).map_err(|e| ExtractorError::io(&path, e))
    }

    /// Read `path` (an `evaluation.json`).
    pub fn read(path: &Path) -> Result<Self, ExtractorError> {
        let text = std::fs::read_to_string(path).map_err(|e| ExtractorError::io(path, e))?;
        serde_json::from_str(&text)
            .map_err(|e| ExtractorError::invalid("evaluation", format!("{}: {e}", path.display())))
    }
}

/// Fresh random-policy frames of `spec` on evaluation seeds.
pub fn eval_frames(spec: &str, episodes: u32, frames: usize) -> Result<FrameSet, ExtractorError> {
    let spec = EnvSpec::parse(spec).map_err(|e| ExtractorError::invalid("env spec", e.to_string()))?;
    collect_frames(&spec, episodes, frames, EVAL_SEED)
}

/// What [`evaluate`] measured: one report per instance, in `envs` order, and the training map.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    /// One report per instance.
    pub reports: Vec<EnvReport>,
    /// The cluster → gold type map fit on the training instances (empty without them).
    pub train_type_mapping: Vec<(u8, u8)>,
}

/// Measure the extractor in `stage.model` on each instance, reporting
/// [`StageProgress::Evaluating`] and then one [`StageProgress::Evaluated`] per instance (the
/// training instances' once all of them are measured, as their pooled pairs fit the map).
pub fn evaluate(stage: &EvaluateStage, on: &mut dyn FnMut(StageProgress<'_>)) -> Result<Measured, ExtractorError> {
    if stage.train_instances > stage.envs.len() {
        return Err(ExtractorError::invalid(
            "train_instances",
            format!(
                "{} training instances of {} instances",
                stage.train_instances,
                stage.envs.len()
            ),
        ));
    }
    let model = Model::load(&stage.model)?;
    on(StageProgress::Evaluating {
        kind: model.kind(),
        model: &stage.model,
        tolerance: stage.tolerance,
    });
    let measure = |spec: &String| -> Result<(EnvReport, TypePairs), ExtractorError> {
        let set = eval_frames(spec, stage.episodes, stage.frames)?;
        let pred = model.detect(&set)?;
        let (report, pairs) = metrics::evaluate_typed(&pred, &set.gold, stage.tolerance)?;
        Ok((
            EnvReport {
                env: spec.clone(),
                report,
            },
            pairs,
        ))
    };
    let (train_specs, test_specs) = stage.envs.split_at(stage.train_instances);
    // The training instances first: their pooled pairs fit the map every instance is scored with.
    let train = train_specs.iter().map(measure).collect::<Result<Vec<_>, _>>()?;
    let mut pooled = TypePairs::default();
    for (_, pairs) in &train {
        pooled.add(pairs);
    }
    let train_map = pooled.fit_map();
    let mut reports = Vec::new();
    for measured in train.into_iter().map(Ok).chain(test_specs.iter().map(measure)) {
        let (mut report, pairs) = measured?;
        if stage.train_instances > 0 {
            report.report.type_accuracy_train_map = pairs.accuracy(&train_map);
        }
        on(StageProgress::Evaluated(&report));
        reports.push(report);
    }
    Ok(Measured {
        reports,
        train_type_mapping: train_map,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_evaluation_reads_back_as_written_and_a_broken_file_is_named() {
        let report = Report {
            frames: 2,
            predicted: 3,
            gold: 4,
            matched: 3,
            precision: 1.0,
            recall: 0.75,
            mean_center_error_px: Some(0.5),
            type_accuracy: None,
            type_mapping: vec![(0, 1), (1, 0)],
            type_accuracy_train_map: Some(0.25),
            count_accuracy: 0.5,
            by_type: vec![crate::metrics::TypeRecall {
                gold_type: 0,
                gold: 4,
                matched: 3,
            }],
        };
        let instance = |env: &str| EnvReport {
            env: env.into(),
            report: report.clone(),
        };
        let evaluation = Evaluation {
            model: "runs/extractor/d/model".into(),
            tolerance: 2.0,
            train: vec![instance("d:a=1")],
            test: vec![instance("d:a=4"), instance("d:a=5")],
            train_type_mapping: vec![(0, 1), (1, 0)],
        };
        let dir = std::env::temp_dir().join(format!("orla-evaluation-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        evaluation.write(&dir).unwrap();
        assert_eq!(Evaluation::read(&dir.join(EVALUATION_FILE)).unwrap(), evaluation);
        std::fs::write(dir.join(EVALUATION_FILE), "{\"model\": 3}").unwrap();
        let err = Evaluation::read(&dir.join(EVALUATION_FILE)).unwrap_err().to_string();
        assert!(err.contains(EVALUATION_FILE), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
