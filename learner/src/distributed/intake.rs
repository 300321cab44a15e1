//! The learner's ingest path: checks every experience chunk, keeps each actor's stream (its own
//! n-step accumulator and frame decoder), and fills the instance's replay buffer.
//!
//! A chunk must name a training instance of this run by index *and* spec; a gap in an actor's
//! sequence numbers (a lost chunk, a restarted actor) starts its accumulator afresh rather than
//! joining steps that did not follow each other; a stream begins at its first chunk's number (a
//! restarted learner joins actors mid-way, which loses nothing); an actor's stream is freed when
//! its liveliness token goes, all but its instance and acknowledged count: once the token is back
//! (a healed partition, a restarted router) the credit acknowledges its frames and its instance
//! counts as alive again before its next chunk, so neither side waits for the other; a transition the network cannot read drops the
//! rest of its chunk. Everything refused is counted, never fatal. No Zenoh here: the learner role
//! hands chunks in, so these rules are unit-tested directly.

use std::collections::HashMap;

use orla_proto::ExperienceChunk;

use crate::config::DqnConfig;
use crate::harness::RecentReturns;
use crate::net::NetSpec;
use crate::records::Rejected;
use crate::replay::{InstanceReplays, NStep, Transition};
use crate::wire::ObsDecoder;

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

impl Stream {
    fn new(instance: usize, next_seq: u64, n_step: usize, gamma: f64) -> Self {
        Self {
            instance,
            next_seq,
            nstep: NStep::new(n_step, gamma),
            decoder: ObsDecoder::new(),
            ingested: 0,
            acked: 0,
            alive: true,
        }
    }
}

/// What is kept of an actor whose token went.
#[derive(Debug, Clone, Copy)]
struct Gone {
    instance: usize,
    acked: u64,
    /// Its token came back (no chunk since).
    back: bool,
}

/// Counts over one metrics interval.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Interval {
    /// Transitions ingested.
    pub transitions: u64,
    /// Updates done.
    pub updates: u64,
    /// Sum over chunks of the learner's version minus the chunk's.
    pub lag_sum: u64,
    /// Chunks ingested.
    pub chunks: u64,
}

impl Interval {
    /// Mean policy lag of the interval's chunks (0 without chunks).
    pub fn policy_lag(&self) -> f64 {
        self.lag_sum as f64 / self.chunks.max(1) as f64
    }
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
    /// Actors whose token went, and their stream with it.
    gone: HashMap<u32, Gone>,
    recent: RecentReturns,
    ready: Vec<Transition>,
    frames: u64,
    episodes: u64,
    rejected: Rejected,
    lost_chunks: u64,
    interval: Interval,
}

impl Intake {
    /// Ingest for a network `spec` training on `train_names` (the run's `env.train`, in order);
    /// `learn` false (the random method) counts frames but keeps no transitions.
    pub fn new(spec: NetSpec, train_names: Vec<String>, learn: bool, dqn: &DqnConfig) -> Self {
        let n = train_names.len();
        Self {
            spec,
            recent: RecentReturns::new(train_names.clone()),
            train_names,
            learn,
            n_step: dqn.n_step,
            gamma: dqn.gamma,
            replays: InstanceReplays::new(n, dqn.buffer_size),
            streams: HashMap::new(),
            gone: HashMap::new(),
            ready: Vec::new(),
            frames: 0,
            episodes: 0,
            rejected: Rejected::default(),
            lost_chunks: 0,
            interval: Interval::default(),
        }
    }

    /// Continue the counts of a resumed run.
    pub fn resume_counts(&mut self, frames: u64, episodes: u64) {
        (self.frames, self.episodes) = (frames, episodes);
    }

    /// Frames ingested (a resumed run's earlier frames included).
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Episodes finished by the actors.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    /// Chunks and transitions refused so far.
    pub fn rejected(&self) -> u64 {
        self.rejected.total()
    }

    /// Refusals so far, by reason.
    pub fn rejections(&self) -> &Rejected {
        &self.rejected
    }

    /// Count one more refused eval result.
    pub fn reject_eval(&mut self) {
        self.rejected.eval += 1;
    }

