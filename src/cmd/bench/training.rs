//! `orla bench training`: serial training loops' frames/s, each beside a PyTorch loop on the same
//! environments (`bench/peers/`, run through the Python package) in the same sitting.
//!
//! The loops are Column-Balls CNN-DQN (peer: a CleanRL-style loop), G-GAT DQN (peer: the same
//! loop written with PyTorch Geometric) and ORLA DQN (no peer: nobody else runs this extractor; it
//! is held to G-GAT's frames/s instead, the `orla-vs-ggat` ratio). All run the shipped config's
//! hyperparameters from the first frame at ε = 0.05 (the steady state of a long run: a forward
//! every frame) and are timed over the same window of frames after learning has started, so the
//! figure is what a long run costs per frame, not the fast random start. Ours is `orla train
//! --serial` in a child process on a temporary run directory, timed from its `metrics.jsonl`; the
//! peer prints its own window.

use std::path::Path;
use std::process::Command;

use anyhow::{Context, Result};
use orla_learner::records::{read_jsonl, MetricsLine};

use super::Report;

/// What `bench training` compares.
pub struct TrainingBench<'a> {
    /// The loops to measure, by [`Loop::name`]; empty: every loop whose inputs exist.
    pub loops: &'a [String],
    /// Frames of each run (default: the loop's own).
    pub frames: Option<u64>,
    /// Frames before the timed window opens.
    pub window_from: u64,
    /// Threads for both.
    pub threads: usize,
    /// A Python with torch (and torch_geometric) and the orla package, for the peers.
    pub peer: Option<&'a str>,
}

/// One training loop the bench measures.
struct Loop {
    /// Its name on the command line and in the figures (`training/column-balls/<name>/...`).
    name: &'static str,
    config: &'static str,
    /// The peer script, if the loop has one.
    peer: Option<&'static str>,
    /// A path the loop needs besides the config (the extractor of method `orla`).
    needs: Option<&'static str>,
    /// Frames of a run unless `--frames` says otherwise: enough for a window of several seconds.
    frames: u64,
}

const LOOPS: [Loop; 3] = [
    Loop {
        name: "cnn-dqn",
        config: "configs/column-balls/cnn-dqn.toml",
        peer: Some("bench/peers/cleanrl_cnn_dqn.py"),
        needs: None,
        frames: 12_000,
    },
    Loop {
        name: "ggat-dqn",
        config: "configs/column-balls/ggat-dqn.toml",
        peer: Some("bench/peers/pyg_ggat_dqn.py"),
        needs: None,
        frames: 30_000,
    },
    Loop {
        name: "orla-dqn",
        config: "configs/column-balls/orla-dqn.toml",
        peer: None,
        needs: Some("runs/extractor/column-balls/model"),
        frames: 30_000,
    },
];

/// Frames/s and updates/s over a window.
pub(super) struct Window {
    pub frames_per_s: f64,
    pub updates_per_s: f64,
}

/// Run the bench.
pub fn run(report: &Report, bench: &TrainingBench) -> Result<()> {
    for name in bench.loops {
        anyhow::ensure!(
            LOOPS.iter().any(|l| l.name == name),
            "unknown loop {name:?} (known: {})",
            LOOPS.map(|l| l.name).join(", ")
        );
    }
    let tag = format!("threads={}", bench.threads);
    // Every loop's inputs are checked before the first one runs, so a missing extractor or a
    // window past the run is an error at once, not after minutes of the other loops.
    let mut chosen = Vec::new();
    for l in &LOOPS {
        if !bench.loops.is_empty() && !bench.loops.iter().any(|n| n == l.name) {
            continue;
        }
        if let Some(needs) = l.needs.filter(|p| !Path::new(p).exists()) {
            let hint = format!(
                "{} needs {needs} (`orla extractor pipeline --domain column-balls`)",
                l.name
            );
            anyhow::ensure!(bench.loops.is_empty(), "{hint}");
            eprintln!("skipped {hint}");
            continue;
        }
        let frames = bench.frames.unwrap_or(l.frames);
        anyhow::ensure!(
            bench.window_from < frames,
            "--window-from ({}) must be below the frames of a run ({frames})",
            bench.window_from
        );
        chosen.push((l, frames));
    }
    let mut measured = Vec::new();
    for (l, frames) in chosen {
        let name = format!("training/column-balls/{}", l.name);
        let ours = ours(l.config, frames, bench)?;
        report.figure(&format!("{name}/frames-per-s/{tag}"), ours.frames_per_s, "frames/s");
        report.figure(&format!("{name}/updates-per-s/{tag}"), ours.updates_per_s, "updates/s");
        if let (Some(python), Some(script)) = (bench.peer, l.peer) {
            let peer = peer(python, script, frames, bench)?;
            report.figure(
                &format!("{name}/peer/frames-per-s/{tag}"),
                peer.frames_per_s,
                "frames/s",
            );
            report.figure(
                &format!("{name}/peer/updates-per-s/{tag}"),
                peer.updates_per_s,
                "updates/s",
            );
            report.figure(
                &format!("{name}/ratio/{tag}"),
                ours.frames_per_s / peer.frames_per_s,
                "× peer",
            );
        }
        measured.push((l.name, ours.frames_per_s));
    }
    let rate = |n: &str| measured.iter().find(|(m, _)| *m == n).map(|(_, r)| *r);
    if let (Some(orla), Some(ggat)) = (rate("orla-dqn"), rate("ggat-dqn")) {
        report.figure(
            &format!("training/column-balls/orla-vs-ggat/{tag}"),
            orla / ggat,
            "× G-GAT",
        );
    }
    Ok(())
}

