//! The stages of a domain's extractor pipeline as library calls: each takes the pipeline's
//! [`Layout`] and a plain options struct, reads the artefacts of the stages before it, writes its
//! own, and returns what it measured; [`evaluate()`] and [`show()`] read an extractor directory.
//!
//! Invariants: a stage writes only under its own [`Layout`] paths, so [`pipeline()`] can skip every
//! stage whose artefact exists; gold objects are read only to measure, never to train; and every
//! stage reports what it does through one callback of [`StageProgress`] events, so front ends
//! print or draw them without the stages knowing how.
//!
//! [`Layout`]: crate::layout::Layout

mod agent;
mod collect;
mod detector;
mod evaluate;
mod expert;
mod label;
mod pipeline;
mod show;
mod types;

use std::path::Path;

pub use agent::{fit_agent_stage, load_agent, AgentStage, AGENT_FILE};
pub use collect::{collect, CollectStage};
pub use detector::{labelled_frames, train_detector, DetectorStage, DetectorTrained};
pub use evaluate::{eval_frames, evaluate, EnvReport, EvaluateStage, Evaluation, EVALUATION_FILE, EVAL_SEED};
pub use expert::{train_expert, ExpertReport, ExpertStage, ExpertStart};
pub use label::{label, LabelReport, LabelStage, LABEL_FRAMES};
pub use pipeline::{pipeline, PipelineStage};
pub use show::{show, ShowStage, Shown};
pub use types::{fit_types, TypesReport, TypesStage, MAX_TYPES, MAX_TYPE_SAMPLES};

use crate::dataset::{CollectOptions, DatasetMeta, InstanceMeta};
use crate::layout::Layout;
use crate::{detector as det, expert as exp, ExtractorError};

/// What a stage reports while it runs, in the order it happens.
#[derive(Debug, Clone, Copy)]
pub enum StageProgress<'a> {
    /// Collection begins: `options` on each of `instances` training instances, into `dir`.
    Collecting {
        /// The episode counts and seed used.
        options: &'a CollectOptions,
        /// Training instances to collect.
        instances: usize,
        /// The dataset directory.
        dir: &'a Path,
    },
    /// One instance's frames are on disk.
    Collected(&'a InstanceMeta),
    /// An expert is built and its training begins.
    ExpertStarted(&'a ExpertStart),
    /// One expert training step.
    ExpertStep(&'a exp::Progress),
    /// An expert is trained, saved and measured against gold.
    ExpertTrained(&'a ExpertReport),
    /// Frames of one instance labelled so far (after each batch of the expert's forward).
    Labelling {
        /// The instance's slug.
        slug: &'a str,
        /// Frames labelled.
        done: usize,
        /// Frames to label.
        total: usize,
    },
    /// One instance's training frames are labelled.
    Labelled(&'a LabelReport),
    /// One detector training step, with the fraction of the budget used (0..=1).
    DetectorStep {
        /// The step.
        progress: &'a det::Progress,
        /// The larger of the step and time budget fractions, at most 1.
        fraction: f64,
    },
    /// The detector is trained and saved.
    DetectorTrained(&'a DetectorTrained),
    /// The types are fitted and saved.
    TypesFitted(&'a TypesReport),
    /// `fit-agent` named the type the actions move.
    AgentFitted(&'a crate::agent::AgentFit),
    /// [`pipeline()`]'s `fit-agent` found no type the actions move (the message says why); the
    /// other stages' artefacts stand, and `model.agent_type = "auto"` will refuse to start.
    AgentNotFound(&'a str),
    /// [`pipeline()`] skipped `stage`, whose artefact `path` exists (`None`: the labels, one file
    /// per instance, all exist).
    Skipped {
        /// The stage's command name (`collect`, `train-expert`, ...).
        stage: &'static str,
        /// The artefact found.
        path: Option<&'a Path>,
    },
    /// Evaluation of the extractor of kind `kind` in `model` begins.
    Evaluating {
        /// [`crate::model::Model::kind`].
        kind: &'static str,
        /// The extractor directory.
        model: &'a Path,
        /// Pixels within which a detection's centre counts.
        tolerance: f32,
    },
    /// One instance is measured.
    Evaluated(&'a EnvReport),
}

/// The dataset's `dataset.json`, or an error that says to collect it first.
fn dataset(layout: &Layout) -> Result<DatasetMeta, ExtractorError> {
    DatasetMeta::load(&layout.data()).map_err(|e| e.needs("run `orla extractor collect` first"))
}
