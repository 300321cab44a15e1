//! The learner role of the distributed runtime: replay fed from the network, updates at the
//! replay ratio, weights published back.
//!
//! One loop on one thread, each pass:
//!
//! 1. **Ingest.** Experience chunks arrive on `orla/<run>/experience/**` (decoded and validated on
//!    Zenoh's thread, see `orla_transport::wire`). A chunk must name a training instance of this
//!    run by index *and* spec; each actor's stream keeps its own n-step accumulator and frame
//!    decoder, and a gap in its sequence numbers (a lost chunk, a restarted actor) starts the
//!    accumulator afresh rather than joining steps that did not follow each other.
//! 2. **Membership.** Liveliness tokens `orla/<run>/alive/<role>/<id>` say who is up; an instance
//!    is *alive* while one of the actors that fed it is. Updates take the alive instances
//!    round-robin, so a dead instance's stale buffer stops being replayed, and training goes on
//!    with the others.
//! 3. **Update** while fewer updates have been done than the frames ingested pay for (the serial
//!    schedule: one per `train_every` frames after `learning_starts`). Every `weights_every`
//!    updates the online weights are published (versions only increase) and kept for the
//!    `weights/latest` queryable, so a late or restarted actor starts at once.
//! 4. **Credit** (backpressure). `orla/<run>/credit` tells actors how many frames the run may have
//!    produced: what the updates done so far pay for, plus `ahead_frames`. Actors that reach it
//!    wait, so the replay ratio holds whatever the number of actors.
//! 5. **Evaluations** from the eval actor are written to `eval.jsonl` with the same normalised
//!    score as serial mode; metrics go to `metrics.jsonl` and, as JSON, to
//!    `orla/<run>/metrics/learner/0`.
//!
//! ε falls by `eps_decay` per episode of the whole run (the learner counts them from the chunks and
//! sends ε with the weights), as in serial mode.

use std::collections::{HashMap, HashSet, VecDeque};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use orla_envs::EnvSpec;
use orla_proto::{Credit, EvalResult, ExperienceChunk, RunId, Weights};
use orla_transport::wire::{self, LatestBytes, Membership};
use orla_transport::{Counters, Shutdown, TypedPublisher};
use rand::SeedableRng;
use zenoh::Session;

use crate::config::{Algo, Method, Resolved};
use crate::dqn::{Dqn, UpdateStats};
use crate::error::{LearnerError, Result};
use crate::eval::{ends, Ends, EvalRecord};
use crate::net::NetSpec;
use crate::replay::{InstanceReplays, NStep, Transition};
use crate::rundir::{find_checkpoint, read_meta, CheckpointMeta, RunDir};
use crate::serial::{net_spec, progress, Progress, RunSummary};
use crate::wire::ObsDecoder;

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

/// One actor's stream of chunks.
struct Stream {
    instance: usize,
    next_seq: u64,
    nstep: NStep,
    decoder: ObsDecoder,
    ingested: u64,
    /// The actor's own count of frames sent, as of its newest chunk: what the credit acknowledges,
    /// so that chunks lost in transit (a transport closed under load) do not hold the actor's
    /// outstanding frames up forever.
    acked: u64,
    alive: bool,
}

/// The learner's ingest path: checks chunks, keeps each actor's stream, fills the replay buffers.
/// Public so that `orla bench transport` measures exactly what the learner runs.
pub struct Intake {
    spec: NetSpec,
    train_names: Vec<String>,
    learn: bool,
    n_step: usize,
    gamma: f64,
    replays: InstanceReplays,
    streams: HashMap<u32, Stream>,
    recent: Vec<VecDeque<f64>>,
    ready: Vec<Transition>,
    frames: u64,
    episodes: u64,
    rejected: u64,
    lost_chunks: u64,
    interval: Interval,
}

impl Intake {
    /// Ingest for a network `spec` training on `train_names` (the run's `env.train`, in order);
    /// `learn` false (the random method) counts frames but keeps no transitions.
    pub fn new(spec: NetSpec, train_names: Vec<String>, learn: bool, dqn: &crate::config::DqnConfig) -> Self {
        let n = train_names.len();
        Self {
            spec,
            train_names,
            learn,
            n_step: dqn.n_step,
            gamma: dqn.gamma,
            replays: InstanceReplays::new(n, dqn.buffer_size),
            streams: HashMap::new(),
            recent: vec![VecDeque::new(); n],
            ready: Vec::new(),
            frames: 0,
            episodes: 0,
            rejected: 0,
            lost_chunks: 0,
            interval: Interval::default(),
        }
    }

