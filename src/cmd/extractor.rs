//! `orla extractor ...`: the object-extractor pipeline of a domain, one subcommand per stage, and
//! `pipeline` to run every stage whose artefacts are missing.
//!
//! The stages are `orla_extractor::stages`; this module turns arguments into their options, prints
//! what they report (bars while a model trains) and saves `show`'s image. Artefacts go under
//! `--root` (default `runs/extractor/<domain>`, see `orla_extractor::layout`).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use orla_envs::Domain;
use orla_extractor::layout::Layout;
use orla_extractor::stages::{self, StageProgress, LABEL_FRAMES};
use orla_extractor::suite::Suite;

/// The `extractor` subcommands.
#[derive(Subcommand)]
pub enum ExtractorCommand {
    /// Frames from random-policy episodes on each training instance (paper Table 1 counts).
    Collect(CollectArgs),
    /// Train one instance's unsupervised expert (Attention U-Net + Gaussian module).
    TrainExpert(TrainExpertArgs),
    /// Label every instance's training frames with its expert's boxes.
    Label(LabelArgs),
    /// Train the domain's detector from scratch on the union of the experts' labels.
    TrainDetector(TrainDetectorArgs),
    /// Fit the k-means object types (k = the domain's number of types) on the labelled objects.
    FitTypes(FitTypesArgs),
    /// Find the agent's type: the one whose motion the actions explain in random play (for
    /// `model.agent_type = "auto"`).
    FitAgent(FitAgentArgs),
    /// Every stage in order, skipping those whose artefacts exist; then measures the model.
    Pipeline(PipelineArgs),
    /// Measure an extractor (an expert's or the domain's model directory) against gold objects.
    Evaluate(EvaluateArgs),
    /// Serve an extractor over Zenoh: frame batches in, detections out (replicas share the load).
    Serve(ServeArgs),
    /// Draw a grid of frames with what an extractor found (boxes, centres) beside gold.
    Show(ShowArgs),
}

/// The instances a pipeline is for and where it lives: a domain's suites, or explicit specs.
#[derive(Args, Clone)]
pub struct DomainArgs {
    /// Domain name (see `orla envs list`): its training and test suites.
    #[arg(long, required_unless_present = "train", conflicts_with = "train")]
    pub domain: Option<String>,
    /// A training instance instead of a domain's suite (repeatable, in order), of any family:
    /// `ocatari:Pong`, `hackatari:Freeway,modifs=stop_all_cars`, `column-balls:balls=2`.
    #[arg(long)]
    pub train: Vec<String>,
    /// A test instance the pipeline's final evaluation adds (repeatable; with `--train`).
    #[arg(long)]
    pub test: Vec<String>,
    /// Pipeline root (default `runs/extractor/<domain>`, or `runs/extractor/<first --train, as a
    /// slug>` such as `runs/extractor/ocatari-pong`).
    #[arg(long)]
    pub root: Option<PathBuf>,
}

impl DomainArgs {
    /// Where the pipeline lives, without starting any environment (the stages that read only
    /// earlier artefacts need nothing else).
    fn layout(&self) -> Result<Layout> {
        if self.domain.is_some() && !self.test.is_empty() {
            bail!("--test goes with --train: a domain's test instances are its own test suite");
        }
        let name = match (&self.domain, self.train.first()) {
            (Some(name), _) => domain_named(name)?.name().to_string(),
            (None, Some(first)) => orla_extractor::suite::slug(first),
            (None, None) => bail!("give --domain or --train"),
        };
        Ok(Layout::new(
            self.root.clone().unwrap_or_else(|| Layout::default_root(&name)),
        ))
    }

    /// The suite and where it lives (explicit external specs start their servers once, to read
    /// their counts).
    fn resolve(&self) -> Result<(Suite, Layout)> {
        let layout = self.layout()?;
        let suite = match &self.domain {
            Some(name) => Suite::of_domain(domain_named(name)?),
            None => {
                let name = orla_extractor::suite::slug(&self.train[0]);
                Suite::from_specs(&name, &self.train, &self.test)?
            }
        };
        Ok((suite, layout))
    }
}

/// The built-in domain called `name`, or an error listing the known ones.
pub(crate) fn domain_named(name: &str) -> Result<Domain> {
    Domain::from_name(name).filter(|d| !d.is_external()).with_context(|| {
        let known: Vec<&str> = Domain::ALL.iter().map(|d| d.name()).collect();
        format!(
            "unknown domain `{name}` (known: {}; for another environment pass its specs with --train/--test)",
            known.join(", ")
        )
    })
}

