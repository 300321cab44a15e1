//! The learner role of the distributed runtime: replay fed from the network, updates at the
//! replay ratio, weights published back.
//!
//! One loop on one thread; each pass runs the [`Learner`]'s duties in turn:
//!
//! 1. **Ingest** ([`intake`]): experience chunks from `orla/<run>/experience/**`, decoded and
//!    validated on Zenoh's thread (`orla_transport::wire`), checked and fed into the replay.
//! 2. **Membership**: liveliness tokens `orla/<run>/alive/<role>/<id>` say who is up; an instance
//!    is *alive* while one of the actors that fed it is. Updates take the alive instances
//!    round-robin, so a dead instance's stale buffer stops being replayed. With no actor up the
//!    learner says so every few seconds.
//! 3. **Updates** while fewer have been done than the frames ingested pay for (the serial
//!    [`UpdateSchedule`]). Every `weights_every` updates the online weights are published
//!    (versions only increase) and kept for the `weights/latest` queryable, so a late or
//!    restarted actor starts at once.
//! 4. **Credit** (backpressure): `orla/<run>/credit` tells actors how many frames the run may have
//!    produced (the schedule's `frames_allowed`); actors that reach it wait, so the replay ratio
//!    holds whatever the number of actors.
//! 5. **Evaluations** from the eval actor are written to `eval.jsonl` with the same normalised
//!    score as serial mode.
//! 6. **Metrics** go to `metrics.jsonl` (and TensorBoard) and, as JSON, to
//!    `orla/<run>/metrics/learner/0`; **checkpoints** at the start of a fresh run (so that any
//!    crash can be resumed), every `checkpoint_every` frames and, if
//!    `checkpoint_every_s` is set, whenever that many seconds have passed since the last one
//!    (`CheckpointClock`); `--resume` continues from the latest (the records past it set aside,
//!    see `rundir`).
//!
//! Every start, fresh or resumed, is a new **incarnation** (a number larger than the checkpoint's,
//! from the wall clock): its liveliness token is `orla/<run>/alive/learner/<incarnation>` and its
//! credit and weights carry it, so actors follow a restarted learner at once and ignore a dead
//! one's late messages. A learner refuses to start while another's token is up on the run id.
//!
//! ε falls by `eps_decay` per episode of the whole run (the learner counts them from the chunks and
//! sends ε with the weights), as in serial mode.

pub mod intake;

use std::collections::{HashMap, HashSet};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use orla_proto::{Credit, EvalResult, ExperienceChunk, Role, RunId, Weights};
use orla_transport::wire::{self, Inbox, LatestBytes, Membership};
use orla_transport::{Counters, Shutdown, TypedPublisher};
use rand::rngs::SmallRng;
use zenoh::Session;

use crate::config::{Algo, Method, Resolved, TrainLoopConfig};
use crate::dqn::{Dqn, UpdateStats};
use crate::error::{LearnerError, Result};
use crate::harness::cadence::{Cadence, RateClock};
use crate::harness::UpdateSchedule;
use crate::harness::{checkpoint_meta, Counters as RunCounters, EvalTarget, Placement, Progress, RunStart, RunSummary};
use crate::records::{DistributedFields, EvalRecord, MetricsLine};
use crate::serial::dqn::loop_rng;

pub use intake::Intake;

/// What the learner role is asked to do.
#[derive(Debug, Clone)]
pub struct LearnerSettings {
    /// The configuration.
    pub resolved: Resolved,
    /// The run's key chunk (every role of the run uses the same).
    pub run_id: RunId,
    /// The exact run directory; `None` picks `<out_dir>/<name>` as serial mode does.
    pub run_dir: Option<PathBuf>,
    /// Continue the run in `run_dir` from its latest checkpoint: counters, weights, optimiser
    /// state, weights version; metrics and evaluations are appended, nothing is overwritten.
    pub resume: bool,
}

