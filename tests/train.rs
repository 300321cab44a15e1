//! Tiny-budget training runs through the binary, as a user runs them: the run directory, the
//! checkpoint, `orla eval` and `orla coverage` on it, determinism, and config errors.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn orla(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_orla"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("the orla binary runs")
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("orla-train-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn tiny_run(config: &str, out: &Path, name: &str, frames: u64) -> PathBuf {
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
    for s in &sets {
        args.push("--set");
        args.push(s);
    }
    ok(&orla(&args));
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
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("actions"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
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
                l.as_object_mut().unwrap().remove("charts/fps");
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
    assert!(image::open(&png).is_ok());
    std::fs::remove_dir_all(out).ok();
}

#[test]
fn every_shipped_config_runs_a_tiny_budget() {
    let out = scratch("configs");
    let mut n = 0;
    for domain in std::fs::read_dir("configs").unwrap() {
        for cfg in std::fs::read_dir(domain.unwrap().path()).unwrap() {
            let cfg = cfg.unwrap().path();
            // Method `orla` needs a trained extractor: tests/extractor.rs trains a tiny one and runs it.
            if cfg
                .file_name()
                .is_some_and(|f| f.to_string_lossy().starts_with("orla-"))
            {
                continue;
            }
            let name = format!("c{n}");
            let run = tiny_run(cfg.to_str().unwrap(), &out, &name, 400);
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
    assert!(String::from_utf8_lossy(&o.stderr).contains("dqn.gamma"));
    let o = orla(&["train", "--serial", "--config", "no/such.toml"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("no/such.toml"));
}
