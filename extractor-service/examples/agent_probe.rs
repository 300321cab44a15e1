//! Probe (not a stage): why `fit-agent` refuses a type. Plays `spec` at random through the
//! extractor in `model_dir`, matches type `T`'s objects across steps as the fit does
//! (`agent::matched_moves`), and prints the fit's R² (`agent::explained`, before the largest moves
//! are left out) for the moves whose both ends lie on a gold object of type `G` and for the rest,
//! with the count of jumps over 6 px; then the same R² for gold type `G`'s leftmost object.
//!
//!     cargo run --release -p orla-extractor --example agent_probe -- MODEL_DIR SPEC T G [STEPS]

use orla_envs::GoldObject;
use orla_extractor::agent::{explained, matched_moves, PlayStep};
use orla_extractor::dataset::FrameSet;
use orla_extractor::model::Model;

type Moves = Vec<([f32; 2], usize)>;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 5 {
        return Err("usage: agent_probe MODEL_DIR SPEC T G [STEPS]".into());
    }
    let model = Model::load(std::path::Path::new(&a[1]))?;
    let mut env = orla_envs::make(&orla_envs::EnvSpec::parse(&a[2])?)?;
    let (t, g): (u8, u8) = (a[3].parse()?, a[4].parse()?);
    let steps: usize = a.get(5).map(|s| s.parse()).transpose()?.unwrap_or(3000);
    let n = env.num_actions();
    let keys = n * (n + 1);

    // Random play, every frame with its gold objects.
    let mut set = FrameSet::new(env.frame_size());
    let mut gold: Vec<GoldObject> = Vec::new();
    let (mut actions, mut continues) = (Vec::new(), Vec::new());
    env.reset(4)?;
    env.objects(&mut gold);
    set.push(&env.render_new(), gold.clone());
    let mut x: u64 = 4;
    for _ in 0..steps {
        x = x
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        let action = ((x >> 33) % n as u64) as usize;
        let done = env.step(action)?.done();
        actions.push(action);
        continues.push(!done);
        if done {
            env.reset(x >> 40)?;
        }
        gold.clear();
        env.objects(&mut gold);
        set.push(&env.render_new(), gold.clone());
    }
    let found = model.detect(&set)?;

    let on_gold = |frame: usize, c: [f32; 2]| {
        set.gold[frame]
            .iter()
            .any(|o| o.type_id == g && (o.center[0] - c[0]).abs() <= 4.0 && (o.center[1] - c[1]).abs() <= 4.0)
    };
    let (mut on, mut off): (Moves, Moves) = (Vec::new(), Vec::new());
    let mut gold_moves: Moves = Vec::new();
    for i in (1..steps).filter(|&i| continues[i] && continues[i - 1]) {
        let of_t = |f: usize| found[f].iter().filter(|d| d.type_id == Some(t)).cloned().collect();
        let step = PlayStep {
            before: of_t(i),
            after: of_t(i + 1),
            action: actions[i],
            previous_action: Some(actions[i - 1]),
        };
        let key = step.action_key(n);
        for (b, j) in matched_moves(&step) {
            let (p, q) = (step.before[b].center, step.after[j].center);
            let side = if on_gold(i, p) && on_gold(i + 1, q) {
                &mut on
            } else {
                &mut off
            };
            side.push(([q[0] - p[0], q[1] - p[1]], key));
        }
        let leftmost = |f: usize| {
            set.gold[f]
                .iter()
                .filter(|o| o.type_id == g)
                .map(|o| o.center)
                .min_by(|a, b| a[0].total_cmp(&b[0]))
        };
        if let (Some(p), Some(q)) = (leftmost(i), leftmost(i + 1)) {
            gold_moves.push(([q[0] - p[0], q[1] - p[1]], key));
        }
    }
    let jumps = |v: &Moves| v.iter().filter(|(d, _)| d[0].abs() > 6.0 || d[1].abs() > 6.0).count();
    let all: Moves = on.iter().chain(&off).copied().collect();
    for (what, v) in [
        ("all", &all),
        ("both ends on gold", &on),
        ("elsewhere", &off),
        ("gold", &gold_moves),
    ] {
        println!(
            "type {t}, {what}: {} moves, R² {:.3}, jumps > 6 px {}",
            v.len(),
            explained(v, keys),
            jumps(v)
        );
    }
    Ok(())
}