/// Train as `settings` say, over `session`, until the frame budget is spent or `shutdown` is set.
/// `observer` is told the progress after every metrics line and evaluation.
pub fn run(
    settings: &LearnerSettings,
    session: &Session,
    shutdown: &Shutdown,
    observer: &mut dyn FnMut(&Progress),
) -> Result<RunSummary> {
    let mut learner = Learner::start(settings, session)?;
    let interrupted = loop {
        if shutdown.is_triggered() {
            break true;
        }
        let mut worked = learner.ingest();
        learner.membership();
        worked |= learner.updates()?;
        learner.credit()?;
        learner.evaluations(observer)?;
        learner.metrics(observer)?;
        learner.checkpoint_if_due()?;
        if learner.finished() {
            break false;
        }
        if !worked {
            learner.wait_for_experience();
        }
    };
    learner.finish(interrupted, shutdown, observer)
}

/// The Zenoh side of the learner: what it subscribes to, publishes and answers.
struct Links {
    experience: Inbox<ExperienceChunk>,
    evals: Inbox<EvalResult>,
    members: std::sync::mpsc::Receiver<Membership>,
    _members_sub: zenoh::pubsub::Subscriber<()>,
    weights: TypedPublisher<Weights>,
    credit: TypedPublisher<Credit>,
    latest: LatestBytes,
    _queryable: zenoh::query::Queryable<()>,
    _token: zenoh::liveliness::LivelinessToken,
    metrics_key: String,
    counters: Arc<Counters>,
}

impl Links {
    fn declare(session: &Session, run: &RunId, queue: wire::Bound, incarnation: u64) -> Result<Self> {
        let counters = Counters::new();
        let experience = wire::subscribe::<ExperienceChunk>(session, &run.experience_all(), queue, counters.clone())?;
        let evals =
            wire::subscribe::<EvalResult>(session, &run.eval_all(), wire::Bound::messages(1024), counters.clone())?;
        let (members, members_sub) = wire::watch_members(session, &run.alive_all())?;
        let latest: LatestBytes = Arc::new(Mutex::new(None));
        Ok(Self {
            experience,
            evals,
            members,
            _members_sub: members_sub,
            weights: TypedPublisher::<Weights>::new(session, &run.weights())?,
            credit: TypedPublisher::<Credit>::new(session, &run.credit())?,
            _queryable: wire::serve_latest(session, &run.weights_latest(), latest.clone())?,
            latest,
            _token: wire::declare_token(session, &run.learner_alive(incarnation))?,
            metrics_key: run.metrics(Role::Learner, 0),
            counters,
        })
    }
}

/// The learner role's state: one field per thing it keeps, one method per duty.
struct Learner<'a> {
    resolved: &'a Resolved,
    run: RunId,
    session: Session,
    start: RunStart,
    links: Links,
    dqn: Dqn,
    rng: SmallRng,
    intake: Intake,
    schedule: UpdateSchedule,
    learn: bool,
    /// Frames the run had when this process started it (the checkpoint's on resume).
    frames0: u64,
    version: u64,
    eval_alive: HashMap<u32, bool>,
    actor_tokens: HashSet<u32>,
    last_stats: Option<UpdateStats>,
    last_eval: Vec<EvalRecord>,
    log: Cadence,
    checkpoint: CheckpointClock,
    rate: RateClock,
    credit_seq: u64,
    last_credit: (Instant, u64),
    /// This learner process's incarnation (see the module docs).
    incarnation: u64,
    /// When the learner last had an actor up, or last said it had none.
    actors_seen: Instant,
}

