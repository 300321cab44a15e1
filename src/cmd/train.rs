//! `orla train`, `orla eval`, `orla coverage`: training runs and evaluating their checkpoints.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use orla_envs::baseline::Stats;
use orla_envs::{EnvSpec, Frame, FrameSize, Rgb, Shape, Sprite};
use orla_learner::harness::{Placement, Progress};
use orla_learner::inspect;
use orla_learner::serial;

use super::flags::{learner_settings, resolve_run};
use super::images;
use super::print::{print_records, report};
use super::signals::stop_on_signals;

/// Arguments of `orla train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Run every role in one loop, in one thread, deterministically (the reference mode). Without
    /// it, `orla train` starts a router, the learner, one actor per training instance and the
    /// eval actor in this process, each with its own Zenoh session over loopback.
    #[arg(long)]
    serial: bool,
    /// Without `--config`, the built-in copy of configs/column-balls/ggat-dqn.toml runs (G-GAT
    /// DQN on Column-Balls 1-3, tested on 4 and 5).
    #[command(flatten)]
    run: super::flags::RunFlags,
    /// Continue the run in this directory from its latest checkpoint (its config.toml, with any
    /// `--set` on top). With `--serial`, DQN's replay buffers refill and PPO starts a new iteration.
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "config")]
    resume: Option<PathBuf>,
    /// No progress bar (also off when stderr is not a terminal).
    #[arg(long)]
    quiet: bool,
    /// Threads for tensor maths; default: the physical core count (RAYON_NUM_THREADS wins if
    /// set). The DQN update splits its batch into one shard per thread, so a serial run is
    /// deterministic for a given thread count.
    #[arg(long)]
    threads: Option<usize>,
    /// Zenoh flags for the embedded router (distributed mode), e.g. `--listen tcp/0.0.0.0:7447`
    /// so that actors on other machines can join the run.
    #[command(flatten)]
    zenoh: super::flags::ZenohFlags,
}

impl TrainArgs {
    /// `--threads`, if given.
    pub fn threads(&self) -> Option<usize> {
        self.threads
    }
}

/// Fix the tensor-maths thread count before candle first reads it, unless `RAYON_NUM_THREADS` is
/// set. `main` calls it with the command's count before `shards::configure_threads` fills in the
/// default (which would otherwise have set the variable first and made every `--threads` void).
pub fn set_threads(n: usize) {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", n.max(1).to_string());
    }
}

/// The config `orla train` runs without `--config`.
const DEFAULT_CONFIG: &str = include_str!("../../configs/column-balls/ggat-dqn.toml");

