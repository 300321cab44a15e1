//! 2-D convolution as an im2col + GEMM custom op with a GEMM backward.
//!
//! Why this file exists: candle 0.11's CPU `conv2d` computes the input gradient with
//! `conv_transpose2d`, a direct loop without GEMM, so a training step of a convolutional network is
//! several times slower than its forward pass. Here both passes are matrix products. With
//! `K = Cin·kh·kw`, `L = Ho·Wo` and `W` viewed as `(Cout, K)`:
//!
//! - forward: `cols = im2col(x)` as a `(K, B·L)` matrix, `out = W · cols`, permuted to
//!   `(B, Cout, Ho, Wo)`;
//! - backward: with `G` the output gradient as `(Cout, B·L)`, `grad_W = G · colsᵀ` and
//!   `grad_x = col2im(Wᵀ · G)`; each is computed only when that argument needs a gradient (the first
//!   layer of a network skips the input gradient altogether).
//!
//! Both passes run over blocks of images whose column matrix is about 1 MiB (`COLS_BLOCK_ELEMS`), so
//! im2col writes into scratch that is still in cache when the GEMM reads it, instead of a
//! batch-sized matrix (13 MB for the first Nature-CNN layer at batch 32) that would go out to memory
//! and back. For the same reason the backward recomputes `cols` per block rather than keeping the
//! forward's: a graph holds no column matrices.
//!
//! im2col reads from a phase ("space-to-depth") copy of each zero-padded input block, in which every
//! kernel tap reads a contiguous run along an output row (see `Phases`): one pass over the input
//! instead of a strided gather per column-matrix element (`K·L` of them per image, 3.6× the input
//! for the first Nature-CNN layer); col2im is its adjoint. What the phases and the blocking save is
//! measured in `docs/performance.md`.
//!
//! [`conv2d_fused`] (used by the [`Conv2d`] layer) also folds the bias and an optional ReLU into the
//! same op: on candle's CPU backend each separate full-size op costs a pass over memory plus, in the
//! backward, a zero-filled gradient buffer, an add and (for the bias) a broadcast reduction.
//!
//! The GEMMs go through candle's own CPU matmul (the `gemm` crate on rayon, the same kernel as
//! `Tensor::matmul`) called on the storages with explicit strided layouts, so transposed and
//! column-sliced operands need no copy and this module needs no `unsafe`. The im2col/col2im loops
//! are parallelised on rayon (rows of the column matrix for im2col, `(b, c)` planes for col2im;
//! neither overlaps).
//!
//! Only `f32` on the CPU takes this path; other devices fall back to `Tensor::conv2d`.

use super::{contiguous_f32, for_chunks, return_scratch, take_scratch};
use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, CustomOp2, CustomOp3, DType, Layout, Module, Result, Shape, Tensor};
use candle_nn::{Init, VarBuilder};

/// Target size (f32 elements, 1 MiB) of one block's column matrix; see [`block_images`].
const COLS_BLOCK_ELEMS: usize = 1 << 18;

/// Sizes of one convolution, resolved from the input and weight shapes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Geometry {
    b: usize,
    cin: usize,
    h: usize,
    w: usize,
    cout: usize,
    kh: usize,
    kw: usize,
    stride: usize,
    pad: usize,
    ho: usize,
    wo: usize,
}

impl Geometry {
    /// Checks the shapes and computes the output size; errors are candle errors so they surface
    /// from `conv2d` like candle's own shape errors.
    ///
    /// A 2-D `x` (B, Cin) with a 2-D `w` (Cout, Cin) is a dense layer: a 1×1 kernel on 1×1 images.
    fn new(x: &[usize], w: &[usize], stride: usize, pad: usize) -> Result<Self> {
        if let (&[b, cin], &[cout, cin_w]) = (x, w) {
            if cin != cin_w {
                bail!("linear: input has {cin} features but the weight expects {cin_w}")
            }
            return Self::new(&[b, cin, 1, 1], &[cout, cin, 1, 1], 1, 0);
        }
        let (&[b, cin, h, wi], &[cout, cin_w, kh, kw]) = (x, w) else {
            bail!("conv2d: input must be (B, Cin, H, W) and weight (Cout, Cin, kh, kw), got {x:?} and {w:?}")
        };
        if cin != cin_w {
            bail!("conv2d: input has {cin} channels but the weight expects {cin_w}")
        }
        if stride == 0 {
            bail!("conv2d: stride must be at least 1")
        }
        let (Some(ho), Some(wo)) = (out_len(h, kh, stride, pad), out_len(wi, kw, stride, pad)) else {
            bail!("conv2d: a {kh}x{kw} kernel with padding {pad} does not fit a {h}x{wi} input")
        };
        Ok(Self {
            b,
            cin,
            h,
            w: wi,
            cout,
            kh,
            kw,
            stride,
            pad,
            ho,
            wo,
        })
    }

    /// Rows of the column matrix: one per weight tap.
    fn k(&self) -> usize {
        self.cin * self.kh * self.kw
    }

    /// Output pixels per image.
    fn l(&self) -> usize {
        self.ho * self.wo
    }

    /// A 1×1 kernel on 1×1 images without padding: a dense layer, whose column matrix is just `xᵀ`.
    fn is_dense(&self) -> bool {
        (self.kh, self.kw, self.h, self.w, self.pad) == (1, 1, 1, 1, 0)
    }

    /// Columns of the column matrix: one per output pixel of the whole batch.
    fn n(&self) -> usize {
        self.b * self.l()
    }
}

/// Output length of one spatial dimension, `None` when the kernel does not fit.
fn out_len(len: usize, k: usize, stride: usize, pad: usize) -> Option<usize> {
    (len + 2 * pad).checked_sub(k).map(|d| d / stride + 1)
}

/// Images per block of the blocked loops: enough columns for an efficient GEMM, few enough that a
/// block's column matrix (about `COLS_BLOCK_ELEMS` floats) stays in cache between im2col and GEMM.
fn block_images(g: &Geometry) -> usize {
    (COLS_BLOCK_ELEMS / (g.k() * g.l()).max(1)).clamp(1, g.b.max(1))
}

