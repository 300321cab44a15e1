//! A campaign file: the cells of an experiment (a config, its overrides, the seeds to run) and
//! where their records go. Parsed strictly (unknown keys refused), validated, and expanded into
//! one job per cell and seed.
//!
//! ```toml
//! [campaign]
//! name = "paper"                       # records under docs/results/<name>/ unless `results` says
//! final_episodes = 100                 # the final evaluation of every finished job
//!
//! [[cell]]
//! name = "column-balls/ggat-dqn"       # unique; `/` makes folders
//! config = "configs/column-balls/ggat-dqn.toml"
//! set = ["model.agent_relative=false"] # `--set` overrides, applied in order
//! seeds = [0, 1, 2, 3, 4]
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::CampaignError;

/// The `[campaign]` table.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CampaignInfo {
    /// The campaign's name: one path chunk of `[A-Za-z0-9_.-]`.
    pub name: String,
    /// Where the records go (committed). Default: `docs/results/<name>`.
    #[serde(default)]
    pub results: Option<PathBuf>,
    /// Where the run directories go (not committed). Default: `runs/campaigns/<name>`.
    #[serde(default)]
    pub runs: Option<PathBuf>,
    /// Episodes of the final evaluation on every train and test instance (paired seeds).
    #[serde(default = "default_final_episodes")]
    pub final_episodes: usize,
}

fn default_final_episodes() -> usize {
    100
}

/// One cell: a config with overrides, run once per seed.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cell {
    /// Unique within the campaign; may contain `/` (folders), otherwise `[A-Za-z0-9_.-]`.
    pub name: String,
    /// The config file, relative to the campaign file's folder's repository root (the working
    /// directory of `orla sweep`) or absolute.
    pub config: PathBuf,
    /// `section.key=value` overrides, applied after the file.
    #[serde(default)]
    pub set: Vec<String>,
    /// The seeds (`run.seed`) to run.
    pub seeds: Vec<u64>,
    /// How each job trains: `serial` (the default) or `distributed` (`orla train`'s in-process
    /// cluster of learner, actors and eval actor over Zenoh).
    #[serde(default)]
    pub runtime: Runtime,
}

/// How a job trains.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Runtime {
    /// `orla train --serial`.
    #[default]
    Serial,
    /// `orla train` (the one-process distributed cluster).
    Distributed,
}

/// A campaign file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Campaign {
    /// The campaign's settings.
    pub campaign: CampaignInfo,
    /// Its cells, in the order they run.
    #[serde(rename = "cell")]
    pub cells: Vec<Cell>,
    /// The paper's claims the report checks against the cells (`crate::claims`).
    #[serde(default, rename = "claim")]
    pub claims: Vec<crate::claims::Claim>,
}

/// One run of one cell with one seed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Job {
    /// The cell's name.
    pub cell: String,
    /// The config file.
    pub config: PathBuf,
    /// The cell's overrides, then `run.seed`.
    pub set: Vec<String>,
    /// The seed.
    pub seed: u64,
    /// How it trains.
    pub runtime: Runtime,
}

impl Job {
    /// `<cell>/seed<k>`: the job's folder under the results and the runs directories.
    pub fn slug(&self) -> PathBuf {
        Path::new(&self.cell).join(format!("seed{}", self.seed))
    }
}

fn valid_chunk(s: &str) -> bool {
    !s.is_empty()
        && s != "."
        && s != ".."
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-'))
}

