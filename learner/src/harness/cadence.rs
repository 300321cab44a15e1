//! Periodic duties counted in frames (metrics lines, evaluations, checkpoints) and the frame-rate
//! clock of the metrics lines.

use std::time::Instant;

/// A duty due every `every` frames: at the first multiple of `every` past the frames it started
/// from, then at the next multiple past the frames it last fired at (frames arriving in chunks
/// skip the multiples they jump over; frames arriving one at a time fire at every multiple).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cadence {
    every: u64,
    next: u64,
}

impl Cadence {
    /// Every `every` frames (at least 1), for a run at `frames` now.
    pub fn new(every: u64, frames: u64) -> Self {
        let every = every.max(1);
        Self {
            every,
            next: (frames / every + 1) * every,
        }
    }

    /// Whether the duty is due at `frames`; if so, the next one is scheduled.
    pub fn due(&mut self, frames: u64) -> bool {
        if frames < self.next {
            return false;
        }
        self.next = (frames / self.every + 1) * self.every;
        true
    }
}

/// Frames per second between successive metrics lines.
#[derive(Debug, Clone, Copy)]
pub struct RateClock {
    since: Instant,
    frames: u64,
}

/// One interval of a [`RateClock`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lap {
    /// Frames per second over the interval.
    pub fps: f64,
    /// The interval's length in seconds (never zero).
    pub seconds: f64,
}

impl RateClock {
    /// A clock starting now at `frames`.
    pub fn new(frames: u64) -> Self {
        Self {
            since: Instant::now(),
            frames,
        }
    }

    /// The rate since the last lap (or the start), and restart the interval at `frames`.
    pub fn lap(&mut self, frames: u64) -> Lap {
        let seconds = self.since.elapsed().as_secs_f64().max(1e-9);
        let lap = Lap {
            fps: frames.saturating_sub(self.frames) as f64 / seconds,
            seconds,
        };
        *self = Self::new(frames);
        lap
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_frame_at_a_time_fires_at_every_multiple() {
        let mut c = Cadence::new(5, 0);
        let fired: Vec<u64> = (1..=21).filter(|&f| c.due(f)).collect();
        assert_eq!(fired, vec![5, 10, 15, 20]);
    }

    #[test]
    fn chunks_fire_once_and_skip_what_they_jump_over() {
        let mut c = Cadence::new(100, 250);
        assert!(!c.due(299));
        assert!(c.due(530));
        assert!(!c.due(599));
        assert!(c.due(600));
    }

    #[test]
    fn a_lap_counts_the_frames_since_the_last() {
        let mut clock = RateClock::new(10);
        let lap = clock.lap(10);
        assert_eq!(lap.fps, 0.0);
        assert!(lap.seconds > 0.0);
        assert!(clock.lap(1_000).fps > 0.0);
    }
}