    /// Frames ingested.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The replay buffers.
    pub fn replays(&self) -> &InstanceReplays {
        &self.replays
    }

    /// Whether instance `i` has an actor that is up.
    fn alive(&self, i: usize) -> bool {
        self.streams.values().any(|s| s.alive && s.instance == i)
    }

    /// Check one chunk, then feed its transitions through the actor's n-step accumulator into its
    /// instance's buffer. `version` is the newest weights version (for the policy lag).
    pub fn ingest(&mut self, chunk: ExperienceChunk, version: u64) {
        let i = chunk.instance as usize;
        if self.train_names.get(i) != Some(&chunk.env_spec) {
            self.rejected += 1;
            tracing::warn!(actor = chunk.actor_id, instance = chunk.instance, spec = %chunk.env_spec,
                "chunk for an instance this run does not train: dropped");
            return;
        }
        let (n_step, gamma) = (self.n_step, self.gamma);
        let s = self
            .streams
            .entry(chunk.actor_id)
            .or_insert_with(|| Stream::new(i, n_step, gamma));
        if (chunk.seq == 0 && s.next_seq > 0) || s.instance != i {
            tracing::info!(actor = chunk.actor_id, instance = i, "actor stream restarted");
            *s = Stream::new(i, n_step, gamma);
        } else if chunk.seq < s.next_seq {
            self.rejected += 1;
            return;
        } else if chunk.seq > s.next_seq {
            self.lost_chunks += chunk.seq - s.next_seq;
            s.nstep = NStep::new(self.n_step, self.gamma);
        }
        s.next_seq = chunk.seq + 1;
        s.alive = true;
        let n = chunk.transitions.len() as u64;
        for t in &chunk.transitions {
            let decoded = s
                .decoder
                .decode(&t.obs, &self.spec)
                .and_then(|o| Ok((o, s.decoder.decode(&t.next_obs, &self.spec)?)));
            let (obs, next_obs) = match decoded {
                Ok(p) if usize::from(t.action) < self.spec.num_actions => p,
                other => {
                    self.rejected += 1;
                    tracing::warn!(actor = chunk.actor_id, error = ?other.err(), action = t.action,
                        "transition the network cannot read: rest of the chunk dropped");
                    s.nstep = NStep::new(self.n_step, self.gamma);
                    break;
                }
            };
            if self.learn {
                s.nstep.push(
                    (obs, usize::from(t.action), t.reward),
                    &next_obs,
                    t.terminated,
                    t.truncated,
                    &mut self.ready,
                );
                for tr in self.ready.drain(..) {
                    self.replays.push(i, tr);
                }
            }
        }
        s.ingested += n;
        s.acked = s.acked.max(chunk.frames).max(s.ingested);
        self.frames += n;
        self.episodes += chunk.episode_returns.len() as u64;
        for r in &chunk.episode_returns {
            let q = &mut self.recent[i];
            q.push_back(f64::from(*r));
            if q.len() > 10 {
                q.pop_front();
            }
        }
        self.interval.transitions += n;
        self.interval.chunks += 1;
        self.interval.lag_sum += version.saturating_sub(chunk.weights_version);
    }
}

impl Stream {
    fn new(instance: usize, n_step: usize, gamma: f64) -> Self {
        Self {
            instance,
            next_seq: 0,
            nstep: NStep::new(n_step, gamma),
            decoder: ObsDecoder::new(),
            ingested: 0,
            acked: 0,
            alive: true,
        }
    }
}

/// Counts over one logging interval.
#[derive(Default)]
struct Interval {
    transitions: u64,
    updates: u64,
    lag_sum: u64,
    chunks: u64,
}

struct Eval {
    spec: EnvSpec,
    split: &'static str,
    ends: Ends,
}

