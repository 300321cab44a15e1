//! A campaign's records read back: every finished job's final evaluation and in-run curve, grouped
//! by domain and cell, through the run-record types of `orla_learner::records`.
//!
//! A cell is named `<domain>/<method…>`; its jobs are the `seed<k>` folders under it that hold a
//! `job.json` (a job's folder is complete or absent, see `sweep`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use orla_learner::records::{read_jsonl, EvalRecord, MetricsLine, Split};

use crate::sweep::JobRecord;
use crate::CampaignError;

/// One finished job's records.
#[derive(Debug, Clone, PartialEq)]
pub struct JobResults {
    /// What the sweep recorded about the job.
    pub job: JobRecord,
    /// The final evaluation: one record per train and test instance.
    pub last: Vec<EvalRecord>,
    /// The in-run evaluations, in order.
    pub curve: Vec<EvalRecord>,
    /// The goal-coverage map of the final checkpoint (Navigation jobs).
    pub coverage: Option<orla_learner::inspect::CoverageMap>,
    /// The evaluation of the extractor the policy read (method-`orla` jobs whose extractor kept
    /// one).
    pub extractor: Option<orla_extractor::stages::Evaluation>,
    /// For a resumed job, its training wall-clock seconds summed over its processes, from its
    /// `metrics.jsonl` ([`summed_wall_s`]); `None` without metrics lines, or for a job that trained
    /// in one go (its record's `train_s` holds its time).
    pub metrics_train_s: Option<f64>,
}

impl JobResults {
    /// The job's training wall-clock seconds: as the sweep recorded them for a job trained in one
    /// go; for a resumed one, whose record holds only its last process's time, summed over its
    /// processes from its metrics (`None` without them).
    pub fn train_s(&self) -> Option<f64> {
        if self.job.resumed_from.is_empty() {
            Some(self.job.train_s)
        } else {
            self.metrics_train_s
        }
    }

    /// The greedy actions of the final evaluation, summed over its instances, by action index;
    /// empty for a job evaluated before `orla eval` counted them.
    pub fn final_action_counts(&self) -> Vec<u64> {
        let mut total: Vec<u64> = Vec::new();
        for r in &self.last {
            if total.len() < r.action_counts.len() {
                total.resize(r.action_counts.len(), 0);
            }
            for (t, c) in total.iter_mut().zip(&r.action_counts) {
                *t += c;
            }
        }
        total
    }

    /// The final normalised score of `instance`, if it was evaluated and its ends differ.
    pub fn final_score(&self, instance: &str) -> Option<f64> {
        self.last.iter().find(|r| r.env == instance).and_then(|r| r.normalised)
    }

    /// The test instances of the final evaluation, in order.
    pub fn test_instances(&self) -> Vec<String> {
        self.instances(Split::Test)
    }

    /// The final evaluation's instances of one split, in order.
    pub fn instances(&self, split: Split) -> Vec<String> {
        self.last
            .iter()
            .filter(|r| r.split == split)
            .map(|r| r.env.clone())
            .collect()
    }
}

/// A cell's finished jobs, by seed.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CellResults {
    /// The cell's name.
    pub name: String,
    /// Its finished jobs, in seed order.
    pub jobs: Vec<JobResults>,
}

impl CellResults {
    /// The domain (the first chunk of the cell's name).
    pub fn domain(&self) -> &str {
        self.name.split('/').next().unwrap_or(&self.name)
    }

    /// The method part of the name (after the domain).
    pub fn method(&self) -> &str {
        self.name.split_once('/').map_or(self.name.as_str(), |(_, m)| m)
    }

    /// `scores[seed][instance]`: the final normalised scores of `instances`, for the jobs that
    /// have all of them.
    pub fn score_matrix(&self, instances: &[String]) -> Vec<Vec<f64>> {
        self.jobs
            .iter()
            .filter_map(|j| instances.iter().map(|i| j.final_score(i)).collect::<Option<Vec<f64>>>())
            .collect()
    }

    /// The test instances every job of the cell was evaluated on (the first job's order).
    pub fn test_instances(&self) -> Vec<String> {
        self.instances(Split::Test)
    }

