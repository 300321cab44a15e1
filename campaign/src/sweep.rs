//! `orla sweep`: run every job of a campaign that has no results yet, a few at a time, and write
//! each finished job's records where they are committed.
//!
//! A job is two child processes of the `orla` binary, each with `--threads` set so that the jobs
//! running together use the cores without oversubscribing them: `orla train --serial` into the
//! job's run directory, then `orla eval --run-instances` (the final evaluation on every train and
//! test instance, paired seeds) of its final checkpoint. Then the job's records — the in-run
//! `eval.jsonl` curve, `metrics.jsonl`, `config.toml`, `baselines.json`, `final.jsonl`,
//! `job.json`, and for method-`orla` jobs `extractor.json`, the evaluation of the extractor the
//! policy read — are written to `<results>/<cell>/seed<k>.tmp/` and renamed into place, so a job's
//! results folder is complete or absent. A job whose results exist is skipped; a job stopped
//! half-way (its run directory without results) continues from its run's latest checkpoint
//! (`orla train --resume`) when its run directory holds a complete checkpoint and the same
//! configuration the job would write, and otherwise starts again from scratch; so a sweep
//! survives being stopped and restarted, and a long job loses at most its checkpoint interval.
//! Each resume's frames are kept ([`RESUMES`], then the job record's `resumed_from`), so the
//! records say which seeds were continued; a job stopped after its last checkpoint goes straight
//! to its final evaluation. With `commit`, each finished job's records are committed with git at
//! once, so no finished job is ever lost.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::mpsc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::spec::{Campaign, Job, Runtime};
use crate::CampaignError;

/// How to sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepOptions {
    /// The `orla` binary the jobs run.
    pub program: PathBuf,
    /// Jobs run at once (at least 1).
    pub jobs: usize,
    /// Cores to share between the jobs (each job gets `max(1, cores / jobs)` threads).
    pub cores: usize,
    /// Commit each finished job's records with git.
    pub commit: bool,
}

/// What a finished job's `job.json` says.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobRecord {
    /// The cell.
    pub cell: String,
    /// The seed.
    pub seed: u64,
    /// The config file.
    pub config: PathBuf,
    /// The overrides, `run.seed` last.
    pub set: Vec<String>,
    /// Frames trained.
    pub frames: u64,
    /// Threads the job ran with.
    pub threads: usize,
    /// Wall-clock seconds of training.
    pub train_s: f64,
    /// Wall-clock seconds of the final evaluation.
    pub eval_s: f64,
    /// Episodes of the final evaluation per instance.
    pub final_episodes: usize,
    /// How it trained.
    #[serde(default)]
    pub runtime: Runtime,
    /// The frames of each checkpoint its training was resumed from, in order (empty: trained in
    /// one go). `train_s` then counts only the last training process, from its resume (the report
    /// sums the processes from the job's metrics: `results::JobResults::train_s`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub resumed_from: Vec<u64>,
}

/// What happened to one job.
#[derive(Debug, Clone, PartialEq)]
pub enum JobOutcome {
    /// Its results were already there.
    Skipped,
    /// It ran and its results were written.
    Finished(JobRecord),
    /// It failed (the message names the step and the log).
    Failed(String),
    /// Another sweep holds its lock and is running it (the message names the lock); left to it.
    Held(String),
}

/// What the sweep tells its caller as it goes.
#[derive(Debug, Clone, PartialEq)]
pub enum SweepEvent {
    /// A job started.
    Started(PathBuf),
    /// A job ended.
    Ended(PathBuf, JobOutcome),
}

/// The folder of a job's results.
pub fn results_of(campaign: &Campaign, job: &Job) -> PathBuf {
    campaign.results_dir().join(job.slug())
}

/// Whether a job's results are complete (`final.jsonl` and `job.json` there).
pub fn is_done(campaign: &Campaign, job: &Job) -> bool {
    let dir = results_of(campaign, job);
    dir.join("final.jsonl").is_file() && dir.join("job.json").is_file()
}

