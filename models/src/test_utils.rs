//! Helpers the unit tests of this crate share (compiled for tests only). They panic on a candle
//! error: a test that cannot compute its comparison has failed.

use candle_core::{Device, Tensor};
use candle_nn::VarMap;

use crate::init::sorted_vars;

/// The largest absolute value of an f32 tensor of any shape (not empty).
pub(crate) fn max_abs(a: &Tensor) -> f32 {
    a.abs().unwrap().max_all().unwrap().to_scalar().unwrap()
}

/// The largest absolute difference between two f32 tensors of the same shape.
pub(crate) fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    max_abs(&a.sub(b).unwrap())
}

/// Set the variable `name` of `vm` to `values` (in its own shape); panics naming a missing one.
pub(crate) fn set_var(vm: &VarMap, name: &str, values: &[f32]) {
    let vars = sorted_vars(vm);
    let (_, var) = vars
        .iter()
        .find(|(n, _)| n == name)
        .unwrap_or_else(|| panic!("no {name}"));
    var.set(&Tensor::from_slice(values, var.shape(), &Device::Cpu).unwrap())
        .unwrap();
}

/// Every variable of `vm` by name (sorted), its values flattened.
pub(crate) fn var_values(vm: &VarMap) -> Vec<(String, Vec<f32>)> {
    sorted_vars(vm)
        .into_iter()
        .map(|(n, v)| (n, v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_abs_and_max_abs_diff_read_every_element() {
        let a = Tensor::from_slice(&[1.0f32, -4.0, 2.0, 0.5], (2, 2), &Device::Cpu).unwrap();
        let b = Tensor::from_slice(&[1.0f32, -1.0, 2.5, 0.5], (2, 2), &Device::Cpu).unwrap();
        assert_eq!(max_abs(&a), 4.0);
        assert_eq!(max_abs_diff(&a, &b), 3.0);
        assert_eq!(max_abs_diff(&a, &a), 0.0);
    }
}
