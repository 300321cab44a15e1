//! Scratch profiler (not for commit).
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{Optimizer, VarBuilder, VarMap, SGD};
use orla_models::cnn::{NatureCnnConfig, NatureCnnDueling};
fn main() -> candle_core::Result<()> {
    let hw: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(84);
    let c = if hw == 84 { 4 } else { 12 };
    let cfg = NatureCnnConfig {
        in_channels: c,
        height: hw,
        width: hw,
        num_actions: 3,
    };
    let (vm, tvm) = (VarMap::new(), VarMap::new());
    let net = NatureCnnDueling::new(&cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    let tgt = NatureCnnDueling::new(&cfg, VarBuilder::from_varmap(&tvm, DType::F32, &Device::Cpu)).unwrap();
    let x = Tensor::rand(0f32, 1f32, (32, c, hw, hw), &Device::Cpu)?;
    let mut sgd = SGD::new(vm.all_vars(), 1e-4)?;
    let mut ts = vec![];
    for _ in 0..60 {
        let t = std::time::Instant::now();
        let q = net.forward(&x)?;
        let q2 = tgt.forward(&x)?.detach();
        let loss = (q - q2)?.sqr()?.mean_all()?;
        sgd.backward_step(&loss)?;
        ts.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ts.sort_by(f64::total_cmp);
    println!("median {:.1} ms min {:.1}", ts[30], ts[0]);
    Ok(())
}