fn ours(config: &str, frames: u64, bench: &TrainingBench) -> Result<Window> {
    let sets = [
        format!("train.frames={frames}"),
        "train.log_every=1000".to_string(),
        format!("train.eval_every={frames}"),
        "train.eval_episodes=1".to_string(),
        "train.baseline_episodes=1".to_string(),
        "dqn.eps_start=0.05".to_string(),
    ];
    let threads = bench.threads.to_string();
    let run = train_child(config, &["--serial", "--threads", &threads], &sets)?;
    window_of(&run.lines, &run.metrics, bench.window_from)
}

/// A finished `orla train` child: its metrics lines and the most resident memory it was seen to
/// hold.
pub(super) struct ChildRun {
    /// Where its `metrics.jsonl` was (removed with the run directory; for messages).
    pub metrics: std::path::PathBuf,
    pub lines: Vec<MetricsLine>,
    /// `VmHWM` of the child, read every 50 ms while it ran (Linux; `None` elsewhere).
    pub peak_rss_mib: Option<f64>,
}

/// Run `orla train --quiet --config CONFIG ARGS` with `--set` for each of `sets` in a child
/// process on a temporary run directory (removed afterwards) and read its records.
pub(super) fn train_child(config: &str, args: &[&str], sets: &[String]) -> Result<ChildRun> {
    use std::sync::atomic::{AtomicU32, Ordering};
    static RUNS: AtomicU32 = AtomicU32::new(0);
    anyhow::ensure!(
        Path::new(config).is_file(),
        "run from the repository root ({config} not found)"
    );
    let out_dir = std::env::temp_dir().join(format!(
        "orla-bench-train-{}-{}",
        std::process::id(),
        RUNS.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let result = run_child(config, args, sets, &out_dir);
    let _ = std::fs::remove_dir_all(&out_dir);
    result
}

fn run_child(config: &str, args: &[&str], sets: &[String], out_dir: &Path) -> Result<ChildRun> {
    let exe = std::env::current_exe().context("locating the orla binary")?;
    let log = out_dir.join("train.log");
    let mut cmd = Command::new(&exe);
    cmd.args(["train", "--quiet", "--config", config]).args(args);
    let dir_sets = [
        format!("run.out_dir={}", out_dir.display()),
        "run.name=bench".to_string(),
    ];
    for s in dir_sets.iter().chain(sets) {
        cmd.arg("--set").arg(s);
    }
    // The output goes to a file, not a pipe nobody reads while the child runs.
    let file = std::fs::File::create(&log).with_context(|| format!("creating {}", log.display()))?;
    cmd.stdout(file.try_clone()?).stderr(file);
    let mut child = cmd.spawn().context("running orla train")?;
    let status_path = format!("/proc/{}/status", child.id());
    let mut peak_kib: Option<u64> = None;
    let status = loop {
        if let Some(status) = child.try_wait().context("waiting for orla train")? {
            break status;
        }
        if let Some(kib) = std::fs::read_to_string(&status_path)
            .ok()
            .as_deref()
            .and_then(vm_hwm_kib)
        {
            peak_kib = Some(peak_kib.map_or(kib, |p| p.max(kib)));
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    if !status.success() {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        let tail: Vec<&str> = text.lines().rev().take(5).collect();
        anyhow::bail!(
            "orla train --config {config} {} failed ({status}): {}",
            args.join(" "),
            tail.into_iter().rev().collect::<Vec<_>>().join("\n")
        );
    }
    let metrics = out_dir.join("bench").join("metrics.jsonl");
    Ok(ChildRun {
        lines: read_jsonl(&metrics)?,
        metrics,
        peak_rss_mib: peak_kib.map(|k| k as f64 / 1024.0),
    })
}

/// The `VmHWM:` (peak resident set) of a `/proc/PID/status` text, in KiB.
fn vm_hwm_kib(status: &str) -> Option<u64> {
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// The rates between the first metrics line at or past `from` frames and the last line (`metrics`
/// names the file in errors).
pub(super) fn window_of(lines: &[MetricsLine], metrics: &Path, from: u64) -> Result<Window> {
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

fn peer(python: &str, script: &str, frames: u64, bench: &TrainingBench) -> Result<Window> {
    anyhow::ensure!(
        Path::new(script).is_file(),
        "run from the repository root ({script} not found)"
    );
    let out = Command::new(python)
        .arg(script)
        .args(["--frames", &frames.to_string()])
        .args(["--threads", &bench.threads.to_string()])
        .args(["--window-from", &bench.window_from.to_string()])
        .args(["--eps-start", "0.05"])
        .output()
        .with_context(|| format!("running {python} {script}"))?;
    anyhow::ensure!(
        out.status.success(),
        "the peer {script} failed: {}",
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
