//! The [`Env`] trait every domain implements, and the step result.

use crate::{DomainInfo, EnvSpec, Frame, FrameSize, GoldObject};

/// What one step returned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The reward of this transition.
    pub reward: f32,
    /// The episode ended by the domain's rules (bootstrapping must stop here).
    pub terminated: bool,
    /// The episode was cut by the step limit (not a terminal state of the MDP).
    pub truncated: bool,
}

impl Step {
    /// Whether the episode is over, for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Misuse of an environment.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EnvError {
    /// The action index is not in the domain's action set.
    #[error("action {action} is out of range for `{domain}` ({num_actions} actions)")]
    InvalidAction {
        /// The domain.
        domain: &'static str,
        /// The action given.
        action: usize,
        /// Number of actions.
        num_actions: usize,
    },
    /// `step` was called after the episode ended, or before the first `reset`.
    #[error("`{domain}` stepped with no episode running: call reset first")]
    NotRunning {
        /// The domain.
        domain: &'static str,
    },
    /// The oracle was asked for on an environment that has none (an external environment).
    #[error("`{spec}` has no scripted oracle (for the normalised score, give `best_return=R` in its spec)")]
    NoOracle {
        /// The instance, as a spec string.
        spec: String,
    },
    /// An external environment's process failed, answered out of protocol or did not answer.
    #[error("external environment `{spec}`: {reason}")]
    External {
        /// The instance, as a spec string.
        spec: String,
        /// What went wrong, with the process's exit status and last stderr lines where known.
        reason: String,
    },
}

/// One instance of a domain: seeded per episode, rendered on demand, with its gold objects and a
/// scripted oracle that reads the gold state.
///
/// The state after `reset(seed)` and any sequence of actions is a pure function of the seed and the
/// actions: the whole episode is reproducible.
pub trait Env: Send {
    /// The static description of the domain (actions, types, parameters, suites).
    fn info(&self) -> &'static DomainInfo;

    /// The spec this instance was built from.
    fn spec(&self) -> &EnvSpec;

    /// The size of rendered frames.
    fn frame_size(&self) -> FrameSize;

    /// Start a new episode whose random draws all come from `seed`. Only an external
    /// environment can fail here (its process is gone or broke the protocol).
    fn reset(&mut self, seed: u64) -> Result<(), EnvError>;

    /// Apply `action`. Errors for an action out of range or when no episode is running.
    fn step(&mut self, action: usize) -> Result<Step, EnvError>;

    /// Steps taken in the current episode.
    fn steps(&self) -> u32;

    /// Append the gold objects of the current state to `out`, in draw order.
    fn objects(&self, out: &mut Vec<GoldObject>);

    /// The action the scripted oracle takes in the current state; `None` for an environment
    /// with no scripted oracle (an external one).
    fn oracle_action(&mut self) -> Option<usize>;

    /// The return the normalised score calls 1 when the environment has no oracle to measure it
    /// (an external environment's `best_return`); `None` for the built-in domains.
    fn best_return(&self) -> Option<f64> {
        None
    }

    /// Draw the current state into `frame` (which must have [`Env::frame_size`]).
    fn render(&self, frame: &mut Frame) {
        let mut objects = Vec::with_capacity(8);
        self.objects(&mut objects);
        let info = self.info();
        crate::frame::draw_objects(frame, info.background, info.sprites, &objects);
    }

    /// A new frame with the current state drawn.
    fn render_new(&self) -> Frame {
        let mut frame = Frame::new(self.frame_size());
        self.render(&mut frame);
        frame
    }

    /// Number of actions.
    fn num_actions(&self) -> usize {
        self.info().action_names.len()
    }
}
