//! Dense-layer weight gradients deferred to the end of a sharded step, then computed for the whole
//! batch at once.
//!
//! Why this file exists: candle's backprop starts every gradient as a zero tensor and adds each
//! contribution to it. For the Nature CNN's fc weight (512 × 3136) that is a 6.4 MB zero-fill and a
//! 6.4 MB add in every shard, and the shards' weight gradients are then summed once more
//! ([`crate::shards`]). Yet that gradient is one product,
//! `grad_W = Gᵀ · x` over the batch, of two small matrices each shard already has: its output
//! gradient `G` (B_s × 512) and its input `x` (B_s × 3136). So while a [`Tape`] is installed on
//! the thread (by [`crate::shards::sharded_gradients`], around each shard's backward pass), the
//! dense op's backward records `(G, x)` instead of returning the weight gradient to candle, and
//! [`Tape::finish`] computes every recorded weight's gradient as one GEMM over all the shards'
//! rows, in shard order.
//!
//! Only a weight that is a variable itself is deferred (a derived weight's gradient must flow on
//! through candle's graph). Without a tape on the thread, the op returns its gradient as usual, so
//! a plain `loss.backward()` never misses one.

use std::cell::RefCell;
use std::sync::{Arc, Mutex, PoisonError};

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

/// One dense op's backward in one shard: `grad_W += gᵀ · x`.
struct Entry {
    shard: usize,
    weight: Tensor,
    /// The output gradient as `(Cout, B_s)` (the op's GradPrep layout).
    g: Tensor,
    /// The op's input, `(B_s, K)`.
    x: Tensor,
}

/// The deferred weight gradients of one sharded step (module doc).
#[derive(Default)]
pub struct Tape {
    entries: Mutex<Vec<Entry>>,
}

thread_local! {
    /// The tape the current shard's backward records into, with that shard's index.
    static CURRENT: RefCell<Option<(Arc<Tape>, usize)>> = const { RefCell::new(None) };
}

impl Tape {
    /// Runs `f` with this tape installed on the calling thread for shard `shard`, restoring what was
    /// installed before (a shard job of another step may run nested on this thread while rayon
    /// waits, and it installs its own).
    pub fn record_during<R>(self: &Arc<Self>, shard: usize, f: impl FnOnce() -> R) -> R {
        struct Restore(Option<(Arc<Tape>, usize)>);
        impl Drop for Restore {
            fn drop(&mut self) {
                let previous = self.0.take();
                CURRENT.with(|c| *c.borrow_mut() = previous);
            }
        }
        let previous = CURRENT.with(|c| c.borrow_mut().replace((self.clone(), shard)));
        let _restore = Restore(previous);
        f()
    }

    /// Adds to `store` the gradient of each recorded weight that is one of `vars`: the product over
    /// all the shards' rows in shard order, added to any gradient the weight already has there.
    /// Recorded weights not in `vars` are dropped, as `sharded_gradients` drops their gradients.
    pub fn finish(&self, vars: &[Var], store: &mut GradStore) -> Result<()> {
        let mut entries = std::mem::take(&mut *self.entries.lock().unwrap_or_else(PoisonError::into_inner));
        entries.sort_by_key(|e| e.shard);
        for v in vars {
            let mine: Vec<&Entry> = entries.iter().filter(|e| e.weight.id() == v.as_tensor().id()).collect();
            if mine.is_empty() {
                continue;
            }
            let g = Tensor::cat(&mine.iter().map(|e| &e.g).collect::<Vec<_>>(), 1)?;
            let x = Tensor::cat(&mine.iter().map(|e| &e.x).collect::<Vec<_>>(), 0)?;
            let grad = g.matmul(&x)?.reshape(v.as_tensor().shape())?;
            let total = match store.remove(v.as_tensor()) {
                Some(other) => (other + grad)?,
                None => grad,
            };
            store.insert(v.as_tensor(), total);
        }
        Ok(())
    }
}

/// Records `grad_W += gᵀ · x` on the thread's tape if one is installed and `weight` is a variable;
/// returns whether it did (if not, the caller computes the gradient itself).
pub(super) fn defer(weight: &Tensor, g: &Tensor, x: &Tensor) -> bool {
    if !weight.is_variable() {
        return false;
    }
    CURRENT.with(|c| match &*c.borrow() {
        Some((tape, shard)) => {
            tape.entries.lock().unwrap_or_else(PoisonError::into_inner).push(Entry {
                shard: *shard,
                weight: weight.clone(),
                g: g.clone(),
                x: x.clone(),
            });
            true
        }
        None => false,
    })
}
