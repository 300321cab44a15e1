//! `orla`: the one command-line entry point of orla.
//!
//! The binary only parses arguments, starts logging and calls into the library crates; every
//! subcommand lives in a module of `cmd/`.

mod cmd;

use clap::{Parser, Subcommand};

/// Object-centric RL policies that transfer zero-shot to more objects, other dynamics and longer
/// distances than any they trained on (ORLA).
#[derive(Parser)]
#[command(name = "orla", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect the five domains: list them, render frames and GIFs, measure the baselines.
    #[command(subcommand)]
    Envs(cmd::envs::EnvsCommand),
    /// Train a policy: router, learner and actors in one process over Zenoh (`--serial`: every
    /// role in one deterministic loop).
    Train(cmd::train::TrainArgs),
    /// The learner role: replay from the network, updates, weights back (see deploy/).
    Learner(cmd::cluster::LearnerArgs),
    /// An actor role: one training instance (`--instance I`) or the evaluation (`--eval`).
    Actor(cmd::cluster::ActorArgs),
    /// A Zenoh router (what `zenohd` does), so a deployment needs no other binary.
    Router(cmd::cluster::RouterArgs),
    /// A live view of a distributed run: the roles up and the learner's rates.
    Watch(cmd::watch::WatchArgs),
    /// The secure profile's keys: `orla keys init DIR`, then `--secure DIR` on every role.
    #[command(subcommand)]
    Keys(cmd::keys::KeysCommand),
    /// The object extractor: collect frames, train experts, label, train the detector, measure.
    #[command(subcommand)]
    Extractor(cmd::extractor::ExtractorCommand),
    /// Evaluate a checkpoint greedily on any instances, with the normalised score.
    Eval(cmd::train::EvalArgs),
    /// The Navigation goal-coverage map of a checkpoint (paper Figure 4), printed and drawn.
    Coverage(cmd::train::CoverageArgs),
    /// A run's evaluation curves: a table of normalised scores and an SVG chart.
    Curves(cmd::curves::CurvesArgs),
    /// Run an experiment campaign: every cell and seed without results, records committed as
    /// they finish.
    Sweep(cmd::sweep::SweepArgs),
    /// A campaign's records as a Markdown report with figures and confidence intervals.
    Report(cmd::report::ReportArgs),
    /// Benchmarks (`--json` prints one `{"bench", "value", "unit"}` object a line).
    #[command(subcommand)]
    Bench(cmd::bench::BenchCommand),
}

/// Zenoh's runtime threads, unless `ZENOH_RUNTIME` says otherwise. Zenoh routes a message on the
/// receive thread of the link it came in on, and with congestion control `Block` that thread waits
/// while the outgoing queue is full. A router has 2 receive threads by default: two actors' chunks
/// blocked on the learner's full queue took both, nothing was left to read the learner's socket,
/// and the run stopped until the blocked-send timeout closed a link. That happened in `orla train`
/// (the router and every role in one process; the CNN config's 1 MB chunks did it within seconds).
/// A standalone `orla router` with 12 CNN actors also stalled with a receive thread blocked in a
/// push (fixed together with `wire::serve_latest`'s replier). With more receive threads than links
/// the learner's link always has one. Set for the commands that route: `orla train` and `orla
/// router` (a client role reads one link, its router's).
const ZENOH_RUNTIME_DEFAULT: &str = "(rx: (worker_threads: 16))";

/// Every buffer of a training step (im2col columns, activations, gradients) is freshly allocated;
/// mimalloc keeps and reuses those pages where glibc unmaps large blocks and faults them in again.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // The command's own tensor-maths thread count first: `configure_threads` only fills in what is
    // still unset (one thread per physical core). Acting and evaluation run batch-1 forwards.
    let threads = match &cli.command {
        Command::Train(a) => a.threads(),
        Command::Learner(a) => a.threads(),
        Command::Actor(_) | Command::Eval(_) | Command::Coverage(_) => Some(1),
        Command::Bench(cmd::bench::BenchCommand::Transport { .. }) => Some(1),
        Command::Bench(cmd::bench::BenchCommand::Scale { threads, .. }) => Some(*threads as usize),
        _ => None,
    };
    if let Some(n) = threads {
        cmd::train::set_threads(n);
    }
    orla_models::shards::configure_threads();
    // Only the commands that route need it; set before any thread exists and before Zenoh reads it
    // (at its first use).
    let routes = matches!(cli.command, Command::Train(_) | Command::Router(_));
    if routes && std::env::var_os("ZENOH_RUNTIME").is_none() {
        std::env::set_var("ZENOH_RUNTIME", ZENOH_RUNTIME_DEFAULT);
    }
    init_logging();
    let result = match cli.command {
        Command::Envs(c) => cmd::envs::run(c),
        Command::Bench(c) => cmd::bench::run(c),
        Command::Train(a) => cmd::train::train(a),
        Command::Learner(a) => cmd::cluster::learner(a),
        Command::Actor(a) => cmd::cluster::actor(a),
        Command::Router(a) => cmd::cluster::router(a),
        Command::Keys(c) => cmd::keys::run(c),
        Command::Watch(a) => cmd::watch::run(a),
        Command::Extractor(c) => cmd::extractor::run(c),
        Command::Eval(a) => cmd::train::eval(a),
        Command::Coverage(a) => cmd::train::coverage(a),
        Command::Curves(a) => cmd::curves::run(a),
        Command::Sweep(a) => cmd::sweep::run(a),
        Command::Report(a) => cmd::report::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Zenoh's access control warns, now and then on a router over QUIC, that a session's link has
/// several network interfaces and that rules naming an interface may misapply; orla's
/// rules name certificates and users, never interfaces, so under the default filter this one
/// warning (the only one that module logs) is left out. With `RUST_LOG` set, everything it asks
/// for is shown.
const UNHELPFUL_WARNING_TARGET: &str = "zenoh::net::routing::interceptor::access_control";

/// Log to stderr at `info` (or as `RUST_LOG` says), colours only on a terminal.
fn init_logging() {
    use tracing_subscriber::prelude::*;
    let (filter, default_filter) = match tracing_subscriber::EnvFilter::try_from_default_env() {
        Ok(filter) => (filter, false),
        Err(_) => (tracing_subscriber::EnvFilter::new("info"), true),
    };
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr()) && std::env::var_os("NO_COLOR").is_none();
    let shown = tracing_subscriber::filter::filter_fn(move |m| {
        !(default_filter && *m.level() == tracing::Level::WARN && m.target() == UNHELPFUL_WARNING_TARGET)
    });
    tracing_subscriber::registry()
        .with(filter)
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_ansi(ansi)
                .with_filter(shown),
        )
        .init();
}
