//! `orla bench scale`: how two costs grow with the size of the problem, as curves.
//!
//! - **The GAT update against objects per graph.** Every node attends to every other, so a layer's
//!   attention is quadratic in the nodes while its projections are linear: one Double-DQN update
//!   (batch 32 graphs of exactly N nodes, the shipped G-GAT: hidden 128, 4 heads, 2 layers) and one
//!   greedy action, for each N. With `--peer PYTHON` the dense PyTorch form of the same network
//!   (`bench/peers/torch_gat_nodes.py`) runs right after at the same sizes.
//! - **The weights broadcast against actors**: the learner's put of one weights version until every
//!   actor session has decoded it and loaded it into its network (and the raw Zenoh time to deliver
//!   the bytes), G-GAT and Nature-CNN sizes, over one loopback router.
//!
//! - **Training throughput against actors** (`--training-actors 1,2,4,8,16`, off by default: it
//!   is whole runs, minutes): `orla train` of the default G-GAT Column-Balls config in a child
//!   process (one process: embedded router, learner, N actors per training instance, the eval
//!   actor) for each N and each `--train-every`, with frames/s and updates/s between its first and
//!   last metrics lines, weights versions a second and the process's peak RSS.
//!
//! `--svg DIR` draws the curves.

use std::path::Path;

use anyhow::{Context, Result};
use orla_campaign::figure::{lines_svg, Series};
use orla_learner::config::DqnConfig;
use orla_learner::dqn::Dqn;
use orla_learner::net::NetSpec;
use orla_transport::secure::RoleKind;
use rand::SeedableRng;
use zenoh::Session;

use super::learner::{random_graph, random_transitions, rate, run_peer_script};
use super::report::Report;
use super::training::{train_child, window_of};
use super::transport::{broadcast_p50, cnn_spec, gat_spec, shipped_gat, Loopback};

/// The PyTorch peer of the GAT curve, run from the repository root.
const PEER: &str = "bench/peers/torch_gat_nodes.py";

/// What `orla bench scale` measures.
pub struct ScaleBench<'a> {
    /// Nodes per graph of the GAT curve.
    pub nodes: &'a [usize],
    /// Actor sessions of the broadcast curve.
    pub actors: &'a [usize],
    /// Seconds per figure.
    pub seconds: f64,
    /// Tensor-maths threads (set in `RAYON_NUM_THREADS` by `main` for this process).
    pub threads: usize,
    /// A Python with torch for the GAT peer.
    pub peer: Option<&'a str>,
    /// Where to write the SVGs.
    pub svg: Option<&'a Path>,
    /// The training-throughput curve, if asked for.
    pub training: Option<TrainingCurve<'a>>,
}

/// The `orla train` runs of the training-throughput curve.
pub struct TrainingCurve<'a> {
    /// Actors per training instance, one run each (per replay ratio).
    pub actors_per_instance: &'a [usize],
    /// `dqn.train_every` values, one curve each.
    pub train_every: &'a [u64],
    /// Frames of each run.
    pub frames: u64,
    /// The config the runs train.
    pub config: &'a str,
}

impl TrainingCurve<'_> {
    /// Refuse bad counts before any measurement starts.
    fn check(&self) -> Result<()> {
        anyhow::ensure!(
            !self.actors_per_instance.is_empty() && self.actors_per_instance.iter().all(|a| (1..=64).contains(a)),
            "--training-actors: give actors per instance in 1..=64, e.g. 1,2,4,8,16"
        );
        anyhow::ensure!(
            !self.train_every.is_empty() && self.train_every.iter().all(|e| (1..=1024).contains(e)),
            "--train-every: give values in 1..=1024, e.g. 4,64"
        );
        anyhow::ensure!(self.frames >= 1000, "--training-frames: at least 1000");
        Ok(())
    }
}

/// The figures of one training run.
struct TrainingPoint {
    frames_per_s: f64,
    updates_per_s: f64,
    versions_per_s: f64,
    peak_rss_mib: Option<f64>,
}

