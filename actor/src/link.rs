//! An actor's link to the run's learner: which learner incarnation is live, and the newest credit
//! and weights of that incarnation only.
//!
//! The live incarnation is the one whose liveliness token `orla/<run>/alive/learner/<incarnation>`
//! is up (the largest, if two briefly overlap). Credit and weights from any other incarnation (a
//! dead learner's late messages, a stray sender) are refused, and those held from a learner that
//! went away are no longer handed out: an actor pauses the moment its learner goes and follows a
//! restarted one at once, whatever its sequence numbers. The one exception is the end of a run: a
//! learner that finished leaves its done credit and last weights valid after its token goes.

use std::collections::BTreeSet;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use orla_proto::{Credit, RunId, Weights};
use orla_transport::wire::{self, Keep, Latest, Membership};
use orla_transport::{Counters, Shutdown};
use zenoh::Session;

use crate::credit::CreditBounds;
use crate::ActorError;

/// How often a waiting actor repeats that it waits.
const WAIT_NOTICE: Duration = Duration::from_secs(30);

/// The learner incarnations whose tokens are up, the live one (0: none), and the last one that
/// was live.
#[derive(Default)]
struct LiveLearner {
    tokens: Mutex<BTreeSet<u64>>,
    current: AtomicU64,
    last: AtomicU64,
}

impl LiveLearner {
    fn update(&self, run: &RunId, m: &Membership) {
        let (key, up) = match m {
            Membership::Joined(k) => (k, true),
            Membership::Left(k) => (k, false),
        };
        let Some(incarnation) = run.parse_learner_alive(key) else {
            return;
        };
        let mut tokens = self.tokens.lock().unwrap_or_else(|e| e.into_inner());
        if up {
            tokens.insert(incarnation);
        } else {
            tokens.remove(&incarnation);
        }
        let live = tokens.last().copied().unwrap_or(0);
        self.current.store(live, Ordering::SeqCst);
        if live != 0 {
            self.last.store(live, Ordering::SeqCst);
        }
    }

    /// Whether a message of `incarnation` may be used: its learner is live, or it ends the run
    /// (`end`) and comes from the last learner that was.
    fn admits(&self, incarnation: u64, end: bool) -> bool {
        self.is_live(incarnation) || (end && incarnation != 0 && self.last.load(Ordering::SeqCst) == incarnation)
    }

    fn current(&self) -> Option<u64> {
        Some(self.current.load(Ordering::SeqCst)).filter(|i| *i != 0)
    }

    fn is_live(&self, incarnation: u64) -> bool {
        incarnation != 0 && self.current.load(Ordering::SeqCst) == incarnation
    }
}

/// Refusals of messages that are not the live learner's (or break the credit's bounds).
#[derive(Debug, Default)]
pub struct Refused {
    /// Credit messages refused.
    pub credit: AtomicU64,
    /// Weights messages refused.
    pub weights: AtomicU64,
}

/// The learner as one actor sees it.
pub struct LearnerLink {
    run: RunId,
    session: Session,
    live: Arc<LiveLearner>,
    refused: Arc<Refused>,
    counters: Arc<Counters>,
    credit: Latest<Credit>,
    weights: Latest<Weights>,
    _watch: zenoh::pubsub::Subscriber<()>,
}

impl LearnerLink {
    /// Watch the run's learner token and subscribe to its credit and weights; credit outside
    /// `bounds` is refused too.
    pub fn open(session: &Session, run: &RunId, bounds: CreditBounds) -> Result<Self, ActorError> {
        let counters = Counters::new();
        let live = Arc::new(LiveLearner::default());
        let refused = Arc::new(Refused::default());
        let (l, r) = (live.clone(), run.clone());
        let watch = wire::on_members(session, &run.learner_alive_all(), move |m| l.update(&r, &m))?;
        let (l, n) = (live.clone(), refused.clone());
        let credit_keep = Keep::newest(|c: &Credit| (c.incarnation, c.seq))
            .only(move |c| l.admits(c.incarnation, c.done) && bounds.admit(c))
            .on_refused(move |_| {
                n.credit.fetch_add(1, Ordering::Relaxed);
            });
        let credit = wire::subscribe_latest(session, &run.credit(), counters.clone(), credit_keep)?;
        let (l, n) = (live.clone(), refused.clone());
        let weights_keep = Keep::newest(|w: &Weights| (w.incarnation, w.version))
            .only(move |w| l.admits(w.incarnation, w.last))
            .on_refused(move |_| {
                n.weights.fetch_add(1, Ordering::Relaxed);
            });
        let weights = wire::subscribe_latest(session, &run.weights(), counters.clone(), weights_keep)?;
        Ok(Self {
            run: run.clone(),
            session: session.clone(),
            live,
            refused,
            counters,
            credit,
            weights,
            _watch: watch,
        })
    }