/// `orla extractor collect`.
#[derive(Args)]
pub struct CollectArgs {
    #[command(flatten)]
    domain: DomainArgs,
    /// Training episodes per instance (default: the paper's, 25; 250 for Pizza).
    #[arg(long)]
    train_episodes: Option<u32>,
    /// Validation episodes per instance (default: the paper's, 10; 100 for Pizza).
    #[arg(long)]
    val_episodes: Option<u32>,
    /// At most this many frames per instance and split.
    #[arg(long, default_value_t = 25_000)]
    max_frames: usize,
    /// Seed of the episodes and the random policy.
    #[arg(long, default_value_t = 4)]
    seed: u64,
}

/// `orla extractor train-expert`.
#[derive(Args)]
pub struct TrainExpertArgs {
    #[command(flatten)]
    domain: DomainArgs,
    /// The instance: its index in the training suite, its slug (`i0`) or its spec.
    #[arg(long)]
    instance: String,
    /// Time budget in seconds.
    #[arg(long, default_value_t = 600.0)]
    seconds: f64,
    /// Step budget (whichever budget ends first).
    #[arg(long)]
    steps: Option<u64>,
    /// Frames per step (at 8, 10 minutes bind Column-Balls 3 on 2 cores; see expert.rs).
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Channels of the four down blocks, comma-separated (the paper's 32,64,128,256).
    #[arg(long, default_value = "32,64,128,256", value_parser = parse_channels)]
    channels: [usize; 4],
    /// Seed of the weights and batches.
    #[arg(long, default_value_t = 4)]
    seed: u64,
    /// Masks of the expert (K, 1 to 64). Default: the most objects the instance's gold lists in a
    /// frame; more leave masks for what is drawn but not listed, such as an Atari score.
    #[arg(long)]
    slots: Option<usize>,
}

/// `orla extractor label`.
#[derive(Args)]
pub struct LabelArgs {
    #[command(flatten)]
    domain: DomainArgs,
    /// Label at most this many frames of each instance (the first of its training split).
    #[arg(long, default_value_t = LABEL_FRAMES)]
    max_frames: usize,
}

/// `orla extractor train-detector`.
#[derive(Args)]
pub struct TrainDetectorArgs {
    #[command(flatten)]
    domain: DomainArgs,
    /// Time budget in seconds.
    #[arg(long, default_value_t = 90.0)]
    seconds: f64,
    /// Step budget.
    #[arg(long, default_value_t = 5000)]
    steps: usize,
    /// Seed of the weights, batches and augmentation.
    #[arg(long, default_value_t = 4)]
    seed: u64,
}

/// `orla extractor fit-types`.
#[derive(Args)]
pub struct FitTypesArgs {
    #[command(flatten)]
    domain: DomainArgs,
    /// Seed of k-means++.
    #[arg(long, default_value_t = 4)]
    seed: u64,
    /// Object types to cluster (1 to 32). Default: the domain's number of types; more leave
    /// clusters for what is found but not listed, such as an Atari score's digits.
    #[arg(long)]
    types: Option<usize>,
}

/// `orla extractor fit-agent`.
#[derive(Args)]
pub struct FitAgentArgs {
    #[command(flatten)]
    domain: DomainArgs,
    /// Random steps on each training instance.
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    /// Seed of the play and of the shuffled-action control.
    #[arg(long, default_value_t = 4)]
    seed: u64,
}

/// `orla extractor pipeline`.
#[derive(Args)]
pub struct PipelineArgs {
    #[command(flatten)]
    domain: DomainArgs,
    /// Random steps per training instance of the fit-agent stage.
    #[arg(long, default_value_t = 2000)]
    agent_steps: usize,
    /// Time budget of each expert, in seconds. Default: 600, or none when `--expert-steps` is
    /// given (so that a step budget is not cut short by a loaded machine).
    #[arg(long)]
    expert_seconds: Option<f64>,
    /// Step budget of each expert (whichever budget ends first; a step budget makes the result
    /// independent of the machine's load).
    #[arg(long)]
    expert_steps: Option<u64>,
    /// Time budget of the detector, in seconds. Default: 90, or none when `--detector-steps` is
    /// given.
    #[arg(long)]
    detector_seconds: Option<f64>,
    /// Step budget of the detector (whichever budget ends first).
    #[arg(long)]
    detector_steps: Option<usize>,
    /// Channels of the experts' four down blocks.
    #[arg(long, default_value = "32,64,128,256", value_parser = parse_channels)]
    channels: [usize; 4],
    /// Seed of every stage.
    #[arg(long, default_value_t = 4)]
    seed: u64,
    /// Masks of every expert (K, 1 to 64). Default: each instance's most listed objects in a
    /// frame; more leave masks for what is drawn but not listed, such as an Atari score.
    #[arg(long)]
    slots: Option<usize>,
    /// Object types of the fit-types stage (1 to 32). Default: the domain's number of types.
    #[arg(long)]
    types: Option<usize>,
}

/// `orla extractor evaluate`.
#[derive(Args)]
pub struct EvaluateArgs {
    /// An extractor directory: `<root>/model` or an expert's `<root>/experts/<slug>`.
    #[arg(long)]
    model: PathBuf,
    /// Instances to measure on (repeatable), e.g. `column-balls:balls=5`.
    #[arg(long, required = true)]
    env: Vec<String>,
    /// Random-policy episodes per instance (seeds unseen by collection).
    #[arg(long, default_value_t = 10)]
    episodes: u32,
    /// At most this many frames per instance.
    #[arg(long, default_value_t = 2000)]
    frames: usize,
    /// A detection counts when its centre is within this many pixels of a gold centre.
    #[arg(long, default_value_t = 2.0)]
    tolerance: f32,
    /// The first N `--env` are training instances: the cluster → type map fit on them scores
    /// every instance too (`type_accuracy_train_map`, what a policy trained there reads).
    #[arg(long, default_value_t = 0)]
    train_instances: usize,
    /// One JSON object a line.
    #[arg(long)]
    json: bool,
}

/// `orla extractor serve`.
#[derive(Args)]
pub struct ServeArgs {
    /// An extractor directory (default: the one the run's config reads, `method.extractor` or
    /// `runs/extractor/<domain>/model`).
    #[arg(long, required_unless_present = "config")]
    model: Option<PathBuf>,
    /// The run's configuration: gives the model directory and, without --run-id, the run id.
    #[command(flatten)]
    run: super::flags::RunFlags,
    /// This replica's id.
    #[arg(long, default_value_t = 0)]
    id: u32,
    #[command(flatten)]
    zenoh: super::flags::ZenohFlags,
    #[command(flatten)]
    give_up: super::flags::GiveUpFlags,
}

/// `orla extractor show`.
#[derive(Args)]
pub struct ShowArgs {
    /// An extractor directory.
    #[arg(long)]
    model: PathBuf,
    /// The instance to draw frames of.
    #[arg(long)]
    env: String,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Frames in the grid.
    #[arg(long, default_value_t = 8)]
    frames: usize,
    /// Scale of each frame.
    #[arg(long, default_value_t = 6)]
    scale: u32,
}

pub(crate) fn parse_channels(text: &str) -> Result<[usize; 4], String> {
    let v: Vec<usize> = text
        .split(',')
        .map(|s| s.trim().parse::<usize>().map_err(|e| format!("`{s}`: {e}")))
        .collect::<Result<_, _>>()?;
    v.try_into()
        .map_err(|v: Vec<usize>| format!("expected four channel counts, got {}", v.len()))
}

impl CollectArgs {
    fn stage(&self) -> stages::CollectStage {
        stages::CollectStage {
            train_episodes: self.train_episodes,
            val_episodes: self.val_episodes,
            max_frames: self.max_frames,
            seed: self.seed,
        }
    }
}

impl TrainExpertArgs {
    fn stage(&self) -> stages::ExpertStage {
        stages::ExpertStage {
            seconds: self.seconds,
            steps: self.steps,
            batch: self.batch,
            channels: self.channels,
            seed: self.seed,
            slots: self.slots,
        }
    }
}

impl PipelineArgs {
    fn stage(&self) -> stages::PipelineStage {
        // A step budget alone is the whole budget; a time budget is only the default without one.
        let seconds = |given: Option<f64>, steps_given: bool, default: f64| {
            given.unwrap_or(if steps_given { f64::INFINITY } else { default })
        };
        stages::PipelineStage {
            expert_seconds: seconds(self.expert_seconds, self.expert_steps.is_some(), 600.0),
            expert_steps: self.expert_steps,
            detector_seconds: seconds(self.detector_seconds, self.detector_steps.is_some(), 90.0),
            detector_steps: self.detector_steps,
            channels: self.channels,
            agent_steps: self.agent_steps,
            seed: self.seed,
            slots: self.slots,
            types: self.types,
        }
    }
}

/// Run one `extractor` subcommand.
pub fn run(command: ExtractorCommand) -> Result<()> {
    let mut printer = Printer {
        json: matches!(&command, ExtractorCommand::Evaluate(a) if a.json),
        ..Printer::default()
    };
    let on: &mut dyn FnMut(StageProgress<'_>) = &mut |p| printer.on(p);
    match command {
        ExtractorCommand::Collect(a) => {
            let (suite, layout) = a.domain.resolve()?;
            stages::collect(&suite, &layout, &a.stage(), on)?;
        }
        ExtractorCommand::TrainExpert(a) => {
            let layout = a.domain.layout()?;
            stages::train_expert(&layout, &a.instance, &a.stage(), on)?;
        }
        ExtractorCommand::Label(a) => {
            let layout = a.domain.layout()?;
            let stage = stages::LabelStage {
                max_frames: a.max_frames,
            };
            stages::label(&layout, &stage, on)?;
        }
        ExtractorCommand::TrainDetector(a) => {
            let layout = a.domain.layout()?;
            let stage = stages::DetectorStage {
                seconds: a.seconds,
                steps: a.steps,
                seed: a.seed,
            };
            stages::train_detector(&layout, &stage, on)?;
        }
        ExtractorCommand::FitTypes(a) => {
            let (suite, layout) = a.domain.resolve()?;
            let stage = stages::TypesStage {
                seed: a.seed,
                k: a.types,
            };
            stages::fit_types(&suite, &layout, &stage, on)?;
        }
        ExtractorCommand::FitAgent(a) => {
            let (suite, layout) = a.domain.resolve()?;
            let stage = stages::AgentStage {
                steps: a.steps,
                seed: a.seed,
            };
            stages::fit_agent_stage(&suite, &layout, &stage, on)?;
        }
        ExtractorCommand::Pipeline(a) => {
            let (suite, layout) = a.domain.resolve()?;
            stages::pipeline(&suite, &layout, &a.stage(), on)?;
        }
        ExtractorCommand::Evaluate(a) => {
            let stage = stages::EvaluateStage {
                model: a.model,
                envs: a.env,
                train_instances: a.train_instances,
                episodes: a.episodes,
                frames: a.frames,
                tolerance: a.tolerance,
            };
            stages::evaluate(&stage, on)?;
        }
        ExtractorCommand::Show(a) => show(&a)?,
        ExtractorCommand::Serve(a) => serve(&a)?,
    }
    Ok(())
}

fn progress_bar(len: u64, template: &str) -> ProgressBar {
    if !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr_with_hz(4));
    bar.set_style(ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()));
    bar
}

