//! `orla bench training`: a serial training loop's frames/s, beside a CleanRL-style PyTorch loop
//! on the same environments (`bench/peers/`, run through the Python package) in the same sitting.
//!
//! Both run the shipped config's hyperparameters from the first frame at ε = 0.05 (the steady state
//! of a long run: a forward every frame) and are timed over the same window of frames after
//! learning has started, so the figure is what a long run costs per frame, not the fast random
//! start. Ours is `orla train --serial` in a child process on a temporary run directory, timed from
//! its `metrics.jsonl`; the peer prints its own window.

use std::path::Path;
use std::process::Command;

use anyhow::{Context, Result};
use orla_learner::records::{read_jsonl, MetricsLine};

use super::Report;

/// What `bench training` compares.
pub struct TrainingBench<'a> {
    /// Frames of each run.
    pub frames: u64,
    /// Frames before the timed window opens.
    pub window_from: u64,
    /// Threads for both.
    pub threads: usize,
    /// A Python with torch and the orla package, for the peer.
    pub peer: Option<&'a str>,
}

/// The config and the peer script of the one method measured so far.
const CONFIG: &str = "configs/column-balls/cnn-dqn.toml";
const PEER: &str = "bench/peers/cleanrl_cnn_dqn.py";
const NAME: &str = "training/column-balls/cnn-dqn";

/// Frames/s and updates/s over a window.
struct Window {
    frames_per_s: f64,
    updates_per_s: f64,
}

/// Run the bench.
pub fn run(report: &Report, bench: &TrainingBench) -> Result<()> {
    anyhow::ensure!(
        bench.window_from < bench.frames,
        "--window-from ({}) must be below --frames ({})",
        bench.window_from,
        bench.frames
    );
    let ours = ours(bench)?;
    let tag = format!("threads={}", bench.threads);
    report.figure(&format!("{NAME}/frames-per-s/{tag}"), ours.frames_per_s, "frames/s");
    report.figure(&format!("{NAME}/updates-per-s/{tag}"), ours.updates_per_s, "updates/s");
    if let Some(python) = bench.peer {
        let peer = peer(python, bench)?;
        report.figure(
            &format!("{NAME}/peer/frames-per-s/{tag}"),
            peer.frames_per_s,
            "frames/s",
        );
        report.figure(
            &format!("{NAME}/peer/updates-per-s/{tag}"),
            peer.updates_per_s,
            "updates/s",
        );
        report.figure(
            &format!("{NAME}/ratio/{tag}"),
            ours.frames_per_s / peer.frames_per_s,
            "× peer",
        );
    }
    Ok(())
}

fn ours(bench: &TrainingBench) -> Result<Window> {
    anyhow::ensure!(
        Path::new(CONFIG).is_file(),
        "run from the repository root ({CONFIG} not found)"
    );
    let out_dir = std::env::temp_dir().join(format!("orla-bench-training-{}", std::process::id()));
    let exe = std::env::current_exe().context("locating the orla binary")?;
    let sets = [
        format!("run.out_dir={}", out_dir.display()),
        "run.name=bench".to_string(),
        format!("train.frames={}", bench.frames),
        "train.log_every=1000".to_string(),
        format!("train.eval_every={}", bench.frames),
        "train.eval_episodes=1".to_string(),
        "train.baseline_episodes=1".to_string(),
        "dqn.eps_start=0.05".to_string(),
    ];
    let mut cmd = Command::new(&exe);
    cmd.args(["train", "--serial", "--quiet", "--config", CONFIG, "--threads"])
        .arg(bench.threads.to_string());
    for s in &sets {
        cmd.arg("--set").arg(s);
    }
    let out = cmd.output().context("running orla train --serial")?;
    let result = if out.status.success() {
        window_of(&out_dir.join("bench").join("metrics.jsonl"), bench.window_from)
    } else {
        Err(anyhow::anyhow!(
            "orla train --serial failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ))
    };
    let _ = std::fs::remove_dir_all(&out_dir);
    result
}

/// The rates between the first metrics line at or past `from` frames and the last line.
fn window_of(metrics: &Path, from: u64) -> Result<Window> {
    let lines: Vec<MetricsLine> = read_jsonl(metrics)?;
    let first = lines
        .iter()
        .find(|l| l.frames >= from)
        .with_context(|| format!("{}: no line at or past frame {from}", metrics.display()))?;
    let last = lines.last().context("no metrics lines")?;
    let seconds = last.wall_s - first.wall_s;
    anyhow::ensure!(
        seconds > 0.0,
        "{}: the window from frame {from} is empty",
        metrics.display()
    );
    Ok(Window {
        frames_per_s: (last.frames - first.frames) as f64 / seconds,
        updates_per_s: (last.updates - first.updates) as f64 / seconds,
    })
}

fn peer(python: &str, bench: &TrainingBench) -> Result<Window> {
    anyhow::ensure!(
        Path::new(PEER).is_file(),
        "run from the repository root ({PEER} not found)"
    );
    let out = Command::new(python)
        .arg(PEER)
        .args(["--frames", &bench.frames.to_string()])
        .args(["--threads", &bench.threads.to_string()])
        .args(["--window-from", &bench.window_from.to_string()])
        .args(["--eps-start", "0.05"])
        .output()
        .with_context(|| format!("running {python} {PEER}"))?;
    anyhow::ensure!(
        out.status.success(),
        "the peer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().last().context("the peer printed nothing")?;
    let v: serde_json::Value = serde_json::from_str(line).with_context(|| format!("the peer's output: {line}"))?;
    let (Some(frames_per_s), Some(updates_per_s)) =
        (v["window_frames_per_s"].as_f64(), v["window_updates_per_s"].as_f64())
    else {
        anyhow::bail!("the peer's output lacks window_frames_per_s / window_updates_per_s: {line}")
    };
    Ok(Window {
        frames_per_s,
        updates_per_s,
    })
}
