//! `orla bench ...`: throughput benchmarks. Speed targets are checked here, never in timed tests.
//!
//! With `--json` every bench prints one `{"bench": NAME, "value": X, "unit": U}` object a line, so
//! results can be collected by scripts; later benches (learner, transport, extractor) use the same
//! format through [`Report`].

use std::time::{Duration, Instant};

use anyhow::Result;
use clap::Subcommand;
use orla_envs::Frame;

mod extractor;
mod learner;
mod pipeline;
mod report;
mod scale;
mod training;
mod transport;

pub use report::{median_of, Report};

/// The `bench` subcommands.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// Environment steps per second for each domain, with and without rendering, on one thread.
    Envs {
        /// One JSON object a line.
        #[arg(long)]
        json: bool,
        /// Seconds to measure each figure (after a warm-up of a tenth of it).
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
        /// Repetitions of each figure; the median is reported.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Measure these instances instead of the built-in domains' largest (repeatable; e.g. an
        /// external `ocatari:Pong`, through its server process).
        #[arg(long = "env")]
        envs: Vec<String>,
    },
    /// GAT DQN updates/s, act/s and Nature-CNN updates/s on 1 and 2 threads (beside PyTorch with --peer).
    Learner {
        /// One JSON object a line.
        #[arg(long)]
        json: bool,
        /// Seconds to measure each figure.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// A Python with torch 2.15 (see docs/performance.md) to run the peer in the same sitting.
        #[arg(long)]
        peer: Option<String>,
        /// Sittings, one after another (ours, then the peer's, each time): each figure is the
        /// median over them, each ratio the median of the sittings' ratios, shown with the range.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
        sittings: u32,
    },
    /// Experience ingest, weights broadcast and latest-weights query, each beside raw Zenoh.
    Transport {
        /// One JSON object a line.
        #[arg(long)]
        json: bool,
        /// Seconds to measure each figure.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Every session with the secure profile (fresh keys; figures named `transport-tls/` or
        /// `transport-quic/`, after `--link`).
        #[arg(long)]
        secure: bool,
        /// The secure profile's link: tls (the default) or quic.
        #[arg(long, value_name = "tls|quic", default_value = "tls", requires = "secure")]
        link: orla_transport::secure::SecureLink,
    },
    /// Expert training step (batch 16) and detector frames/s (batch 1, 16), beside PyTorch with --peer.
    Extractor {
        /// One JSON object a line.
        #[arg(long)]
        json: bool,
        /// Timed expert steps (the median is reported).
        #[arg(long, default_value_t = 5)]
        steps: usize,
        /// Seconds to measure each detector figure.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// A Python with torch 2.15 (see docs/performance.md) to run the peer in the same sitting.
        #[arg(long)]
        peer: Option<String>,
    },
    /// Serial training loops' frames/s (Column-Balls CNN-DQN, G-GAT, ORLA), each beside a PyTorch
    /// loop on the same environments with --peer (CleanRL-style; PyTorch Geometric for G-GAT).
    Training {
        /// One JSON object a line.
        #[arg(long)]
        json: bool,
        /// A loop to measure (repeatable): cnn-dqn, ggat-dqn, orla-dqn. Default: all three, ORLA
        /// only where its extractor exists (runs/extractor/column-balls/model).
        #[arg(long = "loop", value_name = "LOOP")]
        loops: Vec<String>,
        /// Frames of each run. Default: 12,000 for CNN-DQN, 30,000 for the graph loops.
        #[arg(long)]
        frames: Option<u64>,
        /// Frames before the timed window opens (past `dqn.learning_starts`).
        #[arg(long, default_value_t = 4_000)]
        window_from: u64,
        /// Threads for tensor maths, ours and the peer's.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// A Python with torch, torch_geometric and the orla package (see bench/peers/README.md) to run the peers.
        #[arg(long)]
        peer: Option<String>,
    },
    /// How costs grow: the G-GAT update against nodes per graph and the weights broadcast against
    /// actors (beside PyTorch with --peer), with --svg plots of the curves.
    Scale {
        /// One JSON object a line.
        #[arg(long)]
        json: bool,
        /// Nodes per graph of the GAT curve (comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "2,4,8,16,32")]
        nodes: Vec<usize>,
        /// Actor sessions of the broadcast curve (comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16,32")]
        actors: Vec<usize>,
        /// Seconds to measure each figure.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
        /// Threads for tensor maths, ours and the peer's.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=256))]
        threads: u32,
        /// A Python with torch (see bench/peers/README.md) to run the GAT peer in the same sitting.
        #[arg(long)]
        peer: Option<String>,
        /// Write the curves as SVGs into this directory.
        #[arg(long)]
        svg: Option<std::path::PathBuf>,
        /// Also the training-throughput curve: a whole `orla train` run (the default G-GAT
        /// Column-Balls config) per count of actors per training instance (comma-separated) and
        /// per --train-every. Minutes: quiet the machine first.
        #[arg(long, value_delimiter = ',')]
        training_actors: Vec<usize>,
        /// `dqn.train_every` of the training curve's runs (comma-separated), one curve each.
        #[arg(long, value_delimiter = ',', default_value = "4,64")]
        train_every: Vec<u64>,
        /// Frames of each training-curve run.
        #[arg(long, default_value_t = 40_000)]
        training_frames: u64,
    },
    /// One domain's whole extractor pipeline into a fresh directory, each stage's seconds and the
    /// evaluate figures, at the paper campaign's step budgets. Minutes: quiet the machine first.
    Pipeline {
        /// One JSON object a line.
        #[arg(long)]
        json: bool,
        /// The domain (see `orla envs list`).
        #[arg(long, default_value = "column-balls")]
        domain: String,
        /// Steps of each expert. Default: the campaign's budget for the domain (840; Navigation
        /// 800; Pizza 1,600).
        #[arg(long)]
        expert_steps: Option<u64>,
        /// Steps of the detector.
        #[arg(long, default_value_t = 4_000)]
        detector_steps: usize,
        /// Channels of the experts' four down blocks.
        #[arg(long, default_value = "32,64,128,256", value_parser = super::extractor::parse_channels)]
        channels: [usize; 4],
        /// Where the pipeline writes (must not exist). Default: runs/bench/pipeline/<domain>.
        #[arg(long)]
        root: Option<std::path::PathBuf>,
    },
    /// One thread count of `bench learner`, in its own process (used by `bench learner`).
    #[command(hide = true)]
    LearnerChild {
        /// Thread count (already set in RAYON_NUM_THREADS by the parent).
        #[arg(long)]
        threads: usize,
        /// Seconds to measure each figure.
        #[arg(long)]
        seconds: f64,
    },
}

