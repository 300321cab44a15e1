//! Development aid: time the expert's forward, backward and Adam step at batch 16.
use orla_envs::EnvSpec;
use orla_extractor::dataset::collect_frames;
use orla_extractor::expert::{estimate_background, Expert, ExpertConfig};
use std::time::Instant;

fn main() {
    orla_models::shards::configure_threads();
    let spec = EnvSpec::parse("column-balls:balls=3").unwrap();
    let set = collect_frames(&spec, 2, 64, 4).unwrap();
    let bg = estimate_background(&set).unwrap();
    let expert = Expert::new(ExpertConfig::new(48, 48, 4), bg, 4).unwrap();
    let mut adam = expert.optimiser(5e-4);
    for i in 0..6 {
        let t = Instant::now();
        let s = expert.timed_step(&set, 16, &mut adam).unwrap();
        println!("step {i}: {s:?} (wall {:.3})", t.elapsed().as_secs_f64());
    }
}
