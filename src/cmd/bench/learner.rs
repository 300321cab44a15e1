//! `orla bench learner`: the learner's hot paths beside the PyTorch peer.
//!
//! Figures (each the median of repeated timed windows):
//! - `learner/gat-dqn-update`: one Double-DQN update through `orla_learner::dqn::Dqn::update`
//!   (batch 32 graphs of up to 6 nodes with 9 features, hidden 128, Huber loss, clip 10, Adam) —
//!   the shapes of the PyTorch peer script `torch_gat_dqn_bench.py` (found by `peer_script` below);
//! - `learner/gat-act`: one greedy action on one graph;
//! - `learner/cnn-dqn-update`: one Nature-CNN dueling DQN update, batch 32 of 4×84×84.
//!
//! Each thread count runs in a child process of its own (the thread pools are sized once per
//! process). With `--peer PYTHON` the peer script runs right after, in the same sitting, and the
//! ratios are printed. `--sittings N` repeats the whole sitting N times and prints medians.

use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result};
use candle_core::{DType, Device, Module, Tensor, D};
use candle_nn::{VarBuilder, VarMap};
use orla_envs::symbolic::Graph;
use orla_learner::config::DqnConfig;
use orla_learner::dqn::Dqn;
use orla_learner::net::{NetInput, NetSpec};
use orla_learner::replay::Transition;
use orla_learner::state::Obs;
use orla_models::cnn::{NatureCnnConfig, NatureCnnDueling};
use orla_models::{sorted_vars, Adam, AdamConfig};
use rand::{Rng, SeedableRng};

use super::report::Report;

/// Median rate (calls per second) of `f` over `windows` windows of about `seconds / windows` each.
pub(super) fn rate(mut f: impl FnMut() -> Result<()>, seconds: f64, windows: usize) -> Result<f64> {
    for _ in 0..3 {
        f()?;
    }
    let mut rates = Vec::new();
    for _ in 0..windows.max(1) {
        let start = Instant::now();
        let mut n = 0u64;
        while start.elapsed().as_secs_f64() < seconds / windows.max(1) as f64 || n < 2 {
            f()?;
            n += 1;
        }
        rates.push(n as f64 / start.elapsed().as_secs_f64());
    }
    super::report::median_of(&rates, "timed windows")
}

/// A graph of `nodes` nodes with 9 random features each.
pub(super) fn random_graph(rng: &mut impl Rng, nodes: usize) -> Obs {
    Obs::Graph(Graph {
        num_nodes: nodes,
        feature_dim: 9,
        features: (0..nodes * 9).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect(),
    })
}

/// 32 transitions between random graphs (`nodes` draws each pair's node count), random actions
/// of 3 and rewards in [-1, 1].
pub(super) fn random_transitions<R: Rng>(rng: &mut R, mut nodes: impl FnMut(&mut R) -> usize) -> Vec<Transition> {
    (0..32)
        .map(|_| {
            let n = nodes(rng);
            Transition {
                obs: random_graph(rng, n),
                action: rng.random_range(0..3),
                reward: rng.random::<f32>() * 2.0 - 1.0,
                discount: 0.99,
                next_obs: random_graph(rng, n),
            }
        })
        .collect()
}