/// Per-plane size of the phase layout: the zero-padded plane split into `stride²` phases of
/// `hs × ws` pixels, where phase `(py, px)` holds the padded pixels `(i·s + py, j·s + px)`.
///
/// In this layout the pixels one kernel tap `(ky, kx)` reads along an output row are contiguous
/// (phase `(ky % s, kx % s)`, row `oy + ky / s`, columns `kx / s ..`), so im2col and col2im move
/// whole runs with `copy_from_slice` and slice adds instead of strided single elements, and padding
/// needs no bounds logic: the zeros are in the phases.
#[derive(Clone, Copy, Debug)]
struct Phases {
    hs: usize,
    ws: usize,
}

impl Phases {
    fn new(g: &Geometry) -> Self {
        Self {
            hs: (g.h + 2 * g.pad).div_ceil(g.stride),
            ws: (g.w + 2 * g.pad).div_ceil(g.stride),
        }
    }

    /// Floats per (image, channel) plane.
    fn plane(&self, g: &Geometry) -> usize {
        g.stride * g.stride * self.hs * self.ws
    }

    /// Offset, within a plane, of the run tap `(ky, kx)` reads for output row `oy`.
    fn run(&self, g: &Geometry, ky: usize, kx: usize, oy: usize) -> usize {
        let s = g.stride;
        ((ky % s) * s + kx % s) * self.hs * self.ws + (oy + ky / s) * self.ws + kx / s
    }

    /// Stride 1 without padding: the phase layout is the input itself, no conversion needed.
    fn is_identity(g: &Geometry) -> bool {
        g.stride == 1 && g.pad == 0
    }
}

/// Writes the phase layout of the `nb` images of `x` (nb, Cin, H, W) into `xs`.
///
/// Each input row is read once and dealt out to its `s` phase rows (contiguous reads; measured 2-3×
/// faster than gathering each phase row with a stride-`s` read).
fn to_phases(x: &[f32], nb: usize, g: &Geometry, ph: Phases, xs: &mut [f32]) {
    let (s, hw, pq) = (g.stride, g.h * g.w, ph.hs * ph.ws);
    // Without padding and with sizes divisible by the stride, every phase pixel is written below.
    let covered = g.pad == 0 && g.h.is_multiple_of(s) && g.w.is_multiple_of(s);
    for_chunks(&mut xs[..nb * g.cin * ph.plane(g)], ph.plane(g), |p, dst| {
        if !covered {
            dst.fill(0.0);
        }
        let src = &x[p * hw..][..hw];
        if covered && (s == 2 || s == 4) {
            // The Nature CNN's strides: a fixed-width deal that LLVM vectorises (deinterleaving
            // loads), through a one-row scratch copied out to the `s` phase rows.
            let mut dealt = [0f32; 4 * MAX_DEALT_ROW];
            if ph.ws <= MAX_DEALT_ROW {
                for (y, row) in src.chunks_exact(g.w).enumerate() {
                    let (py, i) = (y % s, y / s);
                    let dealt = &mut dealt[..s * ph.ws];
                    if s == 2 {
                        deal::<2>(row, dealt, ph.ws);
                    } else {
                        deal::<4>(row, dealt, ph.ws);
                    }
                    for (px, part) in dealt.chunks_exact(ph.ws).enumerate() {
                        dst[(py * s + px) * pq + i * ph.ws..][..ph.ws].copy_from_slice(part);
                    }
                }
                return;
            }
        }
        if s == 1 {
            // Stride 1 (the detector's padded 3×3 layers): each row lands whole, `pad` in. A
            // row copy, not the per-pixel deal below (callgrind: 120k instructions a 12×24×24
            // input at batch 1, most of a frame's phase copies).
            for (y, row) in src.chunks(g.w).enumerate() {
                dst[(y + g.pad) * ph.ws + g.pad..][..g.w].copy_from_slice(row);
            }
            return;
        }
        for (y, row) in src.chunks(g.w).enumerate() {
            let (py, i) = ((y + g.pad) % s, (y + g.pad) / s);
            for px in 0..s {
                // The pixels x with (x + pad) % s == px land in columns j = (x + pad) / s.
                let x0 = (px + s - g.pad % s) % s;
                let j0 = (x0 + g.pad) / s;
                let phase_row = &mut dst[(py * s + px) * pq + i * ph.ws..][..ph.ws];
                for (d, c) in phase_row[j0..].iter_mut().zip(row[x0.min(g.w)..].chunks(s)) {
                    *d = c[0];
                }
            }
        }
    });
}

/// Longest phase row [`deal`] handles (a 256-pixel-wide input at stride 4).
const MAX_DEALT_ROW: usize = 64;

/// Splits `row` (a multiple of `S` long) into its `S` phases: `out[px·ws + j] = row[j·S + px]`.
fn deal<const S: usize>(row: &[f32], out: &mut [f32], ws: usize) {
    let mut phases = out.chunks_exact_mut(ws);
    let mut rows: [&mut [f32]; S] = std::array::from_fn(|_| phases.next().unwrap_or_default());
    for (j, c) in row.chunks_exact(S).enumerate() {
        for (px, r) in rows.iter_mut().enumerate() {
            r[j] = c[px];
        }
    }
}

/// The adjoint of [`to_phases`]: reads each input pixel's gradient back out of the phase layout.
fn from_phases(dxs: &[f32], nb: usize, g: &Geometry, ph: Phases, dx: &mut [f32]) {
    let (s, hw) = (g.stride, g.h * g.w);
    for_chunks(&mut dx[..nb * g.cin * hw], hw, |p, plane| {
        let src = &dxs[p * ph.plane(g)..][..ph.plane(g)];
        for (y, row) in plane.chunks_mut(g.w).enumerate() {
            let (py, i) = ((y + g.pad) % s, (y + g.pad) / s);
            for px in 0..s {
                // The pixels x with (x + pad) % s == px sit in columns j = (x + pad) / s of phase (py, px).
                let x0 = (px + s - g.pad % s) % s;
                let j0 = (x0 + g.pad) / s;
                let phase_row = &src[(py * s + px) * ph.hs * ph.ws + i * ph.ws..][..ph.ws];
                for (c, v) in row[x0.min(g.w)..].chunks_mut(s).zip(&phase_row[j0..]) {
                    c[0] = *v;
                }
            }
        }
    });
}

