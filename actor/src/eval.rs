//! The eval actor: runs every train and test instance greedily, on the evaluation seeds of serial
//! mode, each time the live learner publishes weights past the next `train.eval_every` frames and
//! for the run's last weights, and publishes one result per instance.

use std::time::Duration;

use orla_envs::{Env, EnvSpec};
use orla_learner::config::Method;
use orla_learner::eval::{episode_returns, EVAL_SEED_BASE};
use orla_learner::setup::{instance, net_spec, ExtractorHandle};
use orla_learner::state::{Obs, StateSource};
use orla_learner::LearnerError;
use orla_proto::{EvalResult, Role};
use orla_transport::wire;
use orla_transport::{Shutdown, TypedPublisher};
use rand::{Rng, SeedableRng};
use zenoh::Session;

use crate::credit::CreditBounds;
use crate::link::{refuse_duplicate, LearnerLink};
use crate::metrics::EvalMetrics;
use crate::policy::LocalPolicy;
use crate::train::episode_seed;
use crate::{learner_timeout, wait_for_extractor, ActorError, ActorSettings, ActorSummary};

struct EvalInstance {
    spec: EnvSpec,
    env: Box<dyn Env>,
    source: Box<dyn StateSource>,
}

/// Which weights are due for evaluation: those past the next `every` frames (or the run's last),
/// of the learner incarnation evaluated so far or a newer one.
struct EvalCadence {
    every: u64,
    budget: u64,
    next: u64,
    /// `(incarnation, version)` evaluated last.
    done: (u64, u64),
}

impl EvalCadence {
    fn due(&self, p: &LocalPolicy) -> bool {
        let newer = p.applied_id.0 != self.done.0 || p.applied_id.1 > self.done.1;
        // Weights past the budget are evaluated only as the run's last (published once at the end).
        newer && p.applied > 0 && (p.last || (p.frames >= self.next && p.frames < self.budget))
    }

    fn evaluated(&mut self, p: &LocalPolicy) {
        self.done = p.applied_id;
        self.next = (p.frames / self.every + 1) * self.every;
    }

    /// A new learner incarnation (a resumed run) starts the cadence from its weights' frames.
    fn follow(&mut self, p: &LocalPolicy) {
        if p.applied_id.0 != self.done.0 && p.frames < self.next {
            self.next = (p.frames / self.every + 1) * self.every;
        }
    }
}

pub(crate) fn evaluate(
    settings: &ActorSettings,
    session: &Session,
    shutdown: &Shutdown,
) -> Result<ActorSummary, ActorError> {
    let resolved = &settings.resolved;
    let cfg = &resolved.config;
    let run = &settings.run_id;
    let first = orla_envs::make(&resolved.train[0]).map_err(LearnerError::from)?;
    let net_spec = net_spec(resolved, first.as_ref())?;
    let extractor = ExtractorHandle::service_for(resolved, session, run, shutdown);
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
    let timeout = learner_timeout(cfg);

    let token_key = run.alive(Role::EvalActor, settings.id);
    refuse_duplicate(session, &token_key, "eval actor", settings.id)?;
    let _token = wire::declare_token(session, &token_key)?;
    let link = LearnerLink::open(session, run, CreditBounds::of(cfg))?;
    let publisher = TypedPublisher::<EvalResult>::new(session, &run.eval(settings.id))?;
    let mut summary = ActorSummary::default();
    if !link.wait_for_learner("eval actor", timeout, shutdown)? {
        return Ok(summary);
    }
    let mut policy = LocalPolicy::new(net_spec)?;
    let mut cadence = EvalCadence {
        every: cfg.train.eval_every,
        budget: cfg.train.frames,
        next: cfg.train.eval_every,
        done: (0, 0),
    };
    let mut rng = rand::rngs::SmallRng::seed_from_u64(episode_seed(cfg.run.seed, settings.id, 0));
    tracing::info!(eval_actor = settings.id, instances = instances.len(), "eval actor up");
    let metrics_key = run.metrics(Role::EvalActor, settings.id);
    let mut evaluations = 0u64;
    while !shutdown.is_triggered() {
        if link.live().is_none() && !policy.last {
            tracing::warn!(eval_actor = settings.id, "the learner went away: pausing");
            if !link.wait_for_learner("eval actor", timeout, shutdown)? {
                break;
            }
        }
        let following = policy.applied_id.0;
        if policy.refresh(link.weights()) {
            if following != 0 && policy.applied_id.0 != following {
                tracing::info!(
                    eval_actor = settings.id,
                    incarnation = policy.applied_id.0,
                    "following a new learner"
                );
            }
            cadence.follow(&policy);
        }
        if !cadence.due(&policy) {
            shutdown.wait_timeout(Duration::from_millis(10));
            continue;
        }
        let (version, frames, last) = (policy.version(), policy.frames, policy.last);
        let evaluation_started = std::time::Instant::now();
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
            if shutdown.is_triggered() {
                // Stopped while waiting for an extractor replica: the returns may be of frames
                // without objects, so they are not sent.
                break;
            }
            publisher.put(&EvalResult {
                env_spec: inst.spec.to_string(),
                frames_seen: frames,
                weights_version: version,
                returns: returns.iter().map(|r| *r as f32).collect(),
            })?;
            summary.published += 1;
        }
        cadence.evaluated(&policy);
        evaluations += 1;
        let line = EvalMetrics {
            id: settings.id,
            evaluations,
            frames,
            weights_version: version,
            seconds: evaluation_started.elapsed().as_secs_f64(),
            last,
        };
        if let Err(e) = wire::put_json(session, &metrics_key, &serde_json::to_value(&line).unwrap_or_default()) {
            tracing::debug!(error = %e, "eval metrics not published");
        }
        if last {
            break;
        }
    }
    summary.weights_applied = policy.applied;
    summary.first_version = policy.first_version;
    summary.garbage = link.garbage();
    summary.refused = link.refused();
    Ok(summary)
}
