//! `orla sweep CAMPAIGN.toml`: run a campaign's jobs that have no results yet (see
//! `orla_campaign::sweep`), printing each start and end.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use orla_campaign::{Campaign, JobOutcome, SweepEvent, SweepOptions};

/// Arguments of `orla sweep`.
#[derive(Args)]
pub struct SweepArgs {
    /// The campaign file (e.g. configs/campaigns/paper.toml).
    campaign: PathBuf,
    /// Jobs to run at once; the cores are shared between them (`--threads` of each is
    /// `cores / jobs`, at least 1).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Cores to share. Default: the physical core count.
    #[arg(long)]
    cores: Option<usize>,
    /// Commit each finished job's records with git as soon as it finishes.
    #[arg(long)]
    commit: bool,
    /// Print every job and whether its results exist, then exit.
    #[arg(long)]
    list: bool,
    /// Run (or list) only this cell of the campaign; repeat for more. Its records go where the
    /// whole campaign's do. Default: every cell.
    #[arg(long = "cell", value_name = "NAME")]
    cells: Vec<String>,
}

/// Run `orla sweep`.
pub fn run(a: SweepArgs) -> Result<()> {
    let mut campaign = Campaign::load(&a.campaign)?;
    campaign.only_cells(&a.cells)?;
    anyhow::ensure!(a.jobs >= 1, "--jobs must be at least 1");
    campaign.check_configs(std::path::Path::new("."))?;
    if a.list {
        for job in campaign.jobs() {
            let state = if orla_campaign::sweep::is_done(&campaign, &job) {
                "done"
            } else if orla_campaign::sweep::is_running(&campaign, &job) {
                "running (another sweep holds its lock)"
            } else {
                "to run"
            };
            println!("{:<60} {state}", job.slug().display());
        }
        return Ok(());
    }
    let options = SweepOptions {
        program: std::env::current_exe().context("the orla binary's path")?,
        jobs: a.jobs,
        cores: a.cores.unwrap_or_else(cores_here),
        commit: a.commit,
    };
    eprintln!(
        "campaign {}: {} jobs, {} at a time, records in {}",
        campaign.campaign.name,
        campaign.jobs().len(),
        options.jobs,
        campaign.results_dir().display()
    );
    let outcomes = orla_campaign::sweep(&campaign, &options, &mut |e| match e {
        SweepEvent::Started(job) => eprintln!("started  {}", job.display()),
        SweepEvent::Ended(job, JobOutcome::Skipped) => eprintln!("skipped  {} (results exist)", job.display()),
        SweepEvent::Ended(job, JobOutcome::Finished(r)) => eprintln!(
            "finished {}: {} frames, training {:.0} s, final evaluation {:.0} s",
            job.display(),
            r.frames,
            r.train_s,
            r.eval_s
        ),
        SweepEvent::Ended(job, JobOutcome::Failed(e)) => eprintln!("FAILED   {}: {e}", job.display()),
        SweepEvent::Ended(job, JobOutcome::Held(e)) => eprintln!("held     {}: {e}", job.display()),
    })?;
    let failed = outcomes
        .iter()
        .filter(|(_, o)| matches!(o, JobOutcome::Failed(_)))
        .count();
    anyhow::ensure!(failed == 0, "{failed} of {} jobs failed", outcomes.len());
    Ok(())
}

/// The cores `main` gave this process's tensor maths (`RAYON_NUM_THREADS`, the physical core
/// count unless set), else what the OS reports.
fn cores_here() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
}
