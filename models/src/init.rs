//! Reproducible initial weights.
//!
//! candle's CPU device cannot be seeded (`Device::set_seed` errors), so the values a `VarBuilder`
//! draws when a model is built differ on every run. [`reseed`] overwrites every variable of a
//! [`VarMap`] with values drawn from one `rand::rngs::SmallRng` seeded with `seed`, visiting the
//! variables in sorted-name order, so a run is a pure function of its seed (for a given `rand`
//! version and platform word size, as `SmallRng` documents).
//!
//! The distribution is chosen by the variable's name, following the defaults of the libraries the
//! paper's code used (PyTorch `nn.Linear`/`nn.Conv2d`, PyTorch Geometric `GATConv`):
//!
//! | name | shape | values |
//! |---|---|---|
//! | `P.lin.weight` (GAT linear, no bias) | `(out, in)` | Glorot uniform, ±sqrt(6 / (in + out)) |
//! | `P.att_src`, `P.att_dst` (GAT attention) | `(heads, out)` | Glorot uniform, ±sqrt(6 / (heads + out)) (PyG's `glorot` on `(1, heads, out)`) |
//! | `P.bias` where `P.lin.weight` exists (GAT bias) | any | zeros |
//! | `P.weight`, rank ≥ 2 (Linear, Conv) | `(out, in, ...)` | uniform ±1/sqrt(fan_in), fan_in = product of all dims but the first (PyTorch's `kaiming_uniform_(a=√5)`) |
//! | `P.bias` where `P.weight` has rank ≥ 2 | any | uniform ±1/sqrt(fan_in of `P.weight`) (PyTorch's default) |
//! | `P.weight`, rank 1 (a norm layer's scale) | `(C,)` | ones |
//! | `P.bias` where `P.weight` has rank 1 | `(C,)` | zeros |
//!
//! Any other name is a [`ModelError::NoInitRule`]: a variable silently keeping candle's unseeded
//! values would make runs irreproducible without anyone noticing.

use std::collections::HashMap;

use candle_core::{Tensor, Var};
use candle_nn::VarMap;
use rand::{rngs::SmallRng, Rng, SeedableRng};

use crate::error::ModelError;

/// How one variable is initialised (see the module table).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Rule {
    /// Uniform on `[-bound, bound)`.
    Uniform(f64),
    /// Every element equal to this.
    Constant(f32),
}

/// The variables of a `VarMap` as `(name, var)`, sorted by name.
pub fn sorted_vars(varmap: &VarMap) -> Vec<(String, Var)> {
    let data = varmap.data().lock().expect("VarMap mutex poisoned");
    let mut vars: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    vars
}

/// Picks the rule for `name` given the shapes of all variables (for the bias rules' sibling weight).
fn rule_for(name: &str, shape: &[usize], shapes: &HashMap<&str, Vec<usize>>) -> Result<Rule, ModelError> {
    let fan_in_of = |s: &[usize]| s.iter().skip(1).product::<usize>().max(1) as f64;
    let no_rule = || ModelError::NoInitRule {
        name: name.to_string(),
        shape: shape.to_vec(),
    };
    if name.ends_with(".lin.weight") && shape.len() == 2 {
        return Ok(Rule::Uniform((6.0 / (shape[0] + shape[1]) as f64).sqrt()));
    }
    if (name.ends_with(".att_src") || name.ends_with(".att_dst")) && shape.len() == 2 {
        return Ok(Rule::Uniform((6.0 / (shape[0] + shape[1]) as f64).sqrt()));
    }
    if let Some(prefix) = name.strip_suffix(".bias") {
        if shapes.contains_key(format!("{prefix}.lin.weight").as_str()) {
            return Ok(Rule::Constant(0.0));
        }
        return match shapes.get(format!("{prefix}.weight").as_str()) {
            Some(w) if w.len() >= 2 => Ok(Rule::Uniform(1.0 / fan_in_of(w).sqrt())),
            Some(w) if w.len() == 1 => Ok(Rule::Constant(0.0)),
            _ => Err(no_rule()),
        };
    }
    if name.ends_with(".weight") {
        return match shape.len() {
            0 => Err(no_rule()),
            1 => Ok(Rule::Constant(1.0)),
            _ => Ok(Rule::Uniform(1.0 / fan_in_of(shape).sqrt())),
        };
    }
    Err(no_rule())
}

