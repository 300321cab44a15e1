//! Data-parallel gradients: a batch split into shards, each shard's loss and backward pass on a
//! thread of its own, the gradients summed.
//!
//! Why this file exists: on candle's CPU backend every op parallelises on its own, so one training
//! step of a convolutional network is hundreds of short parallel sections, each waking and then
//! parking the thread pool, so two threads barely beat one (figures in `docs/performance.md`).
//! Giving each thread a whole shard of the batch instead (one-thread rayon pool per shard, so the
//! ops inside run serially) removes that synchronisation: the threads meet once per step, where the
//! gradients are summed.
//!
//! The caller's loss for a shard must be that shard's share of the batch loss (normalised by the
//! whole batch's counts, not the shard's), so that the shard losses add up to the batch loss and
//! their gradients to its gradient. Shards are contiguous runs of the batch and the sum runs in
//! shard order, so the result does not depend on thread timing.
//!
//! [`configure_threads`] sets two of candle's thread settings at start-up:
//!
//! - candle's elementwise ops run on a thread pool of candle's own (`CANDLE_NUM_THREADS` workers,
//!   spinning between calls), separate from rayon's. With one shard per core those workers only
//!   compete with the shards: it turns that pool off.
//! - Unless `RAYON_NUM_THREADS` is set, candle counts the physical cores (reading `/proc/cpuinfo`)
//!   at every matrix product to choose the GEMM's threads. Setting the variable once to that count
//!   keeps the choice and drops the cost. Rayon's global pool then has one thread per physical
//!   core too (rather than per logical one).

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

use crate::ops::deferred::Tape;

/// Sets `CANDLE_NUM_THREADS=1` and `RAYON_NUM_THREADS` = candle's count of physical cores, each
/// unless already set (see the module doc): candle's elementwise ops then run on the calling thread,
/// the cores are rayon's and the shards', and no matrix product reads `/proc/cpuinfo`. Call at the
/// start of `main`, before any thread exists (candle and rayon read the variables when they first
/// need their pools).
pub fn configure_threads() {
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", "1");
    }
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let cores = candle_core::utils::get_num_threads();
        std::env::set_var("RAYON_NUM_THREADS", cores.to_string());
    }
}

/// Contiguous shards of `0..len`: at most `threads`, none empty, sizes differing by at most one.
pub fn shard_ranges(len: usize, threads: usize) -> Vec<std::ops::Range<usize>> {
    let n = threads.clamp(1, len.max(1));
    (0..n)
        .map(|i| (i * len / n)..((i + 1) * len / n))
        .filter(|r| !r.is_empty())
        .collect()
}

/// The shards a batch of `len` is split into here: one per thread of the current rayon pool (the
/// global one, sized by `RAYON_NUM_THREADS` or the core count, unless called inside another).
pub fn default_shards(len: usize) -> Vec<std::ops::Range<usize>> {
    shard_ranges(len, rayon::current_num_threads())
}

