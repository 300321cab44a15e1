//! # orla-python: the `orla._orla` extension behind the `orla` Python package
//!
//! The Python package (`python/orla/`) wraps these classes in Gymnasium's `Env` and `VectorEnv`;
//! this crate only moves data across the boundary, so every rule of a domain stays in `orla-envs`
//! and a frame seen from Python is the frame the Rust environment drew. Frames cross as one
//! `bytearray` (one copy, which numpy then views without another), scalars as Python numbers, and
//! every misuse (a bad spec, an action out of range, a step with no episode) as a Python exception
//! carrying `orla-envs`' own message.

use orla_envs::{Domain, EnvError, SpecError};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

mod single;
mod vector;

/// A spec the domains refuse, as Python's `ValueError` with the domain's message.
fn spec_error(e: SpecError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Misuse of an environment: a bad action is a `ValueError`, stepping with no episode a
/// `RuntimeError`.
fn env_error(e: EnvError) -> PyErr {
    match e {
        EnvError::InvalidAction { .. } => PyValueError::new_err(e.to_string()),
        EnvError::NotRunning { .. } | EnvError::NoOracle { .. } | EnvError::External { .. } => {
            PyRuntimeError::new_err(e.to_string())
        }
    }
}

/// The built-in domain instance `spec` names. The external families (`gym:`, `ocatari:`,
/// `hackatari:`) are refused: from Python, make those environments directly.
fn make_builtin(spec: &str) -> PyResult<Box<dyn orla_envs::Env>> {
    let parsed = orla_envs::EnvSpec::parse(spec).map_err(spec_error)?;
    if parsed.domain().is_external() {
        return Err(PyValueError::new_err(format!(
            "`{spec}` is an external environment, already Python: make it with gymnasium (or OCAtari) directly"
        )));
    }
    orla_envs::make(&parsed).map_err(spec_error)
}

/// An action from Python as an index: negative values are refused here, values past the action
/// set by the domain's own check.
fn action_index(action: i64) -> PyResult<usize> {
    usize::try_from(action)
        .map_err(|_| PyValueError::new_err(format!("action {action} is negative: actions are indices from 0")))
}

/// The canonical form of a spec string (the domain, then its keys sorted), or `ValueError`.
#[pyfunction]
fn canonical_spec(spec: &str) -> PyResult<String> {
    orla_envs::EnvSpec::parse(spec)
        .map(|s| s.to_string())
        .map_err(spec_error)
}

/// Every domain's static description, as a list of dicts (what `orla envs list --json` prints).
#[pyfunction]
fn domains(py: Python<'_>) -> PyResult<Vec<Bound<'_, PyDict>>> {
    Domain::ALL
        .into_iter()
        .map(|d| {
            let info = d.info();
            let dict = PyDict::new(py);
            dict.set_item("name", info.name)?;
            dict.set_item("summary", info.summary)?;
            dict.set_item("actions", info.action_names.to_vec())?;
            dict.set_item("types", info.type_names.to_vec())?;
            dict.set_item("agent_type", info.agent_type)?;
            let params: Vec<(&str, &str, &str)> = info.params.iter().map(|p| (p.key, p.default, p.doc)).collect();
            dict.set_item("params", params)?;
            dict.set_item("train", info.train_suite.to_vec())?;
            dict.set_item("test", info.test_suite.to_vec())?;
            Ok(dict)
        })
        .collect()
}

/// The extension module.
#[pymodule]
fn _orla(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<single::Env>()?;
    m.add_class::<vector::VecEnv>()?;
    m.add_function(wrap_pyfunction!(canonical_spec, m)?)?;
    m.add_function(wrap_pyfunction!(domains, m)?)?;
    Ok(())
}
