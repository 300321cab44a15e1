//! What a serial loop records around its algorithm: metrics lines, evaluations and checkpoints at
//! their intervals, the progress it reports, and the final evaluation and checkpoint. The DQN and
//! PPO loops differ only in what they train, which they expose through [`Trained`].

use std::path::Path;

use crate::config::Resolved;
use crate::error::Result;
use crate::records::{CheckpointMeta, EvalRecord, MetricsLine};
use crate::setup::ExtractorHandle;

use super::cadence::{Cadence, RateClock};
use super::{checkpoint_meta, Counters, Evaluator, Placement, Progress, RecentReturns, Resumed, RunStart, RunSummary};

/// What the recorder needs of a loop's learning state.
pub trait Trained {
    /// Updates (optimiser steps) done.
    fn updates(&self) -> u64;
    /// Exploration rate (0 where the policy samples its own actions).
    fn epsilon(&self) -> f64;
    /// Fill in the algorithm's fields of a metrics line.
    fn fill_metrics(&self, line: &mut MetricsLine);
    /// Evaluate the current policy on every target of `evaluator`, after `frames`.
    fn evaluate(&mut self, evaluator: &mut Evaluator, frames: u64) -> Result<Vec<EvalRecord>>;
    /// Write a checkpoint with `meta` into run directory `run`.
    fn write_checkpoint(&self, run: &Path, meta: &CheckpointMeta) -> Result<()>;
}

/// The run directory, evaluator and intervals of a serial loop.
pub struct Recorder<'a> {
    resolved: &'a Resolved,
    start: RunStart,
    evaluator: Evaluator,
    /// The recent training returns per instance (the loop records each finished episode).
    pub recent: RecentReturns,
    last_eval: Vec<EvalRecord>,
    log: Cadence,
    eval: Cadence,
    checkpoint: Cadence,
    rate: RateClock,
    /// Frames of the checkpoint the run resumed from (0 for a fresh run).
    frames0: u64,
}

impl<'a> Recorder<'a> {
    /// Open the run directory for `resolved` as `placement` says (fresh, or resumed from its latest
    /// checkpoint: the intervals then count on from the checkpoint's frames) and an evaluator of
    /// its targets (graphs from `extractor` for method `orla`).
    pub fn open(resolved: &'a Resolved, extractor: Option<&ExtractorHandle>, placement: &Placement) -> Result<Self> {
        let start = RunStart::open(resolved, placement)?;
        let frames0 = start.resumed.as_ref().map_or(0, |r| r.meta.frames);
        let t = &resolved.config.train;
        let evaluator = Evaluator::new(&start.targets, &start.spec, extractor, t.eval_episodes)?;
        Ok(Self {
            resolved,
            recent: RecentReturns::new(start.train_names.clone()),
            evaluator,
            start,
            last_eval: Vec::new(),
            log: Cadence::new(t.log_every, frames0),
            eval: Cadence::new(t.eval_every, frames0),
            checkpoint: Cadence::new(t.checkpoint_every, frames0),
            rate: RateClock::new(frames0),
            frames0,
        })
    }

    /// The checkpoint the run continues from, if it was resumed.
    pub fn resumed(&self) -> Option<&Resumed> {
        self.start.resumed.as_ref()
    }

    /// The run's preamble (directory, network spec, targets).
    pub fn start(&self) -> &RunStart {
        &self.start
    }

    /// The metrics line, evaluation and checkpoint due at `frames`.
    pub fn after_frame(
        &mut self,
        frames: u64,
        episodes: u64,
        trained: &mut dyn Trained,
        observer: &mut dyn FnMut(&Progress),
    ) -> Result<()> {
        if self.log.due(frames) {
            let lap = self.rate.lap(frames);
            let mut line = MetricsLine::new(frames, episodes, trained.updates(), &self.start.clock, lap.fps);
            trained.fill_metrics(&mut line);
            line.per_instance.returns = self.recent.by_instance();
            self.start.dir.metrics(&line)?;
        }
        if self.eval.due(frames) {
            self.evaluate(frames, trained)?;
            observer(&self.progress(frames, trained.epsilon()));
        }
        if self.checkpoint.due(frames) {
            self.write_checkpoint(frames, episodes, trained)?;
        }
        Ok(())
    }

    fn evaluate(&mut self, frames: u64, trained: &mut dyn Trained) -> Result<()> {
        self.last_eval = trained.evaluate(&mut self.evaluator, frames)?;
        for r in &self.last_eval {
            self.start.dir.eval(r)?;
        }
        Ok(())
    }

    fn write_checkpoint(&self, frames: u64, episodes: u64, trained: &dyn Trained) -> Result<()> {
        let counters = Counters {
            frames,
            episodes,
            updates: trained.updates(),
            epsilon: trained.epsilon(),
            weights_version: 0,
            incarnation: 0,
        };
        let meta = checkpoint_meta(self.resolved, self.start.spec, counters);
        trained.write_checkpoint(self.start.dir.path(), &meta)
    }

    /// The progress at `frames` with exploration rate `epsilon`.
    pub fn progress(&self, frames: u64, epsilon: f64) -> Progress {
        let total = self.resolved.config.train.frames;
        Progress::new(frames, total, epsilon, &self.recent, &self.last_eval)
    }

    /// The final evaluation (unless one was just made at `frames`), the final checkpoint, the
    /// summary.
    pub fn finish(
        mut self,
        frames: u64,
        episodes: u64,
        trained: &mut dyn Trained,
        observer: &mut dyn FnMut(&Progress),
    ) -> Result<RunSummary> {
        if self.last_eval.first().map(|r| r.frames) != Some(frames) {
            self.evaluate(frames, trained)?;
        }
        self.write_checkpoint(frames, episodes, trained)?;
        observer(&self.progress(frames, trained.epsilon()));
        Ok(RunSummary {
            dir: self.start.dir.path().to_path_buf(),
            final_eval: self.last_eval,
            frames,
            resumed_from: self.frames0,
            seconds: self.start.clock.seconds(),
        })
    }
}
