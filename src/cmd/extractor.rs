//! `orla extractor ...`: the object-extractor pipeline of a domain, one subcommand per stage, and
//! `pipeline` to run every stage whose artefacts are missing.
//!
//! Artefacts go under `--root` (default `runs/extractor/<domain>`, see `orla_extractor::layout`).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use orla_envs::{Domain, EnvSpec, Frame, Rgb};
use orla_extractor::dataset::{collect_domain, collect_frames, CollectOptions, DatasetMeta, FrameSet};
use orla_extractor::expert::{estimate_background, Expert, ExpertConfig, TrainOptions};
use orla_extractor::label::{label_frame, save_labels, typical_object_radius};
use orla_extractor::layout::Layout;
use orla_extractor::metrics;
use orla_extractor::model::Model;
use orla_extractor::Detection;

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
    /// Every stage in order, skipping those whose artefacts exist; then measures the model.
    Pipeline(PipelineArgs),
    /// Measure an extractor (an expert's or the domain's model directory) against gold objects.
    Evaluate(EvaluateArgs),
    /// Serve an extractor over Zenoh: frame batches in, detections out (replicas share the load).
    Serve(ServeArgs),
    /// Draw a grid of frames with what an extractor found (boxes, centres) beside gold.
    Show(ShowArgs),
}

/// The domain and where its pipeline lives.
#[derive(Args, Clone)]
pub struct DomainArgs {
    /// Domain name (see `orla envs list`).
    #[arg(long)]
    pub domain: String,
    /// Pipeline root (default `runs/extractor/<domain>`).
    #[arg(long)]
    pub root: Option<PathBuf>,
}

impl DomainArgs {
    fn resolve(&self) -> Result<(Domain, Layout)> {
        let domain = Domain::from_name(&self.domain).with_context(|| {
            let known: Vec<&str> = Domain::ALL.iter().map(|d| d.name()).collect();
            format!("unknown domain `{}` (known: {})", self.domain, known.join(", "))
        })?;
        let root = self.root.clone().unwrap_or_else(|| Layout::default_root(domain.name()));
        Ok((domain, Layout::new(root)))
    }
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
}

/// Frames labelled per instance by default: the first of its training split. The experts' forward
/// pass is the pipeline's slowest stage after training (~20 ms a frame on 2 cores), and the
/// detector's 90-second budget sees ~8,000 frames per instance a few times over at most.
pub const LABEL_FRAMES: usize = 8_000;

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
}