/// Prints what the stages report: a line for each piece of work done, a bar while a model trains.
#[derive(Default)]
struct Printer {
    /// The bar of the model in training.
    bar: Option<ProgressBar>,
    /// Evaluation lines as JSON objects.
    json: bool,
    /// The extractor directory being evaluated.
    model: String,
    /// Frames labelled at the last labelling line printed (logs, not terminals).
    labelled_line: usize,
}

impl Printer {
    /// The training bar, drawn from its first use (to a terminal only).
    fn bar(&mut self) -> &ProgressBar {
        self.bar
            .get_or_insert_with(|| progress_bar(1000, "{bar:30} {percent:>3}% {elapsed_precise} {msg}"))
    }

    fn finish_bar(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish_and_clear();
        }
    }

    fn on(&mut self, p: StageProgress<'_>) {
        match p {
            StageProgress::Collecting { options, instances, dir } => eprintln!(
                "collecting {} + {} random-policy episodes on each of {instances} instances into {}",
                options.train_episodes,
                options.val_episodes,
                dir.display()
            ),
            StageProgress::Collected(i) => println!(
                "{:<4} {:<40} train {:>6} frames  val {:>6} frames  max objects {}",
                i.slug, i.spec, i.train_frames, i.val_frames, i.max_objects
            ),
            StageProgress::ExpertStarted(e) => eprintln!(
                "expert for {} ({}): {} train / {} val frames, K = {}, object radius {:.1} px, {} parameters, budget {} s",
                e.slug, e.spec, e.train_frames, e.val_frames, e.objects, e.object_radius_px, e.parameters, e.seconds
            ),
            StageProgress::ExpertStep(p) => self.expert_step(p),
            StageProgress::ExpertTrained(r) => {
                self.finish_bar();
                println!(
                    "{}: {} steps in {:.0} s, kept step {} (val rec {:.4}); on validation frames vs gold: {}",
                    r.dir.display(),
                    r.train.steps,
                    r.train.seconds,
                    r.train.best_step,
                    r.train.best_val_reconstruction,
                    r.validation_against_gold
                );
            }
            StageProgress::Labelling { slug, done, total } => self.labelling(slug, done, total),
            StageProgress::Labelled(r) => {
                self.finish_bar();
                println!(
                "{} ({}): {} frames labelled into {}; vs gold: {}",
                r.slug,
                r.spec,
                r.frames,
                r.path.display(),
                r.against_gold
                )
            }
            StageProgress::DetectorStep { progress, fraction } => {
                let bar = self.bar();
                bar.set_position((fraction * 1000.0) as u64);
                bar.set_message(format!("step {} loss {:.4}", progress.step, progress.losses.total()));
            }
            StageProgress::DetectorTrained(t) => {
                self.finish_bar();
                println!(
                    "detector: {} steps in {:.0} s, final losses {:?}, saved in {}",
                    t.train.steps,
                    t.train.seconds,
                    t.train.final_losses,
                    t.dir.display()
                );
            }
            StageProgress::TypesFitted(r) => println!(
                "types: k-means with k = {} over {} labelled objects, cluster sizes {:?}, saved in {}",
                r.k,
                r.objects,
                r.sizes,
                r.path.display()
            ),
            StageProgress::AgentFitted(fit) => {
                println!("agent: type {} (the type whose motion the actions explain)", fit.agent_type);
                for t in &fit.types {
                    println!(
                        "  type {}: R² {:.3} vs shuffled actions {:.3} over {} moves",
                        t.type_id, t.r2, t.control_r2, t.samples
                    );
                }
            }
            StageProgress::AgentNotFound(why) => eprintln!("fit-agent: {why}"),
            StageProgress::Skipped { stage, path: Some(path) } => {
                eprintln!("{stage}: {} exists, skipped", path.display())
            }
            StageProgress::Skipped { stage, path: None } => {
                eprintln!("{stage}: every instance's labels exist, skipped")
            }
            StageProgress::Evaluating { kind, model, tolerance } => {
                self.model = model.display().to_string();
                if !self.json {
                    println!("{kind} {}: a detection counts within {tolerance} px of a gold centre", self.model);
                }
            }
            StageProgress::Evaluated(r) if self.json => {
                let mut v = serde_json::to_value(&r.report).expect("plain data serialises");
                v["env"] = serde_json::Value::String(r.env.clone());
                v["model"] = serde_json::Value::String(self.model.clone());
                println!("{v}");
            }
            StageProgress::Evaluated(r) => println!("{:<40} {}", r.env, r.report),
        }
    }

    /// Labelling progress: the bar on a terminal, else a line about every 1,000 frames.
    fn labelling(&mut self, slug: &str, done: usize, total: usize) {
        let due = done < self.labelled_line || done >= self.labelled_line + 1000 || done == total;
        let bar = self.bar();
        bar.set_position((done * 1000 / total.max(1)) as u64);
        bar.set_message(format!("labelling {slug}: {done} of {total} frames"));
        if bar.is_hidden() && due {
            eprintln!("label: {slug}, {done} of {total} frames");
            self.labelled_line = done;
        }
    }

    fn expert_step(&mut self, p: &orla_extractor::expert::Progress) {
        let bar = self.bar();
        bar.set_position((p.fraction * 1000.0) as u64);
        bar.set_message(format!(
            "step {} rec {:.4} mask {:.4} bg-mass {:.3} val {} {:.2} s/step",
            p.step,
            p.loss.reconstruction,
            p.loss.mask,
            p.loss.foreground,
            p.val_reconstruction.map_or("-".into(), |v| format!("{v:.4}")),
            p.seconds_per_step
        ));
        if bar.is_hidden() && p.step.is_multiple_of(50) {
            eprintln!(
                "step {} ({:.0}%): rec {:.4} mask {:.4} bg-mass {:.3} val {:?}",
                p.step,
                p.fraction * 100.0,
                p.loss.reconstruction,
                p.loss.mask,
                p.loss.foreground,
                p.val_reconstruction
            );
        }
    }
}

