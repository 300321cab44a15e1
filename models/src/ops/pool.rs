//! Exact 2×2 max-pooling and 2× nearest upsampling, with backward passes, for the U-Net paths.
//!
//! Why this file exists: candle 0.11's `max_pool2d` scales its gradient by 1/(k·k) and misplaces it
//! on odd sizes, and `upsample_nearest2d` has a slow, partial backward (see the crate doc). Both ops
//! here are one pass over memory forward and backward:
//!
//! - [`max_pool2x2`]: (B, C, H, W) → (B, C, H/2, W/2); H and W must be even. The gradient of each
//!   window goes to its maximum. **Ties:** the whole gradient goes to the first maximal element in
//!   row-major window order (top-left, top-right, bottom-left, bottom-right), as in PyTorch. (The
//!   `reshape(..).max(5).max(3)` formulation would instead give the full gradient to every tied
//!   element.) A NaN in a window is never selected unless it is the first element.
//! - [`upsample_nearest2x`]: (B, C, H, W) → (B, C, 2H, 2W), each pixel copied into a 2×2 block; its
//!   gradient is the 2×2 sum-pool of the output gradient.
//!
//! Both take f32 CPU tensors on the fast path and fall back to exact tensor-op formulations
//! elsewhere. Their backward ops are not themselves differentiable (no second-order gradients).

use super::{contiguous_f32, for_chunks};
use candle_core::{bail, CpuStorage, CustomOp1, CustomOp2, DType, Layout, Result, Shape, Tensor};

/// (B, C, H, W) of a rank-4 shape, or an error naming the op.
fn dims4(dims: &[usize], op: &str) -> Result<(usize, usize, usize, usize)> {
    let &[b, c, h, w] = dims else {
        bail!("{op}: expected a (B, C, H, W) tensor, got {dims:?}")
    };
    Ok((b, c, h, w))
}

/// Index (0..4, row-major) of the first maximum of a 2×2 window.
fn argmax4(v: [f32; 4]) -> usize {
    let mut best = 0;
    for i in 1..4 {
        if v[i] > v[best] {
            best = i;
        }
    }
    best
}

/// The window at output (oy, ox) of an input plane of width `w`.
fn window(plane: &[f32], w: usize, oy: usize, ox: usize) -> [f32; 4] {
    let top = 2 * oy * w + 2 * ox;
    [plane[top], plane[top + 1], plane[top + w], plane[top + w + 1]]
}

struct MaxPool2x2;

impl CustomOp1 for MaxPool2x2 {
    fn name(&self) -> &'static str {
        "orla-max-pool-2x2"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s, l, self.name())?;
        let (b, c, h, w) = dims4(l.dims(), self.name())?;
        let (ho, wo) = (h / 2, w / 2);
        let mut out = vec![0f32; b * c * ho * wo];
        for_chunks(&mut out, ho * wo, |p, o| {
            let plane = &x[p * h * w..][..h * w];
            for oy in 0..ho {
                for ox in 0..wo {
                    let v = window(plane, w, oy, ox);
                    o[oy * wo + ox] = v[argmax4(v)];
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((b, c, ho, wo))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(arg.apply_op2_no_bwd(&grad.contiguous()?, &MaxPool2x2Bwd)?))
    }
}

/// (input, output gradient) → input gradient of [`MaxPool2x2`].
struct MaxPool2x2Bwd;

impl CustomOp2 for MaxPool2x2Bwd {
    fn name(&self) -> &'static str {
        "orla-max-pool-2x2-bwd"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, self.name())?;
        let g = contiguous_f32(s2, l2, self.name())?;
        let (b, c, h, w) = dims4(l1.dims(), self.name())?;
        let (ho, wo) = (h / 2, w / 2);
        let mut dx = vec![0f32; b * c * h * w];
        for_chunks(&mut dx, h * w, |p, d| {
            let plane = &x[p * h * w..][..h * w];
            let gp = &g[p * ho * wo..][..ho * wo];
            for oy in 0..ho {
                for ox in 0..wo {
                    let i = argmax4(window(plane, w, oy, ox));
                    d[(2 * oy + i / 2) * w + 2 * ox + i % 2] = gp[oy * wo + ox];
                }
            }
        });
        Ok((CpuStorage::F32(dx), l1.shape().clone()))
    }
}

struct Upsample2x;

impl CustomOp1 for Upsample2x {
    fn name(&self) -> &'static str {
        "orla-upsample-nearest-2x"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s, l, self.name())?;
        let (b, c, h, w) = dims4(l.dims(), self.name())?;
        let mut out = vec![0f32; b * c * 4 * h * w];
        for_chunks(&mut out, 4 * h * w, |p, o| {
            let plane = &x[p * h * w..][..h * w];
            for (y, src) in plane.chunks(w).enumerate() {
                let row = &mut o[2 * y * 2 * w..][..2 * w];
                for (pair, v) in row.chunks_mut(2).zip(src) {
                    pair.fill(*v);
                }
                o.copy_within(2 * y * 2 * w..(2 * y + 1) * 2 * w, (2 * y + 1) * 2 * w);
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((b, c, 2 * h, 2 * w))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&SumPool2x2)?))
    }
}

/// 2×2 sum-pooling: the gradient of [`Upsample2x`].
struct SumPool2x2;