/// `dst.copy_from_slice(src)` for im2col's short runs (7 to 20 floats in the Nature CNN), as
/// fixed-size moves of 8 and 4 floats, the last one overlapping the one before:
/// `copy_from_slice` of a run-time length calls `memmove`, whose call and size dispatch cost more
/// than the copy at these lengths (memmove plus im2col's own loop were 14% of a Nature-CNN update).
/// The phase split keeps `copy_from_slice`: compiled outside a SIMD kernel, these moves were slower
/// there than memmove (perf: `to_phases` 3.3% → 6.4%).
#[inline(always)]
fn copy_run(dst: &mut [f32], src: &[f32]) {
    let n = dst.len();
    debug_assert_eq!(n, src.len());
    match n {
        8.. => {
            for i in (0..n - 8).step_by(8) {
                dst[i..i + 8].copy_from_slice(&src[i..i + 8]);
            }
            dst[n - 8..].copy_from_slice(&src[n - 8..n]);
        }
        4..8 => {
            dst[..4].copy_from_slice(&src[..4]);
            dst[n - 4..].copy_from_slice(&src[n - 4..n]);
        }
        _ => dst.iter_mut().zip(src).for_each(|(d, s)| *d = *s),
    }
}

/// Unfolds `nb` images given in the phase layout `xs` into `cols`, the `(K, nb·L)` column matrix.
fn im2col(xs: &[f32], nb: usize, g: &Geometry, ph: Phases, cols: &mut [f32]) {
    let l = g.l();
    for_chunks(&mut cols[..g.k() * nb * l], nb * l, |r, row| {
        crate::simd::vectorized(Im2colRow { xs, g, ph, r, row })
    });
}

/// Row `r` of the column matrix (one kernel tap, all `nb` images), as a SIMD kernel so that
/// [`copy_run`]'s fixed-size moves are full-width vector moves.
struct Im2colRow<'a> {
    xs: &'a [f32],
    g: &'a Geometry,
    ph: Phases,
    r: usize,
    row: &'a mut [f32],
}

impl crate::simd::Kernel for Im2colRow<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let Self { xs, g, ph, r, row } = self;
        let (l, plane) = (g.l(), ph.plane(g));
        let (kx, ky, ci) = (r % g.kw, (r / g.kw) % g.kh, r / (g.kw * g.kh));
        for (bi, dst_img) in row.chunks_mut(l).enumerate() {
            let src = &xs[(bi * g.cin + ci) * plane..][..plane];
            for (oy, dst) in dst_img.chunks_mut(g.wo).enumerate() {
                copy_run(dst, &src[ph.run(g, ky, kx, oy)..][..g.wo]);
            }
        }
    }
}

/// The adjoint of [`im2col`]: adds a `(K, nb·L)` column matrix into `dxs`, phase layout.
fn col2im(cols: &[f32], nb: usize, g: &Geometry, ph: Phases, dxs: &mut [f32]) {
    let (n, l) = (nb * g.l(), g.l());
    for_chunks(&mut dxs[..nb * g.cin * ph.plane(g)], ph.plane(g), |p, plane| {
        let (bi, ci) = (p / g.cin, p % g.cin);
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let r = (ci * g.kh + ky) * g.kw + kx;
                let src_img = &cols[r * n + bi * l..][..l];
                for (oy, src) in src_img.chunks(g.wo).enumerate() {
                    let dst = &mut plane[ph.run(g, ky, kx, oy)..][..g.wo];
                    dst.iter_mut().zip(src).for_each(|(d, v)| *d += v);
                }
            }
        }
    });
}

/// `lhs · rhs` on CPU storages through candle's matmul (the `gemm` crate), with explicit 2-D
/// layouts so transposed and column-sliced operands need no copy. Returns the `(m, n)` product.
fn gemm(
    lhs: &CpuStorage,
    lhs_l: Layout,
    rhs: &CpuStorage,
    rhs_l: Layout,
    (m, n, k): (usize, usize, usize),
) -> Result<Vec<f32>> {
    match lhs.matmul(rhs, (1, m, n, k), &lhs_l, &rhs_l)? {
        CpuStorage::F32(v) => Ok(v),
        other => bail!("{}: matmul returned {:?}", Conv2dOp::NAME, other.dtype()),
    }
}

/// A 2-D layout of shape `(rows, cols)` with row stride `rs`, column stride `cs`, from `offset`.
fn strided(rows: usize, cols: usize, rs: usize, cs: usize, offset: usize) -> Layout {
    Layout::new(Shape::from((rows, cols)), vec![rs, cs], offset)
}

/// What a fused convolution applies after the bias.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Activation {
    /// No activation: the output is `conv(x, w) + b`.
    #[default]
    Identity,
    /// `max(0, conv(x, w) + b)`. Its gradient is 0 where the output is 0 (candle's `relu` convention).
    Relu,
}

/// The convolution itself (forward as a custom op with backward).
struct Conv2dOp {
    stride: usize,
    pad: usize,
    activation: Activation,
}

impl Conv2dOp {
    const NAME: &'static str = "orla-conv2d";

