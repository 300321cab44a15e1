//! A trained extractor loaded from its directory, whatever stage made it: what `evaluate`, `show`,
//! the service and the actors call to turn frames into detections.
//!
//! Why this file exists: an expert (one instance, unsupervised) and the domain's detector (with its
//! k-means types) are measured, drawn and served the same way, so callers load a [`Model`] and
//! never ask which it is.

use std::path::Path;

use crate::dataset::FrameSet;
use crate::detector::Detector;
use crate::expert::Expert;
use crate::kmeans::KMeans;
use crate::label::label_frame;
use crate::{Detection, ExtractorError};

/// A loaded extractor.
#[derive(Debug)]
pub enum Model {
    /// One instance's expert: its centres, snapped and de-duplicated as labelling does.
    Expert(Expert),
    /// The domain's detector, with its k-means types when they have been fitted.
    Detector {
        /// The detector.
        detector: Detector,
        /// The types (`types.json`), if present.
        types: Option<KMeans>,
    },
}

/// At most this many objects are kept per frame (the top by score after suppression): more than
/// any instance of the five domains draws.
pub const MAX_DETECTIONS: usize = 16;

impl Model {
    /// Load the extractor in `dir`: the detector (and types) when `detector.json` is there, an
    /// expert when `expert.json` is.
    pub fn load(dir: &Path) -> Result<Model, ExtractorError> {
        if dir.join("detector.json").exists() {
            let detector = Detector::load(dir)?;
            let types = if dir.join("types.json").exists() {
                Some(KMeans::load(dir)?)
            } else {
                None
            };
            return Ok(Model::Detector { detector, types });
        }
        if dir.join("expert.json").exists() {
            return Ok(Model::Expert(Expert::load(dir)?));
        }
        Err(ExtractorError::Format {
            path: dir.to_path_buf(),
            what: "holds no extractor (expected expert.json or detector.json)".into(),
        })
    }

    /// The frame size the model reads.
    pub fn frame_size(&self) -> orla_envs::FrameSize {
        match self {
            Model::Expert(e) => orla_envs::FrameSize {
                width: e.config().width,
                height: e.config().height,
            },
            Model::Detector { detector, .. } => orla_envs::FrameSize {
                width: detector.config().width,
                height: detector.config().height,
            },
        }
    }

    /// What kind of model this is, for messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Model::Expert(_) => "expert",
            Model::Detector { .. } => "detector",
        }
    }

    /// The detections of every frame of `set`; an error naming both sizes when its frames are not
    /// the size the model reads.
    pub fn detect(&self, set: &FrameSet) -> Result<Vec<Vec<Detection>>, ExtractorError> {
        let reads = self.frame_size();
        if set.size != reads {
            return Err(ExtractorError::invalid(
                "frames",
                format!(
                    "{}x{} frames for a {} that reads {}x{} ones (the size of the instances it was \
                     trained on; an Atari instance's size is its `width` and `height`)",
                    set.size.width,
                    set.size.height,
                    self.kind(),
                    reads.width,
                    reads.height
                ),
            ));
        }
        match self {
            Model::Expert(expert) => {
                let rules = expert.label_rules(set);
                let centres = expert.centres(set)?;
                Ok(centres
                    .iter()
                    .enumerate()
                    .map(|(i, c)| label_frame(set.frame(i), set.size, &rules, c))
                    .collect())
            }
            Model::Detector { detector, types } => {
                let mut out = detector.detect(&set.pixels, set.len(), MAX_DETECTIONS)?;
                if let Some(types) = types {
                    for (i, dets) in out.iter_mut().enumerate() {
                        types.label(set.frame(i), set.size, dets)?;
                    }
                }
                Ok(out)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Model;
    use crate::dataset::FrameSet;
    use crate::detector::{Detector, DetectorConfig};
    use orla_envs::{Frame, FrameSize};

    #[test]
    fn frames_of_another_size_are_refused_with_both_sizes_named() {
        let model = Model::Detector {
            detector: Detector::new(DetectorConfig::default(), 4).unwrap(),
            types: None,
        };
        let wrong = FrameSet::single(&Frame::new(FrameSize { width: 96, height: 128 }));
        let e = model.detect(&wrong).unwrap_err().to_string();
        assert!(e.contains("96x128 frames") && e.contains("reads 48x48"), "{e}");
        let right = FrameSet::single(&Frame::new(FrameSize { width: 48, height: 48 }));
        assert_eq!(model.detect(&right).unwrap().len(), 1);
    }
}
