//! Tiny-budget training runs through the binary, as a user runs them: the run directory, the
//! checkpoint, `orla eval` and `orla coverage` on it, determinism, and config errors.

mod util;

use std::path::{Path, PathBuf};

use orla_learner::records::MetricsLine;
use util::{ok, orla, orla_with, png_size, scratch, stderr};

fn tiny_run(config: &str, out: &Path, name: &str, frames: u64) -> PathBuf {
    tiny_run_with(config, out, name, frames, &[], &[])
}

/// [`tiny_run`] with extra environment variables (`ORLA_PYTHON` for external instances) and
/// extra `--set` overrides, applied after the tiny budget's own.
fn tiny_run_with(
    config: &str,
    out: &Path,
    name: &str,
    frames: u64,
    vars: &[(&str, &str)],
    extra_sets: &[String],
) -> PathBuf {
    let sets = [
        format!("run.out_dir={}", out.display()),
        format!("run.name={name}"),
        format!("train.frames={frames}"),
        format!("train.eval_every={}", frames / 2),
        "train.eval_episodes=2".into(),
        "train.baseline_episodes=2".into(),
        format!("train.log_every={}", frames / 4),
        format!("train.checkpoint_every={frames}"),
        "dqn.learning_starts=200".into(),
        "dqn.target_sync=50".into(),
    ];
    let mut args = vec!["train", "--serial", "--quiet", "--config", config];
    for s in sets.iter().chain(extra_sets) {
        args.push("--set");
        args.push(s);
    }
    ok(&orla_with(&args, vars));
    out.join(name)
}