/// Run every job of `campaign` without results, `options.jobs` at a time; `on` sees every start
/// and end. Returns each job's outcome in campaign order.
pub fn sweep(
    campaign: &Campaign,
    options: &SweepOptions,
    on: &mut dyn FnMut(&SweepEvent),
) -> Result<Vec<(Job, JobOutcome)>, CampaignError> {
    let jobs = campaign.jobs();
    let threads = (options.cores / options.jobs.max(1)).max(1);
    let mut outcomes: Vec<Option<JobOutcome>> = vec![None; jobs.len()];
    let mut pending: std::collections::VecDeque<usize> = (0..jobs.len()).collect();
    let (tx, rx) = mpsc::channel::<(usize, JobOutcome)>();
    let mut running = 0;
    loop {
        while running < options.jobs.max(1) {
            let Some(i) = pending.pop_front() else { break };
            let mut end = |outcome: JobOutcome| {
                on(&SweepEvent::Ended(jobs[i].slug(), outcome.clone()));
                outcomes[i] = Some(outcome);
            };
            if is_done(campaign, &jobs[i]) {
                end(JobOutcome::Skipped);
                continue;
            }
            let runs = campaign.runs_dir().join(&jobs[i].cell);
            let lock = match lock_job(&runs, &format!("seed{}", jobs[i].seed)) {
                Ok(Lock::Taken(file)) => file,
                Ok(Lock::Held(message)) => {
                    end(JobOutcome::Held(message));
                    continue;
                }
                Err(e) => {
                    end(JobOutcome::Failed(e));
                    continue;
                }
            };
            if is_done(campaign, &jobs[i]) {
                // Another sweep finished it between the first look and the lock.
                end(JobOutcome::Skipped);
                continue;
            }
            on(&SweepEvent::Started(jobs[i].slug()));
            let (campaign, job, options, tx) = (campaign.clone(), jobs[i].clone(), options.clone(), tx.clone());
            std::thread::spawn(move || {
                // Held until the job's records are written.
                let _lock = lock;
                let outcome = match run_job(&campaign, &job, &options, threads) {
                    Ok(r) => JobOutcome::Finished(r),
                    Err(e) => JobOutcome::Failed(e.to_string()),
                };
                let _ = tx.send((i, outcome));
            });
            running += 1;
        }
        if running == 0 {
            break;
        }
        let (i, outcome) = rx.recv().map_err(|_| CampaignError::Job {
            job: "?".into(),
            reason: "a job thread vanished".into(),
        })?;
        running -= 1;
        if let (JobOutcome::Finished(_), true) = (&outcome, options.commit) {
            // The records are on disk either way; a commit that fails (another git process held
            // the index) is retried, then reported, and the sweep goes on.
            if let Err(e) = commit_with_retries(campaign, &jobs[i]) {
                tracing::warn!(job = %jobs[i].slug().display(), error = %e, "records written but not committed");
            }
        }
        on(&SweepEvent::Ended(jobs[i].slug(), outcome.clone()));
        outcomes[i] = Some(outcome);
    }
    Ok(jobs
        .into_iter()
        .zip(outcomes)
        .map(|(j, o)| (j, o.unwrap_or(JobOutcome::Skipped)))
        .collect())
}

