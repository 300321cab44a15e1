//! `orla bench pipeline`: one domain's whole extractor pipeline, every stage timed.
//!
//! The performance target is a pipeline of at most 15 minutes per domain on 2 cores whose
//! evaluate figures are as good as docs/results/extractor.md. The budgets are in steps (the
//! paper campaign's, docs/results/paper/extractors/README.md), so the work done is the same on any
//! machine and only its time is measured. Every stage must run, so the root must not exist; it is
//! kept afterwards as a usable extractor.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Result};
use orla_envs::Domain;
use orla_extractor::layout::Layout;
use orla_extractor::stages::{self, PipelineStage, StageProgress};
use orla_extractor::suite::Suite;

use super::report::Report;

/// What `orla bench pipeline` runs.
pub struct PipelineBench<'a> {
    /// The domain whose suite the pipeline learns.
    pub domain: Domain,
    /// Steps of each expert; `None`: [`campaign_expert_steps`].
    pub expert_steps: Option<u64>,
    /// Steps of the detector.
    pub detector_steps: usize,
    /// Channels of the experts' four down blocks (the paper's by default; smaller only to test).
    pub channels: [usize; 4],
    /// Where the pipeline writes; `None`: `runs/bench/pipeline/<domain>`.
    pub root: Option<&'a Path>,
}

/// The stages in the order they run, as the figures name them.
const STAGES: [&str; 7] = ["collect", "experts", "labels", "detector", "types", "agent", "evaluate"];

/// The expert step budget the paper campaign built each domain's extractor with (its experts bind
/// at these; docs/results/paper/extractors/README.md).
pub fn campaign_expert_steps(domain: Domain) -> u64 {
    match domain {
        Domain::Navigation => 800,
        Domain::Pizza => 1_600,
        _ => 840,
    }
}

/// The stage (an index into [`STAGES`]) whose work ends with `event`: the time since the previous
/// event is that stage's.
fn stage_of(event: &StageProgress<'_>) -> Option<usize> {
    Some(match event {
        StageProgress::Collecting { .. } | StageProgress::Collected(_) => 0,
        StageProgress::ExpertStarted(_) | StageProgress::ExpertStep(_) | StageProgress::ExpertTrained(_) => 1,
        StageProgress::Labelling { .. } | StageProgress::Labelled(_) => 2,
        StageProgress::DetectorStep { .. } | StageProgress::DetectorTrained(_) => 3,
        StageProgress::TypesFitted(_) => 4,
        StageProgress::AgentFitted(_) | StageProgress::AgentNotFound(_) => 5,
        StageProgress::Evaluating { .. } | StageProgress::Evaluated(_) => 6,
        StageProgress::Skipped { .. } => return None,
    })
}

/// Run the pipeline of `bench.domain` into a fresh root and report each stage's seconds, the
/// total, and the evaluate figures of every instance.
pub fn run(report: &Report, bench: &PipelineBench<'_>) -> Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("warning: this is a debug build; build with --release for meaningful figures");
    }
    let name = bench.domain.name();
    let root: PathBuf = bench
        .root
        .map(Path::to_path_buf)
        .unwrap_or_else(|| Path::new("runs/bench/pipeline").join(name));
    if root.exists() {
        bail!(
            "{} exists: the bench times every stage, and the pipeline skips those whose artefacts \
             exist; remove it or give another --root",
            root.display()
        );
    }
    let expert_steps = bench
        .expert_steps
        .unwrap_or_else(|| campaign_expert_steps(bench.domain));
    let stage = PipelineStage {
        expert_seconds: f64::INFINITY,
        expert_steps: Some(expert_steps),
        detector_seconds: f64::INFINITY,
        detector_steps: Some(bench.detector_steps),
        channels: bench.channels,
        ..PipelineStage::default()
    };
    eprintln!(
        "pipeline of {name} into {}: experts {expert_steps} steps, detector {} steps, {} threads",
        root.display(),
        bench.detector_steps,
        rayon::current_num_threads()
    );
    let mut seconds = [0.0f64; STAGES.len()];
    let start = Instant::now();
    let mut last = start;
    let reports = stages::pipeline(
        &Suite::of_domain(bench.domain),
        &Layout::new(root),
        &stage,
        &mut |event| {
            if let Some(i) = stage_of(&event) {
                let now = Instant::now();
                seconds[i] += (now - last).as_secs_f64();
                last = now;
            }
        },
    )?;
    let total = start.elapsed().as_secs_f64();
    for (stage, s) in STAGES.iter().zip(seconds) {
        report.figure(&format!("pipeline/{name}/{stage}"), s, "s");
    }
    report.figure(&format!("pipeline/{name}/total"), total, "s");
    for r in &reports {
        let figure = |what: &str, value: f64| report.figure(&format!("pipeline/{name}/{}/{what}", r.env), value, "");
        figure("precision", r.report.precision);
        figure("recall", r.report.recall);
        if let Some(t) = r.report.type_accuracy_train_map {
            figure("type-accuracy-train-map", t);
        }
        figure("count-accuracy", r.report.count_accuracy);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{stage_of, STAGES};
    use orla_extractor::stages::StageProgress;

    #[test]
    fn every_stage_but_a_skip_is_timed_and_a_stage_ends_with_its_own_events() {
        assert_eq!(stage_of(&StageProgress::AgentNotFound("no type moves")), Some(5));
        assert_eq!(STAGES[5], "agent");
        let labelling = StageProgress::Labelling {
            slug: "i0",
            done: 1,
            total: 2,
        };
        assert_eq!(stage_of(&labelling).map(|i| STAGES[i]), Some("labels"));
        let skipped = StageProgress::Skipped {
            stage: "collect",
            path: None,
        };
        assert_eq!(stage_of(&skipped), None);
    }
}