fn lines(p: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn ggat_dqn_run_writes_its_directory_and_its_checkpoint_evaluates() {
    let out = scratch("ggat");
    let run = tiny_run("configs/column-balls/ggat-dqn.toml", &out, "cb", 1200);
    for f in [
        "config.toml",
        "baselines.json",
        "metrics.jsonl",
        "eval.jsonl",
        "checkpoints/latest",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let ckpt = run.join("checkpoints/frames-1200");
    for f in [
        "model.safetensors",
        "target.safetensors",
        "optimizer.safetensors",
        "checkpoint.json",
    ] {
        assert!(ckpt.join(f).is_file(), "{f} missing");
    }
    let metrics = lines(&run.join("metrics.jsonl"));
    assert_eq!(metrics.len(), 4);
    let last = metrics.last().unwrap();
    assert_eq!(last["frames"], 1200);
    assert!(last["updates"].as_u64().unwrap() > 0, "it learned: {last}");
    assert!(last["losses/td"].as_f64().unwrap().is_finite());
    let evals = lines(&run.join("eval.jsonl"));
    assert_eq!(evals.len(), 2 * 5, "two evaluations of 3 train + 2 test instances");
    assert!(evals.iter().all(|e| e["normalised"].is_number()));

    // The resolved config re-runs as it is.
    let resolved = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(resolved.contains("frames = 1200"), "{resolved}");

    let text = ok(&orla(&[
        "eval",
        "--checkpoint",
        run.to_str().unwrap(),
        "--env",
        "diagonal-balls:balls=4",
        "--episodes",
        "2",
        "--json",
    ]));
    let rec: serde_json::Value = serde_json::from_str(text.lines().next().unwrap()).unwrap();
    assert_eq!(rec["env"], "diagonal-balls:balls=4");
    assert_eq!(rec["episodes"], 2);
    // Every greedy step is counted under its action (noop, left, right): at least one a ball.
    let counts: Vec<u64> = serde_json::from_value(rec["action_counts"].clone()).unwrap();
    assert_eq!(counts.len(), 3, "{rec}");
    assert!(counts.iter().sum::<u64>() >= 2 * 4, "{rec}");

    let svg = out.join("curves.svg");
    let table = ok(&orla(&[
        "curves",
        "--run",
        run.to_str().unwrap(),
        "--out",
        svg.to_str().unwrap(),
    ]));
    assert_eq!(
        table
            .lines()
            .filter(|l| l.trim_start().starts_with("600") || l.trim_start().starts_with("1200"))
            .count(),
        2,
        "{table}"
    );
    let chart = std::fs::read_to_string(&svg).unwrap();
    assert!(
        chart.starts_with("<svg") && chart.matches("<polyline").count() == 5,
        "one curve per instance"
    );

    let o = orla(&["eval", "--checkpoint", run.to_str().unwrap(), "--env", "pizza:pizzas=3"]);
    assert!(!o.status.success(), "a column-balls policy cannot read pizza");
    assert!(stderr(&o).contains("actions"), "{}", stderr(&o));
    std::fs::remove_dir_all(out).ok();
}

#[test]
fn serial_mode_is_deterministic_for_a_seed() {
    let out = scratch("det");
    let a = tiny_run("configs/column-balls/ggat-dqn.toml", &out, "a", 800);
    let b = tiny_run("configs/column-balls/ggat-dqn.toml", &out, "b", 800);
    let strip = |v: Vec<serde_json::Value>| -> Vec<serde_json::Value> {
        v.into_iter()
            .map(|mut l| {
                for k in MetricsLine::WALL_CLOCK_FIELDS {
                    l.as_object_mut().unwrap().remove(k);
                }
                l
            })
            .collect()
    };
    assert_eq!(
        strip(lines(&a.join("metrics.jsonl"))),
        strip(lines(&b.join("metrics.jsonl")))
    );
    assert_eq!(lines(&a.join("eval.jsonl")), lines(&b.join("eval.jsonl")));
    let wa = std::fs::read(a.join("checkpoints/frames-800/model.safetensors")).unwrap();
    let wb = std::fs::read(b.join("checkpoints/frames-800/model.safetensors")).unwrap();
    assert_eq!(wa, wb, "identical weights");
    std::fs::remove_dir_all(out).ok();
}

#[test]
fn navigation_run_draws_a_coverage_map() {
    let out = scratch("nav");
    let run = tiny_run("configs/navigation/ggat-dqn.toml", &out, "nav", 800);
    let png = out.join("coverage.png");
    let text = ok(&orla(&[
        "coverage",
        "--checkpoint",
        run.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]));
    assert!(text.contains("goal coverage:"), "{text}");
    assert_eq!(
        text.lines().filter(|l| l.len() == 11).count(),
        11,
        "an 11x11 map: {text}"
    );
    assert_eq!(png_size(&png), (264, 264), "11 × 11 cells of 24 pixels");
    std::fs::remove_dir_all(out).ok();
}

#[test]
fn every_shipped_config_runs_a_tiny_budget() {
    let out = scratch("configs");
    let mut n = 0;
    for domain in std::fs::read_dir("configs").unwrap() {
        let domain = domain.unwrap().path();
        // Campaigns are not training configs (their own test resolves every cell's config).
        if domain.ends_with("campaigns") {
            continue;
        }
        for cfg in std::fs::read_dir(domain).unwrap() {
            let cfg = cfg.unwrap().path();
            // Method `orla` needs a trained extractor: tests/extractor.rs trains a tiny one and runs it.
            if cfg
                .file_name()
                .is_some_and(|f| f.to_string_lossy().starts_with("orla-"))
            {
                continue;
            }
            // Configs of real games need the Atari venv (`make venv-atari`, which .ci/run makes
            // before the tests); without it they are named and left out.
            let text = std::fs::read_to_string(&cfg).unwrap();
            let external = ["\"gym\"", "\"ocatari\"", "\"hackatari\""]
                .iter()
                .any(|d| text.contains(&format!("domain = {d}")));
            // Absolute but not canonical: the venv's python is a symlink that must stay one.
            let atari_python = std::env::current_dir().unwrap().join(".venv-atari/bin/python");
            let python = atari_python.is_file().then_some(atari_python);
            let vars: Vec<(&str, &str)> = match (&python, external) {
                (_, false) => vec![],
                (Some(p), true) => vec![("ORLA_PYTHON", p.to_str().unwrap())],
                (None, true) => {
                    eprintln!("{}: no .venv-atari (make venv-atari), not run", cfg.display());
                    continue;
                }
            };
            let name = format!("c{n}");
            // One evaluation (at the end) of one episode: a real game's episode is thousands of
            // frames, and the test asks only that every config trains, evaluates and checkpoints.
            let frames = 400;
            let once = [
                format!("train.eval_every={frames}"),
                "train.eval_episodes=1".into(),
                "train.baseline_episodes=1".into(),
            ];
            let run = tiny_run_with(cfg.to_str().unwrap(), &out, &name, frames, &vars, &once);
            let evals = lines(&run.join("eval.jsonl"));
            assert!(
                !evals.is_empty() && evals.iter().all(|e| e["frames"] == frames && e["episodes"] == 1),
                "{}: {evals:?}",
                cfg.display()
            );
            assert!(run.join("checkpoints/latest").is_file(), "{}", cfg.display());
            n += 1;
        }
    }
    assert!(n >= 10, "configs for every domain and method: found {n}");
    std::fs::remove_dir_all(out).ok();
}

#[test]
fn config_errors_name_the_field() {
    let o = orla(&[
        "train",
        "--serial",
        "--config",
        "configs/column-balls/ggat-dqn.toml",
        "--set",
        "dqn.gamma=2",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("dqn.gamma"));
    let o = orla(&["train", "--serial", "--config", "no/such.toml"]);
    assert!(stderr(&o).contains("no/such.toml"));
}

/// The recorded output of `orla train --serial --set train.frames=20000 --threads 1` (the default
/// config), from before the learner was restructured, one folder per matrix kernel
/// ([`gemm_kernel`]). Regenerate only when a change is *meant* to alter a serial run's numbers:
/// `ORLA_BLESS=1 cargo test --test train golden` on a machine of each kernel, then say why in the
/// commit.
const GOLDEN: &str = "tests/golden/serial-ggat-dqn-20k";

/// The matrix-multiply kernel candle's `gemm` picks at run time: AVX-512 where the CPU has it,
/// else FMA. The kernels sum in different orders, so the first updates differ in their last bits
/// and a 20,000-frame run's numbers differ entirely; each kernel is deterministic on its own.
fn gemm_kernel() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return "avx512f";
        }
        if std::arch::is_x86_feature_detected!("fma") {
            return "fma";
        }
    }
    "other"
}

