//! The extractor's typed errors: each names the file, field or value at fault.

use std::path::PathBuf;

/// Everything that can go wrong in the extractor pipeline.
#[derive(Debug, thiserror::Error)]
pub enum ExtractorError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A file exists but its content is not what the format says.
    #[error("{path}: {what}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the field and value.
        what: String,
    },
    /// A caller passed a value the stage cannot use.
    #[error("invalid {field}: {what}")]
    Invalid {
        /// The parameter.
        field: &'static str,
        /// Why, with the value.
        what: String,
    },
    /// The extractor service refused a request (e.g. frames of another size than its model's).
    #[error("{key} refused the frames: {why}")]
    Refused {
        /// The service's key expression.
        key: String,
        /// The service's reason.
        why: String,
    },
    /// No extractor service answered a request in time.
    #[error("no extractor answered on {key} within {waited:?} (is `orla extractor serve` running?)")]
    NoAnswer {
        /// The service's key expression.
        key: String,
        /// How long the request waited.
        waited: std::time::Duration,
    },
    /// A stage's input is missing or unreadable; `hint` says which stage makes it, `source` why.
    #[error("{hint}")]
    Needs {
        /// What to run first.
        hint: String,
        /// The failure that revealed the missing input.
        #[source]
        source: Box<ExtractorError>,
    },
    /// A tensor operation failed (a shape bug, not bad input).
    #[error("tensor: {0}")]
    Candle(#[from] candle_core::Error),
    /// A model could not be saved or loaded.
    #[error("model: {0}")]
    Model(#[from] orla_models::ModelError),
}

impl ExtractorError {
    /// An [`ExtractorError::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    /// This error as the cause of an [`ExtractorError::Needs`] with `hint`.
    pub fn needs(self, hint: impl Into<String>) -> Self {
        Self::Needs {
            hint: hint.into(),
            source: Box::new(self),
        }
    }

    /// An [`ExtractorError::Invalid`].
    pub fn invalid(field: &'static str, what: impl Into<String>) -> Self {
        Self::Invalid {
            field,
            what: what.into(),
        }
    }
}
