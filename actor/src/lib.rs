//! # orla-actor: the acting roles of the distributed runtime
//!
//! - A **training actor** steps one training instance of the run. It builds the state with the
//!   method's source (the same `orla_learner::state` sources as serial mode), acts ε-greedily with
//!   its local copy of the learner's newest weights (ε comes with them), and publishes experience
//!   chunks stamped with the weights version that chose the actions, on
//!   `orla/<run>/experience/<instance>/<actor>`. It sends a chunk only while the learner's credit
//!   allows (see `orla_learner::distributed`), so it waits rather than floods.
//! - An **eval actor** runs every train and test instance greedily, on the evaluation seeds of
//!   serial mode, each time the learner publishes weights past the next `train.eval_every`
//!   frames and for the run's last weights, and publishes one result per instance tagged with
//!   the frames the learner had seen.
//!
//! Both start from the `weights/latest` queryable, so a late or restarted actor acts with the
//! newest weights at once, and both hold a liveliness token `orla/<run>/alive/<role>/<id>`.

use std::time::{Duration, Instant};

use orla_envs::{Env, EnvSpec};
use orla_learner::config::{Method, Resolved};
use orla_learner::eval::{episode_returns, EVAL_SEED_BASE};
use orla_learner::net::{NetSpec, QNetwork};
use orla_learner::serial::{net_spec, source_with, ExtractorHandle};
use orla_learner::state::{Obs, StateSource};
use orla_learner::wire::to_proto;
use orla_learner::LearnerError;
use orla_proto::{Credit, EvalResult, ExperienceChunk, Role, RunId, Transition, Weights};
use orla_transport::wire::{self, Latest};
use orla_transport::{Counters, Shutdown, TransportError, TypedPublisher};
use rand::{Rng, SeedableRng};
use zenoh::Session;

/// Why an actor stopped.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// Building the environment, state source or network, or acting, failed.
    #[error(transparent)]
    Learner(#[from] LearnerError),
    /// Zenoh failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The run's extractor service refused this actor's frames (method `orla`).
    #[error("extractor service: {0}")]
    Extractor(#[from] orla_extractor::ExtractorError),
    /// The instance index is not one of the run's training instances.
    #[error("--instance {index}: the run trains {count} instances (0..{count})")]
    NoSuchInstance {
        /// The index asked for.
        index: usize,
        /// How many the config has.
        count: usize,
    },
}

/// Which acting role.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActorRole {
    /// Step training instance `instance` (an index into the config's `env.train`).
    Train {
        /// The instance.
        instance: usize,
    },
    /// Evaluate the run's train and test instances.
    Eval,
}

/// What an actor is asked to do.
#[derive(Debug, Clone)]
pub struct ActorSettings {
    /// The run's configuration (the same file as the learner's).
    pub resolved: Resolved,
    /// The run's key chunk.
    pub run_id: RunId,
    /// This actor's id (unique among the run's actors of its role).
    pub id: u32,
    /// Training or evaluation.
    pub role: ActorRole,
}

/// What a finished actor did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActorSummary {
    /// Environment frames stepped.
    pub frames: u64,
    /// Chunks (training) or eval results (eval) published.
    pub published: u64,
    /// Weights versions applied.
    pub weights_applied: u64,
    /// The version of the first weights applied.
    pub first_version: u64,
    /// Undecodable messages dropped.
    pub garbage: u64,
}

/// Act as `settings` say over `session` until the run ends or `shutdown` is set.
pub fn run(settings: &ActorSettings, session: &Session, shutdown: &Shutdown) -> Result<ActorSummary, ActorError> {
    match settings.role {
        ActorRole::Train { instance } => train(settings, instance, session, shutdown),
        ActorRole::Eval => evaluate(settings, session, shutdown),
    }
}

/// The network and the newest weights it has applied.
struct LocalPolicy {
    net: QNetwork,
    spec: NetSpec,
    version: u64,
    epsilon: f64,
    frames: u64,
    last: bool,
    applied: u64,
    first_version: u64,
}

