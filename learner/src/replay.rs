//! Experience replay: one bounded ring buffer per training instance (paper §3.3, Training Details).
//!
//! Keeping instances apart means a batch can be drawn from each instance in turn, so an instance
//! with long episodes (one ball) does not crowd out the others in what the network learns from.

use std::collections::VecDeque;

use rand::Rng;

use crate::state::Obs;

/// One stored `(s, a, G, γᵐ, s')`: with n-step returns, `reward` is the discounted sum of the next
/// `m ≤ n` rewards, `next_obs` the state `m` steps later and `discount` the factor of its
/// bootstrapped value (`γᵐ`, or 0 when the episode terminated within those steps; truncation by the
/// step limit is not terminal and still bootstraps).
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// State.
    pub obs: Obs,
    /// Action taken.
    pub action: usize,
    /// Discounted sum of the rewards up to `next_obs`.
    pub reward: f32,
    /// Factor of `max_a Q(next_obs, a)` in the target: `γᵐ`, or 0 after a termination.
    pub discount: f32,
    /// The state `m` steps later.
    pub next_obs: Obs,
}

/// Turns the one-step experience of an episode into n-step transitions (n = 1 gives plain DQN).
#[derive(Debug, Clone)]
pub struct NStep {
    n: usize,
    gamma: f32,
    pending: VecDeque<(Obs, usize, f32)>,
}

impl NStep {
    /// An accumulator of `n`-step returns with discount `gamma`.
    pub fn new(n: usize, gamma: f64) -> Self {
        Self {
            n: n.max(1),
            gamma: gamma as f32,
            pending: VecDeque::new(),
        }
    }

    /// Record the step `(obs, action, reward) → next_obs`; appends to `out` every transition that is
    /// now complete: the oldest pending one once `n` steps are known, and all of them when the
    /// episode ends (`terminated`: no bootstrap; `truncated`: bootstrap from `next_obs`).
    pub fn push(
        &mut self,
        (obs, action, reward): (Obs, usize, f32),
        next_obs: &Obs,
        terminated: bool,
        truncated: bool,
        out: &mut Vec<Transition>,
    ) {
        self.pending.push_back((obs, action, reward));
        if self.pending.len() == self.n {
            self.emit_front(next_obs, terminated, out);
        }
        if terminated || truncated {
            while !self.pending.is_empty() {
                self.emit_front(next_obs, terminated, out);
            }
        }
    }

    fn emit_front(&mut self, next_obs: &Obs, terminated: bool, out: &mut Vec<Transition>) {
        let m = self.pending.len();
        let mut g = 0.0;
        for (k, (_, _, r)) in self.pending.iter().enumerate() {
            g += self.gamma.powi(k as i32) * r;
        }
        let Some((obs, action, _)) = self.pending.pop_front() else {
            return;
        };
        out.push(Transition {
            obs,
            action,
            reward: g,
            discount: if terminated { 0.0 } else { self.gamma.powi(m as i32) },
            next_obs: next_obs.clone(),
        });
    }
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

    /// Whether some instance's buffer holds `min_len` transitions and `alive` says yes.
    pub fn has_ready(&self, min_len: usize, alive: impl Fn(usize) -> bool) -> bool {
        (0..self.buffers.len()).any(|i| self.buffers[i].len() >= min_len.max(1) && alive(i))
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
            discount: 0.99,
            next_obs: Obs::Graph(Graph::default()),
        }
    }

    fn g(v: f32) -> Obs {
        Obs::Graph(Graph {
            num_nodes: 1,
            feature_dim: 1,
            features: vec![v],
        })
    }

    #[test]
    fn n_step_returns_discount_and_stop_at_terminations() {
        let mut ns = NStep::new(3, 0.5);
        let mut out = Vec::new();
        // Steps s0 -> s1 -> s2 -> s3 -> s4 (terminal) with rewards 1, 2, 4, 8.
        for (i, r) in [1.0, 2.0, 4.0, 8.0].into_iter().enumerate() {
            let term = i == 3;
            ns.push((g(i as f32), i, r), &g(i as f32 + 1.0), term, false, &mut out);
        }
        let got: Vec<(usize, f32, f32, Obs)> = out
            .iter()
            .map(|t| (t.action, t.reward, t.discount, t.next_obs.clone()))
            .collect();
        assert_eq!(
            got,
            vec![
                (0, 1.0 + 0.5 * 2.0 + 0.25 * 4.0, 0.125, g(3.0)),
                (1, 2.0 + 0.5 * 4.0 + 0.25 * 8.0, 0.0, g(4.0)),
                (2, 4.0 + 0.5 * 8.0, 0.0, g(4.0)),
                (3, 8.0, 0.0, g(4.0)),
            ]
        );
        // Truncation bootstraps from the last state with the discount of the steps actually taken.
        let mut out = Vec::new();
        ns.push((g(0.0), 0, 1.0), &g(1.0), false, false, &mut out);
        ns.push((g(1.0), 1, 1.0), &g(2.0), false, true, &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!((out[0].reward, out[0].discount), (1.5, 0.25));
        assert_eq!((out[1].reward, out[1].discount), (1.0, 0.5));
        // n = 1 is plain one-step DQN.
        let mut one = NStep::new(1, 0.9);
        let mut out = Vec::new();
        one.push((g(0.0), 2, 3.0), &g(1.0), false, false, &mut out);
        assert_eq!((out[0].reward, out[0].discount, out[0].action), (3.0, 0.9, 2));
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