    /// The live learner's incarnation, if one is up.
    pub fn live(&self) -> Option<u64> {
        self.live.current()
    }

    /// The live learner's newest credit.
    pub fn credit(&self) -> &Latest<Credit> {
        &self.credit
    }

    /// The live learner's newest weights.
    pub fn weights(&self) -> &Latest<Weights> {
        &self.weights
    }

    /// Messages refused so far: (credit, weights) not from the live learner or out of bounds.
    pub fn refused(&self) -> (u64, u64) {
        (
            self.refused.credit.load(Ordering::Relaxed),
            self.refused.weights.load(Ordering::Relaxed),
        )
    }

    /// Undecodable messages dropped.
    pub fn garbage(&self) -> u64 {
        self.counters.garbage()
    }

    /// Wait until a learner is up and its weights are here (asking its `weights/latest`
    /// queryable each second), saying so if it takes a while: `Ok(true)` then, `Ok(false)` if
    /// `shutdown` came first, an error after `timeout` (`None`: no limit).
    pub fn wait_for_learner(
        &self,
        who: &str,
        timeout: Option<Duration>,
        shutdown: &Shutdown,
    ) -> Result<bool, ActorError> {
        let t0 = Instant::now();
        let mut noticed: Option<Instant> = None;
        loop {
            if shutdown.is_triggered() {
                return Ok(false);
            }
            if self.live().is_some() {
                if self.weights.with(|w| w.is_some()) {
                    if noticed.is_some() {
                        tracing::info!(run = %self.run, who, incarnation = self.live(), waited_s = t0.elapsed().as_secs_f64(), "learner is back: carrying on");
                    }
                    return Ok(true);
                }
                let latest = wire::query_latest::<Weights>(
                    &self.session,
                    &self.run.weights_latest(),
                    Duration::from_secs(1),
                    &self.counters,
                )?;
                if let Some(w) = latest {
                    self.weights.offer(w);
                }
            }
            if let Some(limit) = timeout.filter(|l| t0.elapsed() >= *l) {
                return Err(ActorError::LearnerGone {
                    run: self.run.to_string(),
                    waited_s: limit.as_secs(),
                });
            }
            if noticed.is_none_or(|n| n.elapsed() >= WAIT_NOTICE) && t0.elapsed() >= Duration::from_secs(2) {
                tracing::warn!(run = %self.run, who, waited_s = t0.elapsed().as_secs(), "waiting for the learner");
                noticed = Some(Instant::now());
            }
            shutdown.wait_timeout(Duration::from_millis(50));
        }
    }
}

/// Refuse to start a role whose liveliness token `key` another process already holds.
pub fn refuse_duplicate(session: &Session, key: &str, role: &'static str, id: u32) -> Result<(), ActorError> {
    if wire::live_tokens(session, key, Duration::from_secs(1))?.is_empty() {
        Ok(())
    } else {
        Err(ActorError::DuplicateId { role, id })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_live_learner_is_the_largest_incarnation_whose_token_is_up() {
        let run = RunId::new("r").unwrap();
        let live = LiveLearner::default();
        assert_eq!(live.current(), None);
        live.update(&run, &Membership::Joined(run.learner_alive(100)));
        assert_eq!(live.current(), Some(100));
        assert!(live.is_live(100) && !live.is_live(99) && !live.is_live(0));
        // A resumed learner's token comes up before the dead one's lease runs out.
        live.update(&run, &Membership::Joined(run.learner_alive(250)));
        assert_eq!(live.current(), Some(250));
        live.update(&run, &Membership::Left(run.learner_alive(100)));
        assert_eq!(live.current(), Some(250));
        // Tokens of other roles or runs are not learners.
        live.update(&run, &Membership::Left(run.alive(orla_proto::Role::Actor, 250)));
        live.update(&run, &Membership::Left(RunId::new("other").unwrap().learner_alive(250)));
        assert_eq!(live.current(), Some(250));
        live.update(&run, &Membership::Left(run.learner_alive(250)));
        assert_eq!(live.current(), None);
        // Gone: only what ends the run is still taken from it, from no other.
        assert!(live.admits(250, true) && !live.admits(250, false));
        assert!(!live.admits(100, true) && !live.admits(0, true));
    }
}