impl LocalPolicy {
    fn new(spec: NetSpec) -> Result<Self, ActorError> {
        Ok(Self {
            net: QNetwork::new(spec, 0, &candle_core::Device::Cpu)?,
            spec,
            version: 0,
            epsilon: 1.0,
            frames: 0,
            last: false,
            applied: 0,
            first_version: 0,
        })
    }

    /// Load the newest weights in `latest` if they are newer than the applied ones. Weights for
    /// another model, or that do not load, are logged and skipped (the network is unchanged).
    fn refresh(&mut self, latest: &Latest<Weights>) -> bool {
        let spec = self.spec;
        let mut changed = false;
        latest.with(|w| {
            let Some(w) = w.filter(|w| w.version > self.version) else {
                return;
            };
            if w.model != spec.model_name() {
                tracing::error!(model = %w.model, expected = spec.model_name(), "weights for another model: ignored");
                self.version = w.version;
                return;
            }
            match self.net.load_bytes(&w.safetensors) {
                Ok(()) => {
                    if self.applied == 0 {
                        self.first_version = w.version;
                    }
                    self.version = w.version;
                    self.epsilon = f64::from(w.epsilon);
                    self.frames = w.frames;
                    self.last = w.last;
                    self.applied += 1;
                    changed = true;
                }
                Err(e) => {
                    tracing::error!(version = w.version, error = %e, "weights do not load: ignored");
                    self.version = w.version;
                }
            }
        });
        changed
    }
}

/// Subscribe to weights and ask the queryable for the newest, waiting until some arrive.
fn weights_source(
    session: &Session,
    run: &RunId,
    counters: &std::sync::Arc<Counters>,
    shutdown: &Shutdown,
) -> Result<Option<Latest<Weights>>, ActorError> {
    let latest = wire::subscribe_latest::<Weights>(session, &run.weights(), counters.clone(), |w| w.version)?;
    let t0 = Instant::now();
    let mut warned = false;
    while latest.with(|w| w.is_none()) {
        if shutdown.is_triggered() {
            return Ok(None);
        }
        if let Some(w) =
            wire::query_latest::<Weights>(session, &run.weights_latest(), Duration::from_secs(1), counters)?
        {
            latest.offer(w, |w| w.version);
            break;
        }
        if !warned && t0.elapsed() > Duration::from_secs(5) {
            tracing::warn!(run = %run, "no learner answers yet: waiting for weights");
            warned = true;
        }
        shutdown.wait_timeout(Duration::from_millis(100));
    }
    Ok(Some(latest))
}

/// Wait until the run's extractor service answers one of `env`'s frames (method `orla`): false if
/// the run stopped first, an error if the service refuses the frames (another frame size).
fn wait_for_extractor(session: &Session, run: &RunId, env: &dyn Env, shutdown: &Shutdown) -> Result<bool, ActorError> {
    use orla_extractor::ExtractorError;
    let mut client = orla_extractor::service::RemoteExtractor::new(session.clone(), run, Duration::from_secs(1));
    let set = orla_extractor::dataset::FrameSet::single(&env.render_new());
    let t0 = Instant::now();
    let mut warned = false;
    while !shutdown.is_triggered() {
        match client.detect(&set) {
            Ok(_) => return Ok(true),
            Err(ExtractorError::NoAnswer { .. }) => {}
            Err(e) => return Err(e.into()),
        }
        if !warned && t0.elapsed() > Duration::from_secs(5) {
            tracing::warn!(run = %run, "no extractor service answers yet: waiting (method `orla` reads `orla extractor serve`)");
            warned = true;
        }
        shutdown.wait_timeout(Duration::from_millis(100));
    }
    Ok(false)
}

/// The seed of episode `k` of actor `id` in a run seeded `seed` (SplitMix64, below the eval seeds).
fn episode_seed(seed: u64, id: u32, k: u64) -> u64 {
    let mut z = seed
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add(u64::from(id).wrapping_mul(0xd1b5_4a32_d192_ed03))
        .wrapping_add(k.wrapping_add(1));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    (z ^ (z >> 31)) % EVAL_SEED_BASE
}