/// Run one job: train, evaluate, write its records.
fn run_job(campaign: &Campaign, job: &Job, options: &SweepOptions, threads: usize) -> Result<JobRecord, CampaignError> {
    let fail = |reason: String| CampaignError::Job {
        job: job.slug().display().to_string(),
        reason,
    };
    let runs = campaign.runs_dir().join(&job.cell);
    let name = format!("seed{}", job.seed);
    let run_dir = runs.join(&name);
    let mut set = job.set.clone();
    set.push(format!("run.seed={}", job.seed));
    set.push(format!("run.name={name}"));
    set.push(format!("run.out_dir={}", runs.display()));
    std::fs::create_dir_all(&runs).map_err(|e| fail(format!("{}: {e}", runs.display())))?;
    let resume = resume_point(job, &set, &run_dir);
    if resume.is_none() && run_dir.exists() {
        // A job stopped before its results were written that cannot continue starts again.
        std::fs::remove_dir_all(&run_dir).map_err(|e| fail(format!("removing {}: {e}", run_dir.display())))?;
    }
    let log = runs.join(format!("{name}.log"));
    let trained = resume.is_some_and(|r| r.frames >= r.budget);
    if let Some(ResumePoint { frames, .. }) = resume.filter(|_| !trained) {
        tracing::info!(job = %job.slug().display(), frames, "resuming from the run's latest checkpoint");
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(run_dir.join(RESUMES))
            .map_err(|e| fail(format!("{}: {e}", run_dir.join(RESUMES).display())))?;
        std::io::Write::write_all(&mut f, format!("{frames}\n").as_bytes())
            .map_err(|e| fail(format!("{}: {e}", run_dir.join(RESUMES).display())))?;
    }

    let t0 = Instant::now();
    let mut train = vec!["train".to_string(), "--quiet".into()];
    if job.runtime == Runtime::Serial {
        train.push("--serial".into());
    }
    train.extend(["--threads".into(), threads.to_string()]);
    if resume.is_some() {
        // The run directory's config.toml already holds the job's settings.
        train.extend(["--resume".into(), run_dir.display().to_string()]);
    } else {
        train.extend(["--config".into(), job.config.display().to_string()]);
        for s in &set {
            train.extend(["--set".into(), s.clone()]);
        }
    }
    if !trained {
        run_child(&options.program, &train, threads, &log, None).map_err(|e| fail(format!("training: {e}")))?;
    }
    let train_s = t0.elapsed().as_secs_f64();

    let t1 = Instant::now();
    let final_path = run_dir.join("final.jsonl");
    let episodes = campaign.campaign.final_episodes.to_string();
    let eval = [
        "eval",
        "--checkpoint",
        &run_dir.display().to_string(),
        "--run-instances",
        "--episodes",
        &episodes,
        "--json",
    ]
    .map(String::from);
    run_child(&options.program, &eval, threads, &log, Some(&final_path))
        .map_err(|e| fail(format!("final evaluation: {e}")))?;
    // Navigation jobs also get the goal-coverage map of their final checkpoint (paper Figure 4);
    // not the random policy's, whose checkpoint holds an untrained network it never acted with.
    let resolved = orla_learner::config::TrainConfig::load(&run_dir.join("config.toml"), &[]).ok();
    let navigation = resolved.as_ref().is_some_and(|r| {
        r.domain == orla_envs::Domain::Navigation && r.config.method.kind != orla_learner::config::Method::Random
    });
    if navigation {
        let coverage = [
            "coverage",
            "--checkpoint",
            &run_dir.display().to_string(),
            "--json",
            &run_dir.join("coverage.json").display().to_string(),
            "--out",
            &run_dir.join("coverage.png").display().to_string(),
        ]
        .map(String::from);
        run_child(&options.program, &coverage, threads, &log, None).map_err(|e| fail(format!("coverage: {e}")))?;
    }
    let eval_s = t1.elapsed().as_secs_f64();
    if let Some(r) = resolved.filter(|r| r.config.method.kind == orla_learner::config::Method::Orla) {
        keep_extractor_evaluation(&r, &run_dir).map_err(fail)?;
    }

    let meta = orla_learner::rundir::read_meta(&orla_learner::rundir::find_checkpoint(&run_dir)?)?;
    let record = JobRecord {
        cell: job.cell.clone(),
        seed: job.seed,
        config: job.config.clone(),
        set: set[..set.len() - 2].to_vec(),
        frames: meta.frames,
        threads,
        train_s,
        eval_s,
        final_episodes: campaign.campaign.final_episodes,
        runtime: job.runtime,
        resumed_from: read_resumes(&run_dir).map_err(fail)?,
    };
    write_results(&results_of(campaign, job), &run_dir, &record).map_err(|e| fail(e.to_string()))?;
    Ok(record)
}

/// An exclusive lock on the job `name` under `runs` (the file `<name>.lock` beside its run
/// directory), held while a sweep runs it. A second sweep of the same campaign (another
/// terminal, or one restarted while the first still runs) would otherwise train into the same
/// run directory and mix two runs' files; it now leaves that job to the first
/// ([`JobOutcome::Held`]) and goes on. The operating system releases the lock when its process
/// ends, however it ends.
fn lock_job(runs: &Path, name: &str) -> Result<Lock, String> {
    std::fs::create_dir_all(runs).map_err(|e| format!("{}: {e}", runs.display()))?;
    let path = lock_path(runs, name);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    match file.try_lock() {
        Ok(()) => Ok(Lock::Taken(file)),
        Err(std::fs::TryLockError::WouldBlock) => Ok(Lock::Held(format!(
            "another sweep is running this job (it holds {}); left to it",
            path.display()
        ))),
        Err(std::fs::TryLockError::Error(e)) => Err(format!("locking {}: {e}", path.display())),
    }
}

