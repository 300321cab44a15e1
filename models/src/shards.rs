//! Data-parallel gradients: a batch split into shards, each shard's loss and backward pass on a
//! thread of its own, the gradients summed.
//!
//! Why this file exists: on candle's CPU backend every op parallelises on its own, so one training
//! step of a convolutional network is hundreds of short parallel sections, each waking and then
//! parking the thread pool. On the 2-core machine we measure on, the Attention U-Net step at batch 16
//! ran 1.03 s on one thread and only 0.85 s on two (futex wake-ups and parked threads took ~15% of
//! its cycles). Giving each thread a whole shard of the batch instead (one-thread rayon pool per
//! shard, so the ops inside run serially) removes that synchronisation: the threads meet once per
//! step, where the gradients are summed.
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
//!   compete with the shards: it turns that pool off (expert step 0.51 s with it, 0.44 s without,
//!   back to back; no change measured on the learner benches).
//! - Unless `RAYON_NUM_THREADS` is set, candle counts the physical cores (reading `/proc/cpuinfo`)
//!   at every matrix product to choose the GEMM's threads. Setting the variable once to that count
//!   keeps the choice and drops the cost: detector frames/s at batch 1 went from 1,384-1,607 to
//!   1,874-2,210 (three sittings each, alternating). Rayon's global pool then has one thread per
//!   physical core too (rather than per logical one).

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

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

/// Runs `loss(shard)` for each shard, each on its own thread with a one-thread rayon pool, calls
/// `backward` on each returned loss, and returns the gradients of `vars` summed over the shards
/// (a variable with no gradient in any shard has none) together with each shard's extra output.
///
/// With a single shard everything runs on the calling thread, with its usual thread pool.
pub fn sharded_gradients<T: Send, E: From<candle_core::Error> + Send>(
    vars: &[Var],
    shards: &[std::ops::Range<usize>],
    loss: impl Fn(std::ops::Range<usize>) -> std::result::Result<(Tensor, T), E> + Sync,
) -> std::result::Result<(GradStore, Vec<T>), E> {
    let run = |r: std::ops::Range<usize>| -> std::result::Result<(GradStore, T), E> {
        let (l, extra) = loss(r)?;
        Ok((l.backward()?, extra))
    };
    let parts: Vec<(GradStore, T)> = if shards.len() <= 1 {
        shards
            .iter()
            .map(|r| run(r.clone()))
            .collect::<std::result::Result<_, E>>()?
    } else {
        std::thread::scope(|s| {
            let handles: Vec<_> = shards
                .iter()
                .map(|r| {
                    let run = &run;
                    s.spawn(move || -> std::result::Result<(GradStore, T), E> {
                        let pool = rayon::ThreadPoolBuilder::new()
                            .num_threads(1)
                            .build()
                            .map_err(|e| candle_core::Error::Msg(format!("a shard's thread pool: {e}")))?;
                        pool.install(|| run(r.clone()))
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| match h.join() {
                    Ok(r) => r,
                    Err(p) => std::panic::resume_unwind(p),
                })
                .collect::<std::result::Result<_, E>>()
        })?
    };
    let (stores, extras): (Vec<GradStore>, Vec<T>) = parts.into_iter().unzip();
    Ok((sum_gradients(vars, &stores)?, extras))
}

/// Sums the gradients of `vars` over `stores`, in order.
fn sum_gradients(vars: &[Var], stores: &[GradStore]) -> Result<GradStore> {
    let mut summed = GradStore::default();
    for v in vars {
        let mut total: Option<Tensor> = None;
        for g in stores {
            if let Some(x) = g.get(v.as_tensor()) {
                total = Some(match total {
                    None => x.clone(),
                    Some(t) => (t + x)?,
                });
            }
        }
        if let Some(t) = total {
            summed.insert(v.as_tensor(), t);
        }
    }
    Ok(summed)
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