    /// Per block of images: im2col, one GEMM, then bias + activation fused into the
    /// (Cout, nb·L) -> (nb, Cout, L) permute.
    fn forward(
        &self,
        (s1, l1): (&CpuStorage, &Layout),
        (s2, l2): (&CpuStorage, &Layout),
        bias: Option<&[f32]>,
    ) -> Result<(CpuStorage, Shape)> {
        let g = Geometry::new(l1.dims(), l2.dims(), self.stride, self.pad)?;
        let x = contiguous_f32(s1, l1, Self::NAME)?;
        contiguous_f32(s2, l2, Self::NAME)?;
        if bias.is_some_and(|b| b.len() != g.cout) {
            bail!("{}: bias must have {} elements", Self::NAME, g.cout)
        }
        let (k, l, chw) = (g.k(), g.l(), g.cin * g.h * g.w);
        if g.is_dense() {
            // W (Cout, K) · xᵀ (K, B), then transposed to the (B, Cout) output with the bias and
            // activation: no im2col. Not x · Wᵀ, which is the same product: the `gemm` crate
            // computes a row-major product as its transpose, and for x · Wᵀ that makes it pack all
            // of W at every call (the Nature CNN's fc, 1.6M weights for 16 rows: 1.64 ms against
            // 0.53 ms on one thread, measured with both orientations back to back).
            let w_l = Layout::contiguous_with_offset((g.cout, k), l2.start_offset());
            let x_t = strided(k, g.b, 1, k, l1.start_offset());
            let prod = gemm(s2, w_l, s1, x_t, (g.cout, g.b, k))?;
            let mut out = Vec::with_capacity(g.b * g.cout);
            for bi in 0..g.b {
                out.extend((0..g.cout).map(|co| {
                    let y = prod[co * g.b + bi] + bias.map_or(0.0, |b| b[co]);
                    match self.activation {
                        Activation::Identity => y,
                        Activation::Relu => y.max(0.0),
                    }
                }));
            }
            let shape = if l1.dims().len() == 2 {
                Shape::from((g.b, g.cout))
            } else {
                Shape::from((g.b, g.cout, 1, 1))
            };
            return Ok((CpuStorage::F32(out), shape));
        }
        let (bb, ph) = (block_images(&g), Phases::new(&g));
        // Written in order, block after block, (image, channel) rows within one: no zero-fill.
        let mut out = Vec::with_capacity(g.b * g.cout * l);
        let mut cols = CpuStorage::F32(take_scratch(k * bb * l));
        let mut xs = take_scratch(if Phases::is_identity(&g) {
            0
        } else {
            bb * g.cin * ph.plane(&g)
        });
        for b0 in (0..g.b).step_by(bb) {
            let nb = bb.min(g.b - b0);
            let CpuStorage::F32(buf) = &mut cols else {
                unreachable!("built as f32")
            };
            let x_blk = &x[b0 * chw..(b0 + nb) * chw];
            if Phases::is_identity(&g) {
                im2col(x_blk, nb, &g, ph, buf);
            } else {
                to_phases(x_blk, nb, &g, ph, &mut xs);
                im2col(&xs, nb, &g, ph, buf);
            }
            // (Cout, K) · (K, nb·L) -> (Cout, nb·L)
            let w_l = Layout::contiguous_with_offset((g.cout, k), l2.start_offset());
            let prod = gemm(s2, w_l, &cols, strided(k, nb * l, nb * l, 1, 0), (g.cout, nb * l, k))?;
            for i in 0..nb * g.cout {
                let (bi, co) = (i / g.cout, i % g.cout);
                let src = &prod[co * nb * l + bi * l..][..l];
                let b = bias.map_or(0.0, |b| b[co]);
                match self.activation {
                    Activation::Identity => out.extend(src.iter().map(|s| s + b)),
                    Activation::Relu => out.extend(src.iter().map(|s| (s + b).max(0.0))),
                }
            }
        }
        return_scratch(xs);
        if let CpuStorage::F32(cols) = cols {
            return_scratch(cols);
        }
        Ok((CpuStorage::F32(out), Shape::from((g.b, g.cout, g.ho, g.wo))))
    }

    /// Gradients of x, w and (when `with_bias`) b, each only if that argument tracks a gradient.
    fn backward(
        &self,
        x: &Tensor,
        w: &Tensor,
        with_bias: bool,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<[Option<Tensor>; 3]> {
        let g = Geometry::new(x.dims(), w.dims(), self.stride, self.pad)?;
        // (B, Cout, L) -> (Cout, B·L), with the activation's mask.
        let gt = grad
            .contiguous()?
            .apply_op2_no_bwd(&res.contiguous()?, &GradPrep(g, self.activation))?;
        let grad_b = if with_bias { Some(gt.sum(1)?) } else { None };
        let (need_x, need_w) = (x.track_op(), w.track_op());
        if !need_x && !need_w {
            return Ok([None, None, grad_b]);
        }
        let (x, w) = (x.contiguous()?, w.contiguous()?);
        let run = |need_x, need_w| x.apply_op3_no_bwd(&w, &gt, &Conv2dBwd { g, need_x, need_w });
        if g.is_dense() {
            // One op per gradient: each returns its GEMM's output as it is. In one buffer, the
            // fc's 1.6M-element weight gradient was copied once more. Inside a sharded step the
            // weight gradient is left to the step's tape (see `deferred`).
            let need_w = need_w && !super::deferred::defer(&w, &gt, &x.reshape((g.b, g.k()))?);
            let grad_w = need_w.then(|| run(false, true)?.reshape(w.shape())).transpose()?;
            let grad_x = need_x.then(|| run(true, false)?.reshape(x.shape())).transpose()?;
            return Ok([grad_x, grad_w, grad_b]);
        }
        let flat = run(need_x, need_w)?;
        let nw = if need_w { w.elem_count() } else { 0 };
        let grad_w = if need_w {
            Some(flat.narrow(0, 0, nw)?.reshape(w.shape())?)
        } else {
            None
        };
        let grad_x = if need_x {
            Some(flat.narrow(0, nw, x.elem_count())?.reshape(x.shape())?)
        } else {
            None
        };
        Ok([grad_x, grad_w, grad_b])
    }
}

impl CustomOp2 for Conv2dOp {
    fn name(&self) -> &'static str {
        Self::NAME
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        self.forward((s1, l1), (s2, l2), None)
    }

    fn bwd(&self, x: &Tensor, w: &Tensor, res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let [gx, gw, _] = self.backward(x, w, false, res, grad)?;
        Ok((gx, gw))
    }
}

impl CustomOp3 for Conv2dOp {
    fn name(&self) -> &'static str {
        Self::NAME
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let bias = contiguous_f32(s3, l3, Self::NAME)?;
        self.forward((s1, l1), (s2, l2), Some(bias))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let [gx, gw, gb] = self.backward(x, w, b.track_op(), res, grad)?;
        Ok((gx, gw, gb))
    }
}

/// (output gradient, output) → the output gradient as a `(Cout, B·L)` matrix, zeroed where a
/// ReLU output is 0.
struct GradPrep(Geometry, Activation);