/// Fields that depend on the wall clock, or that runs written before them did not have.
const NOT_COMPARED: [&str; 4] = ["time", "wall_s", "charts/fps", "charts/updates_per_s"];

/// Every field of `reference` (less [`NOT_COMPARED`]) has the same value in `got`.
fn assert_same_fields(what: &str, line: usize, reference: &serde_json::Value, got: &serde_json::Value) {
    let (Some(want), Some(have)) = (reference.as_object(), got.as_object()) else {
        panic!("{what} line {line}: not JSON objects");
    };
    for (k, v) in want {
        if NOT_COMPARED.contains(&k.as_str()) {
            continue;
        }
        assert_eq!(have.get(k), Some(v), "{what} line {line}: field `{k}` changed");
    }
}

#[test]
fn golden_serial_run_writes_the_recorded_metrics_evaluations_and_weights() {
    let out = scratch("golden");
    let out_set = format!("run.out_dir={}", out.display());
    let args = [
        "train",
        "--serial",
        "--quiet",
        "--threads",
        "1",
        "--set",
        "train.frames=20000",
        "--set",
        &out_set,
    ];
    ok(&orla(&args));
    let run = out.join("column-balls-ggat-dqn");
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join(GOLDEN).join(gemm_kernel());
    let files = ["metrics.jsonl", "eval.jsonl", "baselines.json", "model.safetensors"];
    let produced = |f: &str| match f {
        "model.safetensors" => run.join("checkpoints/frames-20000").join(f),
        _ => run.join(f),
    };
    if std::env::var_os("ORLA_BLESS").is_some() {
        std::fs::create_dir_all(&golden).unwrap();
        for f in files {
            std::fs::copy(produced(f), golden.join(f)).unwrap();
        }
    }
    assert!(
        golden.is_dir(),
        "no recorded run for the `{}` matrix kernel in {}: record one with ORLA_BLESS=1 on such a machine",
        gemm_kernel(),
        golden.display()
    );
    for f in ["metrics.jsonl", "eval.jsonl"] {
        let (want, got) = (lines(&golden.join(f)), lines(&produced(f)));
        assert_eq!(want.len(), got.len(), "{f}: number of lines");
        for (i, (w, g)) in want.iter().zip(&got).enumerate() {
            assert_same_fields(f, i + 1, w, g);
        }
    }
    let read = |p: PathBuf| std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert!(
        read(golden.join("baselines.json")) == read(produced("baselines.json")),
        "baselines.json changed"
    );
    assert!(
        read(golden.join("model.safetensors")) == read(produced("model.safetensors")),
        "the final weights changed"
    );
    std::fs::remove_dir_all(out).ok();
}