fn train(
    settings: &ActorSettings,
    instance: usize,
    session: &Session,
    shutdown: &Shutdown,
) -> Result<ActorSummary, ActorError> {
    let resolved = &settings.resolved;
    let cfg = &resolved.config;
    let spec: &EnvSpec = resolved.train.get(instance).ok_or(ActorError::NoSuchInstance {
        index: instance,
        count: resolved.train.len(),
    })?;
    let run = &settings.run_id;
    let mut env = orla_envs::make(spec).map_err(LearnerError::from)?;
    let net_spec = net_spec(resolved, env.as_ref())?;
    let extractor = ExtractorHandle::service_for(resolved, session, run);
    let mut source = source_with(&net_spec, env.as_ref(), extractor.as_ref())?;
    let random = cfg.method.kind == Method::Random;
    let chunk_len = cfg.distributed.chunk;

    let counters = Counters::new();
    let _token = wire::declare_token(session, &run.alive(Role::Actor, settings.id))?;
    let credit = wire::subscribe_latest::<Credit>(session, &run.credit(), counters.clone(), |c| c.seq)?;
    let publisher = TypedPublisher::<ExperienceChunk>::new(session, &run.experience(instance as u32, settings.id))?;
    let mut summary = ActorSummary::default();
    let Some(weights) = weights_source(session, run, &counters, shutdown)? else {
        return Ok(summary);
    };
    if extractor.is_some() && !wait_for_extractor(session, run, env.as_ref(), shutdown)? {
        return Ok(summary);
    }
    let mut policy = LocalPolicy::new(net_spec)?;
    policy.refresh(&weights);
    tracing::info!(actor = settings.id, instance, spec = %spec, version = policy.version, "actor up");

    let mut rng = rand::rngs::SmallRng::seed_from_u64(episode_seed(cfg.run.seed, settings.id, u64::MAX));
    let mut episode = 0u64;
    env.reset(episode_seed(cfg.run.seed, settings.id, episode));
    let mut obs = source.reset(env.as_ref());
    let mut obs_wire = to_proto(&obs);
    let mut ep_return = 0.0f32;
    let (mut seq, mut sent) = (0u64, 0u64);
    let mut transitions = Vec::with_capacity(chunk_len);
    let mut returns = Vec::new();
    loop {
        if shutdown.is_triggered() {
            break;
        }
        // Wait for credit: the run may produce frames up to `frames_allowed`; ours not yet
        // ingested count against it.
        let go = credit.with(|c| match c {
            None => None,
            Some(c) if c.done => Some(false),
            Some(c) => {
                let ingested_mine = c.per_actor.iter().find(|(id, _)| *id == settings.id).map_or(0, |p| p.1);
                let outstanding = sent.saturating_sub(ingested_mine);
                let share = c.frames_allowed.saturating_sub(c.frames_ingested) / u64::from(c.actors.max(1));
                (outstanding + chunk_len as u64 <= share.max(chunk_len as u64) && c.frames_ingested < c.frames_allowed)
                    .then_some(true)
            }
        });
        match go {
            Some(false) => break,
            None => {
                shutdown.wait_timeout(Duration::from_millis(1));
                continue;
            }
            Some(true) => {}
        }
        if policy.refresh(&weights) {
            summary.weights_applied = policy.applied;
        }
        let version = policy.version;
        for _ in 0..chunk_len {
            let action = if random || rng.random::<f64>() < policy.epsilon {
                rng.random_range(0..net_spec.num_actions)
            } else {
                policy.net.greedy(&obs)?
            };
            let step = env.step(action).map_err(LearnerError::from)?;
            let next = source.observe(env.as_ref());
            let next_wire = to_proto(&next);
            ep_return += step.reward;
            transitions.push(Transition {
                obs: std::mem::replace(&mut obs_wire, next_wire.clone()),
                action: action as u16,
                reward: step.reward,
                terminated: step.terminated,
                truncated: step.truncated,
                next_obs: next_wire,
            });
            obs = next;
            if step.done() {
                returns.push(ep_return);
                ep_return = 0.0;
                episode += 1;
                env.reset(episode_seed(cfg.run.seed, settings.id, episode));
                obs = source.reset(env.as_ref());
                obs_wire = to_proto(&obs);
            }
        }
        let n = transitions.len() as u64;
        sent += n;
        summary.frames += n;
        publisher.put(&ExperienceChunk {
            actor_id: settings.id,
            instance: instance as u32,
            env_spec: spec.to_string(),
            weights_version: version,
            seq,
            frames: sent,
            transitions: std::mem::take(&mut transitions),
            episode_returns: std::mem::take(&mut returns),
        })?;
        seq += 1;
        summary.published += 1;
    }
    summary.weights_applied = policy.applied;
    summary.first_version = policy.first_version;
    summary.garbage = counters.garbage();
    tracing::info!(
        actor = settings.id,
        frames = summary.frames,
        chunks = summary.published,
        "actor done"
    );
    Ok(summary)
}