impl CustomOp2 for GradPrep {
    fn name(&self) -> &'static str {
        "orla-conv2d-grad-prep"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let grad = contiguous_f32(s1, l1, self.name())?;
        let res = contiguous_f32(s2, l2, self.name())?;
        let g = &self.0;
        let (l, n) = (g.l(), g.n());
        // Written in order, channel after channel, each image's run within one: no zero-fill.
        let mut gt = Vec::with_capacity(g.cout * n);
        for co in 0..g.cout {
            for bi in 0..g.b {
                let i = bi * g.cout + co;
                let (src, r) = (&grad[i * l..][..l], &res[i * l..][..l]);
                match self.1 {
                    Activation::Identity => gt.extend_from_slice(src),
                    Activation::Relu => gt.extend(src.iter().zip(r).map(|(s, r)| if *r > 0.0 { *s } else { 0.0 })),
                }
            }
        }
        Ok((CpuStorage::F32(gt), Shape::from((g.cout, n))))
    }
}

/// (x, w, G as `(Cout, B·L)`) → `[grad_w (Cout·K) | grad_x (B·Cin·H·W)]` flattened, each part
/// present only when asked for. Blocked over images like the forward pass: per block, im2col is
/// recomputed (cheaper than keeping a batch-sized column matrix, which falls out of cache) for
/// `grad_w += G_blk · cols_blkᵀ`, and `grad_x_blk = col2im(Wᵀ · G_blk)`.
struct Conv2dBwd {
    g: Geometry,
    need_x: bool,
    need_w: bool,
}

impl CustomOp3 for Conv2dBwd {
    fn name(&self) -> &'static str {
        "orla-conv2d-bwd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let g = &self.g;
        let x = contiguous_f32(s1, l1, self.name())?;
        contiguous_f32(s2, l2, self.name())?;
        contiguous_f32(s3, l3, self.name())?;
        let (k, l, n, chw) = (g.k(), g.l(), g.n(), g.cin * g.h * g.w);
        let nw = if self.need_w { g.cout * k } else { 0 };
        let nx = if self.need_x { g.b * chw } else { 0 };
        if g.is_dense() {
            // x is (B, K) and G is (Cout, B): grad_W = G · x, grad_x = Gᵀ · W, no im2col/col2im.
            // `backward` asks for one of the two per call, so the GEMM's output is the result.
            let out = match (self.need_w, self.need_x) {
                (true, false) => {
                    let g_l = Layout::contiguous_with_offset((g.cout, n), l3.start_offset());
                    let x_l = Layout::contiguous_with_offset((g.b, k), l1.start_offset());
                    gemm(s3, g_l, s1, x_l, (g.cout, k, g.b))?
                }
                (false, true) => {
                    let g_t = strided(g.b, g.cout, 1, n, l3.start_offset());
                    let w_l = Layout::contiguous_with_offset((g.cout, k), l2.start_offset());
                    gemm(s3, g_t, s2, w_l, (g.b, k, g.cout))?
                }
                _ => bail!("{}: a dense layer's gradients are computed one per call", self.name()),
            };
            let len = out.len();
            return Ok((CpuStorage::F32(out), Shape::from(len)));
        }
        let mut out = vec![0f32; nw + nx];
        let (gw, gx) = out.split_at_mut(nw);
        // grad_Wᵀ (K, Cout), summed over the blocks.
        let mut grad_w_t: Option<Vec<f32>> = None;
        let (bb, ph) = (block_images(g), Phases::new(g));
        let identity = Phases::is_identity(g);
        let mut cols = CpuStorage::F32(take_scratch(if self.need_w { k * bb * l } else { 0 }));
        // Phase-layout scratch, for x (im2col) and then for the input gradient (col2im).
        let mut xs = take_scratch(if identity { 0 } else { bb * g.cin * ph.plane(g) });
        for b0 in (0..g.b).step_by(bb) {
            let nb = bb.min(g.b - b0);
            // G_blk: columns b0·L .. (b0+nb)·L of G, row stride N.
            let g_blk = strided(g.cout, nb * l, n, 1, l3.start_offset() + b0 * l);
            if self.need_w {
                let CpuStorage::F32(buf) = &mut cols else {
                    unreachable!("built as f32")
                };
                let x_blk = &x[b0 * chw..(b0 + nb) * chw];
                if identity {
                    im2col(x_blk, nb, g, ph, buf);
                } else {
                    to_phases(x_blk, nb, g, ph, &mut xs);
                    im2col(&xs, nb, g, ph, buf);
                }
                // (K, nb·L) · (nb·L, Cout): G_blk read transposed. The transpose of grad_W's
                // block, summed as such and transposed once at the end: as (Cout, nb·L) ·
                // (nb·L, K) the `gemm` crate packs the whole column matrix (conv1 of the Nature CNN:
                // 144 µs against 97 µs per block on one thread, measured back to back).
                let g_blk_t = strided(nb * l, g.cout, 1, n, l3.start_offset() + b0 * l);
                let part = gemm(&cols, Layout::contiguous((k, nb * l)), s3, g_blk_t, (k, g.cout, nb * l))?;
                match &mut grad_w_t {
                    None => grad_w_t = Some(part),
                    Some(sum) => add_into(sum, &part),
                }
            }
            if self.need_x {
                // (K, Cout) · (Cout, nb·L): W read transposed.
                let w_t = strided(k, g.cout, 1, k, l2.start_offset());
                let gcols = gemm(s2, w_t, s3, g_blk, (k, nb * l, g.cout))?;
                let gx_blk = &mut gx[b0 * chw..(b0 + nb) * chw];
                if identity {
                    col2im(&gcols, nb, g, ph, gx_blk);
                } else {
                    xs[..nb * g.cin * ph.plane(g)].fill(0.0);
                    col2im(&gcols, nb, g, ph, &mut xs);
                    from_phases(&xs, nb, g, ph, gx_blk);
                }
            }
        }
        return_scratch(xs);
        if let CpuStorage::F32(cols) = cols {
            return_scratch(cols);
        }
        if let Some(sum) = grad_w_t {
            for (kk, row) in sum.chunks_exact(g.cout).enumerate() {
                row.iter().enumerate().for_each(|(co, v)| gw[co * k + kk] = *v);
            }
        }
        let len = out.len();
        Ok((CpuStorage::F32(out), Shape::from(len)))
    }
}

