//! A dense layer (`y = act(x · Wᵀ + b)`) on the convolution op, for large layers in training paths.
//!
//! Why this file exists: candle's `Linear` computes `x.matmul(&w.t())`, so the weight gradient
//! reaches the `(out, in)` variable through the transpose's backward as a transposed view, and
//! every later op on it (the gradient accumulation's add, the optimiser's update) takes candle's
//! strided slow path over the whole matrix; for the Nature CNN's 3136 × 512 `fc` that costs
//! several milliseconds per update. Run on the convolution op as a 1×1 kernel (the op takes the
//! 2-D tensors as they are, so no reshape node adds its own gradient pass), the same layer gets its
//! weight gradient from one GEMM straight into `(out, in)` layout, and its bias and ReLU fused,
//! like [`super::conv2d_fused`]. Small layers gain nothing; keep `candle_nn::Linear` there.

use candle_core::{bail, Result, Tensor};

use super::conv::{dense_fused, fast_path, Activation};

/// `activation(x · wᵀ + bias)` for `x` (B, in), `w` (out, in), `bias` (out); returns (B, out).
///
/// Same values and gradients as `candle_nn::Linear` followed by the activation, with the weight
/// gradient produced contiguous in `(out, in)` layout (module doc).
pub fn linear_fused(x: &Tensor, w: &Tensor, bias: &Tensor, activation: Activation) -> Result<Tensor> {
    let (_, input) = x.dims2()?;
    let (out, w_in) = w.dims2()?;
    if input != w_in {
        bail!("linear_fused: input has {input} features but the weight expects {w_in}")
    }
    if bias.dims() != [out] {
        bail!("linear_fused: bias must be ({out}), got {:?}", bias.dims())
    }
    if fast_path(&[x, w, bias]) {
        return dense_fused(x, w, bias, activation);
    }
    let y = x.matmul(&w.t()?)?.broadcast_add(bias)?;
    match activation {
        Activation::Identity => Ok(y),
        Activation::Relu => y.relu(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::max_abs_diff;
    use candle_core::{Device, Var};

    fn ramp(shape: &[usize], k: f32) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|i| (i as f32 * k).sin() * 0.5).collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    #[test]
    fn matches_candle_linear_and_relu() {
        let x = Var::from_tensor(&ramp(&[5, 7], 0.37)).unwrap();
        let w = Var::from_tensor(&ramp(&[3, 7], 1.3)).unwrap();
        let b = Var::from_tensor(&ramp(&[3], 2.1)).unwrap();
        for act in [Activation::Identity, Activation::Relu] {
            let ours = linear_fused(&x, &w, &b, act).unwrap();
            let mut theirs = x.matmul(&w.t().unwrap()).unwrap().broadcast_add(&b).unwrap();
            if act == Activation::Relu {
                theirs = theirs.relu().unwrap();
            }
            let d = max_abs_diff(&ours, &theirs);
            assert!(d < 1e-5, "{act:?} forward differs by {d}");
            let probe = ramp(&[5, 3], 0.9);
            let g1 = ours.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = theirs.mul(&probe).unwrap().sum_all().unwrap().backward().unwrap();
            for v in [&x, &w, &b] {
                let (a, e) = (g1.get(v).unwrap(), g2.get(v).unwrap());
                assert!(a.is_contiguous());
                let d = max_abs_diff(a, e);
                assert!(d < 1e-5, "{act:?} gradient differs by {d}");
            }
        }
        assert!(linear_fused(&x, &ramp(&[3, 6], 1.0), &b, Activation::Identity).is_err());
        assert!(linear_fused(&x, &w, &ramp(&[4], 1.0), Activation::Identity).is_err());
        // The convolutions keep to 4-D tensors.
        assert!(crate::ops::conv2d(&x, &w, 1, 0).is_err());
    }
}
