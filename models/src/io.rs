//! Weights as bytes: safetensors out and in, and target-network copies.
//!
//! The learner saves checkpoints and broadcasts weights to actors as safetensors bytes; the names
//! are the `VarBuilder` paths listed in [`crate::gat_models`], so a file written here loads in
//! PyTorch with `safetensors.torch.load_file(path)` (checked by hand with torch 2.15 /
//! safetensors 0.8: every name, shape and value came back). Loading is strict: every variable of
//! the model must be present with its exact shape and dtype, and no extra tensor may be there, so
//! weights of another architecture fail loudly with the tensor's name instead of half-loading.
//!
//! `Tensor::detach()` shares storage with its variable, so a target network must live in its own
//! [`VarMap`]; [`copy_varmap`] copies the values with `Var::set`.

use std::collections::HashMap;

use candle_core::{Device, Tensor, Var};
use candle_nn::VarMap;

use crate::error::ModelError;
use crate::init::sorted_vars;

/// Serialises every variable of `varmap` to safetensors bytes (names sorted, no metadata).
pub fn to_safetensors(varmap: &VarMap) -> Result<Vec<u8>, ModelError> {
    let vars = sorted_vars(varmap);
    // Contiguous copies: `View` for `Tensor` wants contiguous data; a Var always is, but be safe.
    let tensors: Vec<(String, Tensor)> = vars
        .into_iter()
        .map(|(n, v)| Ok((n, v.as_tensor().contiguous()?)))
        .collect::<candle_core::Result<_>>()?;
    Ok(safetensors::serialize(
        tensors.iter().map(|(n, t)| (n.as_str(), t)),
        None,
    )?)
}

/// Checks that `found` holds exactly the variables of `expected`, each with its shape and dtype.
fn check_matches(expected: &[(String, Var)], found: &HashMap<String, Tensor>) -> Result<(), ModelError> {
    for (name, var) in expected {
        let t = found
            .get(name)
            .ok_or_else(|| ModelError::MissingTensor { name: name.clone() })?;
        if t.dims() != var.dims() {
            return Err(ModelError::ShapeMismatch {
                name: name.clone(),
                expected: var.dims().to_vec(),
                found: t.dims().to_vec(),
            });
        }
        if t.dtype() != var.dtype() {
            return Err(ModelError::DTypeMismatch {
                name: name.clone(),
                expected: format!("{:?}", var.dtype()),
                found: format!("{:?}", t.dtype()),
            });
        }
    }
    if found.len() != expected.len() {
        let known: std::collections::HashSet<&str> = expected.iter().map(|(n, _)| n.as_str()).collect();
        let mut extra: Vec<&String> = found.keys().filter(|k| !known.contains(k.as_str())).collect();
        extra.sort();
        if let Some(name) = extra.first() {
            return Err(ModelError::UnexpectedTensor { name: (*name).clone() });
        }
    }
    Ok(())
}

/// Loads safetensors `bytes` into the variables of `varmap` (`Var::set`).
///
/// Every variable must be present with its exact shape and dtype and the file may hold nothing
/// else; everything is checked before the first variable is written, so an error leaves `varmap`
/// unchanged.
pub fn load_safetensors(varmap: &VarMap, bytes: &[u8]) -> Result<(), ModelError> {
    let vars = sorted_vars(varmap);
    let device = vars.first().map(|(_, v)| v.device().clone()).unwrap_or(Device::Cpu);
    let found = candle_core::safetensors::load_buffer(bytes, &device)?;
    check_matches(&vars, &found)?;
    for (name, var) in &vars {
        var.set(&found[name])?;
    }
    Ok(())
}

/// Copies every variable of `from` into the variable of the same name in `to` (target networks).
///
/// Both maps must hold the same names with the same shapes and dtypes; checked before any write.
pub fn copy_varmap(from: &VarMap, to: &VarMap) -> Result<(), ModelError> {
    let src: HashMap<String, Tensor> = sorted_vars(from)
        .into_iter()
        .map(|(n, v)| (n, v.as_tensor().clone()))
        .collect();
    let dst = sorted_vars(to);
    check_matches(&dst, &src)?;
    for (name, var) in &dst {
        var.set(&src[name])?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::var_values;
    use candle_core::DType;
    use candle_nn::VarBuilder;

    fn model(out: usize) -> VarMap {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let _ = candle_nn::linear(3, out, vb.pp("a")).unwrap();
        let _ = candle_nn::linear(out, 2, vb.pp("b")).unwrap();
        crate::init::reseed(&vm, 3).unwrap();
        vm
    }

    #[test]
    fn round_trip_restores_every_value() {
        let a = model(4);
        let bytes = to_safetensors(&a).unwrap();
        let b = model(4);
        crate::init::reseed(&b, 99).unwrap();
        assert_ne!(var_values(&a), var_values(&b));
        load_safetensors(&b, &bytes).unwrap();
        assert_eq!(var_values(&a), var_values(&b));
        // Deterministic bytes: same weights, same file.
        assert_eq!(bytes, to_safetensors(&b).unwrap());
    }

    #[test]
    fn wrong_shape_names_the_tensor_and_changes_nothing() {
        let bytes = to_safetensors(&model(5)).unwrap();
        let b = model(4);
        let before = var_values(&b);
        match load_safetensors(&b, &bytes) {
            Err(ModelError::ShapeMismatch { name, expected, found }) => {
                assert_eq!(name, "a.bias");
                assert_eq!(expected, vec![4]);
                assert_eq!(found, vec![5]);
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(before, var_values(&b));
    }

    #[test]
    fn missing_extra_dtype_and_garbage_are_typed_errors() {
        let b = model(4);
        let a_only = {
            let vm = VarMap::new();
            let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
            let _ = candle_nn::linear(3, 4, vb.pp("a")).unwrap();
            to_safetensors(&vm).unwrap()
        };
        assert!(matches!(load_safetensors(&b, &a_only), Err(ModelError::MissingTensor { name }) if name == "b.bias"));

        let extra = {
            let vm = model(4);
            let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
            let _ = candle_nn::linear(2, 2, vb.pp("c")).unwrap();
            to_safetensors(&vm).unwrap()
        };
        assert!(matches!(load_safetensors(&b, &extra), Err(ModelError::UnexpectedTensor { name }) if name == "c.bias"));

        let f64_bytes = {
            let vm = VarMap::new();
            let vb = VarBuilder::from_varmap(&vm, DType::F64, &Device::Cpu);
            let _ = candle_nn::linear(3, 4, vb.pp("a")).unwrap();
            let _ = candle_nn::linear(4, 2, vb.pp("b")).unwrap();
            to_safetensors(&vm).unwrap()
        };
        assert!(
            matches!(load_safetensors(&b, &f64_bytes), Err(ModelError::DTypeMismatch { name, .. }) if name == "a.bias")
        );

        assert!(load_safetensors(&b, b"not a safetensors file").is_err());
    }

    #[test]
    fn copy_varmap_copies_values_not_storage() {
        let (a, b) = (model(4), model(4));
        crate::init::reseed(&b, 42).unwrap();
        copy_varmap(&a, &b).unwrap();
        assert_eq!(var_values(&a), var_values(&b));
        // A later change to the source must not show through the copy.
        crate::init::reseed(&a, 43).unwrap();
        assert_ne!(var_values(&a), var_values(&b));
        assert!(matches!(
            copy_varmap(&model(5), &b),
            Err(ModelError::ShapeMismatch { .. })
        ));
    }
}