/// `dst += src`, element by element, vectorised (see [`crate::simd`]).
fn add_into(dst: &mut [f32], src: &[f32]) {
    crate::simd::vectorized(crate::simd::AddInto { dst, src })
}

/// The public convolutions take 4-D tensors only (a 2-D pair is [`dense_fused`]'s).
fn check_rank4(x: &Tensor, w: &Tensor) -> Result<()> {
    if x.rank() != 4 || w.rank() != 4 {
        bail!(
            "conv2d: input must be (B, Cin, H, W) and weight (Cout, Cin, kh, kw), got {:?} and {:?}",
            x.dims(),
            w.dims()
        )
    }
    Ok(())
}

/// `activation(x · wᵀ + bias)` for `x` (B, in), `w` (out, in) and `bias` (out) on the convolution
/// op as a 1×1 kernel, with no reshape: a reshaped variable is one more node in candle's backprop,
/// whose gradient is zero-filled and added to once more (1.6M elements for the Nature CNN's fc).
/// For f32 CPU tensors only; [`super::linear_fused`] checks the shapes and falls back elsewhere.
pub(super) fn dense_fused(x: &Tensor, w: &Tensor, bias: &Tensor, activation: Activation) -> Result<Tensor> {
    let op = Conv2dOp {
        stride: 1,
        pad: 0,
        activation,
    };
    x.contiguous()?.apply_op3(&w.contiguous()?, &bias.contiguous()?, op)
}

/// Whether the custom-op path applies: f32 tensors on the CPU.
pub(super) fn fast_path(ts: &[&Tensor]) -> bool {
    ts.iter().all(|t| t.device().is_cpu() && t.dtype() == DType::F32)
}

/// 2-D convolution of `x` (B, Cin, H, W) with `w` (Cout, Cin, kh, kw), equal stride and zero
/// padding on both axes, dilation 1, no groups; returns (B, Cout, Ho, Wo) with
/// `Ho = (H + 2·padding − kh) / stride + 1`.
///
/// Same values as `x.conv2d(w, padding, stride, 1, 1)`, with a GEMM backward (module doc). f32 CPU
/// tensors take the fast path; anything else is handed to candle's `conv2d`.
pub fn conv2d(x: &Tensor, w: &Tensor, stride: usize, padding: usize) -> Result<Tensor> {
    check_rank4(x, w)?;
    if !fast_path(&[x, w]) {
        return x.conv2d(w, padding, stride, 1, 1);
    }
    // Validate before dispatch, so shape errors name this op rather than a storage layout.
    Geometry::new(x.dims(), w.dims(), stride, padding)?;
    let op = Conv2dOp {
        stride,
        pad: padding,
        activation: Activation::Identity,
    };
    x.contiguous()?.apply_op2(&w.contiguous()?, op)
}

/// [`conv2d`] plus a per-channel `bias` (Cout) and an [`Activation`], fused into one op.
///
/// Equal to `activation(conv2d(x, w) + bias.reshape((1, Cout, 1, 1)))`, but the bias and the
/// activation cost no extra pass over the output, and the backward needs no broadcast reduction
/// nor separate ReLU mask: on candle's CPU backend each of those is a full-size op plus a
/// zero-fill and an add in the gradient accumulation.
pub fn conv2d_fused(
    x: &Tensor,
    w: &Tensor,
    bias: &Tensor,
    stride: usize,
    padding: usize,
    activation: Activation,
) -> Result<Tensor> {
    check_rank4(x, w)?;
    let g = Geometry::new(x.dims(), w.dims(), stride, padding)?;
    if bias.dims() != [g.cout] {
        bail!("conv2d_fused: bias must be ({}), got {:?}", g.cout, bias.dims())
    }
    if !fast_path(&[x, w, bias]) {
        let y = x
            .conv2d(w, padding, stride, 1, 1)?
            .broadcast_add(&bias.reshape((1, g.cout, 1, 1))?)?;
        return match activation {
            Activation::Identity => Ok(y),
            Activation::Relu => y.relu(),
        };
    }
    let op = Conv2dOp {
        stride,
        pad: padding,
        activation,
    };
    x.contiguous()?.apply_op3(&w.contiguous()?, &bias.contiguous()?, op)
}

/// A square-kernel convolution layer with bias and an optional fused activation, on
/// [`conv2d_fused`].
///
/// Variables under the builder's prefix: `weight` (Cout, Cin, k, k) and `bias` (Cout). Both are
/// initialised like PyTorch's `nn.Conv2d`: uniform in ±1/√(Cin·k·k).
#[derive(Clone, Debug)]
pub struct Conv2d {
    weight: Tensor,
    bias: Tensor,
    stride: usize,
    padding: usize,
    activation: Activation,
}

impl Conv2d {
    /// Creates (or loads, depending on the builder's backend) a `cin → cout` convolution with a
    /// `k × k` kernel and no activation.
    pub fn new(cin: usize, cout: usize, k: usize, stride: usize, padding: usize, vb: VarBuilder) -> Result<Self> {
        if cin == 0 || cout == 0 || k == 0 || stride == 0 {
            bail!("Conv2d: channels, kernel and stride must be at least 1 (cin {cin}, cout {cout}, k {k}, stride {stride})")
        }
        let bound = 1.0 / ((cin * k * k) as f64).sqrt();
        let init = Init::Uniform { lo: -bound, up: bound };
        let weight = vb.get_with_hints((cout, cin, k, k), "weight", init)?;
        let bias = vb.get_with_hints(cout, "bias", init)?;
        Ok(Self {
            weight,
            bias,
            stride,
            padding,
            activation: Activation::Identity,
        })
    }

    /// The same layer with `activation` fused into its forward pass.
    pub fn with_activation(mut self, activation: Activation) -> Self {
        self.activation = activation;
        self
    }

    /// The kernel, (Cout, Cin, k, k).
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias, (Cout).
    pub fn bias(&self) -> &Tensor {
        &self.bias
    }
}