/// Runs `loss(shard)` for each shard, each on a one-thread rayon pool of its own ([`shard_pool`]), calls
/// `backward` on each returned loss, and returns the gradients of `vars` summed over the shards
/// (a variable with no gradient in any shard has none) together with each shard's extra output.
///
/// With a single shard everything runs on the calling thread, with its usual thread pool.
pub fn sharded_gradients<T: Send, E: From<candle_core::Error> + Send>(
    vars: &[Var],
    shards: &[std::ops::Range<usize>],
    loss: impl Fn(std::ops::Range<usize>) -> std::result::Result<(Tensor, T), E> + Sync,
) -> std::result::Result<(GradStore, Vec<T>), E> {
    // The dense layers' weight gradients, computed for the whole batch at the end (`ops::deferred`).
    let tape = std::sync::Arc::new(Tape::default());
    let run = |i: usize, r: std::ops::Range<usize>| -> std::result::Result<(GradStore, T), E> {
        tape.record_during(i, || {
            let (l, extra) = loss(r)?;
            Ok((l.backward()?, extra))
        })
    };
    let parts: Vec<(GradStore, T)> = if shards.len() <= 1 {
        shards
            .iter()
            .map(|r| run(0, r.clone()))
            .collect::<std::result::Result<_, E>>()?
    } else {
        // Dispatched through the global pool's (already running) workers, each of which hands its
        // shard to that shard's pool: spawning a thread per shard and step had cost the GAT update
        // (~1.3 ms) about a fifth of its time on 2 threads.
        let mut slots: Vec<Option<std::result::Result<(GradStore, T), E>>> = shards.iter().map(|_| None).collect();
        rayon::scope(|s| {
            for (i, (r, slot)) in shards.iter().zip(slots.iter_mut()).enumerate() {
                let run = &run;
                s.spawn(move |_| {
                    *slot = Some(match shard_pool(i) {
                        Ok(pool) => pool.install(|| run(i, r.clone())),
                        Err(e) => Err(e.into()),
                    });
                });
            }
        });
        slots
            .into_iter()
            .map(|slot| slot.unwrap_or_else(|| Err(candle_core::Error::Msg("a shard did not run".into()).into())))
            .collect::<std::result::Result<_, E>>()?
    };
    let (stores, extras): (Vec<GradStore>, Vec<T>) = parts.into_iter().unzip();
    let mut summed = sum_gradients(vars, &stores)?;
    tape.finish(vars, &mut summed)?;
    Ok((summed, extras))
}

/// The one-thread rayon pool that shard `i` runs on, built at its first use and kept for the
/// process.
///
/// Kept rather than built per step: a fresh worker thread per shard and step started each step on
/// a fresh allocator heap, whose pages the kernel then faulted in and cleared (`clear_page` was ~6%
/// of a 2-thread Nature-CNN update in perf), and found every cache cold.
fn shard_pool(i: usize) -> Result<&'static rayon::ThreadPool> {
    static POOLS: std::sync::Mutex<Vec<&'static rayon::ThreadPool>> = std::sync::Mutex::new(Vec::new());
    let mut pools = POOLS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    while pools.len() <= i {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .thread_name(|_| "orla-shard".into())
            .build()
            .map_err(|e| candle_core::Error::Msg(format!("a shard's thread pool: {e}")))?;
        pools.push(Box::leak(Box::new(pool)));
    }
    Ok(pools[i])
}

/// Sums the gradients of `vars` over `stores`, in order, adding each later shard's gradient into
/// the first shard's in place (the stores are the caller's to drop: their first gradients change).
fn sum_gradients(vars: &[Var], stores: &[GradStore]) -> Result<GradStore> {
    let mut summed = GradStore::default();
    for v in vars {
        let mut total: Option<Tensor> = None;
        for g in stores {
            if let Some(x) = g.get(v.as_tensor()) {
                match &total {
                    None => total = Some(x.clone()),
                    Some(t) if t.device().is_cpu() && t.is_contiguous() && x.is_contiguous() => {
                        t.inplace_op2(x, &AddAssign)?
                    }
                    Some(t) => total = Some((t + x)?),
                }
            }
        }
        if let Some(t) = total {
            summed.insert(v.as_tensor(), t);
        }
    }
    Ok(summed)
}

/// Elements per parallel chunk of [`AddAssign`].
const ADD_CHUNK: usize = 1 << 14;

/// `dst += src` on contiguous f32 CPU storages, in parallel chunks for large tensors (the same sum
/// per element on any number of threads). A new tensor per sum (`t + x`) had cost an allocation and
/// a pass more, on the one thread that waits for all the shards.
struct AddAssign;

