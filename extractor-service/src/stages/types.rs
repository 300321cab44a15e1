//! Stage 5: the object types, k-means over the appearance of the objects the experts labelled
//! (§3.1.2), saved as `types.json` in [`Layout::model`].

use std::path::PathBuf;

use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use serde::Serialize;

use super::{dataset, labelled_frames, StageProgress};
use crate::kmeans::{appearances, KMeans};
use crate::layout::Layout;
use crate::suite::Suite;
use crate::ExtractorError;

/// At most this many objects are clustered when fitting types.
pub const MAX_TYPE_SAMPLES: usize = 20_000;

/// Options of [`fit_types`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TypesStage {
    /// Seed of the sampling and of k-means++.
    pub seed: u64,
    /// Clusters (1 to [`MAX_TYPES`]); `None`: the suite's number of types. More leave clusters
    /// for kinds of detection the environment does not list, such as an Atari score's digits.
    pub k: Option<usize>,
}

/// The most clusters `fit-types` makes.
pub const MAX_TYPES: usize = 32;

impl Default for TypesStage {
    /// Seed 4, the suite's number of types.
    fn default() -> Self {
        Self { seed: 4, k: None }
    }
}

/// What [`fit_types`] measured.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TypesReport {
    /// Objects clustered.
    pub objects: usize,
    /// Clusters (the suite's number of types).
    pub k: usize,
    /// Objects per cluster.
    pub sizes: Vec<usize>,
    /// The `types.json` written.
    pub path: PathBuf,
}

/// Fit k-means with k = `stage.k` or `suite`'s number of types on the appearance of the objects the experts
/// labelled (at most [`MAX_TYPE_SAMPLES`], sampled evenly at random), save `types.json` in
/// [`Layout::model`] and report [`StageProgress::TypesFitted`].
pub fn fit_types(
    suite: &Suite,
    layout: &Layout,
    stage: &TypesStage,
    on: &mut dyn FnMut(StageProgress<'_>),
) -> Result<TypesReport, ExtractorError> {
    let k = stage.k.unwrap_or(suite.types());
    if !(1..=MAX_TYPES).contains(&k) {
        return Err(ExtractorError::invalid(
            "k",
            format!("{k}: between 1 and {MAX_TYPES} types"),
        ));
    }
    let meta = dataset(layout)?;
    let (set, size) = labelled_frames(layout, &meta)?;
    let frame_len = size.rgb_len();
    let mut points = Vec::new();
    for (i, labels) in set.labels.iter().enumerate() {
        points.extend(appearances(
            &set.frames[i * frame_len..(i + 1) * frame_len],
            size,
            labels,
        )?);
    }
    let mut rng = StdRng::seed_from_u64(stage.seed ^ 0x7E5);
    points.shuffle(&mut rng);
    points.truncate(MAX_TYPE_SAMPLES);
    let km = KMeans::fit(&points, k, stage.seed, 100)?;
    let mut sizes = vec![0; k];
    for p in &points {
        sizes[km.assign(p)? as usize] += 1;
    }
    km.save(layout.model())?;
    let report = TypesReport {
        objects: points.len(),
        k,
        sizes,
        path: layout.model().join("types.json"),
    };
    on(StageProgress::TypesFitted(&report));
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::FrameSet;
    use crate::label::save_labels;
    use crate::stages::collect;
    use crate::stages::collect::tests::{scratch, tiny};
    use crate::Detection;

    #[test]
    fn fit_types_clusters_every_labelled_object_into_the_domains_types() {
        let layout = scratch("types");
        let domain = orla_envs::Domain::MultitypeBalls;
        let suite = Suite::of_domain(domain);
        let meta = collect(&suite, &layout, &tiny(8, 5), &mut |_| {}).unwrap();
        // Gold boxes stand in for the experts' labels.
        let mut objects = 0;
        for i in &meta.instances {
            let set = FrameSet::load(
                &crate::dataset::DatasetMeta::instance_dir(&layout.data(), &i.slug),
                "train",
            )
            .unwrap();
            let labels: Vec<Vec<Detection>> = set
                .gold
                .iter()
                .map(|g| g.iter().map(Detection::untyped).collect())
                .collect();
            objects += labels.iter().map(Vec::len).sum::<usize>();
            save_labels(&layout.labels(&i.slug), &labels).unwrap();
        }
        let mut fitted = None;
        let report = fit_types(&suite, &layout, &TypesStage { seed: 1, k: None }, &mut |p| {
            if let StageProgress::TypesFitted(r) = p {
                fitted = Some(r.clone());
            }
        })
        .unwrap();
        assert_eq!(fitted.as_ref(), Some(&report));
        assert_eq!(report.k, domain.info().type_names.len());
        assert_eq!((report.objects, report.sizes.iter().sum::<usize>()), (objects, objects));
        assert!(report.path.is_file(), "{}", report.path.display());
        // More clusters than the domain's types when asked; none, or too many, refused by name.
        let five = fit_types(&suite, &layout, &TypesStage { seed: 1, k: Some(5) }, &mut |_| {}).unwrap();
        assert_eq!((five.k, five.sizes.len()), (5, 5));
        assert_eq!(crate::KMeans::load(layout.model()).unwrap().k(), 5);
        for bad in [0, MAX_TYPES + 1] {
            let e = fit_types(&suite, &layout, &TypesStage { seed: 1, k: Some(bad) }, &mut |_| {}).unwrap_err();
            assert!(e.to_string().contains(&format!("k: {bad}")), "{e}");
        }
        let _ = std::fs::remove_dir_all(layout.root());
    }
}