impl<'a> Learner<'a> {
    /// Open (or resume) the run directory, restore a checkpoint, declare the Zenoh side and
    /// publish the first weights.
    fn start(settings: &'a LearnerSettings, session: &Session) -> Result<Self> {
        let resolved = &settings.resolved;
        let cfg = &resolved.config;
        if cfg.method.algo == Algo::Ppo {
            return Err(LearnerError::Unsupported(
                "the distributed runtime trains DQN; run PPO configs with `orla train --serial`".into(),
            ));
        }
        let placement = match (&settings.run_dir, settings.resume) {
            (Some(p), true) => Placement::Resume(p.clone()),
            (None, true) => return Err(LearnerError::Unsupported("--resume needs the run directory".into())),
            (Some(p), false) => Placement::At(p.clone()),
            (None, false) => Placement::Fresh,
        };
        // Claimed before the run directory is touched: a refused learner changes nothing.
        let after = match &placement {
            Placement::Resume(p) => crate::rundir::read_meta(&crate::rundir::find_checkpoint(p)?)?.incarnation,
            _ => 0,
        };
        let incarnation = claim_run(session, &settings.run_id, after)?;
        let start = RunStart::open(resolved, &placement)?;
        let learn = cfg.method.kind != Method::Random;
        let mut dqn = Dqn::new(start.spec, cfg.dqn.clone(), cfg.run.seed)?;
        let (mut frames, mut episodes, mut version) = (0, 0, 0);
        if let Some(r) = &start.resumed {
            let meta = &r.meta;
            dqn.restore(&r.checkpoint, meta)?;
            (frames, episodes, version) = (meta.frames, meta.episodes, meta.weights_version);
            tracing::info!(checkpoint = %r.checkpoint.display(), frames, updates = meta.updates, version, "resumed");
        }
        let schedule = UpdateSchedule::new(&cfg.dqn, learn).resumed(frames, dqn.updates());
        let queue = wire::Bound {
            messages: cfg.distributed.queue,
            bytes: (cfg.distributed.queue_mib << 20) as usize,
        };
        let links = Links::declare(session, &settings.run_id, queue, incarnation)?;
        let mut intake = Intake::new(start.spec, start.train_names.clone(), learn, &cfg.dqn);
        intake.resume_counts(frames, episodes);
        let mut learner = Self {
            resolved,
            run: settings.run_id.clone(),
            session: session.clone(),
            links,
            rng: loop_rng(cfg.run.seed),
            intake,
            schedule,
            learn,
            frames0: frames,
            version,
            eval_alive: HashMap::new(),
            actor_tokens: HashSet::new(),
            last_stats: None,
            last_eval: Vec::new(),
            log: Cadence::new(cfg.train.log_every, frames),
            checkpoint: CheckpointClock::new(&cfg.train, frames, dqn.updates(), Instant::now()),
            rate: RateClock::new(frames),
            credit_seq: 0,
            last_credit: (Instant::now(), u64::MAX),
            incarnation,
            actors_seen: Instant::now(),
            dqn,
            start,
        };
        learner.publish_weights(false)?;
        if learner.start.resumed.is_none() {
            // So that a learner that dies before its first interval can be resumed too.
            learner.write_checkpoint()?;
        }
        tracing::info!(run = %learner.run, dir = %learner.start.dir.path().display(),
            instances = learner.start.train_names.len(), incarnation, "learner up");
        Ok(learner)
    }

    fn epsilon(&self) -> f64 {
        let d = &self.resolved.config.dqn;
        (d.eps_start - d.eps_decay * self.intake.episodes() as f64).max(d.eps_min)
    }

    /// Ingest up to 256 waiting chunks; whether there were any.
    fn ingest(&mut self) -> bool {
        let mut worked = false;
        for _ in 0..256 {
            let Some(r) = self.links.experience.try_recv() else {
                break;
            };
            self.take_chunk(r);
            worked = true;
        }
        worked
    }

    /// Wait briefly for a chunk when a pass found nothing to do.
    fn wait_for_experience(&mut self) {
        if let Some(r) = self.links.experience.recv_timeout(Duration::from_millis(2)) {
            self.take_chunk(r);
        }
    }

    /// Ingest one received chunk, if it came on the key of the actor and instance it names.
    fn take_chunk(&mut self, r: wire::Received<ExperienceChunk>) {
        let expected = self.run.experience(r.msg.instance, r.msg.actor_id);
        self.intake.ingest_on_key(&r.key, &expected, r.msg, self.version);
    }

    /// Whether `key` is the eval key of an eval actor this run has seen join (its result may
    /// arrive after it left); a result on any other key under `eval/` is refused.
    fn is_eval_actor_key(&self, key: &str) -> bool {
        self.run
            .parse_eval(key)
            .is_some_and(|id| self.eval_alive.contains_key(&id))
    }

