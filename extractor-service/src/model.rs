//! A trained extractor loaded from its directory, whatever stage made it: what `evaluate`, `show`,
//! the service and the actors call to turn frames into detections.
//!
//! Why this file exists: an expert (one instance, unsupervised) and the domain's detector (with its
//! k-means types) are measured, drawn and served the same way, so callers load a [`Model`] and
//! never ask which it is.

use std::path::Path;

use crate::dataset::FrameSet;
use crate::expert::Expert;
use crate::label::label_frame;
use crate::{Detection, ExtractorError};

/// A loaded extractor.
#[derive(Debug)]
pub enum Model {
    /// One instance's expert: its centres, snapped and de-duplicated as labelling does.
    Expert(Expert),
}

impl Model {
    /// Load the extractor in `dir`: an expert when `expert.json` is there.
    pub fn load(dir: &Path) -> Result<Model, ExtractorError> {
        if dir.join("expert.json").exists() {
            return Ok(Model::Expert(Expert::load(dir)?));
        }
        Err(ExtractorError::Format {
            path: dir.to_path_buf(),
            what: "holds no extractor (expected expert.json or detector.json)".into(),
        })
    }

    /// What kind of model this is, for messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Model::Expert(_) => "expert",
        }
    }

    /// The detections of every frame of `set`.
    pub fn detect(&self, set: &FrameSet) -> Result<Vec<Vec<Detection>>, ExtractorError> {
        match self {
            Model::Expert(expert) => {
                let threshold = expert.config().fg_threshold;
                let centres = expert.centres(set)?;
                Ok(centres
                    .iter()
                    .enumerate()
                    .map(|(i, c)| label_frame(set.frame(i), set.size, expert.background(), c, threshold))
                    .collect())
            }
        }
    }
}