fn serve(a: &ServeArgs) -> Result<()> {
    let resolved = a.run.config_given().then(|| a.run.resolve(None)).transpose()?;
    if let (None, Some(r)) = (&a.model, &resolved) {
        if r.config.method.kind != orla_learner::config::Method::Orla {
            println!(
                "method {:?} reads no extractor: nothing to serve (method `orla` does)",
                r.config.method.kind
            );
            return Ok(());
        }
    }
    let model_dir = match (&a.model, &resolved) {
        (Some(dir), _) => dir.clone(),
        (None, Some(r)) => orla_learner::setup::extractor_dir(r),
        (None, None) => bail!("--model DIR or --config FILE is required"),
    };
    let run_id = a.run.run_id_of(resolved.as_ref())?;
    let settings = orla_extractor::service::ServiceSettings {
        model_dir,
        run_id,
        id: a.id,
    };
    let shutdown = orla_transport::Shutdown::new();
    super::signals::stop_on_signals(&shutdown);
    let kind = orla_transport::secure::RoleKind::Extractor;
    let (session, watch) = a.give_up.open(&a.zenoh.role_args(kind), &shutdown)?;
    let result = orla_extractor::service::run(&settings, &session, &shutdown);
    let _ = zenoh::Wait::wait(session.close());
    a.give_up.check(&watch)?;
    let s = result?;
    println!(
        "extractor service done: {} queries answered, {} frames in {} model calls, {} garbage, {} refused",
        s.answered, s.frames, s.batches, s.garbage, s.refused
    );
    Ok(())
}

