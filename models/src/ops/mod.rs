//! Fast, gradient-exact image ops that candle 0.11's CPU backend lacks or runs slowly.
//!
//! Why this module exists: the convolutional models (Nature CNN baseline, expert U-Net, detector)
//! spend their time in convolutions, whose candle CPU backward is a direct loop, and candle's
//! pooling/upsampling gradients are wrong or slow (see the crate doc). Each op here is a
//! candle custom op with its own backward, tested against candle's formulation for values and
//! gradients.
//!
//! - [`conv`]: [`conv2d`] (im2col + GEMM forward and backward), [`conv2d_fused`] (with bias and
//!   ReLU in the same op) and the [`Conv2d`] layer.
//! - [`linear`]: [`linear_fused`], a large dense layer on the same op (contiguous weight gradient).
//! - [`deferred`]: in a sharded step, the dense op's weight gradient computed once for the whole
//!   batch instead of per shard.
//! - [`pool`]: [`max_pool2x2`] and [`upsample_nearest2x`].

pub mod conv;
pub mod deferred;
pub mod linear;
pub mod pool;

pub use conv::{conv2d, conv2d_fused, Activation, Conv2d};
pub use linear::linear_fused;
pub use pool::{max_pool2x2, upsample_nearest2x};

use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, Layout, Result};
use rayon::prelude::*;

/// Output elements below which the ops' loops stay on the calling thread: forking rayon costs a
/// few microseconds, more than a pass over a small image.
const PAR_MIN_ELEMS: usize = 1 << 15;

/// Runs `f(chunk_index, chunk)` over the `len`-sized chunks of `out`, on rayon when large and
/// rayon has more than one thread here.
///
/// With one thread (a shard's pool, or `RAYON_NUM_THREADS=1`) the loop stays on the calling thread:
/// called from outside the pool, `par_chunks_mut` would hand every loop to the pool's one worker and
/// wait for it, a wake-up and a context switch per call (13% and 8% of a 1-thread Nature-CNN conv1
/// forward in perf, kernel side).
fn for_chunks(out: &mut [f32], len: usize, f: impl Fn(usize, &mut [f32]) + Sync + Send) {
    if len == 0 {
        return;
    }
    if out.len() >= PAR_MIN_ELEMS && rayon::current_num_threads() > 1 {
        out.par_chunks_mut(len).enumerate().for_each(|(p, o)| f(p, o));
    } else {
        out.chunks_mut(len).enumerate().for_each(|(p, o)| f(p, o));
    }
}

thread_local! {
    /// Scratch buffers kept per thread between calls (see [`take_scratch`]).
    static SCRATCH: std::cell::RefCell<Vec<Vec<f32>>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// A scratch buffer of at least `len` elements whose contents are unspecified (the caller writes
/// every element it reads), taken from this thread's pool; hand it back with [`return_scratch`].
///
/// Why: the convolutions' column matrices and phase copies (about 1 MiB each) are needed for one
/// call only; allocating them zero-filled at every call cost a memset each, and page faults when
/// the allocator had returned the memory. Buffers are moved out of the pool, never borrowed from
/// it, so a nested call (rayon can run another op's job on a waiting thread) just allocates.
fn take_scratch(len: usize) -> Vec<f32> {
    let mut v = SCRATCH.with(|s| s.borrow_mut().pop()).unwrap_or_default();
    if v.len() < len {
        v.resize(len, 0.0);
    }
    v
}

/// Returns a buffer from [`take_scratch`] to this thread's pool (at most four are kept).
fn return_scratch(v: Vec<f32>) {
    SCRATCH.with(|s| {
        let mut pool = s.borrow_mut();
        if pool.len() < 4 {
            pool.push(v);
        }
    });
}

/// The f32 elements of a contiguous CPU tensor argument of a custom op, or an error naming it.
fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout, op: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        bail!("{op}: only f32 is supported, got {:?}", s.dtype())
    };
    let Some((start, end)) = l.contiguous_offsets() else {
        bail!("{op}: argument must be contiguous")
    };
    Ok(&v[start..end])
}
