//! `orla envs ...`: list the domains, render frames and GIFs, measure oracle and random returns.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand, ValueEnum};
use orla_envs::baseline::{returns, Baseline, Stats};
use orla_envs::{Domain, EnvSpec};
use rand::{Rng, SeedableRng};

use super::images;

/// The `envs` subcommands.
#[derive(Subcommand)]
pub enum EnvsCommand {
    /// The domains, their parameters, action sets, object types, and train and test suites.
    List {
        /// One JSON object per domain.
        #[arg(long)]
        json: bool,
    },
    /// Render one frame (PNG) or an episode (animated GIF), optionally with the gold boxes.
    Render(RenderArgs),
    /// Oracle and uniform-random returns (the ends of the normalised score), with their spread.
    Baseline(BaselineArgs),
    /// One episode's frames, rewards and gold objects for given actions, one JSON object a step
    /// (what the Python package's tests compare against).
    Trace(TraceArgs),
}

/// Arguments of `envs trace`.
#[derive(Args)]
pub struct TraceArgs {
    /// Environment spec, e.g. `column-balls:balls=4,columns=random`.
    #[arg(long)]
    env: String,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The actions, comma-separated (the trace stops early if the episode ends).
    #[arg(long, value_delimiter = ',')]
    actions: Vec<usize>,
}

/// Arguments of `envs render`.
#[derive(Args)]
pub struct RenderArgs {
    /// Environment spec, e.g. `column-balls:balls=4,columns=random`.
    #[arg(long)]
    env: String,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Steps to take before the PNG frame, or frames in the GIF (the episode may end sooner).
    #[arg(long, default_value_t = 0)]
    steps: u32,
    /// Outline each gold object's box.
    #[arg(long)]
    boxes: bool,
    /// Who acts during the steps.
    #[arg(long, value_enum, default_value_t = PolicyArg::Random)]
    policy: PolicyArg,
    /// Enlarge the output this many times (nearest neighbour) so it can be seen; 1 keeps the exact
    /// observation.
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u32).range(1..=16))]
    scale: u32,
    /// GIF frame delay in milliseconds.
    #[arg(long, default_value_t = 50)]
    delay_ms: u32,
    /// Output file, `.png` or `.gif`.
    #[arg(long)]
    out: PathBuf,
}

/// A scripted policy.
#[derive(Clone, Copy, ValueEnum)]
pub enum PolicyArg {
    /// Uniformly random actions.
    Random,
    /// The domain's oracle.
    Oracle,
}

/// Arguments of `envs baseline`.
#[derive(Args)]
pub struct BaselineArgs {
    /// Environment spec; repeat for several. Without it, every train and test instance of --domain.
    #[arg(long)]
    env: Vec<String>,
    /// Measure every instance of this domain's train and test suites.
    #[arg(long)]
    domain: Option<String>,
    /// Episodes per policy and instance.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the first episode (episode i uses seed + i, the same for both policies).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// One JSON object per instance and policy.
    #[arg(long)]
    json: bool,
}

/// Run an `envs` subcommand.
pub fn run(cmd: EnvsCommand) -> Result<()> {
    match cmd {
        EnvsCommand::List { json } => list(json),
        EnvsCommand::Render(a) => render(a),
        EnvsCommand::Baseline(a) => baseline(a),
        EnvsCommand::Trace(a) => trace(a),
    }
}

fn list(json: bool) -> Result<()> {
    for d in Domain::ALL.into_iter().chain(Domain::EXTERNAL) {
        let info = d.info();
        if json {
            let params: Vec<_> = info
                .params
                .iter()
                .map(|p| serde_json::json!({"key": p.key, "default": p.default, "doc": p.doc}))
                .collect();
            let line = serde_json::json!({
                "domain": info.name,
                "external": d.is_external(),
                "summary": info.summary,
                "actions": info.action_names,
                "types": info.type_names,
                "params": params,
                "train": info.train_suite,
                "test": info.test_suite,
            });
            println!("{line}");
            continue;
        }
        println!("{}: {}", info.name, info.summary);
        if d.is_external() {
            println!("  actions and object types: the environment's (orla.envserver announces them)");
            println!("  train, test: no suites; list the instances in the config's env.train and env.test");
        } else {
            println!("  actions: {}", info.action_names.join(", "));
            println!("  object types: {}", info.type_names.join(", "));
            println!("  train: {}", info.train_suite.join("  "));
            println!("  test:  {}", info.test_suite.join("  "));
        }
        println!("  parameters:");
        for p in info.params {
            println!("    {:<13} default {:<7} {}", p.key, p.default, p.doc);
        }
        println!();
    }
    Ok(())
}