/// Measure this process's figures (thread count fixed by the parent through RAYON_NUM_THREADS).
pub fn measure_here(report: &Report, threads: usize, seconds: f64) -> Result<()> {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(0);
    let spec = NetSpec {
        input: NetInput::Graph {
            feature_dim: 9,
            num_types: 4,
            hidden: 128,
            heads: 1,
            layers: 2,
            velocity_scale: 10.0,
            relative_to: None,
        },
        num_actions: 3,
    };
    let cfg = DqnConfig {
        n_step: 1,
        ..DqnConfig::default()
    };
    let mut dqn = Dqn::new(spec, cfg, 0)?;
    // As in the peer: 4 real nodes, and each of the last 2 present with probability 1/2.
    let transitions = random_transitions(&mut rng, |r| {
        4 + usize::from(r.random::<bool>()) + usize::from(r.random::<bool>())
    });
    let batch: Vec<&Transition> = transitions.iter().collect();
    let update = rate(|| Ok(dqn.update(&batch).map(|_| ())?), seconds, 5)?;
    report.figure(
        &format!("learner/gat-dqn-update/threads={threads}"),
        update,
        "updates/s",
    );
    let one = random_graph(&mut rng, 6);
    let act = rate(|| Ok(dqn.greedy(&one).map(|_| ())?), seconds, 5)?;
    report.figure(&format!("learner/gat-act/threads={threads}"), act, "acts/s");

    // Nature CNN: the peer's update (Q(s,a) by one-hot, max target, smooth L1, Adam; no clip).
    let dev = Device::Cpu;
    let make = || -> Result<(VarMap, NatureCnnDueling)> {
        let vm = VarMap::new();
        let cfg = NatureCnnConfig {
            in_channels: 4,
            height: 84,
            width: 84,
            num_actions: 3,
        };
        let net = NatureCnnDueling::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
        orla_models::init::reseed(&vm, 0)?;
        Ok((vm, net))
    };
    let (vm, cnn) = make()?;
    let (_tvm, target) = make()?;
    let mut adam = Adam::new(sorted_vars(&vm), AdamConfig::default());
    let x = Tensor::rand(0f32, 1.0, (32, 4, 84, 84), &dev)?;
    let x2 = Tensor::rand(0f32, 1.0, (32, 4, 84, 84), &dev)?;
    let mut onehot = vec![0f32; 32 * 3];
    for i in 0..32 {
        onehot[i * 3 + rng.random_range(0..3)] = 1.0;
    }
    let onehot = Tensor::from_vec(onehot, (32, 3), &dev)?;
    let r = Tensor::rand(-1f32, 1.0, 32, &dev)?;
    // Sharded over the threads as `Dqn::update` shards its batch.
    let vars: Vec<candle_core::Var> = sorted_vars(&vm).into_iter().map(|(_, v)| v).collect();
    let shards = orla_models::shards::default_shards(32);
    let mut cnn_step = || -> Result<()> {
        let (grads, _) = orla_models::shards::sharded_gradients(&vars, &shards, |sh| {
            let part = |t: &Tensor| t.narrow(0, sh.start, sh.len());
            let q = (cnn.forward(&part(&x)?)? * part(&onehot)?)?.sum(D::Minus1)?;
            let q2 = target.forward(&part(&x2)?)?.detach().max(D::Minus1)?;
            let y = (part(&r)? + q2.affine(0.99, 0.0)?)?;
            let loss = (orla_learner::dqn::huber(&(q - y)?, 1.0)?.sum_all()? / 32.0)?;
            Ok::<_, orla_learner::LearnerError>((loss, ()))
        })?;
        adam.step(&grads)?;
        Ok(())
    };
    let cnn_rate = rate(&mut cnn_step, seconds.max(3.0), 3)?;
    report.figure(
        &format!("learner/cnn-dqn-update/threads={threads}"),
        cnn_rate,
        "updates/s",
    );
    Ok(())
}

/// Run every thread count in a child process, then the peer if asked, `sittings` times in turn;
/// print each figure (the median over the sittings, with their range when there are several).
///
/// A ratio is taken within each sitting (ours over the peer's figure measured right after it) and
/// its median reported: on a shared machine both sides' speeds drift by up to 2× within minutes,
/// so a ratio of two medians from different moments would mean less.
pub fn run(report: &Report, json: bool, seconds: f64, peer: Option<&str>, sittings: usize) -> Result<()> {
    let mut figures = Figures::default();
    for sitting in 0..sittings.max(1) {
        let ours = measure_children(seconds)?;
        for (name, value, unit) in &ours {
            figures.add(name, *value, unit);
        }
        if let Some(python) = peer {
            for (name, value, unit) in measure_peer(python)? {
                figures.add(&format!("peer/{name}"), value, &unit);
                if let Some((_, o, _)) = ours.iter().find(|(n, _, _)| *n == name) {
                    figures.add(&format!("ratio/{name}"), o / value, "x");
                }
            }
        }
        if sittings > 1 && !json {
            eprintln!("sitting {} of {sittings} done", sitting + 1);
        }
    }
    for (name, values, unit) in &figures.0 {
        report.summary(name, values, unit)?;
    }
    if peer.is_none() && !json {
        println!("(add --peer /path/to/python with torch installed to run the PyTorch peer beside these)");
    }
    Ok(())
}

