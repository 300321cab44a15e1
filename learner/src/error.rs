//! The learner's error type.

/// Anything that can stop training or evaluation.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// A tensor operation failed.
    #[error("tensor error: {0}")]
    Candle(#[from] candle_core::Error),
    /// Building, saving or loading a model failed.
    #[error("model error: {0}")]
    Model(#[from] orla_models::ModelError),
    /// The configuration was refused.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// An environment was misused or misnamed.
    #[error("environment error: {0}")]
    Env(#[from] orla_envs::EnvError),
    /// A spec string was refused.
    #[error(transparent)]
    Spec(#[from] orla_envs::SpecError),
    /// Reading or writing the run directory.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A checkpoint that does not fit what is asked of it.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The checkpoint folder.
        path: std::path::PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A line of a run record (metrics.jsonl, eval.jsonl) that does not read as its type.
    #[error("{path} line {line}: {reason}")]
    Record {
        /// The file.
        path: std::path::PathBuf,
        /// The line (from 1).
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// Zenoh: a session, declaration or send failed.
    #[error(transparent)]
    Transport(#[from] orla_transport::TransportError),
    /// Another learner holds the run id (its liveliness token is up): two learners would each
    /// think the actors theirs.
    #[error("run `{run}` already has a live learner (incarnation {incarnation}): stop it, or pick another run id")]
    RunTaken {
        /// The run id.
        run: String,
        /// The live learner's incarnation.
        incarnation: u64,
    },
    /// The run's budget is spent and its checkpoint written, but the eval actor's final results
    /// did not all come (`orla eval --checkpoint RUN_DIR` evaluates the checkpoint instead).
    #[error("the final evaluation is incomplete: {got} of {wanted} instances evaluated in {waited_s} s (distributed.final_eval_timeout_s); the checkpoint is written, `orla eval --checkpoint RUN_DIR` evaluates it")]
    FinalEvaluation {
        /// Instances evaluated.
        got: usize,
        /// Instances of the run.
        wanted: usize,
        /// The timeout.
        waited_s: u64,
    },
    /// A method or algorithm this build does not provide for the requested setting.
    #[error("{0}")]
    Unsupported(String),
}

/// Shorthand.
pub type Result<T, E = LearnerError> = std::result::Result<T, E>;

/// Attach a path to an I/O error.
pub(crate) fn io_err(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> LearnerError + '_ {
    move |source| LearnerError::Io {
        path: path.to_path_buf(),
        source,
    }
}