fn render(a: RenderArgs) -> Result<()> {
    let kind = images::kind_of(&a.out)?;
    let mut env = orla_envs::make_str(&a.env)?;
    env.reset(a.seed)?;
    let mut rng = rand::rngs::SmallRng::seed_from_u64(a.seed ^ 0x5eed);
    let mut objects = Vec::new();
    let snapshot = |env: &dyn orla_envs::Env, objects: &mut Vec<_>| {
        objects.clear();
        env.objects(objects);
        images::view(&env.render_new(), a.scale, a.boxes.then_some(objects.as_slice()))
    };
    let mut frames = vec![snapshot(env.as_ref(), &mut objects)];
    let mut done = false;
    for _ in 0..a.steps {
        if done {
            break;
        }
        let action = match a.policy {
            PolicyArg::Random => rng.random_range(0..env.num_actions()),
            PolicyArg::Oracle => env
                .oracle_action()
                .with_context(|| format!("`{}` has no scripted oracle", env.spec()))?,
        };
        done = env.step(action)?.done();
        if matches!(kind, images::ImageKind::Gif) {
            frames.push(snapshot(env.as_ref(), &mut objects));
        }
    }
    match kind {
        images::ImageKind::Png => {
            let last = snapshot(env.as_ref(), &mut objects);
            images::save_png(&a.out, &last)?;
        }
        images::ImageKind::Gif => images::save_gif(&a.out, &frames, a.delay_ms)?,
    }
    println!(
        "wrote {} ({} frame(s) of {})",
        a.out.display(),
        frames.len().max(1),
        env.spec()
    );
    Ok(())
}

/// Prints the state after reset, then one line per step: the action, reward and flags, and the
/// frame (hex RGB bytes) and gold objects (`[type, cx, cy, x0, y0, x1, y1]`) after it.
fn trace(a: TraceArgs) -> Result<()> {
    let mut env = orla_envs::make_str(&a.env)?;
    env.reset(a.seed)?;
    let state = |env: &dyn orla_envs::Env| {
        let mut objects = Vec::new();
        env.objects(&mut objects);
        let objects: Vec<_> = objects
            .iter()
            .map(|o| {
                let b = o.bbox;
                serde_json::json!([o.type_id, o.center[0], o.center[1], b.x0, b.y0, b.x1, b.y1])
            })
            .collect();
        let frame: String = env.render_new().data().iter().map(|b| format!("{b:02x}")).collect();
        (frame, objects)
    };
    let (frame, objects) = state(env.as_ref());
    println!(
        "{}",
        serde_json::json!({"spec": env.spec().to_string(), "seed": a.seed, "frame": frame, "objects": objects})
    );
    for action in a.actions {
        let step = env.step(action)?;
        let (frame, objects) = state(env.as_ref());
        let line = serde_json::json!({
            "action": action, "reward": step.reward, "terminated": step.terminated,
            "truncated": step.truncated, "frame": frame, "objects": objects,
        });
        println!("{line}");
        if step.done() {
            break;
        }
    }
    Ok(())
}

fn baseline(a: BaselineArgs) -> Result<()> {
    let mut specs = Vec::new();
    for s in &a.env {
        specs.push(EnvSpec::parse(s)?);
    }
    if let Some(name) = &a.domain {
        let d = Domain::from_name(name).with_context(|| {
            let known: Vec<_> = Domain::ALL.iter().map(|d| d.name()).collect();
            format!("unknown domain `{name}` (known: {})", known.join(", "))
        })?;
        specs.extend(d.train_suite());
        specs.extend(d.test_suite());
    }
    anyhow::ensure!(!specs.is_empty(), "give --env SPEC (repeatable) or --domain NAME");
    anyhow::ensure!(a.episodes > 0, "--episodes must be at least 1");
    if !a.json {
        println!(
            "{:<40} {:<7} {:>9} {:>7} {:>7} {:>8} {:>8} {:>8}",
            "env", "policy", "mean", "±sem", "std", "median", "min", "max"
        );
    }
    for spec in specs {
        let mut env = orla_envs::make(&spec)?;
        let mut means = Vec::new();
        for policy in [Baseline::Random, Baseline::Oracle] {
            let r = returns(env.as_mut(), policy, a.episodes, a.seed)?;
            let s = Stats::of(&r);
            means.push(s.mean);
            let name = match policy {
                Baseline::Random => "random",
                Baseline::Oracle => "oracle",
            };
            if a.json {
                let line = serde_json::json!({
                    "env": spec.to_string(), "policy": name, "episodes": s.n, "seed": a.seed,
                    "mean": s.mean, "sem": s.sem, "std": s.std, "median": s.median, "min": s.min, "max": s.max,
                });
                println!("{line}");
            } else {
                println!(
                    "{:<40} {:<7} {:>9.2} {:>7.2} {:>7.2} {:>8.2} {:>8.2} {:>8.2}",
                    spec.to_string(),
                    name,
                    s.mean,
                    s.sem,
                    s.std,
                    s.median,
                    s.min,
                    s.max
                );
            }
        }
        if !a.json && means[1] <= means[0] {
            eprintln!("warning: on {spec} the oracle does not beat random: normalised scores are undefined");
        }
    }
    Ok(())
}
