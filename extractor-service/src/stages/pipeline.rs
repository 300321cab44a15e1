//! Every stage in order, skipping those whose artefact exists, then the model measured on every
//! training and test instance of the suite (kept as `<model>/evaluation.json`).

use std::path::Path;

use super::{
    collect, dataset, evaluate, fit_agent_stage, fit_types, label, train_detector, train_expert, AgentStage,
    CollectStage, DetectorStage, EnvReport, EvaluateStage, Evaluation, ExpertStage, LabelStage, StageProgress,
    TypesStage, AGENT_FILE,
};
use crate::layout::Layout;
use crate::suite::Suite;
use crate::ExtractorError;

/// Options of [`pipeline`]; the stages it does not name run with their defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PipelineStage {
    /// Time budget of each expert, in seconds.
    pub expert_seconds: f64,
    /// Step budget of each expert (whichever budget ends first; `None`: time only).
    pub expert_steps: Option<u64>,
    /// Time budget of the detector, in seconds.
    pub detector_seconds: f64,
    /// Step budget of the detector (whichever budget ends first; `None`: time only).
    pub detector_steps: Option<usize>,
    /// Channels of the experts' four down blocks.
    pub channels: [usize; 4],
    /// Random steps per training instance of the `fit-agent` stage.
    pub agent_steps: usize,
    /// Seed of every stage.
    pub seed: u64,
    /// Masks (K) of every expert; `None`: each instance's most listed objects in a frame.
    pub slots: Option<usize>,
    /// Object types (k-means clusters); `None`: the suite's number of types.
    pub types: Option<usize>,
}

impl Default for PipelineStage {
    /// Experts of 600 s with the paper's channels, a detector of 90 s, seed 4.
    fn default() -> Self {
        let expert = ExpertStage::default();
        Self {
            expert_seconds: expert.seconds,
            expert_steps: None,
            detector_seconds: DetectorStage::default().seconds,
            detector_steps: None,
            channels: expert.channels,
            agent_steps: AgentStage::default().steps,
            seed: 4,
            slots: None,
            types: None,
        }
    }
}

/// Run collect, every instance's expert, labels, detector, types and the agent's type, each unless its artefact
/// exists (reporting [`StageProgress::Skipped`]), then evaluate the model on the suite's training
/// and test instances and write that as the model's [`Evaluation`].
pub fn pipeline(
    suite: &Suite,
    layout: &Layout,
    stage: &PipelineStage,
    on: &mut dyn FnMut(StageProgress<'_>),
) -> Result<Vec<EnvReport>, ExtractorError> {
    let seed = stage.seed;
    if !skip("collect", &layout.data().join("dataset.json"), on) {
        collect(
            suite,
            layout,
            &CollectStage {
                seed,
                ..Default::default()
            },
            on,
        )?;
    }
    let meta = dataset(layout)?;
    let expert = ExpertStage {
        seconds: stage.expert_seconds,
        steps: stage.expert_steps,
        channels: stage.channels,
        seed,
        slots: stage.slots,
        ..Default::default()
    };
    for instance in &meta.instances {
        if !skip("train-expert", &layout.expert(&instance.slug).join("expert.json"), on) {
            train_expert(layout, &instance.slug, &expert, on)?;
        }
    }
    if meta.instances.iter().any(|i| !layout.labels(&i.slug).exists()) {
        label(layout, &LabelStage::default(), on)?;
    } else {
        on(StageProgress::Skipped {
            stage: "label",
            path: None,
        });
    }
    if !skip("train-detector", &layout.model().join("detector.json"), on) {
        let detector = DetectorStage {
            seconds: stage.detector_seconds,
            steps: stage.detector_steps.unwrap_or(usize::MAX),
            seed,
        };
        train_detector(layout, &detector, on)?;
    }
    if !skip("fit-types", &layout.model().join("types.json"), on) {
        fit_types(suite, layout, &TypesStage { seed, k: stage.types }, on)?;
    }
    if !skip("fit-agent", &layout.model().join(AGENT_FILE), on) {
        let agent = AgentStage {
            steps: stage.agent_steps,
            seed,
        };
        // Only `model.agent_type = "auto"` needs the answer, so a refusal is reported, not fatal.
        if let Err(e) = fit_agent_stage(suite, layout, &agent, on) {
            on(StageProgress::AgentNotFound(&e.to_string()));
        }
    }
    let envs = suite
        .train()
        .iter()
        .chain(suite.test())
        .map(|s| s.to_string())
        .collect();
    let evaluate_stage = EvaluateStage {
        model: layout.model(),
        envs,
        train_instances: suite.train().len(),
        ..Default::default()
    };
    let measured = evaluate(&evaluate_stage, on)?;
    let (train, test) = measured.reports.split_at(suite.train().len());
    Evaluation {
        model: layout.model().display().to_string(),
        tolerance: evaluate_stage.tolerance,
        train: train.to_vec(),
        test: test.to_vec(),
        train_type_mapping: measured.train_type_mapping,
    }
    .write(&layout.model())?;
    Ok(measured.reports)
}

/// Whether `path` exists; if so, report that `stage` is skipped.
fn skip(stage: &'static str, path: &Path, on: &mut dyn FnMut(StageProgress<'_>)) -> bool {
    let exists = path.exists();
    if exists {
        on(StageProgress::Skipped {
            stage,
            path: Some(path),
        });
    }
    exists
}
