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
use orla_learner::setup::{instance, net_spec, source_with, ExtractorHandle};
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

/// What the credit says an actor may do now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Go {
    /// Play and send one more chunk.
    Send,
    /// Wait for more credit (none yet, or this actor's share is used up).
    Wait,
    /// The learner is done: stop.
    Stop,
}

/// Whether actor `id`, having sent `sent` frames, may send another chunk of `chunk` frames under
/// `credit`: its frames not yet ingested plus the chunk must fit its share of what the run may
/// still produce (at least one chunk), and the run must not have reached its allowance.
fn credit_decision(credit: Option<&Credit>, id: u32, sent: u64, chunk: u64) -> Go {
    let Some(c) = credit else { return Go::Wait };
    if c.done {
        return Go::Stop;
    }
    let ingested_mine = c.per_actor.iter().find(|(a, _)| *a == id).map_or(0, |p| p.1);
    let outstanding = sent.saturating_sub(ingested_mine);
    let share = c.frames_allowed.saturating_sub(c.frames_ingested) / u64::from(c.actors.max(1));
    if outstanding + chunk <= share.max(chunk) && c.frames_ingested < c.frames_allowed {
        Go::Send
    } else {
        Go::Wait
    }
}

/// A training actor's environment, state source and running episode.
struct Stepper {
    env: Box<dyn Env>,
    source: Box<dyn StateSource>,
    rng: rand::rngs::SmallRng,
    seed: u64,
    id: u32,
    episode: u64,
    obs: Obs,
    obs_wire: orla_proto::Observation,
    ep_return: f32,
}

impl Stepper {
    fn new(mut env: Box<dyn Env>, mut source: Box<dyn StateSource>, seed: u64, id: u32) -> Self {
        env.reset(episode_seed(seed, id, 0));
        let obs = source.reset(env.as_ref());
        Self {
            obs_wire: to_proto(&obs),
            obs,
            rng: rand::rngs::SmallRng::seed_from_u64(episode_seed(seed, id, u64::MAX)),
            env,
            source,
            seed,
            id,
            episode: 0,
            ep_return: 0.0,
        }
    }

    /// Play `n` steps ε-greedily with `policy` (uniformly at random for method `random`): the
    /// transitions, and the returns of the episodes that ended.
    fn play(
        &mut self,
        n: usize,
        policy: &LocalPolicy,
        random: bool,
    ) -> Result<(Vec<Transition>, Vec<f32>), ActorError> {
        let mut transitions = Vec::with_capacity(n);
        let mut returns = Vec::new();
        for _ in 0..n {
            let action = if random || self.rng.random::<f64>() < policy.epsilon {
                self.rng.random_range(0..policy.spec.num_actions)
            } else {
                policy.net.greedy(&self.obs)?
            };
            let step = self.env.step(action).map_err(LearnerError::from)?;
            let next = self.source.observe(self.env.as_ref());
            let next_wire = to_proto(&next);
            self.ep_return += step.reward;
            transitions.push(Transition {
                obs: std::mem::replace(&mut self.obs_wire, next_wire.clone()),
                action: action as u16,
                reward: step.reward,
                terminated: step.terminated,
                truncated: step.truncated,
                next_obs: next_wire,
            });
            self.obs = next;
            if step.done() {
                returns.push(std::mem::take(&mut self.ep_return));
                self.episode += 1;
                self.env.reset(episode_seed(self.seed, self.id, self.episode));
                self.obs = self.source.reset(self.env.as_ref());
                self.obs_wire = to_proto(&self.obs);
            }
        }
        Ok((transitions, returns))
    }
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
    let env = orla_envs::make(spec).map_err(LearnerError::from)?;
    let net_spec = net_spec(resolved, env.as_ref())?;
    let extractor = ExtractorHandle::service_for(resolved, session, run);
    let source = source_with(&net_spec, env.as_ref(), extractor.as_ref())?;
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

    let mut stepper = Stepper::new(env, source, cfg.run.seed, settings.id);
    let (mut seq, mut sent) = (0u64, 0u64);
    while !shutdown.is_triggered() {
        // The run may produce frames up to the credit's allowance; ours not yet ingested count
        // against it.
        match credit.with(|c| credit_decision(c, settings.id, sent, chunk_len as u64)) {
            Go::Stop => break,
            Go::Wait => {
                shutdown.wait_timeout(Duration::from_millis(1));
                continue;
            }
            Go::Send => {}
        }
        if policy.refresh(&weights) {
            summary.weights_applied = policy.applied;
        }
        let version = policy.version;
        let (transitions, episode_returns) = stepper.play(chunk_len, &policy, random)?;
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
            transitions,
            episode_returns,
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
            let (env, source) = instance(s, &net_spec, extractor.as_ref())?;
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

#[cfg(test)]
mod tests {
    use super::*;

    fn credit(allowed: u64, ingested: u64, actors: u32, per_actor: Vec<(u32, u64)>) -> Credit {
        Credit {
            seq: 1,
            frames_allowed: allowed,
            frames_ingested: ingested,
            actors,
            per_actor,
            done: false,
        }
    }

    #[test]
    fn without_credit_an_actor_waits_and_a_done_credit_stops_it() {
        assert_eq!(credit_decision(None, 0, 0, 64), Go::Wait);
        let done = Credit {
            done: true,
            ..credit(1000, 0, 1, vec![])
        };
        assert_eq!(credit_decision(Some(&done), 0, 0, 64), Go::Stop);
    }

    #[test]
    fn an_actor_sends_within_its_share_of_the_allowance() {
        // 1,000 frames still allowed, 2 actors: a share of 500.
        let c = credit(1000, 0, 2, vec![(3, 0)]);
        assert_eq!(credit_decision(Some(&c), 3, 0, 64), Go::Send);
        assert_eq!(credit_decision(Some(&c), 3, 436, 64), Go::Send);
        assert_eq!(
            credit_decision(Some(&c), 3, 437, 64),
            Go::Wait,
            "437 outstanding + 64 > 500"
        );
        // Once the learner has ingested 400 of this actor's frames they no longer count.
        let c = credit(1400, 400, 2, vec![(3, 400)]);
        assert_eq!(
            credit_decision(Some(&c), 3, 836, 64),
            Go::Send,
            "436 outstanding + 64 = 500"
        );
        assert_eq!(credit_decision(Some(&c), 3, 837, 64), Go::Wait);
    }

    #[test]
    fn a_share_below_one_chunk_still_lets_an_idle_actor_send_one() {
        let c = credit(100, 90, 4, vec![]);
        assert_eq!(credit_decision(Some(&c), 9, 0, 64), Go::Send);
        let reached = credit(100, 100, 4, vec![]);
        assert_eq!(
            credit_decision(Some(&reached), 9, 0, 64),
            Go::Wait,
            "the allowance is reached"
        );
    }

    #[test]
    fn actors_get_distinct_episode_seeds_below_the_evaluation_seeds() {
        let seeds: std::collections::HashSet<u64> = (0..4)
            .flat_map(|id| (0..100).map(move |k| episode_seed(7, id, k)))
            .collect();
        assert_eq!(seeds.len(), 400);
        assert!(seeds.iter().all(|s| *s < EVAL_SEED_BASE));
        assert_eq!(episode_seed(7, 1, 3), episode_seed(7, 1, 3));
    }
}