/// Figures in the order first seen, each with its values over the sittings.
#[derive(Default)]
struct Figures(Vec<(String, Vec<f64>, String)>);

impl Figures {
    fn add(&mut self, name: &str, value: f64, unit: &str) {
        match self.0.iter_mut().find(|(n, _, _)| n == name) {
            Some((_, values, _)) => values.push(value),
            None => self.0.push((name.to_string(), vec![value], unit.to_string())),
        }
    }
}

/// Our figures on 1 and on 2 threads, each thread count in a child process of its own.
fn measure_children(seconds: f64) -> Result<Vec<(String, f64, String)>> {
    let exe = std::env::current_exe().context("locating the orla binary")?;
    let mut figures = Vec::new();
    for threads in [1usize, 2] {
        let out = Command::new(&exe)
            .args([
                "bench",
                "learner-child",
                "--threads",
                &threads.to_string(),
                "--seconds",
                &seconds.to_string(),
            ])
            .env("RAYON_NUM_THREADS", threads.to_string())
            .output()
            .context("running the bench child")?;
        anyhow::ensure!(
            out.status.success(),
            "bench child failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        for line in String::from_utf8_lossy(&out.stdout).lines() {
            let v: serde_json::Value = serde_json::from_str(line).context("bench child output")?;
            let (Some(name), Some(value), Some(unit)) = (v["bench"].as_str(), v["value"].as_f64(), v["unit"].as_str())
            else {
                anyhow::bail!("bench child printed an unexpected line: {line}")
            };
            figures.push((name.to_string(), value, unit.to_string()));
        }
    }
    Ok(figures)
}

/// The peer's figures on 1 and on 2 threads, under our names.
fn measure_peer(python: &str) -> Result<Vec<(String, f64, String)>> {
    let mut figures = Vec::new();
    for threads in [1usize, 2] {
        for (key, val) in run_peer(python, "torch_gat_dqn_bench.py", threads)? {
            let (ours_name, unit) = match key.as_str() {
                "gat_dqn_update_per_s" => ("learner/gat-dqn-update", "updates/s"),
                "gat_act_per_s" => ("learner/gat-act", "acts/s"),
                "cnn_dqn_update_per_s" => ("learner/cnn-dqn-update", "updates/s"),
                _ => continue,
            };
            figures.push((format!("{ours_name}/threads={threads}"), val, unit.to_string()));
        }
    }
    Ok(figures)
}

/// Run peer script `name` on `threads` threads; its `key value` output lines.
pub fn run_peer(python: &str, name: &str, threads: usize) -> Result<Vec<(String, f64)>> {
    run_peer_script(python, &peer_script(name)?, &[threads.to_string()])
}

/// Run `script` with `python` and `args`; its `key value` output lines (others are skipped).
pub fn run_peer_script(python: &str, script: &std::path::Path, args: &[String]) -> Result<Vec<(String, f64)>> {
    let out = Command::new(python)
        .arg(script)
        .args(args)
        .output()
        .with_context(|| format!("running {python} {}", script.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "peer {} failed: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|line| {
            let mut parts = line.split_whitespace();
            let key = parts.next()?;
            let val = parts.next()?.parse::<f64>().ok()?;
            Some((key.to_string(), val))
        })
        .collect())
}

/// A peer script in `shared/peers/` beside the repository (as laid out for developers and CI).
fn peer_script(name: &str) -> Result<std::path::PathBuf> {
    for base in [
        std::path::PathBuf::from("../shared/peers"),
        std::path::PathBuf::from("shared/peers"),
    ] {
        let p = base.join(name);
        if p.is_file() {
            return Ok(p);
        }
    }
    anyhow::bail!("cannot find shared/peers/{name} beside the repository")
}
