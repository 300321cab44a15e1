//! The actor's side of the learner's flow control: whether it may send another chunk under the
//! newest credit, and which credit messages are plausible at all.
//!
//! A credit could lift the backpressure for the rest of a run if a receiver believed any
//! allowance: a credit is admitted only if its allowance is within the run's budget and (when the
//! run learns) at most what the replay ratio can pay for ahead of the frames ingested.

use orla_learner::config::{DistributedConfig, DqnConfig, Method, TrainConfig};
use orla_proto::Credit;

/// What the credit says an actor may do now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Go {
    /// Play and send one more chunk.
    Send,
    /// Wait for more credit (none yet, or this actor's share is used up).
    Wait,
    /// The learner is done: stop.
    Stop,
}

/// Whether actor `id`, having sent `sent` frames, may send another chunk of `chunk` frames under
/// `credit`: its frames not yet acknowledged plus the chunk must fit its share of what the run may
/// still produce (at least one chunk), and the run must not have reached its allowance. Frames up
/// to `floor` count as acknowledged (those sent to a learner incarnation that is gone).
pub fn credit_decision(credit: Option<&Credit>, id: u32, sent: u64, floor: u64, chunk: u64) -> Go {
    let Some(c) = credit else { return Go::Wait };
    if c.done {
        return Go::Stop;
    }
    let acked = c.per_actor.iter().find(|(a, _)| *a == id).map_or(0, |p| p.1);
    let outstanding = sent.saturating_sub(acked.max(floor));
    let share = c.frames_allowed.saturating_sub(c.frames_ingested) / u64::from(c.actors.max(1));
    if outstanding + chunk <= share.max(chunk) && c.frames_ingested < c.frames_allowed {
        Go::Send
    } else {
        Go::Wait
    }
}

/// The largest allowance a credit of this run can carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CreditBounds {
    /// The run's frame budget (`train.frames`): no credit allows more.
    budget: u64,
    /// How far ahead of the frames ingested an allowance can be (`None` for the random method,
    /// whose allowance is the budget).
    lead: Option<u64>,
}

impl CreditBounds {
    /// The bounds of a run configured as `cfg`. The learner allows `learning_starts`, then
    /// `train_every` frames per update done plus `ahead_frames`; updates are done only as frames
    /// pay for them, so the allowance leads the frames ingested by at most the sum of the three
    /// and one more update's frames (doubled here for slack).
    pub fn of(cfg: &TrainConfig) -> Self {
        Self::from_parts(cfg.train.frames, &cfg.dqn, &cfg.distributed, cfg.method.kind)
    }

    fn from_parts(budget: u64, d: &DqnConfig, x: &DistributedConfig, method: Method) -> Self {
        let lead = d.learning_starts + 2 * d.train_every + x.ahead_frames;
        Self {
            budget,
            lead: (method != Method::Random).then_some(2 * lead),
        }
    }

    /// Whether `c` is within the bounds (a done credit is always).
    pub fn admit(&self, c: &Credit) -> bool {
        c.done
            || (c.frames_allowed <= self.budget
                && self
                    .lead
                    .is_none_or(|lead| c.frames_allowed <= c.frames_ingested.saturating_add(lead)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn credit(allowed: u64, ingested: u64, actors: u32, per_actor: Vec<(u32, u64)>) -> Credit {
        Credit {
            incarnation: 1,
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
        assert_eq!(credit_decision(None, 0, 0, 0, 64), Go::Wait);
        let done = Credit {
            done: true,
            ..credit(1000, 0, 1, vec![])
        };
        assert_eq!(credit_decision(Some(&done), 0, 0, 0, 64), Go::Stop);
    }

    #[test]
    fn an_actor_sends_within_its_share_of_the_allowance() {
        // 1,000 frames still allowed, 2 actors: a share of 500.
        let c = credit(1000, 0, 2, vec![(3, 0)]);
        assert_eq!(credit_decision(Some(&c), 3, 0, 0, 64), Go::Send);
        assert_eq!(credit_decision(Some(&c), 3, 436, 0, 64), Go::Send);
        assert_eq!(
            credit_decision(Some(&c), 3, 437, 0, 64),
            Go::Wait,
            "437 outstanding + 64 > 500"
        );
        // Once the learner has ingested 400 of this actor's frames they no longer count.
        let c = credit(1400, 400, 2, vec![(3, 400)]);
        assert_eq!(
            credit_decision(Some(&c), 3, 836, 0, 64),
            Go::Send,
            "436 outstanding + 64 = 500"
        );
        assert_eq!(credit_decision(Some(&c), 3, 837, 0, 64), Go::Wait);
    }

    #[test]
    fn a_share_below_one_chunk_still_lets_an_idle_actor_send_one() {
        let c = credit(100, 90, 4, vec![]);
        assert_eq!(credit_decision(Some(&c), 9, 0, 0, 64), Go::Send);
        let reached = credit(100, 100, 4, vec![]);
        assert_eq!(
            credit_decision(Some(&reached), 9, 0, 0, 64),
            Go::Wait,
            "the allowance is reached"
        );
    }

    #[test]
    fn a_restarted_learner_that_never_saw_an_actor_lets_it_send_at_once() {
        // 50,000 frames went to a learner that died; the new one acknowledges none of them.
        let c = credit(2_000, 1_000, 1, vec![]);
        assert_eq!(
            credit_decision(Some(&c), 4, 50_000, 0, 64),
            Go::Wait,
            "without the floor: stuck"
        );
        assert_eq!(credit_decision(Some(&c), 4, 50_000, 50_000, 64), Go::Send);
        assert_eq!(
            credit_decision(Some(&c), 4, 51_001, 50_000, 64),
            Go::Wait,
            "1,001 outstanding"
        );
    }

    #[test]
    fn credit_beyond_the_budget_or_the_replay_ratio_lead_is_refused() {
        let dqn = DqnConfig {
            learning_starts: 1_000,
            train_every: 4,
            ..DqnConfig::default()
        };
        let x = DistributedConfig {
            ahead_frames: 1_000,
            ..DistributedConfig::default()
        };
        let b = CreditBounds::from_parts(500_000, &dqn, &x, Method::Ggat);
        assert!(b.admit(&credit(3_008, 0, 1, vec![])), "a fresh run's first allowance");
        assert!(b.admit(&credit(120_000, 118_000, 1, vec![])));
        assert!(!b.admit(&credit(500_001, 499_000, 1, vec![])), "past the budget");
        assert!(!b.admit(&credit(u64::MAX, 10, 1, vec![])));
        assert!(
            !b.admit(&credit(200_000, 100_000, 1, vec![])),
            "100,000 ahead of the replay ratio"
        );
        let done = Credit {
            done: true,
            ..credit(0, 0, 0, vec![])
        };
        assert!(b.admit(&done));
        let random = CreditBounds::from_parts(500_000, &dqn, &x, Method::Random);
        assert!(random.admit(&credit(500_000, 0, 1, vec![])), "random allows the budget");
        assert!(!random.admit(&credit(500_001, 0, 1, vec![])));
    }
}
