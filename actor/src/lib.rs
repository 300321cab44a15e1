//! # orla-actor: the acting roles of the distributed runtime
//!
//! - A **training actor** steps one training instance of the run. It builds the state with the
//!   method's source (the same `orla_learner::state` sources as serial mode), acts ε-greedily with
//!   its local copy of the learner's newest weights (ε comes with them), and publishes experience
//!   chunks stamped with the weights version that chose the actions, on
//!   `orla/<run>/experience/<instance>/<actor>`. It sends a chunk only while the learner's credit
//!   allows (see `orla_learner::distributed`), so it waits rather than floods.
//! - An **eval actor** runs every train and test instance greedily, on the evaluation seeds of
//!   serial mode, each time the learner publishes weights past the next `train.eval_every`
//!   frames and for the run's last weights, and publishes one result per instance tagged with
//!   the frames the learner had seen.
//!
//! Both start from the `weights/latest` queryable, so a late or restarted actor acts with the
//! newest weights at once, and both hold a liveliness token `orla/<run>/alive/<role>/<id>` (an id
//! whose token is already up is refused). Both take credit and weights only from the live learner
//! incarnation ([`link`]); while no learner is up they wait and say so, for at most
//! `distributed.learner_timeout_s`.
//!
//! | module | job |
//! |---|---|
//! | `link` | the live learner incarnation, its credit and weights |
//! | `credit` | whether a chunk may be sent; which credit is plausible |
//! | `policy` | the local network and the weights applied |
//! | `train` | the training actor |
//! | `eval` | the eval actor |

mod credit;
mod eval;
mod link;
pub mod metrics;
mod policy;
mod train;

use std::time::{Duration, Instant};

use orla_envs::Env;
use orla_learner::config::{Resolved, TrainConfig};
use orla_learner::LearnerError;
use orla_proto::RunId;
use orla_transport::{Shutdown, TransportError};
use zenoh::Session;

/// Why an actor stopped.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// Building the environment, state source or network, or acting, failed.
    #[error(transparent)]
    Learner(#[from] LearnerError),
    /// Zenoh failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The run's extractor service refused this actor's frames (method `orla`).
    #[error("extractor service: {0}")]
    Extractor(#[from] orla_extractor::ExtractorError),
    /// No learner of the run was up for `distributed.learner_timeout_s`.
    #[error("no learner of run `{run}` for {waited_s} s (distributed.learner_timeout_s): giving up")]
    LearnerGone {
        /// The run id.
        run: String,
        /// The timeout.
        waited_s: u64,
    },
    /// Another process holds this role and id on the run.
    #[error("{role} id {id} is already up on this run: give each {role} its own --id")]
    DuplicateId {
        /// The role.
        role: &'static str,
        /// The id.
        id: u32,
    },
    /// The instance index is not one of the run's training instances.
    #[error("--instance {index}: the run trains {count} instances (0..{count})")]
    NoSuchInstance {
        /// The index asked for.
        index: usize,
        /// How many the config has.
        count: usize,
    },
}

/// Which acting role.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActorRole {
    /// Step training instance `instance` (an index into the config's `env.train`).
    Train {
        /// The instance.
        instance: usize,
    },
    /// Evaluate the run's train and test instances.
    Eval,
}

/// What an actor is asked to do.
#[derive(Debug, Clone)]
pub struct ActorSettings {
    /// The run's configuration (the same file as the learner's).
    pub resolved: Resolved,
    /// The run's key chunk.
    pub run_id: RunId,
    /// This actor's id (unique among the run's actors of its role).
    pub id: u32,
    /// Training or evaluation.
    pub role: ActorRole,
}

/// What a finished actor did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActorSummary {
    /// Environment frames stepped.
    pub frames: u64,
    /// Chunks (training) or eval results (eval) published.
    pub published: u64,
    /// Weights versions applied.
    pub weights_applied: u64,
    /// The version of the first weights applied.
    pub first_version: u64,
    /// Undecodable messages dropped.
    pub garbage: u64,
    /// `(credit, weights)` messages refused: not from the live learner, or out of bounds.
    pub refused: (u64, u64),
}

/// Act as `settings` say over `session` until the run ends or `shutdown` is set.
pub fn run(settings: &ActorSettings, session: &Session, shutdown: &Shutdown) -> Result<ActorSummary, ActorError> {
    match settings.role {
        ActorRole::Train { instance } => train::train(settings, instance, session, shutdown),
        ActorRole::Eval => eval::evaluate(settings, session, shutdown),
    }
}

/// How long to wait for a learner (`None`: for ever).
fn learner_timeout(cfg: &TrainConfig) -> Option<Duration> {
    Some(cfg.distributed.learner_timeout_s)
        .filter(|s| *s > 0)
        .map(Duration::from_secs)
}

/// Wait until the run's extractor service answers one of `env`'s frames (method `orla`): false if
/// the run stopped first, an error if the service refuses the frames (another frame size).
fn wait_for_extractor(session: &Session, run: &RunId, env: &dyn Env, shutdown: &Shutdown) -> Result<bool, ActorError> {
    use orla_extractor::ExtractorError;
    let mut client = orla_extractor::service::RemoteExtractor::new(session.clone(), run, Duration::from_secs(1));
    let set = orla_extractor::dataset::FrameSet::single(&env.render_new());
    let t0 = Instant::now();
    let mut warned = false;
    while !shutdown.is_triggered() {
        match client.detect(&set) {
            Ok(_) => return Ok(true),
            Err(ExtractorError::NoAnswer { .. }) => {}
            Err(e) => return Err(e.into()),
        }
        if !warned && t0.elapsed() > Duration::from_secs(5) {
            tracing::warn!(run = %run, "no extractor service answers yet: waiting (method `orla` reads `orla extractor serve`)");
            warned = true;
        }
        shutdown.wait_timeout(Duration::from_millis(100));
    }
    Ok(false)
}
