//! # orla-campaign: experiments as campaigns
//!
//! A campaign file lists cells (a config, overrides, seeds). [`sweep`] runs every job without
//! results and writes each finished job's records under `docs/results/<campaign>/`; the report
//! reads those records back through the run-record types of `orla_learner::records`.
//!
//! - [`spec`]: the campaign file and its jobs.
//! - [`sweep`]: running jobs, skipping finished ones, writing and committing their records.
//! - [`results`]: a campaign's records read back, by cell.
//! - [`stats`]: IQM, stratified-bootstrap intervals and probability of improvement, as rliable.
//! - [`report`] and [`figure`]: the Markdown page and its SVG figures; [`progress`]: what is
//!   left of the campaign and what it costs.

pub mod claims;
pub mod figure;
pub mod progress;
pub mod report;
pub mod results;
pub mod spec;
pub mod stats;
pub mod sweep;

pub use spec::{Campaign, Cell, Job};
pub use sweep::{sweep, JobOutcome, SweepEvent, SweepOptions};

/// Why a campaign could not be read or run.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not TOML, or an unknown key.
    #[error("campaign {origin}: {message}")]
    Parse {
        /// The file.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A value that is not allowed.
    #[error("campaign {origin}: {what}")]
    Invalid {
        /// The file.
        origin: String,
        /// What is wrong.
        what: String,
    },
    /// A job failed.
    #[error("job {job}: {reason}")]
    Job {
        /// The job (`<cell>/seed<k>`).
        job: String,
        /// What failed.
        reason: String,
    },
    /// Reading a run's records.
    #[error(transparent)]
    Records(#[from] orla_learner::LearnerError),
}
