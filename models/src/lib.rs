//! # orla-models: the networks of ORLA on candle
//!
//! See each module's doc. Read `../shared/notes/candle-cpu.md` before adding an op: several candle
//! ops silently lose gradients, and every model here has a test that each trainable variable
//! receives a non-zero gradient.