fn show(a: &ShowArgs) -> Result<()> {
    let shown = stages::show(&stages::ShowStage {
        model: a.model.clone(),
        env: a.env.clone(),
        frames: a.frames,
        scale: a.scale,
    })?;
    super::images::save_png(&a.out, &shown.image)?;
    println!(
        "{}: {} frames of {} with gold boxes (yellow) and the {}'s boxes and centres (magenta)",
        a.out.display(),
        shown.frames,
        a.env,
        shown.kind
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::{DomainArgs, PipelineArgs};

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        a: PipelineArgs,
    }

    fn stage(args: &[&str]) -> orla_extractor::stages::PipelineStage {
        let mut argv = vec!["t", "--domain", "column-balls"];
        argv.extend_from_slice(args);
        Wrap::parse_from(argv).a.stage()
    }

    #[test]
    fn a_step_budget_alone_has_no_time_limit() {
        let s = stage(&[]);
        assert_eq!(
            (s.expert_seconds, s.detector_seconds),
            (600.0, 90.0),
            "time budgets by default"
        );
        let s = stage(&["--expert-steps", "800", "--detector-steps", "4000"]);
        assert!(
            s.expert_seconds.is_infinite() && s.detector_seconds.is_infinite(),
            "steps only"
        );
        let s = stage(&["--expert-steps", "800", "--expert-seconds", "30"]);
        assert_eq!(
            (s.expert_seconds, s.detector_seconds),
            (30.0, 90.0),
            "both given: both hold"
        );
        assert_eq!((s.slots, s.types), (None, None), "the domain's counts by default");
        let s = stage(&["--slots", "5", "--types", "5"]);
        assert_eq!((s.slots, s.types), (Some(5), Some(5)));
    }

    #[derive(Parser)]
    struct Instances {
        #[command(flatten)]
        a: DomainArgs,
    }

    #[test]
    fn explicit_specs_replace_the_domain_and_name_the_root() {
        let a = Instances::try_parse_from([
            "t",
            "--train",
            "ocatari:Pong",
            "--test",
            "hackatari:Pong,modifs=lazy_enemy",
        ])
        .unwrap()
        .a;
        assert_eq!(
            a.layout().unwrap().root(),
            std::path::Path::new("runs/extractor/ocatari-pong")
        );
        let a = Instances::try_parse_from(["t", "--domain", "navigation"]).unwrap().a;
        assert_eq!(
            a.layout().unwrap().root(),
            std::path::Path::new("runs/extractor/navigation")
        );
        for bad in [
            vec!["t"],
            vec!["t", "--domain", "navigation", "--train", "ocatari:Pong"],
        ] {
            assert!(Instances::try_parse_from(&bad).is_err(), "{bad:?} must be refused");
        }
        let a = Instances::try_parse_from(["t", "--domain", "navigation", "--test", "navigation:goal=far"])
            .unwrap()
            .a;
        assert!(a.layout().unwrap_err().to_string().contains("--test goes with --train"));
        let a = Instances::try_parse_from(["t", "--domain", "ocatari"]).unwrap().a;
        let e = a.layout().unwrap_err().to_string();
        assert!(e.contains("--train/--test"), "{e}");
    }
}
