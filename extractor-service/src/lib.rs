//! # orla-extractor: objects from pixels, without labels
//!
//! ORLA's policy sees only what this crate finds (paper §3.1). The pipeline, one module a stage:
//!
//! 1. [`dataset`]: frames from random-policy episodes on each training instance, on disk, split
//!    into train and validation. Gold objects are stored beside them, only ever read to *measure*.
//! 2. [`expert`]: one unsupervised expert per training instance, an Attention U-Net whose K masks
//!    are pulled toward Gaussians around their soft-argmax centres, trained to recompose the frame.
//! 3. [`detector`]: one small single-shot detector for the whole domain, trained from scratch on
//!    the union of the experts' labels; it finds a variable number of objects.
//! 4. [`kmeans`]: object types by k-means over appearance, k = the domain's number of types.
//! 5. [`metrics`]: precision, recall, centre error, type accuracy and count accuracy against gold.
//! 6. [`service`]: the extractor as a Zenoh queryable that batches frames from many actors.
//!
//! [`label`] turns expert centres into boxes, [`stages`] runs each stage of a pipeline (and all
//! of them) on the artefacts of the ones before, [`suite`] says which instances a pipeline is for
//! (a domain's, or explicit specs such as `ocatari:Pong`), [`model`] loads whichever extractor a
//! directory holds, and [`layout`] says where each stage's artefacts live.
//!
//! Every stage exchanges [`Detection`]s: a centre and box in pixels, a type and a score.

pub mod agent;
pub mod dataset;
pub mod detector;
pub mod error;
pub mod expert;
pub mod kmeans;
pub mod label;
pub mod layout;
pub mod metrics;
pub mod model;
pub mod service;
pub mod stages;
pub mod suite;
pub mod types;

pub use detector::{Detector, DetectorConfig};
pub use error::ExtractorError;
pub use kmeans::{appearance, KMeans};
pub use metrics::{evaluate, Report, TypeRecall};
pub use types::{dominant_color, Detection};
