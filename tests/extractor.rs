//! The extractor pipeline end to end through the `orla` binary, on a few frames and tiny budgets:
//! collect, experts, labels, detector, types, evaluation, drawing, and a method-`orla` policy run
//! that reads its graphs from the trained extractor.

mod util;

use util::{ok, orla, scratch, stderr, tiny_extractor, tiny_pipeline_args};

#[test]
fn the_pipeline_runs_every_stage_then_skips_them_and_an_orla_policy_trains_on_its_objects() {
    let root = scratch("pipeline");
    let r = root.to_str().unwrap();
    let out = tiny_extractor(&root);
    let tiny = tiny_pipeline_args(r);
    for f in [
        "experts/i0/expert.json",
        "experts/i2/report.json",
        "labels/i1.jsonl",
        "model/detector.json",
        "model/detector.safetensors",
        "model/types.json",
    ] {
        assert!(root.join(f).is_file(), "{f} missing");
    }
    // The closing evaluation: every train and test instance, measured against gold.
    let table = out
        .lines()
        .filter(|l| l.starts_with("column-balls:") && l.contains("precision"))
        .count();
    assert_eq!(table, 5, "{out}");
    assert!(out.contains("column-balls:balls=5,columns=random"), "{out}");
    // ... kept beside the model, split as the suite is.
    let kept: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("model/evaluation.json")).unwrap()).unwrap();
    let envs = |split: &str| -> Vec<String> {
        kept[split]
            .as_array()
            .unwrap()
            .iter()
            .map(|i| i["env"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(envs("train").len(), 3, "{kept}");
    assert_eq!(
        envs("test"),
        [
            "column-balls:balls=4,columns=random",
            "column-balls:balls=5,columns=random"
        ]
    );
    // The training instances' pooled pairs fit one type map, which scores every instance too.
    assert!(!kept["train_type_mapping"].as_array().unwrap().is_empty(), "{kept}");
    for split in ["train", "test"] {
        for i in kept[split].as_array().unwrap() {
            let a = &i["report"]["type_accuracy_train_map"];
            assert!(a.as_f64().is_some_and(|a| (0.0..=1.0).contains(&a)), "{i}");
        }
    }
    // A second run finds every artefact and only evaluates.
    let again = orla(&tiny);
    let err = stderr(&again);
    assert!(again.status.success() && err.matches("skipped").count() >= 6, "{err}");

    let json = ok(&orla(&[
        "extractor",
        "evaluate",
        "--model",
        root.join("model").to_str().unwrap(),
        "--env",
        "column-balls:balls=4",
        "--frames",
        "50",
        "--json",
    ]));
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap();
    assert_eq!(v["env"], "column-balls:balls=4");
    assert!(v["precision"].is_number() && v["frames"] == 50, "{v}");
    assert!(v.get("type_accuracy_train_map").is_none(), "no training instances: {v}");
    let evaluate_with_training = |n: &str| {
        orla(&[
            "extractor",
            "evaluate",
            "--model",
            root.join("model").to_str().unwrap(),
            "--env",
            "column-balls:balls=2",
            "--env",
            "column-balls:balls=4",
            "--frames",
            "50",
            "--train-instances",
            n,
            "--json",
        ])
    };
    let lines = ok(&evaluate_with_training("1"));
    let lines: Vec<serde_json::Value> = lines.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2);
    // On the training instance itself its own map is the training map.
    assert_eq!(
        lines[0]["type_accuracy_train_map"], lines[0]["type_accuracy"],
        "{}",
        lines[0]
    );
    assert!(lines[1]["type_accuracy_train_map"].is_number(), "{}", lines[1]);
    let refused = evaluate_with_training("3");
    assert!(
        !refused.status.success() && stderr(&refused).contains("train_instances"),
        "{}",
        stderr(&refused)
    );
    let png = root.join("show.png");
    ok(&orla(&[
        "extractor",
        "show",
        "--model",
        root.join("experts/i2").to_str().unwrap(),
        "--env",
        "column-balls:balls=3",
        "--out",
        png.to_str().unwrap(),
        "--frames",
        "4",
    ]));
    assert!(std::fs::metadata(&png).unwrap().len() > 100);
    // `--slots` sets an expert's masks (K) instead of the most objects gold lists (2 on
    // balls=1); out of range it is refused, naming the field.
    let expert = |slots: &str| {
        orla(&[
            "extractor",
            "train-expert",
            "--domain",
            "column-balls",
            "--root",
            r,
            "--instance",
            "0",
            "--steps",
            "1",
            "--channels",
            "4,8,8,8",
            "--slots",
            slots,
        ])
    };
    ok(&expert("4"));
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("experts/i0/expert.json")).unwrap()).unwrap();
    assert_eq!(saved["config"]["objects"], 4, "{}", saved["config"]);
    let refused = expert("0");
    assert!(
        !refused.status.success() && stderr(&refused).contains("objects"),
        "{}",
        stderr(&refused)
    );

    // Method `orla`: a tiny serial DQN run whose graphs come from the extractor.
    let runs = root.join("runs");
    let sets = [
        format!("method.extractor={}", root.join("model").display()),
        format!("run.out_dir={}", runs.display()),
        "run.name=orla".into(),
        "train.frames=400".into(),
        "train.eval_every=400".into(),
        "train.eval_episodes=1".into(),
        "train.baseline_episodes=1".into(),
        "train.log_every=200".into(),
        "train.checkpoint_every=400".into(),
        "dqn.learning_starts=200".into(),
    ];
    let mut args = vec![
        "train",
        "--serial",
        "--quiet",
        "--config",
        "configs/column-balls/orla-dqn.toml",
    ];
    for s in &sets {
        args.extend(["--set", s.as_str()]);
    }
    ok(&orla(&args));
    assert!(runs.join("orla/eval.jsonl").is_file());
    // A campaign job of method `orla` keeps its extractor's evaluation with its records, and the
    // report shows it.
    let campaign = root.join("tiny.toml");
    let cell_sets: Vec<String> = sets[..1].iter().chain(&sets[3..]).map(|s| format!("{s:?}")).collect();
    std::fs::write(
        &campaign,
        format!(
            "[campaign]\nname = \"tiny\"\nresults = \"{}\"\nruns = \"{}\"\nfinal_episodes = 1\n\
             [[cell]]\nname = \"column-balls/orla-dqn\"\nconfig = \"configs/column-balls/orla-dqn.toml\"\n\
             set = [{}]\nseeds = [0]\n",
            root.join("results").display(),
            root.join("sweep-runs").display(),
            cell_sets.join(", ")
        ),
    )
    .unwrap();
    ok(&orla(&["sweep", campaign.to_str().unwrap(), "--cores", "1"]));
    let record = root.join("results/column-balls/orla-dqn/seed0/extractor.json");
    assert_eq!(
        std::fs::read_to_string(&record).unwrap(),
        std::fs::read_to_string(root.join("model/evaluation.json")).unwrap()
    );
    ok(&orla(&["report", root.join("results").to_str().unwrap()]));
    let page = std::fs::read_to_string(root.join("results/report.md")).unwrap();
    assert!(
        page.contains(&format!(
            "The extractor `{}`, read by orla-dqn",
            root.join("model").display()
        )) && page.contains("| column-balls:balls=5,columns=random | test |"),
        "{page}"
    );
    // `orla eval` reads the checkpoint through the extractor its run read (the policy learnt the
    // extractor's type ids), or through --extractor.
    let checkpoint = runs.join("orla");
    let eval = [
        "eval",
        "--checkpoint",
        checkpoint.to_str().unwrap(),
        "--env",
        "column-balls:balls=2",
        "--episodes",
        "1",
    ];
    let json = ok(&orla(&[&eval[..], &["--json"]].concat()));
    assert!(json.contains("\"normalised\""), "{json}");
    let bad = orla(&[&eval[..], &["--extractor", "/nonexistent/model"]].concat());
    let err = stderr(&bad);
    assert!(!bad.status.success() && err.contains("/nonexistent/model"), "{err}");
    // The same in `orla train`: the actors query the extractor service it starts in-process, and
    // they act (and the eval actor evaluates) only once the service answers.
    let mut args = vec!["train", "--quiet", "--config", "configs/column-balls/orla-dqn.toml"];
    let mut dist: Vec<String> = sets
        .iter()
        .map(|s| s.replace("run.name=orla", "run.name=orla-dist"))
        .collect();
    dist.extend(["distributed.chunk=16".into(), "dqn.batch_size=8".into()]);
    for s in &dist {
        args.extend(["--set", s.as_str()]);
    }
    ok(&orla(&args));
    let evals = std::fs::read_to_string(runs.join("orla-dist/eval.jsonl")).unwrap();
    let finals = evals
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|r| r["frames"].as_u64() >= Some(400))
        .count();
    assert_eq!(finals, 5, "the final evaluation of every instance: {evals}");
    // Without an extractor the error says how to make one, in serial mode and in `orla train`.
    for serial in [true, false] {
        let mut args = vec!["train", "--quiet", "--config", "configs/column-balls/orla-dqn.toml"];
        args.extend([
            "--set",
            "method.extractor=/nonexistent/model",
            "--set",
            "train.frames=100",
        ]);
        if serial {
            args.push("--serial");
        }
        let missing = orla(&args);
        let err = stderr(&missing);
        assert!(
            !missing.status.success() && err.contains("orla extractor pipeline"),
            "serial {serial}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn bad_extractor_input_is_named() {
    let o = orla(&["extractor", "collect", "--domain", "nowhere"]);
    assert!(!o.status.success() && stderr(&o).contains("unknown domain `nowhere`"));
    let dir = scratch("bad");
    let o = orla(&[
        "extractor",
        "evaluate",
        "--model",
        dir.to_str().unwrap(),
        "--env",
        "column-balls",
    ]);
    let err = stderr(&o);
    assert!(!o.status.success() && err.contains("holds no extractor"), "{err}");
    let o = orla(&[
        "extractor",
        "train-expert",
        "--domain",
        "column-balls",
        "--root",
        dir.to_str().unwrap(),
        "--instance",
        "0",
    ]);
    let err = stderr(&o);
    assert!(!o.status.success() && err.contains("dataset.json"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_pipeline_times_every_stage_of_a_fresh_pipeline_and_refuses_an_existing_root() {
    let root = scratch("bench-pipeline").join("nav");
    let r = root.to_str().unwrap();
    let args = [
        "bench",
        "pipeline",
        "--json",
        "--domain",
        "navigation",
        "--expert-steps",
        "3",
        "--detector-steps",
        "3",
        "--channels",
        "4,8,8,8",
        "--root",
        r,
    ];
    let rows: Vec<serde_json::Value> = ok(&orla(&args))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let value = |name: &str| {
        rows.iter()
            .find(|row| row["bench"] == format!("pipeline/navigation/{name}"))
            .and_then(|row| row["value"].as_f64())
            .unwrap_or_else(|| panic!("no {name} in {rows:?}"))
    };
    let stages = ["collect", "experts", "labels", "detector", "types", "agent", "evaluate"];
    let summed: f64 = stages.iter().map(|s| value(s)).sum();
    assert!(
        stages.iter().all(|s| value(s) >= 0.0) && value("experts") > 0.0,
        "{rows:?}"
    );
    let total = value("total");
    assert!(
        summed <= total + 1e-6 && summed >= 0.9 * total,
        "stages {summed} s of {total} s"
    );
    // Both test instances of the suite are measured (the numbers depend on 3 steps of training).
    for env in ["navigation:goal=near", "navigation:goal=any"] {
        let recall = value(&format!("{env}/recall"));
        assert!((0.0..=1.0).contains(&recall), "{rows:?}");
    }
    assert!(root.join("model/evaluation.json").exists());
    let again = orla(&args);
    assert!(!again.status.success());
    assert!(
        stderr(&again).contains("exists") && stderr(&again).contains("--root"),
        "{}",
        stderr(&again)
    );
}
