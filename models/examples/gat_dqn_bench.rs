//! Times the GAT Dueling Double-DQN update the PyTorch peer of `orla bench learner --peer` times:
//! batch 32 graphs of 6 nodes (the last two padded at random), 9 features, hidden 128, 3 actions;
//! online forward on s, online argmax and target forward on s', Huber loss, backward, clip 10,
//! Adam. Also one-graph greedy acting, and the optimiser step alone: fused [`Adam`] vs
//! `candle_nn::AdamW` (weight decay 0).
//!
//! ```text
//! RAYON_NUM_THREADS=1 cargo run --release -p orla-models --example gat_dqn_bench [features [heads]]
//! cargo run --release -p orla-models --example gat_dqn_bench -- dump weights.safetensors
//! ```
//!
//! `dump` writes the reseeded network's weights, to check that PyTorch reads them
//! (`safetensors.torch.load_file`).

use std::time::Instant;

use candle_core::{DType, Device, Tensor, D};
use candle_nn::{Optimizer, VarBuilder, VarMap};
use orla_models::{copy_varmap, reseed, sorted_vars, to_safetensors, Adam, AdamConfig, GatConfig, GatDuelingDqn};
use rand::{rngs::SmallRng, Rng, SeedableRng};

type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// Huber loss (smooth L1, beta 1), mean over the batch.
fn huber(d: &Tensor) -> candle_core::Result<Tensor> {
    let a = d.abs()?;
    let small = a.clamp(0f32, 1f32)?;
    ((small.sqr()? * 0.5)? + (a - small)?)?.mean_all()
}

fn per_s(n: usize, f: impl FnMut() -> Res<()>) -> Res<f64> {
    let mut f = f;
    for _ in 0..20 {
        f()?;
    }
    let t = Instant::now();
    for _ in 0..n {
        f()?;
    }
    Ok(n as f64 / t.elapsed().as_secs_f64())
}

fn main() -> Res<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dev = Device::Cpu;
    let features = args.first().and_then(|a| a.parse().ok()).unwrap_or(9);
    // 1 head as in the peer; orla's shipped configs use 4 (`model.heads`).
    let heads = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(1);
    let cfg = GatConfig {
        in_dim: features,
        heads,
        ..Default::default()
    };
    let (b, n, acts) = (32usize, 6usize, 3usize);

    let vm = VarMap::new();
    let net = GatDuelingDqn::new(&cfg, acts, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
    reseed(&vm, 0)?;
    if args.first().map(String::as_str) == Some("dump") {
        let path = args.get(1).ok_or("dump needs a path")?;
        std::fs::write(path, to_safetensors(&vm)?)?;
        for (name, var) in sorted_vars(&vm) {
            let sum = var.as_tensor().sum_all()?.to_scalar::<f32>()?;
            println!("{name} {:?} sum={sum:.6}", var.dims());
        }
        return Ok(());
    }
    let tvm = VarMap::new();
    let tgt = GatDuelingDqn::new(&cfg, acts, VarBuilder::from_varmap(&tvm, DType::F32, &dev))?;
    copy_varmap(&vm, &tvm)?;

    let mut rng = SmallRng::seed_from_u64(0);
    let mut randn = |k: usize| (0..k).map(|_| rng.random_range(-1.5f32..1.5)).collect::<Vec<f32>>();
    let x = Tensor::from_vec(randn(b * n * features), (b, n, features), &dev)?;
    let x2 = Tensor::from_vec(randn(b * n * features), (b, n, features), &dev)?;
    let mask: Vec<f32> = randn(b * n)
        .iter()
        .enumerate()
        .map(|(i, v)| if i % n < 4 || *v > 0.0 { 1.0 } else { 0.0 })
        .collect();
    let m = Tensor::from_vec(mask, (b, n), &dev)?;
    let actions: Vec<u32> = (0..b as u32).map(|i| i % acts as u32).collect();
    let onehot = candle_nn::encoding::one_hot(Tensor::new(actions.as_slice(), &dev)?, acts, 1f32, 0f32)?; // (B, A)
    let r = Tensor::from_vec(randn(b), b, &dev)?;
    let not_done = Tensor::ones(b, DType::F32, &dev)?;

    let vars = sorted_vars(&vm);
    let mut adam = Adam::new(vars.clone(), AdamConfig::default());
    let mut step = || -> Res<()> {
        let q = (net.forward(&x, &m)? * &onehot)?.sum(D::Minus1)?; // (B,)
        let a2 = net.forward(&x2, &m)?.detach().argmax_keepdim(D::Minus1)?; // (B, 1)
        let q2 = tgt.forward(&x2, &m)?.detach().gather(&a2, 1)?.squeeze(1)?; // (B,)
        let y = (&r + ((q2 * 0.99)? * &not_done)?)?;
        let loss = huber(&(q - y)?)?;
        let grads = loss.backward()?;
        adam.step_clipped(&grads, 10.0)?;
        Ok(())
    };
    let updates = per_s(300, &mut step)?;

    let (x1, m1) = (x.narrow(0, 0, 1)?, m.narrow(0, 0, 1)?);
    let act = per_s(2000, || {
        let _a = net.forward(&x1, &m1)?.argmax(D::Minus1)?.to_vec1::<u32>()?;
        Ok(())
    })?;

    // Optimiser step alone, same gradients.
    let loss = net.forward(&x, &m)?.sqr()?.sum_all()?;
    let grads = loss.backward()?;
    let mut fused = Adam::new(vars.clone(), AdamConfig::default());
    let fused_s = per_s(500, || Ok(fused.step(&grads)?))?;
    let params = candle_nn::ParamsAdamW {
        lr: 2.5e-4,
        weight_decay: 0.0,
        ..Default::default()
    };
    let mut adamw = candle_nn::AdamW::new(vars.iter().map(|(_, v)| v.clone()).collect(), params)?;
    let adamw_s = per_s(500, || Ok(adamw.step(&grads)?))?;
    let n_params: usize = vars.iter().map(|(_, v)| v.elem_count()).sum();

    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into());
    println!("candle {features} features, {heads} heads, {n_params} parameters, RAYON_NUM_THREADS={threads}");
    println!("gat_dqn_update_per_s {updates:.1}  ({:.2} ms/update)", 1e3 / updates);
    println!("gat_act_per_s {act:.1}");
    println!(
        "adam_step_per_s fused {fused_s:.0} ({:.1} us), candle AdamW {adamw_s:.0} ({:.1} us)",
        1e6 / fused_s,
        1e6 / adamw_s
    );
    Ok(())
}
