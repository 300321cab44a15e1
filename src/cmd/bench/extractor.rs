//! `orla bench extractor`: the extractor's hot paths beside the PyTorch peer.
//!
//! - the expert's training step: the paper's Attention U-Net (32..256 channels, K = 4 masks),
//!   batch 16 of 48×48 frames, forward + backward + Adam, the shapes of the PyTorch peer script
//!   `torch_unet_bench.py` (median of the timed steps, and where the time goes);
//! - the detector's inference, frames/s at batch 1 and 16 (u8 frames in, decoded detections out).
//!
//! With `--peer PYTHON` the peer script runs right after, in the same sitting, on 2 threads.

use std::time::Instant;

use anyhow::Result;
use orla_envs::EnvSpec;
use orla_extractor::dataset::collect_frames;
use orla_extractor::detector::{Detector, DetectorConfig};
use orla_extractor::expert::{estimate_background, Expert, ExpertConfig, StepTimes};

use super::report::{median_of, Report};

/// Run the extractor benches (and the peer when asked).
pub fn run(report: &Report, json: bool, steps: usize, seconds: f64, peer: Option<&str>) -> Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("warning: this is a debug build; build with --release for meaningful figures");
    }
    let set = collect_frames(&EnvSpec::parse("column-balls:balls=3")?, 4, 256, 4)?;
    let expert = Expert::new(ExpertConfig::new(48, 48, 4), estimate_background(&set)?, 4)?;
    let mut adam = expert.optimiser(5e-4);
    for _ in 0..2 {
        expert.timed_step(&set, 16, &mut adam)?;
    }
    let times: Vec<_> = (0..steps.max(1))
        .map(|_| expert.timed_step(&set, 16, &mut adam))
        .collect::<Result<_, _>>()?;
    // Report the median over the timed steps of one part of a step's time.
    let step_figure = |name: &str, part: fn(&StepTimes) -> f64| -> Result<f64> {
        let seconds = median_of(&times.iter().map(part).collect::<Vec<_>>(), name)?;
        report.figure(name, seconds, "s");
        Ok(seconds)
    };
    let ours_step = step_figure("extractor/expert-step/batch=16", |t| t.total)?;
    step_figure("extractor/expert-step/gradients", |t| t.gradients)?;
    report.figure("extractor/expert-step/shards", times[0].shards as f64, "threads");
    step_figure("extractor/expert-step/adam", |t| t.optimiser)?;

    let det = Detector::new(DetectorConfig::default(), 4)?;
    let mut ours_det = 0.0;
    for batch in [1usize, 16] {
        let pixels = &set.pixels[..batch * set.size.rgb_len()];
        det.detect(pixels, batch, 16)?;
        let mut runs = Vec::new();
        for _ in 0..3 {
            let t = Instant::now();
            let mut frames = 0;
            while t.elapsed().as_secs_f64() < seconds / 3.0 {
                det.detect(pixels, batch, 16)?;
                frames += batch;
            }
            runs.push(frames as f64 / t.elapsed().as_secs_f64());
        }
        let name = format!("extractor/detector/batch={batch}");
        let fps = median_of(&runs, &name)?;
        if batch == 16 {
            ours_det = fps;
        }
        report.figure(&name, fps, "frames/s");
    }

    let Some(python) = peer else {
        if !json {
            println!("(add --peer /path/to/python with torch installed to run the PyTorch peer beside these)");
        }
        return Ok(());
    };
    for (key, val) in super::learner::run_peer(python, "torch_unet_bench.py", 2)? {
        match key.as_str() {
            "unet_expert_step_s" => {
                report.figure("peer/extractor/expert-step/batch=16", val, "s");
                report.figure("ratio/extractor/expert-step (ours/peer time)", ours_step / val, "x");
            }
            "detector_frames_per_s" => {
                report.figure("peer/extractor/detector/batch=16", val, "frames/s");
                report.figure("ratio/extractor/detector (ours/peer frames/s)", ours_det / val, "x");
            }
            _ => {}
        }
    }
    Ok(())
}
