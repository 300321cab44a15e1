//! The training actor: steps one training instance ε-greedily with the live learner's newest
//! weights and publishes experience chunks while the learner's credit allows. When the learner
//! goes it pauses (saying so) and carries on with the next incarnation's credit and weights.

use std::time::Duration;

use orla_envs::{Env, EnvSpec};
use orla_learner::config::Method;
use orla_learner::eval::EVAL_SEED_BASE;
use orla_learner::setup::{net_spec, source_with, ExtractorHandle};
use orla_learner::state::{Obs, StateSource};
use orla_learner::wire::to_proto;
use orla_learner::LearnerError;
use orla_proto::{ExperienceChunk, Role, Transition};
use orla_transport::wire;
use orla_transport::{Shutdown, TypedPublisher};
use rand::{Rng, SeedableRng};
use zenoh::Session;

use crate::credit::{credit_decision, CreditBounds, Go};
use crate::link::{refuse_duplicate, LearnerLink};
use crate::metrics::MetricsClock;
use crate::policy::LocalPolicy;
use crate::{learner_timeout, wait_for_extractor, ActorError, ActorSettings, ActorSummary};

/// The seed of episode `k` of actor `id` in a run seeded `seed` (SplitMix64, below the eval seeds).
pub(crate) fn episode_seed(seed: u64, id: u32, k: u64) -> u64 {
    let mut z = seed
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add(u64::from(id).wrapping_mul(0xd1b5_4a32_d192_ed03))
        .wrapping_add(k.wrapping_add(1));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    (z ^ (z >> 31)) % EVAL_SEED_BASE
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
    fn new(mut env: Box<dyn Env>, mut source: Box<dyn StateSource>, seed: u64, id: u32) -> Result<Self, ActorError> {
        env.reset(episode_seed(seed, id, 0)).map_err(LearnerError::from)?;
        let obs = source.reset(env.as_ref());
        Ok(Self {
            obs_wire: to_proto(&obs),
            obs,
            rng: rand::rngs::SmallRng::seed_from_u64(episode_seed(seed, id, u64::MAX)),
            env,
            source,
            seed,
            id,
            episode: 0,
            ep_return: 0.0,
        })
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
                self.env
                    .reset(episode_seed(self.seed, self.id, self.episode))
                    .map_err(LearnerError::from)?;
                self.obs = self.source.reset(self.env.as_ref());
                self.obs_wire = to_proto(&self.obs);
            }
        }
        Ok((transitions, returns))
    }
}

/// Which learner incarnation the actor sends to, and the frames it had sent when it began to (or
/// when it came back from a pause).
struct Following {
    incarnation: u64,
    floor: u64,
}

pub(crate) fn train(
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
    let extractor = ExtractorHandle::service_for(resolved, session, run, shutdown);
    let source = source_with(&net_spec, env.as_ref(), extractor.as_ref())?;
    let random = cfg.method.kind == Method::Random;
    let chunk_len = cfg.distributed.chunk;
    let timeout = learner_timeout(cfg);

    let token_key = run.alive(Role::Actor, settings.id);
    refuse_duplicate(session, &token_key, "actor", settings.id)?;
    let _token = wire::declare_token(session, &token_key)?;
    let link = LearnerLink::open(session, run, CreditBounds::of(cfg))?;
    let publisher = TypedPublisher::<ExperienceChunk>::new(session, &run.experience(instance as u32, settings.id))?;
    let mut summary = ActorSummary::default();
    if !link.wait_for_learner("actor", timeout, shutdown)? {
        return Ok(summary);
    }
    if extractor.is_some() && !wait_for_extractor(session, run, env.as_ref(), shutdown)? {
        return Ok(summary);
    }
    let mut policy = LocalPolicy::new(net_spec)?;
    policy.refresh(link.weights());
    tracing::info!(actor = settings.id, instance, spec = %spec, version = policy.version(), "actor up");

    let mut stepper = Stepper::new(env, source, cfg.run.seed, settings.id)?;
    let (mut seq, mut sent) = (0u64, 0u64);
    let mut following = Following {
        incarnation: link.live().unwrap_or(0),
        floor: 0,
    };
    let metrics_key = run.metrics(Role::Actor, settings.id);
    let mut clock = MetricsClock::new();
    while !shutdown.is_triggered() {
        if let Some(line) = clock.line_if_due(settings.id, instance as u32, sent, policy.version(), link.refused()) {
            let json = serde_json::to_value(&line).unwrap_or_default();
            if let Err(e) = wire::put_json(session, &metrics_key, &json) {
                tracing::debug!(error = %e, "actor metrics not published");
            }
        }
        match link.live() {
            None => {
                tracing::warn!(actor = settings.id, frames = sent, "the learner went away: pausing");
                if !link.wait_for_learner("actor", timeout, shutdown)? {
                    break;
                }
                // Whatever was sent before the pause was ingested or lost with the link, and the
                // learner freed this actor's stream when its token went: none of it is
                // outstanding any more.
                let live = link.live().unwrap_or(0);
                if live != following.incarnation {
                    tracing::info!(actor = settings.id, incarnation = live, "following a new learner");
                }
                following = Following {
                    incarnation: live,
                    floor: sent,
                };
                continue;
            }
            Some(live) if live != following.incarnation => {
                // Frames sent to a learner that is gone will never be acknowledged.
                tracing::info!(actor = settings.id, incarnation = live, "following a new learner");
                following = Following {
                    incarnation: live,
                    floor: sent,
                };
            }
            Some(_) => {}
        }
        // The run may produce frames up to the credit's allowance; ours not yet ingested count
        // against it.
        let go = link
            .credit()
            .with(|c| credit_decision(c, settings.id, sent, following.floor, chunk_len as u64));
        match go {
            Go::Stop => break,
            Go::Wait => {
                shutdown.wait_timeout(Duration::from_millis(1));
                continue;
            }
            Go::Send => {}
        }
        if policy.refresh(link.weights()) {
            summary.weights_applied = policy.applied;
            clock.weights_applied();
        }
        let version = policy.version();
        let (transitions, episode_returns) = stepper.play(chunk_len, &policy, random)?;
        if shutdown.is_triggered() {
            // Stopped while waiting for an extractor replica: the chunk may hold frames without
            // objects, so it is not sent.
            break;
        }
        let n = transitions.len() as u64;
        sent += n;
        summary.frames += n;
        let put_at = std::time::Instant::now();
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
        clock.sent(put_at.elapsed());
        seq += 1;
        summary.published += 1;
    }
    summary.weights_applied = policy.applied;
    summary.first_version = policy.first_version;
    summary.garbage = link.garbage();
    summary.refused = link.refused();
    tracing::info!(
        actor = settings.id,
        frames = summary.frames,
        chunks = summary.published,
        refused_credit = summary.refused.0,
        refused_weights = summary.refused.1,
        "actor done"
    );
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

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
