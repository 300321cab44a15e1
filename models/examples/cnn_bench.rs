//! Times `orla_models::ops::conv2d` against candle's `conv2d` on the Nature-CNN layer shapes, and a
//! full Nature-CNN dueling DQN update (batch 32), to hold against the PyTorch peer that
//! `orla bench learner --peer PYTHON` runs (`docs/performance.md`).
//!
//! Run with `RAYON_NUM_THREADS=1 cargo run --release -p orla-models --example cnn_bench` (and 2).
//! Pass `quick` to skip the (slow) candle-conv reference update, `update` to skip the layer table,
//! `iters=N` to run exactly N Adam updates and print their min and median (for CPU time under
//! `perf stat`, and a least-disturbed sample, on a busy machine).

use std::time::Instant;

use candle_core::Result;
use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{Optimizer, VarBuilder, VarMap, SGD};
use orla_models::cnn::{NatureCnnConfig, NatureCnnDueling};
use orla_models::ops::{conv2d, max_pool2x2, upsample_nearest2x};
use orla_models::{sorted_vars, Adam, AdamConfig};

const BATCH: usize = 32;
const ACTIONS: usize = 3;

/// Median seconds per call of `f`, after warm-up, over at least `min_iters` calls and ~`budget` s
/// (the median, because the machine is shared and noisy).
fn time<T>(mut f: impl FnMut() -> Result<T>, min_iters: usize, budget: f64) -> Result<f64> {
    f()?;
    f()?;
    let start = Instant::now();
    let mut times = Vec::new();
    while times.len() < min_iters || start.elapsed().as_secs_f64() < budget {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

fn uniform(shape: &[usize]) -> Result<Tensor> {
    Tensor::rand(0f32, 1f32, shape, &Device::Cpu)
}

/// One conv layer: forward, and forward + backward (input gradient only when `input_grad`).
fn bench_layer(x: [usize; 4], w: [usize; 4], stride: usize, input_grad: bool) -> Result<()> {
    let xv = Var::from_tensor(&uniform(&x)?)?;
    let xt = if input_grad {
        xv.as_tensor().clone()
    } else {
        xv.as_tensor().detach()
    };
    let wv = Var::from_tensor(&(uniform(&w)? - 0.5)?)?;
    let ours_f = time(|| conv2d(&xt, &wv, stride, 0), 5, 0.5)?;
    let ours_fb = time(|| conv2d(&xt, &wv, stride, 0)?.sum_all()?.backward(), 5, 0.5)?;
    let cand_f = time(|| xt.conv2d(&wv, 0, stride, 1, 1), 3, 0.5)?;
    let cand_fb = time(|| xt.conv2d(&wv, 0, stride, 1, 1)?.sum_all()?.backward(), 3, 0.5)?;
    println!(
        "conv x{x:?} w{w:?} s{stride} dx={input_grad}: fwd ours {:.2} ms candle {:.2} ms | fwd+bwd ours {:.2} ms candle {:.2} ms ({:.1}x)",
        ours_f * 1e3,
        cand_f * 1e3,
        ours_fb * 1e3,
        cand_fb * 1e3,
        cand_fb / ours_fb
    );
    Ok(())
}

/// 2×2 max-pool and 2× upsample (fwd+bwd) against their candle tensor-op formulations, on a
/// U-Net-sized activation (16, 32, 48, 48).
fn bench_pool() -> Result<()> {
    let (b, c, h, w) = (16, 32, 48, 48);
    let x = Var::from_tensor(&uniform(&[b, c, h, w])?)?;
    let ours = time(|| max_pool2x2(&x)?.sum_all()?.backward(), 5, 0.5)?;
    let theirs = time(
        || {
            x.reshape((b, c, h / 2, 2, w / 2, 2))?
                .max(5)?
                .max(3)?
                .sum_all()?
                .backward()
        },
        5,
        0.5,
    )?;
    let up = time(|| upsample_nearest2x(&x)?.sum_all()?.backward(), 5, 0.5)?;
    let up_ref = time(
        || {
            x.reshape((b, c, h, 1, w, 1))?
                .broadcast_as((b, c, h, 2, w, 2))?
                .reshape((b, c, 2 * h, 2 * w))?
                .sum_all()?
                .backward()
        },
        5,
        0.5,
    )?;
    println!(
        "pool (16,32,48,48) fwd+bwd: max_pool2x2 {:.2} ms vs reshape-max {:.2} ms | upsample_nearest2x {:.2} ms vs broadcast {:.2} ms",
        ours * 1e3,
        theirs * 1e3,
        up * 1e3,
        up_ref * 1e3
    );
    Ok(())
}

/// Huber (smooth L1, delta 1) mean loss, exact: 0.5·min(|d|,1)² + (|d| − min(|d|,1)).
fn huber(d: &Tensor) -> Result<Tensor> {
    let a = d.abs()?;
    let small = a.minimum(1f32)?;
    ((small.sqr()? * 0.5)? + (a - &small)?)?.mean_all()
}

/// The Nature CNN forward from the named variables with candle's own conv2d, for comparison.
fn candle_forward(vm: &VarMap, x: &Tensor) -> Result<Tensor> {
    let var = |n: &str| vm.data().lock().unwrap()[n].as_tensor().clone();
    let lin = |h: &Tensor, p: &str| -> Result<Tensor> {
        h.matmul(&var(&format!("{p}.weight")).t()?)?
            .broadcast_add(&var(&format!("{p}.bias")))
    };
    let leaky = |h: Tensor| -> Result<Tensor> { h.maximum(&h.affine(0.01, 0.0)?) };
    let mut h = x.clone();
    for (i, stride) in [4, 2, 1].into_iter().enumerate() {
        let (w, b) = (var(&format!("conv{i}.weight")), var(&format!("conv{i}.bias")));
        let c = b.dim(0)?;
        h = h
            .conv2d(&w, 0, stride, 1, 1)?
            .broadcast_add(&b.reshape((1, c, 1, 1))?)?
            .relu()?;
    }
    let h = lin(&h.reshape((x.dim(0)?, ()))?, "fc")?.relu()?;
    let v = lin(&leaky(lin(&h, "head.value.0")?)?, "head.value.2")?;
    let a = lin(&leaky(lin(&h, "head.advantage.0")?)?, "head.advantage.2")?;
    a.broadcast_sub(&a.mean_keepdim(1)?)?.broadcast_add(&v)
}

fn bench_update(c: usize, hw: usize, with_candle: bool, fixed_iters: Option<usize>) -> Result<()> {
    let cfg = NatureCnnConfig {
        in_channels: c,
        height: hw,
        width: hw,
        num_actions: ACTIONS,
    };
    let dev = Device::Cpu;
    let (vm, tvm) = (VarMap::new(), VarMap::new());
    let net = NatureCnnDueling::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
    let tgt = NatureCnnDueling::new(&cfg, VarBuilder::from_varmap(&tvm, DType::F32, &dev))?;
    let x = uniform(&[BATCH, c, hw, hw])?;
    let x2 = uniform(&[BATCH, c, hw, hw])?;
    let act = Tensor::from_vec(
        (0..BATCH as u32).map(|i| i % ACTIONS as u32).collect::<Vec<_>>(),
        BATCH,
        &dev,
    )?;
    let r = uniform(&[BATCH])?;
    let loss_of = |q: Tensor, q2: Tensor| -> Result<Tensor> {
        let q = q.gather(&act.unsqueeze(1)?, 1)?.squeeze(1)?;
        let target = (r.clone() + (q2.max(1)?.detach() * 0.99)?)?;
        huber(&(q - target)?)
    };
    let mut adam = Adam::new(sorted_vars(&vm), AdamConfig::default());
    if let Some(n) = fixed_iters {
        // Exactly `n` Adam updates, then the min and median wall time of one (for `perf stat` CPU
        // time on a busy machine, and a least-disturbed sample in the min).
        let mut times = Vec::with_capacity(n);
        for _ in 0..n {
            let t = Instant::now();
            let loss = loss_of(net.forward(&x)?, tgt.forward(&x2)?)?;
            adam.step(&loss.backward()?).map_err(candle_core::Error::from)?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        times.sort_by(f64::total_cmp);
        if let (Some(min), Some(med)) = (times.first(), times.get(n / 2)) {
            println!("adam update ms: min {min:.1} median {med:.1} ({n} updates)");
        }
        return Ok(());
    }
    let fwd = time(|| net.forward(&x), 5, 1.0)?;
    let mut sgd = SGD::new(vm.all_vars(), 1e-4)?;
    let ours_sgd = time(
        || {
            let loss = loss_of(net.forward(&x)?, tgt.forward(&x2)?)?;
            sgd.backward_step(&loss)?;
            Ok(())
        },
        5,
        2.0,
    )?;
    let ours_adam = time(
        || {
            let loss = loss_of(net.forward(&x)?, tgt.forward(&x2)?)?;
            adam.step(&loss.backward()?).map_err(candle_core::Error::from)?;
            Ok(())
        },
        5,
        2.0,
    )?;
    print!(
        "nature-cnn {c}x{hw}x{hw} batch {BATCH}: forward {:.1} ms | update (online fwd+bwd, target fwd, step) SGD {:.1} ms = {:.1}/s, Adam {:.1} ms = {:.1}/s",
        fwd * 1e3,
        ours_sgd * 1e3,
        1.0 / ours_sgd,
        ours_adam * 1e3,
        1.0 / ours_adam
    );
    if with_candle {
        let cand = time(
            || {
                let loss = loss_of(candle_forward(&vm, &x)?, candle_forward(&tvm, &x2)?)?;
                sgd.backward_step(&loss)?;
                Ok(())
            },
            3,
            2.0,
        )?;
        print!(
            " | candle-conv SGD {:.1} ms ({:.1}x slower)",
            cand * 1e3,
            cand / ours_sgd
        );
    }
    println!();
    Ok(())
}

fn main() -> Result<()> {
    let quick = std::env::args().any(|a| a == "quick");
    // `iters=N`: run exactly N Adam updates of the 4x84x84 network, print min/median, exit.
    let fixed = std::env::args().find_map(|a| a.strip_prefix("iters=").and_then(|n| n.parse().ok()));
    if fixed.is_some() {
        return bench_update(4, 84, false, fixed);
    }
    let layers = !std::env::args().any(|a| a == "update");
    println!("threads {}", candle_core::utils::get_num_threads());
    for (x, w, s, dx) in [
        ([BATCH, 4, 84, 84], [32, 4, 8, 8], 4, false),
        ([BATCH, 32, 20, 20], [64, 32, 4, 4], 2, true),
        ([BATCH, 64, 9, 9], [64, 64, 3, 3], 1, true),
        ([BATCH, 12, 48, 48], [32, 12, 8, 8], 2, false),
        // 48×48 frames: first stride 2; the third layer is then the 84×84 one again.
        ([BATCH, 32, 21, 21], [64, 32, 4, 4], 2, true),
    ] {
        if layers {
            bench_layer(x, w, s, dx)?;
        }
    }
    if layers {
        bench_pool()?;
    }
    bench_update(4, 84, !quick, None)?;
    bench_update(12, 48, !quick, None)?;
    Ok(())
}