    /// Take in every join and leave of a liveliness token.
    fn membership(&mut self) {
        while let Ok(m) = self.links.members.try_recv() {
            let (key, joined) = match &m {
                Membership::Joined(k) => (k, true),
                Membership::Left(k) => (k, false),
            };
            let verb = if joined { "joined" } else { "left" };
            match self.run.parse_alive(key) {
                Some((Role::Actor, id)) => {
                    self.intake.set_alive(id, joined);
                    if joined {
                        self.actor_tokens.insert(id);
                    } else {
                        self.actor_tokens.remove(&id);
                    }
                    tracing::info!(actor = id, "actor {verb}");
                }
                Some((Role::EvalActor, id)) => {
                    self.eval_alive.insert(id, joined);
                    tracing::info!(eval_actor = id, "eval actor {verb}");
                }
                _ => {}
            }
        }
        if !self.actor_tokens.is_empty() || self.intake.live_streams() > 0 {
            self.actors_seen = Instant::now();
        } else if self.actors_seen.elapsed() >= NO_ACTOR_WARNING {
            tracing::warn!(run = %self.run, frames = self.intake.frames(),
                "no live actor: waiting for actors (start `orla actor --run-id {}`)", self.run);
            self.actors_seen = Instant::now();
        }
    }

    /// The updates the ingested frames pay for, at most 8 a pass so that ingest keeps up; whether
    /// any was done.
    fn updates(&mut self) -> Result<bool> {
        let batch_size = self.resolved.config.dqn.batch_size;
        let weights_every = self.resolved.config.distributed.weights_every;
        let mut done_now = 0;
        while self.dqn.updates() < self.schedule.due(self.intake.frames()) && done_now < 8 {
            let alive = self.intake.alive_instances();
            let Some(i) = self.intake.replays_mut().next_instance(batch_size, |i| alive[i]) else {
                break;
            };
            let batch = self.intake.replays().buffer(i).sample(batch_size, &mut self.rng);
            self.last_stats = Some(self.dqn.update(&batch)?);
            done_now += 1;
            self.intake.count_update();
            if self.dqn.updates().is_multiple_of(weights_every) {
                self.publish_weights(false)?;
            }
        }
        Ok(done_now > 0)
    }

    /// Publish the online weights as the next version (and keep them for `weights/latest`).
    fn publish_weights(&mut self, last: bool) -> Result<()> {
        let bytes = self.next_weights(last)?;
        self.links.weights.put_encoded(bytes)?;
        Ok(())
    }

    /// The next weights version, encoded and kept as the latest for late joiners' queries, not
    /// yet published.
    fn next_weights(&mut self, last: bool) -> Result<Vec<u8>> {
        self.version += 1;
        let w = Weights {
            incarnation: self.incarnation,
            version: self.version,
            model: self.start.spec.model_name().to_string(),
            frames: self.intake.frames(),
            episodes: self.intake.episodes(),
            epsilon: if self.learn { self.epsilon() as f32 } else { 1.0 },
            last,
            safetensors: self.dqn.online().to_bytes()?,
        };
        let bytes = orla_proto::encode(&w).map_err(orla_transport::TransportError::from)?;
        *self.links.latest.lock().unwrap_or_else(|e| e.into_inner()) = Some(Arc::new(bytes.clone()));
        Ok(bytes)
    }

    /// Tell the actors how many frames the run may have produced, when it changed or every 20 ms.
    fn credit(&mut self) -> Result<()> {
        let x = &self.resolved.config.distributed;
        let allowed =
            self.schedule
                .frames_allowed(self.dqn.updates(), x.ahead_frames, self.resolved.config.train.frames);
        if allowed == self.last_credit.1 && self.last_credit.0.elapsed() <= Duration::from_millis(20) {
            return Ok(());
        }
        self.credit_seq += 1;
        self.links.credit.put(&Credit {
            incarnation: self.incarnation,
            seq: self.credit_seq,
            frames_allowed: allowed,
            frames_ingested: self.intake.frames(),
            actors: self.actor_tokens.len().max(self.intake.live_streams()) as u32,
            per_actor: self.intake.acknowledged(orla_proto::MAX_ACTORS),
            done: false,
        })?;
        self.last_credit = (Instant::now(), allowed);
        Ok(())
    }