/// Run `orla train`.
pub fn train(a: TrainArgs) -> Result<()> {
    let default = (DEFAULT_CONFIG, "the built-in default config");
    let local = if a.serial {
        None
    } else {
        Some(orla_cluster::LocalRun {
            learner: learner_settings(&a.run, None, a.resume.clone(), Some(default))?,
            zenoh: a.zenoh.args(orla_transport::secure::RoleKind::Router),
        })
    };
    let resolved = match &local {
        Some(l) => l.learner.resolved.clone(),
        None => resolve_run(&a.run, a.resume.as_deref(), Some(default))?,
    };
    let placement = match &a.resume {
        Some(dir) => Placement::Resume(dir.clone()),
        None => Placement::Fresh,
    };
    let cfg = &resolved.config;
    eprintln!(
        "training {:?}/{:?} ({}) on {} for {} frames; test instances: {}",
        cfg.method.kind,
        cfg.method.algo,
        if a.serial { "serial" } else { "distributed, in-process" },
        cfg.env.train.join(" "),
        cfg.train.frames,
        cfg.env.test.join(" ")
    );
    let bar = if a.quiet {
        ProgressBar::hidden()
    } else {
        let b = ProgressBar::with_draw_target(Some(cfg.train.frames), ProgressDrawTarget::stderr_with_hz(4));
        b.set_style(
            ProgressStyle::with_template("{bar:30} {pos:>8}/{len} frames {per_sec:>10} eta {eta}  {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b
    };
    let shown = bar.clone();
    let mut observer = move |p: &Progress| {
        shown.set_position(p.frames);
        let mut msg = format!("ε {:.2} |", p.epsilon);
        for (name, r) in &p.recent_returns {
            msg.push_str(&format!(" {}: {r:.1}", short(name)));
        }
        let test: Vec<String> = p
            .test_scores()
            .into_iter()
            .map(|(env, score)| format!("{} {:.2}", short(env), score.unwrap_or(f64::NAN)))
            .collect();
        if !test.is_empty() {
            msg.push_str(&format!(" | test norm: {}", test.join(", ")));
        }
        shown.set_message(msg);
    };
    let summary = match local {
        Some(l) => {
            let shutdown = orla_transport::Shutdown::new();
            stop_on_signals(&shutdown);
            orla_cluster::run_local(l, &shutdown, observer)?
        }
        None => serial::run(&resolved, &placement, &mut observer)?,
    };
    bar.finish_and_clear();
    report(&summary);
    Ok(())
}

/// The part of a spec after the domain, for compact display.
fn short(spec: &str) -> &str {
    spec.split_once(':').map(|(_, p)| p).unwrap_or(spec)
}

/// Arguments of `orla eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// A checkpoint folder, or a run directory (its latest checkpoint).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Instance to evaluate (repeatable). Default: the trained domain's test suite.
    #[arg(long, conflicts_with = "run_instances")]
    env: Vec<String>,
    /// Evaluate on the train and test instances of the checkpoint's run (its config.toml), each
    /// record with its split: the run's final evaluation.
    #[arg(long)]
    run_instances: bool,
    /// Greedy episodes per instance (fixed seeds, the same for the oracle and random ends).
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// One JSON object per instance.
    #[arg(long)]
    json: bool,
    /// Method `orla`: the extractor to read frames through (default: the one the checkpoint's run
    /// read, from its config.toml).
    #[arg(long)]
    extractor: Option<PathBuf>,
}

/// Run `orla eval`.
pub fn eval(a: EvalArgs) -> Result<()> {
    let suite = if a.run_instances {
        inspect::EvalSuite::RunInstances
    } else if a.env.is_empty() {
        inspect::EvalSuite::DomainTests
    } else {
        inspect::EvalSuite::Specs(a.env.iter().map(|s| EnvSpec::parse(s)).collect::<Result<_, _>>()?)
    };
    let (meta, records) = inspect::evaluate_checkpoint(&a.checkpoint, &suite, a.episodes, a.extractor.as_deref())?;
    if !a.json {
        println!(
            "checkpoint at {} frames ({} on {})",
            meta.frames, meta.method, meta.domain
        );
    }
    print_records(&records, a.json);
    Ok(())
}

/// Arguments of `orla coverage`.
#[derive(Args)]
pub struct CoverageArgs {
    /// A Navigation checkpoint folder, or its run directory.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Where to draw the map (PNG). Default: coverage.png in the current folder.
    #[arg(long, default_value = "coverage.png")]
    out: PathBuf,
    /// Base spec; the goal is set on every other cell in turn.
    #[arg(long, default_value = "navigation")]
    env: String,
    /// Method `orla`: the extractor to read frames through (default: the one the checkpoint's run
    /// read, from its config.toml).
    #[arg(long)]
    extractor: Option<PathBuf>,
    /// Also write the map as JSON (`coverage.json`, `orla_learner::inspect::CoverageMap`).
    #[arg(long)]
    json: Option<PathBuf>,
}

/// Run `orla coverage`: the goal-coverage map of the paper's Figure 4.
pub fn coverage(a: CoverageArgs) -> Result<()> {
    let base = EnvSpec::parse(&a.env)?;
    let (_, map) = inspect::coverage(&a.checkpoint, &base, a.extractor.as_deref())?;
    if let Some(path) = &a.json {
        std::fs::write(path, serde_json::to_string(&map)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let (grid, reached) = (map.grid as i32, &map.reached);
    let n_ok = map.reached_count();
    let c = grid / 2;
    for y in 0..grid {
        let row: String = (0..grid)
            .map(|x| match reached[(y * grid + x) as usize] {
                _ if (x, y) == (c, c) => 'R',
                Some(true) => '#',
                _ => '.',
            })
            .collect();
        println!("{row}");
    }
    println!(
        "goal coverage: {n_ok}/{} cells ({:.1}%), mean steps to the reached goals {:.2}",
        map.goal_count(),
        100.0 * n_ok as f64 / map.goal_count().max(1) as f64,
        Stats::of(&map.steps_to_reached).mean
    );
    let cell = 24u32;
    let size = FrameSize {
        width: grid as u32 * cell,
        height: grid as u32 * cell,
    };
    let mut frame = Frame::new(size);
    frame.fill(Rgb([30, 30, 30]));
    for y in 0..grid {
        for x in 0..grid {
            let color = match reached[(y * grid + x) as usize] {
                _ if (x, y) == (c, c) => Rgb([60, 120, 255]),
                Some(true) => Rgb([40, 190, 70]),
                _ => Rgb([210, 50, 50]),
            };
            let b = orla_envs::BBox {
                x0: (x as u32 * cell + 1) as f32,
                y0: (y as u32 * cell + 1) as f32,
                x1: ((x as u32 + 1) * cell - 1) as f32,
                y1: ((y as u32 + 1) * cell - 1) as f32,
            };
            frame.draw(
                &b,
                Sprite {
                    color,
                    shape: Shape::Rect,
                },
            );
        }
    }
    images::save_png(&a.out, &frame)?;
    println!("wrote {}", a.out.display());
    Ok(())
}