    /// Check that `chunk` came on the key its own actor and instance name (`expected_key`), then
    /// [`Intake::ingest`] it; a chunk on another key (one actor posing as another) is refused.
    pub fn ingest_on_key(&mut self, key: &str, expected_key: &str, chunk: ExperienceChunk, version: u64) {
        if key != expected_key {
            self.rejected.key += 1;
            tracing::warn!(
                actor = chunk.actor_id,
                instance = chunk.instance,
                key,
                "chunk on another actor's key: dropped"
            );
            return;
        }
        self.ingest(chunk, version);
    }

    /// Chunks missing from the actors' sequences so far.
    pub fn lost_chunks(&self) -> u64 {
        self.lost_chunks
    }

    /// The training instances' names, in order.
    pub fn train_names(&self) -> &[String] {
        &self.train_names
    }

    /// The replay buffers.
    pub fn replays(&self) -> &InstanceReplays {
        &self.replays
    }

    /// The replay buffers, to draw the next batch.
    pub fn replays_mut(&mut self) -> &mut InstanceReplays {
        &mut self.replays
    }

    /// Recent training returns per instance.
    pub fn recent(&self) -> &RecentReturns {
        &self.recent
    }

    /// The current metrics interval.
    pub fn interval(&self) -> &Interval {
        &self.interval
    }

    /// Count one update in the interval.
    pub fn count_update(&mut self) {
        self.interval.updates += 1;
    }

    /// Start a new metrics interval.
    pub fn reset_interval(&mut self) {
        self.interval = Interval::default();
    }

    /// Which instances have an actor that is up, by index.
    pub fn alive_instances(&self) -> Vec<bool> {
        (0..self.train_names.len())
            .map(|i| {
                self.streams.values().any(|s| s.alive && s.instance == i)
                    || self.gone.values().any(|g| g.back && g.instance == i)
            })
            .collect()
    }

    /// Live streams.
    pub fn live_streams(&self) -> usize {
        self.streams.values().filter(|s| s.alive).count()
    }

    /// `(actor, frames acknowledged)` of every live stream, at most `max` of them.
    pub fn acknowledged(&self, max: usize) -> Vec<(u32, u64)> {
        let streams = self
            .streams
            .iter()
            .filter(|(_, s)| s.alive)
            .map(|(id, s)| (*id, s.acked));
        let back = self.gone.iter().filter(|(_, g)| g.back).map(|(id, g)| (*id, g.acked));
        streams.chain(back).take(max).collect()
    }

    /// Actor `id`'s liveliness token came or went: a stream it has is marked up, or freed.
    pub fn set_alive(&mut self, id: u32, alive: bool) {
        if alive {
            if let Some(s) = self.streams.get_mut(&id) {
                s.alive = true;
            } else if let Some(g) = self.gone.get_mut(&id) {
                g.back = true;
            }
        } else if let Some(s) = self.streams.remove(&id) {
            if self.gone.len() >= orla_proto::MAX_ACTORS {
                // Bounded: forget one that has not come back.
                if let Some(old) = self.gone.iter().find(|(_, g)| !g.back).map(|(k, _)| *k) {
                    self.gone.remove(&old);
                }
            }
            let gone = Gone {
                instance: s.instance,
                acked: s.acked,
                back: false,
            };
            self.gone.insert(id, gone);
        } else if let Some(g) = self.gone.get_mut(&id) {
            g.back = false;
        }
    }

    /// Actor streams held (up or not).
    pub fn streams(&self) -> usize {
        self.streams.len()
    }