/// The Python that reads TensorBoard files: `ORLA_PYTHON`, else the repository's `.venv` (what
/// `.ci/run` creates), else `python3` from the PATH.
fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("ORLA_PYTHON") {
        return p.into();
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    if venv.is_file() {
        venv
    } else {
        "python3".into()
    }
}

#[test]
fn tensorboard_events_carry_every_metrics_line() {
    let out = scratch("tb");
    let run = tiny_run("configs/column-balls/ggat-dqn.toml", &out, "tb", 800);
    let metrics: Vec<MetricsLine> = orla_learner::records::read_jsonl(&run.join("metrics.jsonl")).unwrap();
    assert_eq!(metrics.len(), 4);
    let events: Vec<PathBuf> = std::fs::read_dir(&run)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("events.out.tfevents.")
        })
        .collect();
    assert_eq!(events.len(), 1, "one event file beside metrics.jsonl: {events:?}");

    // Our own reader: the framing and both CRCs check, and every line's scalars are there.
    let scalars = orla_learner::tensorboard::read_scalars(&std::fs::read(&events[0]).unwrap()).unwrap();
    for line in &metrics {
        for (tag, value) in line.scalars() {
            let found = scalars.iter().find(|s| s.tag == tag && s.step == line.frames as i64);
            let found = found.unwrap_or_else(|| panic!("{tag} at {} missing", line.frames));
            assert_eq!(found.value, value as f32, "{tag} at {}", line.frames);
        }
    }

    // TensorBoard's own readers, where the Python packages are installed.
    let o = std::process::Command::new(python())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tensorboard_check.py"))
        .arg(&run)
        .output();
    match o {
        Ok(o) if o.status.code() == Some(3) => {
            eprintln!(
                "skipped the TensorBoard reader check: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            );
        }
        Err(e) => eprintln!("skipped the TensorBoard reader check: no Python ({e})"),
        Ok(o) => {
            let text = ok(&o);
            let read: serde_json::Value = serde_json::from_str(&text).unwrap();
            let eps = read["charts/epsilon"]
                .as_array()
                .unwrap_or_else(|| panic!("no charts/epsilon in {text}"));
            assert_eq!(eps.len(), metrics.len());
            for (point, line) in eps.iter().zip(&metrics) {
                assert_eq!(point[0].as_u64(), Some(line.frames));
                let want = line.epsilon.unwrap() as f32;
                assert_eq!(point[1].as_f64().map(|v| v as f32), Some(want));
            }
            assert!(read["losses/td"].as_array().is_some_and(|p| !p.is_empty()), "{text}");
        }
    }
    std::fs::remove_dir_all(out).ok();
}

