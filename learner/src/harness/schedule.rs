//! The update schedule: how many updates the frames seen pay for. One type, used by the serial
//! loop (one frame at a time) and the distributed learner (frames arriving in chunks), so that a
//! run's replay ratio is the same in both.
//!
//! After `learning_starts` frames, one update per `train_every` frames: the update of frame `f`
//! (counted from the start of this process) is due when `f ≥ learning_starts` and
//! `f mod train_every = 0`. A resumed run counts from where it resumed, so it refills its replay
//! buffers for `learning_starts` frames before updating again.

use crate::config::DqnConfig;

/// When updates are due, for a run that started (or resumed) at `frames0` frames and `updates0`
/// updates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UpdateSchedule {
    learning_starts: u64,
    train_every: u64,
    learn: bool,
    frames0: u64,
    updates0: u64,
}

impl UpdateSchedule {
    /// The schedule of `dqn` for a run starting at frame 0 with no update; `learn` false (the
    /// random method) never asks for an update.
    pub fn new(dqn: &DqnConfig, learn: bool) -> Self {
        Self {
            learning_starts: dqn.learning_starts,
            train_every: dqn.train_every.max(1),
            learn,
            frames0: 0,
            updates0: 0,
        }
    }

    /// The same schedule for a run resumed at `frames0` frames with `updates0` updates done.
    pub fn resumed(self, frames0: u64, updates0: u64) -> Self {
        Self {
            frames0,
            updates0,
            ..self
        }
    }

    /// Updates due in all (those before the resume included) once `frames` frames are seen.
    pub fn due(&self, frames: u64) -> u64 {
        let f = frames.saturating_sub(self.frames0);
        if !self.learn || f < self.learning_starts.max(1) {
            return self.updates0;
        }
        self.updates0 + f / self.train_every - self.learning_starts.saturating_sub(1) / self.train_every
    }

    /// Whether the frame that brought the count to `frames` is one that asks for an update (the
    /// serial loop's test, taken once per frame).
    pub fn update_at(&self, frames: u64) -> bool {
        frames > self.frames0 && self.due(frames) > self.due(frames - 1)
    }

    /// The frames the run may have produced once `updates` updates are done: those paid for
    /// (`learning_starts`, then `train_every` per update done and one more) plus `ahead` of slack,
    /// at most `total`. What the distributed learner's credit allows; without learning, `total`.
    pub fn frames_allowed(&self, updates: u64, ahead: u64, total: u64) -> u64 {
        if !self.learn {
            return total;
        }
        let paid = updates.saturating_sub(self.updates0) + 1;
        (self.frames0 + self.learning_starts + paid * self.train_every + ahead).min(total)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dqn(learning_starts: u64, train_every: u64) -> DqnConfig {
        DqnConfig {
            learning_starts,
            train_every,
            ..DqnConfig::default()
        }
    }

    /// The serial loop's rule as it was written before the schedule existed.
    fn serial_rule(frames: u64, learning_starts: u64, train_every: u64) -> bool {
        frames >= learning_starts && frames.is_multiple_of(train_every)
    }

    #[test]
    fn serial_and_distributed_agree_frame_by_frame() {
        for (ls, te) in [(0, 1), (1, 1), (1000, 4), (1001, 4), (3, 7), (64, 64), (5, 1), (0, 3)] {
            let s = UpdateSchedule::new(&dqn(ls, te), true);
            let mut serial_updates = 0;
            for f in 1..=3000u64 {
                if s.update_at(f) {
                    serial_updates += 1;
                }
                assert_eq!(s.update_at(f), serial_rule(f, ls, te), "frame {f}, ls {ls}, te {te}");
                // The distributed learner, given the same frames in one go, owes the same count.
                assert_eq!(s.due(f), serial_updates, "frame {f}, ls {ls}, te {te}");
            }
        }
    }

    #[test]
    fn chunked_arrivals_owe_what_single_frames_do() {
        let s = UpdateSchedule::new(&dqn(100, 4), true);
        let mut frames = 0;
        let mut done = 0;
        for chunk in [1u64, 63, 64, 7, 200, 1, 1, 512] {
            frames += chunk;
            done = done.max(s.due(frames));
        }
        let single = (1..=frames).filter(|&f| s.update_at(f)).count() as u64;
        assert_eq!(done, single);
    }

    #[test]
    fn a_resumed_run_refills_before_updating_again() {
        let s = UpdateSchedule::new(&dqn(100, 4), true).resumed(10_000, 2_475);
        assert_eq!(s.due(10_000), 2_475);
        assert_eq!(s.due(10_099), 2_475);
        assert_eq!(s.due(10_100), 2_476);
        assert!(!s.update_at(10_000));
        assert!(s.update_at(10_100));
    }

    #[test]
    fn without_learning_nothing_is_due_and_everything_is_allowed() {
        let s = UpdateSchedule::new(&dqn(10, 2), false);
        assert_eq!(s.due(1_000), 0);
        assert_eq!(s.frames_allowed(0, 50, 9_999), 9_999);
    }

    #[test]
    fn credit_pays_learning_starts_then_train_every_per_update() {
        let s = UpdateSchedule::new(&dqn(1000, 4), true);
        assert_eq!(s.frames_allowed(0, 256, 1 << 40), 1000 + 4 + 256);
        assert_eq!(s.frames_allowed(10, 256, 1 << 40), 1000 + 44 + 256);
        assert_eq!(s.frames_allowed(10, 256, 1200), 1200);
    }
}