/// A job's lock: taken by this sweep (held while the file is open), or held by another.
enum Lock {
    Taken(std::fs::File),
    Held(String),
}

/// The lock file of the job `name` under `runs`.
fn lock_path(runs: &Path, name: &str) -> PathBuf {
    runs.join(format!("{name}.lock"))
}

/// Whether a sweep holds the lock file `path` now (a missing or unreadable file: no).
fn is_locked(path: &Path) -> bool {
    std::fs::File::open(path).is_ok_and(|f| matches!(f.try_lock(), Err(std::fs::TryLockError::WouldBlock)))
}

/// Whether a sweep is running `job` now (it holds the job's lock; see `orla sweep --list`).
pub fn is_running(campaign: &Campaign, job: &Job) -> bool {
    is_locked(&lock_path(
        &campaign.runs_dir().join(&job.cell),
        &format!("seed{}", job.seed),
    ))
}

/// The file in a job's run directory that lists the frames of each checkpoint the sweep resumed
/// its training from, one a line.
pub const RESUMES: &str = "sweep-resumes.txt";

/// Where a stopped job's run can continue from.
#[derive(Debug, Clone, Copy)]
struct ResumePoint {
    /// Frames of its latest complete checkpoint.
    frames: u64,
    /// Frames it trains for (`train.frames`).
    budget: u64,
}

/// Where `job` can continue in `run_dir`, if it can: a complete checkpoint and a `config.toml`
/// equal to what the job's config with `set` resolves to (a cell whose settings changed since
/// starts again).
fn resume_point(job: &Job, set: &[String], run_dir: &Path) -> Option<ResumePoint> {
    use orla_learner::config::TrainConfig;
    let written = TrainConfig::load(&run_dir.join("config.toml"), &[]).ok()?;
    let wanted = TrainConfig::load(&job.config, set).ok()?;
    if written.config != wanted.config {
        return None;
    }
    let checkpoint = orla_learner::rundir::find_checkpoint(run_dir).ok()?;
    Some(ResumePoint {
        frames: orla_learner::rundir::read_meta(&checkpoint).ok()?.frames,
        budget: wanted.config.train.frames,
    })
}

/// The frames of each resume of the job in `run_dir` ([`RESUMES`]; none if the file is absent).
fn read_resumes(run_dir: &Path) -> Result<Vec<u64>, String> {
    let path = run_dir.join(RESUMES);
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(Vec::new());
    };
    text.lines()
        .map(|l| l.trim().parse().map_err(|e| format!("{}: {l:?}: {e}", path.display())))
        .collect()
}

/// Run `program args` with `threads` tensor threads, appending its stderr (and stdout, unless
/// `stdout_to` takes it) to `log`.
fn run_child(
    program: &Path,
    args: &[String],
    threads: usize,
    log: &Path,
    stdout_to: Option<&Path>,
) -> Result<(), String> {
    let open = |p: &Path, append: bool| {
        std::fs::OpenOptions::new()
            .create(true)
            .append(append)
            .write(true)
            .truncate(!append)
            .open(p)
            .map_err(|e| format!("{}: {e}", p.display()))
    };
    let err = open(log, true)?;
    let out = match stdout_to {
        Some(p) => open(p, false)?,
        None => err.try_clone().map_err(|e| e.to_string())?,
    };
    let status = Command::new(program)
        .args(args)
        .env("RAYON_NUM_THREADS", threads.to_string())
        .stdout(out)
        .stderr(err)
        .status()
        .map_err(|e| format!("{}: {e}", program.display()))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!(
            "`orla {}` exited with {status}; see {}",
            args[0],
            log.display()
        ))
    }
}

/// A Navigation job's goal-coverage map, beside its other records.
pub const COVERAGE: &str = "coverage.json";

/// A method-`orla` job's copy of its extractor's evaluation against gold (`evaluation.json`,
/// written by `orla extractor pipeline`), beside its other records.
pub const EXTRACTOR: &str = "extractor.json";

