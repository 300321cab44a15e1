//! Experience replay: one bounded ring buffer per training instance (paper §3.3, Training Details).
//!
//! Keeping instances apart means a batch can be drawn from each instance in turn, so an instance
//! with long episodes (one ball) does not crowd out the others in what the network learns from.

use rand::Rng;

use crate::state::Obs;

/// One stored `(s, a, r, s', terminated)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// State.
    pub obs: Obs,
    /// Action taken.
    pub action: usize,
    /// Reward received.
    pub reward: f32,
    /// `next_obs` is terminal (no bootstrap). Truncation by the step limit is not terminal.
    pub terminated: bool,
    /// Next state.
    pub next_obs: Obs,
}

/// A ring buffer of transitions with uniform sampling.
#[derive(Debug, Clone)]
pub struct Replay {
    capacity: usize,
    items: Vec<Transition>,
    next: usize,
    pushed: u64,
}

impl Replay {
    /// An empty buffer holding at most `capacity` transitions (the oldest are overwritten).
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            items: Vec::new(),
            next: 0,
            pushed: 0,
        }
    }

    /// Add a transition, overwriting the oldest when full.
    pub fn push(&mut self, t: Transition) {
        if self.items.len() < self.capacity {
            self.items.push(t);
        } else {
            self.items[self.next] = t;
        }
        self.next = (self.next + 1) % self.capacity;
        self.pushed += 1;
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether nothing is held.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Capacity.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Transitions pushed since creation (including overwritten ones).
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// `n` transitions drawn uniformly with replacement (empty if the buffer is).
    pub fn sample<'a>(&'a self, n: usize, rng: &mut impl Rng) -> Vec<&'a Transition> {
        if self.items.is_empty() {
            return Vec::new();
        }
        (0..n)
            .map(|_| &self.items[rng.random_range(0..self.items.len())])
            .collect()
    }
}

/// One buffer per training instance, and the round-robin choice of which one the next update draws
/// from.
#[derive(Debug, Clone)]
pub struct InstanceReplays {
    buffers: Vec<Replay>,
    turn: usize,
}

impl InstanceReplays {
    /// `instances` empty buffers of `capacity` each.
    pub fn new(instances: usize, capacity: usize) -> Self {
        Self {
            buffers: (0..instances).map(|_| Replay::new(capacity)).collect(),
            turn: 0,
        }
    }

    /// The buffer of instance `i`.
    pub fn buffer(&self, i: usize) -> &Replay {
        &self.buffers[i]
    }

    /// Add a transition to instance `i`'s buffer.
    pub fn push(&mut self, i: usize, t: Transition) {
        self.buffers[i].push(t);
    }

    /// Number of instances.
    pub fn instances(&self) -> usize {
        self.buffers.len()
    }

    /// The next instance, round-robin, among those whose buffer holds at least `min_len`
    /// transitions and for which `alive` says yes; `None` if there is none.
    pub fn next_instance(&mut self, min_len: usize, alive: impl Fn(usize) -> bool) -> Option<usize> {
        let n = self.buffers.len();
        for k in 0..n {
            let i = (self.turn + k) % n;
            if self.buffers[i].len() >= min_len.max(1) && alive(i) {
                self.turn = (i + 1) % n;
                return Some(i);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use orla_envs::symbolic::Graph;
    use rand::SeedableRng;

    fn t(r: f32) -> Transition {
        Transition {
            obs: Obs::Graph(Graph::default()),
            action: 0,
            reward: r,
            terminated: false,
            next_obs: Obs::Graph(Graph::default()),
        }
    }

    #[test]
    fn ring_overwrites_the_oldest() {
        let mut r = Replay::new(3);
        for i in 0..5 {
            r.push(t(i as f32));
        }
        assert_eq!((r.len(), r.pushed()), (3, 5));
        let mut rewards: Vec<f32> = r.items.iter().map(|x| x.reward).collect();
        rewards.sort_by(f32::total_cmp);
        assert_eq!(rewards, [2.0, 3.0, 4.0]);
        let mut rng = rand::rngs::SmallRng::seed_from_u64(0);
        assert!(r.sample(100, &mut rng).iter().all(|x| x.reward >= 2.0));
        assert!(Replay::new(4).sample(8, &mut rng).is_empty());
    }

    #[test]
    fn instances_are_taken_round_robin_skipping_empty_and_dead_ones() {
        let mut rs = InstanceReplays::new(3, 10);
        assert_eq!(rs.next_instance(1, |_| true), None);
        rs.push(0, t(0.0));
        rs.push(2, t(0.0));
        let order: Vec<_> = (0..4).map(|_| rs.next_instance(1, |_| true).unwrap()).collect();
        assert_eq!(order, [0, 2, 0, 2]);
        rs.push(1, t(0.0));
        let order: Vec<_> = (0..3).map(|_| rs.next_instance(1, |i| i != 2).unwrap()).collect();
        assert_eq!(order, [0, 1, 0]);
    }
}