/// Train as `settings` say, over `session`, until the frame budget is spent or `shutdown` is set.
/// `observer` is told the progress after every metrics line and evaluation.
pub fn run(
    settings: &LearnerSettings,
    session: &Session,
    shutdown: &Shutdown,
    observer: &mut dyn FnMut(&Progress),
) -> Result<RunSummary> {
    let resolved = &settings.resolved;
    let cfg = &resolved.config;
    if cfg.method.algo == Algo::Ppo {
        return Err(LearnerError::Unsupported(
            "the distributed runtime trains DQN; run PPO configs with `orla train --serial`".into(),
        ));
    }
    let started = Instant::now();
    let run = settings.run_id.clone();
    let mut dir = match (&settings.run_dir, settings.resume) {
        (Some(p), true) => {
            if !p.join("config.toml").is_file() {
                return Err(LearnerError::Checkpoint {
                    path: p.clone(),
                    reason: "--resume needs a run directory (no config.toml here)".into(),
                });
            }
            RunDir::open(p.clone())?
        }
        (None, true) => return Err(LearnerError::Unsupported("--resume needs the run directory".into())),
        (Some(p), false) => {
            if p.join("config.toml").exists() {
                return Err(LearnerError::Checkpoint {
                    path: p.clone(),
                    reason: "already holds a run; pass --resume to continue it, or another directory".into(),
                });
            }
            std::fs::create_dir_all(p).map_err(crate::error::io_err(p))?;
            RunDir::open(p.clone())?
        }
        (None, false) => RunDir::create(&cfg.run.out_dir, &cfg.run.name)?,
    };
    if !settings.resume {
        dir.write("config.toml", cfg.to_toml().as_bytes())?;
    }

    let train_names: Vec<String> = resolved.train.iter().map(ToString::to_string).collect();
    let first = orla_envs::make(&resolved.train[0])?;
    let spec: NetSpec = net_spec(resolved, first.as_ref())?;
    let evals: Vec<Eval> = resolved
        .train
        .iter()
        .map(|s| (s, "train"))
        .chain(resolved.test.iter().map(|s| (s, "test")))
        .map(|(s, split)| {
            Ok(Eval {
                spec: s.clone(),
                split,
                ends: ends(s, cfg.train.baseline_episodes.max(1))?,
            })
        })
        .collect::<Result<_>>()?;
    if !settings.resume {
        let baselines: serde_json::Map<String, serde_json::Value> = evals
            .iter()
            .map(|e| (e.spec.to_string(), serde_json::json!(e.ends)))
            .collect();
        dir.write(
            "baselines.json",
            serde_json::to_string_pretty(&baselines).unwrap_or_default().as_bytes(),
        )?;
    }

    let learn = cfg.method.kind != Method::Random;
    let mut dqn = Dqn::new(spec, cfg.dqn.clone(), cfg.run.seed)?;
    let (mut frames, mut episodes, mut version) = (0u64, 0u64, 0u64);
    if settings.resume {
        let ckpt = find_checkpoint(dir.path())?;
        let meta = read_meta(&ckpt)?;
        dqn.restore(&ckpt, &meta)?;
        (frames, episodes, version) = (meta.frames, meta.episodes, meta.weights_version);
        tracing::info!(checkpoint = %ckpt.display(), frames, updates = meta.updates, version, "resumed");
    }
    // The update schedule counts from where this process started, so a resumed run refills its
    // (unsaved) replay buffers for `learning_starts` frames before updating again.
    let (frames0, updates0) = (frames, dqn.updates());
    let d = &cfg.dqn;
    let due = |frames: u64| -> u64 {
        let f = frames - frames0;
        if !learn || f < d.learning_starts.max(1) {
            0
        } else {
            updates0 + f / d.train_every - d.learning_starts.saturating_sub(1) / d.train_every
        }
    };
    let epsilon = |episodes: u64| (d.eps_start - d.eps_decay * episodes as f64).max(d.eps_min);

    // Zenoh.
    let counters = Counters::new();
    let x = &cfg.distributed;
    let experience = wire::subscribe::<ExperienceChunk>(session, &run.experience_all(), x.queue, counters.clone())?;
    let eval_inbox = wire::subscribe::<EvalResult>(session, &run.eval_all(), 1024, counters.clone())?;
    let (members, _members_sub) = wire::watch_members(session, &run.alive_all())?;
    let weights_pub = TypedPublisher::<Weights>::new(session, &run.weights())?;
    let credit_pub = TypedPublisher::<Credit>::new(session, &run.credit())?;
    let latest: LatestBytes = Arc::new(Mutex::new(None));
    let _queryable = wire::serve_latest(session, &run.weights_latest(), latest.clone())?;
    let _token = wire::declare_token(session, &run.alive(orla_proto::Role::Learner, 0))?;
    let metrics_key = run.metrics(orla_proto::Role::Learner, 0);

    let publish_weights = |dqn: &Dqn, version: &mut u64, frames: u64, episodes: u64, last: bool| -> Result<()> {
        *version += 1;
        let w = Weights {
            version: *version,
            model: spec.model_name().to_string(),
            frames,
            episodes,
            epsilon: if learn { epsilon(episodes) as f32 } else { 1.0 },
            last,
            safetensors: dqn.online().to_bytes()?,
        };
        let bytes = orla_proto::encode(&w).map_err(orla_transport::TransportError::from)?;
        *latest.lock().unwrap_or_else(|e| e.into_inner()) = Some(Arc::new(bytes.clone()));
        weights_pub.put_encoded(bytes)?;
        Ok(())
    };
    publish_weights(&dqn, &mut version, frames, episodes, false)?;
    tracing::info!(run = %run, dir = %dir.path().display(), instances = train_names.len(), "learner up");

    let mut rng = rand::rngs::SmallRng::seed_from_u64(cfg.run.seed ^ 0x00c0_ffee);
    let mut intake = Intake::new(spec, train_names.clone(), learn, d);
    (intake.frames, intake.episodes) = (frames, episodes);
    let mut eval_alive: HashMap<u32, bool> = HashMap::new();
    let mut actor_tokens: HashSet<u32> = HashSet::new();
    let mut last_stats: Option<UpdateStats> = None;
    let mut last_eval: Vec<EvalRecord> = Vec::new();
    let mut interval_clock = Instant::now();
    let mut next_log = (frames / cfg.train.log_every + 1) * cfg.train.log_every;
    let mut next_ckpt = (frames / cfg.train.checkpoint_every + 1) * cfg.train.checkpoint_every;
    let mut credit_seq = 0u64;
    let mut last_credit = (Instant::now(), u64::MAX);
    let total = cfg.train.frames;
    let mut interrupted = false;

    let checkpoint = |dqn: &Dqn, dir: &RunDir, intake: &Intake, version: u64| -> Result<()> {
        let meta = CheckpointMeta {
            net: spec,
            method: format!("{:?}", cfg.method.kind).to_lowercase(),
            domain: resolved.domain.name().to_string(),
            frames: intake.frames,
            episodes: intake.episodes,
            updates: dqn.updates(),
            epsilon: epsilon(intake.episodes),
            weights_version: version,
        };
        dqn.write_checkpoint(dir.path(), &meta)?;
        Ok(())
    };
    loop {
        if shutdown.is_triggered() {
            interrupted = true;
            break;
        }
        let mut worked = false;
        for _ in 0..256 {
            let Some(r) = experience.try_recv() else { break };
            intake.ingest(r.msg, version);
            worked = true;
        }
        while let Ok(m) = members.try_recv() {
            note_member(&run, &m, &mut intake, &mut eval_alive, &mut actor_tokens);
        }
        // The updates the ingested frames pay for, a few at a time so that ingest keeps up.
        let mut done_now = 0;
        while dqn.updates() < due(intake.frames) && done_now < 8 {
            let alive: Vec<bool> = (0..train_names.len()).map(|i| intake.alive(i)).collect();
            let Some(i) = intake.replays.next_instance(d.batch_size, |i| alive[i]) else {
                break;
            };
            let batch = intake.replays.buffer(i).sample(d.batch_size, &mut rng);
            last_stats = Some(dqn.update(&batch)?);
            done_now += 1;
            intake.interval.updates += 1;
            if dqn.updates() % x.weights_every == 0 {
                publish_weights(&dqn, &mut version, intake.frames, intake.episodes, false)?;
            }
        }
        worked |= done_now > 0;

        // Credit: the frames the updates done so far pay for, plus the slack.
        let allowed = if learn {
            let paid = dqn.updates() - updates0 + 1;
            (frames0 + d.learning_starts + paid * d.train_every + x.ahead_frames).min(total)
        } else {
            total
        };
        if allowed != last_credit.1 || last_credit.0.elapsed() > Duration::from_millis(20) {
            credit_seq += 1;
            credit_pub.put(&Credit {
                seq: credit_seq,
                frames_allowed: allowed,
                frames_ingested: intake.frames,
                actors: actor_tokens
                    .len()
                    .max(intake.streams.values().filter(|s| s.alive).count()) as u32,
                per_actor: intake
                    .streams
                    .iter()
                    .filter(|(_, s)| s.alive)
                    .map(|(id, s)| (*id, s.acked))
                    .take(orla_proto::MAX_ACTORS)
                    .collect(),
                done: false,
            })?;
            last_credit = (Instant::now(), allowed);
        }

        while let Some(r) = eval_inbox.try_recv() {
            match eval_record(&evals, &r.msg) {
                Some(rec) => {
                    dir.eval(&rec)?;
                    last_eval.retain(|e| e.env != rec.env);
                    last_eval.push(rec);
                    let eps = epsilon(intake.episodes);
                    observer(&progress(
                        intake.frames,
                        total,
                        eps,
                        &train_names,
                        &intake.recent,
                        &last_eval,
                    ));
                }
                None => intake.rejected += 1,
            }
        }

        if intake.frames >= next_log {
            next_log = (intake.frames / cfg.train.log_every + 1) * cfg.train.log_every;
            let secs = interval_clock.elapsed().as_secs_f64().max(1e-9);
            let line = metrics_line(
                &intake,
                &dqn,
                version,
                epsilon(intake.episodes),
                secs,
                last_stats,
                &counters,
                &eval_alive,
            );
            if let Some(g) = counters.take_last_garbage() {
                tracing::warn!(garbage = counters.garbage(), last = %g, "undecodable messages dropped");
            }
            dir.metrics(&line)?;
            if let Err(e) = wire::put_json(session, &metrics_key, &line) {
                tracing::warn!(error = %e, "metrics not published");
            }
            intake.interval = Interval::default();
            interval_clock = Instant::now();
            let eps = epsilon(intake.episodes);
            observer(&progress(
                intake.frames,
                total,
                eps,
                &train_names,
                &intake.recent,
                &last_eval,
            ));
        }
        if intake.frames >= next_ckpt {
            next_ckpt = (intake.frames / cfg.train.checkpoint_every + 1) * cfg.train.checkpoint_every;
            checkpoint(&dqn, &dir, &intake, version)?;
        }
        if intake.frames >= total {
            let alive: Vec<bool> = (0..train_names.len()).map(|i| intake.alive(i)).collect();
            let stuck = !intake.replays.has_ready(d.batch_size, |i| alive[i]);
            if dqn.updates() >= due(intake.frames) || stuck {
                break;
            }
        }
        if !worked {
            if let Some(r) = experience.recv_timeout(Duration::from_millis(2)) {
                intake.ingest(r.msg, version);
            }
        }
    }

    // The end: a last metrics line, the last weights for the eval actor, actors told to stop, a
    // checkpoint, the last evaluations.
    let frames = intake.frames;
    let secs = interval_clock.elapsed().as_secs_f64().max(1e-9);
    let line = metrics_line(
        &intake,
        &dqn,
        version,
        epsilon(intake.episodes),
        secs,
        last_stats,
        &counters,
        &eval_alive,
    );
    dir.metrics(&line)?;
    let _ = wire::put_json(session, &metrics_key, &line);
    publish_weights(&dqn, &mut version, frames, intake.episodes, !interrupted)?;
    credit_pub.put(&Credit {
        seq: credit_seq + 1,
        frames_allowed: frames,
        frames_ingested: frames,
        actors: 0,
        per_actor: Vec::new(),
        done: true,
    })?;
    checkpoint(&dqn, &dir, &intake, version)?;
    if !interrupted {
        let deadline = Instant::now() + Duration::from_secs(x.final_eval_timeout_s);
        let mut got: Vec<String> = Vec::new();
        let mut no_eval_since: Option<Instant> = None;
        while got.len() < evals.len() && Instant::now() < deadline && !shutdown.is_triggered() {
            while let Ok(m) = members.try_recv() {
                note_member(&run, &m, &mut intake, &mut eval_alive, &mut actor_tokens);
            }
            // Without an eval actor for 5 s there is nobody to wait for.
            if eval_alive.values().any(|a| *a) {
                no_eval_since = None;
            } else if no_eval_since.get_or_insert_with(Instant::now).elapsed() > Duration::from_secs(5) {
                tracing::warn!("no eval actor is up: the run ends without a final evaluation");
                break;
            }
            let Some(r) = eval_inbox.recv_timeout(Duration::from_millis(50)) else {
                continue;
            };
            if let Some(rec) = eval_record(&evals, &r.msg) {
                dir.eval(&rec)?;
                if r.msg.frames_seen == frames && !got.contains(&rec.env) {
                    got.push(rec.env.clone());
                }
                last_eval.retain(|e| e.env != rec.env);
                last_eval.push(rec);
            }
        }
    }
    let eps = epsilon(intake.episodes);
    observer(&progress(frames, total, eps, &train_names, &intake.recent, &last_eval));
    tracing::info!(frames, updates = dqn.updates(), version, interrupted, "learner done");
    let final_eval: Vec<EvalRecord> = last_eval.iter().filter(|e| e.frames == frames).cloned().collect();
    Ok(RunSummary {
        dir: dir.path().to_path_buf(),
        final_eval,
        frames,
        resumed_from: frames0,
        seconds: started.elapsed().as_secs_f64(),
    })
}