/// Run the bench.
pub fn run(report: &Report, b: &ScaleBench) -> Result<()> {
    anyhow::ensure!(
        !b.nodes.is_empty() && b.nodes.iter().all(|n| (1..=256).contains(n)),
        "--nodes: give node counts in 1..=256, e.g. 2,4,8,16,32"
    );
    anyhow::ensure!(
        !b.actors.is_empty() && b.actors.iter().all(|a| (1..=256).contains(a)),
        "--actors: give actor counts in 1..=256, e.g. 1,2,4,8,16,32"
    );
    if let Some(training) = &b.training {
        training.check()?;
    }
    let t = b.threads;
    let mut update = Vec::new();
    let mut act = Vec::new();
    for &n in b.nodes {
        let (u, a) = gat_at(n, b.seconds)?;
        report.figure(
            &format!("scale/gat-dqn-update/threads={t}/nodes={n}"),
            u,
            "ms per update",
        );
        report.figure(&format!("scale/gat-act/threads={t}/nodes={n}"), a, "µs per action");
        update.push((n as f64, u));
        act.push((n as f64, a));
    }
    let mut update_series = vec![Series {
        label: format!("orla, {t} thread(s)"),
        points: update,
    }];
    if let Some(python) = b.peer {
        let script = Path::new(PEER);
        anyhow::ensure!(script.is_file(), "run from the repository root ({PEER} not found)");
        let mut args = vec![t.to_string()];
        args.extend(b.nodes.iter().map(usize::to_string));
        let mut peer = Vec::new();
        for (key, value) in run_peer_script(python, script, &args)? {
            let Some(n) = key
                .strip_prefix("update_ms_nodes=")
                .and_then(|n| n.parse::<usize>().ok())
            else {
                continue;
            };
            report.figure(
                &format!("peer/scale/gat-dqn-update/threads={t}/nodes={n}"),
                value,
                "ms per update",
            );
            if let Some((_, ours)) = update_series[0].points.iter().find(|p| p.0 == n as f64) {
                report.figure(
                    &format!("ratio/scale/gat-dqn-update/threads={t}/nodes={n}"),
                    value / ours,
                    "x (PyTorch's time / ours)",
                );
            }
            peer.push((n as f64, value));
        }
        anyhow::ensure!(
            peer.len() == b.nodes.len(),
            "the peer printed {} of {} node counts",
            peer.len(),
            b.nodes.len()
        );
        update_series.push(Series {
            label: format!("PyTorch (dense), {t} thread(s)"),
            points: peer,
        });
    }

    let broadcast = broadcast_curves(report, b.actors, b.seconds)?;
    let training = match &b.training {
        Some(t) => training_curves(report, t)?,
        None => Vec::new(),
    };

    if let Some(dir) = b.svg {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let write = |name: &str, svg: String| -> Result<()> {
            let path = dir.join(name);
            std::fs::write(&path, svg).with_context(|| format!("writing {}", path.display()))?;
            eprintln!("wrote {}", path.display());
            Ok(())
        };
        write(
            "gat-update-vs-nodes.svg",
            lines_svg(
                "G-GAT Double-DQN update, batch 32 (hidden 128, 4 heads, 2 layers)",
                "nodes per graph",
                "ms per update",
                &update_series,
            ),
        )?;
        for (name, curves) in &broadcast {
            write(
                &format!("weights-broadcast-{name}-vs-actors.svg"),
                lines_svg(
                    &format!(
                        "{} weights broadcast: the put until every actor has them (loopback router)",
                        name.to_uppercase()
                    ),
                    "actor sessions",
                    "ms (median)",
                    curves,
                ),
            )?;
        }
        if let Some(t) = &b.training {
            let name = Path::new(t.config).display();
            for (file, unit, curves) in &training {
                write(
                    &format!("training-{file}-vs-actors.svg"),
                    lines_svg(
                        &format!("orla train ({name}), one process"),
                        "actors per training instance",
                        unit,
                        curves,
                    ),
                )?;
            }
        }
    }
    Ok(())
}

/// Train once per `train_every` and actor count; the figures, and three sets of curves (file
/// stem, unit, one series per `train_every`): frames/s, updates/s and peak RSS against actors.
fn training_curves(report: &Report, t: &TrainingCurve) -> Result<Vec<(&'static str, &'static str, Vec<Series>)>> {
    let mut curves: Vec<(&'static str, &'static str, Vec<Series>)> = vec![
        ("frames", "frames/s", Vec::new()),
        ("updates", "updates/s", Vec::new()),
        ("rss", "peak RSS (MiB)", Vec::new()),
    ];
    for &every in t.train_every {
        let mut points: [Vec<(f64, f64)>; 3] = Default::default();
        for &per in t.actors_per_instance {
            let p = training_point(t, every, per)?;
            let tag = format!("scale/training/train_every={every}/actors_per_instance={per}");
            report.figure(&format!("{tag}/frames-per-s"), p.frames_per_s, "frames/s");
            report.figure(&format!("{tag}/updates-per-s"), p.updates_per_s, "updates/s");
            report.figure(&format!("{tag}/weights-versions-per-s"), p.versions_per_s, "versions/s");
            let x = per as f64;
            points[0].push((x, p.frames_per_s));
            points[1].push((x, p.updates_per_s));
            if let Some(rss) = p.peak_rss_mib {
                report.figure(&format!("{tag}/peak-rss"), rss, "MiB");
                points[2].push((x, rss));
            }
        }
        for (curve, points) in curves.iter_mut().zip(points) {
            curve.2.push(Series {
                label: format!("train_every {every}"),
                points,
            });
        }
    }
    Ok(curves)
}

