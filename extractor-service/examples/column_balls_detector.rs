//! Trains the detector on real Column-Balls frames and measures it against gold.
//!
//! Why this example exists: the unit tests use synthetic sprites; this checks the same detector on
//! the frames the pipeline will actually see, and measures batch-inference speed. Gold objects are
//! used as *labels* here only for the experiment (the real pipeline labels come from the experts).
//!
//! Frames come from random-policy episodes of the training suite (1-3 balls in fixed columns); the
//! detector is then evaluated on `column-balls:balls=5` (fixed columns) and
//! `column-balls:balls=5,columns=random` (the test suite's layout), types are fitted by k-means
//! (k = 2: paddle, ball) on the appearance of the detections on the training frames. A third
//! argument names another domain: it is then trained on that domain's train suite and evaluated
//! on its test suite.
//!
//! ```text
//! cargo run -p orla-extractor --release --example column_balls_detector -- [train seconds, default 60] [channels, default 12,12,12] [domain, default column-balls]
//! ```

use std::time::Instant;

/// Errors of every stage, boxed (an example needs no error enum of its own).
type Res<T> = Result<T, Box<dyn std::error::Error>>;

use orla_envs::{make_str, Domain, Env, Frame, GoldObject};
use orla_extractor::detector::{Detector, DetectorConfig, TrainOptions, TrainSet};
use orla_extractor::kmeans::{appearances, KMeans};
use orla_extractor::{evaluate, Detection};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// `n` frames of `spec` under a uniformly random policy, one every `every` steps, with their gold.
fn collect(spec: &str, n: usize, every: usize, seed: u64) -> Res<(Vec<u8>, Vec<Vec<GoldObject>>)> {
    let mut env: Box<dyn Env> = make_str(spec)?;
    let mut rng = StdRng::seed_from_u64(seed);
    let mut frame = Frame::new(env.frame_size());
    let (mut pixels, mut gold) = (Vec::new(), Vec::new());
    let mut episode = seed * 1000;
    env.reset(episode).unwrap();
    while gold.len() < n {
        for _ in 0..every {
            let a = rng.random_range(0..env.num_actions());
            if env.step(a)?.done() {
                episode += 1;
                env.reset(episode).unwrap();
            }
        }
        env.render(&mut frame);
        pixels.extend_from_slice(frame.data());
        let mut objs = Vec::new();
        env.objects(&mut objs);
        gold.push(objs);
    }
    Ok((pixels, gold))
}

fn as_labels(gold: &[GoldObject]) -> Vec<Detection> {
    gold.iter()
        .map(|g| Detection {
            center: g.center,
            bbox: g.bbox,
            type_id: Some(g.type_id),
            score: 1.0,
        })
        .collect()
}