impl CustomOp1 for SumPool2x2 {
    fn name(&self) -> &'static str {
        "orla-sum-pool-2x2"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let g = contiguous_f32(s, l, self.name())?;
        let (b, c, h, w) = dims4(l.dims(), self.name())?;
        let (ho, wo) = (h / 2, w / 2);
        let mut out = vec![0f32; b * c * ho * wo];
        for_chunks(&mut out, ho * wo, |p, o| {
            let plane = &g[p * h * w..][..h * w];
            for oy in 0..ho {
                for ox in 0..wo {
                    o[oy * wo + ox] = window(plane, w, oy, ox).iter().sum();
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((b, c, ho, wo))))
    }
}

/// Whether `x` takes the custom-op path (f32 on the CPU).
fn fast_path(x: &Tensor) -> bool {
    x.device().is_cpu() && x.dtype() == DType::F32
}

/// 2×2 max-pooling with stride 2: (B, C, H, W) → (B, C, H/2, W/2). H and W must be even.
///
/// Gradient: exact, routed to the first maximum of each window on ties (module doc).
pub fn max_pool2x2(x: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = dims4(x.dims(), "max_pool2x2")?;
    if h % 2 != 0 || w % 2 != 0 {
        bail!("max_pool2x2: height and width must be even, got {h}x{w}")
    }
    if !fast_path(x) {
        return x.reshape((b, c, h / 2, 2, w / 2, 2))?.max(5)?.max(3);
    }
    x.contiguous()?.apply_op1(MaxPool2x2)
}

/// 2× nearest-neighbour upsampling: (B, C, H, W) → (B, C, 2H, 2W).
///
/// Gradient: exact, the 2×2 sum of the output gradient over each copied block.
pub fn upsample_nearest2x(x: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = dims4(x.dims(), "upsample_nearest2x")?;
    if !fast_path(x) {
        return x
            .reshape((b, c, h, 1, w, 1))?
            .broadcast_as((b, c, h, 2, w, 2))?
            .reshape((b, c, 2 * h, 2 * w));
    }
    x.contiguous()?.apply_op1(Upsample2x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::max_abs_diff;
    use candle_core::{Device, Var};

    /// Distinct pseudo-random values (a permutation of 0..n, scaled), so pooling has no ties.
    fn distinct(shape: &[usize], seed: usize) -> Tensor {
        let n: usize = shape.iter().product();
        let step = (7919 * (seed + 1)) % n.max(1);
        let step = if gcd(step, n) == 1 { step } else { 1 };
        let v: Vec<f32> = (0..n).map(|i| ((i * step) % n) as f32 / n as f32 - 0.5).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn gcd(a: usize, b: usize) -> usize {
        if b == 0 {
            a
        } else {
            gcd(b, a % b)
        }
    }

    #[test]
    fn max_pool_values_and_gradient_match_reshape_max() {
        // The last shape's output (36,864 elements) exceeds PAR_MIN_ELEMS: the rayon path is covered too.
        for (i, shape) in [[2, 3, 6, 4], [1, 2, 2, 2], [4, 16, 48, 48]].iter().enumerate() {
            let x = Var::from_tensor(&distinct(shape, i)).unwrap();
            let (b, c, h, w) = dims4(shape, "test").unwrap();
            let ours = max_pool2x2(&x).unwrap();
            let reference = x
                .reshape((b, c, h / 2, 2, w / 2, 2))
                .unwrap()
                .max(5)
                .unwrap()
                .max(3)
                .unwrap();
            assert_eq!(ours.dims(), &[b, c, h / 2, w / 2]);
            assert_eq!(max_abs_diff(&ours, &reference), 0.0);
            let probe = distinct(ours.dims(), i + 10);
            let g1 = ours.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = reference.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
            assert_eq!(max_abs_diff(g1.get(&x).unwrap(), g2.get(&x).unwrap()), 0.0);
        }
    }

    #[test]
    fn max_pool_ties_go_to_the_first_maximum() {
        // Window [[1, 3], [3, 0]]: both 3s tie; the top-right one (first in row-major order) wins.
        let x = Var::new(&[[[[1f32, 3.], [3., 0.]]]], &Device::Cpu).unwrap();
        let y = max_pool2x2(&x).unwrap();
        assert_eq!(y.flatten_all().unwrap().to_vec1::<f32>().unwrap(), [3.]);
        let g = y.sum_all().unwrap().backward().unwrap();
        let gx = g.get(&x).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(gx, [0., 1., 0., 0.]);
    }

    #[test]
    fn max_pool_rejects_odd_sizes() {
        assert!(max_pool2x2(&Tensor::zeros((1, 1, 3, 4), DType::F32, &Device::Cpu).unwrap()).is_err());
        assert!(max_pool2x2(&Tensor::zeros((4, 4), DType::F32, &Device::Cpu).unwrap()).is_err());
    }

    #[test]
    fn upsample_values_and_gradient_match_broadcast() {
        for (i, shape) in [[2, 3, 3, 5], [1, 1, 1, 1], [2, 8, 24, 24]].iter().enumerate() {
            let x = Var::from_tensor(&distinct(shape, i)).unwrap();
            let (b, c, h, w) = dims4(shape, "test").unwrap();
            let ours = upsample_nearest2x(&x).unwrap();
            let reference = x
                .reshape((b, c, h, 1, w, 1))
                .unwrap()
                .broadcast_as((b, c, h, 2, w, 2))
                .unwrap()
                .reshape((b, c, 2 * h, 2 * w))
                .unwrap();
            assert_eq!(max_abs_diff(&ours, &reference), 0.0);
            let probe = distinct(ours.dims(), i + 20);
            let g1 = ours.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = reference.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
            assert!(max_abs_diff(g1.get(&x).unwrap(), g2.get(&x).unwrap()) < 1e-6);
        }
        let x = Tensor::new(&[[[[1f32, 2.]]]], &Device::Cpu).unwrap();
        let y = upsample_nearest2x(&x)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(y, [1., 1., 2., 2., 1., 1., 2., 2.]);
    }
}
