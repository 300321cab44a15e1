//! Probe (not a stage): why `fit-agent` refuses a type. Plays `spec` at random through the
//! extractor in `model_dir`, and for type `T` prints how its step displacements split between
//! detections on a gold object of type `G` and the rest, with each part's R² by action pair.
//!
//!     cargo run --release -p orla-extractor --example agent_probe -- MODEL_DIR SPEC T G [STEPS]

use orla_extractor::dataset::FrameSet;
use orla_extractor::model::Model;

fn r2(samples: &[([f32; 2], usize)], keys: usize) -> f64 {
    if samples.is_empty() {
        return f64::NAN;
    }
    let n = samples.len() as f64;
    let mut mean = [0f64; 2];
    let mut per = vec![([0f64; 2], 0usize); keys];
    for (d, k) in samples {
        for c in 0..2 {
            mean[c] += f64::from(d[c]) / n;
            per[*k].0[c] += f64::from(d[c]);
        }
        per[*k].1 += 1;
    }
    let (mut tot, mut res) = (0.0, 0.0);
    for (d, k) in samples {
        for c in 0..2 {
            let x = f64::from(d[c]);
            tot += (x - mean[c]).powi(2);
            res += (x - per[*k].0[c] / per[*k].1 as f64).powi(2);
        }
    }
    1.0 - res / tot.max(1e-12)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    let model = Model::load(std::path::Path::new(&a[1]))?;
    let spec = orla_envs::EnvSpec::parse(&a[2])?;
    let t: u8 = a[3].parse()?;
    let g: u8 = a[4].parse()?;
    let steps: usize = a.get(5).map(|s| s.parse()).transpose()?.unwrap_or(3000);
    let mut env = orla_envs::make(&spec)?;
    let n = env.num_actions();
    let mut set = FrameSet::new(env.frame_size());
    let mut gold = Vec::new();
    env.reset(4)?;
    env.objects(&mut gold);
    set.push(&env.render_new(), gold.clone());
    let mut actions = Vec::new();
    let mut cont = Vec::new();
    let mut x: u64 = 4;
    for _ in 0..steps {
        x = x
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        let action = ((x >> 33) % n as u64) as usize;
        let s = env.step(action)?;
        actions.push(action);
        cont.push(!s.done());
        if s.done() {
            env.reset(x >> 40)?;
        }
        gold.clear();
        env.objects(&mut gold);
        set.push(&env.render_new(), gold.clone());
    }
    let found = model.detect(&set)?;
    let near_gold = |i: usize, c: [f32; 2]| {
        set.gold[i]
            .iter()
            .any(|o| o.type_id == g && (o.center[0] - c[0]).abs() <= 4.0 && (o.center[1] - c[1]).abs() <= 4.0)
    };
    let (mut on, mut off) = (Vec::new(), Vec::new());
    let mut per_frame = vec![0usize; 8];
    for i in 0..steps {
        let of_t: Vec<_> = found[i].iter().filter(|d| d.type_id == Some(t)).collect();
        per_frame[of_t.len().min(7)] += 1;
        if !cont[i] || i == 0 || !cont[i - 1] {
            continue;
        }
        let key = actions[i - 1] * n + actions[i];
        let after: Vec<_> = found[i + 1].iter().filter(|d| d.type_id == Some(t)).collect();
        for b in &of_t {
            let near = |p: [f32; 2], among: &[&orla_extractor::Detection]| {
                among
                    .iter()
                    .enumerate()
                    .min_by(|x, y| {
                        let dx = (x.1.center[0] - p[0]).powi(2) + (x.1.center[1] - p[1]).powi(2);
                        let dy = (y.1.center[0] - p[0]).powi(2) + (y.1.center[1] - p[1]).powi(2);
                        dx.total_cmp(&dy)
                    })
                    .map(|(j, _)| j)
            };
            let Some(j) = near(b.center, &after) else { continue };
            let nx = after[j];
            if near(nx.center, &of_t).map(|k| std::ptr::eq(of_t[k], *b)) != Some(true) {
                continue;
            }
            let d = [nx.center[0] - b.center[0], nx.center[1] - b.center[1]];
            if near_gold(i, b.center) && near_gold(i + 1, nx.center) {
                on.push((d, key));
            } else {
                off.push((d, key));
            }
        }
    }
    let all: Vec<_> = on.iter().chain(&off).copied().collect();
    let big = |v: &[([f32; 2], usize)]| v.iter().filter(|(d, _)| d[0].abs() > 6.0 || d[1].abs() > 6.0).count();
    println!("type {t} detections per frame (0..7+): {per_frame:?}");
    println!(
        "all: {} moves, R² {:.3}, jumps > 6 px {}",
        all.len(),
        r2(&all, n * n),
        big(&all)
    );
    println!(
        "on gold type {g} both ends: {} moves, R² {:.3}, jumps {}",
        on.len(),
        r2(&on, n * n),
        big(&on)
    );
    println!(
        "elsewhere: {} moves, R² {:.3}, jumps {}",
        off.len(),
        r2(&off, n * n),
        big(&off)
    );
    let mut gold_moves = Vec::new();
    for i in 1..steps {
        if !cont[i] || !cont[i - 1] {
            continue;
        }
        let find = |k: usize| {
            set.gold[k]
                .iter()
                .filter(|o| o.type_id == g)
                .map(|o| o.center)
                .min_by(|a, b| a[0].total_cmp(&b[0]))
        };
        if let (Some(p), Some(q)) = (find(i), find(i + 1)) {
            gold_moves.push(([q[0] - p[0], q[1] - p[1]], actions[i - 1] * n + actions[i]));
        }
    }
    println!(
        "gold type {g} (leftmost): {} moves, R² {:.3}",
        gold_moves.len(),
        r2(&gold_moves, n * n)
    );
    Ok(())
}
