//! Probe: train one expert on a Column-Balls instance for a time budget and measure its centres
//! against gold (a development aid; `orla extractor train-expert` is the user's command).
use orla_envs::EnvSpec;
use orla_extractor::dataset::collect_frames;
use orla_extractor::expert::{estimate_background, Expert, ExpertConfig, TrainOptions};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let spec = args.get(1).cloned().unwrap_or("column-balls:balls=3".into());
    let seconds: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(120.0);
    let small = args.get(3).is_some_and(|s| s == "small");
    let spec = EnvSpec::parse(&spec).unwrap();
    let train = collect_frames(&spec, 25, 20000, 4).unwrap();
    let val = collect_frames(&spec, 10, 2000, 99).unwrap();
    let k = train.gold.iter().map(Vec::len).max().unwrap();
    let bg = estimate_background(&train).unwrap();
    let mut cfg = ExpertConfig::new(48, 48, k);
    let frames = (0..train.len()).map(|i| train.frame(i));
    let radius = orla_extractor::label::typical_object_radius(frames, train.size, &bg, cfg.fg_threshold).unwrap_or(0.0);
    if std::env::var("NO_RADIUS").is_err() {
        cfg = cfg.with_object_radius(radius);
    }
    println!("object radius {radius:.1} px, sigma {:.1} px", cfg.sigma_px);
    if small {
        cfg.channels = [16, 32, 64, 128];
    }
    if let Some(tau) = std::env::var("SCOPE").ok().and_then(|v| v.parse().ok()) {
        cfg.scope_sharpness = tau;
    }
    if let Some(sigma) = std::env::var("SIGMA").ok().and_then(|v| v.parse::<f32>().ok()) {
        cfg.sigma_px = sigma;
        cfg.sigma_start_px = cfg.sigma_start_px.max(sigma);
    }
    let batch = std::env::var("BATCH").ok().and_then(|v| v.parse().ok()).unwrap_or(16);
    let mut expert = Expert::new(cfg, bg, 4).unwrap();
    println!(
        "{} train frames, K {k}, {} params",
        train.len(),
        expert.parameter_count()
    );
    let opts = TrainOptions {
        max_seconds: seconds,
        batch,
        ..TrainOptions::default()
    };
    let report = expert
        .train(&train, &val, &opts, |p| {
            if p.step % 25 == 0 {
                println!(
                    "step {} f {:.2} {:?} val {:?} {:.3}s/step",
                    p.step, p.fraction, p.loss, p.val_reconstruction, p.seconds_per_step
                );
            }
        })
        .unwrap();
    println!("{report:?}");
    let centres = expert.centres(&val).unwrap();
    let mut errs = Vec::new();
    let mut by_type = std::collections::BTreeMap::<u8, (usize, usize)>::new();
    for (c, g) in centres.iter().zip(&val.gold) {
        for o in g {
            let d = c
                .iter()
                .map(|p| (p[0] - o.center[0]).hypot(p[1] - o.center[1]))
                .fold(f32::MAX, f32::min);
            errs.push(d);
            let t = by_type.entry(o.type_id).or_default();
            t.0 += 1;
            t.1 += usize::from(d <= 2.0);
        }
    }
    for (t, (n, hit)) in &by_type {
        println!("type {t}: {n} objects, within 2 px {:.3}", *hit as f32 / *n as f32);
    }
    if let Ok(dir) = std::env::var("SAVE") {
        expert.save(std::path::Path::new(&dir)).unwrap();
    }
    errs.sort_by(f32::total_cmp);
    let within = errs.iter().filter(|&&d| d <= 2.0).count() as f32 / errs.len() as f32;
    println!(
        "gold objects {} median nearest-centre error {:.2} px, within 2 px {:.3}",
        errs.len(),
        errs[errs.len() / 2],
        within
    );
}