fn main() -> Res<()> {
    let seconds: f64 = std::env::args().nth(1).map(|s| s.parse()).transpose()?.unwrap_or(60.0);
    let domain = match std::env::args().nth(3) {
        Some(name) => Domain::from_name(&name).ok_or(format!("unknown domain {name}"))?,
        None => Domain::ColumnBalls,
    };
    let mut train = TrainSet::default();
    for (i, spec) in domain.train_suite().iter().enumerate() {
        let (px, gold) = collect(&spec.to_string(), 1500, 3, 1 + i as u64)?;
        let frame_len = px.len() / gold.len();
        for (f, g) in px.chunks(frame_len).zip(&gold) {
            train.push(f, as_labels(g));
        }
    }
    let max_train = train.labels.iter().map(Vec::len).max().unwrap_or(0);
    println!("train: {} frames, at most {max_train} objects a frame", train.len());

    let mut cfg = DetectorConfig {
        grid_stride: grid_stride_from_env(),
        ..DetectorConfig::default()
    };
    if let Some(ch) = std::env::args().nth(2) {
        cfg.channels = ch.split(',').map(|c| c.parse()).collect::<Result<_, _>>()?;
    }
    println!("detector config: {cfg:?}");
    let mut det = Detector::new(cfg, 0)?;
    let opts = TrainOptions {
        max_steps: std::env::var("STEPS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(usize::MAX),
        paste: std::env::var("PASTE")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(TrainOptions::default().paste),
        max_seconds: seconds,
        ..TrainOptions::default()
    };
    let report = det.train(&train, &opts, |p| {
        if p.step % 250 == 0 {
            println!(
                "step {:5} {:6.1}s  heatmap {:.4} offset {:.4} size {:.4}",
                p.step, p.seconds, p.losses.heatmap, p.losses.offset, p.losses.size
            );
        }
    })?;
    println!(
        "trained: {} steps in {:.1}s ({:.1} steps/s), final losses {:?}",
        report.steps,
        report.seconds,
        report.steps as f64 / report.seconds,
        report.final_losses
    );

    let km = fit_types(&det, &train, domain)?;
    let eval_specs = evaluate_on(&det, &km, domain)?;
    inference_speed(&det, &eval_specs[0])
}

/// Types: k-means on the appearance of what the detector finds on (a sample of) training frames.
fn fit_types(det: &Detector, train: &TrainSet, domain: Domain) -> Res<KMeans> {
    let size = orla_envs::FrameSize::DEFAULT;
    let sample = 600.min(train.len());
    let step = train.len() / sample;
    let mut feats = Vec::new();
    for i in (0..train.len()).step_by(step.max(1)) {
        let f = &train.frames[i * size.rgb_len()..(i + 1) * size.rgb_len()];
        let dets = det.detect(f, 1, 16)?.remove(0);
        feats.extend(appearances(f, size, &dets)?);
    }
    let km = KMeans::fit(&feats, domain.info().type_names.len(), 0, 100)?;
    println!("k-means on {} detections: centroids {:?}", feats.len(), km.centroids);

    Ok(km)
}

/// The detector and types against gold on the evaluation instances (their specs returned).
fn evaluate_on(det: &Detector, km: &KMeans, domain: Domain) -> Res<Vec<String>> {
    let size = orla_envs::FrameSize::DEFAULT;
    let eval_specs: Vec<String> = if domain == Domain::ColumnBalls {
        [
            "column-balls:balls=5",
            "column-balls:balls=5,columns=random",
            "column-balls:balls=3",
        ]
        .map(String::from)
        .to_vec()
    } else {
        domain.test_suite().iter().map(|s| s.to_string()).collect()
    };
    for spec in &eval_specs {
        let spec = spec.as_str();
        let (px, gold) = collect(spec, 500, 5, 77)?;
        let mut pred = det.detect(&px, gold.len(), 16)?;
        for (i, p) in pred.iter_mut().enumerate() {
            km.label(&px[i * size.rgb_len()..(i + 1) * size.rgb_len()], size, p)?;
        }
        for tol in [2.0, 3.0] {
            println!("{spec:38} tol {tol} px: {}", evaluate(&pred, &gold, tol)?);
        }
        // Objects drawn over one another (centres under 4 px apart, the ball diameter) show as one
        // blob: no detector can separate them, so they bound the recall.
        let overlapped: usize = gold
            .iter()
            .map(|g| {
                g.iter()
                    .enumerate()
                    .filter(|(i, a)| {
                        g.iter()
                            .enumerate()
                            .any(|(j, b)| *i != j && (a.center[0] - b.center[0]).hypot(a.center[1] - b.center[1]) < 4.0)
                    })
                    .count()
            })
            .sum();
        let total: usize = gold.iter().map(Vec::len).sum();
        println!(
            "{spec:38} gold objects overlapping another (centres < 4 px apart): {overlapped} of {total} ({:.1}%)",
            100.0 * overlapped as f64 / total as f64
        );
    }

    Ok(eval_specs)
}

/// Inference speed at batch 1, 16 and 64 (release build, RAYON_NUM_THREADS as set).
fn inference_speed(det: &Detector, spec: &str) -> Res<()> {
    let size = orla_envs::FrameSize::DEFAULT;
    let (px, _) = collect(spec, 256, 3, 5)?;
    for batch in [1usize, 16, 64] {
        let frame_len = size.rgb_len();
        let chunk = &px[..batch * frame_len];
        for _ in 0..20 {
            det.detect(chunk, batch, 16)?;
        }
        let t = Instant::now();
        let mut frames = 0;
        while t.elapsed().as_secs_f64() < 2.0 {
            det.detect(chunk, batch, 16)?;
            frames += batch;
        }
        let s = t.elapsed().as_secs_f64();
        println!(
            "detect batch {batch:3}: {:8.0} frames/s ({:.3} ms a call)",
            frames as f64 / s,
            1e3 * s * batch as f64 / frames as f64
        );
    }
    Ok(())
}

/// `GRID=2` puts the heatmap on the stride-2 grid; unset, the default (1).
fn grid_stride_from_env() -> usize {
    std::env::var("GRID").map_or(DetectorConfig::default().grid_stride, |s| {
        s.parse().expect("GRID: 1 or 2")
    })
}