impl Module for Conv2d {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        conv2d_fused(x, &self.weight, &self.bias, self.stride, self.padding, self.activation)
        // (B, Cout, Ho, Wo)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::{max_abs, max_abs_diff};
    use candle_core::{Device, Var};

    /// A deterministic pseudo-random tensor (the CPU device cannot be seeded).
    fn rand_tensor(shape: &[usize], seed: u64) -> Tensor {
        let n: usize = shape.iter().product();
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let v: Vec<f32> = (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
            })
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    /// (x shape, w shape, stride, padding): the Nature-CNN layers (shrunk) and a padded 3x3.
    const CASES: &[([usize; 4], [usize; 4], usize, usize)] = &[
        ([2, 4, 36, 36], [8, 4, 8, 8], 4, 0),
        ([2, 8, 10, 10], [16, 8, 4, 4], 2, 0),
        ([3, 5, 9, 7], [6, 5, 3, 3], 1, 1),
        ([2, 3, 11, 9], [4, 3, 3, 3], 2, 1),
        ([1, 2, 5, 5], [3, 2, 1, 1], 1, 0),
        // 1×1 kernel on 1×1 images: the dense-layer path (no im2col).
        ([4, 6, 1, 1], [3, 6, 1, 1], 1, 0),
        // K·L = 72·1225: two images per block, so blocks of 2, 2, 2 and a remainder of 1.
        ([7, 8, 35, 35], [4, 8, 3, 3], 1, 1),
        // The Nature CNN's layers on the 48×48 frames of our domains, batch 1 (acting) and 3.
        ([1, 12, 48, 48], [32, 12, 8, 8], 4, 0),
        ([3, 32, 11, 11], [64, 32, 4, 4], 2, 0),
        ([1, 64, 4, 4], [64, 64, 3, 3], 1, 0),
    ];

    /// Shapes whose backward candle 0.11 itself gets wrong (it errors on a shape mismatch: it
    /// seems to derive one output padding for both axes), checked against [`naive_grads`]:
    /// padding wider than the stride, and strides that divide neither the size nor the kernel.
    const EXTRA_CASES: &[([usize; 4], [usize; 4], usize, usize)] = &[
        ([2, 3, 10, 9], [4, 3, 5, 5], 2, 2),
        ([1, 2, 13, 11], [3, 2, 4, 4], 3, 1),
    ];

    /// Direct-loop reference: (output, grad_x, grad_w) of `sum(conv2d(x, w) * probe)`.
    fn naive_grads(x: &Tensor, w: &Tensor, stride: usize, pad: usize, probe: &Tensor) -> [Vec<f32>; 3] {
        let (b, cin, h, wi) = x.dims4().unwrap();
        let (cout, _, kh, kw) = w.dims4().unwrap();
        let (_, _, ho, wo) = probe.dims4().unwrap();
        let xv = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let wv = w.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let pv = probe.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let (mut out, mut gx, mut gw) = (vec![0f32; pv.len()], vec![0f32; xv.len()], vec![0f32; wv.len()]);
        for (bi, co, oy, ox) in
            (0..b * cout * ho * wo).map(|i| (i / (cout * ho * wo), i / (ho * wo) % cout, i / wo % ho, i % wo))
        {
            let o = ((bi * cout + co) * ho + oy) * wo + ox;
            for (ci, ky, kx) in (0..cin * kh * kw).map(|t| (t / (kh * kw), t / kw % kh, t % kw)) {
                let (iy, ix) = (
                    (oy * stride + ky) as isize - pad as isize,
                    (ox * stride + kx) as isize - pad as isize,
                );
                if iy < 0 || ix < 0 || iy as usize >= h || ix as usize >= wi {
                    continue;
                }
                let xi = ((bi * cin + ci) * h + iy as usize) * wi + ix as usize;
                let wj = ((co * cin + ci) * kh + ky) * kw + kx;
                out[o] += xv[xi] * wv[wj];
                gx[xi] += pv[o] * wv[wj];
                gw[wj] += pv[o] * xv[xi];
            }
        }
        [out, gx, gw]
    }

    #[test]
    fn values_and_gradients_match_a_naive_reference() {
        for (i, &(xs, ws, stride, pad)) in CASES.iter().chain(EXTRA_CASES).enumerate() {
            let x = Var::from_tensor(&rand_tensor(&xs, 5 + i as u64)).unwrap();
            let w = Var::from_tensor(&rand_tensor(&ws, 50 + i as u64)).unwrap();
            let ours = conv2d(&x, &w, stride, pad).unwrap();
            let probe = rand_tensor(ours.dims(), 500 + i as u64);
            let grads = ours.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
            let [out, gx, gw] = naive_grads(&x, &w, stride, pad, &probe);
            let dev = &Device::Cpu;
            for (name, a, e) in [
                (
                    "output",
                    ours.clone(),
                    Tensor::from_vec(out, ours.shape(), dev).unwrap(),
                ),
                (
                    "input",
                    grads.get(&x).unwrap().clone(),
                    Tensor::from_vec(gx, x.shape(), dev).unwrap(),
                ),
                (
                    "weight",
                    grads.get(&w).unwrap().clone(),
                    Tensor::from_vec(gw, w.shape(), dev).unwrap(),
                ),
            ] {
                let rel = max_abs_diff(&a, &e) / max_abs(&e).max(1e-6);
                assert!(rel < 1e-4, "case {i} {name}: relative diff {rel}");
            }
        }
    }

    #[test]
    fn forward_matches_candle_conv2d() {
        for (i, &(xs, ws, stride, pad)) in CASES.iter().chain(EXTRA_CASES).enumerate() {
            let x = rand_tensor(&xs, 1 + i as u64);
            let w = rand_tensor(&ws, 100 + i as u64);
            let ours = conv2d(&x, &w, stride, pad).unwrap();
            let theirs = x.conv2d(&w, pad, stride, 1, 1).unwrap();
            assert_eq!(ours.dims(), theirs.dims(), "case {i}");
            let d = max_abs_diff(&ours, &theirs);
            assert!(d < 1e-4, "case {i}: max abs diff {d}");
        }
    }

