//! The domain-level stages that join the experts' outputs: the detector trained on the union of
//! their labels, and the k-means types fitted on the objects they found (§3.1.2).
//!
//! Why this file exists: these stages read every instance's artefacts through [`Layout`], so the
//! CLI's stage commands and its one-command pipeline share one implementation.

use orla_envs::FrameSize;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::Serialize;

use crate::dataset::{DatasetMeta, FrameSet};
use crate::detector::{self, Detector, DetectorConfig, TrainSet};
use crate::kmeans::{appearances, KMeans};
use crate::label::load_labels;
use crate::layout::Layout;
use crate::ExtractorError;

/// At most this many objects are clustered when fitting types.
pub const MAX_TYPE_SAMPLES: usize = 20_000;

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
/// [`Layout::model`].
pub fn train_detector(
    layout: &Layout,
    meta: &DatasetMeta,
    opts: &detector::TrainOptions,
    on_progress: impl FnMut(&detector::Progress),
) -> Result<detector::TrainReport, ExtractorError> {
    let (set, size) = labelled_frames(layout, meta)?;
    let cfg = DetectorConfig {
        width: size.width,
        height: size.height,
        ..DetectorConfig::default()
    };
    let mut det = Detector::new(cfg, opts.seed)?;
    let report = det.train(&set, opts, on_progress)?;
    det.save(layout.model())?;
    Ok(report)
}

/// What [`fit_types`] measured.
#[derive(Debug, Clone, Serialize)]
pub struct TypesReport {
    /// Objects clustered.
    pub objects: usize,
    /// Clusters (the domain's number of types).
    pub k: usize,
    /// Objects per cluster.
    pub sizes: Vec<usize>,
}

/// Fit k-means with `k` clusters on the appearance of the objects the experts labelled (at most
/// [`MAX_TYPE_SAMPLES`], sampled evenly at random) and save `types.json` in [`Layout::model`].
pub fn fit_types(layout: &Layout, meta: &DatasetMeta, k: usize, seed: u64) -> Result<TypesReport, ExtractorError> {
    let (set, size) = labelled_frames(layout, meta)?;
    let frame_len = size.rgb_len();
    let mut points = Vec::new();
    for (i, labels) in set.labels.iter().enumerate() {
        points.extend(appearances(
            &set.frames[i * frame_len..(i + 1) * frame_len],
            size,
            labels,
        )?);
    }
    let mut rng = StdRng::seed_from_u64(seed ^ 0x7E5);
    points.shuffle(&mut rng);
    points.truncate(MAX_TYPE_SAMPLES);
    let km = KMeans::fit(&points, k, seed, 100)?;
    let mut sizes = vec![0; k];
    for p in &points {
        sizes[km.assign(p)? as usize] += 1;
    }
    km.save(layout.model())?;
    Ok(TypesReport {
        objects: points.len(),
        k,
        sizes,
    })
}