    /// Check one chunk, then feed its transitions through the actor's n-step accumulator into its
    /// instance's buffer. `version` is the newest weights version (for the policy lag).
    pub fn ingest(&mut self, chunk: ExperienceChunk, version: u64) {
        let i = chunk.instance as usize;
        if self.train_names.get(i) != Some(&chunk.env_spec) {
            self.rejected.instance += 1;
            tracing::warn!(actor = chunk.actor_id, instance = chunk.instance, spec = %chunk.env_spec,
                "chunk for an instance this run does not train: dropped");
            return;
        }
        let (n_step, gamma) = (self.n_step, self.gamma);
        let s = self
            .streams
            .entry(chunk.actor_id)
            .or_insert_with(|| Stream::new(i, chunk.seq, n_step, gamma));
        if let Some(Gone { acked, .. }) = self.gone.remove(&chunk.actor_id) {
            // Back after its token went: the same process goes on counting (a restarted one starts
            // again at 0 and its count starts afresh).
            if chunk.seq > 0 {
                s.acked = s.acked.max(acked);
            }
        }
        if (chunk.seq == 0 && s.next_seq > 0) || s.instance != i {
            tracing::info!(actor = chunk.actor_id, instance = i, "actor stream restarted");
            *s = Stream::new(i, 0, n_step, gamma);
        } else if chunk.seq < s.next_seq {
            self.rejected.stale += 1;
            return;
        } else if chunk.seq > s.next_seq {
            self.lost_chunks += chunk.seq - s.next_seq;
            s.nstep = NStep::new(n_step, gamma);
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
                    self.rejected.transition += 1;
                    tracing::warn!(actor = chunk.actor_id, error = ?other.err(), action = t.action,
                        "transition the network cannot read: rest of the chunk dropped");
                    s.nstep = NStep::new(n_step, gamma);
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
            self.recent.push(i, f64::from(*r));
        }
        self.interval.transitions += n;
        self.interval.chunks += 1;
        self.interval.lag_sum += version.saturating_sub(chunk.weights_version);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::NetInput;
    use crate::setup::source_for;
    use crate::wire::to_proto;

    const TRAIN: [&str; 2] = ["column-balls:balls=1", "column-balls:balls=2"];

    fn spec() -> NetSpec {
        NetSpec {
            input: NetInput::Graph {
                feature_dim: 7,
                num_types: 2,
                hidden: 8,
                heads: 1,
                layers: 1,
                velocity_scale: 10.0,
                relative_to: None,
            },
            num_actions: 3,
        }
    }

    fn intake() -> Intake {
        let dqn = DqnConfig {
            n_step: 1,
            ..DqnConfig::default()
        };
        Intake::new(spec(), TRAIN.iter().map(ToString::to_string).collect(), true, &dqn)
    }

    /// A chunk of `steps` real transitions of instance `instance` from actor `actor`.
    fn chunk(actor: u32, instance: u32, seq: u64, steps: usize) -> ExperienceChunk {
        let spec_str = TRAIN[instance as usize];
        let mut env = orla_envs::make_str(spec_str).unwrap();
        let mut src = source_for(&spec(), env.as_ref()).unwrap();
        env.reset(seq).unwrap();
        let mut obs = src.reset(env.as_ref());
        let mut transitions = Vec::new();
        for k in 0..steps {
            let action = k % 3;
            let step = env.step(action).unwrap();
            let next = src.observe(env.as_ref());
            transitions.push(orla_proto::Transition {
                obs: to_proto(&obs),
                action: action as u16,
                reward: step.reward,
                terminated: false,
                truncated: false,
                next_obs: to_proto(&next),
            });
            obs = next;
        }
        ExperienceChunk {
            actor_id: actor,
            instance,
            env_spec: spec_str.to_string(),
            seq,
            weights_version: 1,
            frames: (seq + 1) * steps as u64,
            transitions,
            episode_returns: vec![],
        }
    }

    #[test]
    fn consecutive_chunks_fill_their_instance_and_count_their_frames() {
        let mut intake = intake();
        intake.ingest(chunk(7, 1, 0, 4), 3);
        intake.ingest(chunk(7, 1, 1, 4), 3);
        assert_eq!(intake.frames(), 8);
        assert_eq!(
            (intake.replays().buffer(0).len(), intake.replays().buffer(1).len()),
            (0, 8)
        );
        assert_eq!(intake.alive_instances(), vec![false, true]);
        assert_eq!(intake.acknowledged(8), vec![(7, 8)]);
        assert_eq!(intake.interval().policy_lag(), 2.0);
        assert_eq!((intake.rejected(), intake.lost_chunks()), (0, 0));
    }

    #[test]
    fn a_sequence_gap_counts_the_lost_chunks_and_a_stale_chunk_is_refused() {
        let mut intake = intake();
        intake.ingest(chunk(1, 0, 0, 2), 1);
        intake.ingest(chunk(1, 0, 3, 2), 1);
        assert_eq!(intake.lost_chunks(), 2);
        intake.ingest(chunk(1, 0, 2, 2), 1);
        assert_eq!(intake.rejected(), 1, "a chunk older than the stream's next is stale");
        assert_eq!(intake.frames(), 4);
    }

    #[test]
    fn a_chunk_for_the_wrong_instance_is_dropped() {
        let mut intake = intake();
        let mut c = chunk(1, 0, 0, 2);
        c.env_spec = TRAIN[1].to_string(); // index 0 but the spec of instance 1
        intake.ingest(c, 1);
        let mut c = chunk(1, 0, 0, 2);
        c.instance = 5;
        intake.ingest(c, 1);
        assert_eq!((intake.rejected(), intake.frames()), (2, 0));
        assert_eq!(intake.replays().buffer(0).len(), 0);
    }

    #[test]
    fn a_bad_action_drops_the_rest_of_its_chunk() {
        let mut intake = intake();
        let mut c = chunk(1, 0, 0, 4);
        c.transitions[2].action = 9;
        intake.ingest(c, 1);
        assert_eq!(intake.rejected(), 1);
        assert_eq!(
            intake.replays().buffer(0).len(),
            2,
            "the two transitions before it are kept"
        );
    }

    #[test]
    fn a_stream_restarted_at_seq_zero_or_on_another_instance_starts_afresh() {
        let mut intake = intake();
        intake.ingest(chunk(4, 0, 0, 2), 1);
        intake.ingest(chunk(4, 0, 1, 2), 1);
        intake.ingest(chunk(4, 0, 0, 2), 1); // the actor restarted
        assert_eq!((intake.rejected(), intake.lost_chunks()), (0, 0));
        intake.ingest(chunk(4, 1, 5, 2), 1); // the same id now on instance 1
        assert_eq!(intake.alive_instances(), vec![false, true]);
        assert_eq!(intake.frames(), 8);
        assert_eq!(
            intake.acknowledged(8),
            vec![(4, 12)],
            "the restarted stream acknowledges its own count"
        );
    }

    #[test]
    fn a_chunk_on_another_actors_key_is_refused_and_counted_by_reason() {
        let mut intake = intake();
        let run = orla_proto::RunId::new("r").unwrap();
        let c = chunk(3, 1, 0, 2);
        intake.ingest_on_key(&run.experience(1, 4), &run.experience(1, 3), c.clone(), 1);
        assert_eq!((intake.rejections().key, intake.frames()), (1, 0));
        intake.ingest_on_key(&run.experience(1, 3), &run.experience(1, 3), c, 1);
        assert_eq!((intake.rejected(), intake.frames()), (1, 2));
        intake.ingest(chunk(3, 1, 1, 2), 1);
        intake.ingest(chunk(3, 1, 1, 2), 1);
        assert_eq!(intake.rejections().stale, 1);
        intake.reject_eval();
        assert_eq!(intake.rejected(), 3);
    }

    #[test]
    fn a_departed_actor_leaves_its_instance_dead_until_it_returns() {
        let mut intake = intake();
        intake.ingest(chunk(2, 0, 0, 2), 1);
        intake.set_alive(2, false);
        assert_eq!(intake.alive_instances(), vec![false, false]);
        assert_eq!(intake.live_streams(), 0);
        assert_eq!(intake.streams(), 0, "a departed actor's stream is freed");
        assert!(intake.acknowledged(10).is_empty());
        intake.set_alive(2, true);
        assert_eq!(
            intake.acknowledged(10),
            [(2, 2)],
            "its token back, its frames are acknowledged before its next chunk"
        );
        assert_eq!(
            intake.alive_instances(),
            vec![true, false],
            "and its instance is alive again, so updates (and the credit) go on"
        );
        intake.ingest(chunk(2, 0, 1, 2), 1);
        assert_eq!(intake.alive_instances(), vec![true, false]);
        assert_eq!(intake.lost_chunks(), 0);
    }

    #[test]
    fn a_stream_first_seen_mid_sequence_starts_there_without_a_loss() {
        // A restarted learner meets actors that have sent for a while.
        let mut intake = intake();
        intake.ingest(chunk(5, 1, 700, 2), 1);
        intake.ingest(chunk(5, 1, 701, 2), 1);
        assert_eq!((intake.lost_chunks(), intake.rejected(), intake.frames()), (0, 0, 4));
        intake.ingest(chunk(5, 1, 703, 2), 1);
        assert_eq!(intake.lost_chunks(), 1, "a gap after the first chunk is still a loss");
    }

    #[test]
    fn episode_returns_reach_the_recent_window() {
        let mut intake = intake();
        let mut c = chunk(1, 1, 0, 2);
        c.episode_returns = vec![1.0, 3.0];
        intake.ingest(c, 1);
        assert_eq!(intake.episodes(), 2);
        assert_eq!(intake.recent().mean(1), Some(2.0));
    }
}