    #[test]
    fn gradients_match_candle_conv2d() {
        for (i, &(xs, ws, stride, pad)) in CASES.iter().enumerate() {
            let x = Var::from_tensor(&rand_tensor(&xs, 7 + i as u64)).unwrap();
            let w = Var::from_tensor(&rand_tensor(&ws, 70 + i as u64)).unwrap();
            let ours = conv2d(&x, &w, stride, pad).unwrap();
            // A non-uniform upstream gradient, so a transposed or shifted gradient cannot pass.
            let probe = rand_tensor(ours.dims(), 700 + i as u64);
            let g_ours = ours.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
            let theirs = x.conv2d(&w, pad, stride, 1, 1).unwrap();
            let g_theirs = theirs.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
            for (name, v) in [("input", &x), ("weight", &w)] {
                let a = g_ours.get(v).unwrap();
                let b = g_theirs.get(v).unwrap();
                let rel = max_abs_diff(a, b) / max_abs(b).max(1e-6);
                assert!(rel < 1e-3, "case {i} {name}: relative diff {rel}");
            }
        }
    }

    #[test]
    fn fused_bias_and_relu_match_candle_ops() {
        for (i, &(xs, ws, stride, pad)) in CASES.iter().enumerate() {
            for act in [Activation::Identity, Activation::Relu] {
                let x = Var::from_tensor(&rand_tensor(&xs, 11 + i as u64)).unwrap();
                let w = Var::from_tensor(&rand_tensor(&ws, 110 + i as u64)).unwrap();
                let b = Var::from_tensor(&rand_tensor(&[ws[0]], 1100 + i as u64)).unwrap();
                let ours = conv2d_fused(&x, &w, &b, stride, pad, act).unwrap();
                let mut theirs = x
                    .conv2d(&w, pad, stride, 1, 1)
                    .unwrap()
                    .broadcast_add(&b.reshape((1, ws[0], 1, 1)).unwrap())
                    .unwrap();
                if act == Activation::Relu {
                    theirs = theirs.relu().unwrap();
                }
                assert!(max_abs_diff(&ours, &theirs) < 1e-4, "case {i} {act:?}");
                let probe = rand_tensor(ours.dims(), 7000 + i as u64);
                let g_ours = ours.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
                let g_theirs = theirs.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
                for (name, v) in [("input", &x), ("weight", &w), ("bias", &b)] {
                    let (a, e) = (g_ours.get(v).unwrap(), g_theirs.get(v).unwrap());
                    let rel = max_abs_diff(a, e) / max_abs(e).max(1e-6);
                    assert!(rel < 1e-3, "case {i} {act:?} {name}: relative diff {rel}");
                }
            }
        }
    }

    #[test]
    fn copy_run_copies_every_length() {
        let src: Vec<f32> = (0..40).map(|i| i as f32).collect();
        for n in 0..=33 {
            let mut dst = vec![-1f32; n + 2];
            copy_run(&mut dst[1..n + 1], &src[3..3 + n]);
            assert_eq!(&dst[1..n + 1], &src[3..3 + n], "length {n}");
            assert_eq!((dst[0], dst[n + 1]), (-1.0, -1.0), "length {n} wrote outside its run");
        }
    }

    #[test]
    fn blocks_cover_the_batch() {
        let g = Geometry::new(&[7, 8, 35, 35], &[4, 8, 3, 3], 1, 1).unwrap();
        assert_eq!(block_images(&g), 2);
        let g = Geometry::new(&[32, 4, 84, 84], &[32, 4, 8, 8], 4, 0).unwrap();
        assert_eq!(block_images(&g), 2); // 256 x 400 columns per image
        let g = Geometry::new(&[3, 1, 4, 4], &[1, 1, 1, 1], 1, 0).unwrap();
        assert_eq!(block_images(&g), 3); // never more than the batch
    }

    #[test]
    fn untracked_input_gets_no_gradient_and_backward_repeats() {
        let x = rand_tensor(&[2, 3, 8, 8], 3); // plain tensor: no input gradient wanted
        let w = Var::from_tensor(&rand_tensor(&[4, 3, 3, 3], 4)).unwrap();
        let loss = conv2d(&x, &w, 1, 1).unwrap().sqr().unwrap().sum_all().unwrap();
        let first = loss.backward().unwrap();
        let second = loss.backward().unwrap();
        assert!(first.get(&x).is_none());
        let d = max_abs_diff(first.get(&w).unwrap(), second.get(&w).unwrap());
        assert!(d < 1e-5, "second backward differs by {d}");
    }

    #[test]
    fn layer_adds_bias_and_rejects_bad_shapes() {
        let vm = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let conv = Conv2d::new(3, 5, 3, 2, 1, vb.pp("c")).unwrap();
        let x = rand_tensor(&[2, 3, 9, 9], 9);
        let y = conv.forward(&x).unwrap();
        assert_eq!(y.dims(), &[2, 5, 5, 5]);
        let reference = x
            .conv2d(conv.weight(), 1, 2, 1, 1)
            .unwrap()
            .broadcast_add(&conv.bias().reshape((1, 5, 1, 1)).unwrap())
            .unwrap();
        assert!(max_abs_diff(&y, &reference) < 1e-4);
        let y = conv.clone().with_activation(Activation::Relu).forward(&x).unwrap();
        assert!(max_abs_diff(&y, &reference.relu().unwrap()) < 1e-4);
        assert!(conv2d_fused(
            &x,
            conv.weight(),
            &Tensor::zeros(4, DType::F32, &Device::Cpu).unwrap(),
            1,
            0,
            Activation::Relu
        )
        .is_err());
        let mut names: Vec<String> = vm.data().lock().unwrap().keys().cloned().collect();
        names.sort();
        assert_eq!(names, ["c.bias", "c.weight"]);
        // Kernel larger than the padded input, channel mismatch, zero stride.
        assert!(conv2d(&rand_tensor(&[1, 3, 2, 2], 1), conv.weight(), 1, 0).is_err());
        assert!(conv2d(&rand_tensor(&[1, 4, 9, 9], 1), conv.weight(), 1, 0).is_err());
        assert!(conv2d(&x, conv.weight(), 0, 0).is_err());
    }
}
