//! `orla report DIR`: a campaign's records as `DIR/report.md` with figures (see
//! `orla_campaign::report`).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use orla_campaign::report::{write_report, ReportOptions};
use orla_campaign::spec::Campaign;

/// Arguments of `orla report`.
#[derive(Args)]
pub struct ReportArgs {
    /// A campaign's results folder (e.g. docs/results/paper).
    dir: PathBuf,
    /// The page's title. Default: the folder's name.
    #[arg(long)]
    title: Option<String>,
    /// Bootstrap resamples for every interval.
    #[arg(long, default_value_t = 2000)]
    reps: usize,
    /// The bootstrap's seed (pinned, so the page is a function of the records).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The campaign file whose `[[claim]]`s the page checks and whose cells' progress it shows. Default:
    /// `configs/campaigns/<folder name>.toml` when it exists.
    #[arg(long)]
    campaign: Option<PathBuf>,
}

/// Run `orla report`.
pub fn run(a: ReportArgs) -> Result<()> {
    let name = a
        .dir
        .file_name()
        .map_or("campaign".into(), |n| n.to_string_lossy().into_owned());
    let title = a.title.unwrap_or_else(|| format!("Campaign `{name}`: report"));
    let options = ReportOptions {
        reps: a.reps,
        seed: a.seed,
    };
    let default_campaign = PathBuf::from("configs/campaigns").join(format!("{name}.toml"));
    let campaign = match a.campaign {
        Some(path) => Some(path),
        None => default_campaign.is_file().then_some(default_campaign),
    };
    let (claims, planned) = match &campaign {
        Some(path) => {
            let c = Campaign::load(path)?;
            (c.claims, c.cells)
        }
        None => (Vec::new(), Vec::new()),
    };
    let s = write_report(&a.dir, &title, &claims, &planned, options)?;
    println!(
        "wrote {} ({} cells, {} jobs) and {} figures",
        s.page.display(),
        s.cells,
        s.jobs,
        s.figures.len()
    );
    Ok(())
}