/// Run a `bench` subcommand.
pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Envs {
            json,
            seconds,
            repeats,
            envs: specs,
        } => envs(&Report::new(json), seconds, repeats.max(1), &specs),
        BenchCommand::Transport {
            json,
            seconds,
            secure,
            link,
        } => transport::run(&Report::new(json), seconds, secure.then_some(link)),
        BenchCommand::Learner {
            json,
            seconds,
            peer,
            sittings,
        } => learner::run(&Report::new(json), json, seconds, peer.as_deref(), sittings as usize),
        BenchCommand::Extractor {
            json,
            steps,
            seconds,
            peer,
        } => extractor::run(&Report::new(json), json, steps, seconds, peer.as_deref()),
        BenchCommand::Training {
            json,
            loops,
            frames,
            window_from,
            threads,
            peer,
        } => training::run(
            &Report::new(json),
            &training::TrainingBench {
                loops: &loops,
                frames,
                window_from,
                threads,
                peer: peer.as_deref(),
            },
        ),
        BenchCommand::Scale {
            json,
            nodes,
            actors,
            seconds,
            threads,
            peer,
            svg,
            training_actors,
            train_every,
            training_frames,
        } => scale::run(
            &Report::new(json),
            &scale::ScaleBench {
                nodes: &nodes,
                actors: &actors,
                seconds,
                threads: threads as usize,
                peer: peer.as_deref(),
                svg: svg.as_deref(),
                training: (!training_actors.is_empty()).then_some(scale::TrainingCurve {
                    actors_per_instance: &training_actors,
                    train_every: &train_every,
                    frames: training_frames,
                    config: "configs/column-balls/ggat-dqn.toml",
                }),
            },
        ),
        BenchCommand::Pipeline {
            json,
            domain,
            expert_steps,
            detector_steps,
            channels,
            root,
        } => pipeline::run(
            &Report::new(json),
            &pipeline::PipelineBench {
                domain: super::extractor::domain_named(&domain)?,
                expert_steps,
                detector_steps,
                channels,
                root: root.as_deref(),
            },
        ),
        BenchCommand::LearnerChild { threads, seconds } => learner::measure_here(&Report::new(true), threads, seconds),
    }
}

/// One instance per domain, each the largest of its suites (the slowest to step and draw).
const BENCH_SPECS: [&str; 5] = [
    "column-balls:balls=5,columns=random",
    "diagonal-balls:balls=5",
    "multitype-balls:green=3,red=2",
    "navigation:goal=any",
    "pizza:pizzas=5",
];

fn envs(report: &Report, seconds: f64, repeats: usize, specs: &[String]) -> Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("warning: this is a debug build; build with --release for meaningful figures");
    }
    let budget = Duration::from_secs_f64(seconds.max(0.01));
    let specs: Vec<&str> = if specs.is_empty() {
        BENCH_SPECS.to_vec()
    } else {
        specs.iter().map(String::as_str).collect()
    };
    for spec in specs {
        for render in [false, true] {
            let mut env = orla_envs::make_str(spec)?;
            let mut frame = Frame::new(env.frame_size());
            let mut runs: Vec<f64> = Vec::new();
            let _ = steps_per_second(env.as_mut(), &mut frame, render, budget / 10)?;
            for _ in 0..repeats {
                runs.push(steps_per_second(env.as_mut(), &mut frame, render, budget)?);
            }
            let name = format!("envs/{spec}/{}", if render { "step+render" } else { "step" });
            report.figure(&name, median_of(&runs, &name)?, "steps/s");
        }
    }
    Ok(())
}

/// Random-policy steps per second for `budget`, resetting at episode ends, optionally drawing
/// every frame.
fn steps_per_second(env: &mut dyn orla_envs::Env, frame: &mut Frame, render: bool, budget: Duration) -> Result<f64> {
    // A xorshift stream: the policy's cost should not dominate what is measured.
    let mut x: u64 = 0x2545_f491_4f6c_dd1d;
    let n = env.num_actions() as u64;
    let mut seed = 0;
    env.reset(seed)?;
    let start = Instant::now();
    let mut steps: u64 = 0;
    loop {
        for _ in 0..1024 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            if env.step((x % n) as usize)?.done() {
                seed += 1;
                env.reset(seed)?;
            }
            if render {
                env.render(frame);
            }
        }
        steps += 1024;
        std::hint::black_box(frame.data()[0]);
        let elapsed = start.elapsed();
        if elapsed >= budget {
            return Ok(steps as f64 / elapsed.as_secs_f64());
        }
    }
}
