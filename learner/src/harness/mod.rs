//! The run harness: everything a training loop does around its algorithm, written once for the
//! serial DQN loop, the serial PPO loop and the distributed learner.
//!
//! - [`RunStart`]: the preamble — the run directory (fresh, at a given path, or resumed: its
//!   checkpoint found and the records past it set aside), `config.toml`, the network spec, the
//!   evaluation targets and `baselines.json`.
//! - [`evaluator`]: the evaluation targets and the in-process evaluator.
//! - [`schedule`]: when updates are due (the replay ratio), for serial and distributed alike.
//! - [`cadence`]: metrics, evaluation and checkpoint intervals; the frame-rate clock.
//! - [`recent`]: the recent-returns window per training instance.
//! - [`recorder`]: metrics, evaluations and checkpoints of the serial loops.
//! - [`Progress`] and [`RunSummary`]: what a loop tells its caller during and after a run.

pub mod cadence;
pub mod evaluator;
pub mod recent;
pub mod recorder;
pub mod schedule;

use std::path::PathBuf;

use crate::config::Resolved;
use crate::error::{LearnerError, Result};
use crate::net::NetSpec;
use crate::records::{CheckpointMeta, EvalRecord, RunClock, Split};
use crate::rundir::{find_checkpoint, read_meta, set_aside_after, RunDir};
use crate::setup::net_spec;

pub use evaluator::{EvalTarget, Evaluator};
pub use recent::RecentReturns;
pub use schedule::UpdateSchedule;

/// Where a run's directory is.
#[derive(Debug, Clone, PartialEq)]
pub enum Placement {
    /// `<run.out_dir>/<run.name>`, or `<name>-2`, `-3`... if taken.
    Fresh,
    /// Exactly this directory, which must not hold a run yet.
    At(PathBuf),
    /// Continue the run in this directory, from its latest checkpoint.
    Resume(PathBuf),
}

/// The checkpoint a resumed run continues from.
#[derive(Debug, Clone)]
pub struct Resumed {
    /// Its folder.
    pub checkpoint: PathBuf,
    /// Its `checkpoint.json`.
    pub meta: CheckpointMeta,
}

/// What every loop has before its first frame.
pub struct RunStart {
    /// The open run directory.
    pub dir: RunDir,
    /// The network the method trains.
    pub spec: NetSpec,
    /// Every train and test instance with its ends.
    pub targets: Vec<EvalTarget>,
    /// The training instances' names (`env.train`, in order).
    pub train_names: Vec<String>,
    /// When the process started the run.
    pub clock: RunClock,
    /// The checkpoint to continue from ([`Placement::Resume`] only).
    pub resumed: Option<Resumed>,
}

impl RunStart {
    /// Open the run directory as `placement` says and, unless resuming, write `config.toml` and
    /// `baselines.json` into it. Resuming finds the run's checkpoint (`rundir::find_checkpoint`)
    /// and first moves the metrics and evaluation lines written after it (frames past the
    /// checkpoint's) to `metrics.discarded.jsonl` / `eval.discarded.jsonl`, so the run's history
    /// stays monotonic.
    pub fn open(resolved: &Resolved, placement: &Placement) -> Result<Self> {
        let clock = RunClock::start();
        let cfg = &resolved.config;
        let mut resumed = None;
        let dir = match placement {
            Placement::Fresh => RunDir::create(&cfg.run.out_dir, &cfg.run.name)?,
            Placement::At(p) => {
                if p.join("config.toml").exists() {
                    return Err(LearnerError::Checkpoint {
                        path: p.clone(),
                        reason: "already holds a run; pass --resume to continue it, or another directory".into(),
                    });
                }
                std::fs::create_dir_all(p).map_err(crate::error::io_err(p))?;
                RunDir::open(p.clone())?
            }
            Placement::Resume(p) => {
                if !p.join("config.toml").is_file() {
                    return Err(LearnerError::Checkpoint {
                        path: p.clone(),
                        reason: "--resume needs a run directory (no config.toml here)".into(),
                    });
                }
                let checkpoint = find_checkpoint(p)?;
                let meta = read_meta(&checkpoint)?;
                // Before RunDir::open, whose append handles would keep the replaced files. It logs
                // what it set aside.
                set_aside_after(p, meta.frames)?;
                resumed = Some(Resumed { checkpoint, meta });
                RunDir::open(p.clone())?
            }
        };
        let resuming = matches!(placement, Placement::Resume(_));
        if !resuming {
            dir.write("config.toml", cfg.to_toml().as_bytes())?;
        }
        let first = orla_envs::make(&resolved.train[0])?;
        let spec = net_spec(resolved, first.as_ref())?;
        let targets = EvalTarget::of_run(resolved)?;
        if !resuming {
            dir.write_baselines(&evaluator::baselines(&targets))?;
        }
        tracing::info!(dir = %dir.path().display(), method = ?cfg.method.kind, algo = ?cfg.method.algo, resuming, "run");
        Ok(Self {
            dir,
            spec,
            targets,
            train_names: resolved.train.iter().map(ToString::to_string).collect(),
            clock,
            resumed,
        })
    }
}

/// The counters a checkpoint records.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Counters {
    /// Frames seen.
    pub frames: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Updates done.
    pub updates: u64,
    /// Exploration rate (0 for PPO).
    pub epsilon: f64,
    /// Weights versions published (0 in serial mode).
    pub weights_version: u64,
    /// The learner incarnation (0 in serial mode).
    pub incarnation: u64,
}

/// The `checkpoint.json` of a run of `resolved` training `spec`, at `counters`.
pub fn checkpoint_meta(resolved: &Resolved, spec: NetSpec, counters: Counters) -> CheckpointMeta {
    CheckpointMeta {
        net: spec,
        method: resolved.config.method.kind,
        domain: resolved.domain.name().to_string(),
        frames: counters.frames,
        episodes: counters.episodes,
        updates: counters.updates,
        epsilon: counters.epsilon,
        weights_version: counters.weights_version,
        incarnation: counters.incarnation,
    }
}

/// What the progress display is told after every episode and evaluation.
#[derive(Debug, Clone)]
pub struct Progress {
    /// Frames so far.
    pub frames: u64,
    /// Frame budget.
    pub total_frames: u64,
    /// Exploration rate.
    pub epsilon: f64,
    /// Mean of the recent training returns, per training instance.
    pub recent_returns: Vec<(String, f64)>,
    /// The latest evaluation (empty before the first).
    pub last_eval: Vec<EvalRecord>,
}

impl Progress {
    /// The progress at `frames` of `total`.
    pub fn new(frames: u64, total: u64, epsilon: f64, recent: &RecentReturns, last_eval: &[EvalRecord]) -> Self {
        Self {
            frames,
            total_frames: total,
            epsilon,
            recent_returns: recent.means(),
            last_eval: last_eval.to_vec(),
        }
    }

    /// The latest normalised scores of the test instances, `(instance, score)`.
    pub fn test_scores(&self) -> Vec<(&str, Option<f64>)> {
        self.last_eval
            .iter()
            .filter(|r| r.split == Split::Test)
            .map(|r| (r.env.as_str(), r.normalised))
            .collect()
    }
}

/// What a finished run returns.
#[derive(Debug)]
pub struct RunSummary {
    /// The run directory.
    pub dir: PathBuf,
    /// The final evaluation.
    pub final_eval: Vec<EvalRecord>,
    /// Frames trained (in all, a resumed run's earlier frames included).
    pub frames: u64,
    /// Frames the run had when this process resumed it (0 for a fresh run).
    pub resumed_from: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
}
