//! Development aid: how many gold objects have another gold centre within d px (no detector can
//! report both as separate peaks closer than its suppression window).
use orla_envs::EnvSpec;
use orla_extractor::dataset::collect_frames;
fn main() {
    for spec in std::env::args().skip(1) {
        let set = collect_frames(&EnvSpec::parse(&spec).unwrap(), 10, 2000, 99).unwrap();
        let mut n = 0;
        let mut near = [0usize; 5];
        for g in &set.gold {
            for (i, a) in g.iter().enumerate() {
                n += 1;
                let d = g
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != i)
                    .map(|(_, b)| (a.center[0] - b.center[0]).hypot(a.center[1] - b.center[1]))
                    .fold(f32::MAX, f32::min);
                for (k, c) in near.iter_mut().enumerate() {
                    if d <= (k + 1) as f32 {
                        *c += 1;
                    }
                }
            }
        }
        let f: Vec<String> = near
            .iter()
            .enumerate()
            .map(|(k, c)| format!("<={}px {:.3}", k + 1, *c as f32 / n as f32))
            .collect();
        println!("{spec}: {n} objects, another centre within {}", f.join(", "));
    }
}
