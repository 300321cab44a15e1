//! Measures detector inference (frames/s at several batch sizes) and training-step time for a
//! channel configuration, on random-content 48×48 frames.
//!
//! Why this example exists: the detector's widths were chosen by throughput on candle's CPU
//! backend (see `detector`'s module doc and `docs/performance.md`); this is the measurement, to
//! rerun beside the PyTorch peer's small detector (`orla bench extractor --peer PYTHON`).
//!
//! ```text
//! cargo run -p orla-extractor --release --example detector_speed -- [channels, default 12,12,12]
//! ```

use std::time::Instant;

use orla_extractor::detector::{Detector, DetectorConfig, TrainOptions, TrainSet};
use orla_extractor::Detection;

/// Errors of every stage, boxed.
type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn main() -> Res<()> {
    let channels: Vec<usize> = match std::env::args().nth(1) {
        Some(s) => s.split(',').map(|c| c.parse()).collect::<Result<_, _>>()?,
        None => DetectorConfig::default().channels,
    };
    let cfg = DetectorConfig {
        channels: channels.clone(),
        grid_stride: grid_stride_from_env(),
        ..DetectorConfig::default()
    };
    let mut det = Detector::new(cfg.clone(), 0)?;
    let n = 64;
    let frames: Vec<u8> = (0..n * cfg.frame_len())
        .map(|i| ((i * 2_654_435_761) >> 7) as u8)
        .collect();
    for batch in [1usize, 2, 4, 8, 16, 64] {
        let chunk = &frames[..batch * cfg.frame_len()];
        for _ in 0..10 {
            det.detect(chunk, batch, 16)?;
        }
        let t = Instant::now();
        let mut done = 0;
        while t.elapsed().as_secs_f64() < 1.5 {
            det.detect(chunk, batch, 16)?;
            done += batch;
        }
        let s = t.elapsed().as_secs_f64();
        println!(
            "channels {channels:?} batch {batch:3}: {:8.0} frames/s ({:.3} ms a call)",
            done as f64 / s,
            1e3 * s * batch as f64 / done as f64
        );
    }
    // The network alone, on a prebuilt input tensor (no conversion, no decoding).
    for batch in [1usize, 16] {
        let x = candle_core::Tensor::zeros((batch, 3, 48, 48), candle_core::DType::F32, &candle_core::Device::Cpu)?;
        for _ in 0..10 {
            det.forward(&x)?;
        }
        let t = Instant::now();
        let mut done = 0;
        while t.elapsed().as_secs_f64() < 1.0 {
            det.forward(&x)?.flatten_all()?.to_vec1::<f32>()?;
            done += batch;
        }
        println!(
            "channels {channels:?} forward only, batch {batch:3}: {:8.0} frames/s",
            done as f64 / t.elapsed().as_secs_f64()
        );
    }
    let mut set = TrainSet::default();
    for f in frames.chunks(cfg.frame_len()) {
        let c = [24.0, 24.0];
        let bbox = orla_envs::BBox {
            x0: 22.0,
            y0: 22.0,
            x1: 26.0,
            y1: 26.0,
        };
        set.push(
            f,
            vec![Detection {
                center: c,
                bbox,
                type_id: None,
                score: 1.0,
            }],
        );
    }
    let opts = TrainOptions {
        max_steps: 40,
        max_seconds: 30.0,
        ..TrainOptions::default()
    };
    let r = det.train(&set, &opts, |_| {})?;
    println!(
        "channels {channels:?} train step (batch {}): {:.1} ms",
        opts.batch,
        1e3 * r.seconds / r.steps as f64
    );
    Ok(())
}

/// `GRID=2` puts the heatmap on the stride-2 grid; unset, the default (1).
fn grid_stride_from_env() -> usize {
    std::env::var("GRID").map_or(DetectorConfig::default().grid_stride, |s| {
        s.parse().expect("GRID: 1 or 2")
    })
}
