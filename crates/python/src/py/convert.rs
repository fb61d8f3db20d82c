//! Python values ↔ the plain-Rust [`Value`]s of the parameter table, and the pipeline's maps
//! as numpy arrays.

use numpy::{PyArray1, PyArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyList, PyString, PyTuple};

use dualbracket_core::{Plane, RgbImage};

use crate::params::{self, Kind, ParamError, Value};

fn type_error(name: &str, what: &str, got: &Bound<'_, PyAny>) -> ParamError {
    let ty = got
        .get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into());
    ParamError::Type {
        name: name.to_string(),
        message: format!("expected {what}, got {ty}"),
    }
}

/// An integer (Python int or numpy integer; not a bool, not a float).
fn int_of(name: &str, v: &Bound<'_, PyAny>) -> Result<Value, ParamError> {
    if v.is_instance_of::<PyBool>() || v.is_instance_of::<PyFloat>() {
        return Err(type_error(name, "an integer", v));
    }
    v.extract::<i64>()
        .map(Value::Int)
        .map_err(|_| type_error(name, "an integer", v))
}

/// A real number (int, float or numpy scalar; not a bool).
fn float_of(name: &str, v: &Bound<'_, PyAny>) -> Result<Value, ParamError> {
    if v.is_instance_of::<PyBool>() {
        return Err(type_error(name, "a number", v));
    }
    v.extract::<f64>()
        .map(Value::Float)
        .map_err(|_| type_error(name, "a number", v))
}

/// The Python value `v` of keyword `name` as its kind's [`Value`].
pub fn value_of(name: &str, kind: Kind, v: &Bound<'_, PyAny>) -> Result<Value, ParamError> {
    match kind {
        Kind::Bool => {
            // numpy.bool_ is not a Python bool; accept it by its truth value.
            if v.is_instance_of::<PyBool>()
                || v.get_type()
                    .name()
                    .is_ok_and(|n| matches!(n.to_string().as_str(), "bool" | "bool_"))
            {
                v.is_truthy()
                    .map(Value::Bool)
                    .map_err(|_| type_error(name, "True or False", v))
            } else {
                Err(type_error(name, "True or False", v))
            }
        }
        Kind::Count => int_of(name, v),
        Kind::OptionalCount if v.is_none() => Ok(Value::None),
        Kind::OptionalCount => int_of(name, v),
        Kind::Float => float_of(name, v),
        Kind::OptionalFloat if v.is_none() => Ok(Value::None),
        Kind::OptionalFloat => float_of(name, v),
        Kind::Choice(_) => v
            .extract::<String>()
            .map(Value::Str)
            .map_err(|_| type_error(name, "a name", v)),
        Kind::Weights => {
            if v.is_instance_of::<PyString>() {
                return Ok(Value::Str(v.extract::<String>().unwrap_or_default()));
            }
            // Any sequence of numbers (list, tuple, numpy array).
            let items: Vec<Bound<'_, PyAny>> = v
                .try_iter()
                .map_err(|_| type_error(name, "\"thesis\", \"uniform\" or a list of numbers", v))?
                .collect::<PyResult<_>>()
                .map_err(|_| type_error(name, "a list of numbers", v))?;
            let mut out = Vec::with_capacity(items.len());
            for item in &items {
                match float_of(name, item)? {
                    Value::Float(x) => out.push(x),
                    _ => unreachable!("float_of gives floats"),
                }
            }
            Ok(Value::Floats(out))
        }
    }
}

/// The keywords of a call as `(name, value)` pairs, each converted by its kind.
pub fn keywords(kwargs: Option<&Bound<'_, PyDict>>) -> Result<Vec<(String, Value)>, ParamError> {
    let Some(kwargs) = kwargs else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for (k, v) in kwargs.iter() {
        let name: String = k
            .extract()
            .map_err(|_| ParamError::Unknown(k.to_string()))?;
        let p = params::find(&name)?;
        out.push((name.clone(), value_of(&name, p.kind, &v)?));
    }
    Ok(out)
}

/// A [`Value`] as a Python object (for `default_params()`).
pub fn to_py<'py>(py: Python<'py>, v: &Value) -> PyResult<Bound<'py, PyAny>> {
    Ok(match v {
        Value::None => py.None().into_bound(py),
        Value::Bool(b) => PyBool::new(py, *b).to_owned().into_any(),
        Value::Int(i) => i.into_pyobject(py)?.into_any(),
        Value::Float(x) => PyFloat::new(py, *x).into_any(),
        Value::Str(s) => PyString::new(py, s).into_any(),
        Value::Floats(v) => PyList::new(py, v)?.into_any(),
    })
}

/// A keyword kind as the text the docs show.
pub fn kind_text(kind: Kind) -> String {
    match kind {
        Kind::Bool => "bool".into(),
        Kind::Count => "int".into(),
        Kind::OptionalCount => "int | None".into(),
        Kind::Float => "float".into(),
        Kind::OptionalFloat => "float | None".into(),
        Kind::Choice(names) => names
            .iter()
            .map(|n| format!("{n:?}"))
            .collect::<Vec<_>>()
            .join(" | "),
        Kind::Weights => "\"thesis\" | \"uniform\" | Sequence[float]".into(),
    }
}

/// Marks an array read-only: the result's arrays are shared between accesses.
fn frozen<'py, T>(a: Bound<'py, T>) -> PyResult<Bound<'py, PyAny>> {
    let a = a.into_any();
    let kw = PyDict::new(a.py());
    kw.set_item("write", false)?;
    a.call_method("setflags", PyTuple::empty(a.py()), Some(&kw))?;
    Ok(a)
}

/// `data` (row-major, `shape`) as a new read-only numpy array.
pub fn array<'py, T: numpy::Element + Copy>(
    py: Python<'py>,
    data: &[T],
    shape: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    let flat = PyArray1::from_slice(py, data);
    frozen(flat.reshape(shape.to_vec())?)
}

/// A float plane as an H×W float32 array.
pub fn plane<'py>(py: Python<'py>, p: &Plane) -> PyResult<Bound<'py, PyAny>> {
    array(py, &p.data, &[p.height, p.width])
}

/// An RGB image as an H×W×3 uint8 array.
pub fn rgb<'py>(py: Python<'py>, img: &RgbImage) -> PyResult<Bound<'py, PyAny>> {
    array(py, &img.data, &[img.height, img.width, 3])
}

/// A TypeError for an argument that is not what it should be.
pub fn argument_error(name: &str, what: &str, got: &Bound<'_, PyAny>) -> PyErr {
    PyTypeError::new_err(type_error(name, what, got).to_string())
}