#[test]
fn a_sweep_runs_every_job_once_writes_its_records_and_skips_finished_jobs() {
    let out = scratch("sweep");
    let campaign = out.join("tiny.toml");
    let text = format!(
        r#"
[campaign]
name = "tiny"
results = "{results}"
runs = "{runs}"
final_episodes = 2
[[cell]]
name = "column-balls/ggat-dqn"
config = "configs/column-balls/ggat-dqn.toml"
set = ["train.frames=600", "train.eval_every=300", "train.eval_episodes=1", "train.baseline_episodes=1",
       "train.log_every=300", "train.checkpoint_every=300", "dqn.learning_starts=200",
       "env.train=[\"column-balls:balls=1\"]", "env.test=[\"column-balls:balls=2\"]"]
seeds = [0, 1]
[[cell]]
name = "column-balls/ggat-dqn-distributed"
config = "configs/column-balls/ggat-dqn.toml"
runtime = "distributed"
set = ["train.frames=600", "train.eval_every=300", "train.eval_episodes=1", "train.baseline_episodes=1",
       "train.log_every=300", "dqn.learning_starts=200", "env.train=[\"column-balls:balls=1\"]",
       "env.test=[\"column-balls:balls=2\"]"]
seeds = [0]
"#,
        results = out.join("results").display(),
        runs = out.join("runs").display()
    );
    std::fs::write(&campaign, text).unwrap();
    let c = campaign.to_str().unwrap();
    let o = orla(&["sweep", c, "--jobs", "2", "--cores", "2"]);
    ok(&o);
    let err = stderr(&o);
    assert_eq!(err.matches("finished ").count(), 3, "{err}");
    // The distributed job trained through the one-process cluster, and says so.
    let dir = out.join("results/column-balls/ggat-dqn-distributed/seed0");
    let job: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("job.json")).unwrap()).unwrap();
    assert_eq!(job["runtime"], "distributed");
    assert!(job["frames"].as_u64() >= Some(600), "{job}");
    let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    assert!(
        metrics.contains("weights/version"),
        "distributed metrics carry the weights version"
    );
    assert!(dir.join("final.jsonl").is_file());
    for seed in [0, 1] {
        let dir = out.join(format!("results/column-balls/ggat-dqn/seed{seed}"));
        for f in [
            "eval.jsonl",
            "metrics.jsonl",
            "config.toml",
            "baselines.json",
            "final.jsonl",
            "job.json",
        ] {
            assert!(dir.join(f).is_file(), "{f} missing in {}", dir.display());
        }
        let finals: Vec<orla_learner::records::EvalRecord> =
            orla_learner::records::read_jsonl(&dir.join("final.jsonl")).unwrap();
        let splits: Vec<(String, String)> = finals.iter().map(|r| (r.env.clone(), r.split.to_string())).collect();
        assert_eq!(
            splits,
            [
                ("column-balls:balls=1".into(), "train".into()),
                ("column-balls:balls=2".into(), "test".into())
            ]
        );
        assert!(finals.iter().all(|r| r.episodes == 2 && r.frames == 600));
        let job: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("job.json")).unwrap()).unwrap();
        assert_eq!((job["seed"].as_u64(), job["threads"].as_u64()), (Some(seed), Some(1)));
        let config = std::fs::read_to_string(dir.join("config.toml")).unwrap();
        assert!(config.contains(&format!("seed = {seed}")), "{config}");
    }
    // Different seeds, different runs.
    let w = |s: u32| {
        std::fs::read(out.join(format!(
            "runs/column-balls/ggat-dqn/seed{s}/checkpoints/frames-600/model.safetensors"
        )))
        .unwrap()
    };
    assert_ne!(w(0), w(1));

    // Again: nothing left to run. A job whose results go missing (stopped half-way) runs again,
    // from its run's latest checkpoint: for seed 1 the one at 300 frames, as if stopped before
    // 600; seed 0 as if stopped after its last checkpoint, in its final evaluation.
    std::fs::remove_dir_all(out.join("results/column-balls/ggat-dqn/seed0")).unwrap();
    std::fs::remove_dir_all(out.join("results/column-balls/ggat-dqn/seed1")).unwrap();
    let checkpoints = out.join("runs/column-balls/ggat-dqn/seed1/checkpoints");
    std::fs::remove_dir_all(checkpoints.join("frames-600")).unwrap();
    std::fs::write(checkpoints.join("latest"), "frames-300").unwrap();
    let o = orla(&["sweep", c, "--list"]);
    let listed = ok(&o);
    assert!(
        listed.contains("seed0") && listed.contains("done") && listed.contains("to run"),
        "{listed}"
    );
    let o = orla(&["sweep", c]);
    ok(&o);
    let err = stderr(&o);
    assert_eq!(
        (err.matches("skipped ").count(), err.matches("finished ").count()),
        (1, 2),
        "{err}"
    );
    let dir = out.join("results/column-balls/ggat-dqn/seed0");
    let job: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("job.json")).unwrap()).unwrap();
    assert!(job.get("resumed_from").is_none(), "not trained again: {job}");
    assert!(job["train_s"].as_f64() < Some(1.0), "{job}");
    let dir = out.join("results/column-balls/ggat-dqn/seed1");
    let job: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("job.json")).unwrap()).unwrap();
    assert_eq!(job["resumed_from"], serde_json::json!([300]), "{job}");
    assert_eq!(job["frames"].as_u64(), Some(600), "{job}");
    let metrics: Vec<orla_learner::records::MetricsLine> =
        orla_learner::records::read_jsonl(&dir.join("metrics.jsonl")).unwrap();
    let frames: Vec<u64> = metrics.iter().map(|m| m.frames).collect();
    assert_eq!(
        frames,
        [300, 600],
        "one history: the line past the checkpoint set aside, then rewritten"
    );
    assert!(
        metrics[1].updates > metrics[0].updates,
        "it trained again after the resume"
    );
    let finals: Vec<orla_learner::records::EvalRecord> =
        orla_learner::records::read_jsonl(&dir.join("final.jsonl")).unwrap();
    assert!(
        finals.iter().all(|r| r.frames == 600),
        "the final evaluation is of the 600-frame checkpoint"
    );

    // A job another sweep holds (its lock taken here, as that sweep would) is left to it: not
    // trained, not a failure.
    std::fs::remove_dir_all(out.join("results/column-balls/ggat-dqn/seed1")).unwrap();
    let lock = std::fs::File::create(out.join("runs/column-balls/ggat-dqn/seed1.lock")).unwrap();
    lock.try_lock().unwrap();
    let o = orla(&["sweep", c]);
    ok(&o);
    let err = stderr(&o);
    assert!(
        err.contains("held     column-balls/ggat-dqn/seed1") && err.contains("seed1.lock") && !err.contains("started"),
        "{err}"
    );
    assert!(!out.join("results/column-balls/ggat-dqn/seed1").exists());
    drop(lock);

    // Part of a campaign: `--cell` keeps the named cells; a name it does not have is refused.
    let o = orla(&["sweep", c, "--list", "--cell", "column-balls/ggat-dqn-distributed"]);
    let listed = ok(&o);
    assert_eq!(listed.lines().count(), 1, "{listed}");
    assert!(listed.contains("column-balls/ggat-dqn-distributed/seed0"), "{listed}");
    let o = orla(&["sweep", c, "--cell", "column-balls/cnn-dqn"]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("no cell named \"column-balls/cnn-dqn\"") && err.contains("column-balls/ggat-dqn-distributed"),
        "{err}"
    );
    std::fs::remove_dir_all(out).ok();
}
