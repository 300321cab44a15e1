//! Run-time SIMD dispatch for the hand-written loops (fused GAT kernels, Adam, gradient sums).
//!
//! Why this file exists: our crates compile for baseline x86-64, so LLVM vectorises their loops
//! with 4-wide SSE only, which perf showed in the GAT update's hot loops. [`vectorized`] runs a
//! [`Kernel`] compiled for the widest instruction set this CPU has (AVX-512, AVX2 + FMA, or the
//! baseline), chosen at run time by `pulp` (the SIMD layer under the
//! `gemm` crate candle uses), so one binary still runs on any x86-64 machine and needs no `unsafe`.
//!
//! Only code inlined into the kernel is compiled for the wider target: [`Kernel::run`] and the
//! helpers it calls are `#[inline(always)]`. (A closure does not work: LLVM compiles its body as a
//! function of its own, for the baseline, and calls it.) The results do not depend on the vector
//! width: Rust never contracts `a * b + c` into an FMA on its own, and every reduction in these
//! loops keeps an explicit, fixed accumulation order.

/// A loop to run through [`vectorized`]: a struct holding its arguments, whose `run` is
/// `#[inline(always)]`.
pub(crate) trait Kernel {
    type Output;
    fn run(self) -> Self::Output;
}

/// Adapts a [`Kernel`] to `pulp`'s entry point, which inlines it into a function compiled for the
/// detected instruction set.
struct Dispatch<K>(K);

impl<K: Kernel> pulp::WithSimd for Dispatch<K> {
    type Output = K::Output;

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) -> K::Output {
        self.0.run()
    }
}

/// Runs `kernel` compiled for the best SIMD level of this CPU (see the module doc).
pub(crate) fn vectorized<K: Kernel>(kernel: K) -> K::Output {
    pulp::Arch::new().dispatch(Dispatch(kernel))
}

/// `dst += src` element by element (over the shorter of the two).
pub(crate) struct AddInto<'a> {
    pub dst: &'a mut [f32],
    pub src: &'a [f32],
}

impl Kernel for AddInto<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        self.dst.iter_mut().zip(self.src).for_each(|(d, x)| *d += x)
    }
}