struct EvalInstance {
    spec: EnvSpec,
    env: Box<dyn Env>,
    source: Box<dyn StateSource>,
}

fn evaluate(settings: &ActorSettings, session: &Session, shutdown: &Shutdown) -> Result<ActorSummary, ActorError> {
    let resolved = &settings.resolved;
    let cfg = &resolved.config;
    let run = &settings.run_id;
    let first = orla_envs::make(&resolved.train[0]).map_err(LearnerError::from)?;
    let net_spec = net_spec(resolved, first.as_ref())?;
    let extractor = ExtractorHandle::service_for(resolved, session, run);
    let mut instances: Vec<EvalInstance> = resolved
        .train
        .iter()
        .chain(&resolved.test)
        .map(|s| {
            let env = orla_envs::make(s).map_err(LearnerError::from)?;
            let source = source_with(&net_spec, env.as_ref(), extractor.as_ref())?;
            Ok(EvalInstance {
                spec: s.clone(),
                env,
                source,
            })
        })
        .collect::<Result<_, ActorError>>()?;
    let random = cfg.method.kind == Method::Random;
    if extractor.is_some() && !wait_for_extractor(session, run, first.as_ref(), shutdown)? {
        return Ok(ActorSummary::default());
    }

    let counters = Counters::new();
    let _token = wire::declare_token(session, &run.alive(Role::EvalActor, settings.id))?;
    let publisher = TypedPublisher::<EvalResult>::new(session, &run.eval(settings.id))?;
    let mut summary = ActorSummary::default();
    let Some(weights) = weights_source(session, run, &counters, shutdown)? else {
        return Ok(summary);
    };
    let mut policy = LocalPolicy::new(net_spec)?;
    let every = cfg.train.eval_every;
    let mut next_eval = every;
    let mut evaluated_version = 0;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(episode_seed(cfg.run.seed, settings.id, 0));
    tracing::info!(eval_actor = settings.id, instances = instances.len(), "eval actor up");
    while !shutdown.is_triggered() {
        policy.refresh(&weights);
        // Weights past the budget are evaluated only as the run's last (published once at the end).
        let due = policy.version > evaluated_version
            && (policy.last || (policy.frames >= next_eval && policy.frames < cfg.train.frames));
        if !due {
            shutdown.wait_timeout(Duration::from_millis(10));
            continue;
        }
        let (version, frames, last) = (policy.version, policy.frames, policy.last);
        for inst in &mut instances {
            let net = &policy.net;
            let mut act = |o: &Obs| -> orla_learner::Result<usize> {
                if random {
                    Ok(rng.random_range(0..net_spec.num_actions))
                } else {
                    net.greedy(o)
                }
            };
            let returns = episode_returns(
                inst.env.as_mut(),
                inst.source.as_mut(),
                &mut act,
                cfg.train.eval_episodes,
                EVAL_SEED_BASE,
            )?;
            publisher.put(&EvalResult {
                env_spec: inst.spec.to_string(),
                frames_seen: frames,
                weights_version: version,
                returns: returns.iter().map(|r| *r as f32).collect(),
            })?;
            summary.published += 1;
            if shutdown.is_triggered() {
                break;
            }
        }
        evaluated_version = version;
        next_eval = (frames / every + 1) * every;
        if last {
            break;
        }
    }
    summary.weights_applied = policy.applied;
    summary.first_version = policy.first_version;
    summary.garbage = counters.garbage();
    Ok(summary)
}