    /// The instances of one split that every job's final evaluation scored, in the first job's
    /// order.
    pub fn instances(&self, split: Split) -> Vec<String> {
        let Some(first) = self.jobs.first() else {
            return Vec::new();
        };
        first
            .instances(split)
            .into_iter()
            .filter(|i| self.jobs.iter().all(|j| j.final_score(i).is_some()))
            .collect()
    }
}

/// Every cell with at least one finished job under `results`, by name.
pub fn load(results: &Path) -> Result<BTreeMap<String, CellResults>, CampaignError> {
    let mut cells: BTreeMap<String, CellResults> = BTreeMap::new();
    for job_json in find_jobs(results)? {
        let dir = job_json.parent().unwrap_or(results).to_path_buf();
        let text = std::fs::read_to_string(&job_json).map_err(|source| CampaignError::Io {
            path: job_json.clone(),
            source,
        })?;
        let job: JobRecord = serde_json::from_str(&text).map_err(|e| CampaignError::Parse {
            origin: job_json.display().to_string(),
            message: e.to_string(),
        })?;
        let coverage = read_optional(&dir.join(crate::sweep::COVERAGE))?;
        let extractor = read_optional(&dir.join(crate::sweep::EXTRACTOR))?;
        // Only a resumed job needs its metrics for its time (`JobResults::train_s`).
        let metrics = dir.join("metrics.jsonl");
        let metrics_train_s = if !job.resumed_from.is_empty() && metrics.exists() {
            summed_wall_s(read_jsonl::<MetricsLine>(&metrics)?.iter().map(|m| m.wall_s))
        } else {
            None
        };
        let results = JobResults {
            metrics_train_s,
            last: read_jsonl(&dir.join("final.jsonl"))?,
            curve: read_jsonl(&dir.join("eval.jsonl"))?,
            coverage,
            extractor,
            job,
        };
        let cell = cells.entry(results.job.cell.clone()).or_insert_with(|| CellResults {
            name: results.job.cell.clone(),
            jobs: Vec::new(),
        });
        cell.jobs.push(results);
    }
    for c in cells.values_mut() {
        c.jobs.sort_by_key(|j| j.job.seed);
    }
    Ok(cells)
}

/// The training time of a run's metrics lines' `wall_s` (seconds since its process started, in
/// order): where it falls, a resumed process began, so each process adds its last kept line's
/// time. Work a stopped process did after its last checkpoint is not counted (its lines are
/// dropped on resume), nor the time after a process's last line. `None` for no lines.
pub fn summed_wall_s(walls: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (mut total, mut last) = (0.0, None::<f64>);
    for w in walls {
        if let Some(l) = last.filter(|l| w < *l) {
            total += l;
        }
        last = Some(w);
    }
    last.map(|l| total + l)
}

/// The JSON file `path` as a `T`, or `None` when there is no such file.
fn read_optional<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Option<T>, CampaignError> {
    match std::fs::read_to_string(path) {
        Ok(text) => serde_json::from_str(&text).map(Some).map_err(|e| CampaignError::Parse {
            origin: path.display().to_string(),
            message: e.to_string(),
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(CampaignError::Io {
            path: path.to_path_buf(),
            source,
        }),
    }
}

/// Every `job.json` below `dir` (sorted, so reports are stable).
fn find_jobs(dir: &Path) -> Result<Vec<PathBuf>, CampaignError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let entries = std::fs::read_dir(&d).map_err(|source| CampaignError::Io {
            path: d.clone(),
            source,
        })?;
        for e in entries {
            let path = e
                .map_err(|source| CampaignError::Io {
                    path: d.clone(),
                    source,
                })?
                .path();
            if path.is_dir() && path.extension().is_none_or(|x| x != "tmp") {
                stack.push(path);
            } else if path.file_name().is_some_and(|n| n == "job.json") {
                out.push(path);
            }
        }
    }
    out.sort();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::summed_wall_s;

    #[test]
    fn the_training_time_adds_each_process_up_to_its_last_line() {
        assert_eq!(summed_wall_s([]), None);
        assert_eq!(summed_wall_s([10.0, 20.0, 30.0]), Some(30.0), "one process");
        // Three processes: 0 → 50 s, resumed (the clock restarts) → 70 s, again → 15 s.
        assert_eq!(summed_wall_s([20.0, 50.0, 5.0, 70.0, 15.0]), Some(135.0));
    }
}
