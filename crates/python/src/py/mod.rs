//! The PyO3 module `dualbracket._dualbracket` (built with the `extension` feature).

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use dualbracket_core::Method;

use crate::params;

mod convert;
mod depth;
mod errors;
mod progress;
mod sim;
mod stack;

/// default_params(method="dual")
/// --
///
/// Every keyword parameter of depth() with the core's default for `method` ("dual" or
/// "thesis"), read from the Rust core (DepthParams::default() / DepthParams::thesis()).
#[pyfunction]
#[pyo3(signature = (method = "dual"))]
fn default_params<'py>(py: Python<'py>, method: &str) -> PyResult<Bound<'py, PyDict>> {
    let method = params::method_from_name(method).map_err(errors::param_error)?;
    let d = PyDict::new(py);
    for (name, v) in params::defaults(method) {
        d.set_item(name, convert::to_py(py, &v)?)?;
    }
    Ok(d)
}

/// param_docs()
/// --
///
/// (name, kind, help) of every keyword parameter of depth(), in the order of the docs.
#[pyfunction]
fn param_docs(py: Python<'_>) -> PyResult<Bound<'_, PyList>> {
    let list = PyList::empty(py);
    for p in params::PARAMS {
        list.append((p.name, convert::kind_text(p.kind), p.help))?;
    }
    Ok(list)
}

/// check_params(method="dual", **params)
/// --
///
/// Raises what depth() would raise for these parameters (TypeError for an unknown keyword
/// or a wrong type, ValueError for a bad value), without running anything.
#[pyfunction]
#[pyo3(signature = (method = "dual", **params))]
fn check_params(method: &str, params: Option<&Bound<'_, PyDict>>) -> PyResult<()> {
    depth::build_params(method, params).map(|_| ())
}

#[pymodule]
fn _dualbracket(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add(
        "METHODS",
        vec![
            params::method_name(Method::Dual),
            params::method_name(Method::Thesis),
        ],
    )?;
    m.add("OUTPUT_FILES", dualbracket::outputs::ALL.to_vec())?;
    m.add(
        "DualbracketError",
        py.get_type::<errors::DualbracketError>(),
    )?;
    m.add("StackError", py.get_type::<errors::StackError>())?;
    m.add("DecodeError", py.get_type::<errors::DecodeError>())?;
    m.add_class::<depth::PyDepthResult>()?;
    m.add_class::<stack::PyStack>()?;
    m.add_function(wrap_pyfunction!(default_params, m)?)?;
    m.add_function(wrap_pyfunction!(param_docs, m)?)?;
    m.add_function(wrap_pyfunction!(check_params, m)?)?;
    m.add_function(wrap_pyfunction!(depth::depth, m)?)?;
    m.add_function(wrap_pyfunction!(depth::depth_from_arrays, m)?)?;
    m.add_function(wrap_pyfunction!(depth::depth_to_folder, m)?)?;
    m.add_function(wrap_pyfunction!(depth::evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(stack::open_stack, m)?)?;
    m.add_function(wrap_pyfunction!(sim::simulate, m)?)?;
    m.add_function(wrap_pyfunction!(sim::simulate_defaults, m)?)?;
    Ok(())
}
