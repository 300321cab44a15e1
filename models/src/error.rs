//! The crate's one error type.
//!
//! Forward passes return `candle_core::Result` like every candle module, so they compose with
//! candle's own layers; everything that touches names, files or optimiser state (initialisation,
//! weights I/O, Adam) returns [`ModelError`], whose variants name the tensor at fault so a learner
//! can log a useful line when a checkpoint or a broadcast weight set does not fit the model.

/// Everything that can go wrong in `orla-models` outside a plain tensor op.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A candle op failed (shape error in a forward pass, a bad `Var::set`, ...).
    #[error(transparent)]
    Candle(#[from] candle_core::Error),

    /// Bytes that should hold a safetensors file could not be parsed or written.
    #[error("safetensors: {0}")]
    Safetensors(#[from] safetensors::SafeTensorError),

    /// A tensor the model (or optimiser) expects is absent from the loaded data.
    #[error("tensor `{name}` is missing")]
    MissingTensor {
        /// The variable's name, e.g. `encoder.gat0.lin.weight`.
        name: String,
    },

    /// The loaded data holds a tensor the model (or optimiser) does not have.
    #[error("unexpected tensor `{name}`: the model has no variable of that name")]
    UnexpectedTensor {
        /// The name found in the data.
        name: String,
    },

    /// A tensor has the right name but the wrong shape.
    #[error("tensor `{name}` has shape {found:?}, expected {expected:?}")]
    ShapeMismatch {
        /// The variable's name.
        name: String,
        /// The shape of the variable in the model.
        expected: Vec<usize>,
        /// The shape found in the data.
        found: Vec<usize>,
    },

    /// A tensor has the right name but the wrong element type.
    #[error("tensor `{name}` has dtype {found}, expected {expected}")]
    DTypeMismatch {
        /// The variable's name.
        name: String,
        /// The dtype of the variable in the model, e.g. `F32`.
        expected: String,
        /// The dtype found in the data.
        found: String,
    },

    /// `reseed` found a variable whose name matches none of its initialisation rules.
    #[error("no initialisation rule for variable `{name}` (shape {shape:?}); see `orla_models::init`")]
    NoInitRule {
        /// The variable's name.
        name: String,
        /// Its shape.
        shape: Vec<usize>,
    },

    /// A configuration value is out of range (e.g. `hidden` not divisible by `heads`).
    #[error("invalid config: {0}")]
    InvalidConfig(String),

    /// Saved optimiser state is malformed (bad or missing metadata).
    #[error("invalid optimiser state: {0}")]
    InvalidState(String),
}

impl From<ModelError> for candle_core::Error {
    fn from(e: ModelError) -> Self {
        match e {
            ModelError::Candle(e) => e,
            other => candle_core::Error::msg(other),
        }
    }
}
