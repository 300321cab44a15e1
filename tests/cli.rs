//! The `orla` binary as a user runs it: every `envs` and `bench envs` command, and its errors.

mod util;

use util::{gif_size_and_frames, orla, png_size, scratch, stderr, stdout};

#[test]
fn envs_list_names_every_domain_with_its_suites() {
    let o = orla(&["envs", "list", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let lines: Vec<serde_json::Value> = stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let names: Vec<&str> = lines.iter().map(|v| v["domain"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "column-balls",
            "diagonal-balls",
            "multitype-balls",
            "navigation",
            "pizza",
            "gym",
            "ocatari",
            "hackatari"
        ]
    );
    for v in &lines {
        let external = v["external"].as_bool().unwrap();
        assert_eq!(
            external,
            ["gym", "ocatari", "hackatari"].contains(&v["domain"].as_str().unwrap())
        );
        // The built-in domains declare suites and actions; an external family's come from its
        // configs and its environment's server.
        for field in ["train", "test", "actions"] {
            assert_eq!(
                v[field].as_array().unwrap().is_empty(),
                external,
                "{field} of {}",
                v["domain"]
            );
        }
        let keys: Vec<&str> = v["params"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["key"].as_str().unwrap())
            .collect();
        assert_eq!(keys.first() == Some(&"id"), external, "{keys:?}");
    }
    let text = orla(&["envs", "list"]);
    assert!(stdout(&text).contains("column-balls:balls=4,columns=random"));
}

#[test]
fn render_writes_png_and_gif_files_that_decode() {
    let dir = scratch("render");
    let png = dir.join("cb.png");
    let o = orla(&[
        "envs",
        "render",
        "--env",
        "column-balls:balls=3",
        "--boxes",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(png_size(&png), (192, 192), "48x48 at the default scale 4");

    let gif = dir.join("pizza.gif");
    let o = orla(&[
        "envs",
        "render",
        "--env",
        "pizza:pizzas=3",
        "--steps",
        "12",
        "--scale",
        "2",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let bytes = std::fs::read(&gif).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");
    // Pizza's 48x48 frames at scale 2: the first frame and one per step.
    assert_eq!(gif_size_and_frames(&gif), (96, 96, 13));

    let o = orla(&[
        "envs",
        "render",
        "--env",
        "pizza",
        "--out",
        dir.join("x.bmp").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains(".png or .gif"), "{}", stderr(&o));
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn baseline_reports_both_policies_and_oracle_beats_random() {
    let o = orla(&[
        "envs",
        "baseline",
        "--env",
        "navigation:goal=any",
        "--episodes",
        "20",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Vec<serde_json::Value> = stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 2);
    let mean = |p: &str| {
        rows.iter().find(|r| r["policy"] == p).unwrap()["mean"]
            .as_f64()
            .unwrap()
    };
    assert!(mean("oracle") > mean("random") + 10.0, "{rows:?}");
    assert_eq!(rows[0]["episodes"], 20);

    let o = orla(&["envs", "baseline", "--domain", "pizza", "--episodes", "3", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        stdout(&o).lines().count(),
        2 * 5,
        "2 train + 3 test instances, 2 policies each"
    );
}

#[test]
fn bad_specs_fail_with_a_message_that_names_the_problem() {
    for (spec, needle) in [
        ("colum-balls", "unknown domain `colum-balls`"),
        ("column-balls:bals=3", "unknown key `bals`"),
        ("column-balls:balls=99", "bad value `99` for key `balls`"),
        ("navigation:goal=far", "bad value `far` for key `goal`"),
        ("pizza:width=50", "multiple of 16"),
    ] {
        let o = orla(&["envs", "baseline", "--env", spec, "--episodes", "1"]);
        assert!(!o.status.success(), "{spec} accepted");
        assert!(stderr(&o).contains(needle), "{spec}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"), "{spec}: {}", stderr(&o));
    }
}

#[test]
fn bench_learner_rejects_zero_sittings() {
    let o = orla(&["bench", "learner", "--sittings", "0"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--sittings"), "{}", stderr(&o));
}

#[test]
fn bench_envs_prints_one_json_figure_a_line() {
    let o = orla(&["bench", "envs", "--json", "--seconds", "0.02", "--repeats", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Vec<serde_json::Value> = stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(rows.len(), 10, "5 domains, with and without rendering");
    for r in rows {
        assert!(r["bench"].as_str().unwrap().starts_with("envs/"));
        assert_eq!(r["unit"], "steps/s");
        assert!(r["value"].as_f64().unwrap() > 0.0);
    }
}

#[test]
fn bench_training_names_unknown_loops_and_measures_a_graph_loop() {
    let o = orla(&["bench", "training", "--loop", "lstm-dqn"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("unknown loop \"lstm-dqn\""), "{}", stderr(&o));
    let o = orla(&[
        "bench",
        "training",
        "--loop",
        "ggat-dqn",
        "--window-from",
        "5000",
        "--frames",
        "4000",
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--window-from"), "{}", stderr(&o));
    let o = orla(&[
        "bench",
        "training",
        "--json",
        "--loop",
        "ggat-dqn",
        "--frames",
        "3000",
        "--window-from",
        "2000",
        "--threads",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Vec<serde_json::Value> = stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let names: Vec<&str> = rows.iter().map(|r| r["bench"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "training/column-balls/ggat-dqn/frames-per-s/threads=1",
            "training/column-balls/ggat-dqn/updates-per-s/threads=1"
        ]
    );
    let (frames, updates) = (rows[0]["value"].as_f64().unwrap(), rows[1]["value"].as_f64().unwrap());
    assert!(frames > 0.0 && updates > 0.0, "{rows:?}");
    // The window is past `learning_starts` (2,000): one update every `train_every` (4) frames.
    assert!((frames / updates - 4.0).abs() < 0.5, "{rows:?}");
}

#[test]
fn bench_scale_measures_its_curves_and_draws_them() {
    let o = orla(&["bench", "scale", "--nodes", "0,4"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--nodes"), "{}", stderr(&o));
    // Refused before anything is measured.
    let o = orla(&["bench", "scale", "--training-actors", "0"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--training-actors"), "{}", stderr(&o));
    let dir = std::env::temp_dir().join(format!("orla-cli-scale-{}", std::process::id()));
    let svg = dir.to_str().unwrap();
    let o = orla(&[
        "bench",
        "scale",
        "--json",
        "--nodes",
        "2,5",
        "--actors",
        "1,2",
        "--seconds",
        "0.05",
        "--svg",
        svg,
        "--training-actors",
        "1",
        "--train-every",
        "64",
        "--training-frames",
        "2000",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows: Vec<serde_json::Value> = stdout(&o).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let names: Vec<&str> = rows.iter().map(|r| r["bench"].as_str().unwrap()).collect();
    for n in [2, 5] {
        assert!(
            names.contains(&format!("scale/gat-dqn-update/threads=1/nodes={n}").as_str()),
            "{names:?}"
        );
        assert!(
            names.contains(&format!("scale/gat-act/threads=1/nodes={n}").as_str()),
            "{names:?}"
        );
    }
    for a in [1, 2] {
        for kind in ["gat", "cnn"] {
            for what in ["orla", "raw_zenoh"] {
                let name = format!("scale/weights-{kind}-broadcast-{what}/actors={a}");
                assert!(names.contains(&name.as_str()), "{name} missing: {names:?}");
            }
        }
    }
    for what in ["frames-per-s", "updates-per-s", "weights-versions-per-s", "peak-rss"] {
        let name = format!("scale/training/train_every=64/actors_per_instance=1/{what}");
        assert!(names.contains(&name.as_str()), "{name} missing: {names:?}");
    }
    assert!(rows.iter().all(|r| r["value"].as_f64().unwrap() > 0.0), "{rows:?}");
    // A dot per point: ours at 2 node counts (no peer); orla and raw at 2 actor counts; one
    // training run.
    for (file, dots) in [
        ("gat-update-vs-nodes.svg", 2),
        ("weights-broadcast-gat-vs-actors.svg", 4),
        ("weights-broadcast-cnn-vs-actors.svg", 4),
        ("training-frames-vs-actors.svg", 1),
        ("training-updates-vs-actors.svg", 1),
        ("training-rss-vs-actors.svg", 1),
    ] {
        let text = std::fs::read_to_string(dir.join(file)).unwrap();
        assert!(
            text.starts_with("<svg") && text.matches("<circle").count() == dots,
            "{file}: {text}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