    /// Write every evaluation result waiting; results for no instance of the run are refused.
    fn evaluations(&mut self, observer: &mut dyn FnMut(&Progress)) -> Result<()> {
        while let Some(r) = self.links.evals.try_recv() {
            if self.record_eval(&r)?.is_some() {
                observer(&self.progress());
            }
        }
        Ok(())
    }

    /// Write one eval actor's result as an eval.jsonl record, if it came from one of the run's eval
    /// actors and is for one of the run's instances (else count it refused).
    fn record_eval(&mut self, received: &wire::Received<EvalResult>) -> Result<Option<EvalRecord>> {
        let r = &received.msg;
        let target = self.start.targets.iter().find(|t| t.spec.to_string() == r.env_spec);
        let Some(target) = target.filter(|_| self.is_eval_actor_key(&received.key)) else {
            tracing::warn!(key = %received.key, env = %r.env_spec, "eval result refused: not from an eval actor of the run, or for no instance of it");
            self.intake.reject_eval();
            return Ok(None);
        };
        let returns: Vec<f64> = r.returns.iter().map(|v| f64::from(*v)).collect();
        let rec = EvalTarget::record(target, r.frames_seen, r.weights_version, &returns);
        self.start.dir.eval(&rec)?;
        self.last_eval.retain(|e| e.env != rec.env);
        self.last_eval.push(rec.clone());
        Ok(Some(rec))
    }

    /// A metrics line every `log_every` frames.
    fn metrics(&mut self, observer: &mut dyn FnMut(&Progress)) -> Result<()> {
        if !self.log.due(self.intake.frames()) {
            return Ok(());
        }
        self.write_metrics_line()?;
        if let Some(g) = self.links.counters.take_last_garbage() {
            tracing::warn!(garbage = self.links.counters.garbage(), last = %g, "undecodable messages dropped");
        }
        observer(&self.progress());
        Ok(())
    }

    fn write_metrics_line(&mut self) -> Result<()> {
        let lap = self.rate.lap(self.intake.frames());
        let iv = *self.intake.interval();
        let mut line = MetricsLine::new(
            self.intake.frames(),
            self.intake.episodes(),
            self.dqn.updates(),
            &self.start.clock,
            iv.transitions as f64 / lap.seconds,
        );
        line.epsilon = Some(self.epsilon());
        line.distributed = Some(DistributedFields {
            weights_version: self.version,
            updates_per_s: iv.updates as f64 / lap.seconds,
            policy_lag: iv.policy_lag(),
            actors: self.intake.live_streams() as u64,
            eval_actors: self.eval_alive.values().filter(|a| **a).count() as u64,
            garbage: self.links.counters.garbage(),
            overflow: self.links.counters.overflow(),
            rejected: self.intake.rejected(),
            lost_chunks: self.intake.lost_chunks(),
        });
        line.rejected_by = Some(*self.intake.rejections());
        if let Some(s) = self.last_stats {
            line.update = s.into();
        }
        for (i, name) in self.intake.train_names().iter().enumerate() {
            let b = self.intake.replays().buffer(i);
            let p = &mut line.per_instance;
            p.buffer_fill.insert(name.clone(), b.len() as f64 / b.capacity() as f64);
            p.buffer_len.insert(name.clone(), b.len() as u64);
        }
        line.per_instance.returns = self.intake.recent().by_instance();
        self.start.dir.metrics(&line)?;
        let json = serde_json::to_value(&line).unwrap_or_default();
        if let Err(e) = wire::put_json(&self.session, &self.links.metrics_key, &json) {
            tracing::warn!(error = %e, "metrics not published");
        }
        self.intake.reset_interval();
        Ok(())
    }

    fn checkpoint_if_due(&mut self) -> Result<()> {
        if self
            .checkpoint
            .due(self.intake.frames(), self.dqn.updates(), Instant::now())
        {
            self.write_checkpoint()?;
        }
        Ok(())
    }

    fn write_checkpoint(&mut self) -> Result<()> {
        let counters = RunCounters {
            frames: self.intake.frames(),
            episodes: self.intake.episodes(),
            updates: self.dqn.updates(),
            epsilon: self.epsilon(),
            weights_version: self.version,
            incarnation: self.incarnation,
        };
        let meta = checkpoint_meta(self.resolved, self.start.spec, counters);
        self.dqn.write_checkpoint(self.start.dir.path(), &meta)?;
        self.checkpoint
            .written(counters.frames, counters.updates, Instant::now());
        Ok(())
    }