/// Copy the evaluation of the extractor a method-`orla` run read into its run directory, so the
/// job's records say which objects its policy saw. An extractor made before the pipeline kept
/// its evaluation has none: the job is recorded without it.
fn keep_extractor_evaluation(resolved: &orla_learner::config::Resolved, run_dir: &Path) -> Result<(), String> {
    let source = orla_learner::setup::extractor_dir(resolved).join(orla_extractor::stages::EVALUATION_FILE);
    if !source.is_file() {
        tracing::warn!(
            "{} is missing: the job's records will not hold its extractor's evaluation",
            source.display()
        );
        return Ok(());
    }
    // Read first, so a broken file fails the job here rather than the report later.
    orla_extractor::stages::Evaluation::read(&source).map_err(|e| e.to_string())?;
    std::fs::copy(&source, run_dir.join(EXTRACTOR)).map_err(|e| format!("{}: {e}", source.display()))?;
    Ok(())
}

/// Copy a finished run's records into `dest`, through `dest.tmp` and a rename.
fn write_results(dest: &Path, run_dir: &Path, record: &JobRecord) -> std::io::Result<()> {
    let tmp = dest.with_extension("tmp");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    for f in [
        "eval.jsonl",
        "metrics.jsonl",
        "config.toml",
        "baselines.json",
        "final.jsonl",
    ] {
        std::fs::copy(run_dir.join(f), tmp.join(f))?;
    }
    for optional in [COVERAGE, EXTRACTOR] {
        if run_dir.join(optional).is_file() {
            std::fs::copy(run_dir.join(optional), tmp.join(optional))?;
        }
    }
    let json = serde_json::to_string_pretty(record).map_err(std::io::Error::other)?;
    std::fs::write(tmp.join("job.json"), json)?;
    if dest.exists() {
        std::fs::remove_dir_all(dest)?;
    }
    std::fs::rename(&tmp, dest)
}

/// [`commit`], tried up to five times a second apart.
fn commit_with_retries(campaign: &Campaign, job: &Job) -> Result<(), CampaignError> {
    let mut last = None;
    for _ in 0..5 {
        match commit(campaign, job) {
            Ok(()) => return Ok(()),
            Err(e) => last = Some(e),
        }
        std::thread::sleep(std::time::Duration::from_secs(1));
    }
    Err(last.unwrap_or(CampaignError::Job {
        job: job.slug().display().to_string(),
        reason: "commit failed".into(),
    }))
}

/// Commit one job's results folder with git (in the repository holding it).
fn commit(campaign: &Campaign, job: &Job) -> Result<(), CampaignError> {
    let dir = results_of(campaign, job);
    let git = |args: &[&str]| -> Result<(), CampaignError> {
        let o = Command::new("git")
            .args(args)
            .output()
            .map_err(|e| CampaignError::Job {
                job: job.slug().display().to_string(),
                reason: format!("git: {e}"),
            })?;
        if o.status.success() {
            Ok(())
        } else {
            Err(CampaignError::Job {
                job: job.slug().display().to_string(),
                reason: format!("git {}: {}", args.join(" "), String::from_utf8_lossy(&o.stderr).trim()),
            })
        }
    };
    let path = dir.display().to_string();
    git(&["add", "--", &path])?;
    let msg = format!(
        "campaign {}: {} seed {} finished",
        campaign.campaign.name, job.cell, job.seed
    );
    git(&["commit", "--quiet", "-m", &msg, "--", &path])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_job_locked_by_one_sweep_is_refused_to_another_until_released() {
        let runs = std::env::temp_dir().join(format!("orla-sweep-lock-{}", std::process::id()));
        std::fs::create_dir_all(&runs).unwrap();
        assert!(!is_locked(&lock_path(&runs, "seed0")), "no lock file yet");
        let taken = |name: &str| matches!(lock_job(&runs, name), Ok(Lock::Taken(_)));
        let Ok(Lock::Taken(held)) = lock_job(&runs, "seed0") else {
            panic!("the first sweep takes the lock")
        };
        assert!(is_locked(&lock_path(&runs, "seed0")));
        let Ok(Lock::Held(refused)) = lock_job(&runs, "seed0") else {
            panic!("a second sweep is refused")
        };
        assert!(
            refused.contains("another sweep") && refused.contains("seed0.lock"),
            "{refused}"
        );
        assert!(taken("seed1"), "another job's lock is its own");
        drop(held);
        assert!(
            !is_locked(&lock_path(&runs, "seed0")),
            "released when its holder lets go"
        );
        assert!(taken("seed0"));
        std::fs::remove_dir_all(&runs).ok();
    }
}
