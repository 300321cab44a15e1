//! What the acting roles say about themselves, for `orla watch` and any other Zenoh client: a
//! training actor on `orla/<run>/metrics/actor/<id>` every 2 s (its rate, how long its chunks take
//! to send, how old its weights are), the eval actor on `orla/<run>/metrics/eval/<id>` after each
//! evaluation (which weights, how long it took).

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

/// One metrics line of a training actor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActorMetrics {
    /// The actor's id.
    pub id: u32,
    /// The training instance it steps.
    pub instance: u32,
    /// Frames sent in all.
    pub frames: u64,
    /// Frames per second since the previous line.
    pub frames_per_s: f64,
    /// Mean time one chunk's put took since the previous line, in milliseconds (`Block` waits
    /// when the learner's queue is full, so this is backpressure as the actor feels it).
    pub chunk_send_ms: f64,
    /// The weights version it acts with.
    pub weights_version: u64,
    /// Seconds since it last applied new weights.
    pub weights_age_s: f64,
    /// Credit and weights messages refused so far.
    pub refused: (u64, u64),
}

/// How often a line is published.
pub(crate) const EVERY: Duration = Duration::from_secs(2);

/// Accumulates between two lines.
pub(crate) struct MetricsClock {
    last_line: Instant,
    frames_at_last_line: u64,
    send_time: Duration,
    sends: u32,
    weights_at: Instant,
}

impl MetricsClock {
    /// A clock whose first line is due at once (a watcher sees a new actor without waiting).
    pub(crate) fn new() -> Self {
        let now = Instant::now();
        Self {
            last_line: now.checked_sub(EVERY).unwrap_or(now),
            frames_at_last_line: 0,
            send_time: Duration::ZERO,
            sends: 0,
            weights_at: now,
        }
    }

    /// A chunk's put took `took`.
    pub(crate) fn sent(&mut self, took: Duration) {
        self.send_time += took;
        self.sends += 1;
    }

    /// New weights were applied now.
    pub(crate) fn weights_applied(&mut self) {
        self.weights_at = Instant::now();
    }

    /// The next line, if one is due: `(frames, weights_version, refused)` fill in the rest.
    pub(crate) fn line_if_due(
        &mut self,
        id: u32,
        instance: u32,
        frames: u64,
        version: u64,
        refused: (u64, u64),
    ) -> Option<ActorMetrics> {
        let now = Instant::now();
        let elapsed = now.duration_since(self.last_line);
        if elapsed < EVERY {
            return None;
        }
        let line = ActorMetrics {
            id,
            instance,
            frames,
            frames_per_s: (frames - self.frames_at_last_line) as f64 / elapsed.as_secs_f64(),
            chunk_send_ms: if self.sends == 0 {
                0.0
            } else {
                self.send_time.as_secs_f64() * 1e3 / f64::from(self.sends)
            },
            weights_version: version,
            weights_age_s: now.duration_since(self.weights_at).as_secs_f64(),
            refused,
        };
        *self = Self {
            last_line: now,
            frames_at_last_line: frames,
            send_time: Duration::ZERO,
            sends: 0,
            weights_at: self.weights_at,
        };
        Some(line)
    }
}

/// The eval actor's line, after each evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalMetrics {
    /// The eval actor's id.
    pub id: u32,
    /// Evaluations done (each over every train and test instance).
    pub evaluations: u64,
    /// The learner's frames when the evaluated weights were published.
    pub frames: u64,
    /// The evaluated weights' version.
    pub weights_version: u64,
    /// Seconds the evaluation took.
    pub seconds: f64,
    /// Whether these were the run's last weights.
    pub last: bool,
}