/// `orla extractor pipeline`.
#[derive(Args)]
pub struct PipelineArgs {
    #[command(flatten)]
    domain: DomainArgs,
    /// Time budget of each expert, in seconds.
    #[arg(long, default_value_t = 600.0)]
    expert_seconds: f64,
    /// Step budget of each expert (whichever budget ends first; a step budget makes the result
    /// independent of the machine's load).
    #[arg(long)]
    expert_steps: Option<u64>,
    /// Time budget of the detector, in seconds.
    #[arg(long, default_value_t = 90.0)]
    detector_seconds: f64,
    /// Step budget of the detector (whichever budget ends first).
    #[arg(long)]
    detector_steps: Option<usize>,
    /// Channels of the experts' four down blocks.
    #[arg(long, default_value = "32,64,128,256", value_parser = parse_channels)]
    channels: [usize; 4],
    /// Seed of every stage.
    #[arg(long, default_value_t = 4)]
    seed: u64,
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
    run: super::cluster::RunFlags,
    /// This replica's id.
    #[arg(long, default_value_t = 0)]
    id: u32,
    #[command(flatten)]
    zenoh: super::cluster::ZenohFlags,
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

fn parse_channels(text: &str) -> Result<[usize; 4], String> {
    let v: Vec<usize> = text
        .split(',')
        .map(|s| s.trim().parse::<usize>().map_err(|e| format!("`{s}`: {e}")))
        .collect::<Result<_, _>>()?;
    v.try_into()
        .map_err(|v: Vec<usize>| format!("expected four channel counts, got {}", v.len()))
}

/// Seed offset of evaluation episodes, far from collection's seeds.
const EVAL_SEED: u64 = 0xE7A1_0000;

/// Run one `extractor` subcommand.
pub fn run(command: ExtractorCommand) -> Result<()> {
    match command {
        ExtractorCommand::Collect(a) => collect(&a),
        ExtractorCommand::TrainExpert(a) => train_expert(&a),
        ExtractorCommand::Label(a) => label(&a.domain, a.max_frames),
        ExtractorCommand::TrainDetector(a) => train_detector(&a.domain, a.seconds, a.steps, a.seed),
        ExtractorCommand::FitTypes(a) => fit_types(&a.domain, a.seed),
        ExtractorCommand::Pipeline(a) => pipeline(&a),
        ExtractorCommand::Evaluate(a) => evaluate(&a),
        ExtractorCommand::Show(a) => show(&a),
        ExtractorCommand::Serve(a) => serve(&a),
    }
}

fn collect(a: &CollectArgs) -> Result<()> {
    let (domain, layout) = a.domain.resolve()?;
    let mut options = CollectOptions::paper_defaults(domain);
    options.train_episodes = a.train_episodes.unwrap_or(options.train_episodes);
    options.val_episodes = a.val_episodes.unwrap_or(options.val_episodes);
    options.max_frames = a.max_frames;
    options.seed = a.seed;
    let specs = domain.train_suite();
    let data = layout.data();
    eprintln!(
        "collecting {} + {} random-policy episodes on each of {} instances into {}",
        options.train_episodes,
        options.val_episodes,
        specs.len(),
        data.display()
    );
    collect_domain(domain, &specs, &data, options, |i| {
        println!(
            "{:<4} {:<40} train {:>6} frames  val {:>6} frames  max objects {}",
            i.slug, i.spec, i.train_frames, i.val_frames, i.max_objects
        );
    })?;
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

fn train_detector(d: &DomainArgs, seconds: f64, steps: usize, seed: u64) -> Result<()> {
    let (_, layout) = d.resolve()?;
    let meta = DatasetMeta::load(&layout.data()).context("run `orla extractor collect` first")?;
    let opts = orla_extractor::detector::TrainOptions {
        max_seconds: seconds,
        max_steps: steps,
        seed,
        ..Default::default()
    };
    let bar = progress_bar(1000, "{bar:30} {percent:>3}% {elapsed_precise} {msg}");
    let report = orla_extractor::pipeline::train_detector(&layout, &meta, &opts, |p| {
        let f = (p.step as f64 / opts.max_steps as f64).max(p.seconds / opts.max_seconds);
        bar.set_position((f.min(1.0) * 1000.0) as u64);
        bar.set_message(format!("step {} loss {:.4}", p.step, p.losses.total()));
    })?;
    bar.finish_and_clear();
    println!(
        "detector: {} steps in {:.0} s, final losses {:?}, saved in {}",
        report.steps,
        report.seconds,
        report.final_losses,
        layout.model().display()
    );
    Ok(())
}

fn fit_types(d: &DomainArgs, seed: u64) -> Result<()> {
    let (domain, layout) = d.resolve()?;
    let meta = DatasetMeta::load(&layout.data()).context("run `orla extractor collect` first")?;
    let k = domain.info().type_names.len();
    let report = orla_extractor::pipeline::fit_types(&layout, &meta, k, seed)?;
    println!(
        "types: k-means with k = {k} over {} labelled objects, cluster sizes {:?}, saved in {}",
        report.objects,
        report.sizes,
        layout.model().join("types.json").display()
    );
    Ok(())
}

fn pipeline(a: &PipelineArgs) -> Result<()> {
    let (domain, layout) = a.domain.resolve()?;
    let skip = |what: &str, path: &std::path::Path| {
        let exists = path.exists();
        if exists {
            eprintln!("{what}: {} exists, skipped", path.display());
        }
        exists
    };
    if !skip("collect", &layout.data().join("dataset.json")) {
        collect(&CollectArgs {
            domain: a.domain.clone(),
            train_episodes: None,
            val_episodes: None,
            max_frames: 25_000,
            seed: a.seed,
        })?;
    }
    let meta = DatasetMeta::load(&layout.data())?;
    for instance in &meta.instances {
        if !skip("train-expert", &layout.expert(&instance.slug).join("expert.json")) {
            train_expert(&TrainExpertArgs {
                domain: a.domain.clone(),
                instance: instance.slug.clone(),
                seconds: a.expert_seconds,
                steps: a.expert_steps,
                batch: 8,
                channels: a.channels,
                seed: a.seed,
            })?;
        }
    }
    if meta.instances.iter().any(|i| !layout.labels(&i.slug).exists()) {
        label(&a.domain, LABEL_FRAMES)?;
    } else {
        eprintln!("label: every instance's labels exist, skipped");
    }
    if !skip("train-detector", &layout.model().join("detector.json")) {
        train_detector(
            &a.domain,
            a.detector_seconds,
            a.detector_steps.unwrap_or(usize::MAX),
            a.seed,
        )?;
    }
    if !skip("fit-types", &layout.model().join("types.json")) {
        fit_types(&a.domain, a.seed)?;
    }
    let mut envs: Vec<String> = domain.train_suite().iter().map(|s| s.to_string()).collect();
    envs.extend(domain.test_suite().iter().map(|s| s.to_string()));
    evaluate(&EvaluateArgs {
        model: layout.model(),
        env: envs,
        episodes: 10,
        frames: 2000,
        tolerance: 2.0,
        json: false,
    })
}

fn train_expert(a: &TrainExpertArgs) -> Result<()> {
    let (_, layout) = a.domain.resolve()?;
    let data = layout.data();
    let meta = DatasetMeta::load(&data).context("run `orla extractor collect` first")?;
    let instance = meta.instance(&a.instance)?.clone();
    let dir = DatasetMeta::instance_dir(&data, &instance.slug);
    let train = FrameSet::load(&dir, "train")?;
    let val = FrameSet::load(&dir, "val")?;
    let background = estimate_background(&train)?;
    let base = ExpertConfig::new(meta.width, meta.height, instance.max_objects.max(1));
    let frames = (0..train.len()).map(|i| train.frame(i));
    let object_radius_px = typical_object_radius(frames, train.size, &background, base.fg_threshold).unwrap_or(0.0);
    let cfg = ExpertConfig {
        channels: a.channels,
        ..base.with_object_radius(object_radius_px)
    };
    let mut expert = Expert::new(cfg, background, a.seed)?;
    eprintln!(
        "expert for {} ({}): {} train / {} val frames, K = {}, object radius {:.1} px, {} parameters, budget {} s",
        instance.slug,
        instance.spec,
        train.len(),
        val.len(),
        expert.config().objects,
        expert.config().object_radius_px,
        expert.parameter_count(),
        a.seconds
    );
    let opts = TrainOptions {
        batch: a.batch,
        max_steps: a.steps.unwrap_or(u64::MAX),
        max_seconds: a.seconds,
        seed: a.seed,
        ..TrainOptions::default()
    };
    let bar = progress_bar(1000, "{bar:30} {percent:>3}% {elapsed_precise} {msg}");
    let report = expert.train(&train, &val, &opts, |p| {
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
        if !bar.is_hidden() {
            return;
        }
        if p.step % 50 == 0 {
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
    })?;
    bar.finish_and_clear();
    let out = layout.expert(&instance.slug);
    expert.save(&out)?;
    // Measured against gold on (at most 2,000 of) the validation frames; gold is read here and
    // nowhere in training.
    let val = val.slice(0..val.len().min(2_000));
    let pred = Model::Expert(expert).detect(&val)?;
    let binding = metrics::evaluate(&pred, &val.gold, 2.0)?;
    let report_json = serde_json::json!({
        "instance": instance.spec,
        "train": report,
        "validation_against_gold": binding,
    });
    let path = out.join("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report_json)?)
        .with_context(|| format!("writing {}", path.display()))?;
    println!(
        "{}: {} steps in {:.0} s, kept step {} (val rec {:.4}); on validation frames vs gold: {binding}",
        out.display(),
        report.steps,
        report.seconds,
        report.best_step,
        report.best_val_reconstruction
    );
    Ok(())
}

fn label(a: &DomainArgs, max_frames: usize) -> Result<()> {
    if max_frames == 0 {
        bail!("--max-frames must be at least 1");
    }
    let (_, layout) = a.resolve()?;
    let data = layout.data();
    let meta = DatasetMeta::load(&data).context("run `orla extractor collect` first")?;
    for instance in &meta.instances {
        let dir = layout.expert(&instance.slug);
        let expert = Expert::load(&dir).with_context(|| {
            format!(
                "no expert for {} ({}): run `orla extractor train-expert --instance {}`",
                instance.slug, instance.spec, instance.slug
            )
        })?;
        let train = FrameSet::load(&DatasetMeta::instance_dir(&data, &instance.slug), "train")?;
        let train = train.slice(0..train.len().min(max_frames));
        let centres = expert.centres(&train)?;
        let (threshold, radius) = (expert.config().fg_threshold, expert.config().object_radius_px);
        let labels: Vec<Vec<Detection>> = centres
            .iter()
            .enumerate()
            .map(|(i, c)| label_frame(train.frame(i), train.size, expert.background(), c, threshold, radius))
            .collect();
        let path = layout.labels(&instance.slug);
        save_labels(&path, &labels)?;
        let report = metrics::evaluate(&labels, &train.gold, 2.0)?;
        println!(
            "{} ({}): {} frames labelled into {}; vs gold: {report}",
            instance.slug,
            instance.spec,
            labels.len(),
            path.display()
        );
    }
    Ok(())
}

/// Fresh random-policy frames of `spec` on evaluation seeds.
fn eval_frames(spec: &str, episodes: u32, frames: usize) -> Result<FrameSet> {
    let spec = EnvSpec::parse(spec)?;
    Ok(collect_frames(&spec, episodes, frames, EVAL_SEED)?)
}

fn evaluate(a: &EvaluateArgs) -> Result<()> {
    let model = Model::load(&a.model)?;
    if !a.json {
        println!(
            "{} {}: a detection counts within {} px of a gold centre",
            model.kind(),
            a.model.display(),
            a.tolerance
        );
    }
    for spec in &a.env {
        let set = eval_frames(spec, a.episodes, a.frames)?;
        let pred = model.detect(&set)?;
        let report = metrics::evaluate(&pred, &set.gold, a.tolerance)?;
        if a.json {
            let mut v = serde_json::to_value(&report)?;
            v["env"] = serde_json::Value::String(spec.clone());
            v["model"] = serde_json::Value::String(a.model.display().to_string());
            println!("{v}");
        } else {
            println!("{spec:<40} {report}");
        }
    }
    Ok(())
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
        (None, Some(r)) => orla_learner::serial::extractor_dir(r),
        (None, None) => bail!("--model DIR or --config FILE is required"),
    };
    let run_id = a.run.run_id_of(resolved.as_ref())?;
    let settings = orla_extractor::service::ServiceSettings {
        model_dir,
        run_id,
        id: a.id,
    };
    let shutdown = orla_transport::Shutdown::new();
    super::cluster::stop_on_signals(&shutdown);
    let session = orla_transport::open(&a.zenoh.role_args(), orla_transport::Mode::Client)?;
    let result = orla_extractor::service::run(&settings, &session, &shutdown);
    let _ = zenoh::Wait::wait(session.close());
    let s = result?;
    println!(
        "extractor service done: {} queries answered, {} frames in {} model calls, {} garbage, {} refused",
        s.answered, s.frames, s.batches, s.garbage, s.refused
    );
    Ok(())
}

/// Colours of the overlay: gold boxes, found boxes, found centres.
const GOLD: Rgb = Rgb([255, 230, 0]);
const FOUND: Rgb = Rgb([255, 0, 255]);

fn show(a: &ShowArgs) -> Result<()> {
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let model = Model::load(&a.model)?;
    let all = eval_frames(&a.env, 3, 400)?;
    let step = (all.len() / a.frames).max(1);
    let picked: Vec<usize> = (0..all.len()).step_by(step).take(a.frames).collect();
    let mut set = FrameSet::new(all.size);
    for &i in &picked {
        set.pixels.extend_from_slice(all.frame(i));
        set.gold.push(all.gold[i].clone());
    }
    let pred = model.detect(&set)?;
    let s = a.scale.max(1);
    let (w, h) = (all.size.width * s, all.size.height * s);
    let cols = (set.len() as f32).sqrt().ceil() as u32;
    let rows = (set.len() as u32).div_ceil(cols);
    let gap = 4;
    let mut canvas = Frame::new(orla_envs::FrameSize {
        width: cols * (w + gap) - gap,
        height: rows * (h + gap) - gap,
    });
    canvas.fill(Rgb([40, 40, 40]));
    for (n, dets) in pred.iter().enumerate() {
        let mut frame = Frame::new(set.size);
        frame.data_mut().copy_from_slice(set.frame(n));
        let mut big = frame.upscale(s);
        let scaled = |b: &orla_envs::BBox| orla_envs::BBox {
            x0: b.x0 * s as f32,
            y0: b.y0 * s as f32,
            x1: b.x1 * s as f32,
            y1: b.y1 * s as f32,
        };
        for g in &set.gold[n] {
            big.outline(&scaled(&g.bbox), GOLD);
        }
        for d in dets {
            big.outline(&scaled(&d.bbox), FOUND);
            let c = [d.center[0] * s as f32, d.center[1] * s as f32];
            big.draw(
                &orla_envs::BBox {
                    x0: c[0] - 1.5,
                    y0: c[1] - 1.5,
                    x1: c[0] + 1.5,
                    y1: c[1] + 1.5,
                },
                orla_envs::Sprite {
                    color: FOUND,
                    shape: orla_envs::Shape::Rect,
                },
            );
        }
        let (cx, cy) = ((n as u32 % cols) * (w + gap), (n as u32 / cols) * (h + gap));
        blit(&mut canvas, &big, cx, cy);
    }
    super::images::save_png(&a.out, &canvas)?;
    println!(
        "{}: {} frames of {} with gold boxes (yellow) and the {}'s boxes and centres (magenta)",
        a.out.display(),
        set.len(),
        a.env,
        model.kind()
    );
    Ok(())
}

/// Copy `src` into `dst` at `(x, y)` (clipped).
fn blit(dst: &mut Frame, src: &Frame, x: u32, y: u32) {
    let (dw, sw) = (dst.size().width as usize, src.size().width as usize);
    let rows = src.size().height.min(dst.size().height.saturating_sub(y)) as usize;
    let cols = src.size().width.min(dst.size().width.saturating_sub(x)) as usize;
    for r in 0..rows {
        let d = ((y as usize + r) * dw + x as usize) * 3;
        let s = r * sw * 3;
        let src_row = &src.data()[s..s + cols * 3];
        dst.data_mut()[d..d + cols * 3].copy_from_slice(src_row);
    }
}
