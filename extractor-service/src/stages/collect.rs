//! Stage 1: random-policy frames of every training instance of a suite, into [`Layout::data`].

use super::StageProgress;
use crate::dataset::{collect_suite, CollectOptions, DatasetMeta};
use crate::layout::Layout;
use crate::suite::Suite;
use crate::ExtractorError;

/// Options of [`collect`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollectStage {
    /// Training episodes per instance (`None`: the suite's, see [`Suite::collect_defaults`]).
    pub train_episodes: Option<u32>,
    /// Validation episodes per instance (`None`: the suite's).
    pub val_episodes: Option<u32>,
    /// At most this many frames per instance and split.
    pub max_frames: usize,
    /// Seed of the episodes and the random policy.
    pub seed: u64,
}

impl Default for CollectStage {
    /// The paper's episode counts, at most 25,000 frames, seed 4.
    fn default() -> Self {
        Self {
            train_episodes: None,
            val_episodes: None,
            max_frames: 25_000,
            seed: 4,
        }
    }
}

/// Collect both splits of every training instance of `suite` into [`Layout::data`], reporting
/// [`StageProgress::Collecting`] and then one [`StageProgress::Collected`] per instance.
pub fn collect(
    suite: &Suite,
    layout: &Layout,
    stage: &CollectStage,
    on: &mut dyn FnMut(StageProgress<'_>),
) -> Result<DatasetMeta, ExtractorError> {
    let mut options: CollectOptions = suite.collect_defaults();
    options.train_episodes = stage.train_episodes.unwrap_or(options.train_episodes);
    options.val_episodes = stage.val_episodes.unwrap_or(options.val_episodes);
    options.max_frames = stage.max_frames;
    options.seed = stage.seed;
    let dir = layout.data();
    on(StageProgress::Collecting {
        options: &options,
        instances: suite.train().len(),
        dir: &dir,
    });
    collect_suite(suite.name(), suite.train(), &dir, options, |i| {
        on(StageProgress::Collected(i))
    })
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use orla_envs::Domain;

    /// An empty pipeline root in the temp directory (remove it at the end of the test).
    pub(in crate::stages) fn scratch(name: &str) -> Layout {
        let root = std::env::temp_dir().join(format!("orla-stages-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        Layout::new(root)
    }

    /// One episode a split, at most `max_frames` frames each.
    pub(in crate::stages) fn tiny(max_frames: usize, seed: u64) -> CollectStage {
        CollectStage {
            train_episodes: Some(1),
            val_episodes: Some(1),
            max_frames,
            seed,
        }
    }

    #[test]
    fn collect_writes_every_instance_and_reports_each() {
        let layout = scratch("collect");
        let stage = tiny(6, 3);
        let (mut started, mut collected) = (0, Vec::new());
        let meta = collect(
            &Suite::of_domain(Domain::ColumnBalls),
            &layout,
            &stage,
            &mut |p| match p {
                StageProgress::Collecting { options, instances, .. } => {
                    assert_eq!((options.train_episodes, options.max_frames), (1, 6));
                    started = instances;
                }
                StageProgress::Collected(i) => collected.push(i.clone()),
                other => panic!("unexpected {other:?}"),
            },
        )
        .unwrap();
        let suite = Domain::ColumnBalls.train_suite().len();
        assert_eq!((started, collected.len(), meta.instances.len()), (suite, suite, suite));
        assert_eq!(collected, meta.instances);
        assert_eq!(DatasetMeta::load(&layout.data()).unwrap(), meta);
        for i in &meta.instances {
            assert!(i.train_frames >= 1 && i.train_frames <= 6 && i.val_frames <= 6, "{i:?}");
            for split in ["train", "val"] {
                let set =
                    crate::dataset::FrameSet::load(&DatasetMeta::instance_dir(&layout.data(), &i.slug), split).unwrap();
                let n = if split == "train" { i.train_frames } else { i.val_frames };
                assert_eq!((set.len(), set.gold.len()), (n, n));
            }
        }
        let _ = std::fs::remove_dir_all(layout.root());
    }
}