impl candle_core::InplaceOp2 for AddAssign {
    fn name(&self) -> &'static str {
        "orla-add-assign"
    }

    fn cpu_fwd(
        &self,
        s1: &mut candle_core::CpuStorage,
        l1: &candle_core::Layout,
        s2: &candle_core::CpuStorage,
        l2: &candle_core::Layout,
    ) -> Result<()> {
        use candle_core::CpuStorage::F32;
        use rayon::prelude::*;
        let (F32(d), F32(x)) = (s1, s2) else {
            candle_core::bail!("orla-add-assign: gradients must be f32")
        };
        let (Some((da, db)), Some((xa, xb))) = (l1.contiguous_offsets(), l2.contiguous_offsets()) else {
            candle_core::bail!("orla-add-assign: gradients must be contiguous")
        };
        if db - da != xb - xa {
            candle_core::bail!("orla-add-assign: gradients differ in length")
        }
        let (d, x) = (&mut d[da..db], &x[xa..xb]);
        let add = |(dst, src): (&mut [f32], &[f32])| crate::simd::vectorized(crate::simd::AddInto { dst, src });
        if d.len() >= 2 * ADD_CHUNK && rayon::current_num_threads() > 1 {
            d.par_chunks_mut(ADD_CHUNK).zip(x.par_chunks(ADD_CHUNK)).for_each(add);
        } else {
            add((d, x));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    #[test]
    fn shards_cover_the_batch_in_order() {
        assert_eq!(shard_ranges(16, 2), vec![0..8, 8..16]);
        assert_eq!(shard_ranges(5, 2), vec![0..2, 2..5]);
        assert_eq!(shard_ranges(1, 4), vec![0..1]);
        assert_eq!(shard_ranges(0, 2), Vec::<std::ops::Range<usize>>::new());
        assert_eq!(shard_ranges(7, 3).iter().map(|r| r.len()).sum::<usize>(), 7);
    }

    #[test]
    fn sharded_gradients_equal_the_whole_batch_gradient() {
        let dev = Device::Cpu;
        let w = Var::from_vec(vec![0.5f32, -1.0, 2.0], (3, 1), &dev).unwrap();
        let unused = Var::from_vec(vec![1f32], 1, &dev).unwrap();
        let x = Tensor::from_vec((0..24).map(|i| i as f32 * 0.1 - 1.0).collect::<Vec<_>>(), (8, 3), &dev).unwrap();
        // Loss: mean over the batch of (x·w)², so a shard's share divides by the whole batch.
        let share = |r: std::ops::Range<usize>| -> Result<(Tensor, usize)> {
            let xs = x.narrow(0, r.start, r.len())?;
            let l = (xs.matmul(w.as_tensor())?.sqr()?.sum_all()? / 8.0)?;
            Ok((l, r.len()))
        };
        let whole = share(0..8).unwrap().0.backward().unwrap();
        let expected: Vec<f32> = whole
            .get(w.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        for shards in [shard_ranges(8, 1), shard_ranges(8, 2), shard_ranges(8, 3)] {
            let (g, sizes) = sharded_gradients(&[w.clone(), unused.clone()], &shards, share).unwrap();
            assert_eq!(sizes.iter().sum::<usize>(), 8);
            let got: Vec<f32> = g.get(w.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            for (a, b) in got.iter().zip(&expected) {
                assert!((a - b).abs() < 1e-5, "{got:?} vs {expected:?}");
            }
            assert!(
                g.get(unused.as_tensor()).is_none(),
                "no gradient for an unused variable"
            );
        }
    }

    /// A dense layer's weight gradient is left to the step's tape (`ops::deferred`) when the weight
    /// is a variable: sharded, it must equal the plain whole-batch backward, also with the layer
    /// applied twice, beside a derived weight (whose gradient flows through candle) and a variable
    /// left out of `vars`.
    #[test]
    fn deferred_dense_gradients_equal_the_whole_batch_gradient() {
        use crate::ops::{linear_fused, Activation};
        let dev = Device::Cpu;
        let ramp = |n: usize, k: f32| (0..n).map(|i| (i as f32 * k).sin() * 0.5).collect::<Vec<_>>();
        let w = Var::from_vec(ramp(4 * 5, 0.7), (4, 5), &dev).unwrap();
        let b = Var::from_vec(ramp(4, 1.1), 4, &dev).unwrap();
        let w2 = Var::from_vec(ramp(3 * 4, 0.3), (3, 4), &dev).unwrap();
        let b2 = Var::from_vec(ramp(3, 0.9), 3, &dev).unwrap();
        let skipped = Var::from_vec(ramp(4 * 5, 0.2), (4, 5), &dev).unwrap();
        let x = Tensor::from_vec(ramp(7 * 5, 0.37), (7, 5), &dev).unwrap();
        let share = |r: std::ops::Range<usize>| -> Result<(Tensor, ())> {
            let xs = x.narrow(0, r.start, r.len())?;
            let h = linear_fused(&xs, w.as_tensor(), b.as_tensor(), Activation::Relu)?;
            let h2 = linear_fused(&xs, w.as_tensor(), b.as_tensor(), Activation::Identity)?;
            let h3 = linear_fused(&xs, skipped.as_tensor(), b.as_tensor(), Activation::Identity)?;
            // A derived weight: not deferred, its gradient reaches w2 through candle's graph.
            let w2x2 = (w2.as_tensor() * 2.0)?;
            let y = linear_fused(&(h + h2 + h3)?, &w2x2, b2.as_tensor(), Activation::Identity)?;
            Ok(((y.sqr()?.sum_all()? / 7.0)?, ()))
        };
        let vars = [w.clone(), b.clone(), w2.clone(), b2.clone()];
        let whole = share(0..7).unwrap().0.backward().unwrap();
        for shards in [shard_ranges(7, 1), shard_ranges(7, 2), shard_ranges(7, 3)] {
            let (g, _) = sharded_gradients(&vars, &shards, share).unwrap();
            for v in &vars {
                let got: Vec<f32> = g.get(v.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
                let want: Vec<f32> = whole
                    .get(v.as_tensor())
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap();
                assert!(got.iter().any(|x| *x != 0.0));
                for (a, e) in got.iter().zip(&want) {
                    assert!((a - e).abs() < 1e-5, "{} shards: {got:?} vs {want:?}", shards.len());
                }
            }
            assert!(
                g.get(skipped.as_tensor()).is_none(),
                "a variable not asked for has no gradient"
            );
        }
        // Outside a sharded step nothing is deferred: a plain backward has every gradient.
        assert!(whole.get(w.as_tensor()).is_some() && whole.get(skipped.as_tensor()).is_some());
    }

    /// Large gradients take the parallel in-place sum; it must equal the plain sum, shard by shard.
    #[test]
    fn large_gradients_sum_in_place_like_new_tensors() {
        let n = 3 * ADD_CHUNK + 5;
        let dev = Device::Cpu;
        let w = Var::from_vec((0..n).map(|i| (i % 13) as f32 * 0.1).collect::<Vec<_>>(), n, &dev).unwrap();
        // Shard i's loss: sum((i+1)·w²)/2, so its gradient is (i+1)·w and the sum 6·w over three.
        let (g, _) = sharded_gradients(
            std::slice::from_ref(&w),
            &shard_ranges(3, 3),
            |r| -> Result<(Tensor, ())> {
                let k = (r.start + 1) as f64;
                Ok(((w.as_tensor().sqr()?.sum_all()? * (k * 0.5))?, ()))
            },
        )
        .unwrap();
        let got: Vec<f32> = g.get(w.as_tensor()).unwrap().to_vec1().unwrap();
        let expected: Vec<f32> = w
            .as_tensor()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|x| x + 2.0 * x + 3.0 * x)
            .collect();
        assert_eq!(got, expected);
    }

    #[test]
    fn a_shard_error_is_returned() {
        let w = Var::from_vec(vec![1f32], 1, &Device::Cpu).unwrap();
        let r = sharded_gradients(&[w], &shard_ranges(4, 2), |r| -> Result<(Tensor, ())> {
            if r.start > 0 {
                candle_core::bail!("shard {r:?} failed")
            }
            Ok((Tensor::new(1f32, &Device::Cpu)?, ()))
        });
        assert!(r.unwrap_err().to_string().contains("shard 2..4 failed"));
    }
}
