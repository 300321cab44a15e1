//! The window of recent training returns per training instance: what the progress display and the
//! metrics' `charts/return/<instance>` show. One definition for every loop and the actor.

use std::collections::{BTreeMap, VecDeque};

/// How many of the latest episodes each instance's mean covers.
pub const RECENT_EPISODES: usize = 10;

/// The last [`RECENT_EPISODES`] returns of each training instance.
#[derive(Debug, Clone, PartialEq)]
pub struct RecentReturns {
    names: Vec<String>,
    windows: Vec<VecDeque<f64>>,
}

impl RecentReturns {
    /// Empty windows for the instances `names` (the run's `env.train`, in order).
    pub fn new(names: Vec<String>) -> Self {
        let windows = vec![VecDeque::with_capacity(RECENT_EPISODES + 1); names.len()];
        Self { names, windows }
    }

    /// Record a finished episode's return on instance `i` (ignored if `i` is not an instance).
    pub fn push(&mut self, i: usize, episode_return: f64) {
        if let Some(w) = self.windows.get_mut(i) {
            w.push_back(episode_return);
            if w.len() > RECENT_EPISODES {
                w.pop_front();
            }
        }
    }

    /// The mean of instance `i`'s window, if it has any episode.
    pub fn mean(&self, i: usize) -> Option<f64> {
        let w = self.windows.get(i)?;
        (!w.is_empty()).then(|| w.iter().sum::<f64>() / w.len() as f64)
    }

    /// `(instance, mean)` of every instance with an episode, in the run's order.
    pub fn means(&self) -> Vec<(String, f64)> {
        (0..self.names.len())
            .filter_map(|i| self.mean(i).map(|m| (self.names[i].clone(), m)))
            .collect()
    }

    /// The same means keyed by instance, as the metrics line holds them.
    pub fn by_instance(&self) -> BTreeMap<String, f64> {
        self.means().into_iter().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mean_covers_the_last_ten_episodes_of_each_instance() {
        let mut r = RecentReturns::new(vec!["a".into(), "b".into()]);
        assert_eq!(r.means(), vec![]);
        for k in 0..15 {
            r.push(0, f64::from(k));
        }
        r.push(1, 2.0);
        r.push(7, 100.0); // not an instance: ignored
        assert_eq!(r.mean(0), Some((5..15).sum::<i32>() as f64 / 10.0));
        assert_eq!(r.means(), vec![("a".into(), 9.5), ("b".into(), 2.0)]);
        assert_eq!(r.by_instance().len(), 2);
    }
}