/// Overwrites every variable of `varmap` with values drawn from a `SmallRng` seeded with `seed`,
/// visiting the variables in sorted-name order; the distribution of each follows the module table.
///
/// Same seed and same set of variables ⇒ bit-identical weights. All rules are checked before any
/// variable is written, so an error leaves the map untouched.
pub fn reseed(varmap: &VarMap, seed: u64) -> Result<(), ModelError> {
    let vars = sorted_vars(varmap);
    let shapes: HashMap<&str, Vec<usize>> = vars.iter().map(|(n, v)| (n.as_str(), v.dims().to_vec())).collect();
    let rules = vars
        .iter()
        .map(|(name, var)| rule_for(name, var.dims(), &shapes))
        .collect::<Result<Vec<_>, _>>()?;
    let mut rng = SmallRng::seed_from_u64(seed);
    for ((_, var), rule) in vars.iter().zip(rules) {
        let n = var.elem_count();
        let values: Vec<f32> = match rule {
            Rule::Uniform(bound) => {
                let b = bound as f32;
                (0..n).map(|_| rng.random_range(-b..b)).collect()
            }
            Rule::Constant(c) => vec![c; n],
        };
        let t = Tensor::from_vec(values, var.shape(), var.device())?.to_dtype(var.dtype())?;
        var.set(&t)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_utils::var_values;
    use candle_core::{DType, Device};
    use candle_nn::{Init, VarBuilder};

    fn map() -> VarMap {
        let vm = VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let _ = candle_nn::linear(4, 3, vb.pp("head.0")).unwrap();
        let _ = candle_nn::linear_no_bias(4, 6, vb.pp("gat0.lin")).unwrap();
        let _ = vb
            .pp("gat0")
            .get_with_hints((2, 3), "att_src", Init::Const(0.5))
            .unwrap();
        let _ = vb.pp("gat0").get_with_hints(6, "bias", Init::Const(0.5)).unwrap();
        vm
    }

    #[test]
    fn same_seed_same_weights_different_seed_different() {
        let (a, b) = (map(), map());
        reseed(&a, 7).unwrap();
        reseed(&b, 7).unwrap();
        assert_eq!(var_values(&a), var_values(&b));
        reseed(&b, 8).unwrap();
        assert_ne!(var_values(&a), var_values(&b));
    }

    #[test]
    fn rules_bounds_and_constants() {
        let vm = map();
        reseed(&vm, 1).unwrap();
        for (name, v) in var_values(&vm) {
            let max = v.iter().fold(0f32, |m, x| m.max(x.abs()));
            match name.as_str() {
                "gat0.bias" => assert!(v.iter().all(|&x| x == 0.0)),
                "gat0.lin.weight" => assert!(max <= (6f32 / 10.0).sqrt() && max > 0.1),
                "gat0.att_src" => assert!(max <= (6f32 / 5.0).sqrt() && max > 0.1),
                "head.0.weight" | "head.0.bias" => assert!(max <= 0.5 && max > 0.05, "{name}"),
                other => panic!("unexpected {other}"),
            }
        }
    }

    #[test]
    fn unknown_name_is_an_error_and_leaves_map_untouched() {
        let vm = map();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
        let _ = vb.get_with_hints(3, "mystery", Init::Const(0.25)).unwrap();
        let before = var_values(&vm);
        match reseed(&vm, 0) {
            Err(ModelError::NoInitRule { name, .. }) => assert_eq!(name, "mystery"),
            other => panic!("{other:?}"),
        }
        assert_eq!(before, var_values(&vm));
    }
}