/// Record a join or leave of a liveliness token.
fn note_member(
    run: &RunId,
    m: &Membership,
    intake: &mut Intake,
    eval_alive: &mut HashMap<u32, bool>,
    actor_tokens: &mut HashSet<u32>,
) {
    let (key, joined) = match m {
        Membership::Joined(k) => (k, true),
        Membership::Left(k) => (k, false),
    };
    let verb = if joined { "joined" } else { "left" };
    match run.parse_alive(key) {
        Some((orla_proto::Role::Actor, id)) => {
            if let Some(s) = intake.streams.get_mut(&id) {
                s.alive = joined;
            }
            if joined {
                actor_tokens.insert(id);
            } else {
                actor_tokens.remove(&id);
            }
            tracing::info!(actor = id, "actor {verb}");
        }
        Some((orla_proto::Role::EvalActor, id)) => {
            eval_alive.insert(id, joined);
            tracing::info!(eval_actor = id, "eval actor {verb}");
        }
        _ => {}
    }
}

/// One line of metrics.jsonl (also published on `orla/<run>/metrics/learner/0`).
#[allow(clippy::too_many_arguments)]
fn metrics_line(
    intake: &Intake,
    dqn: &Dqn,
    version: u64,
    eps: f64,
    secs: f64,
    last_stats: Option<UpdateStats>,
    counters: &Counters,
    eval_alive: &HashMap<u32, bool>,
) -> serde_json::Value {
    let iv = &intake.interval;
    let mut line = serde_json::json!({
        "frames": intake.frames, "episodes": intake.episodes, "updates": dqn.updates(),
        "weights/version": version,
        "charts/epsilon": eps,
        "charts/fps": iv.transitions as f64 / secs,
        "charts/updates_per_s": iv.updates as f64 / secs,
        "charts/policy_lag": iv.lag_sum as f64 / iv.chunks.max(1) as f64,
        "members/actors": intake.streams.values().filter(|s| s.alive).count(),
        "members/eval": eval_alive.values().filter(|a| **a).count(),
        "net/garbage": counters.garbage(),
        "net/overflow": counters.overflow(),
        "net/rejected": intake.rejected,
        "net/lost_chunks": intake.lost_chunks,
    });
    for (i, name) in intake.train_names.iter().enumerate() {
        let b = intake.replays.buffer(i);
        line[format!("buffer/fill/{name}")] = (b.len() as f64 / b.capacity() as f64).into();
        line[format!("buffer/len/{name}")] = b.len().into();
        let r = &intake.recent[i];
        if !r.is_empty() {
            line[format!("charts/return/{name}")] = (r.iter().sum::<f64>() / r.len() as f64).into();
        }
    }
    if let Some(s) = last_stats {
        line["losses/td"] = s.loss.into();
        line["charts/mean_q"] = s.mean_q.into();
        line["charts/grad_norm"] = s.grad_norm.into();
    }
    line
}

/// The eval.jsonl record of an eval actor's result, if it is for one of this run's instances.
fn eval_record(evals: &[Eval], r: &EvalResult) -> Option<EvalRecord> {
    let e = evals.iter().find(|e| e.spec.to_string() == r.env_spec)?;
    let returns: Vec<f64> = r.returns.iter().map(|v| f64::from(*v)).collect();
    Some(EvalRecord::new(r.frames_seen, &e.spec, e.split, &returns, e.ends))
}
