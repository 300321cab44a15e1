//! Where each stage of a domain's extractor pipeline keeps its artefacts.
//!
//! Why this file exists: the stages run as separate commands (and the one-command pipeline skips
//! those whose artefacts exist), so they must agree on one directory layout:
//!
//! ```text
//! <root>/data/                 the dataset (see crate::dataset)
//! <root>/experts/<slug>/       expert.safetensors, expert.json, report.json
//! <root>/labels/<slug>.jsonl   the expert's labels of its instance's training frames
//! <root>/model/                detector.safetensors, detector.json, types.json, agent.json:
//!                              the extractor that actors and the service load;
//!                              evaluation.json: its figures against gold on the suite
//! ```
//!
//! The default root of a domain is `runs/extractor/<domain>`.

use std::path::{Path, PathBuf};

/// The artefact paths under one pipeline root.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    root: PathBuf,
}

impl Layout {
    /// The layout under `root`.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// `runs/extractor/<domain>`.
    pub fn default_root(domain: &str) -> PathBuf {
        PathBuf::from("runs").join("extractor").join(domain)
    }

    /// The root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The dataset directory.
    pub fn data(&self) -> PathBuf {
        self.root.join("data")
    }

    /// The directory of instance `slug`'s expert.
    pub fn expert(&self, slug: &str) -> PathBuf {
        self.root.join("experts").join(slug)
    }

    /// The label file of instance `slug`.
    pub fn labels(&self, slug: &str) -> PathBuf {
        self.root.join("labels").join(format!("{slug}.jsonl"))
    }

    /// The domain's extractor (detector and types).
    pub fn model(&self) -> PathBuf {
        self.root.join("model")
    }
}