    /// The budget is spent and every update it pays for is done (or none can be: no alive
    /// instance has a batch).
    fn finished(&self) -> bool {
        if self.intake.frames() < self.resolved.config.train.frames {
            return false;
        }
        let alive = self.intake.alive_instances();
        let batch_size = self.resolved.config.dqn.batch_size;
        let stuck = !self.intake.replays().has_ready(batch_size, |i| alive[i]);
        self.dqn.updates() >= self.schedule.due(self.intake.frames()) || stuck
    }

    fn progress(&self) -> Progress {
        let total = self.resolved.config.train.frames;
        Progress::new(
            self.intake.frames(),
            total,
            self.epsilon(),
            self.intake.recent(),
            &self.last_eval,
        )
    }

    /// The end: a checkpoint, a last metrics line, the last weights for the eval actor; unless
    /// interrupted, actors told to stop and the final evaluations. The checkpoint comes before
    /// anything is put on the network: a stop is often the whole job's (Slurm signals every
    /// process of a job at once), and a put to a router that is going down can stall until the
    /// learner is killed. A checkpoint at the stop is what `--resume` needs.
    fn finish(
        mut self,
        interrupted: bool,
        shutdown: &Shutdown,
        observer: &mut dyn FnMut(&Progress),
    ) -> Result<RunSummary> {
        let frames = self.intake.frames();
        let last_weights = self.next_weights(!interrupted)?;
        self.write_checkpoint()?;
        self.write_metrics_line()?;
        self.links.weights.put_encoded(last_weights)?;
        if !interrupted {
            // Interrupted, the run is not over: actors wait for a resumed learner instead.
            self.links.credit.put(&Credit {
                incarnation: self.incarnation,
                seq: self.credit_seq + 1,
                frames_allowed: frames,
                frames_ingested: frames,
                actors: 0,
                per_actor: Vec::new(),
                done: true,
            })?;
            self.final_evaluations(shutdown)?;
        }
        observer(&self.progress());
        tracing::info!(
            frames,
            updates = self.dqn.updates(),
            version = self.version,
            interrupted,
            "learner done"
        );
        let final_eval = self.last_eval.iter().filter(|e| e.frames == frames).cloned().collect();
        Ok(RunSummary {
            dir: self.start.dir.path().to_path_buf(),
            final_eval,
            frames,
            resumed_from: self.frames0,
            seconds: self.start.clock.seconds(),
        })
    }

    /// Wait (at most `final_eval_timeout_s`) for the eval actor's results on the last weights, one
    /// per target, saying so every 10 s while no eval actor is up (a restarted one evaluates the
    /// last weights too); an error if they do not all come.
    fn final_evaluations(&mut self, shutdown: &Shutdown) -> Result<()> {
        let frames = self.intake.frames();
        let timeout = Duration::from_secs(self.resolved.config.distributed.final_eval_timeout_s);
        let t0 = Instant::now();
        let mut got: Vec<String> = Vec::new();
        let mut said = t0;
        while got.len() < self.start.targets.len() && !shutdown.is_triggered() {
            if t0.elapsed() >= timeout {
                return Err(LearnerError::FinalEvaluation {
                    got: got.len(),
                    wanted: self.start.targets.len(),
                    waited_s: timeout.as_secs(),
                });
            }
            self.membership();
            if !self.eval_alive.values().any(|a| *a) && said.elapsed() >= Duration::from_secs(10) {
                tracing::warn!(
                    waited_s = t0.elapsed().as_secs(),
                    "no eval actor is up: waiting for one to run the final evaluation (start `orla actor --eval`)"
                );
                said = Instant::now();
            }
            let Some(r) = self.links.evals.recv_timeout(Duration::from_millis(50)) else {
                continue;
            };
            if let Some(rec) = self.record_eval(&r)? {
                if r.msg.frames_seen == frames && !got.contains(&rec.env) {
                    got.push(rec.env.clone());
                }
            }
        }
        Ok(())
    }
}