/// One `orla train` run at `every` and `per` actors per instance, timed between its first and last
/// metrics lines (ten in a run).
fn training_point(t: &TrainingCurve, every: u64, per: usize) -> Result<TrainingPoint> {
    let frames = t.frames;
    let sets = [
        format!("train.frames={frames}"),
        format!("train.eval_every={frames}"),
        "train.eval_episodes=1".to_string(),
        "train.baseline_episodes=1".to_string(),
        format!("train.log_every={}", frames / 10),
        format!("dqn.train_every={every}"),
        format!("distributed.actors_per_instance={per}"),
    ];
    let run = train_child(t.config, &[], &sets)?;
    let w = window_of(&run.lines, &run.metrics, 0)?;
    let version = |l: &orla_learner::records::MetricsLine| {
        l.distributed
            .as_ref()
            .map(|d| d.weights_version as f64)
            .context("a metrics line without the distributed fields: not a distributed run")
    };
    let (first, last) = (&run.lines[0], &run.lines[run.lines.len() - 1]);
    let versions_per_s = (version(last)? - version(first)?) / (last.wall_s - first.wall_s);
    Ok(TrainingPoint {
        frames_per_s: w.frames_per_s,
        updates_per_s: w.updates_per_s,
        versions_per_s,
        peak_rss_mib: run.peak_rss_mib,
    })
}

/// One update's time (ms) and one greedy action's (µs) on graphs of exactly `n` nodes.
fn gat_at(n: usize, seconds: f64) -> Result<(f64, f64)> {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(n as u64);
    let cfg = DqnConfig {
        n_step: 1,
        ..DqnConfig::default()
    };
    let mut dqn = Dqn::new(shipped_gat(9, 4), cfg, 0)?;
    let transitions = random_transitions(&mut rng, |_| n);
    let batch: Vec<_> = transitions.iter().collect();
    let updates = rate(|| Ok(dqn.update(&batch).map(|_| ())?), seconds, 5)?;
    let one = random_graph(&mut rng, n);
    let acts = rate(|| Ok(dqn.greedy(&one).map(|_| ())?), seconds, 5)?;
    Ok((1e3 / updates, 1e6 / acts))
}

/// The broadcast time (ms, median) to each count of actor sessions, decoded and loaded (orla) and
/// raw: for GAT and for CNN weights, two curves each.
fn broadcast_curves(report: &Report, counts: &[usize], seconds: f64) -> Result<Vec<(&'static str, Vec<Series>)>> {
    let net = Loopback::start(None)?;
    let learner = net.client(RoleKind::Learner)?;
    let mut actors: Vec<Session> = Vec::new();
    let mut curves: Vec<(&'static str, Vec<Series>)> = Vec::new();
    for (name, _) in KINDS {
        let series = |label: &str| Series {
            label: label.to_string(),
            points: Vec::new(),
        };
        curves.push((
            name,
            vec![
                series("decoded and loaded (orla)"),
                series("the bytes arrived (raw Zenoh)"),
            ],
        ));
    }
    for &count in counts {
        while actors.len() < count {
            actors.push(net.client(RoleKind::Actor)?);
        }
        for (k, (name, spec)) in KINDS.into_iter().enumerate() {
            for (s, orla) in [true, false].into_iter().enumerate() {
                let tag = format!("{name}-{count}");
                let p50 = broadcast_p50(spec(), &tag, &learner, &actors[..count], seconds, orla)? / 1e3;
                let what = if orla { "orla" } else { "raw_zenoh" };
                report.figure(
                    &format!("scale/weights-{name}-broadcast-{what}/actors={count}"),
                    p50,
                    "ms (median)",
                );
                curves[k].1[s].points.push((count as f64, p50));
            }
        }
    }
    net.close(actors.into_iter().chain([learner]));
    Ok(curves)
}

/// A network whose weights a broadcast curve sends.
type SpecOf = fn() -> NetSpec;

/// The two weights sizes of the broadcast curves.
const KINDS: [(&str, SpecOf); 2] = [("gat", gat_spec), ("cnn", cnn_spec)];