impl Campaign {
    /// Read and validate a campaign file.
    pub fn load(path: &Path) -> Result<Self, CampaignError> {
        let text = std::fs::read_to_string(path).map_err(|source| CampaignError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Keep only the cells named in `names` (in the campaign's order), so that a sweep runs part
    /// of a campaign into the same records; an empty list keeps every cell. A name that is not a
    /// cell of the campaign is an error that lists the cells.
    pub fn only_cells(&mut self, names: &[String]) -> Result<(), CampaignError> {
        if names.is_empty() {
            return Ok(());
        }
        if let Some(unknown) = names.iter().find(|n| !self.cells.iter().any(|c| &c.name == *n)) {
            let known: Vec<&str> = self.cells.iter().map(|c| c.name.as_str()).collect();
            return Err(CampaignError::Invalid {
                origin: self.campaign.name.clone(),
                what: format!("no cell named {unknown:?}; its cells are {}", known.join(", ")),
            });
        }
        self.cells.retain(|c| names.contains(&c.name));
        Ok(())
    }

    /// Parse and validate campaign text (`origin` names it in errors).
    pub fn parse(text: &str, origin: &str) -> Result<Self, CampaignError> {
        let c: Campaign = toml::from_str(text).map_err(|e| CampaignError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        c.validate(origin)?;
        Ok(c)
    }

    fn validate(&self, origin: &str) -> Result<(), CampaignError> {
        let bad = |what: String| CampaignError::Invalid {
            origin: origin.to_string(),
            what,
        };
        if !valid_chunk(&self.campaign.name) {
            return Err(bad(format!(
                "campaign.name `{}` must be one chunk of [A-Za-z0-9_.-]",
                self.campaign.name
            )));
        }
        if self.campaign.final_episodes == 0 {
            return Err(bad("campaign.final_episodes must be at least 1".into()));
        }
        if self.cells.is_empty() {
            return Err(bad("no [[cell]]".into()));
        }
        let mut names = std::collections::HashSet::new();
        for c in &self.cells {
            if !c.name.split('/').all(valid_chunk) {
                return Err(bad(format!(
                    "cell name `{}`: `/`-separated chunks of [A-Za-z0-9_.-]",
                    c.name
                )));
            }
            if !names.insert(c.name.as_str()) {
                return Err(bad(format!("cell `{}` appears twice", c.name)));
            }
            if c.seeds.is_empty() {
                return Err(bad(format!("cell `{}` has no seeds", c.name)));
            }
            let mut seen = std::collections::HashSet::new();
            if let Some(s) = c.seeds.iter().find(|s| !seen.insert(**s)) {
                return Err(bad(format!("cell `{}` lists seed {s} twice", c.name)));
            }
            if let Some(s) = c.set.iter().find(|s| s.starts_with("run.")) {
                return Err(bad(format!(
                    "cell `{}`: `{s}`: the sweep sets run.seed, run.name and run.out_dir itself",
                    c.name
                )));
            }
        }
        for claim in &self.claims {
            if claim.relations.is_empty() {
                return Err(bad(format!("claim `{}` has no relations", claim.paper)));
            }
            for text in &claim.relations {
                let r = crate::claims::Relation::parse(text).map_err(&bad)?;
                for side in [&r.left, &r.right] {
                    if !names.contains(side.as_str()) {
                        return Err(bad(format!(
                            "claim `{}`: `{side}` is not a cell of the campaign",
                            claim.paper
                        )));
                    }
                }
            }
        }
        Ok(())
    }

    /// Resolve every cell's config with its overrides (and a seed), relative to `root` unless
    /// absolute: a campaign whose cells cannot start is refused before anything runs.
    pub fn check_configs(&self, root: &Path) -> Result<(), CampaignError> {
        for c in &self.cells {
            let mut set = c.set.clone();
            set.push(format!("run.seed={}", c.seeds[0]));
            orla_learner::config::TrainConfig::load(&root.join(&c.config), &set).map_err(|e| CampaignError::Job {
                job: c.name.clone(),
                reason: e.to_string(),
            })?;
        }
        Ok(())
    }

    /// Where the records go.
    pub fn results_dir(&self) -> PathBuf {
        self.campaign
            .results
            .clone()
            .unwrap_or_else(|| Path::new("docs/results").join(&self.campaign.name))
    }

    /// Where the run directories go.
    pub fn runs_dir(&self) -> PathBuf {
        self.campaign
            .runs
            .clone()
            .unwrap_or_else(|| Path::new("runs/campaigns").join(&self.campaign.name))
    }

    /// Every job, cell by cell, seeds in the order listed.
    pub fn jobs(&self) -> Vec<Job> {
        self.cells
            .iter()
            .flat_map(|c| {
                c.seeds.iter().map(move |&seed| Job {
                    cell: c.name.clone(),
                    config: c.config.clone(),
                    set: c.set.clone(),
                    seed,
                    runtime: c.runtime,
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const OK: &str = r#"
[campaign]
name = "t"
[[cell]]
name = "column-balls/ggat-dqn"
config = "configs/column-balls/ggat-dqn.toml"
set = ["train.frames=1000"]
seeds = [0, 1]
[[cell]]
name = "column-balls/random"
config = "configs/column-balls/random.toml"
seeds = [3]
"#;

    #[test]
    fn a_campaign_expands_to_one_job_per_cell_and_seed() {
        let c = Campaign::parse(OK, "t.toml").unwrap();
        let jobs = c.jobs();
        assert_eq!(jobs.len(), 3);
        assert_eq!(jobs[1].slug(), Path::new("column-balls/ggat-dqn/seed1"));
        assert_eq!(jobs[2].seed, 3);
        assert_eq!(c.results_dir(), Path::new("docs/results/t"));
        assert_eq!(c.campaign.final_episodes, 100);
    }

    #[test]
    fn only_cells_keeps_the_named_cells_and_refuses_a_name_it_does_not_have() {
        let mut c = Campaign::parse(OK, "t.toml").unwrap();
        c.only_cells(&[]).unwrap();
        assert_eq!(c.jobs().len(), 3);
        let err = c.only_cells(&["column-balls/cnn-dqn".into()]).unwrap_err().to_string();
        assert!(
            err.contains("\"column-balls/cnn-dqn\"") && err.contains("column-balls/random"),
            "{err}"
        );
        assert_eq!(c.jobs().len(), 3, "a refused filter leaves the campaign whole");
        c.only_cells(&["column-balls/random".into()]).unwrap();
        let jobs = c.jobs();
        assert_eq!(
            (jobs.len(), jobs[0].slug()),
            (1, PathBuf::from("column-balls/random/seed3"))
        );
    }

    #[test]
    fn the_shipped_campaigns_parse_and_every_cell_resolves() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let dir = root.join("configs/campaigns");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let c = Campaign::load(&path).unwrap();
            c.check_configs(&root)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            n += 1;
        }
        assert!(n >= 1);
        let bad = Campaign::parse(&OK.replace("ggat-dqn.toml", "nope.toml"), "t").unwrap();
        let e = bad.check_configs(&root).unwrap_err().to_string();
        assert!(e.contains("nope.toml"), "{e}");
    }

    #[test]
    fn bad_campaigns_are_refused_by_what_is_wrong() {
        for (text, want) in [
            (OK.replace("name = \"t\"", "name = \"a b\""), "campaign.name"),
            (OK.replace("seeds = [3]", "seeds = []"), "no seeds"),
            (OK.replace("seeds = [0, 1]", "seeds = [0, 0]"), "seed 0 twice"),
            (OK.replace("column-balls/random\"", "column-balls/ggat-dqn\""), "twice"),
            (OK.replace("train.frames=1000", "run.seed=4"), "sets run.seed"),
            (OK.replace("seeds = [3]", "seeds = [3]\nfoo = 1"), "unknown field"),
            (OK.replace("column-balls/random\"", "../escape\""), "cell name"),
            (
                OK.to_string() + "[[claim]]\ndomain = \"d\"\npaper = \"p\"\nrelations = [\"column-balls/ggat-dqn > column-balls/cnn\"]\n",
                "`column-balls/cnn` is not a cell",
            ),
            (
                OK.to_string() + "[[claim]]\ndomain = \"d\"\npaper = \"p\"\nrelations = [\"column-balls/ggat-dqn < column-balls/random\"]\n",
                "not `cell OP cell`",
            ),
            (
                OK.to_string() + "[[claim]]\ndomain = \"d\"\npaper = \"p\"\nrelations = []\n",
                "no relations",
            ),
        ] {
            let e = Campaign::parse(&text, "t.toml").unwrap_err().to_string();
            assert!(e.contains(want), "{want}: {e}");
        }
    }
}