/// How often a learner with no actor up says so.
const NO_ACTOR_WARNING: Duration = Duration::from_secs(5);

/// How long a starting learner listens for another learner's token on its run id.
const CLAIM_TIMEOUT: Duration = Duration::from_secs(1);

/// Claim `run` for a new learner incarnation: refused while another learner's token is up on it;
/// else the incarnation, the wall clock in milliseconds, or `after + 1` if that is larger (a
/// resumed learner's clock set back still gives a larger one than its checkpoint's).
fn claim_run(session: &Session, run: &RunId, after: u64) -> Result<u64> {
    let live = wire::live_tokens(session, &run.learner_alive_all(), CLAIM_TIMEOUT)?;
    if let Some(incarnation) = live.iter().find_map(|k| run.parse_learner_alive(k)) {
        return Err(LearnerError::RunTaken {
            run: run.to_string(),
            incarnation,
        });
    }
    let now_ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64);
    Ok(now_ms.max(after + 1))
}

/// When the learner checkpoints: at every `train.checkpoint_every` frames, and also once
/// `train.checkpoint_every_s` seconds (if not 0) have passed since the last checkpoint, provided
/// the run moved on (frames or updates) since: an idle learner does not rewrite the same one.
#[derive(Debug, Clone)]
struct CheckpointClock {
    frames: Cadence,
    every: Option<Duration>,
    last_at: Instant,
    /// `(frames, updates)` of the last checkpoint (or of the start).
    last: (u64, u64),
}

impl CheckpointClock {
    /// For a run at `frames` and `updates` at `now`.
    fn new(train: &TrainLoopConfig, frames: u64, updates: u64, now: Instant) -> Self {
        let every = Some(train.checkpoint_every_s)
            .filter(|s| *s > 0.0)
            .and_then(|s| Duration::try_from_secs_f64(s).ok());
        Self {
            frames: Cadence::new(train.checkpoint_every, frames),
            every,
            last_at: now,
            last: (frames, updates),
        }
    }

    /// Whether a checkpoint is due at `frames` and `updates`, at `now` (the frame cadence moves on
    /// when it fires).
    fn due(&mut self, frames: u64, updates: u64, now: Instant) -> bool {
        let by_frames = self.frames.due(frames);
        let by_time = self
            .every
            .is_some_and(|every| now.saturating_duration_since(self.last_at) >= every)
            && (frames, updates) != self.last;
        by_frames || by_time
    }

    /// A checkpoint was written at `frames` and `updates`, at `now`.
    fn written(&mut self, frames: u64, updates: u64, now: Instant) {
        self.last_at = now;
        self.last = (frames, updates);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn train(checkpoint_every: u64, checkpoint_every_s: f64) -> TrainLoopConfig {
        TrainLoopConfig {
            checkpoint_every,
            checkpoint_every_s,
            ..TrainLoopConfig::default()
        }
    }

    #[test]
    fn checkpoints_come_by_frames_and_by_wall_clock_when_the_run_moved_on() {
        let t0 = Instant::now();
        let s = Duration::from_secs;
        // Off: only the frame interval.
        let mut c = CheckpointClock::new(&train(1000, 0.0), 0, 0, t0);
        assert!(!c.due(999, 10, t0 + s(3600)));
        assert!(c.due(1000, 10, t0 + s(3600)));
        // Every 60 s, from a resumed run at 500 frames and 40 updates.
        let mut c = CheckpointClock::new(&train(1000, 60.0), 500, 40, t0);
        assert!(!c.due(600, 41, t0 + s(59)), "not yet");
        assert!(!c.due(500, 40, t0 + s(61)), "nothing new since the start");
        assert!(c.due(500, 41, t0 + s(61)), "an update since");
        c.written(500, 41, t0 + s(61));
        assert!(!c.due(900, 60, t0 + s(100)), "60 s after the last, not after the start");
        assert!(c.due(1000, 60, t0 + s(100)), "the frame interval still holds");
        c.written(1000, 60, t0 + s(100));
        assert!(!c.due(1100, 61, t0 + s(159)));
        assert!(c.due(1100, 61, t0 + s(160)));
    }
}
